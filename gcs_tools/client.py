"""A Python ground-station client of one MAVLink vehicle: parameters, arming, modes, flight,
missions, motor faults and onboard logs.

What it is for: scripts, tests and the ``gcs`` CLI drive a vehicle (this project's emulator, or
any ArduCopter-like autopilot) through :class:`Vehicle`::

    with Vehicle.connect("tcp:127.0.0.1:5760") as vehicle:
        vehicle.set_mode("GUIDED")
        vehicle.arm()
        vehicle.takeoff(5.0)
        vehicle.wait_altitude(5.0, tolerance=0.3, timeout_s=30)

How it works:

- ``mavutil`` opens the link (``tcp:H:P``, ``udpout:H:P``, ``udpin:H:P``, ``udp:H:P``); the
  client frames and parses with its own MAVLink 2 ``ardupilotmega`` codec, so it neither
  depends on nor changes ``mavutil``'s process-wide dialect (:mod:`gcs_tools.framing` splits
  the frames and decodes LOG_DATA itself, the one message that comes by the ten thousand).
- One reader thread receives everything. It keeps the latest :class:`Telemetry` snapshot,
  reassembles chunked STATUSTEXT, and hands every message to the waiters that asked for it
  (a waiter subscribes *before* it sends its request, so no answer can slip past). Nothing
  else reads the socket, so no call can swallow another's message.
- The reader also keeps mission progress (the newest MISSION_CURRENT and the seqs of
  MISSION_ITEM_REACHED, :meth:`Vehicle.mission_progress`) and the newest "FAULTS"
  DEBUG_FLOAT_ARRAY (the faults the plant applies, and the motors switched off by command,
  :meth:`Vehicle.active_faults`).
- Missions follow the MAVLink mission protocol for mission_type MISSION (upload with
  MISSION_COUNT and MISSION_ITEM_INT answers, download with MISSION_REQUEST_INT, each step
  repeated after MISSION_RESEND_S, at most MISSION_RETRIES times). Motor faults come two
  ways, as on the vehicle: :meth:`Vehicle.inject_fault` sets its FLT_* parameters (any loss,
  any start; they persist across restarts, and a refusal comes back as a parameter refusal
  with the vehicle's reason), :meth:`Vehicle.fail_motor` / :meth:`Vehicle.restore_motor` send
  MAV_CMD_INJECT_FAILURE (a motor off now; run-time state that a restart clears).
- Onboard logs (:meth:`Vehicle.log_entries`, :meth:`Vehicle.download_log`,
  :meth:`Vehicle.erase_logs`) follow the MAVLink log protocol, in :mod:`gcs_tools.logs`, which
  reaches the link through :meth:`Vehicle.send`, :meth:`Vehicle.messages` and
  :meth:`Vehicle.take` (public: a script can speak any other protocol the same way).
- ``connect(..., tlog=PATH)`` records every packet of the session, both ways, as a
  MAVProxy-format ``.tlog`` (:mod:`gcs_tools.tlog`); off unless asked.
- A second thread sends the ground station's HEARTBEAT at 1 Hz of wall clock for as long as
  the client is open (the vehicle's ground-station-loss failsafe depends on it), until
  :meth:`Vehicle.close`.
- Every operation has a timeout and raises a :mod:`gcs_tools.errors` exception that says what
  was asked and what came back: a command answered with anything but MAV_RESULT_ACCEPTED
  raises :class:`CommandRefusedError` with the MAV_RESULT name and the vehicle's STATUSTEXT
  reason; a parameter the vehicle would not take raises :class:`ParameterRejectedError`.

Must not import: ``firmware_sim`` beyond ``core``, ``parameters`` and ``wire`` (a vehicle is
reached over MAVLink only); no ``zenoh``.
"""

from __future__ import annotations

import fnmatch
import math
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import Any, TypeAlias

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools import logs
from gcs_tools.errors import (
    CommandRefusedError,
    FaultInjectionDisabledError,
    GcsConnectionError,
    GcsError,
    GcsTimeoutError,
    GcsUsageError,
    MissionRefusedError,
    ParameterNotFoundError,
    ParameterRejectedError,
)
from gcs_tools.framing import FrameReader
from gcs_tools.logs import LogEntry
from gcs_tools.missions import CMD_WAYPOINT, FRAME_GLOBAL, Mission, Waypoint
from gcs_tools.tlog import TlogWriter, open_tlog
from gcs_tools.vocabulary import DEFAULT_TIMEOUT_S, FAULT_KINDS, MODES, MOTOR_COUNT, check_url

Message: TypeAlias = Any
"""A pymavlink message object (pymavlink ships no type information)."""

MODE_NAMES: dict[int, str] = {number: name for name, number in MODES.items()}

FORCE_ARM = 2989
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that arms past the pre-arm checks (ArduPilot)."""
FORCE_DISARM = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that disarms even in flight (ArduPilot)."""

HEARTBEAT_PERIOD_S = 1.0
"""The ground station's own HEARTBEAT period, wall clock."""
RESEND_S = 1.5
"""A request unanswered this long is sent again (a lost datagram), inside its timeout."""
PARAM_QUIET_S = 0.5
"""A parameter download silent this long re-requests the missing indices."""
REASON_WAIT_S = 0.5
"""After a refusal, how long to wait for the STATUSTEXT that says why."""
READ_POLL_S = 0.1
"""The reader thread wakes at least this often (to notice close() and stale text chunks)."""
TEXT_CHUNK_STALE_S = 0.3
"""A chunked STATUSTEXT whose next chunk has not come for this long is emitted as it is."""
STATUSTEXT_CHUNK = 50
"""Characters in one STATUSTEXT ``text``: a shorter chunk is the last of its text."""
TEXT_HISTORY = 256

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

INTEGER_PARAM_TYPES = frozenset(
    {
        mavlink2.MAV_PARAM_TYPE_UINT8,
        mavlink2.MAV_PARAM_TYPE_INT8,
        mavlink2.MAV_PARAM_TYPE_UINT16,
        mavlink2.MAV_PARAM_TYPE_INT16,
        mavlink2.MAV_PARAM_TYPE_UINT32,
        mavlink2.MAV_PARAM_TYPE_INT32,
    }
)
UDP_RECEIVE_BUFFER = 4 << 20
"""Bytes of socket receive buffer asked for on a UDP link (see ``Vehicle._open``)."""
PARAM_ID_LENGTH = 16

MISSION_RESEND_S = 0.5
"""A mission transfer step unanswered this long is sent again (MISSION_COUNT, an uploaded item,
an item request, MISSION_CLEAR_ALL), inside its timeout: the default of
:attr:`Vehicle.mission_resend_s`."""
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

FAULT_MAGNITUDES = (
    *(f"FLT_SPD_M{m}" for m in range(1, MOTOR_COUNT + 1)),
    *(f"FLT_THR_M{m}" for m in range(1, MOTOR_COUNT + 1)),
    "FLT_SUPPLY",
)
"""The fault magnitudes, in the order of the "FAULTS" array."""
FAULT_STARTS = ("FLT_START", *(f"FLT_START_M{m}" for m in range(1, MOTOR_COUNT + 1)))
"""The start times: shared (FLT_SUPPLY, and motors whose own start is -2), then per motor."""
FAULT_PARAMETERS = (
    "FAULT_ENABLE", *FAULT_STARTS, *FAULT_MAGNITUDES, "SIM_ENGINE_MUL", "SIM_ENGINE_FAIL",
)  # fmt: skip
"""Every parameter that shapes the vehicle's motor faults."""
FAULTS_ARRAY = ("FAULTS", 2)
"""name and array_id of the vehicle's DEBUG_FLOAT_ARRAY of active faults."""
FAULTS_OFF_BY_COMMAND = 9
"""Index in the "FAULTS" array of motor 1's switched-off-by-command flag (motors 1-4 follow)."""
FAULTS_WAIT_S = 2.5
"""How long :meth:`Vehicle.faults` waits for a first "FAULTS" array (the emulator sends it at
1 Hz of vehicle time; another autopilot never does)."""
FAULT_START_NOW = -1.0


# --- values ---------------------------------------------------------------------------------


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


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT, its chunks joined: MAV_SEVERITY number and text."""

    severity: int
    text: str
    number: int = 0
    """1 for the first text the client received, then counting up."""

    @property
    def severity_name(self) -> str:
        """MAV_SEVERITY name without its prefix (``WARNING``)."""
        return _enum_name("MAV_SEVERITY", self.severity)


@dataclass(frozen=True)
class Change:
    """One parameter a ``.parm`` file sets to another value than the vehicle has."""

    name: str
    old: float
    """The vehicle's value before."""
    new: float
    """The file's value."""
    line: int
    """Line of the file that sets it."""

    def __str__(self) -> str:
        return f"{self.name}: {_number(self.old)} -> {_number(self.new)}"


