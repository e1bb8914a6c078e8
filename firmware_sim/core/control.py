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
clamped speeds deliver (healthy rotors, no thrust bound: the controller knows neither faults
nor the plant's bound) and, where they differ, keeps that channel's integrals unless the
increment reduces the excess (conditional integration). With the switch off, the integrals
run free as in the paper.

Layout: :func:`controller_tick_block` runs a tick for ``LANES`` vehicles at once in one
buffer (``CB_*`` slots, see ``lanes``), the whole tick in one vectorized lane loop;
:func:`controller_tick_one` is the same kernel on one lane. A block computes both SMC laws
only if its lanes mix controller kinds.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import inline_kernel, kernel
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
)
from firmware_sim.core.lanes import LANES, gather, scatter, sincos
from firmware_sim.core.mixer import MOTOR_COUNT, delivered_controls, mix_speeds
from firmware_sim.core.model import (
    M_ARM_LENGTH,
    M_DRAG_FACTOR,
    M_GRAVITY,
    M_INERTIA_X,
    M_INERTIA_Y,
    M_INERTIA_Z,
    M_MASS,
    M_SPEED_MAX,
    M_SPEED_MIN,
    M_THRUST_FACTOR,
)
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
    cascaded_law,
    model_terms,
    regular_law,
    wrap_angle,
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


# The controller's block (``lanes`` layout): slots, in components of LANES lanes each.
CB_STATE = 0
"""State (12) per lane at the tick's start."""
CB_SETPOINT = CB_STATE + STATE_SIZE
"""Setpoint (10), ``guidance.P_*`` slots."""
CB_GAINS = CB_SETPOINT + SETPOINT_SIZE
"""Controller gains (36), ``CG_*`` slots."""
CB_MEMORY = CB_GAINS + CONTROLLER_GAIN_SIZE
"""Controller memory (8), advanced in place."""
CB_OUTPUT = CB_MEMORY + MEMORY_SIZE
"""Controller output (31), ``O_*`` slots."""
CB_INCREMENT = CB_OUTPUT + CONTROL_OUTPUT_SIZE
"""This tick's ∫e (4) and ∫e_v (4) increments, applied at the tick's end (anti-windup)."""
CONTROL_BLOCK_SIZE = (CB_INCREMENT + MEMORY_SIZE) * LANES
"""float64 values of one controller block; ``controller_tick_one`` wants a scratch this size."""


KINDS_REGULAR = 0
"""A block whose lanes all fly the regular SMC."""
KINDS_CASCADED = 1
"""A block whose lanes all fly the cascaded SMC."""
KINDS_MIXED = 2
"""A block of both: both laws are computed and each lane selects its own."""


@kernel
def selected_law(
    kinds: int,
    cascaded: bool,
    error: float,
    rate_error: float,
    target_rate: float,
    gains: tuple[float, float, float, float, float, float, float],
    integral: float,
    inner_integral: float,
    f: float,
    g_inverse: float,
    dt: float,
) -> tuple[float, float, float, float, float, float, float, float]:
    """One channel of the selected SMC: (control, then the ``smc.D_*`` diagnostics s,
    s_outer, equivalent, switching, integrator part, then the ∫e and ∫e_v increments).

    ``gains`` is (c, k, k_i, c_outer, k_outer, c_inner, k_inner) of the channel. ``kinds``
    (``KINDS_*``, the same for the whole block) says which laws to compute: a block that
    mixes kinds computes both and selects per lane with ``cascaded``.
    """
    c, k, ki, c_outer, k_outer, c_inner, k_inner = gains
    regular = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    inner = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if kinds != KINDS_CASCADED:
        regular = regular_law(error, rate_error, c, k, ki, integral, f, g_inverse, dt)
    if kinds != KINDS_REGULAR:
        inner = cascaded_law(
            error,
            rate_error,
            target_rate,
            c_outer,
            k_outer,
            c_inner,
            k_inner,
            integral,
            inner_integral,
            f,
            g_inverse,
            dt,
        )
    if kinds == KINDS_MIXED:
        return (
            inner[0] if cascaded else regular[0],
            inner[1] if cascaded else regular[1],
            inner[2] if cascaded else 0.0,
            inner[3] if cascaded else regular[2],
            inner[4] if cascaded else regular[3],
            0.0 if cascaded else regular[4],
            inner[5] if cascaded else regular[5],
            inner[6] if cascaded else 0.0,
        )
    if kinds == KINDS_CASCADED:
        return inner[0], inner[1], inner[2], inner[3], inner[4], 0.0, inner[5], inner[6]
    return regular[0], regular[1], 0.0, regular[2], regular[3], regular[4], regular[5], 0.0


