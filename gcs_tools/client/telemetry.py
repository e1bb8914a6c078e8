"""Telemetry, the client's ``vehicle.telemetry``: the newest state the vehicle reports, and
waits on it.

What it is for: :class:`TelemetryPlugin` keeps a :class:`Telemetry` snapshot of the newest
HEARTBEAT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED and ATTITUDE (updated by the link's reader
as they arrive, streams the vehicle sends without being asked), and waits until it shows
something: an altitude, a mode, disarmed, or any condition. The vehicle's STATUSTEXT are read
here too. The other concerns use these waits (an arm is confirmed by an armed HEARTBEAT).

Must not import: ``firmware_sim``; another concern module of this package.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.client.link import Link, Message, StatusText, enum_name
from gcs_tools.errors import GcsUsageError
from gcs_tools.vocabulary import MODES, mode_name


def mode_number(name: str) -> int:
    """The ArduCopter custom-mode number of mode ``name`` (case-insensitive); GcsUsageError
    naming it and the modes there are."""
    number = MODES.get(name.strip().upper())
    if number is None:
        raise GcsUsageError(f"mode {name!r} unknown; modes are {', '.join(MODES)}")
    return number


@dataclass(frozen=True)
class Telemetry:
    """The newest of each telemetry message the vehicle sent. NaN until the first arrived."""

    armed: bool = False
    """HEARTBEAT base_mode has MAV_MODE_FLAG_SAFETY_ARMED."""
    custom_mode: int = -1
    """HEARTBEAT custom_mode (ArduCopter numbers); -1 before the first HEARTBEAT."""
    mode: str = ""
    """Name of ``custom_mode`` (``GUIDED``), or ``MODE<n>`` for a number this client lacks."""
    system_status: str = ""
    """HEARTBEAT system_status as the MAV_STATE name without its prefix (``STANDBY``)."""
    heartbeats: int = 0
    """Vehicle HEARTBEATs received so far."""
    vehicle_type: str = ""
    """HEARTBEAT type as the MAV_TYPE name without its prefix (``QUADROTOR``)."""
    autopilot: str = ""
    """HEARTBEAT autopilot as the MAV_AUTOPILOT name without its prefix (``ARDUPILOTMEGA``)."""
    time_boot_ms: int = 0
    """Vehicle time of the newest GLOBAL_POSITION_INT, LOCAL_POSITION_NED or ATTITUDE."""
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan
    """GLOBAL_POSITION_INT altitude above mean sea level, m."""
    relative_alt_m: float = math.nan
    """GLOBAL_POSITION_INT altitude above home, m."""
    north_m: float = math.nan
    east_m: float = math.nan
    down_m: float = math.nan
    """LOCAL_POSITION_NED position relative to home, m."""
    vn_m_s: float = math.nan
    ve_m_s: float = math.nan
    vd_m_s: float = math.nan
    """LOCAL_POSITION_NED velocity, m/s."""
    roll_rad: float = math.nan
    pitch_rad: float = math.nan
    yaw_rad: float = math.nan
    """ATTITUDE, FRD body frame, rad."""

    def summary(self) -> str:
        """One line for a person: mode, arming, altitude, position, attitude."""
        return (
            f"{self.mode or '?'} {'ARMED' if self.armed else 'disarmed'} "
            f"{self.system_status or '?'} alt {self.relative_alt_m:.2f} m "
            f"lat {self.lat_deg:.7f} lon {self.lon_deg:.7f} "
            f"NED {self.north_m:.2f} {self.east_m:.2f} {self.down_m:.2f} m "
            f"rpy {math.degrees(self.roll_rad):.1f} {math.degrees(self.pitch_rad):.1f} "
            f"{math.degrees(self.yaw_rad):.1f} deg"
        )


class TelemetryPlugin:
    """The vehicle's telemetry (``vehicle.telemetry``): the newest snapshot, waits on it, and
    the vehicle's STATUSTEXT."""

    def __init__(self, link: Link) -> None:
        """Observe the telemetry messages of ``link`` (before it starts)."""
        self._link = link
        self._latest = Telemetry()
        link.observe(
            {"HEARTBEAT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE"}, self._update
        )

    def latest(self) -> Telemetry:
        """The newest telemetry snapshot (HEARTBEAT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED,
        ATTITUDE); NaN fields until their message arrived."""
        return self._latest

    def statustexts(self, after: int = 0) -> list[StatusText]:
        """The vehicle's recent STATUSTEXT numbered above ``after``, oldest first (the last
        few hundred are kept)."""
        return self._link.texts_since(after)

    def wait_for(
        self, predicate: Callable[[Telemetry], bool], what: str, timeout_s: float | None = None
    ) -> Telemetry:
        """Wait until ``predicate(snapshot)`` holds and return that snapshot; GcsTimeoutError
        naming ``what`` and the last snapshot after ``timeout_s`` seconds."""
        self._link.wait_until(
            lambda: predicate(self._latest),
            what,
            timeout_s,
            lambda: f"last telemetry: {self._latest.summary()}",
        )
        return self._latest

    def wait_altitude(
        self, altitude_m: float, tolerance: float = 0.3, timeout_s: float | None = None
    ) -> Telemetry:
        """Wait until the altitude above home is within ``tolerance`` m of ``altitude_m`` m;
        GcsTimeoutError after ``timeout_s`` seconds."""
        return self.wait_for(
            lambda t: abs(t.relative_alt_m - altitude_m) <= tolerance,
            f"altitude {altitude_m:g} ± {tolerance:g} m above home",
            timeout_s,
        )

    def wait_disarmed(self, timeout_s: float | None = None) -> Telemetry:
        """Wait for a HEARTBEAT that says disarmed; GcsTimeoutError after ``timeout_s`` s."""
        return self.wait_for(lambda t: not t.armed, "a disarmed HEARTBEAT", timeout_s)

    def wait_mode(self, name: str, timeout_s: float | None = None) -> Telemetry:
        """Wait for a HEARTBEAT in mode ``name``; GcsUsageError for an unknown mode,
        GcsTimeoutError after ``timeout_s`` seconds."""
        number = mode_number(name)
        return self.wait_for(
            lambda t: t.custom_mode == number,
            f"a HEARTBEAT in mode {name.upper()} (custom_mode {number})",
            timeout_s,
        )

    def _update(self, m: Message) -> None:
        kind = m.get_type()
        t = self._latest
        if kind == "HEARTBEAT":
            if int(m.type) == mavlink2.MAV_TYPE_GCS:
                return
            mode = int(m.custom_mode)
            self._latest = replace(
                t,
                armed=bool(int(m.base_mode) & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
                custom_mode=mode,
                mode=mode_name(mode),
                system_status=enum_name("MAV_STATE", int(m.system_status)),
                heartbeats=t.heartbeats + 1,
                vehicle_type=enum_name("MAV_TYPE", int(m.type)),
                autopilot=enum_name("MAV_AUTOPILOT", int(m.autopilot)),
            )
        elif kind == "GLOBAL_POSITION_INT":
            self._latest = replace(
                t,
                time_boot_ms=int(m.time_boot_ms),
                lat_deg=m.lat / 1e7,
                lon_deg=m.lon / 1e7,
                alt_m=m.alt / 1000.0,
                relative_alt_m=m.relative_alt / 1000.0,
            )
        elif kind == "LOCAL_POSITION_NED":
            self._latest = replace(
                t,
                time_boot_ms=int(m.time_boot_ms),
                north_m=float(m.x),
                east_m=float(m.y),
                down_m=float(m.z),
                vn_m_s=float(m.vx),
                ve_m_s=float(m.vy),
                vd_m_s=float(m.vz),
            )
        else:
            self._latest = replace(
                t,
                time_boot_ms=int(m.time_boot_ms),
                roll_rad=float(m.roll),
                pitch_rad=float(m.pitch),
                yaw_rad=float(m.yaw),
            )
