"""COMMAND_LONG / COMMAND_INT, SET_MODE and the GUIDED position targets.

Every command is answered with exactly one COMMAND_ACK addressed to the requester (ACCEPTED,
DENIED, UNSUPPORTED, FAILED or TEMPORARILY_REJECTED); a refusal also gets a STATUSTEXT saying
why. The dispatch table, :attr:`CommandService.COMMANDS`, gives each command its handler and
its :class:`~firmware_sim.mavlink.arguments.Signature`, the kind of each parameter the handler
reads (the decisions for each command are in comments beside its entry). One step before any
handler runs checks the parameters against it (``arguments.parse_arguments``): NaN, ±Inf or
an integer out of its range in a parameter the handler reads is DENIED, naming the command,
the parameter and the value; a parameter it does not read may hold anything (MAVLink's
reserved and "no change" parameters are 0 or NaN). COMMAND_INT's x and y are scaled by what the
command declares (degE7 for a latitude or longitude). A handler that raises nonetheless is a
bug; the requester still gets its one COMMAND_ACK, FAILED, with the error in STATUSTEXT.

A command that sets parameters (MAV_CMD_PREFLIGHT_STORAGE reset) is answered once they are
persisted (a ``LaterOutcome``): ACCEPTED then means durable, FAILED that the file could not be
written and nothing changed. MAV_CMD_INJECT_FAILURE sets none: it is run-time state of the
running vehicle, answered at once, and a restart clears it.
Commands the vehicle does not have are UNSUPPORTED, never silently ignored.

Must not import: ``firmware_sim.autopilot``, ``firmware_sim.plant``.
"""

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink import frames
from firmware_sim.mavlink.arguments import (
    INT32_MAX,
    LATITUDE,
    LONGITUDE,
    MESSAGE_ID_MAX,
    UINT8_MAX,
    UINT16_MAX,
    UINT32_MAX,
    Arguments,
    Choice,
    CommandParameterError,
    Flag,
    Integer,
    Kind,
    Real,
    Signature,
    parse_arguments,
)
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

