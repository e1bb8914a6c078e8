"""The quadrotor of eqs (1)-(6), integrated with fixed-step RK4, with faults and a ground.

    ẍ = U1/m (sψ sφ + cψ sθ cφ) − K_ftx/m ẋ                                  (1)
    ÿ = U1/m (−cψ sφ + sψ sθ cφ) − K_fty/m ẏ                                 (2)
    z̈ = U1/m cθ cφ − K_ftz/m ż − g                                          (3)
    φ̈ = (I_y − I_z)/I_x θ̇ψ̇ + I_r/I_x θ̇γ − K_fax/I_x φ̇|φ̇| + l U2/I_x          (4)
    θ̈ = (I_z − I_x)/I_y φ̇ψ̇ − I_r/I_y φ̇γ − K_fay/I_y θ̇|θ̇| + l U3/I_y          (5)
    ψ̈ = (I_x − I_y)/I_z φ̇θ̇ − K_faz/I_z ψ̇|ψ̇| + U4/I_z                        (6)

Resolved ambiguities:
- The paper prints the aerodynamic friction as −K·φ̇², which always pushes one way whatever
  the direction of rotation; we use −K·φ̇|φ̇| so friction opposes motion.
- γ = Ω1 − Ω2 + Ω3 − Ω4 is taken from the speeds the rotors actually turn at (after faults).
- Controls are held over a control tick (zero-order hold); the plant splits the tick into
  ``SIM_RATE_HZ / LOOP_RATE_HZ`` RK4 sub-steps and evaluates faults at each sub-step's start.
- Ground: when the model has one, a vehicle that reaches z ≤ 0 rests on it: z = 0, no
  downward or horizontal velocity, level with no rotation. It lifts off as soon as the
  delivered thrust exceeds its weight.

Vehicles are integrated in blocks (``core.lanes``): :func:`plant_tick_lanes` takes up to
``LANES`` of them, works out each one's faulted rotors in turn (a few branches each; side by
side while no fault of the block has begun), then runs RK4 on the block's lanes at once,
each equation a loop over the lanes that the compiler turns into vector instructions. A
world (:func:`plant_tick`) is blocks of ``LANES``; one vehicle is a block of one lane, the
loops' scalar remainder of the same source. A vehicle's
result depends on its own state alone: the same bits in any block, in any lane, or alone
(``tests/unit/test_core_lanes.py``). One thread, 2026-12-25, against a row per vehicle and
libm's sine: a world of 1024 vehicles at one sub-step a tick, 48-51 ns a vehicle-tick against
132-136 ns; a world of 64 at three sub-steps, 6.4-8.0 µs a step against 24.0-24.4 µs; one
vehicle at three sub-steps, 384 ns against 373 ns at best (its nine sines a step are the
polynomial's, which costs more than libm's one vehicle at a time).

Each lane kernel is one loop over the lanes with a straight-line body, its statements written
out through small inlined helpers (``_advance_of``, ``_rest_of``, ...) rather than a loop over
the components inside: LLVM vectorizes only an innermost loop, and an inner loop over
components kept the code scalar (a world of 64: 18.7-32.4 µs a step against 9.6-11.6 µs).
A vehicle alone runs each loop once, with its set-up: an RK4 step is 10 such loops (72 with a
loop per component: 384 against 426 ns at best).

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import numpy as np

from firmware_sim.core._jit import allocating_kernel, inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray, IntArray
from firmware_sim.core.faults import faulted_speeds_one, first_start_one
from firmware_sim.core.lanes import LANES, from_lane, sincos, to_lane
from firmware_sim.core.mixer import MOTOR_COUNT, delivered_controls, rotor_controls_one
from firmware_sim.core.model import (
    M_ANG_DRAG_X,
    M_ANG_DRAG_Y,
    M_ANG_DRAG_Z,
    M_ARM_LENGTH,
    M_DRAG_X,
    M_DRAG_Y,
    M_DRAG_Z,
    M_GRAVITY,
    M_GROUND,
    M_INERTIA_X,
    M_INERTIA_Y,
    M_INERTIA_Z,
    M_MASS,
    M_ROTOR_INERTIA,
    M_THRUST_MAX,
)
from firmware_sim.core.state import (
    S_PITCH,
    S_PITCH_RATE,
    S_ROLL,
    S_ROLL_RATE,
    S_VX,
    S_VY,
    S_VZ,
    S_X,
    S_Y,
    S_YAW,
    S_YAW_RATE,
    S_Z,
    STATE_SIZE,
)

PLANT_OUTPUT_SIZE = 9
"""Per-vehicle plant output: delivered speeds (4), delivered controls (4), on-ground flag (1)."""

# The plant's block (``core.lanes``): each slot holds one component of every lane.
_B_STATE = 0
_B_K1 = _B_STATE + STATE_SIZE
"""RK4's four stages, then its probe state (only its velocities and rates are written: all
that the derivative reads)."""
_B_K2 = _B_K1 + STATE_SIZE
_B_K3 = _B_K2 + STATE_SIZE
_B_K4 = _B_K3 + STATE_SIZE
_B_PROBE = _B_K4 + STATE_SIZE
_B_TRIG = _B_PROBE + STATE_SIZE
"""sin and cos of roll, pitch and yaw (6) of the step's start, then of the probe (6)."""
_B_PROBE_TRIG = _B_TRIG + 6
_B_CONTROLS = _B_PROBE_TRIG + 6
"""The delivered controls (4), then γ: the sub-step's inputs of the derivative."""
_B_GAMMA = _B_CONTROLS + MOTOR_COUNT
_B_ON_GROUND = _B_GAMMA + 1
"""1.0 where the lane rests on the ground after the sub-step, else 0.0."""
_B_COMMAND = _B_ON_GROUND + 1
"""The motor command (4), where every rotor of the block is healthy (:func:`plant_steps_lanes`)."""
_B_SLOTS = _B_COMMAND + MOTOR_COUNT
PLANT_BLOCK_SIZE = _B_SLOTS * LANES
PLANT_STATE_SLOT = _B_STATE
"""The first of a plant block's 12 state slots."""
PLANT_SCRATCH_SHAPE = (PLANT_BLOCK_SIZE + MOTOR_COUNT,)
"""The scratch :func:`plant_tick_lanes` and the forms that call it take: a block of the
plant's slots, and one vehicle's thrust effectiveness (4)."""


