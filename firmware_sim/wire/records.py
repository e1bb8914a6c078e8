"""Versioned binary records of the plant <-> firmware contract, and their codec.

Every message is one fixed-size little-endian record behind a 24-byte header::

    offset  type     field
    0       4s       magic b"FCSM"
    4       u8       major version (1): a different major is never decoded
    5       u8       minor version (3): a higher minor may append fields or define flag bits
                     and reserved words; read the known prefix
    6       u16      kind (1 MotorCommand, 2 PlantState, 3 FaultCommand, 4 PlantInfo,
                     5 ResetCommand)
    8       u64      frame counter of the producer (lockstep: the tick the record belongs to)
    16      u64      time_us, integer microseconds of the producer's clock (simulated in lockstep)

The body layouts are in each record's docstring; every field is 8-byte aligned, flags words
are u32 whose unknown bits are ignored, and reserved words are written as zero. Frames are the
paper's: world frame z up (eqs 1-6), attitude roll φ, pitch θ, yaw ψ, and attitude rates the
Euler-angle derivatives (not body rates). The codec is structural only: it checks size, magic,
version and kind, never physical ranges (that is for the plant and the firmware).

Speed matters here (400 Hz to 10 kHz loops): struct layouts are precompiled, decoded arrays
are read-only numpy views into the immutable payload bytes (no copies), and decoding builds
the record without re-running the constructor's checks, because the layout already fixes
every shape and dtype. Records built by hand take ``float64`` arrays as given (no copy): do not
mutate an array while a record that holds it is in use.

Must not import: anything of the project but ``firmware_sim.wire``; no zenoh (log readers and
ground tools use this module without a zenoh session).
"""

import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Final, NamedTuple, TypeVar

import numpy as np
import numpy.typing as npt

from firmware_sim.wire.errors import WireFormatError
from firmware_sim.wire.keys import Topic

FloatArray = npt.NDArray[np.float64]
"""1-D float64 array; the length is given where it is used."""

IntArray = npt.NDArray[np.int64]
"""1-D int64 array; the length is given where it is used."""

MAGIC: Final = b"FCSM"
WIRE_MAJOR: Final = 1
WIRE_MINOR: Final = 3
"""1: FaultCommand carries fault shapes (ramps, intermittent periods) after its step faults.
2: PlantState names the motor command its step integrated (flags bit 1, the reserved word).
3: PlantInfo says how many vehicles the plant steps in one world (the reserved word)."""
HEADER_SIZE: Final = 24

KIND_MOTOR_COMMAND: Final = 1
KIND_PLANT_STATE: Final = 2
KIND_FAULT_COMMAND: Final = 3
FAULT_SHAPE_FLOATS: Final = 27
"""FaultCommand's shape slots: ramp, period and on-time of 9 faults (4 speed, 4 thrust, 1
supply)."""
KIND_PLANT_INFO: Final = 4
KIND_RESET_COMMAND: Final = 5

PLANT_VERSION_BYTES: Final = 16
"""Width of PlantInfo.plant_version on the wire (NUL-padded ASCII)."""

_F64: Final = np.dtype("<f8")
_I64: Final = np.dtype("<i8")
_FLAG0: Final = 1
_FLAG1: Final = 2
_U32_MODULUS: Final = 1 << 32

_HEADER = struct.Struct("<4sBBHQQ")
assert _HEADER.size == HEADER_SIZE

# Per-record structs. The arrays are written with ndarray.tobytes() and read with
# np.frombuffer(); the scalar parts are packed by these structs (measured fastest).
_U32_PAIR = struct.Struct("<II")  # flags word + reserved word
_MC_BODY = struct.Struct("<4dII")  # MotorCommand: motor_speed, flags, reserved
_FC_SEQ = struct.Struct("<II")  # FaultCommand: sequence, reserved
_FC_TAIL = struct.Struct("<dq")  # FaultCommand: supply_drop, supply_drop_start_us
_RC_BODY = struct.Struct("<II")  # ResetCommand: sequence, reserved
_PI_HEAD = struct.Struct("<IIII16s")  # PlantInfo: sim, loop rates, flags, world size, version


