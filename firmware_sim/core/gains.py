"""Controller gains as named dataclasses, and the paper's tuned sets as presets.

Table 2 holds the gains the ESA found on the healthy vehicle, Table 6 those found with a fault
on motor 1 (section 5.2); both tables give the regular and the cascaded controller. k_i = 2 on
all four channels (section 3.2). The position loop uses k_p = 2, k_d = 3 and limits the desired
roll and pitch to ±0.31 rad (section 5.1).

Must not import: anything of the project outside ``firmware_sim.core``.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.control import (
    CG_ANTI_WINDUP,
    CG_KIND,
    CG_POSITION,
    CG_SMC,
    CONTROLLER_GAIN_SIZE,
    CONTROLLER_KINDS,
)
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.guidance import G_POSITION_KD, G_POSITION_KP, G_TILT_MAX
from firmware_sim.core.smc import (
    G_C,
    G_C_INNER,
    G_C_OUTER,
    G_K,
    G_K_INNER,
    G_K_OUTER,
    G_KI,
)

Channels = tuple[float, float, float, float]
"""One value per channel, in the order z, φ, θ, ψ."""


@dataclass(frozen=True)
class RegularSmcGains:
    """Eq. (15): surface slope c (1/s), switching gain k and integrator gain k_i (control
    units: N for z, φ, θ; N·m for ψ; per unit of s, resp. of ∫e)."""

    c: Channels
    k: Channels
    ki: Channels = (2.0, 2.0, 2.0, 2.0)


@dataclass(frozen=True)
class CascadedSmcGains:
    """Eqs (16)-(23): inner (velocity) and outer (position/angle) slopes c and gains k."""

    c_inner: Channels
    k_inner: Channels
    c_outer: Channels
    k_outer: Channels


@dataclass(frozen=True)
class PositionGains:
    """Eq. (37) PD gains per axis x, y, z and the tilt limit of the desired roll and pitch."""

    kp: tuple[float, float, float] = (2.0, 2.0, 2.0)
    kd: tuple[float, float, float] = (3.0, 3.0, 3.0)
    tilt_max: float = 0.31
    """rad: ±18°, the Pelican's attitude envelope."""


TABLE2_REGULAR = RegularSmcGains(c=(16.56, 6.84, 8.14, 4.37), k=(155.5, 0.916, 7.86, 2.68))
TABLE2_CASCADED = CascadedSmcGains(
    c_inner=(16.0, 10.0, 11.0, 7.0),
    k_inner=(15.0, 13.0, 13.0, 10.0),
    c_outer=(26.0, 7.0, 1.0, 3.0),
    k_outer=(4.0, 4.0, 4.0, 1.0),
)
TABLE6_REGULAR = RegularSmcGains(
    c=(6.2161, 14.3027, 7.8565, 2.2437), k=(177.3498, 2.1076, 9.9953, 1.3583)
)
TABLE6_CASCADED = CascadedSmcGains(
    c_inner=(17.1833, 12.3679, 10.1933, 5.9480),
    k_inner=(1.1050, 11.0206, 11.5236, 8.0855),
    c_outer=(24.4676, 14.9194, 2.9162, 2.7811),
    k_outer=(1.5966, 1.0052, 2.5191, 3.0196),
)


@dataclass(frozen=True)
class ControllerGains:
    """Everything the controller tick reads: which SMC, both SMCs' gains, the position loop."""

    controller: str = "cascaded"
    """``regular`` or ``cascaded``."""
    regular: RegularSmcGains = TABLE2_REGULAR
    cascaded: CascadedSmcGains = TABLE2_CASCADED
    position: PositionGains = field(default_factory=PositionGains)
    anti_windup: bool = True
    """Hold integrals while the mixer cannot deliver a channel (``control``); False runs them
    free, as the paper does."""

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLER_KINDS:
            raise ConfigError(
                f"controller {self.controller!r} is not one of {', '.join(CONTROLLER_KINDS)}"
            )

    def with_controller(self, controller: str) -> "ControllerGains":
        """The same gains with another SMC selected."""
        return replace(self, controller=controller)

    def to_vector(self) -> FloatArray:
        """The (36,) vector the controller kernel reads."""
        vector = np.zeros(CONTROLLER_GAIN_SIZE)
        vector[CG_KIND] = CONTROLLER_KINDS[self.controller]
        vector[CG_ANTI_WINDUP] = 1.0 if self.anti_windup else 0.0
        smc = vector[CG_SMC:CG_POSITION]
        smc[G_C : G_C + 4] = self.regular.c
        smc[G_K : G_K + 4] = self.regular.k
        smc[G_KI : G_KI + 4] = self.regular.ki
        smc[G_C_INNER : G_C_INNER + 4] = self.cascaded.c_inner
        smc[G_K_INNER : G_K_INNER + 4] = self.cascaded.k_inner
        smc[G_C_OUTER : G_C_OUTER + 4] = self.cascaded.c_outer
        smc[G_K_OUTER : G_K_OUTER + 4] = self.cascaded.k_outer
        position = vector[CG_POSITION:]
        position[G_POSITION_KP : G_POSITION_KP + 3] = self.position.kp
        position[G_POSITION_KD : G_POSITION_KD + 3] = self.position.kd
        position[G_TILT_MAX] = self.position.tilt_max
        return vector


PRESETS: dict[str, ControllerGains] = {
    "table2": ControllerGains(regular=TABLE2_REGULAR, cascaded=TABLE2_CASCADED),
    "table6": ControllerGains(regular=TABLE6_REGULAR, cascaded=TABLE6_CASCADED),
}
"""Named gain sets: ``table2`` (tuned fault-free) and ``table6`` (tuned under a fault)."""


def preset(name: str, controller: str = "cascaded") -> ControllerGains:
    """The named preset with ``controller`` selected; ConfigError names a bad name."""
    try:
        return PRESETS[name].with_controller(controller)
    except KeyError:
        raise ConfigError(f"gain preset {name!r} is not one of {', '.join(PRESETS)}") from None


def stack(gains: list[ControllerGains]) -> FloatArray:
    """(B, 36) gain vectors of B gain sets, for batch simulation."""
    return np.stack([g.to_vector() for g in gains])
