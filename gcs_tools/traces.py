"""One flight as time series, whatever file it came from: the input of ``gcs plot``.

What it is for: :func:`read_trace` turns a flight record into a :class:`Trace` (named series in
the paper's frame: world NWU with z up, φ θ ψ as in eqs 1-6), so that ``gcs_tools.plot`` has
one drawing path for every source:

- a DataFlash ``.bin`` onboard log (``firmware_sim.wire.dataflash``): everything; positions
  and references from TRK, attitude, references and Euler rates from EUL, motor speeds from
  MOT, U1..U4 from CTL, sliding surfaces from SMC (one record per channel), fault onsets
  from FLT (State 1: active in the plant), mode changes from MODE; the fault estimator's
  effectiveness η1..η4 and its detection from FTC, against the truth the plant's FLT records
  give (State 1 onsets, State 2 ends: :func:`effectiveness_from_faults`);
- a lockstep run file (``firmware-sim --out run.npz``, ``core.sim.RECORD_LAYOUT``): the same,
  from the per-tick record (fault onsets where the active faults change), the estimate from
  its ``ftc`` array against the truth of its ``faults`` array; no modes;
- a ``.tlog`` (what telemetry carries, at stream rates): position (LOCAL_POSITION_NED),
  attitude (ATTITUDE), commanded motor speeds (SERVO_OUTPUT_RAW, 1000 + 1000·Ω/Ω_max µs),
  U1..U4 and sliding surfaces if the "SMC" DEBUG_FLOAT_ARRAY was streamed, fault onsets from
  the "FAULTS" array (streamed at 1 Hz: an onset shows up to a second late), the estimate
  from the "FTC" array against the "FAULTS" truth, modes from
  HEARTBEAT (placed at the vehicle time of the telemetry around them). No references, so no
  tracking errors.

Tracking errors are the controller's (``core.smc.tracking_errors_one``): e = X_d − X over
[z, φ, θ, ψ] (yaw wrapped) and ė = [ż_d − ż, −φ̇, −θ̇, −ψ̇] (the attitude references are
taken as slowly varying, as the controller takes them).

Must not import: ``firmware_sim`` beyond ``core`` and ``wire``; no matplotlib.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from gcs_tools.errors import GcsError, GcsUsageError

if TYPE_CHECKING:
    from firmware_sim.wire.dataflash import LogIndex

FloatArray = npt.NDArray[np.float64]

CHANNELS = ("z", "φ", "θ", "ψ")
MOTOR_SPEED_MAX = 523.0
"""Ω_max of the Pelican (rad/s, ``core.model.PELICAN.motor_speed_max``), which maps
SERVO_OUTPUT_RAW back to rad/s; not imported from ``core.model``, whose numba import a
plot of a tlog should not pay for (a unit test checks the two agree)."""
MODE_NAMES = {3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND"}
"""ArduCopter custom-mode numbers of the emulator's modes."""
FAULT_NAMES = [
    *(f"motor{m} speed" for m in range(1, 5)),
    *(f"motor{m} thrust" for m in range(1, 5)),
    "supply",
]
"""What each of the nine active-fault slots (``core.faults``, the "FAULTS" array) is."""
FTC_MOTOR_ALL = 5
"""FTC's Mot (``core.ftc.FO_MOTOR``) for a drop common to all motors."""


class TraceError(GcsError, ValueError):
    """A file that is not a flight record this module reads, or one without data."""


@dataclass(frozen=True)
class Series:
    """Samples of some named quantities: ``values[i, j]`` is quantity j at ``time_s[i]``."""

    time_s: FloatArray
    """(N,) seconds of vehicle time."""
    values: FloatArray
    """(N, K)."""

    def __post_init__(self) -> None:
        if self.values.ndim != 2 or self.values.shape[0] != self.time_s.shape[0]:
            raise TraceError(f"series of {self.time_s.shape} times has values {self.values.shape}")

    def column(self, index: int) -> FloatArray:
        column: FloatArray = self.values[:, index]
        return column

    def at(self, time_s: float) -> FloatArray:
        """The sample nearest ``time_s`` (K,)."""
        index = int(np.clip(np.searchsorted(self.time_s, time_s), 0, len(self.time_s) - 1))
        sample: FloatArray = self.values[index]
        return sample


