"""COMMAND_LONG / COMMAND_INT, SET_MODE and the GUIDED position targets.

Every command is answered with one COMMAND_ACK addressed to the requester (ACCEPTED, DENIED,
UNSUPPORTED, FAILED or TEMPORARILY_REJECTED); a refusal also gets a STATUSTEXT saying why.
A command that sets parameters (MAV_CMD_INJECT_FAILURE, MAV_CMD_PREFLIGHT_STORAGE reset) is
answered once they are persisted (a ``LaterOutcome``): ACCEPTED then means durable, FAILED
that the file could not be written and nothing changed.
Commands the vehicle does not have are UNSUPPORTED, never silently ignored.

Must not import: ``firmware_sim.autopilot``, ``firmware_sim.plant``.
"""

import math
from collections.abc import Callable
from typing import ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink import frames
from firmware_sim.mavlink.identity import autopilot_version_message
from firmware_sim.mavlink.interface import (
    MODE_LAND,
    MODE_RTL,
    LaterOutcome,
    Outcome,
    VehicleControl,
    VehicleView,
)
from firmware_sim.mavlink.link import Peer
from firmware_sim.mavlink.telemetry import BUILDERS, DATA_STREAMS, LinkStreams

Send = Callable[[mavlink.MAVLink_message, Peer | None], None]
StatusText = Callable[[int, str, Peer | None], None]

