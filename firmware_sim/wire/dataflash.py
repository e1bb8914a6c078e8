"""The onboard log's format: ArduPilot DataFlash ``.BIN``, its message schema, encoder, reader.

A log is a sequence of records, each ``0xA3 0x95 <type id>`` followed by the packed
little-endian fields of that type. The log describes itself: it starts with an ``FMT`` record
for every type (name, length, format characters, column names), ``UNIT`` and ``MULT`` tables
and an ``FMTU`` record per type (unit and multiplier ids per column), so pymavlink's
``DFReader_binary``, ``mavlogdump.py``, MAVExplorer and UAV Log Viewer open it without knowing
this project. Format characters are ArduPilot's (``B b H h I i f d Q q n N Z M``; ``n`` / ``N``
/ ``Z`` are NUL-padded ASCII of 4 / 16 / 64 bytes).

**Messages.** Where the meaning matches, ArduPilot's name, columns and units (so the tools that
know ArduCopter logs show them); the controller internals have names of their own. Every
record begins with ``TimeUS`` (Q, µs of vehicle time: simulated time in lockstep).

Events (written when they happen):

- ``HDR``  TimeUS, Version (code version), ParamHash (first 16 hex digits of the SHA-256 of the
  sorted ``NAME=value`` lines, see :func:`parameter_hash`), Seed (SIM_SEED, the lockstep seed),
  Lockstep (1/0), LoopHz, SimHz, Ctrl (0 regular SMC, 1 cascaded). Once, after the formats.
- ``PARM`` TimeUS, Name, Value, Default: every parameter at the start, then each change.
- ``MODE`` TimeUS, Mode, ModeNum, Rsn: ArduCopter mode numbers (GUIDED 4, AUTO 3, LOITER 5,
  RTL 6, LAND 9); Rsn is 0 (no reasons are told apart).
- ``MSG``  TimeUS, Message: every STATUSTEXT the vehicle sent.
- ``CMD``  TimeUS, CTot, CNum, CId, Prm1..Prm4, Lat, Lng, Alt, Frame: a mission item started
  (ArduPilot's layout; Lat/Lng in degrees, Alt in m as the item gives it).
- ``ARM``  TimeUS, ArmState (1 armed, 0 disarmed), ArmChecks, Forced, Method.
- ``FLT``  TimeUS, Motor (1-4; 0 all motors), Kind (speed, thrust, supply), Mag (0-1),
  Start (s of vehicle time), State (0 scheduled by the firmware, 1 active in the plant,
  2 ended in the plant): a fault as scheduled, and its onset and end as the plant reports them.
- ``VER``  TimeUS, BT, BST, Maj, Min, Pat, FWT, GH, FWS, APJ, BU, FV: ArduPilot's version
  record, once after HDR: the code version in Maj.Min.Pat and FWS, BU 2 (a Copter build), so
  that pymavlink (hence MAVExplorer) decodes MODE with ArduCopter's mode names; the first MSG
  names "ArduCopter" too, which UAV Log Viewer looks for. BT 3 (SITL), the rest 0.
- ``EV``   TimeUS, Id: ArduCopter's event ids 10 (armed) and 11 (disarmed), beside ARM: UAV Log
  Viewer and MAVExplorer show arming from EV (or STAT), not from ARM.
- ``POS``  TimeUS, Lat, Lng, Alt, RelHomeAlt, RelOriginAlt: ArduPilot's position record
  (degrees, m above sea level, m above home), at 10 Hz of vehicle time, so that map views
  (UAV Log Viewer, MAVExplorer) show the path; the same conversion as GLOBAL_POSITION_INT.

Per control tick, in this order:

- ``ATT``  TimeUS, DesRoll, Roll, DesPitch, Pitch, DesYaw, Yaw: degrees, ArduPilot's frame
  (NED world, FRD body: roll φ, pitch −θ, yaw −ψ wrapped to [0, 360)), as ArduCopter's ATT.

The rest is in the paper's frame (world NWU, z up; roll φ, pitch θ, yaw ψ as eqs 1-6):

- ``EUL``  TimeUS, R, P, Y, DR, DP, DY, RR, PR, YR: φ, θ, ψ, their references (rad) and the
  Euler-angle rates φ̇, θ̇, ψ̇ (rad/s).
- ``TRK``  TimeUS, X, Y, Z, DX, DY, DZ, VX, VY, VZ, DVX, DVY, DVZ: position and its reference
  (m), velocity and its reference (m/s).
- ``MOT``  TimeUS, C1..C4, D1..D4, Gnd: commanded rotor speeds, speeds the plant delivered
  (rad/s, faults included), the plant's on-ground flag.
- ``CTL``  TimeUS, U1..U4, D1..D4: commanded controls U1..U4 (N, N, N, N·m; before the mixer's
  clamp) and the controls the delivered speeds produce.
- ``SMC``  TimeUS, C, S, SO, Eq, Sw, Ik, I, IV: one per channel C (instance 0 z, 1 roll,
  2 pitch, 3 yaw): sliding surface s (regular) or s_inner (cascaded), s_outer (cascaded; 0 for
  regular), equivalent and switching parts and the integrator part k_i∫e (control units), the
  integrator states ∫e and ∫e_v (controller memory). Units depend on the channel and the
  controller, so they are left unnamed ('-').
- ``TICK`` TimeUS, Dur, Jit, Ovr, Stale, Mot: the tick's compute time up to its motor command
  (µs), its start error against the deadline (µs; 0 in lockstep), overruns so far, 1 if it ran
  on a stale plant state, motors 0 stopped / 1 idle / 2 flying.
- ``FTC``  TimeUS, E1..E4, Det, Mot, Loss, Mode: the fault estimator of ``core.ftc`` (it runs
  in every ``FTC_MODE``, passive included): the estimated thrust effectiveness η of motors
  1..4 (1 healthy; a speed loss f gives (1 − f)²), 1 once a fault is detected (latched for
  the flight), the isolated motor (1-4, 5 for a drop common to all, 0 none), the estimated
  speed loss of that motor (1 − √η), the reconfiguration in force (0 passive until a
  detection, then 1 reallocate, 2 bank, 3 relaxed). The estimator sees only what the
  controller sees; the plant's truth is in FLT (State 1) and MOT (D1..D4).

A schema change that alters a type's columns gets a new name or id; readers rely on FMT.

**Torn tail.** A crash can cut the file inside a record. :func:`read_log` reads every complete
record, and reports the incomplete bytes at the end (``torn_tail_bytes``) instead of misreading
them; damage anywhere else (a bad header, an unknown type) raises :class:`DataFlashError`.

Must not import: anything of the project but ``firmware_sim.core.errors``; no numpy, numba or
pymavlink (ground tools read logs with this module alone).
"""