class Header(NamedTuple):
    """The decoded header of a record (the magic is checked, not kept)."""

    major: int
    """Wire major version of the producer."""
    minor: int
    """Wire minor version of the producer (may be higher than ours)."""
    kind: int
    """Record kind (``Record.KIND`` of the record class)."""
    frame: int
    """Producer's frame counter, u64."""
    time_us: int
    """Producer's clock in integer microseconds, u64."""


class Record:
    """Base of the wire records: each subclass fixes its kind, size and layout."""

    KIND: ClassVar[int]
    SIZE: ClassVar[int]
    """Total size in bytes of this record at WIRE_MAJOR.WIRE_MINOR, header included."""

    def _encode_body(self) -> tuple[bytes, ...]:
        raise NotImplementedError

    @classmethod
    def _from_payload(cls, key: str, payload: bytes) -> Any:
        raise NotImplementedError


R = TypeVar("R", bound=Record)

_new = object.__new__
_set = object.__setattr__


def _build(cls: type[R], fields: dict[str, Any]) -> R:
    """An instance of the frozen dataclass ``cls`` with ``fields``, bypassing ``__init__``.

    Used by the decoders only: the wire layout already guarantees every shape and dtype, and
    this is three times faster than the generated ``__init__`` (which sets each frozen field
    through ``object.__setattr__`` and then reruns the checks of ``__post_init__``).
    """
    obj = _new(cls)
    _set(obj, "__dict__", fields)
    return obj


def _vector(record: Record, name: str, length: int, dtype: np.dtype[Any] = _F64) -> None:
    """Coerce the field ``name`` to a 1-D array of ``dtype`` and ``length`` (no copy if it is)."""
    value = getattr(record, name)
    if type(value) is np.ndarray and value.dtype == dtype and value.shape == (length,):
        return  # the common case in the loop: already right, skip np.asarray
    if dtype.kind == "i":
        # np.asarray would truncate floats to integers without a word: refuse them instead.
        raw = np.asarray(value)
        if raw.dtype.kind not in "iu":
            raise WireFormatError(
                f"{type(record).__name__}.{name} must hold integers, got dtype {raw.dtype}"
            )
    array = np.asarray(value, dtype=dtype)
    if array.shape != (length,):
        raise WireFormatError(
            f"{type(record).__name__}.{name} must have shape ({length},), got {array.shape}"
        )
    if array is not value:
        _set(record, name, array)


def _scalar(record: Record, name: str, kind: type[float] | type[bool] | type[int]) -> None:
    """Coerce the field ``name`` to a Python float, bool or int."""
    value = getattr(record, name)
    try:
        coerced = kind(value)
    except (TypeError, ValueError) as err:
        raise WireFormatError(
            f"{type(record).__name__}.{name} must be a {kind.__name__}, got {value!r}"
        ) from err
    if kind is int and coerced != value:
        raise WireFormatError(f"{type(record).__name__}.{name} must be an integer, got {value!r}")
    if coerced is not value:
        _set(record, name, coerced)


@dataclass(frozen=True, eq=False)
class MotorCommand(Record):
    """Firmware -> plant, on ``fc/motors`` (kind 1, 64 bytes).

    Body: 24 ``motor_speed`` 4 x f64; 56 flags u32 (bit 0 ``armed``); 60 reserved u32.
    """

    KIND: ClassVar[int] = KIND_MOTOR_COMMAND
    SIZE: ClassVar[int] = 64

    motor_speed: FloatArray
    """(4,) rad/s: commanded speed ω1..ω4 of motors 1-4 (the mixer's numbering, eq. 8)."""
    armed: bool
    """True when the firmware is armed; a disarmed plant holds the motors at zero."""

    def __post_init__(self) -> None:
        _vector(self, "motor_speed", 4)
        _scalar(self, "armed", bool)

    def _encode_body(self) -> tuple[bytes, ...]:
        return (_MC_BODY.pack(*self.motor_speed.tolist(), _FLAG0 if self.armed else 0, 0),)

    @classmethod
    def _from_payload(cls, key: str, payload: bytes) -> "MotorCommand":
        *_speeds, flags, _reserved = _MC_BODY.unpack_from(payload, HEADER_SIZE)
        return _build(
            cls,
            {
                "motor_speed": np.frombuffer(payload, _F64, 4, HEADER_SIZE),
                "armed": bool(flags & _FLAG0),
            },
        )


