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

Layout: the plant's block kernels work on ``LANES`` vehicles at once in one buffer (``PB_*``
slots, see ``lanes``); :func:`plant_tick_one` is the same kernel on one lane. The RK4 probes
take their trig from the step's start rotated by the angle increment (series), inside the
derivative's lane loop.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import numpy as np

from firmware_sim.core._jit import inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.faults import (
    F_SPEED_LOSS,
    F_SPEED_START,
    F_SUPPLY_DROP,
    F_SUPPLY_START,
    F_THRUST_LOSS,
    F_THRUST_START,
    FAULT_SIZE,
    faulted_motor,
    supply_scale,
)
from firmware_sim.core.lanes import LANES, gather, scatter, sincos
from firmware_sim.core.mixer import MOTOR_COUNT, delivered_controls
from firmware_sim.core.model import (
    M_ANG_DRAG_X,
    M_ANG_DRAG_Y,
    M_ANG_DRAG_Z,
    M_ARM_LENGTH,
    M_DRAG_FACTOR,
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
    M_THRUST_FACTOR,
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

# The plant's block (``lanes`` layout): slots, in components of LANES lanes each.
PB_STATE = 0
"""State (12) per lane, advanced in place."""
PB_COMMAND = PB_STATE + STATE_SIZE
"""Held motor command (4) rad/s."""
PB_FAULTS = PB_COMMAND + MOTOR_COUNT
"""Fault schedule (18), ``faults.F_*`` slots."""
PB_OUTPUT = PB_FAULTS + FAULT_SIZE
"""Plant output (9): delivered speeds, delivered controls, on ground."""
PB_CONTROLS = PB_OUTPUT + MOTOR_COUNT
"""The delivered controls U1..U4 within the output: what the derivative reads."""
PB_GAMMA = PB_OUTPUT + PLANT_OUTPUT_SIZE
"""γ (1) of the delivered speeds."""
PB_PROBE = PB_GAMMA + 1
"""RK4: the state the derivative is evaluated at (12)."""
PB_DERIVATIVE = PB_PROBE + STATE_SIZE
"""RK4: ẋ at the probe (12)."""
PB_SUM = PB_DERIVATIVE + STATE_SIZE
"""RK4: k1 + 2 k2 + 2 k3 + k4 so far (12)."""
PB_TRIG = PB_SUM + STATE_SIZE
"""RK4: sin φ, cos φ, sin θ, cos θ, sin ψ, cos ψ of the probe (6), what the derivative reads."""
PB_BASE_TRIG = PB_TRIG + 6
"""RK4: the same of the state at the step's start (6)."""
PB_DELTA = PB_BASE_TRIG + 6
"""RK4: the probe's angle increments δ over the step's start (3)."""
PLANT_BLOCK_SIZE = (PB_DELTA + 3) * LANES
"""float64 values of one plant block; ``plant_tick_one`` wants a scratch of this size."""


TRIG_START = 0
""":func:`derivative_block` takes sincos of the probe's angles and keeps them as the base."""
TRIG_ROTATED = 1
"""It rotates the base by δ = scale·(angle rates of the last derivative) (series)."""
TRIG_GIVEN = 2
"""It reads the probe's trig from ``PB_TRIG``."""

SERIES_LIMIT = 0.1
"""rad: below this angle increment the sine and cosine series of :func:`rotated` are exact to
1e-16."""


@kernel
def rotated(sin_a: float, cos_a: float, delta: float) -> tuple[float, float]:
    """(sin(a + δ), cos(a + δ)) from sin a, cos a for |δ| < ``SERIES_LIMIT``.

    RK4 evaluates the model at three probes a fraction of a step from the start, where the
    angle increment δ is small, so sin(a + δ) = sin a cos δ + cos a sin δ with δ's sine and
    cosine from their Taylor series (truncation δ⁹/9! < 1e-16) costs about a third of
    :func:`lanes.sincos`.
    """
    d2 = delta * delta
    sin_d = delta * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)))
    cos_d = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)))
    return sin_a * cos_d + cos_a * sin_d, cos_a * cos_d - sin_a * sin_d


