"""The MAVLink mission protocol: upload, download, clear, set-current, for mission_type MISSION.

Upload is atomic: items of a MISSION_COUNT transfer collect in a pending list, each validated
on arrival (command supported, frame supported, parameters finite and in range); the mission in
force is replaced only when the last item has arrived and MISSION_ACK ACCEPTED goes out. A
broken or timed-out upload leaves the old mission untouched. An out-of-sequence item is not
fatal: the expected item is requested again. A lost request is repeated after a wall-clock
timeout, a few times, then the transfer is cancelled.

On a lossy link (what a ground station's retries look like): a copy of an item already stored
that arrives within :data:`DUPLICATE_WINDOW_S` of our request for the next one is a duplicate
the network made, and is ignored (re-requesting on every copy would double the traffic for the
rest of the transfer); a later one is the ground station repeating itself because our request
was lost, and the expected item is requested again at once. A repeat of the last item of a
completed upload from the same ground station means our MISSION_ACK was lost: it is sent
again. While one ground station uploads, another
one's MISSION_COUNT is DENIED. A MISSION_COUNT above the capacity (parameter ``MIS_CAPACITY``,
home included) is NO_SPACE. Fence and rally missions are UNSUPPORTED.

A mission is put in force only once the vehicle has stored it (``on_change``, which the
autopilot makes write the mission file atomically): a mission a ground station has seen
acknowledged survives a crash. If it cannot be stored (``on_change`` raises OSError: a full
disk), the upload, clear or empty upload is answered MAV_MISSION_ERROR with a STATUSTEXT that
says why, and the old mission stays in force, on the vehicle as in the file.

Item 0 is home (ArduPilot convention): a download reports the vehicle's home as item 0, and an
uploaded item 0 is kept but never flown. Old clients' MISSION_ITEM / MISSION_REQUEST are
answered in kind.

Frames: GLOBAL (altitude above mean sea level), GLOBAL_RELATIVE_ALT (above home),
GLOBAL_TERRAIN_ALT (above the ground under the item; the emulated ground is flat, see
``autopilot.mission``), LOCAL_NED (metres from home) and MISSION (for items without a place).
The ``_INT`` variants (GLOBAL_INT 5, GLOBAL_RELATIVE_ALT_INT 6, GLOBAL_TERRAIN_ALT_INT 11) are
accepted on upload and stored as the plain frame they mean (:func:`plain_frame`): the MAVLink
spec deprecates them (MISSION_ITEM_INT says by itself that x and y are integers), and
ArduPilot reports the plain frames in MISSION_ITEM_INT downloads, which is what ground stations
show and save (MAVProxy's ``wp list`` and ``wp save``, a QGC WPL file round trip). A download
therefore reports the plain frame, in MISSION_ITEM_INT and MISSION_ITEM alike.

Must not import: ``firmware_sim.autopilot``, ``firmware_sim.plant``.
"""

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.link import Peer

Send = Callable[[Any, Peer | None], None]
StatusText = Callable[[int, str, Peer | None], None]

DEFAULT_CAPACITY = 1000
"""Items a MISSION_COUNT may announce when no parameter says otherwise (the vehicle passes
``MIS_CAPACITY``)."""
REQUEST_TIMEOUT_S = 1.0
REQUEST_RETRIES = 5
DUPLICATE_WINDOW_S = 0.05
"""An old item this soon after our request for the next one is a network duplicate (wall s):
far longer than a loopback or radio round trip's jitter, far shorter than any ground
station's resend timeout (MAVSDK, QGroundControl and ``gcs_tools`` wait hundreds of ms)."""

NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
NAV_LOITER_TURNS = mavlink.MAV_CMD_NAV_LOITER_TURNS
NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME
NAV_RETURN_TO_LAUNCH = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_LAND = mavlink.MAV_CMD_NAV_LAND
NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
NAV_DELAY = mavlink.MAV_CMD_NAV_DELAY
DO_JUMP = mavlink.MAV_CMD_DO_JUMP
DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
DO_SET_PARAMETER = mavlink.MAV_CMD_DO_SET_PARAMETER