def encode_motor_command(speeds: FloatArray, armed: bool, frame: int, time_us: int) -> bytes:
    """The wire bytes of ``MotorCommand(speeds, armed)`` (``speeds`` (4,) rad/s), without
    building the record: what the control loop sends every tick."""
    try:
        body = _MC_BODY.pack(*speeds.tolist(), _FLAG0 if armed else 0, 0)
    except struct.error as err:
        raise WireFormatError(f"MotorCommand.motor_speed must be 4 floats, got {speeds!r}") from err
    return _header(MotorCommand, frame, time_us) + body


def decode_motor_command(
    key: str, payload: bytes | bytearray | memoryview
) -> tuple[Header, tuple[float, float, float, float], bool]:
    """Check a payload received on ``key`` as ``decode`` does for a MotorCommand, and return
    its header, its motor speeds as Python floats and ``armed``: what the plant reads every
    tick."""
    payload, header = _checked(key, payload, MotorCommand)
    s1, s2, s3, s4, flags, _reserved = _MC_BODY.unpack_from(payload, HEADER_SIZE)
    return header, (s1, s2, s3, s4), bool(flags & _FLAG0)


@dataclass(frozen=True, eq=False)
class PlantState(Record):
    """Plant -> firmware, on ``plant/state`` (kind 2, 264 bytes): the physical truth.

    Body: 24 ``position``, 48 ``velocity``, 72 ``attitude``, 96 ``attitude_rate`` (3 x f64
    each); 120 ``motor_speed``, 152 ``controls``, 184 ``speed_loss``, 216 ``thrust_loss``
    (4 x f64 each); 248 ``supply_drop`` f64; 256 flags u32 (bit 0 ``on_ground``, bit 1
    ``command_frame`` is set); 260 ``command_frame`` u32 (since wire 1.2; zero when unset).
    """

    KIND: ClassVar[int] = KIND_PLANT_STATE
    SIZE: ClassVar[int] = 264

    position: FloatArray
    """(3,) m: x, y, z in the world frame, z up."""
    velocity: FloatArray
    """(3,) m/s: ẋ, ẏ, ż in the world frame, z up."""
    attitude: FloatArray
    """(3,) rad: roll φ, pitch θ, yaw ψ."""
    attitude_rate: FloatArray
    """(3,) rad/s: φ̇, θ̇, ψ̇, Euler-angle rates (not body rates)."""
    motor_speed: FloatArray
    """(4,) rad/s: speed ω1..ω4 the motors deliver, after faults."""
    controls: FloatArray
    """(4,) delivered controls of eq. 8 after faults: U1 thrust N, U2 N, U3 N, U4 yaw N·m."""
    speed_loss: FloatArray
    """(4,) in [0, 1]: active loss of motor speed per motor (thrust falls with its square)."""
    thrust_loss: FloatArray
    """(4,) in [0, 1]: active loss of thrust effectiveness per motor (eq. 9)."""
    supply_drop: float
    """In [0, 1]: active supply drop, common to all motors."""
    on_ground: bool
    """True while the vehicle rests on the ground."""
    command_frame: int | None = None
    """The frame, modulo 2**32, of the MotorCommand the plant integrated over the step that
    ended in this state; None where no command drove it (before the first, a lost controller)
    or the producer is older than wire 1.2. Realtime, it is how the firmware pairs a state
    transition with the command that drove it across the link's delays."""

    def __post_init__(self) -> None:
        _vector(self, "position", 3)
        _vector(self, "velocity", 3)
        _vector(self, "attitude", 3)
        _vector(self, "attitude_rate", 3)
        _vector(self, "motor_speed", 4)
        _vector(self, "controls", 4)
        _vector(self, "speed_loss", 4)
        _vector(self, "thrust_loss", 4)
        _scalar(self, "supply_drop", float)
        _scalar(self, "on_ground", bool)
        if self.command_frame is not None:
            _scalar(self, "command_frame", int)
            if not 0 <= self.command_frame < _U32_MODULUS:
                raise WireFormatError(
                    f"PlantState.command_frame must be in 0..{_U32_MODULUS - 1}, "
                    f"got {self.command_frame!r}"
                )

    def _encode_body(self) -> tuple[bytes, ...]:
        values = np.concatenate(
            (
                self.position,
                self.velocity,
                self.attitude,
                self.attitude_rate,
                self.motor_speed,
                self.controls,
                self.speed_loss,
                self.thrust_loss,
                (self.supply_drop,),
            )
        )
        return _plant_state_body_bytes(values, self.on_ground, self.command_frame)

    @classmethod
    def _from_payload(cls, key: str, payload: bytes) -> "PlantState":
        v, on_ground, command_frame = _plant_state_body(payload)
        return _build(
            cls,
            {
                "position": v[0:3],
                "velocity": v[3:6],
                "attitude": v[6:9],
                "attitude_rate": v[9:12],
                "motor_speed": v[12:16],
                "controls": v[16:20],
                "speed_loss": v[20:24],
                "thrust_loss": v[24:28],
                "supply_drop": float(v[28]),
                "on_ground": on_ground,
                "command_frame": command_frame,
            },
        )


