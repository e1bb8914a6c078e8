"""Actions, the client's ``vehicle.action``: arm, disarm, modes, take-off, position targets,
landing, return to launch and reboot.

What it is for: :class:`ActionPlugin` sends the commands a pilot gives (COMMAND_LONG, judged by
its COMMAND_ACK, and SET_POSITION_TARGET_*), and waits for the HEARTBEAT that shows each one
done where the vehicle reports it (armed, disarmed, the new mode), so that a script's next
line runs on a vehicle in the state it asked for. Arming and modes follow ArduCopter: force
arm and force disarm by param2 magic numbers, modes by MAV_CMD_DO_SET_MODE with ArduCopter
custom-mode numbers.

Errors: CommandRefusedError (the MAV_RESULT and the vehicle's STATUSTEXT reason),
GcsUsageError (an unknown mode, a position that is no position), GcsTimeoutError.

Must not import: ``firmware_sim``; a concern module of this package but ``telemetry``.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.client.link import Link, Message
from gcs_tools.client.telemetry import Telemetry, TelemetryPlugin, mode_number
from gcs_tools.errors import GcsUsageError

REBOOT_DETECTABLE_AFTER_MS = 1000
"""A boot is rebooted only once its vehicle time is past this: the new boot's first telemetry
(ATTITUDE, LOCAL_POSITION_NED at 10 Hz, GLOBAL_POSITION_INT at 5 Hz by default: within 200 ms)
then comes at a lower time, which is how :meth:`ActionPlugin.reboot` tells the new boot."""
FORCE_ARM = 2989
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that arms past the pre-arm checks (ArduPilot)."""
FORCE_DISARM = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that disarms even in flight (ArduPilot)."""
POSITION_ONLY = (
    mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
"""type_mask of a position target: x, y, z used; velocity, acceleration and yaw ignored."""


def check_position(lat_deg: float, lon_deg: float, relative_alt_m: float) -> None:
    """GcsUsageError naming a latitude outside [-90, 90], a longitude outside [-180, 180] or
    an altitude that is not a finite number."""
    for label, value, limit in (("latitude", lat_deg, 90.0), ("longitude", lon_deg, 180.0)):
        if not math.isfinite(value) or abs(value) > limit:
            raise GcsUsageError(f"{label} {value!r} is not a number in [-{limit:g}, {limit:g}]")
    if not math.isfinite(relative_alt_m):
        raise GcsUsageError(f"altitude {relative_alt_m!r} m is not a finite number")


class ActionPlugin:
    """What a pilot commands (``vehicle.action``)."""

    def __init__(self, link: Link, telemetry: TelemetryPlugin) -> None:
        self._link = link
        self._telemetry = telemetry

    def arm(self, force: bool = False, timeout_s: float | None = None) -> None:
        """Arm (``force``: past the pre-arm checks, param2 2989), confirmed by an armed
        HEARTBEAT; CommandRefusedError with the pre-arm reason, GcsTimeoutError."""
        self._arm_or_disarm(True, force, timeout_s)

    def disarm(self, force: bool = False, timeout_s: float | None = None) -> None:
        """Disarm (``force``: even in flight, param2 21196), confirmed by a disarmed
        HEARTBEAT; CommandRefusedError (flying, unforced), GcsTimeoutError."""
        self._arm_or_disarm(False, force, timeout_s)

    def _arm_or_disarm(self, arm: bool, force: bool, timeout_s: float | None) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM, then the HEARTBEAT that shows it done."""
        timeout = self._link.timeout(timeout_s)
        magic = (FORCE_ARM if arm else FORCE_DISARM) if force else 0
        what = ("force-" if force else "") + ("arm" if arm else "disarm")
        self._link.command(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
            (1.0 if arm else 0.0, float(magic), 0.0, 0.0, 0.0, 0.0, 0.0),
            what,
            timeout,
        )
        if arm:
            self._telemetry.wait_for(lambda t: t.armed, "an armed HEARTBEAT", timeout)
        else:
            self._telemetry.wait_disarmed(timeout)

    def set_mode(self, name: str, timeout_s: float | None = None) -> None:
        """Switch to mode ``name`` (GUIDED, LOITER, RTL, LAND, AUTO) with MAV_CMD_DO_SET_MODE
        and MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, confirmed by HEARTBEAT custom_mode;
        GcsUsageError naming the modes, CommandRefusedError, GcsTimeoutError."""
        number = mode_number(name)
        timeout = self._link.timeout(timeout_s)
        self._link.command(
            mavlink2.MAV_CMD_DO_SET_MODE,
            (float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number), 0, 0, 0, 0, 0),
            f"mode {name.upper()}",
            timeout,
        )
        self._telemetry.wait_mode(name, timeout)

    def takeoff(self, altitude_m: float, timeout_s: float | None = None) -> None:
        """GUIDED and armed: climb to ``altitude_m`` m above home (MAV_CMD_NAV_TAKEOFF
        param7). Returns once accepted (``vehicle.telemetry.wait_altitude`` waits for the
        climb); CommandRefusedError, GcsTimeoutError."""
        self._link.command(
            mavlink2.MAV_CMD_NAV_TAKEOFF,
            (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, float(altitude_m)),
            f"takeoff to {altitude_m:g} m",
            timeout_s,
        )

    def goto(
        self, lat_deg: float, lon_deg: float, relative_alt_m: float, timeout_s: float | None = None
    ) -> None:
        """GUIDED, flying: fly to ``lat_deg``, ``lon_deg`` (degrees) at ``relative_alt_m`` m
        above home (SET_POSITION_TARGET_GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, position only);
        GcsUsageError for a position that is none, CommandRefusedError, GcsTimeoutError.

        MAVLink has no acknowledgement of position targets, so the client follows the target
        with MAV_CMD_GET_MESSAGE_INTERVAL as a barrier: a warning STATUSTEXT that arrives
        before the barrier's ACK is the vehicle refusing the target.
        """
        check_position(lat_deg, lon_deg, relative_alt_m)
        link = self._link
        target = mavlink2.MAVLink_set_position_target_global_int_message(
            link.boot_ms(), link.target_system, link.target_component,
            mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY,
            round(lat_deg * 1e7), round(lon_deg * 1e7), float(relative_alt_m),
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip
        self._position_target(
            target,
            f"go to {lat_deg:.7f}, {lon_deg:.7f} at {relative_alt_m:g} m",
            "SET_POSITION_TARGET_GLOBAL_INT",
            timeout_s,
        )

    def goto_local(
        self, north_m: float, east_m: float, down_m: float, timeout_s: float | None = None
    ) -> None:
        """GUIDED, flying: fly to ``north_m``, ``east_m``, ``down_m`` m from home
        (SET_POSITION_TARGET_LOCAL_NED, LOCAL_NED, position only); errors as :meth:`goto`."""
        for label, value in (("north", north_m), ("east", east_m), ("down", down_m)):
            if not math.isfinite(value):
                raise GcsUsageError(f"{label} {value!r} m is not a finite number")
        link = self._link
        target = mavlink2.MAVLink_set_position_target_local_ned_message(
            link.boot_ms(), link.target_system, link.target_component,
            mavlink2.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
            float(north_m), float(east_m), float(down_m),
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip
        self._position_target(
            target,
            f"go to NED {north_m:g}, {east_m:g}, {down_m:g} m",
            "SET_POSITION_TARGET_LOCAL_NED",
            timeout_s,
        )

    def land(self, timeout_s: float | None = None) -> None:
        """Land where the vehicle is (MAV_CMD_NAV_LAND), confirmed by a HEARTBEAT in LAND;
        CommandRefusedError, GcsTimeoutError."""
        timeout = self._link.timeout(timeout_s)
        self._link.command(
            mavlink2.MAV_CMD_NAV_LAND,
            (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan),
            "land",
            timeout,
        )
        self._telemetry.wait_mode("LAND", timeout)

    def rtl(self, timeout_s: float | None = None) -> None:
        """Return to launch and land (MAV_CMD_NAV_RETURN_TO_LAUNCH), confirmed by a HEARTBEAT
        in RTL; CommandRefusedError, GcsTimeoutError."""
        timeout = self._link.timeout(timeout_s)
        self._link.command(
            mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH, (0, 0, 0, 0, 0, 0, 0), "RTL", timeout
        )
        self._telemetry.wait_mode("RTL", timeout)

    def reboot(self, force: bool = False, timeout_s: float | None = None) -> Telemetry:
        """Reboot the autopilot in place (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 1;
        ``force``: even armed) and return the first telemetry of the new boot (its
        ``time_boot_ms`` starts again from 0); the connection stays open. CommandRefusedError
        (armed without ``force``), GcsTimeoutError."""
        timeout = self._link.timeout(timeout_s)
        # The vehicle time this boot has reached: the next boot's telemetry starts below it.
        # A boot younger than its streams' first sample would not show its end that way (a
        # reboot at 2 ms, the new boot's first sample at 100 ms), so wait until it is older.
        before = self._telemetry.wait_for(
            lambda t: t.time_boot_ms > REBOOT_DETECTABLE_AFTER_MS,
            "telemetry with the vehicle's time",
            timeout,
        ).time_boot_ms
        self._link.command(
            mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            (1.0, 0.0, 0.0, 0.0, 0.0,
             float(mavlink2.REBOOT_SHUTDOWN_CONDITIONS_FORCE) if force else 0.0, 0.0),
            "force-reboot" if force else "reboot",
            timeout,
        )  # fmt: skip
        return self._telemetry.wait_for(
            lambda t: t.time_boot_ms < before, "telemetry of the rebooted vehicle", timeout
        )

    def _position_target(
        self, target: Message, what: str, kind: str, timeout_s: float | None
    ) -> None:
        mark = self._link.text_mark()
        self._link.send(target)
        self._link.command(
            mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL,
            (float(mavlink2.MAVLINK_MSG_ID_HEARTBEAT), 0, 0, 0, 0, 0, 0),
            f"barrier after {kind}",
            timeout_s,
        )
        self._link.refuse_on_warning(mark, what, kind)