@kernel
def _derivative_lanes(
    block: FloatArray,
    state_slot: int,
    trig_slot: int,
    out_slot: int,
    model: FloatArray,
    lanes: int,
) -> None:
    """ẋ of eqs (1)-(6) of every lane of a plant block, from the 12 slots at ``state_slot``
    and their trig at ``trig_slot`` (sin φ, cos φ, sin θ, cos θ, sin ψ, cos ψ) under the
    block's inputs, into the 12 slots at ``out_slot``.

    Called with constant slots, which numba types as literals and compiles a version for
    each set of: every access is then the one buffer at a known offset, and LLVM sees that
    the loop's stores cannot overlap its loads, with no run-time check (or separate arrays)
    to vectorize it. (Inlined into RK4 instead, the four copies compiled no faster and ran
    58 ns a vehicle-tick against 49, a world of 1024.)"""
    m = model[M_MASS]
    ix = model[M_INERTIA_X]
    iy = model[M_INERTIA_Y]
    iz = model[M_INERTIA_Z]
    ir = model[M_ROTOR_INERTIA]
    arm = model[M_ARM_LENGTH]
    drag_x = model[M_DRAG_X] / m
    drag_y = model[M_DRAG_Y] / m
    drag_z = model[M_DRAG_Z] / m
    gravity = model[M_GRAVITY]
    ang_drag_x = model[M_ANG_DRAG_X] / ix
    ang_drag_y = model[M_ANG_DRAG_Y] / iy
    ang_drag_z = model[M_ANG_DRAG_Z] / iz
    # The inputs' divisions as multiplications by factors made once, as in the series below.
    inverse_mass = 1.0 / m
    roll_gain = arm / ix
    pitch_gain = arm / iy
    yaw_gain = 1.0 / iz
    x = state_slot * LANES
    t = trig_slot * LANES
    o = out_slot * LANES
    u = _B_CONTROLS * LANES
    for lane in range(lanes):
        sr = block[t + 0 * LANES + lane]
        cr = block[t + 1 * LANES + lane]
        sp = block[t + 2 * LANES + lane]
        cp = block[t + 3 * LANES + lane]
        sy = block[t + 4 * LANES + lane]
        cy = block[t + 5 * LANES + lane]
        vx = block[x + S_VX * LANES + lane]
        vy = block[x + S_VY * LANES + lane]
        vz = block[x + S_VZ * LANES + lane]
        p = block[x + S_ROLL_RATE * LANES + lane]
        q = block[x + S_PITCH_RATE * LANES + lane]
        r = block[x + S_YAW_RATE * LANES + lane]
        thrust = block[u + 0 * LANES + lane] * inverse_mass
        gamma = block[u + MOTOR_COUNT * LANES + lane]
        block[o + S_X * LANES + lane] = vx
        block[o + S_Y * LANES + lane] = vy
        block[o + S_Z * LANES + lane] = vz
        block[o + S_VX * LANES + lane] = thrust * (sy * sr + cy * sp * cr) - drag_x * vx
        block[o + S_VY * LANES + lane] = thrust * (-cy * sr + sy * sp * cr) - drag_y * vy
        block[o + S_VZ * LANES + lane] = thrust * cp * cr - drag_z * vz - gravity
        block[o + S_ROLL * LANES + lane] = p
        block[o + S_PITCH * LANES + lane] = q
        block[o + S_YAW * LANES + lane] = r
        block[o + S_ROLL_RATE * LANES + lane] = (
            (iy - iz) / ix * q * r
            + ir / ix * q * gamma
            - ang_drag_x * p * abs(p)
            + roll_gain * block[u + 1 * LANES + lane]
        )
        block[o + S_PITCH_RATE * LANES + lane] = (
            (iz - ix) / iy * p * r
            - ir / iy * p * gamma
            - ang_drag_y * q * abs(q)
            + pitch_gain * block[u + 2 * LANES + lane]
        )
        block[o + S_YAW_RATE * LANES + lane] = (
            (ix - iy) / iz * p * q
            - ang_drag_z * r * abs(r)
            + yaw_gain * block[u + 3 * LANES + lane]
        )