@dataclass(frozen=True)
class Event:
    """Something that happened at a time: a fault onset or a mode change."""

    time_s: float
    kind: str
    """``fault``, ``mode`` or ``detection`` (the fault estimator's)."""
    text: str


@dataclass
class Trace:
    """One flight. Any series is None when the source does not carry it."""

    source: str
    """What it was read from, for titles: ``run file run.npz``."""
    position: Series | None = None
    """x, y, z (m), world NWU."""
    position_reference: Series | None = None
    attitude: Series | None = None
    """φ, θ, ψ (rad)."""
    attitude_reference: Series | None = None
    controls: Series | None = None
    """U1..U4 commanded (N, N, N, N·m)."""
    motor_commanded: Series | None = None
    """Ω1..Ω4 commanded (rad/s)."""
    motor_delivered: Series | None = None
    """Ω1..Ω4 the plant delivered, faults included (rad/s)."""
    errors: Series | None = None
    """e over z, φ, θ, ψ."""
    error_rates: Series | None = None
    """ė over z, φ, θ, ψ."""
    surfaces: Series | None = None
    """Sliding surface s (regular) or s_inner (cascaded) over z, φ, θ, ψ."""
    effectiveness: Series | None = None
    """η1..η4, the fault estimator's thrust effectiveness of each motor (1 healthy)."""
    effectiveness_truth: Series | None = None
    """η1..η4 as the plant's faults make them, at the estimate's times (logs and plots
    only: the estimator never sees it)."""
    events: list[Event] = field(default_factory=list)
    controller: str = ""
    """``regular`` or ``cascaded`` if the source says."""

    def faults(self) -> list[Event]:
        return [event for event in self.events if event.kind == "fault"]

    def modes(self) -> list[Event]:
        return [event for event in self.events if event.kind == "mode"]

    def detections(self) -> list[Event]:
        return [event for event in self.events if event.kind == "detection"]


def read_trace(path: Path) -> Trace:
    """The trace of ``path``, chosen by its suffix: ``.bin`` (DataFlash), ``.npz`` (run file),
    ``.tlog``. Raises GcsUsageError for another suffix, TraceError for a file that does not
    read as its suffix says."""
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return read_run_file(path)
    if suffix == ".bin":
        return read_dataflash(path)
    if suffix == ".tlog":
        return read_tlog(path)
    raise GcsUsageError(
        f"{path}: cannot plot a {suffix or 'suffix-less'} file; give a DataFlash .bin, a run "
        "file .npz or a .tlog"
    )


# --- helpers ------------------------------------------------------------------------------------


def _wrap(angle: FloatArray) -> FloatArray:
    """Angles wrapped to [−π, π)."""
    wrapped: FloatArray = (angle + math.pi) % (2 * math.pi) - math.pi
    return wrapped


def _series(time_s: Iterable[float], rows: Iterable[Iterable[float]]) -> Series | None:
    times = np.asarray(list(time_s), dtype=np.float64)
    if times.size == 0:
        return None
    return Series(times, np.asarray([list(row) for row in rows], dtype=np.float64))


def _fault_onsets(time_s: FloatArray, active: FloatArray) -> list[Event]:
    """An event for each slot whose active loss changes, from the nine slots per sample."""
    events: list[Event] = []
    previous = np.zeros(active.shape[1])
    for index in range(active.shape[0]):
        row = active[index]
        for slot in np.flatnonzero(np.abs(row - previous) > 1e-9):
            loss = float(row[slot])
            text = f"{FAULT_NAMES[slot]} {loss:.0%}" if loss > 0 else f"{FAULT_NAMES[slot]} healed"
            events.append(Event(float(time_s[index]), "fault", text))
        previous = row
    return events


def effectiveness_from_faults(active: FloatArray) -> FloatArray:
    """η1..η4 (N, 4) of the nine active-fault slots per sample (N, 9): a speed loss f (and
    the supply drop) scales thrust by (1 − f)², a thrust loss by (1 − f), as the plant
    applies them (eq. 9, section 5.3)."""
    speed, thrust, supply = active[:, 0:4], active[:, 4:8], active[:, 8:9]
    eta: FloatArray = (1.0 - speed) ** 2 * (1.0 - thrust) * (1.0 - supply) ** 2
    return eta