import hashlib
import struct
from array import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Final

from firmware_sim.core.errors import FcsimError

HEAD1: Final = 0xA3
HEAD2: Final = 0x95
HEADER: Final = bytes((HEAD1, HEAD2))
HEADER_SIZE: Final = 3
FMT_TYPE: Final = 0x80
"""Every DataFlash reader knows the FMT type (128) without being told."""

FORMAT_CHARS: Final[Mapping[str, str]] = {
    "b": "b",
    "B": "B",
    "h": "h",
    "H": "H",
    "i": "i",
    "I": "I",
    "f": "f",
    "d": "d",
    "q": "q",
    "Q": "Q",
    "M": "B",
    "n": "4s",
    "N": "16s",
    "Z": "64s",
    "c": "h",
    "C": "H",
    "e": "i",
    "E": "I",
    "L": "i",
    "a": "64s",
}
"""DataFlash format character → struct code (the set pymavlink's reader knows)."""

SCALED: Final[Mapping[str, float]] = {"c": 0.01, "C": 0.01, "e": 0.01, "E": 0.01, "L": 1e-7}
"""Format characters stored as scaled integers (read back multiplied by the factor)."""

STRING_CHARS: Final = frozenset("nNZ")

UNITS: Final[Mapping[str, str]] = {
    "-": "",
    "#": "instance",
    "d": "deg",
    "D": "deglatitude",
    "U": "deglongitude",
    "E": "rad/s",
    "m": "m",
    "n": "m/s",
    "N": "N",
    "T": "N.m",
    "r": "rad",
    "s": "s",
    "Y": "us",
    "z": "Hz",
}
"""UNIT records: ArduPilot's unit ids, and 'T' (N·m, which ArduPilot has no id for)."""