@inline_kernel
def derivative_block(
    block: FloatArray, model: FloatArray, trig_mode: int, scale: float, lanes: int
) -> float:
    """ẋ of eqs (1)-(6) at the probe state under the delivered controls and γ, every lane,
    the probe's trig as ``trig_mode`` (``TRIG_*``) says. Returns how many lane-angles had
    |δ| ≥ ``SERIES_LIMIT`` (``TRIG_ROTATED`` only): then the derivative must be evaluated
    again (:func:`fallback_trig_block`, ``TRIG_GIVEN``).

    Model values are read before the lane loop: inside it the loop touches nothing but the
    block, so LLVM needs no run-time alias checks and vectorizes it (see ``lanes``). The
    trig is computed in the same loop: a loop of its own would be too small not to be
    unrolled, and numba leaves LLVM's straight-line vectorizer off.
    """
    m = model[M_MASS]
    ix = model[M_INERTIA_X]
    iy = model[M_INERTIA_Y]
    iz = model[M_INERTIA_Z]
    ir = model[M_ROTOR_INERTIA]
    arm = model[M_ARM_LENGTH]
    drag_x = model[M_DRAG_X]
    drag_y = model[M_DRAG_Y]
    drag_z = model[M_DRAG_Z]
    angular_drag_x = model[M_ANG_DRAG_X]
    angular_drag_y = model[M_ANG_DRAG_Y]
    angular_drag_z = model[M_ANG_DRAG_Z]
    gravity = model[M_GRAVITY]
    x = PB_PROBE * LANES
    u = PB_CONTROLS * LANES
    out = PB_DERIVATIVE * LANES
    trig = PB_TRIG * LANES
    base = PB_BASE_TRIG * LANES
    increments = PB_DELTA * LANES
    far = 0.0
    for lane in range(lanes):
        if trig_mode == TRIG_START:
            sr, cr = sincos(block[x + S_ROLL * LANES + lane])
            sp, cp = sincos(block[x + S_PITCH * LANES + lane])
            sy, cy = sincos(block[x + S_YAW * LANES + lane])
            block[base + lane] = sr
            block[base + LANES + lane] = cr
            block[base + 2 * LANES + lane] = sp
            block[base + 3 * LANES + lane] = cp
            block[base + 4 * LANES + lane] = sy
            block[base + 5 * LANES + lane] = cy
        elif trig_mode == TRIG_ROTATED:
            # δ from the last derivative's angle rates, read before this one overwrites them.
            dr = scale * block[out + S_ROLL * LANES + lane]
            dp = scale * block[out + S_PITCH * LANES + lane]
            dy = scale * block[out + S_YAW * LANES + lane]
            block[increments + lane] = dr
            block[increments + LANES + lane] = dp
            block[increments + 2 * LANES + lane] = dy
            far += 1.0 if abs(dr) >= SERIES_LIMIT else 0.0
            far += 1.0 if abs(dp) >= SERIES_LIMIT else 0.0
            far += 1.0 if abs(dy) >= SERIES_LIMIT else 0.0
            sr, cr = rotated(block[base + lane], block[base + LANES + lane], dr)
            sp, cp = rotated(block[base + 2 * LANES + lane], block[base + 3 * LANES + lane], dp)
            sy, cy = rotated(block[base + 4 * LANES + lane], block[base + 5 * LANES + lane], dy)
        else:
            sr, cr = block[trig + lane], block[trig + LANES + lane]
            sp, cp = block[trig + 2 * LANES + lane], block[trig + 3 * LANES + lane]
            sy, cy = block[trig + 4 * LANES + lane], block[trig + 5 * LANES + lane]
        vx = block[x + S_VX * LANES + lane]
        vy = block[x + S_VY * LANES + lane]
        vz = block[x + S_VZ * LANES + lane]
        p = block[x + S_ROLL_RATE * LANES + lane]
        q = block[x + S_PITCH_RATE * LANES + lane]
        r = block[x + S_YAW_RATE * LANES + lane]
        gamma = block[PB_GAMMA * LANES + lane]
        thrust = block[u + lane] / m
        block[out + S_X * LANES + lane] = vx
        block[out + S_Y * LANES + lane] = vy
        block[out + S_Z * LANES + lane] = vz
        block[out + S_VX * LANES + lane] = thrust * (sy * sr + cy * sp * cr) - drag_x / m * vx
        block[out + S_VY * LANES + lane] = thrust * (-cy * sr + sy * sp * cr) - drag_y / m * vy
        block[out + S_VZ * LANES + lane] = thrust * cp * cr - drag_z / m * vz - gravity
        block[out + S_ROLL * LANES + lane] = p
        block[out + S_PITCH * LANES + lane] = q
        block[out + S_YAW * LANES + lane] = r
        block[out + S_ROLL_RATE * LANES + lane] = (
            (iy - iz) / ix * q * r
            + ir / ix * q * gamma
            - angular_drag_x / ix * p * abs(p)
            + arm * block[u + 1 * LANES + lane] / ix
        )
        block[out + S_PITCH_RATE * LANES + lane] = (
            (iz - ix) / iy * p * r
            - ir / iy * p * gamma
            - angular_drag_y / iy * q * abs(q)
            + arm * block[u + 2 * LANES + lane] / iy
        )
        block[out + S_YAW_RATE * LANES + lane] = (
            (ix - iy) / iz * p * q
            - angular_drag_z / iz * r * abs(r)
            + (block[u + 3 * LANES + lane] / iz)
        )
    return far