NAV_COMMANDS = frozenset(
    {NAV_WAYPOINT, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND,
     NAV_TAKEOFF, NAV_DELAY}
)  # fmt: skip
DO_COMMANDS = frozenset({DO_JUMP, DO_CHANGE_SPEED, DO_SET_PARAMETER})
POSITION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_TAKEOFF})
"""Commands whose x, y, z give a place (zero latitude and longitude mean "here")."""

MAV_FRAME_GLOBAL: int = mavlink.MAV_FRAME_GLOBAL
PLACELESS_COMMANDS = frozenset({NAV_RETURN_TO_LAUNCH, NAV_DELAY})
"""Navigation commands without a place, which may come in MAV_FRAME_MISSION."""
PLAIN_FRAMES: dict[int, int] = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
"""Each deprecated ``_INT`` frame and the plain frame it means (the module docstring says
why the plain one is stored and reported)."""
GLOBAL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)
TERRAIN_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
)
LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED})
FRAMES = (
    GLOBAL_FRAMES | RELATIVE_FRAMES | TERRAIN_FRAMES | LOCAL_FRAMES | {mavlink.MAV_FRAME_MISSION}
)


def plain_frame(frame: int) -> int:
    """``frame``, or the plain frame a deprecated ``_INT`` frame means (6 -> 3)."""
    return PLAIN_FRAMES.get(frame, frame)


@dataclass(frozen=True)
class MissionItem:
    """One mission item, frame-neutral: x and y are degrees for global frames, metres north
    and east for LOCAL_NED; z is metres (up for global frames, down for LOCAL_NED)."""

    command: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True

    def is_global(self) -> bool:
        """Whether x and y are latitude and longitude."""
        return self.frame in GLOBAL_FRAMES | RELATIVE_FRAMES | TERRAIN_FRAMES

    def to_int_message(self, seq: int, current: bool, target: tuple[int, int]) -> Any:
        """MISSION_ITEM_INT for this item, in its (plain) frame: x and y in degE7 for a global
        frame, metres times 1e4 for a local one."""
        if self.is_global():
            x, y = round(self.x * 1e7), round(self.y * 1e7)
        else:
            x, y = round(self.x * 1e4), round(self.y * 1e4)  # the spec's local scaling
        return mavlink.MAVLink_mission_item_int_message(
            target[0], target[1], seq, self.frame, self.command, int(current),
            int(self.autocontinue), self.param1, self.param2, self.param3, self.param4, x, y,
            self.z, mavlink.MAV_MISSION_TYPE_MISSION,
        )  # fmt: skip

    def to_float_message(self, seq: int, current: bool, target: tuple[int, int]) -> Any:
        """Legacy MISSION_ITEM for this item, in its (plain) frame."""
        return mavlink.MAVLink_mission_item_message(
            target[0], target[1], seq, self.frame, self.command, int(current),
            int(self.autocontinue), self.param1, self.param2, self.param3, self.param4,
            self.x, self.y, self.z, mavlink.MAV_MISSION_TYPE_MISSION,
        )  # fmt: skip


def item_from_message(message: Any) -> MissionItem:
    """A MissionItem from MISSION_ITEM_INT or MISSION_ITEM, in the plain frame
    (:func:`plain_frame`)."""
    frame = plain_frame(int(message.frame))
    x, y = float(message.x), float(message.y)
    if message.get_type() == "MISSION_ITEM_INT":
        if frame in GLOBAL_FRAMES | RELATIVE_FRAMES | TERRAIN_FRAMES:
            x, y = x / 1e7, y / 1e7
        else:
            x, y = x / 1e4, y / 1e4
    return MissionItem(
        command=int(message.command), frame=frame, param1=float(message.param1),
        param2=float(message.param2), param3=float(message.param3), param4=float(message.param4),
        x=x, y=y, z=float(message.z), autocontinue=bool(message.autocontinue),
    )  # fmt: skip