@inline_kernel
def _trig_of(block: FloatArray, state_slot: int, trig_slot: int, axis: int, lane: int) -> None:
    """sin and cos of one angle (``axis``: roll, pitch, yaw) of one lane."""
    sine, cosine = sincos(block[(state_slot + S_ROLL + axis) * LANES + lane])
    block[(trig_slot + 2 * axis) * LANES + lane] = sine
    block[(trig_slot + 2 * axis + 1) * LANES + lane] = cosine


@inline_kernel
def _attitude_trig_lanes(block: FloatArray, state_slot: int, trig_slot: int, lanes: int) -> None:
    """sin and cos of roll, pitch and yaw of every lane's state at ``state_slot`` into the 6
    slots at ``trig_slot``."""
    for lane in range(lanes):
        _trig_of(block, state_slot, trig_slot, 0, lane)
        _trig_of(block, state_slot, trig_slot, 1, lane)
        _trig_of(block, state_slot, trig_slot, 2, lane)


SERIES_LIMIT = 0.1
"""rad: below this angle increment the sine and cosine series below are exact to 1e-16."""


@inline_kernel
def _probe_of(block: FloatArray, stage_slot: int, component: int, h: float, lane: int) -> None:
    """One component of one lane's probe state: state + h·stage."""
    block[(_B_PROBE + component) * LANES + lane] = (
        block[(_B_STATE + component) * LANES + lane]
        + h * block[(stage_slot + component) * LANES + lane]
    )


