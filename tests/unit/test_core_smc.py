"""Sliding-mode controllers of height and attitude (``firmware_sim.core.smc``).

Covers the reachability condition s·ṡ < 0 on a few hundred sampled states, with ṡ computed
from the TRUE model (``dynamics.derivative_one``, controls applied exactly, γ = 0) rather than
from the controller's own algebra:

- regular SMC (eq. 15 with derived signs): ṡ = ë + c·ė with ė = Ẋ_d − Ẋ, ë = −Ẍ;
- cascaded SMC (eqs 16-23, derived signs): inner surface with ė_v = −Ẍ (outer command held
  over the instant), outer surface under the cascade's assumption Ẋ = u_outer;

and that the paper's printed signs (u_eq − k·sat(s), eqs 12/14/15/18, and eq. 22's outer law)
violate it on the same samples (every channel, z included), which pins the sign choice. Also:
the controllers' model terms (yaw entry of g⁻¹ is I_z, not the printed 1/I_y), yaw error
wrapping, and integrator timing.
"""

import math

import numpy as np
import pytest

from firmware_sim.core import control, dynamics, gains, smc
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import (
    S_PITCH,
    S_PITCH_RATE,
    S_ROLL,
    S_ROLL_RATE,
    S_VZ,
    S_YAW,
    S_YAW_RATE,
    S_Z,
    STATE_SIZE,
    VehicleState,
)

MODEL = PELICAN.to_vector()
SMC_GAINS = np.ascontiguousarray(
    gains.ControllerGains().to_vector()[control.CG_SMC : control.CG_POSITION]
)
DT = 1.0 / 400.0
SAMPLES = 300
BOUNDARY = 0.05
"""Only samples with |s| above this are checked: inside it sat(s) → 0 and friction may win."""
ALL_CHANNELS = (0, 1, 2, 3)
X_SLOTS = (S_Z, S_ROLL, S_PITCH, S_YAW)
RATE_SLOTS = (S_VZ, S_ROLL_RATE, S_PITCH_RATE, S_YAW_RATE)

REG_C = SMC_GAINS[smc.G_C : smc.G_C + 4]
C_INNER = SMC_GAINS[smc.G_C_INNER : smc.G_C_INNER + 4]
C_OUTER = SMC_GAINS[smc.G_C_OUTER : smc.G_C_OUTER + 4]
K_OUTER = SMC_GAINS[smc.G_K_OUTER : smc.G_K_OUTER + 4]