PLANT_STATE_FLOATS: Final = 29
"""PlantState's body up to its flags word is 29 consecutive f64 in layout order: position,
velocity, attitude, attitude_rate (3 each), motor_speed, controls, speed_loss, thrust_loss (4
each), supply_drop. The control loop moves the state as these 29 values, in one copy each way
(``encode_plant_state``, ``decode_plant_state``), not as ten fields."""
_PLANT_STATE_FLAGS: Final = HEADER_SIZE + 8 * PLANT_STATE_FLOATS
"""Offset of PlantState's flags word (u32), then its command frame (u32)."""


def _plant_state_tail(on_ground: bool, command_frame: int | None) -> tuple[int, int]:
    """PlantState's flags word and command-frame word."""
    flags = _FLAG0 if on_ground else 0
    if command_frame is None:
        return flags, 0
    return flags | _FLAG1, command_frame % _U32_MODULUS


def _plant_state_body_bytes(
    values: FloatArray, on_ground: bool, command_frame: int | None
) -> tuple[bytes, bytes]:
    tail = _U32_PAIR.pack(*_plant_state_tail(on_ground, command_frame))
    return values.astype(_F64, copy=False).tobytes(), tail


def _plant_state_body(payload: bytes) -> tuple[FloatArray, bool, int | None]:
    flags, command_frame = _U32_PAIR.unpack_from(payload, _PLANT_STATE_FLAGS)
    values = np.frombuffer(payload, _F64, PLANT_STATE_FLOATS, HEADER_SIZE)
    return values, bool(flags & _FLAG0), command_frame if flags & _FLAG1 else None


def encode_plant_state(
    values: FloatArray,
    on_ground: bool,
    frame: int,
    time_us: int,
    command_frame: int | None = None,
) -> bytes:
    """The wire bytes of a PlantState given as its ``PLANT_STATE_FLOATS`` body values.

    What ``encode(PlantState(..., command_frame), frame, time_us)`` gives, without building
    the record.
    Raises WireFormatError for a bad ``frame``/``time_us`` or a ``values`` of another length.
    """
    if values.shape != (PLANT_STATE_FLOATS,):
        raise WireFormatError(
            f"PlantState body must be {PLANT_STATE_FLOATS} floats, got shape {values.shape}"
        )
    encoder = PlantStateEncoder()
    encoder.values[:] = values
    return encoder.encode(on_ground, frame, time_us, command_frame)


