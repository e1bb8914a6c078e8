r"""The paper's two sliding-mode controllers of height and attitude, X = [z, φ, θ, ψ].

The model in the controllers' form is Ẍ = f(X) + g(X)·u (eq. 7), with the rotor imbalance γ
and the aerodynamic friction left out of f, because the controller cannot measure them
(section 4's f̃):

    f̃ = [−g, (I_y − I_z)/I_x θ̇ψ̇, (I_z − I_x)/I_y φ̇ψ̇, (I_x − I_y)/I_z φ̇θ̇]
    g  = [cos φ cos θ / m, l/I_x, l/I_y, 1/I_z]

The paper prints the yaw entry of g as 1/I_y; eq. (6) says 1/I_z, and so do we.

**Regular SMC with integrator (eq. 15), signs derived.** With e = X_d − X and
s = ė + c·e (c > 0),

    ṡ = Ẍ_d − Ẍ + c ė = Ẍ_d + c ė − f − g u.

Take u = g⁻¹(Ẍ_d + c ė − f̃) + u_sw. Then ṡ = −(f − f̃) − g·u_sw, and the reachability
condition s·ṡ < 0 asks for g·u_sw to have the sign of s. Since g > 0 (|φ|, |θ| < π/2), that
is u_sw = **+**k·sat(s), k > 0, which gives s·ṡ = −k g s·sat(s) − s (f − f̃) < 0 whenever
k g > |f − f̃| outside the boundary layer, exactly the bound section 4 derives. The paper
prints u_dis = −k·sat(s) (eqs 12, 14, 15); with that sign s·ṡ = +k g s·sat(s) > 0, the surface
repels the state and the vehicle diverges, which contradicts the paper's own proof
(V̇ = −k g |s|). The integrator term +k_i ∫e also pushes X toward X_d (e > 0 raises u, and g > 0
raises Ẍ), so its printed sign is consistent; k_i sits outside g⁻¹ as printed, in control
units per unit of integrated error. As the paper does, Ẍ_d = 0.

**Cascaded SMC (eqs 16-23), signs derived.** Outer loop on X with s_o = e + c_o ∫e: its control
is the desired velocity u_o. If the inner loop makes Ẋ follow u_o, ṡ_o = Ẋ_d − u_o + c_o e,
so u_o = Ẋ_d + c_o e + k_o sat(s_o) gives ṡ_o = −k_o sat(s_o) and s_o ṡ_o < 0. The paper's
eq. (22), u_o = Ẋ − c_o e − k_o sat(s_o), has the velocity of the vehicle where the reference
velocity belongs and both signs reversed; its velocity error e_v = u_o − Ẋ = −c_o e − k_o sat
then drives the vehicle away from the reference. Inner loop on e_v = u_o − Ẋ with
s_i = e_v + c_i ∫e_v: ṡ_i = u̇_o + c_i e_v − f − g u, so u = g⁻¹(c_i e_v − f̃) + k_i sat(s_i)
with u̇_o taken as zero (the paper's "Ẍ_d = 0" in eq. 23). The printed −k_i sat(s_i) of eq. (18)
has the same sign defect as the regular controller.

Yaw errors are wrapped to [−π, π). Integrals advance by forward Euler over one control tick,
after the control of the tick has been computed from the integral at its start; the caller
applies the increment, so that it can hold a channel's integrals while the mixer cannot
deliver that channel's control (anti-windup, in ``control``).

Controller memory (``MEMORY_SIZE``) is passed in and returned: the regular controller keeps
∫e (4); the cascaded one keeps ∫e (4) and ∫e_v (4).

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.lanes import sincos
from firmware_sim.core.model import (
    M_ARM_LENGTH,
    M_GRAVITY,
    M_INERTIA_X,
    M_INERTIA_Y,
    M_INERTIA_Z,
    M_MASS,
)
from firmware_sim.core.state import (
    S_PITCH,
    S_PITCH_RATE,
    S_ROLL,
    S_ROLL_RATE,
    S_VZ,
    S_YAW,
    S_YAW_RATE,
    S_Z,
)

CHANNELS = ("z", "roll", "pitch", "yaw")
CHANNEL_COUNT = 4

# Gain slots, four channels each in the order z, φ, θ, ψ.
G_C = 0
G_K = 4
G_KI = 8
G_C_INNER = 12
G_K_INNER = 16
G_C_OUTER = 20
G_K_OUTER = 24
SMC_GAIN_SIZE = 28

MEMORY_INTEGRAL = 0
"""∫e over [z, φ, θ, ψ] (both controllers)."""
MEMORY_INNER_INTEGRAL = 4
"""∫e_v over [ż, φ̇, θ̇, ψ̇] (cascaded only)."""
MEMORY_SIZE = 8

# Diagnostic slots, four channels each.
D_SURFACE = 0
"""s (regular) or s_inner (cascaded)."""
D_SURFACE_OUTER = 4
"""s_outer (cascaded; zero for regular)."""
D_EQUIVALENT = 8
"""Equivalent control part, in control units (N, N, N, N·m)."""
D_SWITCHING = 12
"""Switching part k·sat(s), in control units."""
D_INTEGRAL = 16
"""Integrator part k_i ∫e (regular; zero for cascaded), in control units."""
DIAGNOSTIC_SIZE = 20


@kernel
def saturate(value: float) -> float:
    """sat(s) of eq. (13): s clipped to [−1, 1]."""
    return min(max(value, -1.0), 1.0)


@kernel
def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to [−π, π)."""
    # Times the reciprocal of 2π: a division costs several multiplications (``core._jit``).
    # np.floor, a float, where math.floor is an integer: the lane loops vectorize it.
    turns: float = np.floor((angle + math.pi) * (0.5 / math.pi))
    return angle - 2.0 * math.pi * turns