def _detection_text(motor: int, loss: float) -> str:
    who = "all motors" if motor == FTC_MOTOR_ALL else f"motor{motor}"
    return f"detected: {who} {loss:.0%}"


def _detections(
    time_s: FloatArray, detected: FloatArray, motor: FloatArray, loss: FloatArray
) -> list[Event]:
    """An event where the estimator first isolates each motor while it reports a detection:
    the detection itself, then each other motor it isolates later (the firmware tells each
    in a STATUSTEXT by the same rule, ``autopilot.flight``)."""
    events: list[Event] = []
    flagged = detected > 0.5
    for value in np.unique(motor[flagged]):
        if value < 1:
            continue
        row = int(np.flatnonzero(flagged & (motor == value))[0])
        text = _detection_text(int(value), float(loss[row]))
        events.append(Event(float(time_s[row]), "detection", text))
    return sorted(events, key=lambda event: event.time_s)


def _errors_from(
    position: Series, position_reference: Series, attitude: Series, attitude_reference: Series
) -> Series:
    """e over [z, φ, θ, ψ] from states and references sampled at the same times."""
    values = np.column_stack(
        [
            position_reference.column(2) - position.column(2),
            attitude_reference.column(0) - attitude.column(0),
            attitude_reference.column(1) - attitude.column(1),
            _wrap(attitude_reference.column(2) - attitude.column(2)),
        ]
    )
    return Series(position.time_s, values)


# --- run files ----------------------------------------------------------------------------------


def read_run_file(path: Path) -> Trace:
    """The trace of a lockstep run file (``firmware_sim.autopilot.recorder``)."""
    # Slot numbers from the one declaration of the record layout.
    from firmware_sim.core.control import O_ATTITUDE_TARGET, O_CONTROLS, O_DIAGNOSTICS, O_MOTOR
    from firmware_sim.core.guidance import P_VZ, P_X, P_Z
    from firmware_sim.core.smc import D_SURFACE
    from firmware_sim.core.state import S_ROLL, S_ROLL_RATE, S_VZ, S_X, S_YAW_RATE, S_Z

    try:
        with np.load(path) as run:
            arrays = {name: np.asarray(run[name]) for name in run.files}
    except (OSError, ValueError) as error:
        raise TraceError(f"{path} is not a run file: {error}") from None
    missing = {"time", "state", "setpoint", "control", "plant", "faults"} - set(arrays)
    if missing:
        raise TraceError(f"{path} is not a run file: no {', '.join(sorted(missing))}")
    time_s = arrays["time"][:, 0].astype(np.float64)
    if time_s.size == 0:
        raise TraceError(f"{path} holds no ticks")
    state, setpoint, control = arrays["state"], arrays["setpoint"], arrays["control"]
    metadata: dict[str, Any] = {}
    if "metadata" in arrays:
        metadata = json.loads(str(arrays["metadata"]))
    trace = Trace(f"run file {path.name}")
    trace.position = Series(time_s, state[:, S_X : S_X + 3])
    trace.position_reference = Series(time_s, setpoint[:, P_X : P_X + 3])
    trace.attitude = Series(time_s, state[:, S_ROLL : S_ROLL + 3])
    trace.attitude_reference = Series(time_s, control[:, O_ATTITUDE_TARGET : O_ATTITUDE_TARGET + 3])
    trace.controls = Series(time_s, control[:, O_CONTROLS : O_CONTROLS + 4])
    trace.motor_commanded = Series(time_s, control[:, O_MOTOR : O_MOTOR + 4])
    trace.motor_delivered = Series(time_s, arrays["plant"][:, 0:4])
    trace.surfaces = Series(time_s, control[:, O_DIAGNOSTICS + D_SURFACE : O_DIAGNOSTICS + 4])
    trace.errors = Series(
        time_s,
        np.column_stack(
            [
                setpoint[:, P_Z] - state[:, S_Z],
                *(control[:, O_ATTITUDE_TARGET + i] - state[:, S_ROLL + i] for i in range(2)),
                _wrap(control[:, O_ATTITUDE_TARGET + 2] - state[:, S_ROLL + 2]),
            ]
        ),
    )
    trace.error_rates = Series(
        time_s,
        np.column_stack(
            [setpoint[:, P_VZ] - state[:, S_VZ], -state[:, S_ROLL_RATE : S_YAW_RATE + 1]]
        ),
    )
    trace.events = _fault_onsets(time_s, arrays["faults"])
    if "ftc" in arrays and arrays["ftc"].shape[0] == time_s.size:
        # Slots of core.ftc: FO_EFFECTIVENESS 0..3, FO_DETECTED 4, FO_MOTOR 5, FO_SPEED_LOSS 7.
        ftc = arrays["ftc"]
        trace.effectiveness = Series(time_s, ftc[:, 0:4])
        trace.effectiveness_truth = Series(time_s, effectiveness_from_faults(arrays["faults"]))
        trace.events += _detections(time_s, ftc[:, 4], ftc[:, 5], ftc[:, 7])
        trace.events.sort(key=lambda event: event.time_s)
    kind = metadata.get("parameters", {}).get("SMC_TYPE")
    trace.controller = {0: "regular", 1: "cascaded"}.get(int(kind), "") if kind is not None else ""
    return trace