class PlantStateEncoder:
    """PlantStates encoded in one buffer of its own, reused: the plant fills :attr:`values`
    (the ``PLANT_STATE_FLOATS`` body floats, a writable view into the buffer) in place, and
    :meth:`encode` writes header and flags and returns the bytes.

    The bytes are :func:`encode_plant_state`'s (which is built on it); what it saves is the
    body array and the joined pieces a tick: a lockstep plant publishes a state every tick,
    and building them cost about as much as the one-vehicle integration. Not thread-safe: one
    encoder per publisher, used under its lock."""

    def __init__(self) -> None:
        self._buffer = bytearray(PlantState.SIZE)
        self.values: FloatArray = np.frombuffer(self._buffer, _F64, PLANT_STATE_FLOATS, HEADER_SIZE)
        """(PLANT_STATE_FLOATS,) the body, written in place by the caller."""

    def encode(
        self, on_ground: bool, frame: int, time_us: int, command_frame: int | None = None
    ) -> bytes:
        """The PlantState bytes of :attr:`values` with ``on_ground``, ``frame``, ``time_us``
        and ``command_frame`` (taken modulo 2**32); WireFormatError for a bad ``frame`` or
        ``time_us``."""
        buffer = self._buffer
        try:
            _HEADER.pack_into(
                buffer, 0, MAGIC, WIRE_MAJOR, WIRE_MINOR, KIND_PLANT_STATE, frame, time_us
            )
        except struct.error as err:
            raise WireFormatError(
                f"cannot encode PlantState frame={frame!r} time_us={time_us!r}: {err}"
            ) from err
        flags, command_word = _plant_state_tail(on_ground, command_frame)
        _U32_PAIR.pack_into(buffer, _PLANT_STATE_FLAGS, flags, command_word)
        return bytes(buffer)


def decode_plant_state(
    key: str, payload: bytes | bytearray | memoryview
) -> tuple[Header, FloatArray, bool, int | None]:
    """Check a payload received on ``key`` as ``decode`` does for a PlantState, and return its
    header, its ``PLANT_STATE_FLOATS`` body values (a read-only view), ``on_ground`` and
    ``command_frame``."""
    payload, header = _checked(key, payload, PlantState)
    values, on_ground, command_frame = _plant_state_body(payload)
    return header, values, on_ground, command_frame


