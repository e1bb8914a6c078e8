"""Where the vehicles of a swarm start relative to each other: a line of homes.

``--offset-line BEARING,METRES`` (as ArduPilot SITL's ``--auto-offset-line``) puts instance i
at i·METRES from the first, along the bearing. Bearings are degrees clockwise from North, as on
a map; offsets are in the core's world frame, NWU (x North, y West, z Up;
``firmware_sim.mavlink.frames``), so a bearing of 0 is +x and a bearing of 90 (East) is −y.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError


def parse_offset_line(text: str) -> tuple[float, float]:
    """``"BEARING,METRES"`` -> (bearing in degrees clockwise from North, spacing in metres).

    Both must be finite and the spacing >= 0; ConfigError (a ValueError) names the text
    otherwise."""
    parts = text.split(",")
    if len(parts) != 2:
        raise ConfigError(
            f"offset line {text!r} is not BEARING,METRES (degrees clockwise from North, "
            "metres between vehicles, e.g. 90,5)"
        )
    try:
        bearing, spacing = float(parts[0]), float(parts[1])
    except ValueError:
        raise ConfigError(f"offset line {text!r}: BEARING and METRES must be numbers") from None
    if not (math.isfinite(bearing) and math.isfinite(spacing)):
        raise ConfigError(f"offset line {text!r}: BEARING and METRES must be finite")
    if spacing < 0.0:
        raise ConfigError(f"offset line {text!r}: METRES {spacing:g} must be >= 0")
    return bearing, spacing


def offset_line(count: int, bearing_deg: float, spacing_m: float) -> FloatArray:
    """(count, 3) world-frame (NWU) offsets: instance i at i·spacing along the bearing, z = 0."""
    if count < 0:
        raise ConfigError(f"offset line of {count} vehicles: the count must be >= 0")
    bearing = math.radians(bearing_deg)
    distance = np.arange(count, dtype=np.float64) * spacing_m
    offsets = np.zeros((count, 3))
    offsets[:, 0] = distance * math.cos(bearing)  # North component
    offsets[:, 1] = -distance * math.sin(bearing)  # West is +y, so East is −y
    return offsets
