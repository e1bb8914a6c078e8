"""The one place that converts between the core's frames and MAVLink's.

What it is for: the core flies the paper's world frame with z up (eqs 1-6); MAVLink speaks NED
positions and velocities, FRD attitudes, and latitude, longitude and altitude around a home.
Telemetry and command handlers call these functions and nothing else converts frames.

Must not import: anything of the project but ``firmware_sim.core``, and no third-party package
but numpy (this module does not even need pymavlink).

Frames
------
The paper fixes only "z up". We fix the horizontal axes as **NWU** (x North, y West, z Up), the
body frame as **FLU** (x forward, y left, z up), and the attitude as Z-Y-X Euler angles: the
body-to-world rotation is R = Rz(ψ)·Ry(θ)·Rx(φ), roll φ about forward, pitch θ about left, yaw ψ
about up, counter-clockwise from North seen from above. This is the reading of eqs (1)-(3):
the third column of R, the thrust direction, is

    R·e_z = (cψ sθ cφ + sψ sφ,  sψ sθ cφ − cψ sφ,  cθ cφ),

exactly the brackets of eqs (1), (2) and (3). So at ψ = 0 a positive θ tilts the thrust towards
+x (North, forward): it accelerates forward, which means nose down; a positive φ tilts it
towards −y (East, right): right wing down. At ψ = +π/2 a positive θ accelerates towards +y:
the vehicle faces West.

MAVLink uses NED (x North, y East, z Down) and FRD (x forward, y right, z down), with the same
Z-Y-X order. Both changes of axes are the one matrix T = diag(1, −1, −1), which is Rx(π), a
proper rotation: NED = T·NWU and FRD = T·FLU. Hence

    positions, velocities:  NED = T·p = (x, −y, −z)
    attitude:               R_frd→ned = T·R·T

and conjugating each factor by T (write the matrices out, or note T is a half turn about x):

    T·Rx(φ)·T = Rx(φ),    T·Ry(θ)·T = Ry(−θ),    T·Rz(ψ)·T = Rz(−ψ),

so T·R·T = Rz(−ψ)·Ry(−θ)·Rx(φ): the MAVLink Euler angles are

    roll = φ,   pitch = −θ,   yaw = −ψ wrapped to (−π, π]

(yaw is the heading, clockwise from North). A positive paper pitch is therefore a negative
MAVLink pitch, nose down, as the acceleration of eq. (1) says; roll keeps its sign (right wing
down is positive in both); facing West is ψ = +π/2, MAVLink yaw −π/2, heading 270°.

Rates: the paper's model integrates the Euler-angle rates (φ̇, θ̇, ψ̇), so they map like the
angles: rollspeed = φ̇, pitchspeed = −θ̇, yawspeed = −ψ̇. MAVLink's ATTITUDE rates are body
rates (p, q, r); they differ from the Euler-angle rates by terms of order θ·ψ̇ and φ·θ̇, and at
the small angles the emulator flies (a few degrees) they are equal to within those few percent,
so we send the Euler-angle rates as body rates.

Geodetic
--------
Local NED offsets from a home (latitude and longitude in degrees, altitude in metres above mean
sea level) become latitude, longitude and altitude by a flat-earth (equirectangular)
approximation on a sphere of radius 6378137 m:

    lat = lat₀ + n / R,   lon = lon₀ + e / (R cos φ_m),   alt = alt₀ − d,

with the longitude scale taken at the mean latitude φ_m = (lat₀ + lat)/2 of home and point (as
ArduPilot's ``Location`` does), which halves the error of scaling at home's latitude and still
inverts exactly (n gives lat first, then φ_m is known). Against the exact local tangent plane on
the same sphere the horizontal error is d²·tan(lat₀)/(2R) at a distance d from home (measured):
at 45° latitude 0.8 mm at 100 m, 7 mm at 300 m, 2 cm at 500 m; nothing at the equator, 12 mm at
300 m at 60°. The altitude ignores the tangent plane's curvature drop d²/(2R) (0.8 mm at 100 m,
7 mm at 300 m). So it is good to a centimetre over the few hundred metres the emulator flies at
mid latitudes, not better; autopilots' local frames differ from each other by the same order
(PX4 uses an azimuthal equidistant projection), far below anything a ground station displays,
and the two directions here are exact inverses of each other.

MAVLink's integer encodings (degE7, mm, cm/s, cdeg) are separate helpers so that the floating
point conversions above stay exact and the rounding happens once, at the wire.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError, FcsimError

EARTH_RADIUS_M = 6378137.0
"""m: radius of the sphere of the flat-earth approximation (the WGS-84 equatorial radius)."""

_NWU_TO_NED: FloatArray = np.array([1.0, -1.0, -1.0])
"""T = diag(1, −1, −1): NED = T·NWU and NWU = T·NED (T is its own inverse)."""

_INT16_MAX = 32767
_INT32_MAX = 2147483647
_TWO_PI = 2.0 * math.pi


class FrameValueError(FcsimError, ValueError):
    """A value handed to a frame conversion has the wrong shape or is not finite; says which."""


class InvalidHomeError(ConfigError):
    """A home position is not a finite latitude, longitude and altitude; says which and why."""


@dataclass(frozen=True)
class Home:
    """The origin of the local frame: where NED (0, 0, 0) and world (0, 0, 0) are on the Earth."""

    lat_deg: float
    """Latitude, degrees North, strictly between −90 and 90 (the longitude scale needs cos > 0)."""
    lon_deg: float
    """Longitude, degrees East, in [−180, 180]."""
    alt_m: float
    """Altitude of the world frame's z = 0, metres above mean sea level."""

    def __post_init__(self) -> None:
        values = (self.lat_deg, self.lon_deg, self.alt_m)
        if not all(math.isfinite(v) for v in values):
            raise InvalidHomeError(f"home {values} must be finite latitude, longitude, altitude")
        if not -90.0 < self.lat_deg < 90.0:
            raise InvalidHomeError(
                f"home latitude {self.lat_deg}° must be strictly between -90° and 90°"
            )
        if not -180.0 <= self.lon_deg <= 180.0:
            raise InvalidHomeError(f"home longitude {self.lon_deg}° must be in [-180°, 180°]")