@dataclass(frozen=True, eq=False)
class FaultCommand(Record):
    """Firmware -> plant, on ``fc/fault`` (kind 3, 392 bytes): the whole fault schedule.

    Each command replaces the previous schedule; ``sequence`` grows by one per change so the
    plant can acknowledge the one it applied. Start times are in plant simulated time.

    Body: 24 ``sequence`` u32; 28 reserved u32; 32 ``speed_loss`` 4 x f64; 64
    ``speed_loss_start_us`` 4 x i64; 96 ``thrust_loss`` 4 x f64; 128 ``thrust_loss_start_us``
    4 x i64; 160 ``supply_drop`` f64; 168 ``supply_drop_start_us`` i64; since wire 1.1, 176
    ``shapes`` 27 x f64.
    """

    KIND: ClassVar[int] = KIND_FAULT_COMMAND
    SIZE: ClassVar[int] = 392

    sequence: int
    """u32: number of this schedule, one more per change."""
    speed_loss: FloatArray
    """(4,) in [0, 1]: loss of motor speed per motor, from its start time on."""
    speed_loss_start_us: IntArray
    """(4,) int64 µs of plant simulated time at which each speed loss starts."""
    thrust_loss: FloatArray
    """(4,) in [0, 1]: loss of thrust effectiveness per motor (eq. 9), from its start time on."""
    thrust_loss_start_us: IntArray
    """(4,) int64 µs of plant simulated time at which each thrust loss starts."""
    supply_drop: float
    """In [0, 1]: supply drop common to all motors, from its start time on."""
    supply_drop_start_us: int
    """int64 µs of plant simulated time at which the supply drop starts."""
    shapes: FloatArray = field(default_factory=lambda: np.zeros(FAULT_SHAPE_FLOATS))
    """(27,) seconds: each fault's ramp, then its intermittent period, then its on-time, each
    as speed loss ×4, thrust loss ×4, supply drop (``core.faults``' shape slots, in order);
    zeros: step faults."""

    def __post_init__(self) -> None:
        _scalar(self, "sequence", int)
        _vector(self, "speed_loss", 4)
        _vector(self, "speed_loss_start_us", 4, _I64)
        _vector(self, "thrust_loss", 4)
        _vector(self, "thrust_loss_start_us", 4, _I64)
        _scalar(self, "supply_drop", float)
        _scalar(self, "supply_drop_start_us", int)
        _vector(self, "shapes", FAULT_SHAPE_FLOATS)

    def _encode_body(self) -> tuple[bytes, ...]:
        return (
            _FC_SEQ.pack(self.sequence, 0),
            self.speed_loss.tobytes(),
            self.speed_loss_start_us.tobytes(),
            self.thrust_loss.tobytes(),
            self.thrust_loss_start_us.tobytes(),
            _FC_TAIL.pack(self.supply_drop, self.supply_drop_start_us),
            self.shapes.tobytes(),
        )

    @classmethod
    def _from_payload(cls, key: str, payload: bytes) -> "FaultCommand":
        sequence, _reserved = _FC_SEQ.unpack_from(payload, 24)
        supply_drop, supply_drop_start_us = _FC_TAIL.unpack_from(payload, 160)
        return _build(
            cls,
            {
                "sequence": sequence,
                "speed_loss": np.frombuffer(payload, _F64, 4, 32),
                "speed_loss_start_us": np.frombuffer(payload, _I64, 4, 64),
                "thrust_loss": np.frombuffer(payload, _F64, 4, 96),
                "thrust_loss_start_us": np.frombuffer(payload, _I64, 4, 128),
                "supply_drop": supply_drop,
                "supply_drop_start_us": supply_drop_start_us,
                "shapes": np.frombuffer(payload, _F64, FAULT_SHAPE_FLOATS, 176),
            },
        )


@dataclass(frozen=True, eq=False)
class ResetCommand(Record):
    """Firmware -> plant, a query on ``fc/reset`` (kind 5, 32 bytes): start a new flight.

    The firmware rebooted in place: the plant puts the vehicle back at rest at its initial
    pose, restarts its clock at zero (frame 0) and answers with the same record once it has.
    The fault schedule is kept; the rebooted firmware sends its own, as at any start. In
    lockstep a motor command of tick 0 resets as well; realtime needs this record, since there
    the plant's clock runs on its own.

    Body: 24 ``sequence`` u32; 28 reserved u32.
    """

    KIND: ClassVar[int] = KIND_RESET_COMMAND
    SIZE: ClassVar[int] = 32

    sequence: int
    """u32: number of this reset, one more per reboot, echoed in the answer."""

    def __post_init__(self) -> None:
        _scalar(self, "sequence", int)

    def _encode_body(self) -> tuple[bytes, ...]:
        return (_RC_BODY.pack(self.sequence, 0),)

    @classmethod
    def _from_payload(cls, key: str, payload: bytes) -> "ResetCommand":
        sequence, _reserved = _RC_BODY.unpack_from(payload, HEADER_SIZE)
        return _build(cls, {"sequence": sequence})