@inline_kernel
def model_terms(
    roll: float,
    pitch: float,
    roll_rate: float,
    pitch_rate: float,
    yaw_rate: float,
    model: FloatArray,
) -> tuple[float, float, float, float, float, float, float, float]:
    """f̃(X) (4) and g(X)⁻¹ (4) of the controllers' model, in that order.

    cos φ and cos θ are ``lanes.sincos``' (the controller's block is vectorized, ``control``).
    """
    ix = model[M_INERTIA_X]
    iy = model[M_INERTIA_Y]
    iz = model[M_INERTIA_Z]
    inverse_arm = 1.0 / model[M_ARM_LENGTH]
    cos_roll = sincos(roll)[1]
    cos_pitch = sincos(pitch)[1]
    return (
        -model[M_GRAVITY],
        (iy - iz) / ix * pitch_rate * yaw_rate,
        (iz - ix) / iy * roll_rate * yaw_rate,
        (ix - iy) / iz * roll_rate * pitch_rate,
        model[M_MASS] / (cos_roll * cos_pitch),
        ix * inverse_arm,
        iy * inverse_arm,
        iz,
    )


@kernel
def model_terms_one(
    state: FloatArray, model: FloatArray, f_out: FloatArray, g_inverse_out: FloatArray
) -> None:
    """:func:`model_terms` at ``state`` into f̃ (4,) and g⁻¹ (4,)."""
    terms = model_terms(
        state[S_ROLL],
        state[S_PITCH],
        state[S_ROLL_RATE],
        state[S_PITCH_RATE],
        state[S_YAW_RATE],
        model,
    )
    for i in range(CHANNEL_COUNT):
        f_out[i] = terms[i]
        g_inverse_out[i] = terms[CHANNEL_COUNT + i]


@inline_kernel
def tracking_errors(
    target_z: float,
    target_roll: float,
    target_pitch: float,
    target_yaw: float,
    target_climb: float,
    target_roll_rate: float,
    target_pitch_rate: float,
    target_yaw_rate: float,
    state_z: float,
    roll: float,
    pitch: float,
    yaw: float,
    climb: float,
    roll_rate: float,
    pitch_rate: float,
    yaw_rate: float,
) -> tuple[float, float, float, float, float, float, float, float]:
    """e = X_d − X (4) and ė = Ẋ_d − Ẋ (4) over [z, φ, θ, ψ], yaw wrapped."""
    return (
        target_z - state_z,
        target_roll - roll,
        target_pitch - pitch,
        wrap_angle(target_yaw - yaw),
        target_climb - climb,
        target_roll_rate - roll_rate,
        target_pitch_rate - pitch_rate,
        target_yaw_rate - yaw_rate,
    )