MULTIPLIERS: Final[Mapping[str, float]] = {"-": 0.0, "0": 1.0, "F": 1e-6, "G": 1e-7}
"""MULT records: '-' no multiplier (strings, counts), '0' ×1, 'F' ×1e-6 (µs → s), 'G' ×1e-7
(degE7 of the 'L' format)."""


class DataFlashError(FcsimError, ValueError):
    """A log is damaged before its last record, or a record cannot be encoded; says where."""


@dataclass(frozen=True)
class MessageFormat:
    """One message type: DataFlash name, type id, format characters, columns, units, mults."""

    name: str
    type_id: int
    format: str
    columns: tuple[str, ...]
    units: str
    multipliers: str
    packer: struct.Struct = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        counts = {len(self.format), len(self.columns), len(self.units), len(self.multipliers)}
        if len(counts) != 1:
            raise DataFlashError(f"{self.name}: format, columns, units, mults differ in length")
        if not 1 <= len(self.name) <= 4 or len(self.format) > 16:
            raise DataFlashError(f"{self.name}: a name has 1-4 characters, at most 16 columns")
        if len(",".join(self.columns)) > 64 or not 0 < self.type_id < 256:
            raise DataFlashError(f"{self.name}: columns exceed 64 characters or bad type id")
        unknown = set(self.units) - set(UNITS) | set(self.multipliers) - set(MULTIPLIERS)
        if unknown:
            raise DataFlashError(f"{self.name}: undeclared unit or multiplier ids {unknown}")
        code = "<" + "".join(FORMAT_CHARS[c] for c in self.format)
        object.__setattr__(self, "packer", struct.Struct(code))

    @property
    def length(self) -> int:
        """Bytes of one record, header included."""
        return HEADER_SIZE + self.packer.size

    def offset_of(self, column: str) -> int:
        """Byte offset of ``column`` in a record (header included)."""
        index = self.columns.index(column)
        prefix = "<" + "".join(FORMAT_CHARS[c] for c in self.format[:index])
        return HEADER_SIZE + struct.calcsize(prefix)

    def encode(self, *values: int | float | str | bytes) -> bytes:
        """One record; strings are ASCII (non-ASCII replaced), cut to their field width."""
        packed: list[int | float | bytes] = []
        for char, value in zip(self.format, values, strict=True):
            if char in STRING_CHARS:
                raw = value if isinstance(value, bytes) else str(value).encode("ascii", "replace")
                packed.append(raw)
            elif char in SCALED:
                packed.append(round(float(value) / SCALED[char]))
            else:
                packed.append(value)  # type: ignore[arg-type]
        try:
            body = self.packer.pack(*packed)
        except struct.error as error:
            raise DataFlashError(f"{self.name}: cannot encode {values!r}: {error}") from None
        return bytes((HEAD1, HEAD2, self.type_id)) + body


def _declare(*formats: MessageFormat) -> dict[str, MessageFormat]:
    by_name = {f.name: f for f in formats}
    if len(by_name) != len(formats) or len({f.type_id for f in formats}) != len(formats):
        raise DataFlashError("message names and type ids must be unique")
    return by_name