# --- DataFlash logs -----------------------------------------------------------------------------


def record_columns(
    index: LogIndex, name: str, fields: tuple[str, ...]
) -> tuple[FloatArray, FloatArray]:
    """TimeUS (s) and ``fields`` of every ``name`` record of a log's index, read
    as arrays in one pass of numpy over the records' bytes (a 100 s log has 400 000 records:
    decoding them one by one took seconds and hundreds of MB)."""
    from firmware_sim.wire import dataflash

    message = index.format_named(name)
    if message is None:
        return np.zeros(0), np.zeros((0, len(fields)))
    layout: list[tuple[str, str]] = []
    for char, column in zip(message.format, message.columns, strict=True):
        code = dataflash.FORMAT_CHARS[char]
        layout.append((column, f"S{code[:-1]}" if code.endswith("s") else f"<{code}"))
    dtype = np.dtype(layout)
    types = np.frombuffer(index.type_ids, dtype=np.uint8)
    starts = np.frombuffer(index.offsets, dtype=np.uint64)[types == message.type_id]
    raw = np.frombuffer(index.data, dtype=np.uint8)
    spans = starts.astype(np.int64)[:, None] + dataflash.HEADER_SIZE + np.arange(dtype.itemsize)
    records = raw[spans].view(dtype)[:, 0]
    values = np.empty((records.size, len(fields)))
    for k, column in enumerate(fields):
        values[:, k] = records[column]
        char = message.format[message.columns.index(column)]
        values[:, k] *= dataflash.SCALED.get(char, 1.0)
    return records["TimeUS"] / 1e6, values