@inline_kernel
def _rotate_trig_of(block: FloatArray, stage_slot: int, axis: int, h: float, lane: int) -> bool:
    """The probe's sin and cos of one angle of one lane by the series; True if its increment is
    too large for it (the caller then takes the probe's own sincos)."""
    delta = h * block[(stage_slot + S_ROLL + axis) * LANES + lane]
    d2 = delta * delta
    # Multiplications by the reciprocals, not divisions, which cost several multiplications:
    # with IEEE arithmetic (``core._jit``) LLVM may no longer make that change itself, and
    # one vehicle's sub-step took 200-262 ns with the divisions, 159-162 without (2026-12-25).
    sin_d = delta * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0))))
    cos_d = 1.0 - d2 * 0.5 * (
        1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0) * (1.0 - d2 * (1.0 / 56.0)))
    )
    sin_a = block[(_B_TRIG + 2 * axis) * LANES + lane]
    cos_a = block[(_B_TRIG + 2 * axis + 1) * LANES + lane]
    block[(_B_PROBE_TRIG + 2 * axis) * LANES + lane] = sin_a * cos_d + cos_a * sin_d
    block[(_B_PROBE_TRIG + 2 * axis + 1) * LANES + lane] = cos_a * cos_d - sin_a * sin_d
    large: bool = abs(delta) >= SERIES_LIMIT
    return large


@inline_kernel
def _probe_lanes(block: FloatArray, stage_slot: int, h: float, lanes: int) -> None:
    """The probe state (state + h·stage, the stage's 12 slots at ``stage_slot``) of every
    lane, as far as the derivative reads it (velocities and rates), and its trig from the
    trig of the state.

    The probe's angles differ from the start's by δ = h·(angle rate), which is small, so
    sin(a + δ) = sin a cos δ + cos a sin δ with δ's sine and cosine from their Taylor series
    (truncation δ⁹/9! < 1e-16 for |δ| < ``SERIES_LIMIT``) costs far less than a sine and a
    cosine. A lane whose increment is larger (a vehicle turning over 100 rad/s at 1200 Hz)
    takes :func:`~firmware_sim.core.lanes.sincos` of its probe's angle instead: each lane's
    result depends on its own state only, whichever lanes share its block.
    """
    large = False
    for lane in range(lanes):
        _probe_of(block, stage_slot, S_VX, h, lane)
        _probe_of(block, stage_slot, S_VY, h, lane)
        _probe_of(block, stage_slot, S_VZ, h, lane)
        _probe_of(block, stage_slot, S_ROLL_RATE, h, lane)
        _probe_of(block, stage_slot, S_PITCH_RATE, h, lane)
        _probe_of(block, stage_slot, S_YAW_RATE, h, lane)
        large_roll = _rotate_trig_of(block, stage_slot, 0, h, lane)
        large_pitch = _rotate_trig_of(block, stage_slot, 1, h, lane)
        large_yaw = _rotate_trig_of(block, stage_slot, 2, h, lane)
        large = large | large_roll | large_pitch | large_yaw
    if large:
        for axis in range(3):
            angle = (_B_STATE + S_ROLL + axis) * LANES
            rate = (stage_slot + S_ROLL + axis) * LANES
            probe = _B_PROBE_TRIG * LANES
            for lane in range(lanes):
                if abs(h * block[rate + lane]) >= SERIES_LIMIT:
                    sin_probe, cos_probe = sincos(block[angle + lane] + h * block[rate + lane])
                    block[probe + 2 * axis * LANES + lane] = sin_probe
                    block[probe + (2 * axis + 1) * LANES + lane] = cos_probe


@inline_kernel
def _advance_of(block: FloatArray, component: int, dt: float, lane: int) -> None:
    """One component of one lane's state after the RK4 step: its four stages combined."""
    k1 = block[(_B_K1 + component) * LANES + lane]
    k2 = block[(_B_K2 + component) * LANES + lane]
    k3 = block[(_B_K3 + component) * LANES + lane]
    k4 = block[(_B_K4 + component) * LANES + lane]
    block[(_B_STATE + component) * LANES + lane] += dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@inline_kernel
