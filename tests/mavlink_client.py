"""A pymavlink ground station for the vehicle tests (identity, parameters, commands, hostile
input, missions and AUTO flights; the MAVProxy end-to-end run uses its helpers): one class,
:class:`Gcs`, that reads everything the vehicle sends, beats a GCS HEARTBEAT, keeps a
history, reassembles STATUSTEXT, and speaks the mission protocol one message at a time, so
that a test can break a transfer wherever it wants (lose a request, send an item out of
sequence, go silent) or run a whole upload or download in one call.

Mission items on the test side are :class:`Item`: latitude and longitude in degrees (metres
north and east in MAV_FRAME_LOCAL_NED), altitude in metres, as a user writes them;
:meth:`Gcs.send_item` puts one on the wire as MISSION_ITEM_INT (degE7) or, for a legacy
client, MISSION_ITEM (float).

Synchronisation is never a sleep: every wait reads messages until a condition holds, inside a
wall-clock bound that only a broken build reaches, and fails naming what it waited for, the
last message of that kind, the STATUSTEXT seen and the end of the vehicle's log.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.support import VehicleProcess

BOUND_S = 60.0
"""Wall-clock bound of any one wait: generous, reached only when something is broken."""
GCS_SYSTEM, GCS_COMPONENT = 255, 190
VEHICLE_SYSTEM, VEHICLE_COMPONENT = 1, 1
HEARTBEAT_PERIOD_S = 0.2
STATUSTEXT_CHUNK = 50
EARTH_RADIUS_M = 6378137.0
"""The sphere of the flat-earth offsets below (WGS-84 equatorial radius, as ArduPilot)."""

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
RELATIVE_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
REQUESTS = ("MISSION_REQUEST_INT", "MISSION_REQUEST")

PLAIN_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
"""The deprecated ``_INT`` frames and the plain frames they mean: the vehicle takes either on
upload and reports the plain one in every download (MISSION_ITEM_INT and MISSION_ITEM)."""
FLOAT32_DEG = 4e-6

RESULT_NAMES = {value: entry.name for value, entry in mavlink.enums["MAV_MISSION_RESULT"].items()}


def result_name(result: int) -> str:
    """MAV_MISSION_RESULT ``result`` by name, for assertion messages."""
    return f"{RESULT_NAMES.get(result, 'unknown')} ({result})"


def log_tail(vehicle: VehicleProcess, lines: int = 25) -> str:
    """Whether the vehicle still runs and the end of its stderr, for assertion messages."""
    code = vehicle.process.poll()
    state = "vehicle running" if code is None else f"vehicle exited with {code}"
    try:
        text = vehicle.log_path.read_text(errors="replace")
    except FileNotFoundError:
        return f"{state}; no vehicle log"
    return f"{state}; log tail:\n" + "\n".join(text.splitlines()[-lines:])


def float32(value: float) -> float:
    """``value`` as a float32 on the wire would carry it."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def send_heartbeat(conn: Any) -> None:
    """One GCS HEARTBEAT on ``conn``."""
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def pin_udpout(conn: Any, url: str) -> None:
    """On a ``udpout:`` ``url``, accept only datagrams from that address."""
    if url.startswith("udpout:"):
        # Only this vehicle's datagrams: another vehicle on the host (a concurrent test
        # run, also system 1) may still send to a port number the kernel just reused.
        host, port = url.split(":")[1:]
        conn.port.connect((host, int(port)))


# --- mission items --------------------------------------------------------------------------


@dataclass(frozen=True)
class Item:
    """One mission item as a ground station's user writes it."""

    command: int
    lat: float = 0.0
    """Degrees north (metres north in MAV_FRAME_LOCAL_NED)."""
    lon: float = 0.0
    """Degrees east (metres east in MAV_FRAME_LOCAL_NED)."""
    alt: float = 0.0
    """Metres: above home in the relative frames."""
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    frame: int = RELATIVE_INT

    def is_global(self) -> bool:
        return self.frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_MISSION)


def offset(home: tuple[float, float], north_m: float, east_m: float) -> tuple[float, float]:
    """(lat, lon) in degrees ``north_m`` north and ``east_m`` east of ``home`` (flat earth)."""
    lat = home[0] + math.degrees(north_m / EARTH_RADIUS_M)
    scale = math.cos(math.radians(0.5 * (home[0] + lat)))
    return lat, home[1] + math.degrees(east_m / (EARTH_RADIUS_M * scale))