def _m(name: str, type_id: int, fmt: str, columns: str, units: str, mults: str) -> MessageFormat:
    return MessageFormat(name, type_id, fmt, tuple(columns.split(",")), units, mults)


SCHEMA: Final = _declare(
    # The self-description, as ArduPilot lays it out.
    _m("FMT", FMT_TYPE, "BBnNZ", "Type,Length,Name,Format,Columns", "-----", "-----"),
    _m("UNIT", 129, "QbZ", "TimeUS,Id,Label", "s--", "F--"),
    _m("MULT", 130, "Qbd", "TimeUS,Id,Mult", "s--", "F--"),
    _m("FMTU", 131, "QBNN", "TimeUS,FmtType,UnitIds,MultIds", "s---", "F---"),
    # Events.
    _m(
        "HDR",
        1,
        "QZNIBHHB",
        "TimeUS,Version,ParamHash,Seed,Lockstep,LoopHz,SimHz,Ctrl",
        "s----zz-",
        "F-------",
    ),
    _m("PARM", 2, "QNff", "TimeUS,Name,Value,Default", "s---", "F---"),
    _m("MODE", 3, "QMBB", "TimeUS,Mode,ModeNum,Rsn", "s---", "F---"),
    _m("MSG", 4, "QZ", "TimeUS,Message", "s-", "F-"),
    _m(
        "CMD",
        5,
        "QHHHffffddfB",
        "TimeUS,CTot,CNum,CId,Prm1,Prm2,Prm3,Prm4,Lat,Lng,Alt,Frame",
        "s-------DUm-",
        "F-------000-",
    ),
    _m("ARM", 6, "QBIBB", "TimeUS,ArmState,ArmChecks,Forced,Method", "s----", "F----"),
    _m("FLT", 7, "QBNffB", "TimeUS,Motor,Kind,Mag,Start,State", "s#--s-", "F---0-"),
    _m("POS", 8, "QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt", "sDUmmm", "FGG000"),
    _m(
        "VER",
        17,
        "QBHBBBBIZHBB",
        "TimeUS,BT,BST,Maj,Min,Pat,FWT,GH,FWS,APJ,BU,FV",
        "s-----------",
        "F-----------",
    ),
    _m("EV", 18, "QB", "TimeUS,Id", "s-", "F-"),
    # Per control tick.
    _m("ATT", 10, "Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw", "sdddddd", "F000000"),
    _m("EUL", 11, "Qfffffffff", "TimeUS,R,P,Y,DR,DP,DY,RR,PR,YR", "srrrrrrEEE", "F000000000"),
    _m(
        "TRK",
        12,
        "Qffffffffffff",
        "TimeUS,X,Y,Z,DX,DY,DZ,VX,VY,VZ,DVX,DVY,DVZ",
        "smmmmmmnnnnnn",
        "F000000000000",
    ),
    _m("MOT", 13, "Qfffffffff", "TimeUS,C1,C2,C3,C4,D1,D2,D3,D4,Gnd", "sEEEEEEEE-", "F00000000-"),
    _m("CTL", 14, "Qffffffff", "TimeUS,U1,U2,U3,U4,D1,D2,D3,D4", "sNNNTNNNT", "F00000000"),
    _m("SMC", 15, "QBfffffff", "TimeUS,C,S,SO,Eq,Sw,Ik,I,IV", "s#-------", "F--------"),
    _m("TICK", 16, "Qfffff", "TimeUS,Dur,Jit,Ovr,Stale,Mot", "sYY---", "F00---"),
    _m("FTC", 19, "Qffffffff", "TimeUS,E1,E2,E3,E4,Det,Mot,Loss,Mode", "s--------", "F0000--0-"),
)
"""Every message type of the log, by name."""