@kernel
def tracking_errors_one(
    state: FloatArray,
    target: FloatArray,
    target_rate: FloatArray,
    error_out: FloatArray,
    rate_error_out: FloatArray,
) -> None:
    """:func:`tracking_errors` of ``state`` against X_d (4,) and Ẋ_d (4,) into e (4,) and
    ė (4,)."""
    errors = tracking_errors(
        target[0],
        target[1],
        target[2],
        target[3],
        target_rate[0],
        target_rate[1],
        target_rate[2],
        target_rate[3],
        state[S_Z],
        state[S_ROLL],
        state[S_PITCH],
        state[S_YAW],
        state[S_VZ],
        state[S_ROLL_RATE],
        state[S_PITCH_RATE],
        state[S_YAW_RATE],
    )
    for i in range(CHANNEL_COUNT):
        error_out[i] = errors[i]
        rate_error_out[i] = errors[CHANNEL_COUNT + i]


@inline_kernel
def regular_law(
    error: float,
    rate_error: float,
    integral: float,
    c: float,
    k: float,
    k_integral: float,
    f: float,
    g_inverse: float,
    dt: float,
) -> tuple[float, float, float, float, float, float]:
    """Eq. (15) with derived signs for one channel, from ∫e at the tick's start: (control,
    surface s, equivalent part, switching part k·sat(s), integrator part k_i ∫e, this tick's
    ∫e increment e·dt)."""
    surface = rate_error + c * error
    equivalent = g_inverse * (c * rate_error - f)
    switching = k * saturate(surface)
    integral_part = k_integral * integral
    return (
        equivalent + switching + integral_part,
        surface,
        equivalent,
        switching,
        integral_part,
        error * dt,
    )


@inline_kernel
def cascaded_law(
    error: float,
    rate_error: float,
    target_rate: float,
    integral: float,
    inner_integral: float,
    c_outer: float,
    k_outer: float,
    c_inner: float,
    k_inner: float,
    f: float,
    g_inverse: float,
    dt: float,
) -> tuple[float, float, float, float, float, float, float]:
    """Eqs (16)-(23) with derived signs for one channel, from ∫e and ∫e_v at the tick's start:
    (control, inner surface s_i, outer surface s_o, equivalent part, switching part
    k_i·sat(s_i), this tick's ∫e increment e·dt, its ∫e_v increment e_v·dt)."""
    surface_outer = error + c_outer * integral
    desired_rate = target_rate + c_outer * error + k_outer * saturate(surface_outer)
    # e_v = u_outer − Ẋ; rate_error holds Ẋ_d − Ẋ, so Ẋ = Ẋ_d − rate_error.
    velocity_error = desired_rate - (target_rate - rate_error)
    surface_inner = velocity_error + c_inner * inner_integral
    equivalent = g_inverse * (c_inner * velocity_error - f)
    switching = k_inner * saturate(surface_inner)
    return (
        equivalent + switching,
        surface_inner,
        surface_outer,
        equivalent,
        switching,
        error * dt,
        velocity_error * dt,
    )


