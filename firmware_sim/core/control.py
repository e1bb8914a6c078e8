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

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import allocating_kernel, inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.guidance import (
    P_VZ,
    P_Z,
    POSITION_GAIN_SIZE,
    attitude_target_one,
)
from firmware_sim.core.mixer import (
    MOTOR_COUNT,
    mix_one,
    prioritise_controls_one,
    rotor_controls_one,
)
from firmware_sim.core.model import M_GRAVITY
from firmware_sim.core.smc import (
    CHANNEL_COUNT,
    DIAGNOSTIC_SIZE,
    MEMORY_INNER_INTEGRAL,
    MEMORY_INTEGRAL,
    MEMORY_SIZE,
    SMC_GAIN_SIZE,
    bumpless_integrals_one,
    cascaded_smc_one,
    regular_smc_one,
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
    controllers' integrals mean different things). ``scratch`` is (9, 4).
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

    ``scratch`` is (9, 4). The paper's passive controller: healthy rotors assumed.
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
    """
    attitude = output[O_ATTITUDE_TARGET : O_ATTITUDE_TARGET + 3]
    target = scratch[4]
    target_rate = scratch[5]
    smc_targets_one(state, setpoint, gains, model, attitude, target, target_rate)
    controls = output[O_CONTROLS : O_CONTROLS + CHANNEL_COUNT]
    diagnostics = output[O_DIAGNOSTICS : O_DIAGNOSTICS + DIAGNOSTIC_SIZE]
    smc_gains = gains[CG_SMC : CG_SMC + SMC_GAIN_SIZE]
    increment = scratch[6:8]  # this tick's ∫e (row 0) and ∫e_v (row 1) increments
    if gains[CG_KIND] == CONTROLLER_CASCADED:
        cascaded_smc_one(
            state,
            target,
            target_rate,
            smc_gains,
            model,
            dt,
            memory,
            controls,
            diagnostics,
            increment,
            scratch[0:4],
        )
    else:
        regular_smc_one(
            state,
            target,
            target_rate,
            smc_gains,
            model,
            dt,
            memory,
            controls,
            diagnostics,
            increment,
            scratch[0:4],
        )
    speeds = output[O_MOTOR : O_MOTOR + MOTOR_COUNT]
    if prioritise:
        deliverable = scratch[4]  # the targets are no longer needed
        prioritise_controls_one(controls, effectiveness, model, deliverable)
        mix_one(deliverable, effectiveness, model, speeds)
    else:
        mix_one(controls, effectiveness, model, speeds)
    anti_windup = gains[CG_ANTI_WINDUP] != 0.0
    if anti_windup:
        delivered = scratch[8]
        rotor_controls_one(speeds, effectiveness, model, math.inf, delivered)
    for i in range(CHANNEL_COUNT):
        hold = False
        if anti_windup:
            excess = controls[i] - delivered[i]
            if abs(excess) > SATURATION_TOLERANCE * (1.0 + abs(controls[i])):
                # Integrating on is allowed only where it pulls the command back in.
                hold = excess * increment[0, i] >= 0.0
        if not hold:
            memory[MEMORY_INTEGRAL + i] += increment[0, i]
            memory[MEMORY_INNER_INTEGRAL + i] += increment[1, i]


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
    scratch = np.empty((9, CHANNEL_COUNT))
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