@dataclass(frozen=True, eq=False)
class PlantInfo(Record):
    """Plant -> anyone, on ``plant/info`` (kind 4, 104 bytes): how the plant runs.

    Body: 24 ``sim_rate_hz`` u32; 28 ``loop_rate_hz`` u32; 32 flags u32 (bit 0 ``lockstep``);
    36 ``world_vehicles`` u32 (since wire 1.3; reserved, zero, before); 40 ``plant_version`` 16
    bytes NUL-padded ASCII; 56 ``position`` 3 x f64; 80 ``attitude`` 3 x f64.
    """

    KIND: ClassVar[int] = KIND_PLANT_INFO
    SIZE: ClassVar[int] = 104

    sim_rate_hz: int
    """u32 Hz: integration rate of the plant."""
    loop_rate_hz: int
    """u32 Hz: firmware loop rate the plant steps for in lockstep (sim_rate_hz / loop_rate_hz
    integration sub-steps per motor command)."""
    lockstep: bool
    """True if the plant advances only on motor commands (lockstep), False in realtime."""
    plant_version: str
    """Version of the plant build: printable ASCII, at most 16 characters."""
    position: FloatArray
    """(3,) m: initial position in the world frame, z up."""
    attitude: FloatArray
    """(3,) rad: initial roll φ, pitch θ, yaw ψ."""
    world_vehicles: int = 0
    """u32: how many vehicles the plant steps in one world (a lockstep world steps once every
    vehicle's command is in); 0 from a plant before wire 1.3, which did not say."""

    def __post_init__(self) -> None:
        _scalar(self, "sim_rate_hz", int)
        _scalar(self, "loop_rate_hz", int)
        _scalar(self, "lockstep", bool)
        _scalar(self, "world_vehicles", int)
        version = self.plant_version
        if (
            not isinstance(version, str)
            or len(version) > PLANT_VERSION_BYTES
            or not (version.isascii() and version.isprintable())
        ):
            raise WireFormatError(
                f"PlantInfo.plant_version must be printable ASCII of at most "
                f"{PLANT_VERSION_BYTES} characters, got {version!r}"
            )
        _vector(self, "position", 3)
        _vector(self, "attitude", 3)

    def _encode_body(self) -> tuple[bytes, ...]:
        return (
            _PI_HEAD.pack(
                self.sim_rate_hz,
                self.loop_rate_hz,
                _FLAG0 if self.lockstep else 0,
                self.world_vehicles,
                self.plant_version.encode(),
            ),
            self.position.tobytes(),
            self.attitude.tobytes(),
        )

    @classmethod
    def _from_payload(cls, key: str, payload: bytes) -> "PlantInfo":
        sim_rate_hz, loop_rate_hz, flags, world_vehicles, raw_version = _PI_HEAD.unpack_from(
            payload, 24
        )
        try:
            version = raw_version.rstrip(b"\0").decode("ascii")
        except UnicodeDecodeError as err:
            raise WireFormatError(
                f"{key}: PlantInfo.plant_version is not ASCII: {raw_version!r}"
            ) from err
        return _build(
            cls,
            {
                "sim_rate_hz": sim_rate_hz,
                "loop_rate_hz": loop_rate_hz,
                "lockstep": bool(flags & _FLAG0),
                "plant_version": version,
                "position": np.frombuffer(payload, _F64, 3, 56),
                "attitude": np.frombuffer(payload, _F64, 3, 80),
                "world_vehicles": world_vehicles,
            },
        )


RECORD_TYPES: Final[Mapping[int, type[Record]]] = {
    cls.KIND: cls for cls in (MotorCommand, PlantState, FaultCommand, PlantInfo, ResetCommand)
}
"""Record class by kind."""

TOPIC_RECORDS: Final[Mapping[Topic, type[Record]]] = {
    Topic.MOTORS: MotorCommand,
    Topic.STATE: PlantState,
    Topic.FAULT: FaultCommand,
    Topic.INFO: PlantInfo,
    Topic.RESET: ResetCommand,
}
"""The record class each topic carries."""


def _kind_name(kind: int) -> str:
    cls = RECORD_TYPES.get(kind)
    return f"kind {kind} ({cls.__name__ if cls is not None else 'unknown'})"


def _header(cls: type[Record], frame: int, time_us: int) -> bytes:
    try:
        return _HEADER.pack(MAGIC, WIRE_MAJOR, WIRE_MINOR, cls.KIND, frame, time_us)
    except struct.error as err:
        raise WireFormatError(
            f"cannot encode {cls.__name__} frame={frame!r} time_us={time_us!r}: {err}"
        ) from err