def _rk4_lanes(block: FloatArray, lanes: int, model: FloatArray, dt: float) -> None:
    """Advance the state slots of a plant block by one RK4 step of ``dt`` s under its inputs."""
    _attitude_trig_lanes(block, _B_STATE, _B_TRIG, lanes)
    _derivative_lanes(block, _B_STATE, _B_TRIG, _B_K1, model, lanes)
    _probe_lanes(block, _B_K1, 0.5 * dt, lanes)
    _derivative_lanes(block, _B_PROBE, _B_PROBE_TRIG, _B_K2, model, lanes)
    _probe_lanes(block, _B_K2, 0.5 * dt, lanes)
    _derivative_lanes(block, _B_PROBE, _B_PROBE_TRIG, _B_K3, model, lanes)
    _probe_lanes(block, _B_K3, dt, lanes)
    _derivative_lanes(block, _B_PROBE, _B_PROBE_TRIG, _B_K4, model, lanes)
    for lane in range(lanes):
        _advance_of(block, S_X, dt, lane)
        _advance_of(block, S_Y, dt, lane)
        _advance_of(block, S_Z, dt, lane)
        _advance_of(block, S_VX, dt, lane)
        _advance_of(block, S_VY, dt, lane)
        _advance_of(block, S_VZ, dt, lane)
        _advance_of(block, S_ROLL, dt, lane)
        _advance_of(block, S_PITCH, dt, lane)
        _advance_of(block, S_YAW, dt, lane)
        _advance_of(block, S_ROLL_RATE, dt, lane)
        _advance_of(block, S_PITCH_RATE, dt, lane)
        _advance_of(block, S_YAW_RATE, dt, lane)


@inline_kernel
def _rest_of(block: FloatArray, component: int, grounded: bool, lane: int) -> None:
    """One component of one lane's state zeroed if the lane rests on the ground."""
    slot = (_B_STATE + component) * LANES + lane
    block[slot] = 0.0 if grounded else block[slot]


@inline_kernel
def _ground_contact_lanes(block: FloatArray, lanes: int, has_ground: bool) -> None:
    """Rest every lane that has reached the ground on it: z = 0, no downward or horizontal
    velocity, level with no rotation; its on-ground slot says which lanes rest there."""
    on_ground = _B_ON_GROUND * LANES
    z = (_B_STATE + S_Z) * LANES
    vz = (_B_STATE + S_VZ) * LANES
    for lane in range(lanes):
        grounded = has_ground and block[z + lane] <= 0.0
        block[on_ground + lane] = 1.0 if grounded else 0.0
        block[vz + lane] = max(block[vz + lane], 0.0) if grounded else block[vz + lane]
        _rest_of(block, S_Z, grounded, lane)
        _rest_of(block, S_VX, grounded, lane)
        _rest_of(block, S_VY, grounded, lane)
        _rest_of(block, S_ROLL, grounded, lane)
        _rest_of(block, S_PITCH, grounded, lane)
        _rest_of(block, S_ROLL_RATE, grounded, lane)
        _rest_of(block, S_PITCH_RATE, grounded, lane)
        _rest_of(block, S_YAW_RATE, grounded, lane)


@allocating_kernel
def derivative_one(
    state: FloatArray, controls: FloatArray, gamma: float, model: FloatArray, out: FloatArray
) -> None:
    """ẋ (12,) of eqs (1)-(6) for one vehicle under delivered controls (4,) and imbalance γ:
    the plant's own equation, on a block of one lane."""
    block = np.zeros(PLANT_BLOCK_SIZE)
    to_lane(state, block, _B_STATE, 0)
    to_lane(controls, block, _B_CONTROLS, 0)
    block[_B_GAMMA * LANES] = gamma
    _attitude_trig_lanes(block, _B_STATE, _B_TRIG, 1)
    _derivative_lanes(block, _B_STATE, _B_TRIG, _B_K1, model, 1)
    from_lane(block, _B_K1, 0, out)


