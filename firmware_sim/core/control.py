"""One controller tick: setpoint → position PD → selected SMC → mixer → motor speeds.

This is the whole flight controller's math, used as is by the firmware loop (B = 1) and by
batch simulation (tuning, envelopes). The controller gain vector is the SMC gains of
``smc`` (``SMC_GAIN_SIZE``) and the position gains of ``guidance`` behind a controller kind
and an anti-windup switch.

**Anti-windup** (not in the paper, on by default): the mixer clamps rotor speeds to
[Ω_min, Ω_max], so a channel's control can exceed what the rotors deliver. While it does, the
paper's integrators (∫e of eq. 15, ∫e and ∫e_v of eqs 16 and 19) keep growing, and on release
the stored excess becomes overshoot: with the paper's controllers as printed, the cascaded SMC
turns a 0.5 m height error into a ±1 m limit cycle with the motors banging between their
limits, and falls after the paper's 55 % supply drop, which the paper reports it survives.
So each tick the controller compares each channel's commanded control with the control the
clamped speeds deliver (rotors of the effectiveness the controller believes: healthy for the
paper's passive controllers, the estimate for ``core.ftc``'s active modes; no thrust bound:
the controller does not know the plant's bound) and, where they differ, keeps that channel's
integrals unless the increment reduces the excess (conditional integration). With the switch
off, the integrals run free as in the paper.

**Layout.** The controller flies blocks of vehicles (``core.lanes``): :func:`controller_tick_lanes`
runs the tick on every lane of a block in two loops with straight-line bodies (the position
loop and the SMC; the mixer and the anti-windup), which LLVM turns into vector instructions.
Both controllers' laws are computed and each lane's kind selects one. The equations are the
scalar functions of ``guidance``, ``smc`` and ``mixer``; one vehicle
(:func:`controller_tick_effective_one`, the firmware's tick and the active FTC modes') is a
block of one lane, with an attitude-first prioritisation of the controls between the two
loops where asked. One thread, 2026-12-25: 24 ns a vehicle in a block of 16 against about
180 ns for a block of one (which runs the loops' scalar remainder).

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import allocating_kernel, inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.guidance import (
    G_POSITION_KD,
    G_POSITION_KP,
    G_TILT_MAX,
    P_DIRECT,
    P_PITCH,
    P_ROLL,
    P_VZ,
    P_X,
    P_Y,
    P_YAW,
    P_Z,
    POSITION_GAIN_SIZE,
    SETPOINT_SIZE,
    attitude_target,
    attitude_target_one,
)
from firmware_sim.core.lanes import LANES, from_lane, to_lane
from firmware_sim.core.mixer import (
    MOTOR_COUNT,
    delivered_controls,
    prioritise_controls_one,
    rotor_speeds,
)
from firmware_sim.core.model import M_GRAVITY
from firmware_sim.core.smc import (
    CHANNEL_COUNT,
    D_EQUIVALENT,
    D_INTEGRAL,
    D_SURFACE,
    D_SURFACE_OUTER,
    D_SWITCHING,
    DIAGNOSTIC_SIZE,
    G_C,
    G_C_INNER,
    G_C_OUTER,
    G_K,
    G_K_INNER,
    G_K_OUTER,
    G_KI,
    MEMORY_INNER_INTEGRAL,
    MEMORY_INTEGRAL,
    MEMORY_SIZE,
    SMC_GAIN_SIZE,
    bumpless_integrals_one,
    cascaded_law,
    model_terms,
    regular_law,
    tracking_errors,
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

CONTROLLER_REGULAR = 0
CONTROLLER_CASCADED = 1
CONTROLLER_KINDS = {"regular": CONTROLLER_REGULAR, "cascaded": CONTROLLER_CASCADED}

CG_KIND = 0
CG_ANTI_WINDUP = 1
"""1.0: hold the integrals of a channel the mixer cannot deliver; 0.0: the paper's free run."""
CG_SMC = 2
CG_POSITION = CG_SMC + SMC_GAIN_SIZE
CONTROLLER_GAIN_SIZE = CG_POSITION + POSITION_GAIN_SIZE

SATURATION_TOLERANCE = 1e-9
"""Relative difference between commanded and deliverable control that counts as clamped."""

O_MOTOR = 0
"""Commanded rotor speeds (4) rad/s."""
O_CONTROLS = O_MOTOR + MOTOR_COUNT
"""Commanded U1..U4 (4): N, N, N, N·m, before the mixer's speed clamp."""
O_ATTITUDE_TARGET = O_CONTROLS + CHANNEL_COUNT
"""φ_d, θ_d, ψ_d (3) rad from the position loop."""
O_DIAGNOSTICS = O_ATTITUDE_TARGET + 3
"""The SMC's diagnostic slots (``smc.D_*``)."""
CONTROL_OUTPUT_SIZE = O_DIAGNOSTICS + DIAGNOSTIC_SIZE