@kernel
def integrals_after(
    commanded: float,
    delivered: float,
    integral: float,
    inner_integral: float,
    increment: float,
    inner_increment: float,
    anti_windup: bool,
) -> tuple[float, float]:
    """One channel's ∫e and ∫e_v after the tick: increments applied unless anti-windup holds
    them (module docstring)."""
    excess = commanded - delivered
    clamped = abs(excess) > SATURATION_TOLERANCE * (1.0 + abs(commanded))
    # Integrating on is allowed only where it pulls the command back in.
    hold = anti_windup and clamped and excess * increment >= 0.0
    # Held as a zero factor on the increments, not as a select of the old value: LLVM turns
    # "store the loaded value or a new one" into a conditional store, which the vectorized
    # loop must mask (slow). 0·increment + integral = integral for any finite increment.
    keep = 0.0 if hold else 1.0
    return integral + keep * increment, inner_integral + keep * inner_increment


@kernel
def controller_tick_block(block: FloatArray, model: FloatArray, dt: float, lanes: int) -> None:
    """One tick for every lane of a controller block: fills the output and advances the memory.

    The lanes' controller kinds decide which laws :func:`controller_lanes` computes.
    """
    cascaded_lanes = 0
    for lane in range(lanes):
        if block[(CB_GAINS + CG_KIND) * LANES + lane] == CONTROLLER_CASCADED:
            cascaded_lanes += 1
    kinds = KINDS_MIXED
    if cascaded_lanes == 0:
        kinds = KINDS_REGULAR
    elif cascaded_lanes == lanes:
        kinds = KINDS_CASCADED
    # Constant arguments, so that each inlined copy has a known trip count and law set.
    if lanes == 1:
        if kinds == KINDS_REGULAR:
            controller_lanes(block, model, dt, KINDS_REGULAR, 1)
        else:
            controller_lanes(block, model, dt, KINDS_CASCADED, 1)
    elif kinds == KINDS_REGULAR:
        controller_lanes(block, model, dt, KINDS_REGULAR, LANES)
    elif kinds == KINDS_CASCADED:
        controller_lanes(block, model, dt, KINDS_CASCADED, LANES)
    else:
        controller_lanes(block, model, dt, KINDS_MIXED, LANES)