@kernel
def derivative_one(
    state: FloatArray, controls: FloatArray, gamma: float, model: FloatArray, out: FloatArray
) -> None:
    """ẋ (12,) of eqs (1)-(6) for one vehicle under delivered controls (4,) and imbalance γ:
    :func:`derivative_block` on a batch of one."""
    block = np.zeros(PLANT_BLOCK_SIZE)
    scatter(state, block, PB_PROBE, 0)
    scatter(controls, block, PB_CONTROLS, 0)
    block[PB_GAMMA * LANES] = gamma
    derivative_block(block, model, TRIG_START, 0.0, 1)
    gather(block, PB_DERIVATIVE, 0, out)


@inline_kernel
def fallback_trig_block(block: FloatArray, lanes: int) -> None:
    """The probe's trig where a lane's δ was too large for the series: ``sincos`` of its probe
    angle there, the series elsewhere, so that each lane's value depends on its own δ alone
    (a batch equals its single runs). Rare: a rate of 200 rad/s at 1 kHz."""
    x = PB_PROBE * LANES
    base = PB_BASE_TRIG * LANES
    trig = PB_TRIG * LANES
    increments = PB_DELTA * LANES
    for lane in range(lanes):
        for axis in range(3):
            delta = block[increments + axis * LANES + lane]
            sine, cosine = sincos(block[x + (S_ROLL + axis) * LANES + lane])
            series_sine, series_cosine = rotated(
                block[base + 2 * axis * LANES + lane],
                block[base + (2 * axis + 1) * LANES + lane],
                delta,
            )
            far = abs(delta) >= SERIES_LIMIT
            block[trig + 2 * axis * LANES + lane] = sine if far else series_sine
            block[trig + (2 * axis + 1) * LANES + lane] = cosine if far else series_cosine


@inline_kernel
def rotated_derivative_block(
    block: FloatArray, model: FloatArray, scale: float, lanes: int
) -> None:
    """:func:`derivative_block` at a probe ``scale``·(last derivative) from the step's start."""
    if derivative_block(block, model, TRIG_ROTATED, scale, lanes) > 0.0:
        fallback_trig_block(block, lanes)
        derivative_block(block, model, TRIG_GIVEN, 0.0, lanes)