def read_dataflash(path: Path) -> Trace:
    """The trace of a DataFlash onboard log (``firmware_sim.wire.dataflash``'s schema). A
    torn tail (a log cut by a crash) is left out."""
    from firmware_sim.wire import dataflash

    try:
        index = dataflash.index_log(path.read_bytes())
    except (OSError, dataflash.DataFlashError) as error:
        raise TraceError(f"{path} is not a readable DataFlash log: {error}") from None

    trace = Trace(f"DataFlash log {path.name}")
    t, track = record_columns(index, "TRK", ("X", "Y", "Z", "DX", "DY", "DZ", "VZ", "DVZ"))
    if t.size:
        trace.position = Series(t, track[:, 0:3])
        trace.position_reference = Series(t, track[:, 3:6])
    t_att, euler = record_columns(index, "EUL", ("R", "P", "Y", "DR", "DP", "DY", "RR", "PR", "YR"))
    if t_att.size:
        trace.attitude = Series(t_att, euler[:, 0:3])
        trace.attitude_reference = Series(t_att, euler[:, 3:6])
    if t.size and t_att.size == t.size:  # one TRK and one EUL per tick
        trace.errors = _errors_from(
            trace.position,  # type: ignore[arg-type]
            trace.position_reference,  # type: ignore[arg-type]
            trace.attitude,  # type: ignore[arg-type]
            trace.attitude_reference,  # type: ignore[arg-type]
        )
        trace.error_rates = Series(t, np.column_stack([track[:, 7] - track[:, 6], -euler[:, 6:9]]))
    t, motors = record_columns(index, "MOT", ("C1", "C2", "C3", "C4", "D1", "D2", "D3", "D4"))
    if t.size:
        trace.motor_commanded = Series(t, motors[:, 0:4])
        trace.motor_delivered = Series(t, motors[:, 4:8])
    t, controls = record_columns(index, "CTL", ("U1", "U2", "U3", "U4"))
    if t.size:
        trace.controls = Series(t, controls)
    t, smc = record_columns(index, "SMC", ("C", "S"))
    if t.size:
        # One record per channel and tick: keep the ticks that have all four.
        per_channel = [smc[smc[:, 0] == c] for c in range(4)]
        times = [t[smc[:, 0] == c] for c in range(4)]
        count = min(len(p) for p in per_channel)
        if count:
            trace.surfaces = Series(
                times[0][:count], np.column_stack([p[:count, 1] for p in per_channel])
            )
    for record in index.messages("FLT"):
        if int(record["State"]) != 1:
            continue
        motor = int(record["Motor"])
        who = "all motors" if motor == 0 else f"motor{motor}"
        text = f"{who} {record['Kind']} {float(record['Mag']):.0%}"
        trace.events.append(Event(int(record["TimeUS"]) / 1e6, "fault", text))
    _read_estimate(index, trace)
    for record in index.messages("MODE"):
        number = int(record["ModeNum"])
        name = MODE_NAMES.get(number, f"MODE{number}")
        trace.events.append(Event(int(record["TimeUS"]) / 1e6, "mode", name))
    trace.events.sort(key=lambda event: event.time_s)
    header = index.messages("HDR")
    if header:
        trace.controller = {0: "regular", 1: "cascaded"}.get(int(header[0]["Ctrl"]), "")
    if trace.position is None and trace.attitude is None:
        raise TraceError(f"{path} has no TRK or EUL records: nothing to plot")
    return trace


_FAULT_SLOTS = {"speed": 0, "thrust": 4}
"""FLT Kind → the first of its slots in the nine active-fault slots (motor m adds m − 1)."""


def _read_estimate(index: LogIndex, trace: Trace) -> None:
    """FTC's estimate, its detections (Det's rising edges) and the truth from FLT."""
    t, ftc = record_columns(index, "FTC", ("E1", "E2", "E3", "E4", "Det", "Mot", "Loss"))
    if not t.size:
        return
    trace.effectiveness = Series(t, ftc[:, 0:4])
    active = np.zeros((t.size, 9))
    for record in index.messages("FLT"):
        state = int(record["State"])
        if state not in (1, 2):
            continue
        kind, motor = str(record["Kind"]), int(record["Motor"])
        slot = 8 if kind == "supply" else _FAULT_SLOTS.get(kind, -1) + motor - 1
        if not 0 <= slot < 9:
            continue
        active[t >= int(record["TimeUS"]) / 1e6, slot] = float(record["Mag"]) if state == 1 else 0
    trace.effectiveness_truth = Series(t, effectiveness_from_faults(active))
    trace.events += _detections(t, ftc[:, 4], ftc[:, 5], ftc[:, 6])


# --- tlogs --------------------------------------------------------------------------------------