def _vector3(value: npt.ArrayLike, name: str) -> FloatArray:
    """``value`` as float64 with a last axis of 3: (3,) for one vehicle, (B, 3) for a batch."""
    array = np.asarray(value, dtype=np.float64)
    if array.ndim not in (1, 2) or array.shape[-1] != 3:
        raise FrameValueError(f"{name} must have shape (3,) or (B, 3), got {array.shape}")
    return array


def _finite(value: float, name: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise FrameValueError(f"{name} must be finite, got {number}")
    return number


def wrap_pi(angle: float) -> float:
    """``angle`` (rad) wrapped to (−π, π]."""
    # math.remainder is exact and lands in [−π, π]; the one value outside the interval is −π.
    wrapped = math.remainder(angle, _TWO_PI)
    return math.pi if wrapped <= -math.pi else wrapped


def _wrap_180(angle_deg: float) -> float:
    """``angle_deg`` wrapped to (−180, 180]."""
    wrapped = math.remainder(angle_deg, 360.0)
    return 180.0 if wrapped <= -180.0 else wrapped


# --- positions and velocities ---------------------------------------------------------------


def ned_from_world(position: npt.ArrayLike) -> FloatArray:
    """NED (north, east, down) of a world NWU vector (x North, y West, z Up): (x, −y, −z).

    Works for positions (m) and velocities (m/s) alike; shape (3,) or (B, 3), returns a new
    array of the same shape.
    """
    ned: FloatArray = _vector3(position, "world vector") * _NWU_TO_NED
    return ned


def world_from_ned(ned: npt.ArrayLike) -> FloatArray:
    """World NWU vector (x North, y West, z Up) of an NED one: (n, −e, −d). Inverse of
    :func:`ned_from_world`; shape (3,) or (B, 3)."""
    world: FloatArray = _vector3(ned, "NED vector") * _NWU_TO_NED
    return world


# --- attitude -------------------------------------------------------------------------------


def frd_attitude(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """MAVLink (NED/FRD) roll, pitch, yaw (rad) of the paper's φ, θ, ψ: (φ, −θ, −ψ wrapped).

    Yaw comes back in (−π, π], clockwise from North.
    """
    return float(roll), -float(pitch), wrap_pi(-float(yaw))


def world_attitude_from_frd(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """The paper's φ, θ, ψ (rad) of MAVLink roll, pitch, yaw: (roll, −pitch, −yaw wrapped).

    ψ comes back in (−π, π], counter-clockwise from North. Inverse of :func:`frd_attitude`.
    """
    return float(roll), -float(pitch), wrap_pi(-float(yaw))


def frd_rates(roll_rate: float, pitch_rate: float, yaw_rate: float) -> tuple[float, float, float]:
    """MAVLink rollspeed, pitchspeed, yawspeed (rad/s) of the paper's φ̇, θ̇, ψ̇: (φ̇, −θ̇, −ψ̇).

    These are Euler-angle rates; at the small angles flown they equal body rates (module doc).
    """
    return float(roll_rate), -float(pitch_rate), -float(yaw_rate)


def world_rates_from_frd(
    rollspeed: float, pitchspeed: float, yawspeed: float
) -> tuple[float, float, float]:
    """The paper's φ̇, θ̇, ψ̇ (rad/s) of MAVLink rates. Inverse of :func:`frd_rates`."""
    return float(rollspeed), -float(pitchspeed), -float(yawspeed)


def heading_cdeg(yaw_frd: float) -> int:
    """MAVLink heading in centidegrees, 0..35999, of an FRD yaw (rad, clockwise from North).

    This is the ``hdg`` of GLOBAL_POSITION_INT and VFR_HUD (as cdeg): yaw −π/2 is 27000.
    """
    degrees = math.degrees(_finite(yaw_frd, "yaw")) % 360.0
    # Rounding 359.996° gives 36000, which is North again.
    return round(degrees * 100.0) % 36000


# --- geodetic -------------------------------------------------------------------------------


def global_from_ned(home: Home, ned: npt.ArrayLike) -> tuple[float, float, float]:
    """(latitude °, longitude °, altitude m AMSL) of an NED offset (m) from ``home``.

    Flat earth on a sphere of radius :data:`EARTH_RADIUS_M`, longitude scaled at the mean
    latitude (module doc). Longitude is wrapped to (−180, 180].
    """
    north, east, down = (float(v) for v in _vector3(ned, "NED offset").reshape(3))
    lat_deg = home.lat_deg + math.degrees(north / EARTH_RADIUS_M)
    scale = math.cos(math.radians(0.5 * (home.lat_deg + lat_deg)))
    lon_deg = _wrap_180(home.lon_deg + math.degrees(east / (EARTH_RADIUS_M * scale)))
    return lat_deg, lon_deg, home.alt_m - down


def ned_from_global(home: Home, lat_deg: float, lon_deg: float, alt_m: float) -> FloatArray:
    """NED offset (m), shape (3,), of a latitude °, longitude °, altitude m AMSL from ``home``.

    Inverse of :func:`global_from_ned`; a longitude across the antimeridian from home is taken
    the short way round.
    """
    lat = _finite(lat_deg, "latitude")
    lon = _finite(lon_deg, "longitude")
    alt = _finite(alt_m, "altitude")
    north = math.radians(lat - home.lat_deg) * EARTH_RADIUS_M
    scale = math.cos(math.radians(0.5 * (home.lat_deg + lat)))
    east = math.radians(_wrap_180(lon - home.lon_deg)) * EARTH_RADIUS_M * scale
    return np.array([north, east, home.alt_m - alt])


# --- MAVLink integer encodings --------------------------------------------------------------


def _clamp(value: int, limit: int) -> int:
    return max(-limit, min(limit, value))


def deg_e7(deg: float) -> int:
    """Degrees as MAVLink degE7 (int32), rounded to the nearest 1e-7° (about 1.1 cm)."""
    return _clamp(round(_finite(deg, "angle in degrees") * 1e7), _INT32_MAX)


def deg_from_e7(value: int) -> float:
    """Degrees of a MAVLink degE7 integer."""
    return value * 1e-7


def mm_from_m(metres: float) -> int:
    """Metres as MAVLink millimetres (int32), rounded, saturated to the int32 range."""
    return _clamp(round(_finite(metres, "length in metres") * 1000.0), _INT32_MAX)


def m_from_mm(value: int) -> float:
    """Metres of MAVLink millimetres."""
    return value * 1e-3


def cm_s_from_m_s(speed: float) -> int:
    """m/s as MAVLink cm/s (int16, as in GLOBAL_POSITION_INT), rounded and saturated at
    ±327.67 m/s so that a runaway simulation cannot make packing fail."""
    return _clamp(round(_finite(speed, "speed in m/s") * 100.0), _INT16_MAX)


def m_s_from_cm_s(value: int) -> float:
    """m/s of MAVLink cm/s."""
    return value * 1e-2