@dataclass(frozen=True)
class MissionProgress:
    """Mission progress as the vehicle reports it: MISSION_CURRENT and MISSION_ITEM_REACHED."""

    current: int = -1
    """seq of the newest MISSION_CURRENT; -1 before the first."""
    total: int = 0
    """MISSION_CURRENT ``total`` (items the vehicle holds, home included); 0 if not sent."""
    reached: frozenset[int] = frozenset()
    """seqs of the MISSION_ITEM_REACHED received since the client connected or since the last
    :meth:`Vehicle.start_mission`, :meth:`Vehicle.upload_mission` or
    :meth:`Vehicle.clear_mission`."""
    order: tuple[int, ...] = ()
    """The same, in the order they arrived (a DO_JUMP loop reaches a seq more than once)."""

    def summary(self) -> str:
        """One line for a person."""
        return f"current item {self.current} of {self.total}, reached {list(self.order)}"


@dataclass(frozen=True)
class ActiveFaults:
    """The motor faults the plant applies, from the vehicle's DEBUG_FLOAT_ARRAY "FAULTS"
    (array_id 2): losses in [0, 1], 0 healthy, whichever their source; and which motors are
    switched off by command."""

    speed_loss: tuple[float, ...]
    """Speed loss of motors 1-4."""
    thrust_loss: tuple[float, ...]
    """Thrust-effectiveness loss of motors 1-4."""
    supply_drop: float
    """All-motor supply drop."""
    time_us: int
    """Vehicle time of the array (its ``time_usec``)."""
    number: int = 0
    """1 for the first array the client received, then counting up."""
    off_by_command: tuple[int, ...] = ()
    """Motors (1-4) switched off by MAV_CMD_INJECT_FAILURE (:meth:`Vehicle.fail_motor`):
    run-time state, which a restart of the vehicle clears, unlike the FLT_* parameters."""

    def values(self) -> tuple[float, ...]:
        """The nine values in array order (speed m1-m4, thrust m1-m4, supply)."""
        return (*self.speed_loss, *self.thrust_loss, self.supply_drop)

    def healthy(self, tolerance: float = 1e-6) -> bool:
        """Whether every loss is 0 (within ``tolerance``)."""
        return all(abs(value) <= tolerance for value in self.values())

    def summary(self) -> str:
        """One line for a person."""
        speed = " ".join(f"{v:.3g}" for v in self.speed_loss)
        thrust = " ".join(f"{v:.3g}" for v in self.thrust_loss)
        off = ", ".join(f"m{motor}" for motor in self.off_by_command) or "none"
        return (
            f"speed loss m1-m4 {speed}; thrust loss m1-m4 {thrust}; supply drop "
            f"{self.supply_drop:.3g}; off by command: {off} (vehicle time "
            f"{self.time_us / 1e6:.1f} s)"
        )


# --- helpers --------------------------------------------------------------------------------


def _enum_name(enum: str, value: int, strip: bool = True) -> str:
    entry = mavlink2.enums.get(enum, {}).get(value)
    if entry is None:
        return f"{enum}({value})"
    name = str(entry.name)
    return name[len(enum) + 1 :] if strip and name.startswith(enum + "_") else name


def _command_name(command: int) -> str:
    return _enum_name("MAV_CMD", command, strip=False)


def float32(value: float) -> float:
    """``value`` rounded to the nearest IEEE float32, as PARAM_SET and PARAM_VALUE carry it.

    Raises GcsUsageError if it does not fit a float32 (|value| > 3.4e38).
    """
    try:
        rounded: float = struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:
        raise GcsUsageError(f"value {value!r} does not fit a MAVLink float32") from None
    return rounded