def waypoint(
    home: tuple[float, float], north_m: float, east_m: float, alt_m: float, hold_s: float = 0.0
) -> Item:
    """NAV_WAYPOINT ``north_m``, ``east_m`` from home at ``alt_m`` above it."""
    lat, lon = offset(home, north_m, east_m)
    return Item(mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon, alt_m, param1=hold_s)


def home_item(home: tuple[float, float]) -> Item:
    """What a ground station puts at seq 0 (home; the vehicle keeps it but never flies it)."""
    return Item(mavlink.MAV_CMD_NAV_WAYPOINT, home[0], home[1], 0.0,
                frame=mavlink.MAV_FRAME_GLOBAL_INT)  # fmt: skip


def item_position(message: Any) -> tuple[float, float, float]:
    """(lat °, lon °, z) of a downloaded MISSION_ITEM_INT or MISSION_ITEM."""
    if message.get_type() == "MISSION_ITEM_INT":
        return message.x / 1e7, message.y / 1e7, float(message.z)
    return float(message.x), float(message.y), float(message.z)


# --- a ground station -----------------------------------------------------------------------


class Gcs:
    """A pymavlink ground station (system 255) on one of the vehicle's endpoints.

    Every read goes through :meth:`receive`, which beats a GCS HEARTBEAT every
    :data:`HEARTBEAT_PERIOD_S` wall seconds while :attr:`beating`, keeps the newest vehicle
    time (``time_boot_ms``), the newest vehicle HEARTBEAT and every message in
    :attr:`history`, and reassembles STATUSTEXT chunks into :attr:`texts`.

    ``bound_s`` is the wall-clock bound of every wait (connecting included) unless a wait
    names its own; with ``standby`` the constructor waits for a STANDBY heartbeat (past
    BOOT), otherwise for the vehicle's first HEARTBEAT of any state; with ``standby`` None it
    waits for nothing once connected (a heartbeat comes once a second: a test that starts
    vehicles by the dozen asks the vehicle something instead).
    """

    def __init__(
        self,
        vehicle: VehicleProcess,
        url: str,
        component: int = GCS_COMPONENT,
        bound_s: float = BOUND_S,
        standby: bool | None = True,
    ) -> None:
        self.vehicle = vehicle
        self.url = url
        self.component = component
        self.bound_s = bound_s
        self.beating = True
        self.beat_at = -math.inf
        """Wall (monotonic) time of our last HEARTBEAT."""
        self.texts: list[str] = []
        self.history: list[Any] = []
        self.received_at: list[float] = []
        """Wall (monotonic) time at which each message of :attr:`history` was read."""
        self.vehicle_ms = -1
        self._chunks: dict[int, dict[int, str]] = {}
        deadline = time.monotonic() + bound_s
        while True:
            assert vehicle.process.poll() is None, (
                f"vehicle exited with {vehicle.process.returncode} before {url} opened\n"
                f"{log_tail(vehicle)}"
            )
            try:
                self.conn: Any = mavutil.mavlink_connection(
                    url,
                    source_system=GCS_SYSTEM,
                    source_component=component,
                    dialect="ardupilotmega",
                    retries=0,
                )
                break
            except ConnectionRefusedError:
                assert time.monotonic() < deadline, f"{url} not listening within {bound_s} s"
                time.sleep(0.05)  # the firmware opens its listener after its imports
        assert self.conn.mavlink20(), "the client is not MAVLink 2: set MAVLINK20 before connecting"
        pin_udpout(self.conn, url)
        if standby is None:
            return
        if not standby:
            self.heartbeat = self.wait("the vehicle's first HEARTBEAT", "HEARTBEAT")
            return
        # Past BOOT: the plant is connected, so arming and flying are possible.
        self.heartbeat = self.wait(
            "a STANDBY heartbeat",
            "HEARTBEAT",
            lambda m: m.system_status == mavlink.MAV_STATE_STANDBY,
        )

    def close(self) -> None:
        self.conn.close()

    # -- reading ----------------------------------------------------------------------------

    def beat(self) -> None:
        """A GCS HEARTBEAT if one is due."""
        now = time.monotonic()
        if self.beating and now - self.beat_at >= HEARTBEAT_PERIOD_S:
            send_heartbeat(self.conn)
            self.beat_at = now

    def receive(self, timeout_s: float = 0.05) -> Any:
        """The next message from the vehicle, or None after ``timeout_s``."""
        self.beat()
        message = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if message is None or message.get_type() == "BAD_DATA":
            return None
        if message.get_srcSystem() != VEHICLE_SYSTEM:
            return None
        self.history.append(message)
        self.received_at.append(time.monotonic())
        if hasattr(message, "time_boot_ms"):
            self.vehicle_ms = max(self.vehicle_ms, int(message.time_boot_ms))
        kind = message.get_type()
        if kind == "HEARTBEAT" and message.get_srcComponent() == VEHICLE_COMPONENT:
            self.heartbeat = message
        elif kind == "STATUSTEXT":
            self._statustext(message)
        return message

    def _statustext(self, message: Any) -> None:
        text = str(message.text)
        if message.id == 0:
            self.texts.append(text)
            return
        parts = self._chunks.setdefault(int(message.id), {})
        parts[int(message.chunk_seq)] = text
        if len(text) < STATUSTEXT_CHUNK:
            self.texts.append("".join(parts[i] for i in sorted(parts)))
            del self._chunks[int(message.id)]

    def mark(self) -> int:
        """An index into :attr:`history`: where "from now on" starts."""
        return len(self.history)

    def since(self, start: int, types: str | tuple[str, ...]) -> list[Any]:
        """Every message of ``types`` in :attr:`history` from :meth:`mark` ``start``."""
        names = (types,) if isinstance(types, str) else types
        return [m for m in self.history[start:] if m.get_type() in names]

    def wait(
        self,
        what: str,
        types: str | tuple[str, ...],
        condition: Callable[[Any], bool] = lambda m: True,
        bound_s: float | None = None,
        since: int | None = None,
    ) -> Any:
        """The first message of ``types`` for which ``condition`` holds, looking back to
        :meth:`mark` ``since`` first if given, then reading on, for ``bound_s`` (default
        :attr:`bound_s`); fails naming ``what``."""
        if bound_s is None:
            bound_s = self.bound_s
        names = (types,) if isinstance(types, str) else types
        for message in self.history[since:] if since is not None else ():
            if message.get_type() in names and condition(message):
                return message
        last = None
        deadline = time.monotonic() + bound_s
        while time.monotonic() < deadline:
            message = self.receive()
            if message is not None and message.get_type() in names:
                last = message
                if condition(message):
                    return message
        raise AssertionError(
            f"{what}: not seen within {bound_s} s wall (vehicle at {self.vehicle_ms} ms); "
            f"last {names}: {last}\nSTATUSTEXT: {self.texts}\n{log_tail(self.vehicle)}"
        )

    def read_for(self, wall_s: float) -> list[Any]:
        """Everything read during ``wall_s`` wall seconds (for protocol timers, which run on
        the wall clock by design)."""
        start = self.mark()
        deadline = time.monotonic() + wall_s
        while time.monotonic() < deadline:
            self.receive(min(0.05, max(0.0, deadline - time.monotonic())))
        return self.history[start:]

    def collect(self, vehicle_s: float, types: str | tuple[str, ...]) -> list[Any]:
        """Every message of ``types`` until the vehicle's clock advanced ``vehicle_s``."""
        names = (types,) if isinstance(types, str) else types
        if self.vehicle_ms < 0:
            self.wait("a time-stamped message", ("ATTITUDE", "LOCAL_POSITION_NED"))
        end_ms = self.vehicle_ms + vehicle_s * 1000
        deadline = time.monotonic() + self.bound_s
        found = []
        while self.vehicle_ms < end_ms:
            assert time.monotonic() < deadline, (
                f"vehicle time stuck at {self.vehicle_ms} ms, waiting for {end_ms:.0f} ms\n"
                f"{log_tail(self.vehicle)}"
            )
            message = self.receive()
            if message is not None and message.get_type() in names:
                found.append(message)
        return found

    def text_containing(self, fragment: str, start_texts: int = 0) -> str:
        """The first reassembled STATUSTEXT from index ``start_texts`` containing ``fragment``."""
        deadline = time.monotonic() + self.bound_s
        while True:
            found = [t for t in self.texts[start_texts:] if fragment in t]
            if found:
                return found[0]
            assert time.monotonic() < deadline, (
                f"no STATUSTEXT containing {fragment!r} within {self.bound_s} s; "
                f"got {self.texts[start_texts:]}"
            )
            self.receive()

    # -- commands, modes, parameters --------------------------------------------------------

    def ack(self, command: int) -> Any:
        ack = self.wait(f"COMMAND_ACK of {command}", "COMMAND_ACK", lambda m: m.command == command)
        assert (ack.target_system, ack.target_component) == (GCS_SYSTEM, self.component), (
            f"COMMAND_ACK of {command} addressed to {ack.target_system}/{ack.target_component}, "
            f"expected the requester {GCS_SYSTEM}/{self.component}"
        )
        return ack

    def command(self, command: int, *params: float) -> Any:
        """COMMAND_LONG ``command`` with up to 7 params; its COMMAND_ACK (asserted to be ours)."""
        values = [*params, *[0.0] * (7 - len(params))]
        self.conn.mav.command_long_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, command, 0, *values)
        return self.ack(command)

    def expect(self, result: int, command: int, *params: float) -> Any:
        ack = self.command(command, *params)
        assert ack.result == result, (
            f"command {command} {params}: result {ack.result}, expected {result}; "
            f"STATUSTEXT {self.texts[-3:]}"
        )
        return ack

    def set_mode(self, mode: int) -> None:
        """DO_SET_MODE to custom ``mode``, accepted, and a heartbeat in it."""
        self.expect(
            mavlink.MAV_RESULT_ACCEPTED,
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            mode,
        )
        self.wait(f"a heartbeat in mode {mode}", "HEARTBEAT", lambda m: m.custom_mode == mode)

    def armed(self) -> bool:
        """The armed bit of the next vehicle heartbeat."""
        beat = self.wait("a vehicle heartbeat", "HEARTBEAT", lambda m: m.get_srcComponent() == 1)
        return bool(beat.base_mode & ARMED)

    def arm(self) -> None:
        self.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def stream(self, message_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``message_id`` at ``rate_hz`` vehicle Hz."""
        self.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    message_id, round(1e6 / rate_hz))  # fmt: skip

    def read_param(self, name: str | None = None, index: int = -1) -> Any:
        """PARAM_VALUE answering PARAM_REQUEST_READ by ``name`` (index -1) or by ``index``."""
        start = self.mark()
        raw = (name or "").encode()
        self.conn.mav.param_request_read_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, raw, index)
        if name is not None:
            return self.wait(f"PARAM_VALUE {name}", "PARAM_VALUE", lambda m: m.param_id == name,
                             since=start)  # fmt: skip
        return self.wait(f"PARAM_VALUE #{index}", "PARAM_VALUE",
                         lambda m: m.param_index == index, since=start)  # fmt: skip

    def value(self, name: str) -> float:
        """The vehicle's value of ``name`` (:meth:`read_param` by name)."""
        return float(self.read_param(name).param_value)

    def send_set(
        self, name: str | bytes, value: float, param_type: int = REAL32, target: int = 1
    ) -> None:
        """PARAM_SET ``name`` = ``value`` to system ``target``, not waiting for the echo."""
        raw = name.encode() if isinstance(name, str) else name
        self.conn.mav.param_set_send(target, VEHICLE_COMPONENT, raw, value, param_type)

    def set_param(self, name: str, value: float, param_type: int = REAL32) -> Any:
        """PARAM_SET accepted: the PARAM_VALUE carrying the new value."""
        start = self.mark()
        self.send_set(name, value, param_type)
        return self.wait(
            f"PARAM_VALUE {name} = {value}",
            "PARAM_VALUE",
            lambda m: m.param_id == name and m.param_value == float32(value),
            since=start,
        )

    def table(self) -> dict[str, float]:
        """Every parameter by PARAM_REQUEST_LIST: name -> value."""
        self.conn.mav.param_request_list_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT)
        values: dict[int, Any] = {}

        def complete(message: Any) -> bool:
            values.setdefault(message.param_index, message)
            return len(values) == message.param_count

        self.wait("the whole parameter list", "PARAM_VALUE", complete)
        return {str(m.param_id): float(m.param_value) for m in values.values()}

    def attitude_ms(self) -> int:
        """``time_boot_ms`` of the next ATTITUDE."""
        return int(self.wait("ATTITUDE", "ATTITUDE").time_boot_ms)

    def home(self) -> tuple[float, float]:
        """(lat, lon) in degrees of HOME_POSITION, asked for with MAV_CMD_REQUEST_MESSAGE."""
        start = self.mark()
        self.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_REQUEST_MESSAGE,
                    mavlink.MAVLINK_MSG_ID_HOME_POSITION)  # fmt: skip
        home = self.wait("HOME_POSITION", "HOME_POSITION", since=start)
        return home.latitude / 1e7, home.longitude / 1e7

    # -- the mission protocol, one message at a time ----------------------------------------

    def send_count(self, count: int, mission_type: int = MISSION) -> None:
        self.conn.mav.mission_count_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, count, mission_type)

    def send_item(self, seq: int, item: Item, legacy: bool = False) -> None:
        """``item`` at ``seq`` as MISSION_ITEM_INT, or as MISSION_ITEM if ``legacy``."""
        if legacy:
            self.conn.mav.mission_item_send(
                VEHICLE_SYSTEM, VEHICLE_COMPONENT, seq, item.frame, item.command, 0, 1,
                item.param1, item.param2, item.param3, item.param4, item.lat, item.lon, item.alt,
                MISSION,
            )  # fmt: skip
            return
        scale = 1e7 if item.is_global() else 1e4
        self.conn.mav.mission_item_int_send(
            VEHICLE_SYSTEM, VEHICLE_COMPONENT, seq, item.frame, item.command, 0, 1,
            item.param1, item.param2, item.param3, item.param4, round(item.lat * scale),
            round(item.lon * scale), item.alt, MISSION,
        )  # fmt: skip

    def request(self, what: str, seq: int | None = None, since: int | None = None) -> Any:
        """The next MISSION_REQUEST_INT or MISSION_REQUEST addressed to us (for ``seq`` if
        given), or a MISSION_ACK that ends the transfer instead (returned, not raised)."""

        def ours(m: Any) -> bool:
            if (m.target_system, m.target_component) != (GCS_SYSTEM, self.component):
                return False
            return m.get_type() == "MISSION_ACK" or seq is None or m.seq == seq

        return self.wait(what, (*REQUESTS, "MISSION_ACK"), ours, since=since)

    def mission_ack(self, what: str, since: int | None = None) -> Any:
        """The next MISSION_ACK addressed to us."""
        return self.wait(
            what,
            "MISSION_ACK",
            lambda m: (m.target_system, m.target_component) == (GCS_SYSTEM, self.component),
            since=since,
        )

    def poll(
        self, types: str | tuple[str, ...], condition: Callable[[Any], bool], wall_s: float
    ) -> Any:
        """The first message of ``types`` read within ``wall_s`` for which ``condition``
        holds, or None: for a ground station's own resend timer."""
        names = (types,) if isinstance(types, str) else types
        deadline = time.monotonic() + wall_s
        while (remaining := deadline - time.monotonic()) > 0:
            message = self.receive(min(0.05, remaining))
            if message is not None and message.get_type() in names and condition(message):
                return message
        return None

    def _ours(self, message: Any) -> bool:
        return (message.target_system, message.target_component) == (GCS_SYSTEM, self.component)

    def upload(self, items: list[Item], legacy: bool = False, resend_s: float | None = None) -> Any:
        """Upload ``items`` (seq 0 first), answering every request with the item it asks for;
        the MISSION_ACK that ends the transfer. Requests arriving meanwhile are in
        :attr:`history`.

        With ``resend_s`` it behaves as a ground station on a lossy link does: silent for
        that long, it sends MISSION_COUNT again (before the first request) or the item last
        asked for (which also recovers a lost MISSION_ACK), within :attr:`bound_s`.
        """
        start = self.mark()
        self.send_count(len(items))
        if not items:
            return self.mission_ack("MISSION_ACK of an empty upload", since=start)
        what = f"a request or MISSION_ACK uploading {len(items)} items"
        deadline = time.monotonic() + self.bound_s
        last: int | None = None
        while True:
            if resend_s is None:
                message = self.request(what)
            else:
                message = self.poll((*REQUESTS, "MISSION_ACK"), self._ours, resend_s)
                if message is None:
                    assert time.monotonic() < deadline, f"{what}: none within {self.bound_s} s"
                    if last is None:
                        self.send_count(len(items))
                    else:
                        self.send_item(last, items[last], legacy)
                    continue
            if message.get_type() == "MISSION_ACK":
                return message
            assert 0 <= message.seq < len(items), (
                f"{message.get_type()} for seq {message.seq} of a {len(items)}-item upload"
            )
            last = message.seq
            self.send_item(message.seq, items[message.seq], legacy)

    def accept(
        self, items: list[Item], legacy: bool = False, resend_s: float | None = None
    ) -> None:
        """:meth:`upload`, asserted to end in MISSION_ACK ACCEPTED."""
        ack = self.upload(items, legacy, resend_s)
        assert ack.type == mavlink.MAV_MISSION_ACCEPTED, (
            f"upload of {len(items)} items ended in MISSION_ACK {result_name(ack.type)}, "
            f"expected ACCEPTED; STATUSTEXT {self.texts[-3:]}"
        )

    def download(
        self, legacy: bool = False, mission_type: int = MISSION, resend_s: float | None = None
    ) -> list[Any]:
        """MISSION_REQUEST_LIST, then every item by MISSION_REQUEST_INT (MISSION_REQUEST if
        ``legacy``), then our MISSION_ACK; the items received, in order. With ``resend_s``,
        each request unanswered that long is sent again (a lossy link), within
        :attr:`bound_s`."""
        mav = self.conn.mav

        def ask_until(what: str, send: Callable[[], None], types: str, match: Any) -> Any:
            start = self.mark()
            send()
            if resend_s is None:
                return self.wait(what, types, match, since=start)
            deadline = time.monotonic() + self.bound_s
            while (answer := self.poll(types, match, resend_s)) is None:
                assert time.monotonic() < deadline, f"{what}: not within {self.bound_s} s"
                send()
            return answer

        count = ask_until(
            "MISSION_COUNT",
            lambda: mav.mission_request_list_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, mission_type),
            "MISSION_COUNT",
            lambda m: True,
        ).count
        kind = "MISSION_ITEM" if legacy else "MISSION_ITEM_INT"
        ask = mav.mission_request_send if legacy else mav.mission_request_int_send
        items = []
        for seq in range(count):
            items.append(
                ask_until(
                    f"{kind} {seq} of {count}",
                    lambda s=seq: ask(VEHICLE_SYSTEM, VEHICLE_COMPONENT, s, mission_type),
                    kind,
                    lambda m, s=seq: m.seq == s,
                )
            )
        mav.mission_ack_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_MISSION_ACCEPTED,
                             mission_type)  # fmt: skip
        return items