@inline_kernel
def regular_smc_one(
    state: FloatArray,
    target: FloatArray,
    target_rate: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    dt: float,
    memory: FloatArray,
    controls_out: FloatArray,
    diagnostics_out: FloatArray,
    increment_out: FloatArray,
    scratch: FloatArray,
) -> None:
    """:func:`regular_law` on the four channels: controls (4,) for target X_d (4,) and Ẋ_d
    (4,). The laws' row form, for tests and scripts: a flight calls :func:`regular_law` from
    the controller's lane loop (``control``).

    Reads ``memory`` (8,) as it stands at the tick's start; ``increment_out`` receives
    what this tick adds to it (e·dt), which the caller applies (see ``control``'s
    anti-windup): row 0 for ∫e, row 1 for ∫e_v, both (2, 4). ``scratch`` is (4, 4).
    """
    f, g_inverse, error, rate_error = scratch[0], scratch[1], scratch[2], scratch[3]
    model_terms_one(state, model, f, g_inverse)
    tracking_errors_one(state, target, target_rate, error, rate_error)
    for i in range(CHANNEL_COUNT):
        law = regular_law(
            error[i],
            rate_error[i],
            memory[MEMORY_INTEGRAL + i],
            gains[G_C + i],
            gains[G_K + i],
            gains[G_KI + i],
            f[i],
            g_inverse[i],
            dt,
        )
        controls_out[i] = law[0]
        diagnostics_out[D_SURFACE + i] = law[1]
        diagnostics_out[D_SURFACE_OUTER + i] = 0.0
        diagnostics_out[D_EQUIVALENT + i] = law[2]
        diagnostics_out[D_SWITCHING + i] = law[3]
        diagnostics_out[D_INTEGRAL + i] = law[4]
        increment_out[0, i] = law[5]
        increment_out[1, i] = 0.0


@inline_kernel
def cascaded_smc_one(
    state: FloatArray,
    target: FloatArray,
    target_rate: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    dt: float,
    memory: FloatArray,
    controls_out: FloatArray,
    diagnostics_out: FloatArray,
    increment_out: FloatArray,
    scratch: FloatArray,
) -> None:
    """:func:`cascaded_law` on the four channels: controls (4,) for target X_d (4,) and Ẋ_d
    (4,). The laws' row form, for tests and scripts: a flight calls :func:`cascaded_law` from
    the controller's lane loop (``control``).

    Reads ``memory`` (8,) as it stands at the tick's start; ``increment_out`` receives
    what this tick adds to it: row 0 e·dt, row 1 e_v·dt, (2, 4). ``scratch`` is (4, 4).
    """
    f, g_inverse, error, rate_error = scratch[0], scratch[1], scratch[2], scratch[3]
    model_terms_one(state, model, f, g_inverse)
    tracking_errors_one(state, target, target_rate, error, rate_error)
    for i in range(CHANNEL_COUNT):
        law = cascaded_law(
            error[i],
            rate_error[i],
            target_rate[i],
            memory[MEMORY_INTEGRAL + i],
            memory[MEMORY_INNER_INTEGRAL + i],
            gains[G_C_OUTER + i],
            gains[G_K_OUTER + i],
            gains[G_C_INNER + i],
            gains[G_K_INNER + i],
            f[i],
            g_inverse[i],
            dt,
        )
        controls_out[i] = law[0]
        diagnostics_out[D_SURFACE + i] = law[1]
        diagnostics_out[D_SURFACE_OUTER + i] = law[2]
        diagnostics_out[D_EQUIVALENT + i] = law[3]
        diagnostics_out[D_SWITCHING + i] = law[4]
        diagnostics_out[D_INTEGRAL + i] = 0.0
        increment_out[0, i] = law[5]
        increment_out[1, i] = law[6]


@kernel
def _surface_for(part: float, gain: float) -> float:
    """The surface s with gain·sat(s) = part, on the boundary ±1 when |part| > |gain|."""
    if gain == 0.0:
        return 0.0
    return saturate(part / gain)


