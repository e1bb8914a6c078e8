"""Analytic bounds on the motor fault a controller can hold: rotor headroom and switching authority.

A check of every tolerance figure the envelope measures (``gcs_tools.envelope``), from the
model of section 2 alone. After the faults of a scenario have struck, holding the vehicle
level at a steady attitude (as both SMCs try: ψ_d = 0, small φ_d, θ_d) needs zero roll,
pitch and yaw torque, and with eq. (8) that forces every rotor to deliver the same thrust,
T_h = m·g/4 = 2.45 N (the helix adds a centripetal 0.1 m/s², a factor 1.00005: ignored). So a
faulty rotor must be *commanded* faster, by a demand factor D = Ω_cmd²/Ω_h² − 1:

- speed loss f (Ω ← (1 − f)Ω): D = (1 − f)⁻² − 1;
- thrust-effectiveness loss f: D = (1 − f)⁻¹ − 1.

**Headroom bound** (any controller that holds yaw): the commanded speed Ω_h·√(1 + D) must not
exceed Ω_max = 523 rad/s, with Ω_h = 212.6 rad/s the hover speed: f ≤ 1 − Ω_h/Ω_max = 59.35 %
for a speed loss (one motor, two, or the all-motor supply drop alike), f ≤ 1 − (Ω_h/Ω_max)² =
83.5 % for a thrust loss. Ω_min = 125 rad/s does not bind (no rotor is commanded below Ω_h)
and neither does the 15.7 N collective bound (the rotors deliver m·g = 9.8 N; it limits the
climb acceleration to 5.9 m/s², not the fault).

**Authority bound**: the controllers cannot measure the fault, so the extra command must come
from their robust parts. Through eq. (8), the commands the controller must add are, per
channel, ΔU1 = T_h·ΣD_i, ΔU2 = T_h·(D_4 − D_2), ΔU3 = T_h·(D_3 − D_1) and ΔU4 = Q_h·(D_1 −
D_2 + D_3 − D_4) with Q_h = (d/b)·T_h the hover reaction torque. The bound is the largest f
with |ΔU_ch| ≤ A_ch on every channel, A being the steady command the controller can add
(control units: N, or N·m for yaw):

- regular SMC (eq. 15): A = k, its switching gain. Its integrator k_i∫e (k_i = 2) could in
  principle supply any steady command, but slowly (2 N per rad·s of accumulated error): beyond
  k the attitude error grows at l·(ΔU − k)/I_x ≈ 30 rad/s² per newton of excess and the
  vehicle tilts past recovery before the integral has caught up. So the bound counts k alone;
  the measured envelope sits a few percent above it (what the integrator adds).
- cascaded SMC (eq. 23): A = k_inner + g⁻¹·c_inner·k_outer, the inner switching gain plus the
  inner loop's proportional part g⁻¹c_inner·e_v at the velocity error the saturated outer loop
  asks for at zero position error (e_v = k_outer; g⁻¹ = m, I_x/l, I_y/l, I_z). With a standing
  position or angle error the outer loop asks for more, so this too is a bound the measured
  envelope may exceed; in practice the headroom binds first.

Must not import: ``firmware_sim`` beyond ``core``; no matplotlib, no pymavlink.
"""

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.gains import ControllerGains
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.model import PELICAN, QuadrotorModel
from firmware_sim.core.smc import CHANNELS
from gcs_tools.envelope import ALL_MOTORS, FAULT_MODELS, Scenario

SCAN_STEP = 1e-5
"""Resolution of the bound scans over f in [0, 1]."""