def encode(record: Record, frame: int, time_us: int) -> bytes:
    """The wire bytes of ``record`` with header ``frame`` (u64) and ``time_us`` (u64 µs).

    Raises WireFormatError if ``frame`` or ``time_us`` is not an integer in [0, 2**64).
    """
    out = b"".join((_header(type(record), frame, time_us), *record._encode_body()))
    if len(out) != record.SIZE:
        # Only possible if an array was resized in place after the record was built.
        raise WireFormatError(
            f"{type(record).__name__} encoded to {len(out)} bytes, its layout has {record.SIZE}"
        )
    return out


def decode_header(key: str, payload: bytes | bytearray | memoryview) -> Header:
    """The header of a payload received on ``key``, after checking its size, magic and major.

    For log readers and dispatchers that do not know the kind in advance; ``decode`` checks
    the same things itself.
    """
    n = len(payload)
    if n < HEADER_SIZE:
        raise WireFormatError(
            f"{key}: {n} bytes received, shorter than the {HEADER_SIZE}-byte record header"
        )
    magic, major, minor, kind, frame, time_us = _HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise WireFormatError(
            f"{key}: magic {bytes(magic)!r} received, expected {MAGIC!r}: not an fcsim record"
        )
    if major != WIRE_MAJOR:
        raise WireFormatError(
            f"{key}: wire version {major}.{minor} received, "
            f"this build speaks {WIRE_MAJOR}.{WIRE_MINOR}"
        )
    return Header(major, minor, kind, frame, time_us)


def decode(
    key: str, payload: bytes | bytearray | memoryview, expected: type[R]
) -> tuple[Header, R]:
    """Check and decode a payload received on ``key`` that must hold an ``expected`` record.

    Raises WireFormatError, naming ``key`` and both values, on a wrong magic, major version,
    kind, or size. A payload of the same major but another minor version may be longer than
    ours (the producer appended fields): its known prefix is decoded. A shorter payload, or a
    longer one of our own minor version, is an error. The returned arrays are read-only views
    into an immutable copy of ``payload`` (no copy at all when ``payload`` is ``bytes``).
    """
    payload, header = _checked(key, payload, expected)
    return header, expected._from_payload(key, payload)


def _checked(
    key: str, payload: bytes | bytearray | memoryview, expected: type[Record]
) -> tuple[bytes, Header]:
    """``decode``'s checks: the payload as immutable bytes, and its header."""
    if type(payload) is not bytes:
        # A bytearray or memoryview may be reused by the caller: the record must not alias it.
        payload = bytes(payload)
    # Inlined decode_header: this is the hot path of the control loop.
    n = len(payload)
    if n < HEADER_SIZE:
        raise WireFormatError(
            f"{key}: {n} bytes received, shorter than the {HEADER_SIZE}-byte record header "
            f"(expected a {expected.SIZE}-byte {expected.__name__})"
        )
    magic, major, minor, kind, frame, time_us = _HEADER.unpack_from(payload)
    if magic != MAGIC or major != WIRE_MAJOR:
        decode_header(key, payload)  # raises with the right message
    if kind != expected.KIND:
        raise WireFormatError(
            f"{key}: record {_kind_name(kind)} received, expected {_kind_name(expected.KIND)} "
            f"(wire version {major}.{minor})"
        )
    size = expected.SIZE
    if n != size and (n < size or minor == WIRE_MINOR):
        raise WireFormatError(
            f"{key}: {n}-byte {expected.__name__} received (wire version {major}.{minor}), "
            f"this build (wire version {WIRE_MAJOR}.{WIRE_MINOR}) expects {size} bytes"
            + (" or more" if minor != WIRE_MINOR else "")
        )
    return payload, Header(major, minor, kind, frame, time_us)


def decode_any(key: str, payload: bytes | bytearray | memoryview) -> tuple[Header, Record]:
    """Decode a payload of any known kind (for log readers); WireFormatError if unknown."""
    header = decode_header(key, payload)
    cls = RECORD_TYPES.get(header.kind)
    if cls is None:
        raise WireFormatError(
            f"{key}: record {_kind_name(header.kind)} received "
            f"(wire version {header.major}.{header.minor}), this build knows kinds "
            f"{sorted(RECORD_TYPES)}"
        )
    return decode(key, payload, cls)