@kernel
def bumpless_integrals_one(
    state: FloatArray,
    old_target: FloatArray,
    old_target_rate: FloatArray,
    new_target: FloatArray,
    new_target_rate: FloatArray,
    old_gains: FloatArray,
    new_gains: FloatArray,
    cascaded: bool,
    model: FloatArray,
    memory: FloatArray,
    scratch: FloatArray,
) -> None:
    r"""Integrals for ``new_gains`` that give at ``state`` the controls ``old_gains`` give.

    ``memory`` (8,) holds the integrals under the old gains at the tick's start and receives
    the new ones. A gain switch (the bank of ``core.ftc``) is then bumpless: the control is
    continuous at the switch. Derivation, per channel, with the errors e, ė at the new
    targets:

    - regular (eq. 15): u = g⁻¹(c ė − f̃) + k sat(ė + c e) + k_i ∫e is affine in ∫e, so
      ∫e' = (u_old − g⁻¹(c' ė − f̃) − k' sat(ė + c' e)) / k_i' (left as it is if k_i' = 0).
    - cascaded (eqs 16-23): two integrals for one control, so the outer loop's output, the
      desired rate u_o = Ẋ_d + c_o e + k_o sat(e + c_o ∫e), is kept too: ∫e' makes
      k_o' sat(s_o') = u_o,old − Ẋ_d − c_o' e, i.e. s_o' = that / k_o' and
      ∫e' = (s_o' − e)/c_o'; then with e_v' = u_o' − Ẋ, ∫e_v' makes
      k_i' sat(s_i') = u_old − g⁻¹(c_i' e_v' − f̃), ∫e_v' = (s_i' − e_v')/c_i'.

    Where a required |sat| exceeds 1 the surface is put on the boundary (s = ±1), the nearest
    the new gains come, and the control jumps by the remainder: the new set's robust term
    cannot produce the old one's output there. ``scratch`` is (4, 4).
    """
    f, g_inverse, error, rate_error = scratch[0], scratch[1], scratch[2], scratch[3]
    model_terms_one(state, model, f, g_inverse)
    for i in range(CHANNEL_COUNT):
        # The old controls and outer outputs, at the old targets.
        tracking_errors_one(state, old_target, old_target_rate, error, rate_error)
        if cascaded:
            old_outer = old_target_rate[i] + old_gains[G_C_OUTER + i] * error[i]
            old_outer += old_gains[G_K_OUTER + i] * saturate(
                error[i] + old_gains[G_C_OUTER + i] * memory[MEMORY_INTEGRAL + i]
            )
            velocity_error = old_outer - (old_target_rate[i] - rate_error[i])
            old_control = g_inverse[i] * (
                old_gains[G_C_INNER + i] * velocity_error - f[i]
            ) + old_gains[G_K_INNER + i] * saturate(
                velocity_error + old_gains[G_C_INNER + i] * memory[MEMORY_INNER_INTEGRAL + i]
            )
        else:
            c = old_gains[G_C + i]
            old_outer = 0.0
            old_control = (
                g_inverse[i] * (c * rate_error[i] - f[i])
                + old_gains[G_K + i] * saturate(rate_error[i] + c * error[i])
                + old_gains[G_KI + i] * memory[MEMORY_INTEGRAL + i]
            )
        tracking_errors_one(state, new_target, new_target_rate, error, rate_error)
        if cascaded:
            c_outer = new_gains[G_C_OUTER + i]
            c_inner = new_gains[G_C_INNER + i]
            part = old_outer - new_target_rate[i] - c_outer * error[i]
            surface_outer = _surface_for(part, new_gains[G_K_OUTER + i])
            if c_outer != 0.0:
                memory[MEMORY_INTEGRAL + i] = (surface_outer - error[i]) / c_outer
            new_outer = (
                new_target_rate[i]
                + c_outer * error[i]
                + new_gains[G_K_OUTER + i]
                * saturate(error[i] + c_outer * memory[MEMORY_INTEGRAL + i])
            )
            velocity_error = new_outer - (new_target_rate[i] - rate_error[i])
            part = old_control - g_inverse[i] * (c_inner * velocity_error - f[i])
            surface_inner = _surface_for(part, new_gains[G_K_INNER + i])
            if c_inner != 0.0:
                memory[MEMORY_INNER_INTEGRAL + i] = (surface_inner - velocity_error) / c_inner
        else:
            c = new_gains[G_C + i]
            if new_gains[G_KI + i] != 0.0:
                rest = g_inverse[i] * (c * rate_error[i] - f[i]) + new_gains[G_K + i] * saturate(
                    rate_error[i] + c * error[i]
                )
                memory[MEMORY_INTEGRAL + i] = (old_control - rest) / new_gains[G_KI + i]