def sample_cases(seed: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(state, X_d, Ẋ_d): small angles, rates below 1 rad/s, random targets."""
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(SAMPLES):
        x = np.zeros(STATE_SIZE)
        x[0:2] = rng.uniform(-20, 20, 2)
        x[S_Z] = rng.uniform(1.0, 10.0)
        x[3:6] = rng.uniform(-2.0, 2.0, 3)
        x[S_ROLL] = rng.uniform(-0.3, 0.3)
        x[S_PITCH] = rng.uniform(-0.3, 0.3)
        x[S_YAW] = rng.uniform(-math.pi, math.pi)
        x[S_ROLL_RATE : S_YAW_RATE + 1] = rng.uniform(-1.0, 1.0, 3)
        target = np.array(
            [
                x[S_Z] + rng.uniform(-2.0, 2.0),
                rng.uniform(-0.31, 0.31),
                rng.uniform(-0.31, 0.31),
                rng.uniform(-math.pi, math.pi),
            ]
        )
        target_rate = rng.uniform(-1.0, 1.0, 4)
        cases.append((x, target, target_rate))
    return cases


def true_accel(state: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Ẍ = [z̈, φ̈, θ̈, ψ̈] of eqs (1)-(6) under exactly these controls, γ = 0."""
    out = np.zeros(STATE_SIZE)
    dynamics.derivative_one(state, np.ascontiguousarray(controls), 0.0, MODEL, out)
    return out[list(RATE_SLOTS)]


def errors(
    state: np.ndarray, target: np.ndarray, target_rate: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """e = X_d − X (yaw wrapped to (−π, π]) and ė = Ẋ_d − Ẋ, computed in the test."""
    e = target - state[list(X_SLOTS)]
    e[3] = (e[3] + math.pi) % (2 * math.pi) - math.pi
    edot = target_rate - state[list(RATE_SLOTS)]
    return e, edot


def run_smc(
    kind: str, state: np.ndarray, target: np.ndarray, rate: np.ndarray, memory: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Controls (4,) and diagnostics (20,) of one controller call; ``memory`` is not touched."""
    controls = np.empty(4)
    diagnostics = np.empty(smc.DIAGNOSTIC_SIZE)
    function = smc.regular_smc_one if kind == "regular" else smc.cascaded_smc_one
    function(
        state, target, rate, SMC_GAINS, MODEL, DT, memory.copy(), controls, diagnostics,
        np.empty((2, 4)), np.empty((4, 4)),
    )  # fmt: skip
    return controls, diagnostics


def diag(diagnostics: np.ndarray, slot: int) -> np.ndarray:
    return diagnostics[slot : slot + 4]


def check_sign(
    products: np.ndarray, surfaces: np.ndarray, channels: tuple[int, ...]
) -> dict[str, tuple[int, int, float]]:
    """Per channel: how many samples were checked and how many had s·ṡ ≥ 0, worst value."""
    report = {}
    for ch in channels:
        mask = np.abs(surfaces[:, ch]) > BOUNDARY
        bad = products[mask, ch] >= 0.0
        report[smc.CHANNELS[ch]] = (
            int(mask.sum()),
            int(bad.sum()),
            float(products[mask, ch].max()) if mask.any() else math.nan,
        )
    return report


def test_regular_smc_satisfies_sliding_condition_and_paper_sign_violates_it() -> None:
    ours, paper, surfaces = [], [], []
    for state, target, rate in sample_cases(seed=1):
        controls, d = run_smc("regular", state, target, rate, np.zeros(smc.MEMORY_SIZE))
        e, edot = errors(state, target, rate)
        s = edot + REG_C * e
        assert np.allclose(diag(d, smc.D_SURFACE), s, rtol=0, atol=1e-9), (
            f"D_SURFACE {diag(d, smc.D_SURFACE)} vs ė + c·e = {s} from the test, limit 1e-9"
        )
        integral = diag(d, smc.D_INTEGRAL)
        assert np.all(integral == 0.0), f"integral part {integral} with zero memory, expected 0"
        sdot = -true_accel(state, controls) + REG_C * edot
        printed = diag(d, smc.D_EQUIVALENT) - diag(d, smc.D_SWITCHING)  # eq. (15) as printed
        sdot_paper = -true_accel(state, printed) + REG_C * edot
        ours.append(s * sdot)
        paper.append(s * sdot_paper)
        surfaces.append(s)
    surf = np.array(surfaces)
    report = check_sign(np.array(ours), surf, ALL_CHANNELS)
    for name, (checked, bad, worst) in report.items():
        assert checked >= 100, f"{name}: only {checked} samples with |s| > {BOUNDARY}, need 100"
        assert bad == 0, (
            f"regular SMC {name}: s·ṡ ≥ 0 on {bad} of {checked} samples (max s·ṡ {worst:.3e}), "
            "limit: s·ṡ < 0 on all"
        )
    for name, (checked, bad, _) in check_sign(np.array(paper), surf, ALL_CHANNELS).items():
        assert bad == checked, (
            f"paper's printed sign, {name}: s·ṡ > 0 on only {bad} of {checked} samples; "
            "expected the printed −k·sat(s) to violate the sliding condition on every one"
        )


def test_cascaded_inner_surface_satisfies_sliding_condition_and_paper_sign_violates_it() -> None:
    rng = np.random.default_rng(2)
    ours, paper, surfaces = [], [], []
    for state, target, rate in sample_cases(seed=3):
        memory = rng.uniform(-0.5, 0.5, smc.MEMORY_SIZE)  # any memory: the surfaces include it
        controls, d = run_smc("cascaded", state, target, rate, memory)
        s_inner = diag(d, smc.D_SURFACE)
        e_v = s_inner - C_INNER * memory[smc.MEMORY_INNER_INTEGRAL : smc.MEMORY_INNER_INTEGRAL + 4]
        # ṡ_i = ė_v + c_i·e_v, ė_v = u̇_outer − Ẍ with u_outer held over the instant.
        sdot = -true_accel(state, controls) + C_INNER * e_v
        printed = diag(d, smc.D_EQUIVALENT) - diag(d, smc.D_SWITCHING)  # eq. (23) as printed
        sdot_paper = -true_accel(state, printed) + C_INNER * e_v
        ours.append(s_inner * sdot)
        paper.append(s_inner * sdot_paper)
        surfaces.append(s_inner)
    surf = np.array(surfaces)
    for name, (checked, bad, worst) in check_sign(np.array(ours), surf, ALL_CHANNELS).items():
        assert checked >= 100, f"{name}: only {checked} samples with |s_i| > {BOUNDARY}, need 100"
        assert bad == 0, (
            f"cascaded inner {name}: s·ṡ ≥ 0 on {bad} of {checked} samples (max {worst:.3e}), "
            "limit: s·ṡ < 0 on all"
        )
    for name, (checked, bad, _) in check_sign(np.array(paper), surf, ALL_CHANNELS).items():
        assert bad == checked, (
            f"paper's printed inner sign, {name}: s·ṡ > 0 on only {bad} of {checked} samples; "
            "expected a violation on every one"
        )


def test_cascaded_outer_surface_satisfies_sliding_condition() -> None:
    rng = np.random.default_rng(4)
    products, surfaces = [], []
    for state, target, rate in sample_cases(seed=5):
        memory = rng.uniform(-0.5, 0.5, smc.MEMORY_SIZE)
        _, d = run_smc("cascaded", state, target, rate, memory)
        e, _ = errors(state, target, rate)
        s_outer = e + C_OUTER * memory[smc.MEMORY_INTEGRAL : smc.MEMORY_INTEGRAL + 4]
        assert np.allclose(diag(d, smc.D_SURFACE_OUTER), s_outer, rtol=0, atol=1e-9), (
            f"D_SURFACE_OUTER {diag(d, smc.D_SURFACE_OUTER)} vs e + c_o∫e = {s_outer}, limit 1e-9"
        )
        # u_outer recovered from the diagnostics: e_v = s_i − c_i∫e_v and u_outer = e_v + Ẋ.
        e_v = diag(d, smc.D_SURFACE) - C_INNER * memory[smc.MEMORY_INNER_INTEGRAL :]
        u_outer = e_v + state[list(RATE_SLOTS)]
        formula = rate + C_OUTER * e + K_OUTER * np.clip(s_outer, -1.0, 1.0)
        assert np.allclose(u_outer, formula, rtol=0, atol=1e-9), (
            f"u_outer {u_outer} from diagnostics vs Ẋ_d + c_o·e + k_o·sat(s_o) = {formula}"
        )
        sdot = rate - u_outer + C_OUTER * e  # ṡ_o = Ẋ_d − Ẋ + c_o·e with Ẋ = u_outer
        products.append(s_outer * sdot)
        surfaces.append(s_outer)
    for name, (checked, bad, worst) in check_sign(
        np.array(products), np.array(surfaces), ALL_CHANNELS
    ).items():
        assert checked >= 100, f"{name}: only {checked} samples with |s_o| > {BOUNDARY}, need 100"
        assert bad == 0, (
            f"cascaded outer {name}: s·ṡ ≥ 0 on {bad} of {checked} samples (max {worst:.3e})"
        )


@pytest.mark.parametrize("channel", [0, 1, 2, 3])
def test_cascaded_outer_command_points_toward_the_target(channel: int) -> None:
    # At rest with zero memory and Ẋ_d = 0, eq. (22) as printed (u_o = Ẋ − c_o e − k_o sat(s_o))
    # asks for a velocity away from the target; the derived law asks for one toward it.
    state = VehicleState.at_rest((0.0, 0.0, 5.0)).vector[0]
    target = np.array([5.0, 0.0, 0.0, 0.0])
    target[channel] += 0.2
    _, d = run_smc("cascaded", state, target, np.zeros(4), np.zeros(smc.MEMORY_SIZE))
    u_outer = diag(d, smc.D_SURFACE)[channel]  # e_v = u_outer − 0 at rest, zero memory
    e = 0.2
    s_outer = diag(d, smc.D_SURFACE_OUTER)[channel]
    printed = 0.0 - C_OUTER[channel] * e - K_OUTER[channel] * min(max(s_outer, -1.0), 1.0)
    assert u_outer > 0.0, f"{smc.CHANNELS[channel]}: u_outer {u_outer:.4f} for e = +0.2, want > 0"
    product = s_outer * (0.0 - u_outer + C_OUTER[channel] * e)
    assert product < 0.0, (
        f"{smc.CHANNELS[channel]}: derived outer law s·ṡ = {product:.4f}, want < 0"
    )
    assert s_outer * (0.0 - printed + C_OUTER[channel] * e) > 0.0, (
        f"{smc.CHANNELS[channel]}: eq. (22) as printed gives u_o = {printed:.4f}; expected it to "
        "violate s·ṡ < 0"
    )


def test_model_terms_yaw_entry_of_g_inverse_is_iz() -> None:
    state = VehicleState.at_rest((0.0, 0.0, 1.0)).vector[0]
    state[S_ROLL], state[S_PITCH] = 0.2, -0.25
    state[S_ROLL_RATE : S_YAW_RATE + 1] = (0.3, -0.7, 0.9)
    f = np.empty(4)
    g_inverse = np.empty(4)
    smc.model_terms_one(state, MODEL, f, g_inverse)
    p, q, r = 0.3, -0.7, 0.9
    ix, iy, iz, l = PELICAN.inertia_x, PELICAN.inertia_y, PELICAN.inertia_z, PELICAN.arm_length
    assert g_inverse[3] == iz, f"g⁻¹ yaw entry {g_inverse[3]!r}, expected I_z = {iz} (not {iy})"
    want_g = [PELICAN.mass / (math.cos(0.2) * math.cos(-0.25)), ix / l, iy / l, iz]
    want_f = [
        -PELICAN.gravity,
        (iy - iz) / ix * q * r,
        (iz - ix) / iy * p * r,
        (ix - iy) / iz * p * q,
    ]
    assert np.allclose(g_inverse, want_g, rtol=1e-14, atol=0), f"g⁻¹ {g_inverse} vs {want_g}"
    assert np.allclose(f, want_f, rtol=1e-14, atol=1e-15), f"f̃ {f} vs {want_f}"


@pytest.mark.parametrize("kind", ["regular", "cascaded"])
def test_yaw_error_is_wrapped(kind: str) -> None:
    # Heading 3.1 rad, target −3.1 rad: the short way is +0.083 rad, not −6.2 rad.
    state = VehicleState.at_rest((0.0, 0.0, 5.0), yaw=3.1).vector[0]
    target = np.array([5.0, 0.0, 0.0, -3.1])
    controls, d = run_smc(kind, state, target, np.zeros(4), np.zeros(smc.MEMORY_SIZE))
    short = 2 * math.pi - 6.2
    slope = REG_C[3] if kind == "regular" else 1.0  # regular s = c·e; cascaded s_o = e
    slot = smc.D_SURFACE if kind == "regular" else smc.D_SURFACE_OUTER
    surface = diag(d, slot)[3]
    assert abs(surface - slope * short) < 1e-9, (
        f"{kind}: yaw surface {surface:.6f} for a wrapped error of {short:.6f} rad, "
        f"expected {slope * short:.6f}"
    )
    assert controls[3] > 0.0, f"{kind}: yaw control {controls[3]:.4f} N·m, expected > 0 (short way)"


def test_regular_integrator_uses_memory_at_tick_start_then_advances() -> None:
    state = VehicleState.at_rest((0.0, 0.0, 5.0)).vector[0]
    target = np.array([5.5, 0.1, -0.2, 0.3])
    memory = np.array([0.4, -0.1, 0.2, 0.05, 0.0, 0.0, 0.0, 0.0])
    controls = np.empty(4)
    d = np.empty(smc.DIAGNOSTIC_SIZE)
    increment = np.empty((2, 4))
    smc.regular_smc_one(
        state, target, np.zeros(4), SMC_GAINS, MODEL, DT, memory, controls, d, increment,
        np.empty((4, 4)),
    )  # fmt: skip
    advanced = memory + increment.ravel()
    ki = SMC_GAINS[smc.G_KI : smc.G_KI + 4]
    integral = diag(d, smc.D_INTEGRAL)
    assert np.allclose(integral, ki * memory[:4], rtol=1e-15, atol=0), (
        f"integral part {integral} vs k_i·∫e at tick start {ki * memory[:4]}"
    )
    total = diag(d, smc.D_EQUIVALENT) + diag(d, smc.D_SWITCHING) + integral
    assert np.allclose(controls, total, rtol=1e-15, atol=1e-15), f"u {controls} vs parts {total}"
    e = target - np.array([5.0, 0.0, 0.0, 0.0])
    assert np.allclose(advanced[:4], memory[:4] + e * DT, rtol=0, atol=1e-15), (
        f"∫e after the tick {advanced[:4]}, expected {memory[:4] + e * DT} (forward Euler)"
    )
    assert np.all(advanced[4:] == 0.0), f"regular SMC touched the inner integral: {advanced[4:]}"