FORCE_ARM = 2989
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that arms past the pre-arm checks (ArduPilot)."""
FORCE_DISARM = 21196
"""param2 that disarms even in flight (ArduPilot)."""
REBOOT_AUTOPILOT = (1, 3)
"""param1 of MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN that reboots the autopilot; 3 (stay in the
bootloader) reboots as 1 does, as in ArduPilot SITL, which has no bootloader either."""

ACCEPTED = Outcome(mavlink.MAV_RESULT_ACCEPTED)
POSITION_IGNORED = 0b111  # type_mask bits 0-2: x, y, z ignored


class CommandService:
    """Answers commands and mode changes by calling the vehicle's :class:`VehicleControl`."""

    def __init__(
        self,
        vehicle: VehicleControl,
        streams: LinkStreams,
        system_id: Callable[[], int],
        send: Send,
        statustext: StatusText,
        software_version: str,
        mission_current: Callable[[], int],
        set_mission_current: Callable[[int], Outcome],
    ) -> None:
        self.vehicle = vehicle
        self.software_version = software_version
        self.mission_current = mission_current
        self.set_mission_current = set_mission_current
        self.streams = streams
        self._system_id = system_id
        self._send = send
        self._statustext = statustext
        self.view: VehicleView | None = None
        """The newest vehicle view, set by the server each tick (for one-shot messages)."""

    # -- commands ---------------------------------------------------------------------------

    def handle_command_long(self, peer: Peer, message: mavlink.MAVLink_message) -> None:
        params = [message.param1, message.param2, message.param3, message.param4,
                  message.param5, message.param6, message.param7]  # fmt: skip
        self._command(peer, message, int(message.command), params, None)

    def handle_command_int(self, peer: Peer, message: mavlink.MAVLink_message) -> None:
        params = [message.param1, message.param2, message.param3, message.param4,
                  message.x / 1e7, message.y / 1e7, message.z]  # fmt: skip
        self._command(peer, message, int(message.command), params, int(message.frame))

    def _command(
        self,
        peer: Peer,
        message: mavlink.MAVLink_message,
        command: int,
        params: list[float],
        frame: int | None,
    ) -> None:
        handler = self._COMMANDS.get(command)
        outcome: Outcome | LaterOutcome
        if handler is None:
            outcome = Outcome(mavlink.MAV_RESULT_UNSUPPORTED, f"command {command} unsupported")
        elif any(math.isnan(p) for p in params[:4]) and command in self._NO_NAN:
            outcome = Outcome(mavlink.MAV_RESULT_DENIED, f"command {command}: NaN parameter")
        else:
            outcome = handler(self, peer, params, frame)
        if isinstance(outcome, LaterOutcome):
            outcome.then(lambda final: self._acknowledge(peer, message, command, final))
        else:
            self._acknowledge(peer, message, command, outcome)

    def _acknowledge(
        self, peer: Peer, message: mavlink.MAVLink_message, command: int, outcome: Outcome
    ) -> None:
        self._send(
            mavlink.MAVLink_command_ack_message(
                command, outcome.result, 0, 0, message.get_srcSystem(), message.get_srcComponent()
            ),
            peer,
        )
        if outcome.result != mavlink.MAV_RESULT_ACCEPTED and outcome.reason:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, outcome.reason, peer)

    def _arm_disarm(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        if p[0] == 1.0:
            return self.vehicle.arm(force=round(p[1]) == FORCE_ARM)
        if p[0] == 0.0:
            return self.vehicle.disarm(force=round(p[1]) == FORCE_DISARM)
        return Outcome(mavlink.MAV_RESULT_DENIED, f"arm/disarm param1 {p[0]} is not 0 or 1")

    def _takeoff(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        altitude = p[6]
        if not math.isfinite(altitude) or altitude <= 0:
            return Outcome(mavlink.MAV_RESULT_DENIED, f"takeoff altitude {altitude} m invalid")
        return self.vehicle.takeoff(altitude)

    def _set_mode_command(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Outcome(mavlink.MAV_RESULT_DENIED, "only custom modes are supported")
        return self.vehicle.set_mode(int(p[1]))

    def _land(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        return self.vehicle.set_mode(MODE_LAND)

    def _rtl(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        return self.vehicle.set_mode(MODE_RTL)

    def _reposition(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        latitude, longitude, altitude = p[4], p[5], p[6]
        if not all(math.isfinite(v) for v in (latitude, longitude, altitude)):
            return Outcome(mavlink.MAV_RESULT_DENIED, "reposition needs latitude, longitude, alt")
        return self._goto_global(latitude, longitude, altitude, frame, yaw=None)

    def _request_message(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        return self._send_once(peer, int(p[0]))

    def _capabilities(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        return self._send_once(peer, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)

    def _set_interval(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        message_id, interval = int(p[0]), int(p[1])
        if message_id not in BUILDERS or message_id < 0:
            return Outcome(mavlink.MAV_RESULT_DENIED, f"message {message_id} cannot be streamed")
        now = self.view.time_us if self.view is not None else 0
        streams = self.streams.of(peer)  # the requesting link only (message-rates guide)
        if interval == 0:
            streams.reset(message_id, now)
        elif interval < 0:
            streams.set_interval(message_id, 0, now)
        else:
            streams.set_interval(message_id, interval, now)
        return ACCEPTED

    def _get_interval(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        message_id = int(p[0])
        if message_id not in BUILDERS or message_id < 0:
            interval = 0  # the spec's "not available": this vehicle cannot stream it
        else:
            interval = self.streams.of(peer).intervals_us.get(message_id, 0) or -1  # -1: "disabled"
        self._send(mavlink.MAVLink_message_interval_message(message_id, interval), peer)
        return ACCEPTED

    def _storage(self, peer: Peer, p: list[float], frame: int | None) -> Outcome | LaterOutcome:
        if round(p[0]) == 2:
            return self.vehicle.reset_parameters()
        if round(p[0]) in (0, 1):
            return ACCEPTED  # parameters are always persisted; read/write are no-ops
        return Outcome(mavlink.MAV_RESULT_UNSUPPORTED, f"storage action {p[0]} unsupported")

    def _mission_start(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        first = round(p[0])
        return self.vehicle.start_mission(first if first > 0 else self.mission_current())

    def _set_mission_current(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        return self.set_mission_current(round(p[0]))

    def _inject_failure(
        self, peer: Peer, p: list[float], frame: int | None
    ) -> Outcome | LaterOutcome:
        return self.vehicle.inject_failure(round(p[0]), round(p[1]), round(p[2]))

    def _reboot(self, peer: Peer, p: list[float], frame: int | None) -> Outcome:
        # params 2-4 address the onboard computer, cameras and gimbals (MAVSDK's reboot sets
        # them all): not this component's business.
        action = round(p[0])
        if action == 0:
            return ACCEPTED  # "do nothing for the autopilot"
        if action in REBOOT_AUTOPILOT:
            force = round(p[5]) == mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE
            return self.vehicle.reboot(force=force)
        return Outcome(
            mavlink.MAV_RESULT_UNSUPPORTED,
            f"reboot/shutdown action {p[0]} unsupported (1 reboots; stop the process to shut down)",
        )

    _COMMANDS: ClassVar[
        dict[
            int,
            Callable[["CommandService", Peer, list[float], int | None], Outcome | LaterOutcome],
        ]
    ] = {
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
        mavlink.MAV_CMD_NAV_TAKEOFF: _takeoff,
        mavlink.MAV_CMD_DO_SET_MODE: _set_mode_command,
        mavlink.MAV_CMD_NAV_LAND: _land,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
        mavlink.MAV_CMD_DO_REPOSITION: _reposition,
        mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _set_interval,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _get_interval,
        mavlink.MAV_CMD_PREFLIGHT_STORAGE: _storage,
        mavlink.MAV_CMD_MISSION_START: _mission_start,
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
        mavlink.MAV_CMD_INJECT_FAILURE: _inject_failure,
        mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _reboot,
    }
    _NO_NAN: ClassVar[frozenset[int]] = frozenset(
        {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
            mavlink.MAV_CMD_PREFLIGHT_STORAGE,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
        }
    )

    def _send_once(self, peer: Peer, message_id: int) -> Outcome:
        if message_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send(autopilot_version_message(self._system_id(), self.software_version), peer)
            return ACCEPTED
        builder = BUILDERS.get(message_id)
        if builder is None or self.view is None:
            return Outcome(mavlink.MAV_RESULT_DENIED, f"message {message_id} cannot be sent")
        for built in builder(self.view):
            self._send(built, peer)
        return ACCEPTED

    # -- messages ---------------------------------------------------------------------------

    def handle_set_mode(self, peer: Peer, message: mavlink.MAVLink_message) -> None:
        outcome = self.vehicle.set_mode(int(message.custom_mode))
        if outcome.result != mavlink.MAV_RESULT_ACCEPTED:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, outcome.reason, peer)

    def handle_request_data_stream(self, peer: Peer, message: mavlink.MAVLink_message) -> None:
        stream = int(message.req_stream_id)
        rate = float(message.req_message_rate) if message.start_stop else 0.0
        groups = (
            DATA_STREAMS.values()
            if stream == mavlink.MAV_DATA_STREAM_ALL
            else ([DATA_STREAMS[stream]] if stream in DATA_STREAMS else [])
        )
        now = self.view.time_us if self.view is not None else 0
        streams = self.streams.of(peer)  # the requesting link only, as ArduPilot's SRn_ rates
        for group in groups:
            for message_id in group:
                streams.set_rate(message_id, rate, now)

    def handle_set_position_target_local_ned(
        self, peer: Peer, message: mavlink.MAVLink_message
    ) -> None:
        if int(message.type_mask) & POSITION_IGNORED:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "position targets need x, y and z", peer)
            return
        if int(message.coordinate_frame) != mavlink.MAV_FRAME_LOCAL_NED:
            self._statustext(
                mavlink.MAV_SEVERITY_WARNING,
                f"position target frame {message.coordinate_frame} unsupported (LOCAL_NED only)",
                peer,
            )
            return
        ned = np.array([message.x, message.y, message.z], dtype=np.float64)
        if not np.all(np.isfinite(ned)):
            self._statustext(
                mavlink.MAV_SEVERITY_WARNING, f"position target {ned.tolist()} not finite", peer
            )
            return
        if self.view is None:
            return
        world = frames.world_from_ned(ned) + self.view.home_world
        self._report(peer, self.vehicle.goto(world, None))

    def handle_set_position_target_global_int(
        self, peer: Peer, message: mavlink.MAVLink_message
    ) -> None:
        if int(message.type_mask) & POSITION_IGNORED:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "position targets need x, y and z", peer)
            return
        if not math.isfinite(message.alt):
            self._statustext(
                mavlink.MAV_SEVERITY_WARNING, f"position target altitude {message.alt} not finite",
                peer,
            )  # fmt: skip
            return
        outcome = self._goto_global(
            message.lat_int / 1e7, message.lon_int / 1e7, float(message.alt),
            int(message.coordinate_frame), yaw=None,
        )  # fmt: skip
        self._report(peer, outcome)

    def _goto_global(
        self, latitude: float, longitude: float, altitude: float, frame: int | None,
        yaw: float | None,
    ) -> Outcome:  # fmt: skip
        if self.view is None:
            return Outcome(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "vehicle not ready")
        home = frames.Home(*self.view.home)
        relative = frame in (
            None,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        )
        if not relative and frame not in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return Outcome(mavlink.MAV_RESULT_DENIED, f"frame {frame} unsupported")
        absolute = altitude + home.alt_m if relative else altitude
        ned = frames.ned_from_global(home, latitude, longitude, absolute)
        world = frames.world_from_ned(np.asarray(ned, dtype=np.float64)) + self.view.home_world
        return self.vehicle.goto(world, yaw)

    def _report(self, peer: Peer, outcome: Outcome) -> None:
        if outcome.result != mavlink.MAV_RESULT_ACCEPTED:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, outcome.reason, peer)