def same_float32(a: float, b: float) -> bool:
    """Whether ``a`` and ``b`` are the same parameter value once sent as float32."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    try:
        return float32(a) == float32(b)
    except GcsUsageError:
        return a == b


def shortest_float32(value: float) -> float:
    """The decimal with the fewest digits that is the same float32 as ``value``
    (17.1833 for the float32 nearest 17.1833, not 17.183300018310547)."""
    if not math.isfinite(value):
        return value
    target = float32(value)
    for digits in range(1, 10):
        candidate = float(f"{value:.{digits}g}")
        if float32(candidate) == target:
            return candidate
    return value


def _number(value: float) -> str:
    if math.isfinite(value) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(shortest_float32(value))


def _param_name(name: str) -> str:
    text = name.strip().upper()
    if not text or len(text) > PARAM_ID_LENGTH:
        raise GcsUsageError(
            f"parameter name {name!r} must be 1 to {PARAM_ID_LENGTH} characters (MAVLink param_id)"
        )
    return text


def _message_name(raw: str | bytes) -> str:
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\0", 1)[0]


def _ranges(indices: list[int]) -> str:
    """``[1, 2, 3, 7]`` as ``1-3, 7``."""
    parts: list[str] = []
    start = previous = None
    for index in sorted(indices):
        if start is None:
            start = previous = index
        elif previous is not None and index == previous + 1:
            previous = index
        else:
            parts.append(f"{start}" if start == previous else f"{start}-{previous}")
            start = previous = index
    if start is not None:
        parts.append(f"{start}" if start == previous else f"{start}-{previous}")
    return ", ".join(parts)


def fault_parameter_names(motor: int, kind: str) -> list[str]:
    """The FLT_* magnitudes a fault of ``kind`` (speed, thrust, supply) on ``motor`` (1-4, 0
    all) sets; raises GcsUsageError naming a bad motor or kind."""
    if kind not in FAULT_KINDS:
        raise GcsUsageError(f"fault type {kind!r} unknown; types are {', '.join(FAULT_KINDS)}")
    if isinstance(motor, bool) or not isinstance(motor, int) or not 0 <= motor <= MOTOR_COUNT:
        raise GcsUsageError(f"motor {motor!r} is not 0 (all) or 1-{MOTOR_COUNT}")
    if kind == "supply":
        if motor != 0:
            raise GcsUsageError(
                f"a supply drop affects all motors: motor {motor} given, use motor 0 (all)"
            )
        return ["FLT_SUPPLY"]
    prefix = "FLT_SPD_M" if kind == "speed" else "FLT_THR_M"
    motors = range(1, MOTOR_COUNT + 1) if motor == 0 else [motor]
    return [f"{prefix}{m}" for m in motors]


def check_loss(loss: float) -> float:
    """``loss`` if it is a fault magnitude (a number in [0, 1]); GcsUsageError otherwise."""
    if not (isinstance(loss, int | float) and math.isfinite(loss) and 0.0 <= loss <= 1.0):
        raise GcsUsageError(f"fault loss {loss!r} is not a number in [0, 1]")
    return float(loss)


def mission_command_name(command: int) -> str:
    """MAV_CMD name without its prefix (``NAV_WAYPOINT``), ``MAV_CMD(n)`` if unknown."""
    return _enum_name("MAV_CMD", command)


def mission_frame_name(frame: int) -> str:
    """MAV_FRAME name without its prefix (``GLOBAL_RELATIVE_ALT``), ``MAV_FRAME(n)`` if
    unknown."""
    return _enum_name("MAV_FRAME", frame)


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
                f"(|{label}| <= {limit:g} in frame {mission_frame_name(frame)})"
            )
    return round(item.x * LOCAL_SCALE), round(item.y * LOCAL_SCALE)


class _Subscription:
    """Messages of some types (and matching a test) that arrived since it was made."""

    def __init__(self, types: frozenset[str], match: Callable[[Message], bool] | None) -> None:
        self.types = types
        self.match = match
        self.items: deque[Message] = deque()


class _StatusTexts:
    """Reassembles chunked STATUSTEXT and keeps the recent texts, numbered."""

    def __init__(self) -> None:
        self.count = 0
        """Texts completed so far; a mark for :meth:`since`."""
        self._done: deque[StatusText] = deque(maxlen=TEXT_HISTORY)
        self._partial: dict[int, tuple[float, int, dict[int, str]]] = {}

    def add(self, message: Message, now: float) -> None:
        text = str(message.text)
        identifier = int(getattr(message, "id", 0))
        last = len(text.encode("utf-8", "replace")) < STATUSTEXT_CHUNK
        if identifier == 0:
            self._emit(int(message.severity), text)
            return
        _, severity, chunks = self._partial.get(identifier, (now, int(message.severity), {}))
        chunks[int(getattr(message, "chunk_seq", 0))] = text
        if last:
            self._partial.pop(identifier, None)
            self._emit(severity, "".join(chunks[i] for i in sorted(chunks)))
        else:
            self._partial[identifier] = (now, severity, chunks)

    def flush_stale(self, now: float) -> bool:
        """Emit chunked texts whose next chunk is overdue; True if any was emitted."""
        stale = [i for i, (t, _, _) in self._partial.items() if now - t > TEXT_CHUNK_STALE_S]
        for identifier in stale:
            _, severity, chunks = self._partial.pop(identifier)
            self._emit(severity, "".join(chunks[i] for i in sorted(chunks)))
        return bool(stale)

    def _emit(self, severity: int, text: str) -> None:
        self.count += 1
        self._done.append(StatusText(severity, text, self.count))

    def since(self, mark: int) -> list[StatusText]:
        """Texts completed after :attr:`count` was ``mark``."""
        return [text for text in self._done if text.number > mark]


# --- the client -----------------------------------------------------------------------------


class Vehicle:
    """One MAVLink vehicle, seen from a ground station. Make it with :meth:`connect`.

    Thread-safe: calls from several threads are fine (each waits for its own answers). Every
    method that talks to the vehicle takes ``timeout_s`` (default: the ``timeout_s`` given to
    :meth:`connect`) and raises :class:`GcsTimeoutError` naming what it waited for.
    """

    def __init__(
        self,
        connection: Any,
        url: str,
        source_system: int,
        source_component: int,
        timeout_s: float,
        tlog: TlogWriter | None = None,
    ) -> None:
        """Use :meth:`connect`; this takes an opened ``mavutil`` connection and starts the
        reader and heartbeat threads."""
        self.url = url
        self.tlog = tlog
        """Where the session's packets are recorded (None: not recorded)."""
        self.timeout_s = timeout_s
        self.source_system = source_system
        self.source_component = source_component
        self.target_system = 0
        """The vehicle's MAVLink system id, from its first HEARTBEAT."""
        self.target_component = 0
        self._connection = connection
        self._tcp = isinstance(connection, mavutil.mavtcp)
        self._socket: socket.socket = connection.port
        self._codec = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._codec.robust_parsing = True
        self._frames = FrameReader(self._codec)
        self._send_lock = threading.Lock()
        self._condition = threading.Condition()
        self._telemetry = Telemetry()
        self._subscriptions: list[_Subscription] = []
        self._texts = _StatusTexts()
        self._failure: str | None = None
        self._closing = threading.Event()
        self._closed = False
        self._started = time.monotonic()
        self._param_types: dict[str, int] = {}
        self.param_count: int | None = None
        """``param_count`` of the newest PARAM_VALUE (None before the first)."""
        self.heartbeats_sent = 0
        self.mission_count: int | None = None
        """``count`` of the newest MISSION_COUNT a download received (None before the first)."""
        self.mission_resend_s = MISSION_RESEND_S
        """Wall seconds a mission transfer step may go unanswered before it is sent again."""
        self.mission_resends = 0
        """Steps the last mission transfer sent again (0 on a clean link)."""
        self._progress = MissionProgress()
        self._active_faults: ActiveFaults | None = None
        self._reader = threading.Thread(target=self._read_loop, name="gcs-reader", daemon=True)
        self._beater = threading.Thread(
            target=self._heartbeat_loop, name="gcs-heartbeat", daemon=True
        )
        self._reader.start()
        self._beater.start()

    # -- connection -------------------------------------------------------------------------

    @classmethod
    def connect(
        cls,
        url: str,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        source_system: int = 255,
        source_component: int = mavlink2.MAV_COMP_ID_MISSIONPLANNER,
        tlog: str | Path | None = None,
    ) -> Vehicle:
        """Open ``url`` and wait for the vehicle's HEARTBEAT.

        ``timeout_s`` bounds the whole connect (a TCP port that refuses is retried until
        then) and is the default timeout of every later call. ``tlog``: record the session's
        packets, both ways, in MAVProxy's ``.tlog`` format (a ``.tlog`` file to append to, a
        directory for a fresh timestamped file, or None / ``none`` for no recording; see
        :func:`gcs_tools.tlog.open_tlog`). Raises GcsTimeoutError naming the url and the
        timeout, GcsUsageError for a malformed url or a tlog that cannot be written.
        """
        check_url(url)
        if not timeout_s > 0:
            raise GcsUsageError(f"timeout {timeout_s!r} s must be positive")
        deadline = time.monotonic() + timeout_s
        recorder = open_tlog(tlog)
        try:
            connection = cls._open(url, timeout_s, deadline, source_system, source_component)
        except BaseException:
            if recorder is not None:
                recorder.close()
            raise
        vehicle = cls(connection, url, source_system, source_component, timeout_s, recorder)
        try:
            with vehicle._condition:
                vehicle._wait_locked(
                    lambda: vehicle.target_system != 0,
                    deadline,
                    timeout_s,
                    f"a vehicle HEARTBEAT on {url}",
                )
        except BaseException:
            vehicle.close()
            raise
        return vehicle

    @staticmethod
    def _open(
        url: str, timeout_s: float, deadline: float, source_system: int, source_component: int
    ) -> Any:
        retry = threading.Event()  # never set: its wait() is an interruptible bounded pause
        while True:
            try:
                # retries=0: one attempt per call (mavutil would print and sleep between its
                # own); this loop retries a refused TCP port until the deadline instead.
                connection = mavutil.mavlink_connection(
                    url,
                    source_system=source_system,
                    source_component=source_component,
                    retries=0,
                    autoreconnect=False,
                )
                if not url.startswith("tcp:"):
                    # A log download streams thousands of datagrams a second: a receive
                    # buffer of the default 208 KB overflows whenever the reader thread is
                    # descheduled for a few ms. The kernel caps this at net.core.rmem_max.
                    with suppress(OSError):
                        connection.port.setsockopt(
                            socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER
                        )
                return connection
            except OSError as error:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not url.startswith("tcp:"):
                    if url.startswith("tcp:"):
                        raise GcsTimeoutError(
                            f"a vehicle HEARTBEAT on {url}", timeout_s, f"connect: {error}"
                        ) from None
                    raise GcsConnectionError(f"cannot open {url}: {error}") from None
                retry.wait(min(0.2, remaining))

    def close(self) -> None:
        """Stop the heartbeat and the reader, close the link. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._closing.set()
        current = threading.current_thread()
        for thread in (self._beater, self._reader):
            if thread is not current and thread.is_alive():
                thread.join(timeout=2.0)
        with suppress(OSError):
            self._connection.close()
        with self._condition:
            if self._failure is None:
                self._failure = "closed by the client"
            self._condition.notify_all()
        if self.tlog is not None:
            self.tlog.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    # -- telemetry --------------------------------------------------------------------------

    def telemetry(self) -> Telemetry:
        """The latest telemetry snapshot (HEARTBEAT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED,
        ATTITUDE)."""
        with self._condition:
            return self._telemetry

    def statustexts(self, after: int = 0) -> list[StatusText]:
        """The vehicle's recent STATUSTEXT messages numbered above ``after``, oldest first
        (the last few hundred are kept)."""
        with self._condition:
            return self._texts.since(after)

    def wait_for(
        self, predicate: Callable[[Telemetry], bool], timeout_s: float, what: str
    ) -> Telemetry:
        """Wait until ``predicate(telemetry snapshot)`` holds; return that snapshot.

        Raises GcsTimeoutError naming ``what`` and the last snapshot.
        """
        deadline = time.monotonic() + timeout_s
        with self._condition:
            self._wait_locked(
                lambda: predicate(self._telemetry),
                deadline,
                timeout_s,
                what,
                lambda: f"last telemetry: {self._telemetry.summary()}",
            )
            return self._telemetry

    def wait_altitude(
        self, altitude_m: float, tolerance_m: float = 0.3, timeout_s: float | None = None
    ) -> Telemetry:
        """Wait until the altitude above home is within ``tolerance_m`` of ``altitude_m``."""
        return self.wait_for(
            lambda t: abs(t.relative_alt_m - altitude_m) <= tolerance_m,
            self._timeout(timeout_s),
            f"altitude {altitude_m:g} ± {tolerance_m:g} m above home",
        )

    def wait_disarmed(self, timeout_s: float | None = None) -> Telemetry:
        """Wait for a HEARTBEAT that says disarmed."""
        return self.wait_for(
            lambda t: not t.armed, self._timeout(timeout_s), "a disarmed HEARTBEAT"
        )

    def wait_mode(self, name: str, timeout_s: float | None = None) -> Telemetry:
        """Wait for a HEARTBEAT in mode ``name``."""
        number = _mode_number(name)
        return self.wait_for(
            lambda t: t.custom_mode == number,
            self._timeout(timeout_s),
            f"a HEARTBEAT in mode {name.upper()} (custom_mode {number})",
        )

    # -- parameters -------------------------------------------------------------------------

    def params(self, timeout_s: float | None = None) -> dict[str, float]:
        """Every parameter of the vehicle, by name (in index order).

        PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for every index still missing
        whenever the download goes quiet, until all ``param_count`` arrived. On timeout the
        GcsTimeoutError lists the missing indices.
        """
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout
        by_index: dict[int, tuple[str, float]] = {}
        count: int | None = None
        with self._subscribe({"PARAM_VALUE"}) as subscription:
            self._send(
                mavlink2.MAVLink_param_request_list_message(
                    self.target_system, self.target_component
                )
            )
            quiet_at = time.monotonic() + PARAM_QUIET_S
            while count is None or len(by_index) < count:
                message = self._next(subscription, min(deadline, quiet_at))
                now = time.monotonic()
                if message is not None:
                    name = _message_name(message.param_id)
                    self._param_types[name] = int(message.param_type)
                    count = int(message.param_count)
                    self.param_count = count
                    index = int(message.param_index)
                    if 0 <= index < count:
                        by_index[index] = (name, float(message.param_value))
                    quiet_at = now + PARAM_QUIET_S
                    continue
                if now >= deadline:
                    if count is None:
                        detail = "no PARAM_VALUE arrived"
                    else:
                        missing = [i for i in range(count) if i not in by_index]
                        detail = (
                            f"received {len(by_index)} of {count}; missing indices "
                            f"{_ranges(missing)}"
                        )
                    raise GcsTimeoutError(f"every parameter from {self.url}", timeout, detail)
                if count is None:
                    self._send(
                        mavlink2.MAVLink_param_request_list_message(
                            self.target_system, self.target_component
                        )
                    )
                else:
                    for index in range(count):
                        if index not in by_index:
                            self._send(
                                mavlink2.MAVLink_param_request_read_message(
                                    self.target_system, self.target_component, b"", index
                                )
                            )
                quiet_at = now + PARAM_QUIET_S
        return {name: value for _, (name, value) in sorted(by_index.items())}

    def param(self, name: str, timeout_s: float | None = None) -> float:
        """The vehicle's value of parameter ``name`` (PARAM_REQUEST_READ by name).

        Raises ParameterNotFoundError if the vehicle answers PARAM_ERROR (no such name).
        """
        key = _param_name(name)
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = self._text_mark()
        request = mavlink2.MAVLink_param_request_read_message(
            self.target_system, self.target_component, key.encode("ascii"), -1
        )
        with self._subscribe({"PARAM_VALUE", "PARAM_ERROR"}, self._about(key)) as subscription:
            message = self._request(subscription, request, deadline, timeout, f"{key} value")
            if message.get_type() == "PARAM_ERROR":
                reason = self._reason(mark)
                error = _enum_name("MAV_PARAM_ERROR", int(message.error), strip=False)
                raise ParameterNotFoundError(
                    f"{self.url} has no parameter {key} ({error})"
                    + (f": {reason}" if reason else "")
                )
            self._param_types[key] = int(message.param_type)
            self.param_count = int(message.param_count)
            return float(message.param_value)

    def set_param(self, name: str, value: float, timeout_s: float | None = None) -> float:
        """Set parameter ``name`` to ``value``; return the value the vehicle echoed.

        Waits for the PARAM_VALUE of that name. If PARAM_ERROR arrives, or the echoed value
        is not ``value`` rounded to float32, raises ParameterRejectedError with the vehicle's
        STATUSTEXT reason and the value still in force. The emulator answers a refused set
        with STATUSTEXT and PARAM_ERROR alone (no PARAM_VALUE, for MAVSDK's sake; see
        ``firmware_sim.mavlink.params``), so after a PARAM_ERROR the value in force is read
        (PARAM_REQUEST_READ); a vehicle that echoes the old value without PARAM_ERROR gets a
        moment for a PARAM_ERROR that may follow.
        """
        key = _param_name(name)
        wanted = float(value)
        float32(wanted)  # fits a PARAM_SET at all
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout
        if key not in self._param_types:
            self.param(key, timeout)  # its type, and whether it exists
        mark = self._text_mark()
        request = mavlink2.MAVLink_param_set_message(
            self.target_system,
            self.target_component,
            key.encode("ascii"),
            wanted,
            self._param_types[key],
        )
        with self._subscribe({"PARAM_VALUE", "PARAM_ERROR"}, self._about(key)) as subscription:
            answer = self._request(
                subscription, request, deadline, timeout, f"the PARAM_VALUE echo of {key}"
            )
            error: Message | None = answer if answer.get_type() == "PARAM_ERROR" else None
            echoed = None if error is not None else float(answer.param_value)
            if echoed is not None and same_float32(echoed, wanted):
                return echoed
            if error is None:
                # The old value echoed: a vehicle that says why does so in a PARAM_ERROR
                # that follows the value (ArduPilot's PERMISSION_DENIED does).
                late = self._next(subscription, time.monotonic() + REASON_WAIT_S)
                if late is not None and late.get_type() == "PARAM_ERROR":
                    error = late
        reason = self._reason(mark)
        if error is not None and int(error.error) == _DOES_NOT_EXIST:
            raise ParameterNotFoundError(f"{self.url} has no parameter {key}: {reason}")
        if echoed is None:
            with suppress(GcsTimeoutError):  # the refusal is the news; its value a detail
                echoed = self.param(key, max(deadline - time.monotonic(), RESEND_S))
        code = "" if error is None else _enum_name("MAV_PARAM_ERROR", int(error.error), False)
        raise ParameterRejectedError(key, wanted, echoed, reason, code)

    def diff_params(self, path: Path | str, timeout_s: float | None = None) -> list[Change]:
        """The parameters the ``.parm`` file ``path`` sets to other values than the vehicle
        has (beyond float32 rounding), in file order; the later line wins for a name set
        twice. Raises ParameterFileError for a malformed file, ParameterNotFoundError naming
        every line whose name the vehicle does not have."""
        # Imported here: a session that does not touch .parm files need not load it (``parm``
        # alone, without the parameter declarations, whose flight-core imports pull numba).
        from firmware_sim.parameters import parm

        entries = parm.read_parm(path)
        current = self.params(timeout_s)
        wanted: dict[str, parm.ParmEntry] = {}
        for entry in entries:
            wanted.pop(entry.name, None)  # keep file order of the line that wins
            wanted[entry.name] = entry
        unknown = [entry for entry in wanted.values() if entry.name not in current]
        if unknown:
            lines = ", ".join(f"{path}:{entry.line} {entry.name}" for entry in unknown)
            raise ParameterNotFoundError(f"{self.url} has no parameter(s): {lines}")
        return [
            Change(entry.name, current[entry.name], entry.value, entry.line)
            for entry in wanted.values()
            if not same_float32(current[entry.name], entry.value)
        ]

    def reset_params(self, timeout_s: float | None = None) -> None:
        """Every parameter back to its default (MAV_CMD_PREFLIGHT_STORAGE param1 2), answered
        once the vehicle has written its parameter file. Raises CommandRefusedError."""
        self.command(
            mavlink2.MAV_CMD_PREFLIGHT_STORAGE,
            (2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            "parameter reset",
            self._timeout(timeout_s),
        )

    def load_params(
        self, path: Path | str, dry_run: bool = False, timeout_s: float | None = None
    ) -> list[Change]:
        """Set the parameters of the ``.parm`` file ``path`` that differ from the vehicle's
        (only those); return that diff. ``dry_run`` only computes it.

        Checked before anything is set: the file parses and every name exists. A value the
        vehicle refuses raises ParameterRejectedError naming the file line and how many
        changes before it were applied.
        """
        changes = self.diff_params(path, timeout_s)
        if dry_run:
            return changes
        for applied, change in enumerate(changes):
            try:
                self.set_param(change.name, change.new, timeout_s)
            except ParameterRejectedError as error:
                raise ParameterRejectedError(
                    error.name,
                    error.requested,
                    error.kept,
                    f"{path}:{change.line}: {error.reason} ({applied} of {len(changes)} "
                    "changes applied before it)",
                    error.error,
                ) from error
        return changes

    def save_params(self, path: Path | str, timeout_s: float | None = None) -> dict[str, float]:
        """Write every parameter of the vehicle to the ``.parm`` file ``path`` (atomically,
        with ``firmware_sim.parameters.parm.write_parm``); return what was written."""
        from firmware_sim.parameters import parm  # here for the reason in diff_params

        values = self.params(timeout_s)
        written: dict[str, float | int] = {}
        for name, value in values.items():
            if self._param_types.get(name) in INTEGER_PARAM_TYPES and value.is_integer():
                written[name] = int(value)
            else:
                written[name] = shortest_float32(value)
        header = (
            f"Parameters of system {self.target_system} at {self.url}, saved by gcs_tools.\n"
            f"{len(written)} parameters."
        )
        parm.write_parm(path, written, header)
        return values

    # -- commands ---------------------------------------------------------------------------

    def command(
        self,
        command: int,
        params: tuple[float, float, float, float, float, float, float],
        what: str,
        timeout_s: float | None = None,
    ) -> None:
        """Send COMMAND_LONG ``command`` and wait for its COMMAND_ACK.

        Raises CommandRefusedError (``what`` says what was asked) for any result but
        MAV_RESULT_ACCEPTED, with the STATUSTEXT the vehicle sent about it; resends with an
        incremented ``confirmation`` if no ACK comes (a lost datagram).
        """
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = self._text_mark()
        name = _command_name(command)

        def ours(message: Message) -> bool:
            target = int(getattr(message, "target_system", 0))
            return int(message.command) == command and target in (0, self.source_system)

        with self._subscribe({"COMMAND_ACK"}, ours) as subscription:
            attempt = 0
            while True:
                self._send(
                    mavlink2.MAVLink_command_long_message(
                        self.target_system, self.target_component, command, attempt % 256,
                        *params,
                    )
                )  # fmt: skip
                resend_at = min(deadline, time.monotonic() + RESEND_S)
                ack = self._next(subscription, resend_at)
                while ack is not None and int(ack.result) == mavlink2.MAV_RESULT_IN_PROGRESS:
                    resend_at = deadline  # the vehicle is working on it: do not resend
                    ack = self._next(subscription, resend_at)
                if ack is not None:
                    break
                if time.monotonic() >= deadline:
                    raise GcsTimeoutError(
                        f"the COMMAND_ACK of {name} ({what})", timeout, f"sent {attempt + 1} times"
                    )
                attempt += 1
        result = int(ack.result)
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            raise CommandRefusedError(
                what, name, _enum_name("MAV_RESULT", result, strip=False), self._reason(mark)
            )

    def arm(self, force: bool = False, timeout_s: float | None = None) -> None:
        """Arm (``force``: past the pre-arm checks, param2 2989); confirmed by HEARTBEAT."""
        timeout = self._timeout(timeout_s)
        what = "force-arm" if force else "arm"
        self.command(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
            (1.0, float(FORCE_ARM) if force else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            what,
            timeout,
        )
        self.wait_for(lambda t: t.armed, timeout, "an armed HEARTBEAT")

    def disarm(self, force: bool = False, timeout_s: float | None = None) -> None:
        """Disarm (``force``: even in flight, param2 21196); confirmed by HEARTBEAT."""
        timeout = self._timeout(timeout_s)
        what = "force-disarm" if force else "disarm"
        self.command(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
            (0.0, float(FORCE_DISARM) if force else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            what,
            timeout,
        )
        self.wait_disarmed(timeout)

    def reboot(self, force: bool = False, timeout_s: float | None = None) -> Telemetry:
        """Reboot the autopilot in place (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 1; ``force``:
        even armed, param6 REBOOT_SHUTDOWN_CONDITIONS_FORCE); returns the first telemetry of
        the new boot (its ``time_boot_ms`` starts again from 0). The connection stays open.

        Raises CommandRefusedError (armed without ``force``), GcsTimeoutError."""
        timeout = self._timeout(timeout_s)
        # The vehicle time this boot has reached: the next boot's telemetry starts below it.
        before = self.wait_for(
            lambda t: t.time_boot_ms > 0, timeout, "telemetry with the vehicle's time"
        ).time_boot_ms
        self.command(
            mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            (1.0, 0.0, 0.0, 0.0, 0.0,
             float(mavlink2.REBOOT_SHUTDOWN_CONDITIONS_FORCE) if force else 0.0, 0.0),
            "force-reboot" if force else "reboot",
            timeout,
        )  # fmt: skip
        return self.wait_for(
            lambda t: t.time_boot_ms < before, timeout, "telemetry of the rebooted vehicle"
        )

    def set_mode(self, name: str, timeout_s: float | None = None) -> None:
        """Switch to mode ``name`` (GUIDED, LOITER, RTL, LAND, AUTO) with MAV_CMD_DO_SET_MODE
        and MAV_MODE_FLAG_CUSTOM_MODE_ENABLED; confirmed by HEARTBEAT custom_mode."""
        number = _mode_number(name)
        timeout = self._timeout(timeout_s)
        self.command(
            mavlink2.MAV_CMD_DO_SET_MODE,
            (float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number), 0, 0, 0, 0, 0),
            f"mode {name.upper()}",
            timeout,
        )
        self.wait_mode(name, timeout)

    def takeoff(self, altitude_m: float, timeout_s: float | None = None) -> None:
        """GUIDED and armed: climb to ``altitude_m`` above home (MAV_CMD_NAV_TAKEOFF param7).
        Returns once accepted; :meth:`wait_altitude` waits for the climb."""
        self.command(
            mavlink2.MAV_CMD_NAV_TAKEOFF,
            (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, float(altitude_m)),
            f"takeoff to {altitude_m:g} m",
            timeout_s,
        )

    def land(self, timeout_s: float | None = None) -> None:
        """Land here (MAV_CMD_NAV_LAND); confirmed by a HEARTBEAT in LAND."""
        timeout = self._timeout(timeout_s)
        self.command(
            mavlink2.MAV_CMD_NAV_LAND,
            (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan),
            "land",
            timeout,
        )
        self.wait_mode("LAND", timeout)

    def rtl(self, timeout_s: float | None = None) -> None:
        """Return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH); confirmed by a HEARTBEAT in RTL."""
        timeout = self._timeout(timeout_s)
        self.command(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH, (0, 0, 0, 0, 0, 0, 0), "RTL", timeout)
        self.wait_mode("RTL", timeout)

    def goto(
        self, lat_deg: float, lon_deg: float, relative_alt_m: float, timeout_s: float | None = None
    ) -> None:
        """GUIDED, flying: fly to ``lat_deg``, ``lon_deg`` at ``relative_alt_m`` above home
        (SET_POSITION_TARGET_GLOBAL_INT, frame GLOBAL_RELATIVE_ALT_INT, position only).

        MAVLink has no acknowledgement of position targets, so the client follows the target
        with MAV_CMD_GET_MESSAGE_INTERVAL as a barrier: a warning STATUSTEXT that arrives
        before the barrier's ACK is the vehicle refusing the target (CommandRefusedError).
        """
        for label, value, limit in (("latitude", lat_deg, 90.0), ("longitude", lon_deg, 180.0)):
            if not math.isfinite(value) or abs(value) > limit:
                raise GcsUsageError(f"{label} {value!r} is not a number in [-{limit:g}, {limit:g}]")
        if not math.isfinite(relative_alt_m):
            raise GcsUsageError(f"altitude {relative_alt_m!r} m is not a finite number")
        target = mavlink2.MAVLink_set_position_target_global_int_message(
            self._boot_ms(), self.target_system, self.target_component,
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
        """GUIDED, flying: fly to ``north_m``, ``east_m``, ``down_m`` from home
        (SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, position only). Refusals as
        :meth:`goto`."""
        for label, value in (("north", north_m), ("east", east_m), ("down", down_m)):
            if not math.isfinite(value):
                raise GcsUsageError(f"{label} {value!r} m is not a finite number")
        target = mavlink2.MAVLink_set_position_target_local_ned_message(
            self._boot_ms(), self.target_system, self.target_component,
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

    def _position_target(
        self, target: Message, what: str, kind: str, timeout_s: float | None
    ) -> None:
        mark = self._text_mark()
        self._send(target)
        self.command(
            mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL,
            (float(mavlink2.MAVLINK_MSG_ID_HEARTBEAT), 0, 0, 0, 0, 0, 0),
            f"barrier after {kind}",
            timeout_s,
        )
        with self._condition:
            warnings = [t for t in self._texts.since(mark) if t.severity <= _WARNING]
        if warnings:
            raise CommandRefusedError(
                what, kind, "STATUSTEXT " + warnings[0].severity_name,
                "; ".join(t.text for t in warnings),
            )  # fmt: skip

    # -- missions ---------------------------------------------------------------------------

    def upload_mission(self, mission: Mission, timeout_s: float | None = None) -> None:
        """Replace the vehicle's mission with ``mission`` (home as item 0, then its items).

        MISSION_COUNT (mission_type MISSION), then each MISSION_REQUEST_INT or MISSION_REQUEST
        is answered with MISSION_ITEM_INT (in the item's frame made plain, :data:`PLAIN_FRAMES`;
        latitude and longitude in degE7). Done on MISSION_ACK ACCEPTED; any other result raises
        MissionRefusedError with the MAV_MISSION_RESULT name, the item the vehicle refused and
        its STATUSTEXT reason (the vehicle keeps its old mission). An item that cannot be
        encoded raises GcsUsageError before anything is sent.

        On a lossy link: silent for :attr:`mission_resend_s`, it sends MISSION_COUNT again
        (before the first request) or the item last asked for (our item, the vehicle's next
        request or its MISSION_ACK was lost; the vehicle answers a repeat with the request or
        the ACK). After MISSION_RETRIES repeats of one step without the vehicle moving on, or
        at ``timeout_s``, it raises GcsTimeoutError naming the item.
        :attr:`mission_resends` counts the repeats.
        """
        items = mission.all_items()
        messages = [self._item_message(seq, item) for seq, item in enumerate(items)]
        count = len(messages)
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = self._text_mark()
        what = f"upload of a {count}-item mission to {self.url}"
        self.mission_resends = 0
        with self._subscribe(
            {"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"}, self._mission_ours
        ) as subscription:
            announce = mavlink2.MAVLink_mission_count_message(
                self.target_system, self.target_component, count, MISSION_TYPE
            )
            self._send(announce)
            last: int | None = None  # the item the vehicle last asked for
            sends = 1  # times the current step (MISSION_COUNT, or item ``last``) went out
            while True:
                resend_at = min(deadline, time.monotonic() + self.mission_resend_s)
                message = self._next(subscription, resend_at)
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
                            sends * self.mission_resend_s,
                            f"{step} sent {sends} times, no request for the next item and no "
                            "MISSION_ACK came",
                        )
                    self._send(announce if last is None else messages[last])
                    sends += 1
                    self.mission_resends += 1
                    continue
                if message.get_type() == "MISSION_ACK":
                    result = int(message.type)
                    if result == mavlink2.MAV_MISSION_ACCEPTED:
                        self._reset_progress()
                        return
                    raise MissionRefusedError(
                        what,
                        _enum_name("MAV_MISSION_RESULT", result, strip=False),
                        self._reason(mark),
                        last,
                        "" if last is None else mission_command_name(items[last].command),
                    )
                seq = int(message.seq)
                if 0 <= seq < count:
                    sends = sends + 1 if seq == last else 1
                    last = seq
                    self._send(messages[seq])

    def download_mission(self, timeout_s: float | None = None) -> Mission:
        """The vehicle's mission: item 0 (home) and the items after it.

        MISSION_REQUEST_LIST, then MISSION_REQUEST_INT for each item, each request sent again
        if its answer has not come within :attr:`mission_resend_s` (MISSION_RETRIES times at
        most, then GcsTimeoutError naming the item); MISSION_ACK ACCEPTED at the end.
        :attr:`mission_count` keeps the count the vehicle gave. Frames come back plain
        (:data:`PLAIN_FRAMES`), whichever form the vehicle reports. A vehicle that holds no
        mission answers count 0: the Mission then has no items and a home of zeros (frame
        GLOBAL), since the vehicle sent none. A MISSION_ACK error raises MissionRefusedError.
        """
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = self._text_mark()
        what = f"mission download from {self.url}"
        self.mission_resends = 0
        with self._subscribe(
            {"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"},
            self._mission_ours,
        ) as subscription:
            answer = self._mission_request(
                subscription,
                mavlink2.MAVLink_mission_request_list_message(
                    self.target_system, self.target_component, MISSION_TYPE
                ),
                lambda m: m.get_type() == "MISSION_COUNT",
                deadline, timeout, f"the MISSION_COUNT of the {what}", what, mark,
            )  # fmt: skip
            count = int(answer.count)
            self.mission_count = count
            waypoints: list[Waypoint] = []
            for seq in range(count):
                item = self._mission_request(
                    subscription,
                    mavlink2.MAVLink_mission_request_int_message(
                        self.target_system, self.target_component, seq, MISSION_TYPE
                    ),
                    _is_item(seq),
                    deadline, timeout, f"mission item {seq} of {count} of the {what}", what,
                    mark, seq,
                )  # fmt: skip
                waypoints.append(_waypoint(item))
            self._send(
                mavlink2.MAVLink_mission_ack_message(
                    self.target_system, self.target_component,
                    mavlink2.MAV_MISSION_ACCEPTED, MISSION_TYPE,
                )
            )  # fmt: skip
        if not waypoints:
            return Mission(Waypoint(CMD_WAYPOINT, FRAME_GLOBAL), [])
        return Mission(waypoints[0], waypoints[1:])

    def clear_mission(self, timeout_s: float | None = None) -> None:
        """Delete the vehicle's mission (MISSION_CLEAR_ALL, mission_type MISSION), confirmed
        by MISSION_ACK ACCEPTED; another result raises MissionRefusedError."""
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = self._text_mark()
        what = f"mission clear on {self.url}"
        with self._subscribe({"MISSION_ACK"}, self._mission_ours) as subscription:
            self._mission_request(
                subscription,
                mavlink2.MAVLink_mission_clear_all_message(
                    self.target_system, self.target_component, MISSION_TYPE
                ),
                lambda m: int(m.type) == mavlink2.MAV_MISSION_ACCEPTED,
                deadline, timeout, f"the MISSION_ACK of the {what}", what, mark,
            )  # fmt: skip
        self._reset_progress()

    def set_current_item(self, seq: int, timeout_s: float | None = None) -> None:
        """Make mission item ``seq`` the current one (MISSION_SET_CURRENT), confirmed by a
        MISSION_CURRENT of ``seq``. A vehicle that sends none but a warning STATUSTEXT (no
        such item) raises CommandRefusedError with that text."""
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
            raise GcsUsageError(f"mission item {seq!r} is not a sequence number (0 or more)")
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = self._text_mark()
        request = mavlink2.MAVLink_mission_set_current_message(
            self.target_system, self.target_component, seq
        )
        with self._subscribe({"MISSION_CURRENT"}, lambda m: int(m.seq) == seq) as subscription:
            sends = 0
            while True:
                self._send(request)
                sends += 1
                if self._next(subscription, min(deadline, time.monotonic() + RESEND_S)):
                    return
                with self._condition:
                    warnings = [t for t in self._texts.since(mark) if t.severity <= _WARNING]
                if warnings:
                    raise CommandRefusedError(
                        f"current mission item {seq}", "MISSION_SET_CURRENT",
                        "STATUSTEXT " + warnings[0].severity_name,
                        "; ".join(t.text for t in warnings),
                    )  # fmt: skip
                if time.monotonic() >= deadline:
                    raise GcsTimeoutError(
                        f"a MISSION_CURRENT of item {seq} from {self.url}",
                        timeout,
                        f"MISSION_SET_CURRENT sent {sends} times",
                    )

    def start_mission(self, first_item: int = 0, timeout_s: float | None = None) -> None:
        """Fly the mission (MAV_CMD_MISSION_START; ``first_item`` 0: from the current item),
        confirmed by a HEARTBEAT in AUTO. Forgets the items reached before."""
        if isinstance(first_item, bool) or not isinstance(first_item, int) or first_item < 0:
            raise GcsUsageError(f"first mission item {first_item!r} is not 0 or more")
        timeout = self._timeout(timeout_s)
        self._reset_progress()
        self.command(
            mavlink2.MAV_CMD_MISSION_START,
            (float(first_item), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            "mission start" + (f" from item {first_item}" if first_item else ""),
            timeout,
        )
        self.wait_mode("AUTO", timeout)

    def mission_progress(self) -> MissionProgress:
        """The newest MISSION_CURRENT and the MISSION_ITEM_REACHED seqs, from the reader."""
        with self._condition:
            return self._progress

    def wait_reached(self, seq: int, timeout_s: float | None = None) -> MissionProgress:
        """Wait for a MISSION_ITEM_REACHED of ``seq`` (one received since the last start,
        upload or clear counts); return the progress then."""
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout
        with self._condition:
            self._wait_locked(
                lambda: seq in self._progress.reached,
                deadline,
                timeout,
                f"MISSION_ITEM_REACHED of item {seq} from {self.url}",
                lambda: f"{self._progress.summary()}; last telemetry: {self._telemetry.summary()}",
            )
            return self._progress

    # -- faults -----------------------------------------------------------------------------

    def fail_motor(self, motor: int, timeout_s: float | None = None) -> None:
        """Switch ``motor`` (1-4, 0 all) off with MAV_CMD_INJECT_FAILURE (FAILURE_UNIT_SYSTEM_MOTOR,
        FAILURE_TYPE_OFF), as MAVSDK's Failure plugin and PX4's ``failure motor off`` do.

        Run-time state of the running vehicle: no parameter changes, and a restart of the
        vehicle clears it (:meth:`inject_fault` sets FLT_* parameters, which persist).
        :meth:`restore_motor` undoes it. Raises CommandRefusedError with the vehicle's reason
        (FAULT_ENABLE 0: DENIED)."""
        self._inject_failure(motor, mavlink2.FAILURE_TYPE_OFF, "off", timeout_s)

    def restore_motor(self, motor: int, timeout_s: float | None = None) -> None:
        """Undo :meth:`fail_motor` for ``motor`` (1-4, 0 all): MAV_CMD_INJECT_FAILURE
        FAILURE_TYPE_OK. Faults set through FLT_* parameters stay (:meth:`clear_faults`)."""
        self._inject_failure(motor, mavlink2.FAILURE_TYPE_OK, "back on", timeout_s)

    def _inject_failure(self, motor: int, kind: int, verb: str, timeout_s: float | None) -> None:
        if isinstance(motor, bool) or not isinstance(motor, int) or not 0 <= motor <= MOTOR_COUNT:
            raise GcsUsageError(f"motor {motor!r} is not 0 (all) or 1-{MOTOR_COUNT}")
        who = "every motor" if motor == 0 else f"motor {motor}"
        params = (float(mavlink2.FAILURE_UNIT_SYSTEM_MOTOR), float(kind), float(motor), 0.0,
                  0.0, 0.0, 0.0)  # fmt: skip
        self.command(mavlink2.MAV_CMD_INJECT_FAILURE, params, f"{who} {verb}", timeout_s)

    def inject_fault(
        self,
        motor: int,
        kind: str,
        loss: float,
        at_s: float | None = None,
        timeout_s: float | None = None,
    ) -> dict[str, float]:
        """Inject a motor fault through the vehicle's FLT_* parameters; return the values the
        vehicle echoed, by name. Parameters persist: the vehicle boots with the fault after a
        restart (:meth:`fail_motor` is the run-time kind).

        ``kind``: ``speed`` (FLT_SPD_M<motor>), ``thrust`` (FLT_THR_M<motor>) or ``supply``
        (FLT_SUPPLY, all motors: ``motor`` 0); ``motor`` 1-4, 0 all; ``loss`` in [0, 1];
        ``at_s`` seconds after arming at which the faults start, None now (-1); it is set as
        the start of exactly the faults this call sets (FLT_START_M<motor> for each motor hit,
        FLT_START for a supply drop), so that faults injected one after the other keep their
        own times (the paper's motor 2 at 20 s, motor 1 at 40 s). FAULT_ENABLE 0 raises
        FaultInjectionDisabledError before anything is set; a value the vehicle refuses raises
        ParameterRejectedError with its reason.
        """
        names = fault_parameter_names(motor, kind)
        magnitude = check_loss(loss)
        if at_s is not None and not (isinstance(at_s, int | float) and math.isfinite(at_s)):
            raise GcsUsageError(f"fault start {at_s!r} s is not a finite number")
        if at_s is not None and at_s < 0:
            raise GcsUsageError(f"fault start {at_s!r} s is before arming (must be 0 or more)")
        who = "all motors" if motor == 0 else f"motor {motor}"
        when = "now" if at_s is None else f"{at_s:g} s after arming"
        what = f"{kind} loss {magnitude:g} on {who} {when}"
        timeout = self._timeout(timeout_s)
        if self.param("FAULT_ENABLE", timeout) == 0:
            raise FaultInjectionDisabledError(f"fault injection ({what})")
        start = FAULT_START_NOW if at_s is None else float(at_s)
        motors = range(1, MOTOR_COUNT + 1) if motor == 0 else [motor]
        starts = ["FLT_START"] if kind == "supply" else [f"FLT_START_M{m}" for m in motors]
        # Starts first: a magnitude set before its start would begin at once.
        applied = {name: self.set_param(name, start, timeout) for name in starts}
        for name in names:
            applied[name] = self.set_param(name, magnitude, timeout)
        return applied

    def clear_faults(self, timeout_s: float | None = None) -> dict[str, float]:
        """Heal every motor, both sources: every FLT_* magnitude 0 and SIM_ENGINE_MUL 1, then
        every motor switched off by command back on (:meth:`restore_motor` 0); allowed whatever
        FAULT_ENABLE says. Return the echoed parameter values, by name. A vehicle without
        MAV_CMD_INJECT_FAILURE (UNSUPPORTED) has no motor off by command, so that is no
        error."""
        timeout = self._timeout(timeout_s)
        applied = {name: self.set_param(name, 0.0, timeout) for name in FAULT_MAGNITUDES}
        applied["SIM_ENGINE_MUL"] = self.set_param("SIM_ENGINE_MUL", 1.0, timeout)
        try:
            self.restore_motor(0, timeout)
        except CommandRefusedError as error:
            if error.result != "MAV_RESULT_UNSUPPORTED":
                raise
        return applied

    def active_faults(self) -> ActiveFaults | None:
        """The newest "FAULTS" DEBUG_FLOAT_ARRAY, from the reader (None before the first)."""
        with self._condition:
            return self._active_faults

    def wait_active_faults(
        self,
        predicate: Callable[[ActiveFaults], bool],
        timeout_s: float | None = None,
        what: str = "the active faults",
    ) -> ActiveFaults:
        """Wait for a "FAULTS" array for which ``predicate`` holds; return it."""
        timeout = self._timeout(timeout_s)
        deadline = time.monotonic() + timeout

        def holds() -> bool:
            return self._active_faults is not None and predicate(self._active_faults)

        def last() -> str:
            seen = self._active_faults
            return "no FAULTS array came" if seen is None else f"last: {seen.summary()}"

        with self._condition:
            self._wait_locked(holds, deadline, timeout, f"{what} (FAULTS array)", last)
            assert self._active_faults is not None
            return self._active_faults

    def faults(self, timeout_s: float | None = None) -> dict[str, float]:
        """The fault state: every parameter of FAULT_PARAMETERS by name, then the faults the
        plant applies from the newest "FAULTS" array as ``ACTIVE_SPD_M1``-``4``,
        ``ACTIVE_THR_M1``-``4``, ``ACTIVE_SUPPLY`` and ``ACTIVE_TIME_S`` (its vehicle time);
        NaN if no array came within FAULTS_WAIT_S (a vehicle that does not send one)."""
        timeout = self._timeout(timeout_s)
        state = {name: self.param(name, timeout) for name in FAULT_PARAMETERS}
        deadline = time.monotonic() + min(timeout, FAULTS_WAIT_S)
        with self._condition:
            while self._active_faults is None and time.monotonic() < deadline:
                self._check_link()
                self._condition.wait(max(0.0, deadline - time.monotonic()))
            active = self._active_faults
        names = [f"ACTIVE_{name[4:]}" for name in FAULT_MAGNITUDES]
        values = active.values() if active is not None else (math.nan,) * len(names)
        state.update(zip(names, values, strict=True))
        state["ACTIVE_TIME_S"] = active.time_us / 1e6 if active is not None else math.nan
        return state

    # -- onboard logs -----------------------------------------------------------------------

    def log_entries(self, timeout_s: float | None = None) -> list[LogEntry]:
        """Every onboard log the vehicle lists (LOG_REQUEST_LIST / LOG_ENTRY), by id."""
        return logs.log_entries(self, timeout_s)

    def download_log(
        self,
        entry: LogEntry,
        directory: Path | str,
        progress: logs.ProgressCallback | None = None,
        timeout_s: float | None = None,
    ) -> logs.Download:
        """Download ``entry`` into ``directory`` (LOG_REQUEST_DATA / LOG_DATA), resuming an
        interrupted download of it, re-requesting lost ranges, checking the size; see
        :func:`gcs_tools.logs.download_log`. ``timeout_s`` bounds the silence."""
        return logs.download_log(self, entry, Path(directory), progress, timeout_s)

    def erase_logs(self, timeout_s: float | None = None) -> list[LogEntry]:
        """Erase the onboard logs (LOG_ERASE); return what the vehicle lists afterwards."""
        return logs.erase_logs(self, timeout_s)

    def end_log_transfer(self) -> None:
        """LOG_REQUEST_END: the log transfer is over."""
        logs.end_log_transfer(self)

    # -- raw messages -----------------------------------------------------------------------

    def send(self, message: Message) -> None:
        """Send a pymavlink message of the ``ardupilotmega`` dialect (MAVLink 2 framing, the
        client's system and component ids); recorded in the tlog like every packet."""
        self._send(message)

    @contextmanager
    def messages(
        self, types: set[str], match: Callable[[Message], bool] | None = None
    ) -> Iterator[_Subscription]:
        """Within this block, collect every message from the vehicle of ``types`` (names
        such as ``LOG_DATA``) for which ``match`` holds; :meth:`take` returns them. Subscribe
        before sending the request, so no answer slips past."""
        with self._subscribe(types, match) as subscription:
            yield subscription

    def take(self, subscription: _Subscription, deadline: float) -> list[Message]:
        """Every message ``subscription`` collected, oldest first, waiting until the
        monotonic ``deadline`` for at least one; [] then. Raises GcsConnectionError once the
        link is lost."""
        with self._condition:
            while not subscription.items:
                self._check_link()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return []
                self._condition.wait(remaining)
            items = list(subscription.items)
            subscription.items.clear()
            return items

    # -- internals --------------------------------------------------------------------------

    def _mission_ours(self, message: Message) -> bool:
        """A mission message for us (or for everyone) about mission_type MISSION."""
        target = int(getattr(message, "target_system", 0))
        return target in (0, self.source_system) and (
            int(getattr(message, "mission_type", MISSION_TYPE)) == MISSION_TYPE
        )

    def _item_message(self, seq: int, item: Waypoint) -> Message:
        frame = PLAIN_FRAMES.get(item.frame, item.frame)
        x, y = _wire_xy(seq, item, frame)
        return mavlink2.MAVLink_mission_item_int_message(
            self.target_system, self.target_component, seq, frame, item.command, 0,
            int(item.autocontinue), *(float(p) for p in item.params), x, y, float(item.z),
            MISSION_TYPE,
        )  # fmt: skip

    def _mission_request(
        self,
        subscription: _Subscription,
        request: Message,
        wanted: Callable[[Message], bool],
        deadline: float,
        timeout: float,
        waited_for: str,
        what: str,
        mark: int,
        seq: int | None = None,
    ) -> Message:
        """Send ``request`` (again every :attr:`mission_resend_s`, MISSION_RETRIES times at
        most) until a message ``wanted`` takes arrives; a MISSION_ACK that is not ACCEPTED (and
        not wanted) raises MissionRefusedError, giving up raises GcsTimeoutError naming
        ``waited_for``."""
        sends = 0
        while True:
            self._send(request)
            sends += 1
            self.mission_resends += sends > 1
            resend_at = min(deadline, time.monotonic() + self.mission_resend_s)
            while (message := self._next(subscription, resend_at)) is not None:
                if wanted(message):
                    return message
                if message.get_type() == "MISSION_ACK":
                    result = int(message.type)
                    if result != mavlink2.MAV_MISSION_ACCEPTED:
                        raise MissionRefusedError(
                            what,
                            _enum_name("MAV_MISSION_RESULT", result, strip=False),
                            self._reason(mark),
                            seq,
                        )
            if time.monotonic() >= deadline:
                raise GcsTimeoutError(waited_for, timeout, f"request sent {sends} times")
            if sends > MISSION_RETRIES:
                raise GcsTimeoutError(
                    waited_for, sends * self.mission_resend_s, f"request sent {sends} times"
                )

    def _reset_progress(self) -> None:
        with self._condition:
            self._progress = replace(self._progress, reached=frozenset(), order=())

    def _timeout(self, timeout_s: float | None) -> float:
        return self.timeout_s if timeout_s is None else timeout_s

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._started) * 1000) & 0xFFFFFFFF

    def _about(self, key: str) -> Callable[[Message], bool]:
        """Match PARAM_VALUE of ``key``, and PARAM_ERROR of ``key`` addressed to us."""

        def match(message: Message) -> bool:
            if _message_name(message.param_id) != key:
                return False
            if message.get_type() == "PARAM_ERROR":
                return int(message.target_system) in (0, self.source_system)
            return True

        return match

    @contextmanager
    def _subscribe(
        self, types: set[str], match: Callable[[Message], bool] | None = None
    ) -> Iterator[_Subscription]:
        subscription = _Subscription(frozenset(types), match)
        with self._condition:
            self._subscriptions.append(subscription)
        try:
            yield subscription
        finally:
            with self._condition:
                self._subscriptions.remove(subscription)

    def _next(self, subscription: _Subscription, deadline: float) -> Message | None:
        """The next message of ``subscription``, or None at ``deadline``."""
        with self._condition:
            while not subscription.items:
                self._check_link()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._condition.wait(remaining)
            return subscription.items.popleft()

    def _request(
        self,
        subscription: _Subscription,
        request: Message,
        deadline: float,
        timeout: float,
        what: str,
    ) -> Message:
        """Send ``request`` (again every RESEND_S) until ``subscription`` gets an answer."""
        sends = 0
        while True:
            self._send(request)
            sends += 1
            answer = self._next(subscription, min(deadline, time.monotonic() + RESEND_S))
            if answer is not None:
                return answer
            if time.monotonic() >= deadline:
                raise GcsTimeoutError(f"{what} from {self.url}", timeout, f"sent {sends} times")

    def _text_mark(self) -> int:
        with self._condition:
            return self._texts.count

    def _reason(self, mark: int) -> str:
        """The warning (or worse) STATUSTEXT sent since ``mark``, waiting for it a little."""
        deadline = time.monotonic() + REASON_WAIT_S

        def warnings() -> list[StatusText]:
            return [t for t in self._texts.since(mark) if t.severity <= _WARNING]

        with self._condition:
            while not warnings() and self._failure is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._condition.wait(remaining)
            return "; ".join(t.text for t in warnings())

    def _wait_locked(
        self,
        condition: Callable[[], bool],
        deadline: float,
        timeout: float,
        what: str,
        detail: Callable[[], str] | None = None,
    ) -> None:
        """With the condition lock held: wait until ``condition()`` or raise."""
        while not condition():
            self._check_link()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise GcsTimeoutError(what, timeout, detail() if detail is not None else "")
            self._condition.wait(remaining)

    def _check_link(self) -> None:
        if self._failure is not None:
            raise GcsConnectionError(f"link to {self.url} lost: {self._failure}")

    def _lose(self, reason: str) -> None:
        with self._condition:
            if self._failure is None:
                self._failure = reason
            self._condition.notify_all()

    def _send(self, message: Message) -> None:
        with self._send_lock:
            if self._failure is not None:
                raise GcsConnectionError(f"link to {self.url} lost: {self._failure}")
            frame = bytes(message.pack(self._codec))
            self._codec.seq = (self._codec.seq + 1) % 256
            if self.tlog is not None:
                self.tlog.record(frame)
            try:
                if self._tcp:
                    self._socket.sendall(frame)
                else:
                    self._connection.write(frame)
            except OSError as error:
                self._lose(f"send failed: {error}")
                raise GcsConnectionError(f"link to {self.url} lost: {error}") from None

    def _heartbeat_loop(self) -> None:
        beat = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
        )
        next_at = time.monotonic()
        while not self._closing.is_set():
            try:
                self._send(beat)
                self.heartbeats_sent += 1
            except GcsError:
                return  # the link is gone; waiters have been told
            next_at += HEARTBEAT_PERIOD_S
            now = time.monotonic()
            if next_at < now:  # after a stall, beat now and keep the period from here
                next_at = now
            if self._closing.wait(next_at - now):
                return

    def _read_loop(self) -> None:
        while not self._closing.is_set():
            try:
                readable, _, _ = select.select([self._socket], [], [], READ_POLL_S)
                data = self._receive() if readable else b""
            except ConnectionResetError as error:
                self._lose(f"the vehicle closed the connection ({error})")
                return
            except (OSError, ValueError) as error:
                if not self._closing.is_set():
                    self._lose(f"receive failed: {error}")
                return
            if data is None:
                self._lose("the vehicle closed the connection")
                return
            messages: list[Message] = self._frames.feed(data) if data else []
            if self.tlog is not None:
                for message in messages:
                    if message.get_type() != "BAD_DATA":
                        self.tlog.record(bytes(message.get_msgbuf()))
            now = time.monotonic()
            with self._condition:
                changed = self._texts.flush_stale(now)
                for message in messages:
                    changed = self._dispatch(message, now) or changed
                if changed:
                    self._condition.notify_all()

    def _receive(self) -> bytes | None:
        """What the socket holds (b"" if nothing); None at the end of a TCP stream."""
        if self._tcp:
            try:
                data = self._socket.recv(65536)
            except (BlockingIOError, InterruptedError):
                return b""
            return data if data else None
        received = self._connection.recv()  # UDP: mavutil learns the peer's address
        return bytes(received) if received else b""

    def _dispatch(self, message: Message, now: float) -> bool:
        """With the lock held: one received message into telemetry, texts and waiters."""
        kind = message.get_type()
        if kind in ("BAD_DATA", "UNKNOWN"):
            return False
        if self.target_system == 0:
            if kind != "HEARTBEAT" or int(message.type) == mavlink2.MAV_TYPE_GCS:
                return False
            self.target_system = message.get_srcSystem()
            self.target_component = message.get_srcComponent()
        if message.get_srcSystem() != self.target_system:
            return False  # another vehicle or ground station on a shared link
        self._update(kind, message)
        if kind == "STATUSTEXT":
            self._texts.add(message, now)
        for subscription in self._subscriptions:
            if kind in subscription.types and (
                subscription.match is None or subscription.match(message)
            ):
                subscription.items.append(message)
        return True

    def _update(self, kind: str, m: Message) -> None:
        t = self._telemetry
        if kind == "HEARTBEAT":
            if int(m.type) == mavlink2.MAV_TYPE_GCS:
                return
            mode = int(m.custom_mode)
            self._telemetry = replace(
                t,
                armed=bool(int(m.base_mode) & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
                custom_mode=mode,
                mode=MODE_NAMES.get(mode, f"MODE{mode}"),
                system_status=_enum_name("MAV_STATE", int(m.system_status)),
                heartbeats=t.heartbeats + 1,
                vehicle_type=_enum_name("MAV_TYPE", int(m.type)),
                autopilot=_enum_name("MAV_AUTOPILOT", int(m.autopilot)),
            )
        elif kind == "GLOBAL_POSITION_INT":
            self._telemetry = replace(
                t,
                time_boot_ms=int(m.time_boot_ms),
                lat_deg=m.lat / 1e7,
                lon_deg=m.lon / 1e7,
                alt_m=m.alt / 1000.0,
                relative_alt_m=m.relative_alt / 1000.0,
            )
        elif kind == "LOCAL_POSITION_NED":
            self._telemetry = replace(
                t,
                time_boot_ms=int(m.time_boot_ms),
                north_m=float(m.x),
                east_m=float(m.y),
                down_m=float(m.z),
                vn_m_s=float(m.vx),
                ve_m_s=float(m.vy),
                vd_m_s=float(m.vz),
            )
        elif kind == "ATTITUDE":
            self._telemetry = replace(
                t,
                time_boot_ms=int(m.time_boot_ms),
                roll_rad=float(m.roll),
                pitch_rad=float(m.pitch),
                yaw_rad=float(m.yaw),
            )
        elif kind == "MISSION_CURRENT":
            self._progress = replace(
                self._progress, current=int(m.seq), total=int(getattr(m, "total", 0))
            )
        elif kind == "MISSION_ITEM_REACHED":
            seq = int(m.seq)
            progress = self._progress
            self._progress = replace(
                progress, reached=progress.reached | {seq}, order=(*progress.order, seq)
            )
        elif (
            kind == "DEBUG_FLOAT_ARRAY"
            and (_message_name(m.name), int(m.array_id)) == FAULTS_ARRAY
            and len(m.data) >= len(FAULT_MAGNITUDES)
        ):
            data = [float(v) for v in m.data[: len(FAULT_MAGNITUDES)]]
            flags = [float(v) for v in m.data[FAULTS_OFF_BY_COMMAND:]][:MOTOR_COUNT]
            previous = self._active_faults
            self._active_faults = ActiveFaults(
                speed_loss=tuple(data[0:MOTOR_COUNT]),
                thrust_loss=tuple(data[MOTOR_COUNT : 2 * MOTOR_COUNT]),
                supply_drop=data[2 * MOTOR_COUNT],
                time_us=int(m.time_usec),
                number=1 if previous is None else previous.number + 1,
                off_by_command=tuple(i + 1 for i, flag in enumerate(flags) if flag == 1.0),
            )


_WARNING = mavlink2.MAV_SEVERITY_WARNING
_DOES_NOT_EXIST = mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST


def _mode_number(name: str) -> int:
    number = MODES.get(name.strip().upper())
    if number is None:
        raise GcsUsageError(f"mode {name!r} unknown; modes are {', '.join(MODES)}")
    return number


def filter_params(values: Mapping[str, float], pattern: str | None) -> dict[str, float]:
    """The parameters whose names match the shell glob ``pattern`` (case-insensitive)."""
    if pattern is None:
        return dict(values)
    wanted = pattern.upper()
    return {name: v for name, v in values.items() if fnmatch.fnmatchcase(name.upper(), wanted)}
