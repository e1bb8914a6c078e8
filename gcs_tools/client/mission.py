"""Missions, the client's ``vehicle.mission``: upload, download, clear, start, and progress.

What it is for: :class:`MissionPlugin` follows the MAVLink mission protocol for mission_type
MISSION: upload with MISSION_COUNT and MISSION_ITEM_INT answers, download with
MISSION_REQUEST_INT, clear with MISSION_CLEAR_ALL, each step sent again after
:attr:`MissionPlugin.resend_s` of silence, at most MISSION_RETRIES times. It keeps mission
progress as the vehicle reports it (the newest MISSION_CURRENT and the seqs of
MISSION_ITEM_REACHED, updated by the link's reader) and waits on it. A mission is a
:class:`gcs_tools.missions.Mission` (home as item 0, then the items), as the files hold it.

Errors: MissionRefusedError (a MISSION_ACK other than ACCEPTED, with the item and the
vehicle's reason), CommandRefusedError (a start or a current item refused), GcsUsageError (an
item that cannot be encoded), GcsTimeoutError naming the item.

Must not import: ``firmware_sim``; a concern module of this package but ``telemetry``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.client.link import RESEND_S, Link, Message, Subscription, enum_name
from gcs_tools.client.telemetry import TelemetryPlugin
from gcs_tools.errors import GcsError, GcsTimeoutError, GcsUsageError, with_reason
from gcs_tools.missions import CMD_WAYPOINT, FRAME_GLOBAL, Mission, Waypoint

MISSION_RESEND_S = 0.5
"""A mission transfer step unanswered this long is sent again (MISSION_COUNT, an uploaded item,
an item request, MISSION_CLEAR_ALL), inside its timeout: the default of
:attr:`MissionPlugin.resend_s`."""
MISSION_RETRIES = 5
"""How many times one step of a mission transfer is sent again without the vehicle moving on
before the transfer gives up with a GcsTimeoutError naming the item (MAVSDK and QGroundControl
also stop after a handful)."""
MISSION_TYPE = mavlink2.MAV_MISSION_TYPE_MISSION
GLOBAL_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_GLOBAL,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink2.MAV_FRAME_GLOBAL_INT,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
"""Frames whose x and y are latitude and longitude (degE7 in MISSION_ITEM_INT)."""
PLAIN_FRAMES = {
    mavlink2.MAV_FRAME_GLOBAL_INT: mavlink2.MAV_FRAME_GLOBAL,
    mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
"""Each ``_INT`` frame and the plain frame it means. The MAVLink spec supersedes the ``_INT``
frames by the plain ones, in MISSION_ITEM_INT too, and ArduPilot and the emulator report the
plain ones; so the client uploads a file's frame made plain and makes a downloaded frame plain
(for a vehicle that still reports ``_INT``): a file round trip gives its frames back."""
LOCAL_SCALE = 1e4
"""MISSION_ITEM_INT x and y of a non-global frame: metres times 1e4 (the spec's scaling)."""


class MissionRefusedError(GcsError, RuntimeError):
    """The vehicle answered a mission transfer with a MISSION_ACK other than ACCEPTED.

    ``result`` is the MAV_MISSION_RESULT name (``MAV_MISSION_UNSUPPORTED``), ``seq`` the item
    the vehicle last asked for when it refused (None if it refused the transfer itself) and
    ``command`` that item's MAV_CMD name ("" if unknown), ``reason`` the STATUSTEXT the vehicle
    sent with the refusal ("" if none arrived).
    """

    def __init__(
        self, what: str, result: str, reason: str, seq: int | None = None, command: str = ""
    ) -> None:
        message = f"{what} refused by the vehicle: MISSION_ACK {result}"
        if seq is not None:
            message += f" at item {seq}" + (f" ({command})" if command else "")
        message = with_reason(message, reason)
        super().__init__(message)
        self.what = what
        self.result = result
        self.reason = reason
        self.seq = seq
        self.command = command


@dataclass(frozen=True)
class MissionProgress:
    """Mission progress as the vehicle reports it: MISSION_CURRENT and MISSION_ITEM_REACHED."""

    current: int = -1
    """seq of the newest MISSION_CURRENT; -1 before the first."""
    total: int = 0
    """MISSION_CURRENT ``total`` (items the vehicle holds, home included); 0 if not sent."""
    reached: frozenset[int] = frozenset()
    """seqs of the MISSION_ITEM_REACHED received since the client connected or since the last
    :meth:`MissionPlugin.start`, :meth:`MissionPlugin.upload` or :meth:`MissionPlugin.clear`."""
    order: tuple[int, ...] = ()
    """The same, in the order they arrived (a DO_JUMP loop reaches a seq more than once)."""

    def summary(self) -> str:
        """One line for a person."""
        return f"current item {self.current} of {self.total}, reached {list(self.order)}"


def command_name(command: int) -> str:
    """MAV_CMD name without its prefix (``NAV_WAYPOINT``), ``MAV_CMD(n)`` if unknown."""
    return enum_name("MAV_CMD", command)


def frame_name(frame: int) -> str:
    """MAV_FRAME name without its prefix (``GLOBAL_RELATIVE_ALT``), ``MAV_FRAME(n)`` if
    unknown."""
    return enum_name("MAV_FRAME", frame)


def _is_item(seq: int) -> Callable[[Message], bool]:
    """Match MISSION_ITEM_INT or MISSION_ITEM of ``seq``."""

    def match(message: Message) -> bool:
        return (
            message.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM") and int(message.seq) == seq
        )

    return match


def _waypoint(message: Message) -> Waypoint:
    """A file's Waypoint from MISSION_ITEM_INT (degE7 or metres·1e4) or MISSION_ITEM, its
    frame made plain."""
    frame = int(message.frame)
    x, y = float(message.x), float(message.y)
    if message.get_type() == "MISSION_ITEM_INT":
        scale = 1e7 if frame in GLOBAL_FRAMES else LOCAL_SCALE
        x, y = x / scale, y / scale
    return Waypoint(
        command=int(message.command),
        frame=PLAIN_FRAMES.get(frame, frame),
        params=(
            float(message.param1), float(message.param2),
            float(message.param3), float(message.param4),
        ),
        x=x,
        y=y,
        z=float(message.z),
        autocontinue=bool(int(message.autocontinue)),
    )  # fmt: skip


def _wire_xy(seq: int, item: Waypoint, frame: int) -> tuple[int, int]:
    """MISSION_ITEM_INT x and y of ``item``; GcsUsageError if they cannot be sent."""
    if frame in GLOBAL_FRAMES:
        if not (math.isfinite(item.x) and abs(item.x) <= 90.0):
            raise GcsUsageError(f"mission item {seq}: latitude {item.x!r} is not in [-90, 90]")
        if not (math.isfinite(item.y) and abs(item.y) <= 180.0):
            raise GcsUsageError(f"mission item {seq}: longitude {item.y!r} is not in [-180, 180]")
        return round(item.x * 1e7), round(item.y * 1e7)
    limit = (2**31 - 1) / LOCAL_SCALE
    for label, value in (("x", item.x), ("y", item.y)):
        if not (math.isfinite(value) and abs(value) <= limit):
            raise GcsUsageError(
                f"mission item {seq}: {label} {value!r} does not fit MISSION_ITEM_INT "
                f"(|{label}| <= {limit:g} in frame {frame_name(frame)})"
            )
    return round(item.x * LOCAL_SCALE), round(item.y * LOCAL_SCALE)


class MissionPlugin:
    """The vehicle's mission (``vehicle.mission``)."""

    def __init__(self, link: Link, telemetry: TelemetryPlugin) -> None:
        """Observe MISSION_CURRENT and MISSION_ITEM_REACHED of ``link`` (before it starts)."""
        self._link = link
        self._telemetry = telemetry
        self._progress = MissionProgress()
        self.count: int | None = None
        """``count`` of the newest MISSION_COUNT a download received (None before the first)."""
        self.resend_s = MISSION_RESEND_S
        """Wall seconds a mission transfer step may go unanswered before it is sent again."""
        self.resends = 0
        """Steps the last mission transfer sent again (0 on a clean link)."""
        link.observe({"MISSION_CURRENT", "MISSION_ITEM_REACHED"}, self._update)

    def upload(self, mission: Mission, timeout_s: float | None = None) -> None:
        """Replace the vehicle's mission with ``mission`` (home as item 0, then its items);
        MissionRefusedError (the vehicle keeps its old mission), GcsUsageError for an item
        that cannot be encoded (before anything is sent), GcsTimeoutError naming the item.

        MISSION_COUNT (mission_type MISSION), then each MISSION_REQUEST_INT or MISSION_REQUEST
        is answered with MISSION_ITEM_INT (in the item's frame made plain, :data:`PLAIN_FRAMES`;
        latitude and longitude in degE7). Done on MISSION_ACK ACCEPTED; any other result is a
        refusal naming the MAV_MISSION_RESULT, the item and the vehicle's STATUSTEXT reason.

        On a lossy link: silent for :attr:`resend_s`, it sends MISSION_COUNT again (before the
        first request) or the item last asked for (our item, the vehicle's next request or
        its MISSION_ACK was lost; the vehicle answers a repeat with the request or the ACK).
        After MISSION_RETRIES repeats of one step without the vehicle moving on, or at
        ``timeout_s``, it gives up. :attr:`resends` counts the repeats.
        """
        link = self._link
        items = mission.all_items()
        messages = [self._item_message(seq, item) for seq, item in enumerate(items)]
        count = len(messages)
        timeout = link.timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = link.text_mark()
        what = f"upload of a {count}-item mission to {link.url}"
        self.resends = 0
        with link.subscribe(
            {"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"}, self._ours
        ) as subscription:
            announce = mavlink2.MAVLink_mission_count_message(
                link.target_system, link.target_component, count, MISSION_TYPE
            )
            link.send(announce)
            last: int | None = None  # the item the vehicle last asked for
            sends = 1  # times the current step (MISSION_COUNT, or item ``last``) went out
            while True:
                resend_at = min(deadline, time.monotonic() + self.resend_s)
                message = link.next_message(subscription, resend_at)
                if message is None:
                    step = "MISSION_COUNT" if last is None else f"item {last}"
                    waited = (
                        f"a MISSION_REQUEST of the {what}"
                        if last is None
                        else f"the vehicle to take item {last} of the {what}"
                    )
                    if time.monotonic() >= deadline:
                        raise GcsTimeoutError(waited, timeout, f"{step} sent {sends} times")
                    if sends > MISSION_RETRIES:
                        raise GcsTimeoutError(
                            waited,
                            sends * self.resend_s,
                            f"{step} sent {sends} times, no request for the next item and no "
                            "MISSION_ACK came",
                        )
                    link.send(announce if last is None else messages[last])
                    sends += 1
                    self.resends += 1
                    continue
                if message.get_type() == "MISSION_ACK":
                    result = int(message.type)
                    if result == mavlink2.MAV_MISSION_ACCEPTED:
                        self._reset_progress()
                        return
                    raise MissionRefusedError(
                        what,
                        enum_name("MAV_MISSION_RESULT", result, strip=False),
                        link.reason(mark),
                        last,
                        "" if last is None else command_name(items[last].command),
                    )
                seq = int(message.seq)
                if 0 <= seq < count:
                    sends = sends + 1 if seq == last else 1
                    last = seq
                    link.send(messages[seq])

    def download(self, timeout_s: float | None = None) -> Mission:
        """The vehicle's mission: item 0 (home) and the items after it; MissionRefusedError
        for a MISSION_ACK error, GcsTimeoutError naming the item.

        MISSION_REQUEST_LIST, then MISSION_REQUEST_INT for each item, each request sent again
        if its answer has not come within :attr:`resend_s` (MISSION_RETRIES times at most);
        MISSION_ACK ACCEPTED at the end. :attr:`count` keeps the count the vehicle gave.
        Frames come back plain (:data:`PLAIN_FRAMES`), whichever form the vehicle reports. A
        vehicle that holds no mission answers count 0: the Mission then has no items and a
        home of zeros (frame GLOBAL), since the vehicle sent none.
        """
        link = self._link
        timeout = link.timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = link.text_mark()
        what = f"mission download from {link.url}"
        self.resends = 0
        with link.subscribe(
            {"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"}, self._ours
        ) as subscription:
            answer = self._request(
                subscription,
                mavlink2.MAVLink_mission_request_list_message(
                    link.target_system, link.target_component, MISSION_TYPE
                ),
                lambda m: m.get_type() == "MISSION_COUNT",
                deadline, timeout, f"the MISSION_COUNT of the {what}", what, mark,
            )  # fmt: skip
            count = int(answer.count)
            self.count = count
            waypoints: list[Waypoint] = []
            for seq in range(count):
                item = self._request(
                    subscription,
                    mavlink2.MAVLink_mission_request_int_message(
                        link.target_system, link.target_component, seq, MISSION_TYPE
                    ),
                    _is_item(seq),
                    deadline, timeout, f"mission item {seq} of {count} of the {what}", what,
                    mark, seq,
                )  # fmt: skip
                waypoints.append(_waypoint(item))
            link.send(
                mavlink2.MAVLink_mission_ack_message(
                    link.target_system, link.target_component,
                    mavlink2.MAV_MISSION_ACCEPTED, MISSION_TYPE,
                )
            )  # fmt: skip
        if not waypoints:
            return Mission(Waypoint(CMD_WAYPOINT, FRAME_GLOBAL), [])
        return Mission(waypoints[0], waypoints[1:])

    def clear(self, timeout_s: float | None = None) -> None:
        """Delete the vehicle's mission (MISSION_CLEAR_ALL, mission_type MISSION), confirmed
        by MISSION_ACK ACCEPTED; MissionRefusedError for another result, GcsTimeoutError."""
        link = self._link
        timeout = link.timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = link.text_mark()
        what = f"mission clear on {link.url}"
        with link.subscribe({"MISSION_ACK"}, self._ours) as subscription:
            self._request(
                subscription,
                mavlink2.MAVLink_mission_clear_all_message(
                    link.target_system, link.target_component, MISSION_TYPE
                ),
                lambda m: int(m.type) == mavlink2.MAV_MISSION_ACCEPTED,
                deadline, timeout, f"the MISSION_ACK of the {what}", what, mark,
            )  # fmt: skip
        self._reset_progress()

    def start(self, first_item: int = 0, timeout_s: float | None = None) -> None:
        """Fly the mission (MAV_CMD_MISSION_START; ``first_item`` 0: from the current item),
        confirmed by a HEARTBEAT in AUTO; forgets the items reached before. GcsUsageError for
        a negative item, CommandRefusedError with the vehicle's reason, GcsTimeoutError."""
        if isinstance(first_item, bool) or not isinstance(first_item, int) or first_item < 0:
            raise GcsUsageError(f"first mission item {first_item!r} is not 0 or more")
        timeout = self._link.timeout(timeout_s)
        self._reset_progress()
        self._link.command(
            mavlink2.MAV_CMD_MISSION_START,
            (float(first_item), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            "mission start" + (f" from item {first_item}" if first_item else ""),
            timeout,
        )
        self._telemetry.wait_mode("AUTO", timeout)

    def set_current(self, seq: int, timeout_s: float | None = None) -> None:
        """Make mission item ``seq`` the current one (MISSION_SET_CURRENT), confirmed by a
        MISSION_CURRENT of ``seq``; GcsUsageError for a negative seq, CommandRefusedError
        with the warning STATUSTEXT of a vehicle that has no such item, GcsTimeoutError."""
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
            raise GcsUsageError(f"mission item {seq!r} is not a sequence number (0 or more)")
        link = self._link
        timeout = link.timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = link.text_mark()
        request = mavlink2.MAVLink_mission_set_current_message(
            link.target_system, link.target_component, seq
        )
        with link.subscribe({"MISSION_CURRENT"}, lambda m: int(m.seq) == seq) as subscription:
            sends = 0
            while True:
                link.send(request)
                sends += 1
                if link.next_message(subscription, min(deadline, time.monotonic() + RESEND_S)):
                    return
                link.refuse_on_warning(mark, f"current mission item {seq}", "MISSION_SET_CURRENT")
                if time.monotonic() >= deadline:
                    raise GcsTimeoutError(
                        f"a MISSION_CURRENT of item {seq} from {link.url}",
                        timeout,
                        f"MISSION_SET_CURRENT sent {sends} times",
                    )

    def progress(self) -> MissionProgress:
        """The newest MISSION_CURRENT and the MISSION_ITEM_REACHED seqs, as the vehicle
        reported them."""
        return self._progress

    def wait_reached(self, seq: int, timeout_s: float | None = None) -> MissionProgress:
        """Wait for a MISSION_ITEM_REACHED of item ``seq`` (one received since the last start,
        upload or clear counts) and return the progress then; GcsTimeoutError naming the
        progress and the last telemetry after ``timeout_s`` seconds."""
        self._link.wait_until(
            lambda: seq in self._progress.reached,
            f"MISSION_ITEM_REACHED of item {seq} from {self._link.url}",
            timeout_s,
            lambda: (
                f"{self._progress.summary()}; last telemetry: {self._telemetry.latest().summary()}"
            ),
        )
        return self._progress

    # -- internals --------------------------------------------------------------------------

    def _update(self, m: Message) -> None:
        progress = self._progress
        if m.get_type() == "MISSION_CURRENT":
            self._progress = replace(
                progress, current=int(m.seq), total=int(getattr(m, "total", 0))
            )
        else:
            seq = int(m.seq)
            self._progress = replace(
                progress, reached=progress.reached | {seq}, order=(*progress.order, seq)
            )

    def _reset_progress(self) -> None:
        with self._link.lock:
            self._progress = replace(self._progress, reached=frozenset(), order=())

    def _ours(self, message: Message) -> bool:
        """A mission message for us (or for everyone) about mission_type MISSION."""
        target = int(getattr(message, "target_system", 0))
        return target in (0, self._link.source_system) and (
            int(getattr(message, "mission_type", MISSION_TYPE)) == MISSION_TYPE
        )

    def _item_message(self, seq: int, item: Waypoint) -> Message:
        link = self._link
        frame = PLAIN_FRAMES.get(item.frame, item.frame)
        x, y = _wire_xy(seq, item, frame)
        return mavlink2.MAVLink_mission_item_int_message(
            link.target_system, link.target_component, seq, frame, item.command, 0,
            int(item.autocontinue), *(float(p) for p in item.params), x, y, float(item.z),
            MISSION_TYPE,
        )  # fmt: skip

    def _request(
        self,
        subscription: Subscription,
        request: Message,
        wanted: Callable[[Message], bool],
        deadline: float,
        timeout: float,
        waited_for: str,
        what: str,
        mark: int,
        seq: int | None = None,
    ) -> Message:
        """Send ``request`` (again every :attr:`resend_s`, MISSION_RETRIES times at most)
        until a message ``wanted`` takes arrives; a MISSION_ACK that is not ACCEPTED (and not
        wanted) raises MissionRefusedError, giving up raises GcsTimeoutError naming
        ``waited_for``."""
        link = self._link
        sends = 0
        while True:
            link.send(request)
            sends += 1
            self.resends += sends > 1
            resend_at = min(deadline, time.monotonic() + self.resend_s)
            while (message := link.next_message(subscription, resend_at)) is not None:
                if wanted(message):
                    return message
                if message.get_type() == "MISSION_ACK":
                    result = int(message.type)
                    if result != mavlink2.MAV_MISSION_ACCEPTED:
                        raise MissionRefusedError(
                            what,
                            enum_name("MAV_MISSION_RESULT", result, strip=False),
                            link.reason(mark),
                            seq,
                        )
            if time.monotonic() >= deadline:
                raise GcsTimeoutError(waited_for, timeout, f"request sent {sends} times")
            if sends > MISSION_RETRIES:
                raise GcsTimeoutError(
                    waited_for, sends * self.resend_s, f"request sent {sends} times"
                )