TICK_MESSAGES: Final = (
    "ATT", "EUL", "TRK", "MOT", "CTL", "SMC", "SMC", "SMC", "SMC", "TICK", "FTC",
)  # fmt: skip
"""The records of one control tick, in order (SMC once per channel: z, roll, pitch, yaw)."""

SMC_CHANNELS: Final = ("z", "roll", "pitch", "yaw")
EVENT_ARMED: Final = 10
EVENT_DISARMED: Final = 11
"""``EV`` ids, ArduCopter's (LogEvent ARMED, DISARMED)."""
BUILD_COPTER: Final = 2
BOARD_SITL: Final = 3
"""``VER`` BU and BT values, ArduPilot's (APM_BUILD_ArduCopter, HAL_BOARD_SITL)."""
FAULT_SCHEDULED: Final = 0
FAULT_ACTIVE: Final = 1
FAULT_ENDED: Final = 2


def encode(name: str, *values: int | float | str | bytes) -> bytes:
    """One record of message ``name`` of :data:`SCHEMA`."""
    return SCHEMA[name].encode(*values)


def preamble(time_us: int = 0) -> bytes:
    """What every log starts with: FMT of every type, UNIT and MULT tables, FMTU of every type."""
    fmt = SCHEMA["FMT"]
    parts = [
        fmt.encode(f.type_id, f.length, f.name, f.format, ",".join(f.columns))
        for f in SCHEMA.values()
    ]
    parts += [encode("UNIT", time_us, ord(i), label) for i, label in UNITS.items()]
    parts += [encode("MULT", time_us, ord(i), value) for i, value in MULTIPLIERS.items()]
    parts += [
        encode("FMTU", time_us, f.type_id, f.units, f.multipliers)
        for f in SCHEMA.values()
        if f.name != "FMT"
    ]
    return b"".join(parts)


def parameter_hash(values: Mapping[str, float | int]) -> str:
    """16 hex digits identifying a parameter set: SHA-256 of sorted ``NAME=repr(value)`` lines."""
    text = "\n".join(f"{name}={float(values[name])!r}" for name in sorted(values))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# -- reading ------------------------------------------------------------------------------


@dataclass(frozen=True)
class LogMessage:
    """One decoded record: its type name, its byte offset in the file, its columns."""

    name: str
    offset: int
    values: Mapping[str, int | float | str]

    def __getitem__(self, column: str) -> int | float | str:
        return self.values[column]


@dataclass(frozen=True)
class LogRead:
    """A log as read: every complete record, the formats it declared, and its torn tail."""

    messages: list[LogMessage]
    formats: dict[int, MessageFormat]
    valid_bytes: int
    """Bytes up to the end of the last complete record."""
    torn_tail_bytes: int
    """Bytes after the last complete record (a record cut by a crash); 0 for a clean log."""

    def named(self, name: str) -> list[LogMessage]:
        """The messages of type ``name``, in order."""
        return [m for m in self.messages if m.name == name]