def read_tlog(path: Path) -> Trace:
    """The trace of a ``.tlog``: the vehicle's telemetry (the first non-GCS system that sent
    a HEARTBEAT; the ground station's own packets are ignored)."""
    from pymavlink import mavutil

    try:
        connection = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    except OSError as error:
        raise TraceError(f"cannot read {path}: {error}") from None
    vehicle: int | None = None
    now_s: float | None = None
    """Vehicle time of the newest time-stamped message; None before the first."""
    unstamped: list[str] = []
    """Modes seen before any time stamp: placed at the first one."""
    position: list[tuple[float, list[float]]] = []
    attitude: list[tuple[float, list[float]]] = []
    servo: list[tuple[float, list[float]]] = []
    smc: list[tuple[float, list[float]]] = []
    faults: list[tuple[float, list[float]]] = []
    estimate: list[tuple[float, list[float]]] = []
    events: list[Event] = []
    mode: int | None = None
    gcs_type = mavutil.mavlink.MAV_TYPE_GCS
    try:
        while (message := connection.recv_msg()) is not None:
            kind = message.get_type()
            if kind == "BAD_DATA":
                continue
            if vehicle is None:
                if kind == "HEARTBEAT" and int(message.type) != gcs_type:
                    vehicle = message.get_srcSystem()
                else:
                    continue
            if message.get_srcSystem() != vehicle:
                continue
            if hasattr(message, "time_boot_ms"):
                now_s = message.time_boot_ms / 1e3
                events += [Event(now_s, "mode", name) for name in unstamped]
                unstamped.clear()
            if now_s is None:
                if kind == "HEARTBEAT" and int(message.custom_mode) != mode:
                    mode = int(message.custom_mode)
                    unstamped.append(MODE_NAMES.get(mode, f"MODE{mode}"))
                continue
            if kind == "LOCAL_POSITION_NED":
                position.append((now_s, [message.x, -message.y, -message.z]))
            elif kind == "ATTITUDE":
                attitude.append((now_s, [message.roll, -message.pitch, -message.yaw]))
            elif kind == "SERVO_OUTPUT_RAW":
                pwm = [
                    message.servo1_raw,
                    message.servo2_raw,
                    message.servo3_raw,
                    message.servo4_raw,
                ]
                servo.append((now_s, [(p - 1000) / 1000 * MOTOR_SPEED_MAX for p in pwm]))
            elif kind == "DEBUG_FLOAT_ARRAY":
                name = str(message.name).split("\0", 1)[0]
                at = message.time_usec / 1e6
                if name == "SMC":
                    smc.append((at, [float(v) for v in message.data[:20]]))
                elif name == "FAULTS":
                    faults.append((at, [float(v) for v in message.data[:9]]))
                elif name == "FTC":  # η1..η4, detected, motor, time, speed loss (core.ftc)
                    estimate.append((at, [float(v) for v in message.data[:8]]))
            elif kind == "HEARTBEAT" and int(message.custom_mode) != mode:
                mode = int(message.custom_mode)
                events.append(Event(now_s, "mode", MODE_NAMES.get(mode, f"MODE{mode}")))
    finally:
        connection.close()
    if vehicle is None:
        raise TraceError(f"{path} holds no vehicle HEARTBEAT: not a tlog of a vehicle session")
    trace = Trace(f"tlog {path.name}")
    trace.position = _series((t for t, _ in position), (v for _, v in position))
    if attitude:
        values = np.asarray([v for _, v in attitude])
        values[:, 2] = _wrap(values[:, 2])
        trace.attitude = Series(np.asarray([t for t, _ in attitude]), values)
    trace.motor_commanded = _series((t for t, _ in servo), (v for _, v in servo))
    if smc:
        times = np.asarray([t for t, _ in smc])
        data = np.asarray([v for _, v in smc])
        trace.surfaces = Series(times, data[:, 0:4])
        trace.controls = Series(times, data[:, 8:12] + data[:, 12:16] + data[:, 16:20])
    if faults:
        events += _fault_onsets(
            np.asarray([t for t, _ in faults]), np.asarray([v for _, v in faults])
        )
    if estimate:
        times = np.asarray([t for t, _ in estimate])
        data = np.asarray([v for _, v in estimate])
        trace.effectiveness = Series(times, data[:, 0:4])
        if faults:  # the newest FAULTS array at or before each estimate
            fault_times = np.asarray([t for t, _ in faults])
            fault_rows = np.asarray([v for _, v in faults])
            at = np.searchsorted(fault_times, times, side="right") - 1
            active = np.where((at >= 0)[:, None], fault_rows[np.maximum(at, 0)], 0.0)
            trace.effectiveness_truth = Series(times, effectiveness_from_faults(active))
        events += _detections(times, data[:, 4], data[:, 5], data[:, 7])
    trace.events = sorted(events, key=lambda event: event.time_s)
    if trace.position is None and trace.attitude is None:
        raise TraceError(f"{path} has no LOCAL_POSITION_NED or ATTITUDE: nothing to plot")
    return trace