# The controller's block (``core.lanes``): each slot holds one component of every lane.
CB_STATE = 0
"""The state the controller sees (12)."""
CB_SETPOINT = CB_STATE + STATE_SIZE
"""The tick's setpoint (10)."""
CB_GAINS = CB_SETPOINT + SETPOINT_SIZE
"""The controller gain vector (37)."""
CB_MEMORY = CB_GAINS + CONTROLLER_GAIN_SIZE
"""The controller memory (8), advanced by the tick."""
CB_EFFECTIVENESS = CB_MEMORY + MEMORY_SIZE
"""The rotors' thrust effectiveness the mixer believes (4)."""
CB_OUTPUT = CB_EFFECTIVENESS + MOTOR_COUNT
"""The tick's output (31, ``O_*`` slots)."""
_CB_INCREMENT = CB_OUTPUT + CONTROL_OUTPUT_SIZE
"""This tick's ∫e (4) and ∫e_v (4) increments, which the anti-windup applies or holds."""
_CB_MIX = _CB_INCREMENT + MEMORY_SIZE
"""The controls the mixer gets (4): the commanded ones, or what a prioritisation left."""
CONTROLLER_SLOTS = _CB_MIX + CHANNEL_COUNT
CONTROLLER_BLOCK_SIZE = CONTROLLER_SLOTS * LANES
CONTROLLER_SCRATCH_SHAPE = (CONTROLLER_BLOCK_SIZE // MOTOR_COUNT + 1, MOTOR_COUNT)
"""The scratch :func:`controller_tick_effective_one` takes: a block of one lane, then a row
for the prioritised controls."""
BUMPLESS_SCRATCH_SHAPE = (9, MOTOR_COUNT)
"""The scratch :func:`bumpless_memory_one` takes."""


@inline_kernel
def smc_targets_one(
    state: FloatArray,
    setpoint: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    attitude_out: FloatArray,
    target_out: FloatArray,
    target_rate_out: FloatArray,
) -> None:
    """The position loop's φ_d, θ_d, ψ_d (3,) and the SMC's X_d, Ẋ_d (4,) over [z, φ, θ, ψ]."""
    attitude_target_one(state, setpoint, gains[CG_POSITION:], model[M_GRAVITY], attitude_out)
    target_out[0] = setpoint[P_Z]
    target_out[1] = attitude_out[0]
    target_out[2] = attitude_out[1]
    target_out[3] = attitude_out[2]
    target_rate_out[0] = setpoint[P_VZ]
    target_rate_out[1] = 0.0  # the paper takes the attitude references as slowly varying
    target_rate_out[2] = 0.0
    target_rate_out[3] = 0.0


@kernel
def bumpless_memory_one(
    state: FloatArray,
    setpoint: FloatArray,
    old_gains: FloatArray,
    new_gains: FloatArray,
    model: FloatArray,
    memory: FloatArray,
    scratch: FloatArray,
) -> None:
    """Re-initialise ``memory`` (8,), as it stands at the tick's start under ``old_gains``, so
    that ``new_gains`` command the same controls at ``state`` (``smc.bumpless_integrals_one``).

    Both sets must be of the same controller kind (else the memory is left as it is: the two
    controllers' integrals mean different things). ``scratch`` is ``BUMPLESS_SCRATCH_SHAPE``.
    """
    if old_gains[CG_KIND] != new_gains[CG_KIND]:
        return
    attitude = scratch[8, 0:3]
    old_target = scratch[4]
    old_rate = scratch[5]
    smc_targets_one(state, setpoint, old_gains, model, attitude, old_target, old_rate)
    new_target = scratch[6]
    new_rate = scratch[7]
    smc_targets_one(state, setpoint, new_gains, model, attitude, new_target, new_rate)
    bumpless_integrals_one(
        state,
        old_target,
        old_rate,
        new_target,
        new_rate,
        old_gains[CG_SMC : CG_SMC + SMC_GAIN_SIZE],
        new_gains[CG_SMC : CG_SMC + SMC_GAIN_SIZE],
        new_gains[CG_KIND] == CONTROLLER_CASCADED,
        model,
        memory,
        scratch[0:4],
    )


@allocating_kernel
def controller_tick_one(
    state: FloatArray,
    setpoint: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    dt: float,
    memory: FloatArray,
    output: FloatArray,
    scratch: FloatArray,
) -> None:
    """One tick for one vehicle: fills ``output`` (31,) and advances ``memory`` (8,) in place.

    ``scratch`` is ``CONTROLLER_SCRATCH_SHAPE``. The paper's passive controller: healthy
    rotors assumed.
    """
    healthy = np.ones(MOTOR_COUNT)
    controller_tick_effective_one(
        state, setpoint, gains, model, dt, memory, output, scratch, healthy, False
    )


@kernel
def controller_tick_effective_one(
    state: FloatArray,
    setpoint: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    dt: float,
    memory: FloatArray,
    output: FloatArray,
    scratch: FloatArray,
    effectiveness: FloatArray,
    prioritise: bool,
) -> None:
    """:func:`controller_tick_one` for rotors of believed thrust effectiveness (4,).

    The mixer solves eq. (8) with ``effectiveness`` and the anti-windup compares the controls
    with what the clamped speeds deliver at that effectiveness (``core.ftc``'s reallocation);
    with ``prioritise`` the controls are first made deliverable attitude first
    (``mixer.prioritise_controls_one``; ``output`` keeps the commanded ones, so the
    anti-windup holds the channels that gave way). Ones and no priority give
    :func:`controller_tick_one` bit for bit. ``effectiveness`` must not alias ``scratch``.

    The vehicle is a block of one lane in ``scratch`` (``CONTROLLER_SCRATCH_SHAPE``), flown
    by the lane loops of :func:`controller_tick_lanes`: the one implementation.
    """
    block = scratch[0 : CONTROLLER_BLOCK_SIZE // MOTOR_COUNT].reshape(CONTROLLER_BLOCK_SIZE)
    to_lane(state, block, CB_STATE, 0)
    to_lane(setpoint, block, CB_SETPOINT, 0)
    to_lane(gains, block, CB_GAINS, 0)
    to_lane(memory, block, CB_MEMORY, 0)
    to_lane(effectiveness, block, CB_EFFECTIVENESS, 0)
    _controls_lanes(block, 1, model, dt)
    if prioritise:
        controls = output[O_CONTROLS : O_CONTROLS + CHANNEL_COUNT]
        deliverable = scratch[CONTROLLER_BLOCK_SIZE // MOTOR_COUNT]
        from_lane(block, CB_OUTPUT + O_CONTROLS, 0, controls)
        prioritise_controls_one(controls, effectiveness, model, deliverable)
        to_lane(deliverable, block, _CB_MIX, 0)
    _mix_lanes(block, 1, model)
    from_lane(block, CB_OUTPUT, 0, output)
    from_lane(block, CB_MEMORY, 0, memory)


@kernel
def controller_tick_lanes(block: FloatArray, lanes: int, model: FloatArray, dt: float) -> None:
    """One tick of the controller for the ``lanes`` vehicles of a controller block
    (``CB_*`` slots, ``CONTROLLER_BLOCK_SIZE``): reads each lane's state, setpoint, gains and
    effectiveness, fills its output and advances its memory, in place. Each lane flies what
    :func:`controller_tick_effective_one` flies without priority, bit for bit; the lanes are
    computed side by side, eight to a vector instruction (``core.lanes``)."""
    _controls_lanes(block, lanes, model, dt)
    _mix_lanes(block, lanes, model)


@inline_kernel
def _slot(block: FloatArray, slot: int, lane: int) -> float:
    value: float = block[slot * LANES + lane]
    return value


@inline_kernel
def _set(block: FloatArray, slot: int, lane: int, value: float) -> None:
    block[slot * LANES + lane] = value


@kernel
def _controls_lanes(block: FloatArray, lanes: int, model: FloatArray, dt: float) -> None:
    """The position loop and the SMC of every lane: the output's attitude targets, controls
    and diagnostics, the integrals' increments, and the controls to mix."""
    gravity = model[M_GRAVITY]
    for lane in range(lanes):
        state = CB_STATE
        setpoint = CB_SETPOINT
        position = CB_GAINS + CG_POSITION
        target_roll, target_pitch = attitude_target(
            _slot(block, setpoint + P_X, lane) - _slot(block, state + S_X, lane),
            _slot(block, setpoint + P_Y, lane) - _slot(block, state + S_Y, lane),
            _slot(block, setpoint + P_Z, lane) - _slot(block, state + S_Z, lane),
            _slot(block, state + S_VX, lane),
            _slot(block, state + S_VY, lane),
            _slot(block, state + S_VZ, lane),
            _slot(block, position + G_POSITION_KP, lane),
            _slot(block, position + G_POSITION_KP + 1, lane),
            _slot(block, position + G_POSITION_KP + 2, lane),
            _slot(block, position + G_POSITION_KD, lane),
            _slot(block, position + G_POSITION_KD + 1, lane),
            _slot(block, position + G_POSITION_KD + 2, lane),
            _slot(block, position + G_TILT_MAX, lane),
            gravity,
            _slot(block, setpoint + P_DIRECT, lane) != 0.0,
            _slot(block, setpoint + P_ROLL, lane),
            _slot(block, setpoint + P_PITCH, lane),
        )
        target_yaw = _slot(block, setpoint + P_YAW, lane)
        target_climb = _slot(block, setpoint + P_VZ, lane)
        _set(block, CB_OUTPUT + O_ATTITUDE_TARGET, lane, target_roll)
        _set(block, CB_OUTPUT + O_ATTITUDE_TARGET + 1, lane, target_pitch)
        _set(block, CB_OUTPUT + O_ATTITUDE_TARGET + 2, lane, target_yaw)
        errors = tracking_errors(
            _slot(block, setpoint + P_Z, lane),
            target_roll,
            target_pitch,
            target_yaw,
            target_climb,
            0.0,  # the attitude references' rates: zero (``smc``: slowly varying)
            0.0,
            0.0,
            _slot(block, state + S_Z, lane),
            _slot(block, state + S_ROLL, lane),
            _slot(block, state + S_PITCH, lane),
            _slot(block, state + S_YAW, lane),
            _slot(block, state + S_VZ, lane),
            _slot(block, state + S_ROLL_RATE, lane),
            _slot(block, state + S_PITCH_RATE, lane),
            _slot(block, state + S_YAW_RATE, lane),
        )
        terms = model_terms(
            _slot(block, state + S_ROLL, lane),
            _slot(block, state + S_PITCH, lane),
            _slot(block, state + S_ROLL_RATE, lane),
            _slot(block, state + S_PITCH_RATE, lane),
            _slot(block, state + S_YAW_RATE, lane),
            model,
        )
        cascaded = _slot(block, CB_GAINS + CG_KIND, lane) == CONTROLLER_CASCADED
        _channel_of(block, lane, 0, errors[0], errors[4], target_climb, terms[0], terms[4],
                    cascaded, dt)  # fmt: skip
        _channel_of(block, lane, 1, errors[1], errors[5], 0.0, terms[1], terms[5], cascaded, dt)
        _channel_of(block, lane, 2, errors[2], errors[6], 0.0, terms[2], terms[6], cascaded, dt)
        _channel_of(block, lane, 3, errors[3], errors[7], 0.0, terms[3], terms[7], cascaded, dt)


@inline_kernel
def _channel_of(
    block: FloatArray,
    lane: int,
    channel: int,
    error: float,
    rate_error: float,
    target_rate: float,
    f: float,
    g_inverse: float,
    cascaded: bool,
    dt: float,
) -> None:
    """One channel of one lane: both controllers' laws, and the lane's kind picks one (a
    select, where a branch would keep the loop scalar; the other law costs a few flops)."""
    smc = CB_GAINS + CG_SMC
    integral = _slot(block, CB_MEMORY + MEMORY_INTEGRAL + channel, lane)
    regular = regular_law(
        error,
        rate_error,
        integral,
        _slot(block, smc + G_C + channel, lane),
        _slot(block, smc + G_K + channel, lane),
        _slot(block, smc + G_KI + channel, lane),
        f,
        g_inverse,
        dt,
    )
    cascade = cascaded_law(
        error,
        rate_error,
        target_rate,
        integral,
        _slot(block, CB_MEMORY + MEMORY_INNER_INTEGRAL + channel, lane),
        _slot(block, smc + G_C_OUTER + channel, lane),
        _slot(block, smc + G_K_OUTER + channel, lane),
        _slot(block, smc + G_C_INNER + channel, lane),
        _slot(block, smc + G_K_INNER + channel, lane),
        f,
        g_inverse,
        dt,
    )
    control = cascade[0] if cascaded else regular[0]
    diagnostics = CB_OUTPUT + O_DIAGNOSTICS
    _set(block, CB_OUTPUT + O_CONTROLS + channel, lane, control)
    _set(block, _CB_MIX + channel, lane, control)
    _set(block, diagnostics + D_SURFACE + channel, lane, cascade[1] if cascaded else regular[1])
    _set(block, diagnostics + D_SURFACE_OUTER + channel, lane, cascade[2] if cascaded else 0.0)
    _set(block, diagnostics + D_EQUIVALENT + channel, lane, cascade[3] if cascaded else regular[2])
    _set(block, diagnostics + D_SWITCHING + channel, lane, cascade[4] if cascaded else regular[3])
    _set(block, diagnostics + D_INTEGRAL + channel, lane, 0.0 if cascaded else regular[4])
    _set(block, _CB_INCREMENT + channel, lane, cascade[5] if cascaded else regular[5])
    _set(block, _CB_INCREMENT + CHANNEL_COUNT + channel, lane, cascade[6] if cascaded else 0.0)


@kernel
def _mix_lanes(block: FloatArray, lanes: int, model: FloatArray) -> None:
    """The mixer and the anti-windup of every lane: the output's rotor speeds, and the
    integrals advanced by the increments the anti-windup lets through."""
    for lane in range(lanes):
        eta = CB_EFFECTIVENESS
        speeds = rotor_speeds(
            _slot(block, _CB_MIX, lane),
            _slot(block, _CB_MIX + 1, lane),
            _slot(block, _CB_MIX + 2, lane),
            _slot(block, _CB_MIX + 3, lane),
            _slot(block, eta, lane),
            _slot(block, eta + 1, lane),
            _slot(block, eta + 2, lane),
            _slot(block, eta + 3, lane),
            model,
        )
        # Written out: a tuple indexed by a loop's counter keeps the loop scalar.
        _set(block, CB_OUTPUT + O_MOTOR, lane, speeds[0])
        _set(block, CB_OUTPUT + O_MOTOR + 1, lane, speeds[1])
        _set(block, CB_OUTPUT + O_MOTOR + 2, lane, speeds[2])
        _set(block, CB_OUTPUT + O_MOTOR + 3, lane, speeds[3])
        # No thrust bound: the controller does not know the plant's.
        delivered = delivered_controls(
            speeds[0],
            speeds[1],
            speeds[2],
            speeds[3],
            _slot(block, eta, lane),
            _slot(block, eta + 1, lane),
            _slot(block, eta + 2, lane),
            _slot(block, eta + 3, lane),
            model,
            math.inf,
        )
        anti_windup = _slot(block, CB_GAINS + CG_ANTI_WINDUP, lane) != 0.0
        _integrate_of(block, lane, 0, delivered[0], anti_windup)
        _integrate_of(block, lane, 1, delivered[1], anti_windup)
        _integrate_of(block, lane, 2, delivered[2], anti_windup)
        _integrate_of(block, lane, 3, delivered[3], anti_windup)


@inline_kernel
def _integrate_of(
    block: FloatArray, lane: int, channel: int, delivered: float, anti_windup: bool
) -> None:
    """Advance one channel's integrals by this tick's increments, unless the anti-windup holds
    them: the commanded control exceeds what the rotors deliver, and integrating on would not
    pull the command back in."""
    control = _slot(block, CB_OUTPUT + O_CONTROLS + channel, lane)
    increment = _slot(block, _CB_INCREMENT + channel, lane)
    inner_increment = _slot(block, _CB_INCREMENT + CHANNEL_COUNT + channel, lane)
    excess = control - delivered
    clamped = abs(excess) > SATURATION_TOLERANCE * (1.0 + abs(control))
    hold = anti_windup & clamped & (excess * increment >= 0.0)
    integral = _slot(block, CB_MEMORY + MEMORY_INTEGRAL + channel, lane)
    inner = _slot(block, CB_MEMORY + MEMORY_INNER_INTEGRAL + channel, lane)
    _set(block, CB_MEMORY + MEMORY_INTEGRAL + channel, lane,
         integral if hold else integral + increment)  # fmt: skip
    _set(block, CB_MEMORY + MEMORY_INNER_INTEGRAL + channel, lane,
         inner if hold else inner + inner_increment)  # fmt: skip


@allocating_kernel
def controller_tick(
    states: FloatArray,
    setpoints: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    dt: float,
    memory: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Batch form of :func:`controller_tick_one`.

    States (B, 12), setpoints (B, 10), gains (B, 36), memory (B, 8) → (outputs (B, 31),
    memory after the tick (B, 8)). The memory passed in is not modified.
    """
    batch = states.shape[0]
    output = np.zeros((batch, CONTROL_OUTPUT_SIZE))
    memory_after = memory.copy()
    scratch = np.empty(CONTROLLER_SCRATCH_SHAPE)
    for row in range(batch):
        controller_tick_one(
            states[row],
            setpoints[row],
            gains[row],
            model,
            dt,
            memory_after[row],
            output[row],
            scratch,
        )
    return output, memory_after


def new_memory(batch: int = 1) -> FloatArray:
    """(B, 8) controller memory of a vehicle that has not flown yet: all integrals zero."""
    return np.zeros((batch, MEMORY_SIZE))