@inline_kernel
def rk4_step_block(block: FloatArray, model: FloatArray, dt: float, lanes: int) -> None:
    """Advance every lane's state by ``dt`` s under the delivered controls and γ (RK4)."""
    state = PB_STATE * LANES
    probe = PB_PROBE * LANES
    k = PB_DERIVATIVE * LANES
    total = PB_SUM * LANES
    for c in range(STATE_SIZE):
        for lane in range(lanes):
            block[probe + c * LANES + lane] = block[state + c * LANES + lane]
    derivative_block(block, model, TRIG_START, 0.0, lanes)  # k1
    for c in range(STATE_SIZE):
        for lane in range(lanes):
            i = c * LANES + lane
            block[total + i] = block[k + i]
            block[probe + i] = block[state + i] + 0.5 * dt * block[k + i]
    rotated_derivative_block(block, model, 0.5 * dt, lanes)  # k2
    for c in range(STATE_SIZE):
        for lane in range(lanes):
            i = c * LANES + lane
            block[total + i] = block[total + i] + 2.0 * block[k + i]
            block[probe + i] = block[state + i] + 0.5 * dt * block[k + i]
    rotated_derivative_block(block, model, 0.5 * dt, lanes)  # k3
    for c in range(STATE_SIZE):
        for lane in range(lanes):
            i = c * LANES + lane
            block[total + i] = block[total + i] + 2.0 * block[k + i]
            block[probe + i] = block[state + i] + dt * block[k + i]
    rotated_derivative_block(block, model, dt, lanes)  # k4
    for c in range(STATE_SIZE):
        for lane in range(lanes):
            i = c * LANES + lane
            block[state + i] += dt / 6.0 * (block[total + i] + block[k + i])


@inline_kernel
def ground_contact_block(block: FloatArray, has_ground: bool, lanes: int) -> None:
    """Rest every lane that has reached the ground on it; the on-ground flag says which."""
    x = PB_STATE * LANES
    flag = (PB_OUTPUT + 2 * MOTOR_COUNT) * LANES
    if not has_ground:
        for lane in range(lanes):
            block[flag + lane] = 0.0
        return
    for lane in range(lanes):
        resting = not block[x + S_Z * LANES + lane] > 0.0
        vz = block[x + S_VZ * LANES + lane]
        block[x + S_VZ * LANES + lane] = (0.0 if vz < 0.0 else vz) if resting else vz
        for slot in (S_Z, S_VX, S_VY, S_ROLL, S_PITCH, S_ROLL_RATE, S_PITCH_RATE, S_YAW_RATE):
            value = block[x + slot * LANES + lane]
            block[x + slot * LANES + lane] = 0.0 if resting else value
        block[flag + lane] = 1.0 if resting else 0.0


@kernel
def plant_tick_block(
    block: FloatArray,
    model: FloatArray,
    start_step: int,
    sim_rate_hz: float,
    substeps: int,
    lanes: int,
) -> None:
    """Advance every lane (``lanes`` = LANES) or lane 0 alone (``lanes`` = 1) by
    ``substeps`` RK4 steps of 1/``sim_rate_hz`` s under its held motor command;
    ``start_step`` counts sub-steps since t = 0 (faults use it). The output receives the
    speeds and controls delivered in the last sub-step and the on-ground flag."""
    # A constant lane count, so that each inlined copy has a known trip count (``lanes``).
    if lanes == 1:
        plant_lanes(block, model, start_step, sim_rate_hz, substeps, 1)
    else:
        plant_lanes(block, model, start_step, sim_rate_hz, substeps, LANES)