def assert_mission(
    downloaded: list[Any], expected: Iterable[Item], what: str, float_upload: bool = False
) -> None:
    """``downloaded`` items 1.. equal ``expected`` items 1.. in command, frame (the plain one
    an ``_INT`` frame means, :data:`PLAIN_FRAMES`), params and position: lat/lon exact in degE7
    for MISSION_ITEM_INT, to float32 for MISSION_ITEM or if the mission went up as
    MISSION_ITEM (``float_upload``)."""
    wanted = list(expected)
    assert len(downloaded) == len(wanted), (
        f"{what}: downloaded {len(downloaded)} items, expected {len(wanted)}"
    )
    for message, item in list(zip(downloaded, wanted, strict=True))[1:]:
        got = (message.command, message.param1, message.param2, message.param3, message.param4)
        want = (item.command, item.param1, item.param2, item.param3, item.param4)
        assert got == want, f"{what}: item {message.seq} command and params {got}, sent {want}"
        plain = PLAIN_FRAMES.get(item.frame, item.frame)
        assert message.frame == plain, (
            f"{what}: item {message.seq} frame {message.frame}, sent {item.frame}: expected "
            f"the plain frame {plain}"
        )
        lat, lon, alt = item_position(message)
        if message.get_type() == "MISSION_ITEM_INT" and not float_upload:
            sent = (round(item.lat * 1e7), round(item.lon * 1e7))
            assert (message.x, message.y) == sent, (
                f"{what}: item {message.seq} at degE7 {message.x}, {message.y}, sent {sent}: "
                "the round trip must be exact to 1e-7 deg"
            )
        else:
            # float32 carries a latitude near 47 deg to within 2^-18 deg (about 4e-6 deg).
            error = max(abs(lat - item.lat), abs(lon - item.lon))
            assert error <= FLOAT32_DEG, (
                f"{what}: item {message.seq} at {lat:.8f}, {lon:.8f}, sent {item.lat:.8f}, "
                f"{item.lon:.8f}: off by {error:.2e} deg, limit {FLOAT32_DEG:.0e} deg (float32)"
            )
        assert abs(alt - item.alt) <= 1e-4, (
            f"{what}: item {message.seq} z {alt}, sent {item.alt}, limit 1e-4 m"
        )