@kernel
def plant_tick_lanes(
    states: FloatArray,
    motor_command: FloatArray,
    faults: FloatArray,
    model: FloatArray,
    steps: IntArray,
    sim_rate_hz: float,
    substeps: int,
    outputs: FloatArray,
    scratch: FloatArray,
) -> None:
    """Advance up to ``LANES`` vehicles, one block, by ``substeps`` RK4 steps of
    1/``sim_rate_hz`` s each under a held motor command, all in place: states (n, 12) under
    motor commands (n, 4) rad/s and faults (n, 18), each row from its own sub-step count
    ``steps`` (n,) (faults use it), which it then advances by ``substeps``.

    ``outputs`` (n, 9) receive the speeds and controls delivered in the last sub-step and the
    on-ground flag; ``scratch`` is ``PLANT_SCRATCH_SHAPE``: the states go into its block for
    :func:`plant_steps_lanes` and back.
    """
    lanes = states.shape[0]
    block = scratch[0:PLANT_BLOCK_SIZE]
    for lane in range(lanes):
        to_lane(states[lane], block, _B_STATE, lane)
    effectiveness = scratch[PLANT_BLOCK_SIZE : PLANT_BLOCK_SIZE + MOTOR_COUNT]
    plant_steps_lanes(block, lanes, motor_command, faults, model, steps, sim_rate_hz, substeps,
                      outputs, effectiveness)  # fmt: skip
    for lane in range(lanes):
        from_lane(block, _B_STATE, lane, states[lane])


@kernel
def plant_steps_lanes(
    block: FloatArray,
    lanes: int,
    motor_command: FloatArray,
    faults: FloatArray,
    model: FloatArray,
    steps: IntArray,
    sim_rate_hz: float,
    substeps: int,
    outputs: FloatArray,
    effectiveness: FloatArray,
) -> None:
    """:func:`plant_tick_lanes` on a plant block (``PLANT_BLOCK_SIZE``) whose state slots
    (``PLANT_STATE_SLOT``) hold its lanes' states, as the last step left them: a flight that
    keeps its vehicles in the block across ticks copies no state in and out (``core.sim``).
    ``effectiveness`` (4,) is scratch. The integration, where the work is, is the block's lanes
    at once (``core.lanes``). Faults and rotors are one vehicle at a time (a few branches
    each), unless no fault of the block has begun by the call's last sub-step: then every
    rotor turns at its command with its whole thrust (what the faults give before their start,
    bit for bit), and the block's rotors are computed side by side too.
    """
    dt = 1.0 / sim_rate_hz
    thrust_max = model[M_THRUST_MAX]
    has_ground = model[M_GROUND] != 0.0
    healthy = True
    for lane in range(lanes):
        last_time = (steps[lane] + substeps - 1) / sim_rate_hz  # as the sub-steps' time below
        healthy = healthy and last_time < first_start_one(faults[lane])
    if healthy:
        for lane in range(lanes):
            to_lane(motor_command[lane], block, _B_COMMAND, lane)
        _healthy_rotors_lanes(block, lanes, model, thrust_max)  # the same in every sub-step
    for step in range(substeps):
        for lane in range(0 if healthy else lanes):
            time_s = (steps[lane] + step) / sim_rate_hz
            speed = outputs[lane, 0:MOTOR_COUNT]
            controls = outputs[lane, MOTOR_COUNT : 2 * MOTOR_COUNT]
            faulted_speeds_one(motor_command[lane], faults[lane], time_s, speed, effectiveness)
            gamma = rotor_controls_one(speed, effectiveness, model, thrust_max, controls)
            to_lane(controls, block, _B_CONTROLS, lane)
            block[_B_GAMMA * LANES + lane] = gamma
        _rk4_lanes(block, lanes, model, dt)
        _ground_contact_lanes(block, lanes, has_ground)
    for lane in range(lanes):
        if healthy:  # the rows of what the rotors delivered, as the other path leaves them
            for i in range(MOTOR_COUNT):
                outputs[lane, i] = motor_command[lane, i]
            from_lane(block, _B_CONTROLS, lane, outputs[lane, MOTOR_COUNT : 2 * MOTOR_COUNT])
        outputs[lane, 2 * MOTOR_COUNT] = block[_B_ON_GROUND * LANES + lane]
        steps[lane] += substeps