@inline_kernel
def plant_lanes(
    block: FloatArray,
    model: FloatArray,
    start_step: int,
    sim_rate_hz: float,
    substeps: int,
    lanes: int,
) -> None:
    """The body of :func:`plant_tick_block` for the first ``lanes`` lanes."""
    dt = 1.0 / sim_rate_hz
    b = model[M_THRUST_FACTOR]
    d = model[M_DRAG_FACTOR]
    thrust_max = model[M_THRUST_MAX]
    has_ground = model[M_GROUND] != 0.0
    c = PB_COMMAND * LANES
    f = PB_FAULTS * LANES
    out = PB_OUTPUT * LANES
    for lane in range(lanes):
        block[(PB_OUTPUT + 2 * MOTOR_COUNT) * LANES + lane] = 0.0
    for step in range(substeps):
        time_s = (start_step + step) / sim_rate_hz
        for lane in range(lanes):
            supply = supply_scale(
                block[f + F_SUPPLY_DROP * LANES + lane],
                block[f + F_SUPPLY_START * LANES + lane],
                time_s,
            )
            w1, e1 = faulted_motor(
                block[c + 0 * LANES + lane],
                supply,
                block[f + (F_SPEED_LOSS + 0) * LANES + lane],
                block[f + (F_SPEED_START + 0) * LANES + lane],
                block[f + (F_THRUST_LOSS + 0) * LANES + lane],
                block[f + (F_THRUST_START + 0) * LANES + lane],
                time_s,
            )
            w2, e2 = faulted_motor(
                block[c + 1 * LANES + lane],
                supply,
                block[f + (F_SPEED_LOSS + 1) * LANES + lane],
                block[f + (F_SPEED_START + 1) * LANES + lane],
                block[f + (F_THRUST_LOSS + 1) * LANES + lane],
                block[f + (F_THRUST_START + 1) * LANES + lane],
                time_s,
            )
            w3, e3 = faulted_motor(
                block[c + 2 * LANES + lane],
                supply,
                block[f + (F_SPEED_LOSS + 2) * LANES + lane],
                block[f + (F_SPEED_START + 2) * LANES + lane],
                block[f + (F_THRUST_LOSS + 2) * LANES + lane],
                block[f + (F_THRUST_START + 2) * LANES + lane],
                time_s,
            )
            w4, e4 = faulted_motor(
                block[c + 3 * LANES + lane],
                supply,
                block[f + (F_SPEED_LOSS + 3) * LANES + lane],
                block[f + (F_SPEED_START + 3) * LANES + lane],
                block[f + (F_THRUST_LOSS + 3) * LANES + lane],
                block[f + (F_THRUST_START + 3) * LANES + lane],
                time_s,
            )
            u1, u2, u3, u4, gamma = delivered_controls(
                w1, w2, w3, w4, e1, e2, e3, e4, b, d, thrust_max
            )
            block[out + 0 * LANES + lane] = w1
            block[out + 1 * LANES + lane] = w2
            block[out + 2 * LANES + lane] = w3
            block[out + 3 * LANES + lane] = w4
            block[out + 4 * LANES + lane] = u1
            block[out + 5 * LANES + lane] = u2
            block[out + 6 * LANES + lane] = u3
            block[out + 7 * LANES + lane] = u4
            block[PB_GAMMA * LANES + lane] = gamma
        rk4_step_block(block, model, dt, lanes)
        ground_contact_block(block, has_ground, lanes)


@kernel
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
    """Advance one vehicle by ``substeps`` RK4 steps of 1/``sim_rate_hz`` s under a held
    motor command (4,) rad/s; ``start_step`` counts sub-steps since t = 0 (faults use it).

    ``output`` (9,) receives the speeds and controls delivered in the last sub-step and the
    on-ground flag. ``scratch`` is (``PLANT_BLOCK_SIZE``,): :func:`plant_tick_block` runs on
    it as a batch of one.
    """
    scatter(state, scratch, PB_STATE, 0)
    scatter(motor_command, scratch, PB_COMMAND, 0)
    scatter(faults, scratch, PB_FAULTS, 0)
    plant_tick_block(scratch, model, start_step, sim_rate_hz, substeps, 1)
    gather(scratch, PB_STATE, 0, state)
    gather(scratch, PB_OUTPUT, 0, output)


@kernel
def plant_tick(
    states: FloatArray,
    motor_command: FloatArray,
    faults: FloatArray,
    model: FloatArray,
    start_step: int,
    sim_rate_hz: float,
    substeps: int,
) -> FloatArray:
    """Batch form of :func:`plant_tick_one`: advances states (B, 12) in place under motor
    commands (B, 4) and faults (B, 18); returns the plant outputs (B, 9)."""
    batch = states.shape[0]
    output = np.zeros((batch, PLANT_OUTPUT_SIZE))
    scratch = np.empty(PLANT_BLOCK_SIZE)
    for row in range(batch):
        plant_tick_one(
            states[row],
            motor_command[row],
            faults[row],
            model,
            start_step,
            sim_rate_hz,
            substeps,
            scratch,
            output[row],
        )
    return output