@inline_kernel
def controller_lanes(
    block: FloatArray, model: FloatArray, dt: float, kinds: int, lanes: int
) -> None:
    """The tick of :func:`controller_tick_block` for laws ``kinds`` (``KINDS_*``).

    One lane loop holds the whole tick (position loop, SMC, mixer, anti-windup), calling only
    functions of scalars; model values are read before it (see ``lanes``).
    """
    mass = model[M_MASS]
    gravity = model[M_GRAVITY]
    ix = model[M_INERTIA_X]
    iy = model[M_INERTIA_Y]
    iz = model[M_INERTIA_Z]
    arm = model[M_ARM_LENGTH]
    b = model[M_THRUST_FACTOR]
    d = model[M_DRAG_FACTOR]
    speed_min = model[M_SPEED_MIN]
    speed_max = model[M_SPEED_MAX]
    x = CB_STATE * LANES
    sp = CB_SETPOINT * LANES
    gains = CB_GAINS * LANES
    smc = (CB_GAINS + CG_SMC) * LANES
    position = (CB_GAINS + CG_POSITION) * LANES
    memory = CB_MEMORY * LANES
    out = CB_OUTPUT * LANES
    increment = CB_INCREMENT * LANES
    for lane in range(lanes):
        z = block[x + S_Z * LANES + lane]
        roll = block[x + S_ROLL * LANES + lane]
        pitch = block[x + S_PITCH * LANES + lane]
        p = block[x + S_ROLL_RATE * LANES + lane]
        q = block[x + S_PITCH_RATE * LANES + lane]
        r = block[x + S_YAW_RATE * LANES + lane]
        vz = block[x + S_VZ * LANES + lane]
        loop_roll, loop_pitch = attitude_target(
            block[sp + P_X * LANES + lane] - block[x + S_X * LANES + lane],
            block[sp + P_Y * LANES + lane] - block[x + S_Y * LANES + lane],
            block[sp + P_Z * LANES + lane] - z,
            block[x + S_VX * LANES + lane],
            block[x + S_VY * LANES + lane],
            vz,
            block[position + (G_POSITION_KP + 0) * LANES + lane],
            block[position + (G_POSITION_KP + 1) * LANES + lane],
            block[position + (G_POSITION_KP + 2) * LANES + lane],
            block[position + (G_POSITION_KD + 0) * LANES + lane],
            block[position + (G_POSITION_KD + 1) * LANES + lane],
            block[position + (G_POSITION_KD + 2) * LANES + lane],
            block[position + G_TILT_MAX * LANES + lane],
            gravity,
        )
        direct = block[sp + P_DIRECT * LANES + lane] != 0.0
        # Loads before selects: a load inside a branch would be masked (see ``lanes``).
        direct_roll = block[sp + P_ROLL * LANES + lane]
        direct_pitch = block[sp + P_PITCH * LANES + lane]
        target_roll = direct_roll if direct else loop_roll
        target_pitch = direct_pitch if direct else loop_pitch
        target_yaw = block[sp + P_YAW * LANES + lane]
        block[out + (O_ATTITUDE_TARGET + 0) * LANES + lane] = target_roll
        block[out + (O_ATTITUDE_TARGET + 1) * LANES + lane] = target_pitch
        block[out + (O_ATTITUDE_TARGET + 2) * LANES + lane] = target_yaw
        target_vz = block[sp + P_VZ * LANES + lane]
        _, cos_roll = sincos(roll)
        _, cos_pitch = sincos(pitch)
        terms = model_terms(cos_roll, cos_pitch, p, q, r, mass, gravity, ix, iy, iz, arm)
        # e = X_d − X and ė = Ẋ_d − Ẋ; the paper takes Ẋ_d = 0 but for ż (slow attitudes).
        errors = (
            block[sp + P_Z * LANES + lane] - z,
            target_roll - roll,
            target_pitch - pitch,
            wrap_angle(target_yaw - block[x + S_YAW * LANES + lane]),
        )
        rate_errors = (target_vz - vz, 0.0 - p, 0.0 - q, 0.0 - r)
        target_rates = (target_vz, 0.0, 0.0, 0.0)
        cascaded = block[gains + CG_KIND * LANES + lane] == CONTROLLER_CASCADED
        anti_windup = block[gains + CG_ANTI_WINDUP * LANES + lane] != 0.0
        for i in range(CHANNEL_COUNT):
            result = selected_law(
                kinds,
                cascaded,
                errors[i],
                rate_errors[i],
                target_rates[i],
                (
                    block[smc + (G_C + i) * LANES + lane],
                    block[smc + (G_K + i) * LANES + lane],
                    block[smc + (G_KI + i) * LANES + lane],
                    block[smc + (G_C_OUTER + i) * LANES + lane],
                    block[smc + (G_K_OUTER + i) * LANES + lane],
                    block[smc + (G_C_INNER + i) * LANES + lane],
                    block[smc + (G_K_INNER + i) * LANES + lane],
                ),
                block[memory + (MEMORY_INTEGRAL + i) * LANES + lane],
                block[memory + (MEMORY_INNER_INTEGRAL + i) * LANES + lane],
                terms[i],
                terms[CHANNEL_COUNT + i],
                dt,
            )
            block[out + (O_CONTROLS + i) * LANES + lane] = result[0]
            for j, slot in enumerate(
                (D_SURFACE, D_SURFACE_OUTER, D_EQUIVALENT, D_SWITCHING, D_INTEGRAL)
            ):
                block[out + (O_DIAGNOSTICS + slot + i) * LANES + lane] = result[1 + j]
            block[increment + i * LANES + lane] = result[6]
            block[increment + (CHANNEL_COUNT + i) * LANES + lane] = result[7]
        controls = out + O_CONTROLS * LANES + lane
        speeds = mix_speeds(
            block[controls],
            block[controls + LANES],
            block[controls + 2 * LANES],
            block[controls + 3 * LANES],
            b,
            d,
            speed_min,
            speed_max,
        )
        for i in range(MOTOR_COUNT):
            block[out + (O_MOTOR + i) * LANES + lane] = speeds[i]
        # What the clamped speeds deliver on healthy rotors, without the plant's thrust bound.
        delivered = delivered_controls(
            speeds[0], speeds[1], speeds[2], speeds[3], 1.0, 1.0, 1.0, 1.0, b, d, math.inf
        )
        for i in range(CHANNEL_COUNT):
            at = memory + (MEMORY_INTEGRAL + i) * LANES + lane
            inner_at = memory + (MEMORY_INNER_INTEGRAL + i) * LANES + lane
            block[at], block[inner_at] = integrals_after(
                block[controls + i * LANES],
                delivered[i],
                block[at],
                block[inner_at],
                block[increment + i * LANES + lane],
                block[increment + (CHANNEL_COUNT + i) * LANES + lane],
                anti_windup,
            )


@kernel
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

    ``scratch`` is (``CONTROL_BLOCK_SIZE``,): :func:`controller_tick_block` runs on it as a
    batch of one.
    """
    scatter(state, scratch, CB_STATE, 0)
    scatter(setpoint, scratch, CB_SETPOINT, 0)
    scatter(gains, scratch, CB_GAINS, 0)
    scatter(memory, scratch, CB_MEMORY, 0)
    controller_tick_block(scratch, model, dt, 1)
    gather(scratch, CB_MEMORY, 0, memory)
    gather(scratch, CB_OUTPUT, 0, output)


@kernel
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
    scratch = np.empty(CONTROL_BLOCK_SIZE)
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