@inline_kernel
def _healthy_rotors_lanes(
    block: FloatArray, lanes: int, model: FloatArray, thrust_max: float
) -> None:
    """The controls and γ every lane's rotors deliver turning at its command (``_B_COMMAND``)
    with their whole thrust: the sub-step's inputs of the derivative."""
    for lane in range(lanes):
        delivered = delivered_controls(
            block[_B_COMMAND * LANES + lane],
            block[(_B_COMMAND + 1) * LANES + lane],
            block[(_B_COMMAND + 2) * LANES + lane],
            block[(_B_COMMAND + 3) * LANES + lane],
            1.0,
            1.0,
            1.0,
            1.0,
            model,
            thrust_max,
        )
        block[_B_CONTROLS * LANES + lane] = delivered[0]
        block[(_B_CONTROLS + 1) * LANES + lane] = delivered[1]
        block[(_B_CONTROLS + 2) * LANES + lane] = delivered[2]
        block[(_B_CONTROLS + 3) * LANES + lane] = delivered[3]
        block[_B_GAMMA * LANES + lane] = delivered[4]


@allocating_kernel
def plant_tick_one(
    state: FloatArray,
    motor_command: FloatArray,
    faults: FloatArray,
    model: FloatArray,
    start_step: int,
    sim_rate_hz: float,
    substeps: int,
    scratch: FloatArray,
    output: FloatArray,
) -> None:
    """One vehicle's :func:`plant_tick_lanes`, a block of one lane: ``state`` (12,), its
    command (4,), faults (18,) and output (9,), from sub-step ``start_step`` (a form for tests
    and scripts: flights step blocks)."""
    steps = np.full(1, start_step)
    plant_tick_lanes(
        state.reshape((1, STATE_SIZE)),
        motor_command.reshape((1, MOTOR_COUNT)),
        faults.reshape((1, faults.shape[0])),
        model,
        steps,
        sim_rate_hz,
        substeps,
        output.reshape((1, PLANT_OUTPUT_SIZE)),
        scratch,
    )


@kernel
def plant_tick(
    states: FloatArray,
    motor_command: FloatArray,
    faults: FloatArray,
    model: FloatArray,
    steps: IntArray,
    sim_rate_hz: float,
    substeps: int,
    outputs: FloatArray,
    scratch: FloatArray,
) -> None:
    """:func:`plant_tick_lanes` of any number of vehicles, a block of ``LANES`` at a time, all
    in place: advances states (B, 12) under motor commands (B, 4) and faults (B, 18), each row
    from its own sub-step count ``steps`` (B,) (vehicles of one world start and reset at
    different times), which it then advances by ``substeps``; fills the plant outputs (B, 9).
    ``scratch`` is ``PLANT_SCRATCH_SHAPE``.

    Nothing is returned and nothing allocated: a plant world calls this once per lockstep
    tick, and boxing a fresh (B, 9) array for Python cost more than the N = 1 integration
    itself. Without an allocation it runs without numba's runtime (``core._jit``): a step of
    64 vehicles took 58 µs with the runtime in every kernel, 27 µs with it off in the
    per-vehicle kernel, 24 µs with it off here too (2026-12-25).
    """
    for first in range(0, states.shape[0], LANES):
        last = min(first + LANES, states.shape[0])
        plant_tick_lanes(
            states[first:last],
            motor_command[first:last],
            faults[first:last],
            model,
            steps[first:last],
            sim_rate_hz,
            substeps,
            outputs[first:last],
            scratch,
        )