def _string(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("ascii", "replace")


def _format_from_fmt(values: Sequence[int | float | bytes]) -> MessageFormat:
    type_id, length, name, fmt, columns = values
    assert isinstance(name, bytes) and isinstance(fmt, bytes) and isinstance(columns, bytes)
    fmt_text = _string(fmt)
    labels = _string(columns)
    column_list = labels.split(",") if labels else []
    try:
        message = MessageFormat(
            _string(name),
            int(type_id),
            fmt_text,
            tuple(column_list),
            "-" * len(fmt_text),
            "-" * len(fmt_text),
        )
    except (KeyError, DataFlashError) as error:
        raise DataFlashError(
            f"FMT of type {type_id!r} ({_string(name)!r}) is invalid: {error}"
        ) from None
    if message.length != length:
        raise DataFlashError(
            f"FMT of {message.name} declares length {length!r}, its format {fmt_text!r} "
            f"makes {message.length}"
        )
    return message


def _decode(message: MessageFormat, body: bytes) -> dict[str, int | float | str]:
    values: dict[str, int | float | str] = {}
    for char, column, value in zip(
        message.format, message.columns, message.packer.unpack(body), strict=True
    ):
        if isinstance(value, bytes):
            values[column] = _string(value)
        elif char in SCALED:
            values[column] = value * SCALED[char]
        else:
            values[column] = value
    return values


@dataclass(frozen=True)
class LogIndex:
    """Where every complete record of a log starts and what type it is, without decoding
    them: for readers that decode only some types (a plot reads the per-tick types as
    arrays, see ``gcs_tools.traces``, and the few events record by record)."""

    data: memoryview
    formats: dict[int, MessageFormat]
    """The formats the log declares, by type id (FMT's own included)."""
    offsets: "array[int]"
    """Byte offset of each complete record ('Q')."""
    type_ids: "array[int]"
    """Type id of each complete record ('B'), in the same order."""
    valid_bytes: int
    torn_tail_bytes: int

    def format_named(self, name: str) -> MessageFormat | None:
        """The declared format of type ``name``, None if the log has none."""
        for message in self.formats.values():
            if message.name == name:
                return message
        return None

    def messages(self, name: str | None = None) -> list[LogMessage]:
        """The records of type ``name`` (every record: None), decoded, in order."""
        wanted = None
        if name is not None:
            message = self.format_named(name)
            if message is None:
                return []
            wanted = message.type_id
        decoded = []
        view, formats = self.data, self.formats
        for offset, type_id in zip(self.offsets, self.type_ids, strict=True):
            if wanted is None or type_id == wanted:
                message = formats[type_id]
                body = bytes(view[offset + HEADER_SIZE : offset + message.length])
                decoded.append(LogMessage(message.name, offset, _decode(message, body)))
        return decoded


def index_log(data: bytes | bytearray | memoryview) -> LogIndex:
    """The index of every complete record of a log, its formats learnt from its FMT records as
    they come; see :class:`LogRead` for the torn tail. Raises :class:`DataFlashError` on
    damage before it."""
    view = memoryview(data)
    formats: dict[int, MessageFormat] = {FMT_TYPE: SCHEMA["FMT"]}
    lengths = [0] * 256
    lengths[FMT_TYPE] = SCHEMA["FMT"].length
    offsets, type_ids = array("Q"), array("B")
    offset = 0
    size = len(view)
    while offset < size:
        if size - offset < HEADER_SIZE:
            if bytes(view[offset:size]) != HEADER[: size - offset]:
                raise DataFlashError(f"bad record header at byte {offset}")
            break  # torn inside the header
        head1, head2, type_id = view[offset], view[offset + 1], view[offset + 2]
        if head1 != HEAD1 or head2 != HEAD2:
            raise DataFlashError(f"bad record header 0x{head1:02x} 0x{head2:02x} at byte {offset}")
        length = lengths[type_id]
        if length == 0:
            raise DataFlashError(f"record of undeclared type {type_id} at byte {offset}")
        end = offset + length
        if end > size:
            break  # torn inside the body
        if type_id == FMT_TYPE:
            body = bytes(view[offset + HEADER_SIZE : end])
            declared = _format_from_fmt(SCHEMA["FMT"].packer.unpack(body))
            formats[declared.type_id] = declared
            lengths[declared.type_id] = declared.length
        offsets.append(offset)
        type_ids.append(type_id)
        offset = end
    return LogIndex(view, formats, offsets, type_ids, offset, size - offset)


def read_log(data: bytes | bytearray | memoryview) -> LogRead:
    """Every complete record of a log, decoded with the formats the log itself declares; see
    :class:`LogRead` for the torn tail. Raises :class:`DataFlashError` on damage before it."""
    index = index_log(data)
    formats = {type_id: f for type_id, f in index.formats.items() if type_id != FMT_TYPE}
    return LogRead(index.messages(), formats, index.valid_bytes, index.torn_tail_bytes)