log = logging.getLogger("mavlink")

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
        # x and y stay int32 here: parse_arguments scales them by the kind the command declares.
        params = [message.param1, message.param2, message.param3, message.param4,
                  message.x, message.y, message.z]  # fmt: skip
        self._command(peer, message, int(message.command), params, int(message.frame))

    def _command(
        self,
        peer: Peer,
        message: mavlink.MAVLink_message,
        command: int,
        params: list[float],
        frame: int | None,
    ) -> None:
        """Check, run and answer one command: exactly one COMMAND_ACK, whatever happens."""
        entry = self.COMMANDS.get(command)
        outcome: Outcome | LaterOutcome
        if entry is None:
            outcome = Outcome(mavlink.MAV_RESULT_UNSUPPORTED, f"command {command} unsupported")
        else:
            name = command_name(command)
            try:
                arguments = parse_arguments(name, entry.signature, params, int_xy=frame is not None)
            except CommandParameterError as error:
                outcome = Outcome(mavlink.MAV_RESULT_DENIED, str(error))
            else:
                try:
                    outcome = entry.handler(self, peer, arguments, frame)
                except Exception as error:
                    # A handler that still raises is a bug; the requester gets its one answer
                    # all the same (FAILED, and the reason in STATUSTEXT) instead of a timeout.
                    log.exception("%s from %s", name, peer)
                    outcome = Outcome(mavlink.MAV_RESULT_FAILED, f"{name} failed: {error}")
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

    def _arm_disarm(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        force = a.integer(2)
        if a.integer(1) == 1:
            return self.vehicle.arm(force=force == FORCE_ARM)
        return self.vehicle.disarm(force=force == FORCE_DISARM)

    def _takeoff(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        altitude = a.real(7)
        if altitude <= 0:
            return Outcome(mavlink.MAV_RESULT_DENIED, f"takeoff altitude {altitude} m invalid")
        return self.vehicle.takeoff(altitude)

    def _set_mode_command(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        if not a.integer(1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Outcome(mavlink.MAV_RESULT_DENIED, "only custom modes are supported")
        return self.vehicle.set_mode(a.integer(2))

    def _land(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        return self.vehicle.set_mode(MODE_LAND)

    def _rtl(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        return self.vehicle.set_mode(MODE_RTL)

    def _reposition(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        return self._goto_global(a.real(5), a.real(6), a.real(7), frame, yaw=None)

    def _request_message(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        return self._send_once(peer, a.integer(1))

    def _capabilities(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        return self._send_once(peer, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)

    def _set_interval(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        message_id, interval = a.integer(1), a.integer(2)
        if message_id not in BUILDERS:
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

    def _get_interval(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        message_id = a.integer(1)
        if message_id not in BUILDERS:
            interval = 0  # the spec's "not available": this vehicle cannot stream it
        else:
            interval = self.streams.of(peer).intervals_us.get(message_id, 0) or -1  # -1: "disabled"
        self._send(mavlink.MAVLink_message_interval_message(message_id, interval), peer)
        return ACCEPTED

    def _storage(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome | LaterOutcome:
        action = a.integer(1)
        if action == 2:
            return self.vehicle.reset_parameters()
        if action in (0, 1):
            return ACCEPTED  # parameters are always persisted; read/write are no-ops
        return Outcome(mavlink.MAV_RESULT_UNSUPPORTED, f"storage action {action} unsupported")

    def _mission_start(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        first = a.integer(1)
        return self.vehicle.start_mission(first if first > 0 else self.mission_current())

    def _set_mission_current(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        seq = a.integer(1)
        return self.set_mission_current(self.mission_current() if seq == -1 else seq)

    def _inject_failure(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        return self.vehicle.inject_failure(a.integer(1), a.integer(2), a.integer(3))

    def _reboot(self, peer: Peer, a: Arguments, frame: int | None) -> Outcome:
        action = a.integer(1)
        if action == 0:
            return ACCEPTED  # "do nothing for the autopilot"
        if action in REBOOT_AUTOPILOT:
            return self.vehicle.reboot(force=a.integer(6) == 1)
        return Outcome(
            mavlink.MAV_RESULT_UNSUPPORTED,
            f"reboot/shutdown action {action} unsupported (1 reboots; stop the process to shut "
            "down)",
        )

    COMMANDS: ClassVar[dict[int, "CommandEntry"]]
    """The dispatch table: every command this vehicle has, its handler and what it reads
    (filled in below the class, whose handlers it names)."""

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


Handler = Callable[[CommandService, Peer, Arguments, int | None], Outcome | LaterOutcome]


@dataclass(frozen=True)
class CommandEntry:
    """One command of the dispatch table: its handler and the parameters it reads."""

    handler: Handler
    signature: Signature


def _entry(handler: Handler, **declared: Kind) -> CommandEntry:
    """``declared``: ``p1`` ... ``p7``, the kind of each parameter the handler reads."""
    return CommandEntry(handler, Signature({int(key[1:]): kind for key, kind in declared.items()}))


_MESSAGE_INTERVAL_ID = Integer("message id", 0, UINT16_MAX)
"""MESSAGE_INTERVAL.message_id is a uint16: an interval command names a message it can carry."""

# What each command reads; every parameter not named is ignored, whatever it holds (NaN, ±Inf:
# reserved and "no change" parameters, see ``arguments``). Decisions where the spec leaves one:
CommandService.COMMANDS = {
    # param2: 2989 or 21196 force (ArduPilot), any other integer does not force.
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _entry(
        CommandService._arm_disarm, p1=Choice("arm", (0, 1)), p2=Integer("force")
    ),
    # Takes off where it stands: pitch, yaw, latitude and longitude are not read.
    mavlink.MAV_CMD_NAV_TAKEOFF: _entry(CommandService._takeoff, p7=Real("altitude")),
    # param1 is a MAV_MODE_FLAG byte; param2 a uint32 custom mode; the submode is not read.
    mavlink.MAV_CMD_DO_SET_MODE: _entry(
        CommandService._set_mode_command,
        p1=Integer("base mode", 0, UINT8_MAX),
        p2=Integer("custom mode", 0, UINT32_MAX),
    ),
    # Lands where it is: the abort altitude, yaw and position are not read.
    mavlink.MAV_CMD_NAV_LAND: _entry(CommandService._land),
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _entry(CommandService._rtl),
    # Speed, option bits, loiter radius and yaw are not read (WPNAV_SPEED, current yaw).
    mavlink.MAV_CMD_DO_REPOSITION: _entry(
        CommandService._reposition, p5=LATITUDE, p6=LONGITUDE, p7=Real("altitude")
    ),
    # Params 2-7 (message-specific, response target) are not read: no message here uses them,
    # and the answer goes to the requester.
    mavlink.MAV_CMD_REQUEST_MESSAGE: _entry(
        CommandService._request_message, p1=Integer("message id", 0, MESSAGE_ID_MAX)
    ),
    # param1 (1: request the version) is not read: the version is sent whatever it says.
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _entry(CommandService._capabilities),
    # The interval is an int32 of µs, -1 disables, 0 restores the default; the response
    # target (param7) is not read: streams go to the requesting link.
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _entry(
        CommandService._set_interval,
        p1=_MESSAGE_INTERVAL_ID,
        p2=Integer("interval us", -1, INT32_MAX),
    ),
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _entry(
        CommandService._get_interval, p1=_MESSAGE_INTERVAL_ID
    ),
    # Parameter storage action (MAV_PREFLIGHT_STORAGE_PARAMETER_ACTION; 3 and up are
    # UNSUPPORTED); the mission (always persisted) and logging actions are not read.
    mavlink.MAV_CMD_PREFLIGHT_STORAGE: _entry(
        CommandService._storage, p1=Integer("parameter action")
    ),
    # A mission item seq is a uint16; 0 starts from the current item. last_item is not read:
    # the mission runs to its end.
    mavlink.MAV_CMD_MISSION_START: _entry(
        CommandService._mission_start, p1=Integer("first item", 0, UINT16_MAX)
    ),
    # -1 keeps the current item (and emits MISSION_CURRENT); the reset flag is not read (there
    # are no jump counters to reset).
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: _entry(
        CommandService._set_mission_current, p1=Integer("item", -1, UINT16_MAX)
    ),
    # Unit, type and instance are integers; which of them the vehicle has, the vehicle says.
    mavlink.MAV_CMD_INJECT_FAILURE: _entry(
        CommandService._inject_failure,
        p1=Integer("failure unit"),
        p2=Integer("failure type"),
        p3=Integer("instance"),
    ),
    # Params 2-4 address the onboard computer, cameras and gimbals (MAVSDK's reboot sets them
    # all): not this component's business, not read. param6 20190226 forces (armed).
    mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _entry(
        CommandService._reboot,
        p1=Integer("action"),
        p6=Flag("force", mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE),
    ),
}


def command_name(command: int) -> str:
    """MAV_CMD ``command`` without its prefix (SET_MESSAGE_INTERVAL), or its number."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    if entry is None:
        return f"command {command}"
    return str(entry.name).removeprefix("MAV_CMD_")
