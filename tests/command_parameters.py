"""Bad values for the parameters a command declares (``firmware_sim.mavlink.arguments``), as
the unit and protocol tests of the command validator send them, and how the vehicle's reasons
show a value."""

from __future__ import annotations

import math

import numpy as np

from firmware_sim.mavlink.arguments import Choice, Coordinate, Integer, Kind

NON_FINITE = (math.nan, math.inf, -math.inf)


def float32_beyond(limit: int, direction: int) -> float:
    """The float32 nearest ``limit`` that is at least 1 beyond it (``direction`` ±1): a float
    param can carry it, and rounding to the nearest integer cannot bring it back into range."""
    value = np.float32(limit + direction)  # exact, but near ±2^31 float32 rounds back to ±2^31
    while (float(value) - limit) * direction < 1:
        value = np.nextafter(value, np.float32(direction * np.inf))
    return float(value)


def bad_values(kind: Kind) -> list[float]:
    """What a parameter of ``kind`` must refuse: NaN, ±Inf, and just beyond its range."""
    values = list(NON_FINITE)
    if isinstance(kind, Integer):
        values += [float32_beyond(kind.low, -1), float32_beyond(kind.high, 1)]
    elif isinstance(kind, Choice):
        values += [min(kind.values) - 1.0, max(kind.values) + 1.0, 0.5]
    elif isinstance(kind, Coordinate):
        values += [kind.limit_deg + 1.0, -kind.limit_deg - 1.0]
    return values


def shown_value(value: float) -> str:
    """How a reason shows a value: an integral one as an integer, else 9 significant digits
    (nan, inf, -inf, 0.5)."""
    if math.isfinite(value) and value.is_integer():
        return str(int(value))
    return f"{value:.9g}"