def demand_factor(fault_model: str, loss: FloatArray | float) -> FloatArray:
    """D = Ω_cmd²/Ω_h² − 1 that lets a rotor with ``loss`` deliver its hover thrust (inf at 1)."""
    if fault_model not in FAULT_MODELS:
        raise ConfigError(f"fault model {fault_model!r} is not one of {', '.join(FAULT_MODELS)}")
    remaining = 1.0 - np.asarray(loss, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        if fault_model == "speed":
            return np.asarray(1.0 / (remaining * remaining) - 1.0)
        return np.asarray(1.0 / remaining - 1.0)


def hover_thrust(model: QuadrotorModel = PELICAN) -> float:
    """T_h: each rotor's share of m·g, N."""
    return model.mass * model.gravity / MOTOR_COUNT


def channel_demand(
    losses: FloatArray, fault_model: str, model: QuadrotorModel = PELICAN
) -> tuple[FloatArray, FloatArray]:
    """For per-motor losses (..., 4): |ΔU| per channel z, φ, θ, ψ (..., 4) in N, N, N, N·m
    that the controller must add, and the largest commanded speed (...,) in rad/s."""
    demand = demand_factor(fault_model, losses)
    thrust = hover_thrust(model)
    torque = thrust * model.drag_factor / model.thrust_factor
    d1, d2, d3, d4 = (demand[..., i] for i in range(MOTOR_COUNT))
    with np.errstate(invalid="ignore"):  # inf − inf at a total loss: NaN, never covered
        extra = np.stack(
            [
                thrust * (d1 + d2 + d3 + d4),
                thrust * np.abs(d4 - d2),
                thrust * np.abs(d3 - d1),
                torque * np.abs(d1 - d2 + d3 - d4),
            ],
            axis=-1,
        )
    speed = model.hover_motor_speed() * np.sqrt(1.0 + demand.max(axis=-1))
    return extra, np.asarray(speed)


def steady_authority(gains: ControllerGains, model: QuadrotorModel = PELICAN) -> FloatArray:
    """(4,) A per channel z, φ, θ, ψ: the steady command the controller can add (docstring)."""
    if gains.controller == "regular":
        return np.asarray(gains.regular.k, dtype=np.float64)
    inverse_input_gain = np.array(
        [
            model.mass,
            model.inertia_x / model.arm_length,
            model.inertia_y / model.arm_length,
            model.inertia_z,
        ]
    )
    cascaded = gains.cascaded
    return np.asarray(
        np.asarray(cascaded.k_inner)
        + inverse_input_gain * np.asarray(cascaded.c_inner) * np.asarray(cascaded.k_outer)
    )


def final_losses(scenario: Scenario, magnitudes: FloatArray) -> FloatArray:
    """(n, 4) per-motor losses once every fault of ``scenario`` has struck, at searched
    magnitudes (n,); a supply drop counts on every motor."""
    losses = np.zeros((magnitudes.size, MOTOR_COUNT))
    for part in scenario.parts:
        value = magnitudes if part.fixed is None else np.full(magnitudes.size, part.fixed)
        for motor in part.motors if part.motors != ALL_MOTORS else ALL_MOTORS:
            # Two faults on one rotor compound: remaining fractions multiply (not used by the
            # paper's scenarios, whose parts hit distinct motors).
            losses[:, motor - 1] = 1.0 - (1.0 - losses[:, motor - 1]) * (1.0 - value)
    return losses


@dataclass(frozen=True)
class Bound:
    """The two bounds of a scenario for one gain set and fault model."""

    headroom: float | None
    """Largest f whose commanded speeds stay at or under Ω_max (None: not even f = 0)."""
    authority: float | None
    """Largest f whose per-channel demand the controller's authority covers (None: not at
    f = 0)."""
    binding: str
    """What runs out first: a channel's authority (``z``, ``roll``, ``pitch``, ``yaw``) or the
    rotors' ``headroom``."""

    @property
    def limit(self) -> float | None:
        """The smaller of the two bounds (None if either is None)."""
        if self.headroom is None or self.authority is None:
            return None
        return min(self.headroom, self.authority)


def _largest(ok: npt.NDArray[np.bool_], magnitudes: FloatArray) -> float | None:
    """Largest magnitude of the leading run of True (None when the first is False)."""
    if not ok[0]:
        return None
    failing = np.flatnonzero(~ok)
    return float(magnitudes[failing[0] - 1] if failing.size else magnitudes[-1])


def scenario_bound(
    scenario: Scenario,
    fault_model: str,
    gains: ControllerGains,
    model: QuadrotorModel = PELICAN,
) -> Bound:
    """Headroom and authority bounds of ``scenario`` (see the module docstring)."""
    magnitudes = np.arange(0.0, 1.0 + SCAN_STEP / 2, SCAN_STEP)
    extra, speed = channel_demand(final_losses(scenario, magnitudes), fault_model, model)
    headroom_ok = np.asarray(speed <= model.motor_speed_max * (1.0 + 1e-12))
    covered = np.asarray(extra <= steady_authority(gains, model))  # NaN (f = 1) is not covered
    headroom = _largest(headroom_ok, magnitudes)
    authority = _largest(np.asarray(covered.all(axis=1)), magnitudes)
    if authority is not None and (headroom is None or authority < headroom):
        first_short = min(round(authority / SCAN_STEP) + 1, magnitudes.size - 1)
        binding = CHANNELS[int(np.flatnonzero(~covered[first_short])[0])]
    elif authority is None:
        binding = CHANNELS[int(np.flatnonzero(~covered[0])[0])]
    else:
        binding = "headroom"
    return Bound(headroom, authority, binding)


def single_motor_bound(
    authority: float, fault_model: str, model: QuadrotorModel = PELICAN
) -> float:
    """Closed form for one motor on a roll or pitch axis with authority A:
    f = 1 − 1/√(1 + A/T_h) (speed) or 1 − 1/(1 + A/T_h) (thrust)."""
    ratio = 1.0 + authority / hover_thrust(model)
    return 1.0 - (1.0 / math.sqrt(ratio) if fault_model == "speed" else 1.0 / ratio)