def validate(item: MissionItem, seq: int, count: int, parameter_count: int) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT that refuses ``item`` at ``seq``."""
    if seq == 0:
        return int(mavlink.MAV_MISSION_ACCEPTED)  # home: kept, never flown
    if item.command not in NAV_COMMANDS | DO_COMMANDS:
        return int(mavlink.MAV_MISSION_UNSUPPORTED)
    if item.frame not in FRAMES:
        return int(mavlink.MAV_MISSION_UNSUPPORTED_FRAME)
    params = (item.param1, item.param2, item.param3, item.param4)
    for index, value in enumerate(params):
        if not math.isfinite(value):
            return int(mavlink.MAV_MISSION_INVALID_PARAM1) + index
    if item.command in NAV_COMMANDS:
        if item.frame == mavlink.MAV_FRAME_MISSION:
            if item.command in PLACELESS_COMMANDS:
                return int(mavlink.MAV_MISSION_ACCEPTED)  # QGroundControl sends these so
            return int(mavlink.MAV_MISSION_UNSUPPORTED_FRAME)
        for index, value in enumerate((item.x, item.y, item.z)):
            if not math.isfinite(value):
                return int(mavlink.MAV_MISSION_INVALID_PARAM5_X) + index
        if item.is_global() and not (-90 <= item.x <= 90 and -180 <= item.y <= 180):
            return int(mavlink.MAV_MISSION_INVALID_PARAM5_X)
    if item.command in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_DELAY) and item.param1 < 0:
        return int(mavlink.MAV_MISSION_INVALID_PARAM1)  # a hold or delay cannot be negative
    if item.command == NAV_LOITER_TURNS and not item.param1 > 0:
        return int(mavlink.MAV_MISSION_INVALID_PARAM1)
    if item.command == DO_JUMP and not (1 <= item.param1 < count and item.param2 >= -1):
        if not 1 <= item.param1 < count:
            return int(mavlink.MAV_MISSION_INVALID_PARAM1)
        return int(mavlink.MAV_MISSION_INVALID_PARAM2)
    if item.command == DO_CHANGE_SPEED and not item.param2 > 0 and item.param2 != -1:
        return int(mavlink.MAV_MISSION_INVALID_PARAM2)
    if item.command == DO_SET_PARAMETER and not 0 <= item.param1 < parameter_count:
        return int(mavlink.MAV_MISSION_INVALID_PARAM1)
    return int(mavlink.MAV_MISSION_ACCEPTED)


@dataclass
class _Upload:
    peer: Peer
    system: int
    component: int
    count: int
    items: list[MissionItem]
    requested_at: float
    retries: int = 0


class MissionProtocol:
    """Serves the mission of one vehicle to every ground station."""

    def __init__(
        self,
        send: Send,
        statustext: StatusText,
        parameter_count: Callable[[], int],
        on_change: Callable[[list[MissionItem]], None],
        wall_clock: Callable[[], float] = time.monotonic,
        capacity: Callable[[], int] = lambda: DEFAULT_CAPACITY,
    ) -> None:
        self.on_set_current: Callable[[int], None] = lambda seq: None
        """Called when a ground station picks the current item (the vehicle jumps there)."""
        self._send = send
        self._statustext = statustext
        self._parameter_count = parameter_count
        self._on_change = on_change
        self._clock = wall_clock
        self._capacity = capacity
        self.items: list[MissionItem] = []
        """The mission in force; item 0 is home."""
        self.current = 0
        self.home = MissionItem(command=NAV_WAYPOINT, frame=mavlink.MAV_FRAME_GLOBAL)
        """Item 0 of every download: the vehicle's home (set by the autopilot at boot)."""
        self._upload: _Upload | None = None
        self._finished: tuple[Peer, int, int, int] | None = None
        """The last completed upload: its peer, count and target, for re-sending a lost ACK."""
        self._legacy: set[Peer] = set()

    def load(self, items: list[MissionItem]) -> None:
        """Put a stored mission in force (at boot), without telling anyone."""
        self.items = list(items)
        self.current = 1 if len(items) > 1 else 0

    # -- upload -----------------------------------------------------------------------------

    def handle_mission_count(self, peer: Peer, message: Any) -> None:
        target = (message.get_srcSystem(), message.get_srcComponent())
        if int(message.mission_type) != mavlink.MAV_MISSION_TYPE_MISSION:
            self._ack(peer, target, mavlink.MAV_MISSION_UNSUPPORTED, int(message.mission_type))
            return
        if self._upload is not None and self._upload.peer is not peer:
            self._ack(peer, target, mavlink.MAV_MISSION_DENIED)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "Mission upload already running",
                             peer)  # fmt: skip
            return
        count = int(message.count)
        capacity = self._capacity()
        if count > capacity:
            self._ack(peer, target, mavlink.MAV_MISSION_NO_SPACE)
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"Mission of {count} items refused: room for {capacity} "
                             "(MIS_CAPACITY)", peer)  # fmt: skip
            return
        self._finished = None
        if count == 0:
            self._ack(peer, target, self._replace([], peer))
            return
        self._upload = _Upload(peer, target[0], target[1], count, [], self._clock())
        self._request(self._upload)

    def handle_mission_item_int(self, peer: Peer, message: Any) -> None:
        self._receive_item(peer, message)

    def handle_mission_item(self, peer: Peer, message: Any) -> None:
        self._legacy.add(peer)
        self._receive_item(peer, message)

    def _receive_item(self, peer: Peer, message: Any) -> None:
        if int(message.mission_type) != mavlink.MAV_MISSION_TYPE_MISSION:
            return
        seq = int(message.seq)
        upload = self._upload
        if upload is None or upload.peer is not peer:
            finished = self._finished
            if finished is not None and finished[0] is peer and seq == finished[1] - 1:
                # The last item again: our ACCEPTED was lost on the way.
                self._ack(peer, (finished[2], finished[3]), mavlink.MAV_MISSION_ACCEPTED)
            return  # otherwise not in a transfer with this peer: the spec says ignore
        expected = len(upload.items)
        if seq < expected and self._clock() - upload.requested_at < DUPLICATE_WINDOW_S:
            return  # a network copy of an item we have; our request for the next is on its way
        if seq != expected:
            upload.requested_at = self._clock()
            self._request(upload)  # out of sequence: ask again for the one we need
            return
        item = item_from_message(message)
        result = validate(item, seq, upload.count, self._parameter_count())
        target = (upload.system, upload.component)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None
            self._ack(peer, target, result)
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"Mission item {seq} refused (MAV_MISSION_RESULT {result})",
                             peer)  # fmt: skip
            return
        upload.items.append(item)
        if len(upload.items) == upload.count:
            self._upload = None
            result = self._replace(upload.items, peer)
            self._ack(peer, target, result)
            if result == mavlink.MAV_MISSION_ACCEPTED:
                self._finished = (peer, upload.count, upload.system, upload.component)
                self._statustext(mavlink.MAV_SEVERITY_INFO,
                                 f"Mission of {upload.count} items accepted", None)  # fmt: skip
            return
        upload.retries = 0
        upload.requested_at = self._clock()
        self._request(upload)

    def _request(self, upload: _Upload) -> None:
        seq = len(upload.items)
        target = (upload.system, upload.component)
        if upload.peer in self._legacy:
            message = mavlink.MAVLink_mission_request_message(
                *target, seq, mavlink.MAV_MISSION_TYPE_MISSION
            )
        else:
            message = mavlink.MAVLink_mission_request_int_message(
                *target, seq, mavlink.MAV_MISSION_TYPE_MISSION
            )
        self._send(message, upload.peer)

    def service(self) -> None:
        """Each tick: repeat a lost request, or give up on a silent uploader."""
        upload = self._upload
        if upload is None or self._clock() - upload.requested_at < REQUEST_TIMEOUT_S:
            return
        if upload.retries >= REQUEST_RETRIES or not upload.peer.connected:
            self._upload = None
            self._ack(upload.peer, (upload.system, upload.component),
                      mavlink.MAV_MISSION_OPERATION_CANCELLED)  # fmt: skip
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             "Mission upload timed out; old mission kept", upload.peer)  # fmt: skip
            return
        upload.retries += 1
        upload.requested_at = self._clock()
        self._request(upload)

    # -- download, clear, current -----------------------------------------------------------

    def handle_mission_request_list(self, peer: Peer, message: Any) -> None:
        target = (message.get_srcSystem(), message.get_srcComponent())
        if int(message.mission_type) != mavlink.MAV_MISSION_TYPE_MISSION:
            self._ack(peer, target, mavlink.MAV_MISSION_UNSUPPORTED, int(message.mission_type))
            return
        self._send(
            mavlink.MAVLink_mission_count_message(
                *target, len(self.items), mavlink.MAV_MISSION_TYPE_MISSION
            ),
            peer,
        )

    def handle_mission_request_int(self, peer: Peer, message: Any) -> None:
        self._send_item(peer, message, legacy=False)

    def handle_mission_request(self, peer: Peer, message: Any) -> None:
        self._send_item(peer, message, legacy=True)

    def _send_item(self, peer: Peer, message: Any, legacy: bool) -> None:
        target = (message.get_srcSystem(), message.get_srcComponent())
        if int(message.mission_type) != mavlink.MAV_MISSION_TYPE_MISSION:
            self._ack(peer, target, mavlink.MAV_MISSION_UNSUPPORTED, int(message.mission_type))
            return
        seq = int(message.seq)
        if not 0 <= seq < len(self.items):
            self._ack(peer, target, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        item = self.home if seq == 0 else self.items[seq]
        build = item.to_float_message if legacy else item.to_int_message
        self._send(build(seq, seq == self.current, target), peer)

    def handle_mission_ack(self, peer: Peer, message: Any) -> None:
        """A ground station's ACK ends its download; during its own upload, a refusal (for
        instance OPERATION_CANCELLED) cancels the upload and keeps the old mission."""
        upload = self._upload
        refused = int(message.type) != mavlink.MAV_MISSION_ACCEPTED
        if upload is not None and upload.peer is peer and refused:
            self._upload = None
            self._statustext(mavlink.MAV_SEVERITY_INFO,
                             "Mission upload cancelled; old mission kept", peer)  # fmt: skip

    def handle_mission_clear_all(self, peer: Peer, message: Any) -> None:
        target = (message.get_srcSystem(), message.get_srcComponent())
        if int(message.mission_type) not in (mavlink.MAV_MISSION_TYPE_MISSION,
                                             mavlink.MAV_MISSION_TYPE_ALL):  # fmt: skip
            self._ack(peer, target, mavlink.MAV_MISSION_UNSUPPORTED, int(message.mission_type))
            return
        self._finished = None
        self._ack(peer, target, self._replace([], peer))

    def handle_mission_set_current(self, peer: Peer, message: Any) -> None:
        seq = int(message.seq)
        if not 0 < seq < len(self.items):
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission item {seq} does not exist",
                             peer)  # fmt: skip
            return
        self.set_current(seq)
        self.on_set_current(seq)

    def set_current(self, seq: int) -> None:
        """Make ``seq`` the current item and tell every ground station."""
        self.current = seq
        self.send_current()

    def send_current(self) -> None:
        """MISSION_CURRENT to every link."""
        self._send(
            mavlink.MAVLink_mission_current_message(self.current, len(self.items), 0, 0), None
        )

    def reached(self, seq: int) -> None:
        """MISSION_ITEM_REACHED to every link."""
        self._send(mavlink.MAVLink_mission_item_reached_message(seq), None)

    def _replace(self, items: list[MissionItem], peer: Peer) -> int:
        """Put ``items`` in force once the vehicle has stored them: MAV_MISSION_ACCEPTED, or
        MAV_MISSION_ERROR with the old mission kept (and a STATUSTEXT to ``peer`` saying why)
        when ``on_change`` could not store them."""
        new = [replace(item) for item in items]
        try:
            self._on_change(new)
        except OSError as error:
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"Mission not stored, old mission kept: {error}", peer)  # fmt: skip
            return int(mavlink.MAV_MISSION_ERROR)
        self.items = new
        self.current = 1 if len(items) > 1 else 0
        self.send_current()
        return int(mavlink.MAV_MISSION_ACCEPTED)

    def _ack(self, peer: Peer, target: tuple[int, int], result: int, mission_type: int = 0) -> None:
        self._send(mavlink.MAVLink_mission_ack_message(*target, result, mission_type), peer)
