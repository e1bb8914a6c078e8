"""The onboard logger: DataFlash ``.BIN`` logs in a directory, written without slowing the loop.

**Files.** As ArduPilot names them: ``<dir>/00000001.BIN`` and up, the last number in
``LASTLOG.TXT`` (written atomically, as the parameter file is; a start removes the temporary
files of firmwares killed while writing it). Numbers are never reused (an erase keeps
counting), so a download that names a number can never get another log. A kill right after a
log was created leaves it empty, or cut inside its first record. A *boot log* starts when the
firmware starts and ends at the first arming; each *flight log* runs from arming to disarming
(a vehicle armed from its first tick, a scripted flight, has only that one log). Between a
disarming and the next arming nothing is logged. Armed, every tick is logged; in the boot log,
disarmed, one tick every ``DISARMED_PERIOD_US`` (events always). Every log starts with the
format description, the ``HDR`` record (code version, parameter hash, lockstep seed, rates,
controller), ``VER`` and a first MSG that name the vehicle a Copter to log viewers, every
parameter (PARM), the mode, the arming state and the fault schedule in force, so each file
stands alone. Past LOG_MAX_MB the oldest logs are removed (never the one being written).

**Never blocking the loop.** The loop thread encodes: one compiled call packs the whole tick
(``ATT EUL TRK MOT CTL SMC×4 TICK FTC``, see ``wire.dataflash``) into a preallocated byte buffer,
events are packed with ``struct`` into the same buffer, so their order is the order they
happened. The buffer goes to a writer thread as one ``bytes`` object when it fills, or at least
every ``HANDOFF_S`` of wall time. The hand-off never waits: past LOG_FILE_BUFSIZE of data
queued, a chunk is dropped and counted (and told in STATUSTEXT and the log once the writer
catches up). The writer does all file I/O (numbering, opening, writing, pruning) and calls
``fsync`` at least every ``SYNC_S``; a kill therefore loses at most the last
``HANDOFF_S + SYNC_S`` (< 1 s: a killed process loses what was not handed off yet, a power
loss also what was not synced), and a record cut at the end is reported by the reader as a
torn tail, not misread. A SIGKILL lands between two whole chunk writes, so its log ends on a
record boundary (no torn tail in the 65 logs of the kill -9 matrix,
``tests/e2e/test_kill_matrix.py``); a torn tail is what a power loss or a full disk leaves.

**A full disk** (or any other write error) stops logging, never the loop: the log being
written keeps what reached the disk (the record the disk cut short reads as a torn tail),
one STATUSTEXT says so (``Logging stopped: disk full (ENOSPC) (log N); ...``), and the ticks
are still packed and handed off at their rate, then counted as lost by the writer
(:attr:`OnboardLogger.lost_bytes`, which the ground station sees as NAMED_VALUE_INT
``LOG_LOSTKB``; SYS_STATUS reports the logging subsystem unhealthy meanwhile). Once space
returns (``RESUME_FREE_BYTES`` free) logging resumes in a new log with a preamble of its own,
told in STATUSTEXT and in the new log's first MSG. Where log files start and end then depends
on the wall clock, also in lockstep; the flight itself does not.

Must not import: ``firmware_sim.plant``.
"""

import contextlib
import logging
import os
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from firmware_sim.core._jit import kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.control import O_ATTITUDE_TARGET, O_CONTROLS, O_DIAGNOSTICS, O_MOTOR
from firmware_sim.core.errors import DISK_FULL_ERRNOS, storage_reason
from firmware_sim.core.faults import ACTIVE_SIZE, FaultSpec
from firmware_sim.core.ftc import (
    FO_ACTIVE_MODE,
    FO_DETECTED,
    FO_EFFECTIVENESS,
    FO_MOTOR,
    FO_SPEED_LOSS,
    FTC_OUTPUT_SIZE,
)
from firmware_sim.core.guidance import P_VX, P_VY, P_VZ, P_X, P_Y, P_Z
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.sim import RECORD_LAYOUT, RECORD_SIZE, fill_record_one
from firmware_sim.core.smc import (
    CHANNEL_COUNT,
    D_EQUIVALENT,
    D_INTEGRAL,
    D_SURFACE,
    D_SURFACE_OUTER,
    D_SWITCHING,
    MEMORY_INNER_INTEGRAL,
    MEMORY_INTEGRAL,
    MEMORY_SIZE,
)
from firmware_sim.core.state import (
    S_PITCH,
    S_PITCH_RATE,
    S_ROLL,
    S_ROLL_RATE,
    S_VX,
    S_VY,
    S_VZ,
    S_X,
    S_Y,
    S_YAW,
    S_YAW_RATE,
    S_Z,
)
from firmware_sim.mavlink import frames
from firmware_sim.parameters.parm import atomic_write_text, remove_orphaned_temporaries
from firmware_sim.wire import dataflash
from firmware_sim.wire.dataflash import SCHEMA, TICK_MESSAGES

log = logging.getLogger("firmware")

LOG_SUFFIX = ".BIN"
LASTLOG = "LASTLOG.TXT"
HANDOFF_S = 0.2
"""Wall seconds at most between two hand-offs of the loop's buffer to the writer."""
SYNC_S = 0.5
"""Wall seconds at most between two fsyncs of the log being written."""
PRUNE_S = 5.0
"""Wall seconds between two size checks of the log directory while a log is written."""
RETRY_S = 1.0
"""Wall seconds between two looks, while logging is stopped, whether it may start again."""
RESUME_FREE_BYTES = 4_000_000
"""Free space that lets logging stopped by a full disk start again: about 20 s of a flight
log at 400 Hz, so that a disk with a few bytes back does not stop it again at once (and the
parameter and mission files, a few kB, still find room while logging waits)."""
DISARMED_PERIOD_US = 100_000
"""While disarmed (the boot log), one tick in 100 ms of vehicle time is logged: 10 Hz instead
of 400 Hz, so that a vehicle waiting on the ground does not fill the disk (170 kB a second)."""
POSITION_PERIOD_US = 100_000
"""POS (latitude, longitude) records: 10 Hz of vehicle time, for map views."""
BUFFER_BYTES = 64 * 1024
"""The loop's encode buffer; handed off when less than one tick and a large event fit."""

# -- where each per-tick column comes from -------------------------------------------------

_ROW = {name: start for name, (start, _width) in RECORD_LAYOUT.items()}
TI_MEMORY = RECORD_SIZE
"""Tick inputs: the record row (``core.sim.RECORD_LAYOUT``), the controller memory, timing."""
TI_DURATION = TI_MEMORY + MEMORY_SIZE
TI_JITTER = TI_DURATION + 1
TI_OVERRUNS = TI_DURATION + 2
TI_STALE = TI_DURATION + 3
TI_MOTORS = TI_DURATION + 4
TIMING_SIZE = 5
"""duration µs, start error µs, overruns, stale (0/1), motors (0 stopped, 1 idle, 2 flying)."""

_DEG = 180.0 / np.pi
_STATE = _ROW["state"]
_SETPOINT = _ROW["setpoint"]
_CONTROL = _ROW["control"]
_PLANT = _ROW["plant"]
_TARGET = _CONTROL + O_ATTITUDE_TARGET
_DIAG = _CONTROL + O_DIAGNOSTICS


def _sources(name: str, channel: int) -> list[tuple[int, float, bool]]:
    """(tick-input index, factor, wrap to [0, 360)) of each float column of one tick message."""
    s, p = _STATE, _SETPOINT
    if name == "ATT":  # ArduPilot's NED/FRD degrees: roll φ, pitch −θ, yaw −ψ
        return [
            (_TARGET + 0, _DEG, False), (s + S_ROLL, _DEG, False),
            (_TARGET + 1, -_DEG, False), (s + S_PITCH, -_DEG, False),
            (_TARGET + 2, -_DEG, True), (s + S_YAW, -_DEG, True),
        ]  # fmt: skip
    if name == "EUL":
        columns = [s + S_ROLL, s + S_PITCH, s + S_YAW, _TARGET, _TARGET + 1, _TARGET + 2,
                   s + S_ROLL_RATE, s + S_PITCH_RATE, s + S_YAW_RATE]  # fmt: skip
    elif name == "TRK":
        columns = [s + S_X, s + S_Y, s + S_Z, p + P_X, p + P_Y, p + P_Z,
                   s + S_VX, s + S_VY, s + S_VZ, p + P_VX, p + P_VY, p + P_VZ]  # fmt: skip
    elif name == "MOT":  # plant output: delivered speeds (4), delivered controls (4), ground
        columns = [_CONTROL + O_MOTOR + i for i in range(MOTOR_COUNT)]
        columns += [_PLANT + i for i in range(MOTOR_COUNT)] + [_PLANT + 8]
    elif name == "CTL":
        columns = [_CONTROL + O_CONTROLS + i for i in range(CHANNEL_COUNT)]
        columns += [_PLANT + MOTOR_COUNT + i for i in range(CHANNEL_COUNT)]
    elif name == "SMC":
        columns = [
            _DIAG + slot + channel
            for slot in (D_SURFACE, D_SURFACE_OUTER, D_EQUIVALENT, D_SWITCHING, D_INTEGRAL)
        ]
        columns += [TI_MEMORY + MEMORY_INTEGRAL + channel,
                    TI_MEMORY + MEMORY_INNER_INTEGRAL + channel]  # fmt: skip
    elif name == "TICK":
        columns = [TI_DURATION, TI_JITTER, TI_OVERRUNS, TI_STALE, TI_MOTORS]
    elif name == "FTC":
        columns = [TI_FTC + FO_EFFECTIVENESS + i for i in range(MOTOR_COUNT)]
        columns += [TI_FTC + slot for slot in (FO_DETECTED, FO_MOTOR, FO_SPEED_LOSS,
                                               FO_ACTIVE_MODE)]  # fmt: skip
    else:
        raise KeyError(name)
    return [(column, 1.0, False) for column in columns]


TI_FAULTS_SEEN = TI_DURATION + TIMING_SIZE
"""Tick inputs: the active-fault record of the previous tick (to see onsets and ends)."""
TI_FTC = TI_FAULTS_SEEN + ACTIVE_SIZE
"""Tick inputs: the fault estimator's output of the tick (``core.ftc.FO_*`` slots)."""
TICK_INPUT_SIZE = TI_FTC + FTC_OUTPUT_SIZE

T_FLOAT_OFFSET = 0
T_SOURCE = 1
T_WRAP = 2
T_TIME_OFFSET = 3
"""Rows of the tick layout table: per float value its byte offset, its tick-input index,
whether it wraps to [0, 360); per record (the first columns) the offset of its TimeUS."""


@dataclass(frozen=True)
class TickLayout:
    """The bytes of one tick: a template (headers, SMC channel numbers) and where each value
    goes, for :func:`pack_tick_one`."""

    template: npt.NDArray[np.uint8]
    table: npt.NDArray[np.int64]
    """(4, values): rows ``T_*``; the TimeUS row holds one offset per record, then -1."""
    factors: FloatArray
    records: int

    @property
    def values(self) -> int:
        """Float values per tick."""
        return int(self.table.shape[1])


def tick_layout() -> TickLayout:
    """Built from ``wire.dataflash.SCHEMA`` and :func:`_sources`: one place for each."""
    template = bytearray()
    time_offsets: list[int] = []
    float_offsets: list[int] = []
    table: list[tuple[int, float, bool]] = []
    channel = 0
    for name in TICK_MESSAGES:
        spec = SCHEMA[name]
        values: list[int | float] = [0] + [0.0] * (len(spec.columns) - 1)
        if name == "SMC":
            values[1] = channel
        start = len(template)
        template += spec.encode(*values)
        time_offsets.append(start + spec.offset_of("TimeUS"))
        floats = [c for c, char in zip(spec.columns, spec.format, strict=True) if char == "f"]
        sources = _sources(name, channel)
        assert len(floats) == len(sources), f"{name}: {len(floats)} floats, {len(sources)} sources"
        float_offsets += [start + spec.offset_of(c) for c in floats]
        table += sources
        channel += name == "SMC"
    rows = np.full((4, len(table)), -1, dtype=np.int64)
    rows[T_FLOAT_OFFSET] = float_offsets
    rows[T_SOURCE] = [source for source, _, _ in table]
    rows[T_WRAP] = [wrap for _, _, wrap in table]
    rows[T_TIME_OFFSET, : len(time_offsets)] = time_offsets
    return TickLayout(
        np.frombuffer(bytes(template), dtype=np.uint8).copy(),
        rows,
        np.array([factor for _, factor, _ in table]),
        len(time_offsets),
    )


WH_BUFFER = 0
WH_TEMPLATE = 1
WH_TEMPLATE_SIZE = 2
WH_TABLE = 3
WH_VALUES = 4
WH_FACTORS = 5
WH_INPUTS = 6
WH_SCRATCH = 7
WORK_HEADER_BYTES = 64
"""The workspace starts with int64 slots ``WH_*``: the output buffer's size (the buffer
follows the header), and the byte offsets of the template, its size, the table, the number of
values, the factors, the tick inputs and the float32 scratch. Offsets are read at run time,
not compiled in, because the layout comes from ``wire.dataflash`` (another file than the
kernel's, which numba's cache would not watch)."""


class TickWorkspace:
    """Everything :func:`pack_tick_one` needs in one uint8 array (one argument to dispatch
    instead of six), with numpy views of its parts."""

    def __init__(self, layout: TickLayout, buffer_bytes: int) -> None:
        n = layout.values
        sections = [
            ("buffer", buffer_bytes),
            ("template", layout.template.size),
            ("table", 8 * layout.table.size),
            ("factors", 8 * n),
            ("inputs", 8 * TICK_INPUT_SIZE),
            ("scratch", 4 * (n + 2)),
        ]
        offsets: dict[str, int] = {}
        at = WORK_HEADER_BYTES
        for name, size in sections:
            offsets[name] = at
            at += (size + 7) // 8 * 8  # 8-byte aligned, for the int64 and float64 views
        self.work = np.zeros(at, dtype=np.uint8)
        header = self.work[:WORK_HEADER_BYTES].view(np.int64)
        header[WH_BUFFER] = buffer_bytes
        header[WH_TEMPLATE] = offsets["template"]
        header[WH_TEMPLATE_SIZE] = layout.template.size
        header[WH_TABLE] = offsets["table"]
        header[WH_VALUES] = n
        header[WH_FACTORS] = offsets["factors"]
        header[WH_INPUTS] = offsets["inputs"]
        header[WH_SCRATCH] = offsets["scratch"]
        self.buffer = self.work[WORK_HEADER_BYTES : WORK_HEADER_BYTES + buffer_bytes]
        self._place(offsets["template"], layout.template)
        self._place(offsets["table"], layout.table.ravel().view(np.uint8))
        self._place(offsets["factors"], layout.factors.view(np.uint8))
        start = offsets["inputs"]
        self.inputs = self.work[start : start + 8 * TICK_INPUT_SIZE].view(np.float64)
        self.tick_bytes = int(layout.template.size)

    def _place(self, at: int, data: npt.NDArray[np.uint8]) -> None:
        self.work[at : at + data.size] = data


@kernel
def pack_tick_one(
    work: npt.NDArray[np.uint8],
    start: int,
    time_us: int,
    state: FloatArray,
    setpoint: FloatArray,
    control: FloatArray,
    plant: FloatArray,
    faults: FloatArray,
    memory: FloatArray,
    ftc: FloatArray,
    duration_us: float,
    jitter_us: float,
    overruns: float,
    stale: float,
    motors: float,
) -> tuple[int, bool]:
    """Write one tick's records into the workspace's buffer from ``start``: returns where they
    end (-1 if they do not fit: hand the buffer off and call again) and whether the active
    faults differ from the previous tick's.

    The tick inputs (TICK_INPUT_SIZE,) receive the record row, the memory, the timing and
    the fault estimator's output (``ftc``, FTC_OUTPUT_SIZE);
    values go out as little-endian float32 through the scratch, whose last two slots carry the
    time. Few arguments on purpose: each costs ~0.1 µs of dispatch.
    """
    header = work[:WORK_HEADER_BYTES].view(np.int64)
    size = header[WH_TEMPLATE_SIZE]
    if start + size > header[WH_BUFFER]:
        return -1, False
    count = header[WH_VALUES]
    at = header[WH_TABLE]
    table = work[at : at + 32 * count].view(np.int64)
    at = header[WH_FACTORS]
    factors = work[at : at + 8 * count].view(np.float64)
    at = header[WH_INPUTS]
    inputs = work[at : at + 8 * TICK_INPUT_SIZE].view(np.float64)
    at = header[WH_SCRATCH]
    scratch = work[at : at + 4 * (count + 2)].view(np.float32)
    at = header[WH_TEMPLATE]
    out = work[WORK_HEADER_BYTES + start : WORK_HEADER_BYTES + start + size]
    for i in range(size):  # a slice assignment would need numba's runtime (core._jit)
        out[i] = work[at + i]
    fill_record_one(inputs[:RECORD_SIZE], time_us * 1e-6, state, setpoint, control, plant, faults)
    for i in range(MEMORY_SIZE):
        inputs[TI_MEMORY + i] = memory[i]
    for i in range(FTC_OUTPUT_SIZE):
        inputs[TI_FTC + i] = ftc[i]
    inputs[TI_DURATION] = duration_us
    inputs[TI_JITTER] = jitter_us
    inputs[TI_OVERRUNS] = overruns
    inputs[TI_STALE] = stale
    inputs[TI_MOTORS] = motors
    changed = False
    for i in range(ACTIVE_SIZE):
        if inputs[TI_FAULTS_SEEN + i] != faults[i]:
            changed = True
    sources = T_SOURCE * count
    wraps = T_WRAP * count
    for i in range(count):
        value = inputs[table[sources + i]] * factors[i]
        if table[wraps + i] != 0:
            value = value % 360.0
        scratch[i] = value
    words = scratch.view(np.uint32)
    words[count] = time_us & 0xFFFFFFFF
    words[count + 1] = time_us >> 32
    raw = scratch.view(np.uint8)
    offsets = T_FLOAT_OFFSET * count
    for i in range(count):
        place = table[offsets + i]
        for b in range(4):
            out[place + b] = raw[4 * i + b]
    times = T_TIME_OFFSET * count
    for r in range(count):
        place = table[times + r]
        if place < 0:
            break
        for b in range(8):
            out[place + b] = raw[4 * count + b]
    return start + size, changed


# -- the log directory ---------------------------------------------------------------------


@dataclass(frozen=True)
class LogFile:
    """One log on disk."""

    number: int
    path: Path
    size: int
    time_utc: int
    """Seconds since 1970 of its last write (what LOG_ENTRY reports)."""


class LogDirectory:
    """The log files of one vehicle: numbering, listing, reading, pruning, erasing.

    Shared by the writer thread (creates, prunes) and the MAVLink endpoint (lists, reads,
    erases); a lock keeps the two apart.
    """

    def __init__(self, directory: Path, max_bytes: int) -> None:
        self.directory = directory
        self.max_bytes = max_bytes
        self.active: int | None = None
        """The number of the log being written, None between logs."""
        self._lock = threading.Lock()
        directory.mkdir(parents=True, exist_ok=True)
        for orphan in remove_orphaned_temporaries(directory / LASTLOG):
            log.info("removed %s, left by a firmware killed while starting a log", orphan)

    def _numbers(self) -> list[int]:
        numbers = []
        for path in self.directory.glob("*" + LOG_SUFFIX):
            if path.stem.isdigit():
                numbers.append(int(path.stem))
        return sorted(numbers)

    def path_of(self, number: int) -> Path:
        """Where log ``number`` lives."""
        return self.directory / f"{number:08d}{LOG_SUFFIX}"

    def logs(self) -> list[LogFile]:
        """Every log, oldest (lowest number) first."""
        with self._lock:
            found = []
            for number in self._numbers():
                path = self.path_of(number)
                try:
                    status = path.stat()
                except FileNotFoundError:
                    continue
                found.append(LogFile(number, path, status.st_size, int(status.st_mtime)))
            return found

    def create(self) -> tuple[int, int]:
        """Number and open file descriptor of a new log (LASTLOG.TXT updated); it becomes the
        active one. Exclusive creation: two firmwares sharing a directory never share a file."""
        with self._lock:
            last = 0
            with contextlib.suppress(FileNotFoundError, ValueError):
                last = int((self.directory / LASTLOG).read_text().strip() or 0)
            number = max([last, *self._numbers()]) + 1
            while True:
                try:
                    handle = os.open(
                        self.path_of(number), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644
                    )
                    break
                except FileExistsError:
                    number += 1
            try:
                atomic_write_text(self.directory / LASTLOG, f"{number}\n")
            except OSError:
                # No log starts (a full disk): the empty file goes too, so that retries do
                # not leave a trail of empty logs; its number was never shown to anyone.
                os.close(handle)
                self.path_of(number).unlink(missing_ok=True)
                raise
            self.active = number
            return number, handle

    def prune(self) -> list[int]:
        """Remove the oldest logs while the total exceeds ``max_bytes``; returns their numbers."""
        removed = []
        logs = self.logs()
        total = sum(entry.size for entry in logs)
        with self._lock:
            for entry in logs:
                if total <= self.max_bytes:
                    break
                if entry.number == self.active:
                    continue
                entry.path.unlink(missing_ok=True)
                total -= entry.size
                removed.append(entry.number)
        return removed

    def erase(self) -> int:
        """Remove every log but the one being written; returns how many went."""
        with self._lock:
            removed = 0
            for number in self._numbers():
                if number != self.active:
                    self.path_of(number).unlink(missing_ok=True)
                    removed += 1
            return removed

    def read(self, number: int, offset: int, count: int) -> bytes | None:
        """Up to ``count`` bytes of log ``number`` from ``offset`` (fewer at its end); None if
        the log does not exist."""
        try:
            with self.path_of(number).open("rb") as stream:
                stream.seek(offset)
                return stream.read(count)
        except FileNotFoundError:
            return None


# -- the writer thread ---------------------------------------------------------------------

_OPEN = "open"
_DATA = "data"
_CLOSE = "close"
_STOP = "stop"


class LogWriter:
    """The thread that owns every log file operation; fed through a queue that never blocks.

    When a write, a creation or an fsync fails (a full disk, an I/O error), logging *stops*:
    the log being written is closed as it is (whatever reached the disk reads, its cut record
    as a torn tail), :attr:`failed` says why, and what arrives next is counted in
    :attr:`unwritten_bytes` instead of written. Every ``RETRY_S`` the thread looks whether
    logging may start again (a full disk: at least ``RESUME_FREE_BYTES`` free again; another
    error: every time) and then sets :attr:`resume_wanted`, on which the logger starts a new
    log (a preamble of its own); once one is created, :meth:`take_resumed` gives its number.
    """

    def __init__(self, directory: LogDirectory, limit_bytes: int) -> None:
        self.directory = directory
        self.limit_bytes = limit_bytes
        self.dropped_chunks = 0
        self.dropped_bytes = 0
        """Data dropped because the queue was full (the disk behind)."""
        self.written_bytes = 0
        self.unwritten_bytes = 0
        """Data that reached the thread while logging was stopped, or that a failed write
        did not write."""
        self.failed: str | None = None
        """Why logging stopped (``disk full (ENOSPC)``, an I/O error), None while it works."""
        self.stopped_log: int | None = None
        """The log that was being written when logging last stopped."""
        self.stops = 0
        """How many times logging stopped."""
        self.resume_wanted = threading.Event()
        """Set while logging is stopped and may start again (see the class docstring)."""
        self._resumed: int | None = None
        self._failed_errno: int | None = None
        self._retry_at = 0.0
        self._queue: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self._queued = 0
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="log-writer", daemon=True)
        self._thread.start()

    @property
    def lost_bytes(self) -> int:
        """Log data that never reached the disk: dropped (queue full) or unwritten (stopped)."""
        return self.dropped_bytes + self.unwritten_bytes

    @property
    def pending_bytes(self) -> int:
        """Data handed to the thread and not yet written or counted lost."""
        return self._queued

    def take_resumed(self) -> int | None:
        """The number of the log that ended a stop, once (None if none since the last call)."""
        with self._lock:
            number, self._resumed = self._resumed, None
            return number

    def open(self, first: bytes) -> None:
        """Start a new log with ``first`` as its beginning (never dropped)."""
        self._put(_OPEN, first, droppable=False)

    def write(self, chunk: bytes) -> bool:
        """Append ``chunk`` to the log being written; False if it was dropped (queue full)."""
        return self._put(_DATA, chunk, droppable=True)

    def close(self) -> None:
        """End the log being written (fsync, close)."""
        self._put(_CLOSE, b"", droppable=False)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Close what is open, write what is queued, end the thread."""
        self._put(_STOP, b"", droppable=False)
        self._thread.join(timeout_s)

    def _put(self, kind: str, payload: bytes, droppable: bool) -> bool:
        with self._lock:
            if droppable and self._queued + len(payload) > self.limit_bytes:
                self.dropped_chunks += 1
                self.dropped_bytes += len(payload)
                return False
            self._queued += len(payload)
        self._queue.put((kind, payload))
        return True

    def _run(self) -> None:
        handle: int | None = None
        number: int | None = None
        synced_at = pruned_at = time.monotonic()
        dirty = False
        while True:
            try:
                kind, payload = self._queue.get(timeout=SYNC_S / 2)
            except queue.Empty:
                kind, payload = "", b""
            unwritten = len(payload) if kind in (_OPEN, _DATA) else 0
            try:
                if kind in (_OPEN, _CLOSE, _STOP) and handle is not None:
                    os.fsync(handle)
                    os.close(handle)
                    handle, dirty = None, False
                    self.directory.active = None
                if kind == _OPEN:
                    number = None  # a creation that fails is no failure of the previous log
                    number, handle = self.directory.create()
                    if self.failed is not None:
                        self._resume(number)
                    self.directory.prune()
                if handle is not None and unwritten:
                    view = memoryview(payload)
                    while view:
                        count = os.write(handle, view)
                        self.written_bytes += count
                        unwritten -= count
                        view = view[count:]
                    dirty = True
                self.unwritten_bytes += unwritten
                now = time.monotonic()
                if dirty and handle is not None and now - synced_at >= SYNC_S:
                    os.fsync(handle)
                    synced_at, dirty = now, False
                if now - pruned_at >= PRUNE_S:
                    self.directory.prune()
                    pruned_at = now
            except OSError as error:
                self.unwritten_bytes += unwritten
                if handle is not None:
                    with contextlib.suppress(OSError):
                        os.close(handle)
                    handle, dirty = None, False
                self.directory.active = None
                self._stop(error, number)
            with self._lock:  # only now: pending_bytes covers a chunk until it is written
                self._queued -= len(payload)
            if self.failed is not None:
                self._look_for_space()
            if kind == _STOP:
                return

    def _stop(self, error: OSError, number: int | None) -> None:
        """Logging stops (or, stopped already, a new start failed): say why, retry later."""
        self.resume_wanted.clear()
        self._failed_errno = error.errno
        self._retry_at = time.monotonic() + RETRY_S
        if self.failed is None:
            self.failed = storage_reason(error)
            self.stopped_log = number
            self.stops += 1
            log.error("onboard log %s: %s; logging stops", number, error)

    def _resume(self, number: int) -> None:
        log.warning("onboard log: logging resumes in log %d after %s", number, self.failed)
        self.failed = None
        self.resume_wanted.clear()
        with self._lock:
            self._resumed = number

    def _look_for_space(self) -> None:
        """While stopped: every RETRY_S, whether a new log may start (resume_wanted)."""
        now = time.monotonic()
        if self.resume_wanted.is_set() or now < self._retry_at:
            return
        self._retry_at = now + RETRY_S
        if self._failed_errno in DISK_FULL_ERRNOS:
            try:
                status = os.statvfs(self.directory.directory)
            except OSError:
                return
            if status.f_bavail * status.f_frsize < RESUME_FREE_BYTES:
                return
        self.resume_wanted.set()


# -- the logger ----------------------------------------------------------------------------


@dataclass(frozen=True)
class LogHeader:
    """What the HDR record says about the run (the parameter hash is computed at each log)."""

    version: str
    lockstep: bool
    loop_rate_hz: int
    sim_rate_hz: int


_MOTOR_CODES = {"stopped": 0.0, "idle": 1.0, "flying": 2.0}
_FAULT_KINDS = ["speed"] * MOTOR_COUNT + ["thrust"] * MOTOR_COUNT + ["supply"]
_FAULT_MOTORS = [*range(1, MOTOR_COUNT + 1), *range(1, MOTOR_COUNT + 1), 0]


def _version_numbers(version: str) -> tuple[int, int, int]:
    """Major, minor, patch of a version such as ``0.1.0`` or ``0.2.dev3`` (0 where not a number;
    modulo 256, VER's fields are bytes)."""
    parts = [*version.split("."), "0", "0", "0"][:3]
    numbers = [int(part) if part.isdigit() else 0 for part in parts]
    return numbers[0] % 256, numbers[1] % 256, numbers[2] % 256


class OnboardLogger:
    """Logs every tick and event of the vehicle; all methods run on the flight-loop thread."""

    def __init__(
        self,
        directory: LogDirectory,
        parameters: Callable[[], Mapping[str, float | int]],
        defaults: Mapping[str, float | int],
        header: LogHeader,
        queue_limit_bytes: int,
        wall_clock: Callable[[], float] = time.monotonic,
        home: tuple[tuple[float, float, float], FloatArray] | None = None,
    ) -> None:
        """``home``: (latitude °, longitude °, altitude m) and its world position (m), for the
        POS records; None writes none."""
        self.directory = directory
        self.parameters = parameters
        self.defaults = dict(defaults)
        self.header = header
        self.writer = LogWriter(directory, queue_limit_bytes)
        self.layout = tick_layout()
        self._wall_clock = wall_clock
        self._home = None if home is None else (frames.Home(*home[0]), np.asarray(home[1]))
        self._next_position_us = 0
        self.workspace = TickWorkspace(self.layout, BUFFER_BYTES)
        self._buffer = self.workspace.buffer
        self._used = 0
        self._handoff_at = wall_clock()
        self._open = False
        self._closing = False
        self._flight = False
        self._ticks = 0
        self._next_disarmed_us = 0
        self._time_us = 0
        self._mode: tuple[int, str] | None = None
        self._armed = False
        self._schedule: list[FaultSpec] | None = None
        self._reported_drops = 0
        self._stop_told = False
        self.messages: list[str] = []
        """Warnings for STATUSTEXT (log data dropped, logging stopped or resumed), taken by
        whoever serves the GCS."""
        self._warm_up()
        self._start_log(flight=False)

    def _warm_up(self) -> None:
        """Compile (or load) the packing kernel now, not inside the first lockstep tick."""
        zeros = np.zeros(31)
        pack_tick_one(self.workspace.work, 0, 0, zeros[:12], zeros[:10], zeros, zeros[:9],
                      zeros[:9], zeros[:8], zeros[:FTC_OUTPUT_SIZE], 0.0, 0.0, 0.0, 0.0,
                      0.0)  # fmt: skip

    # -- per tick ---------------------------------------------------------------------------

    def tick(
        self,
        time_us: int,
        state: FloatArray,
        setpoint: FloatArray,
        control: FloatArray,
        plant_output: FloatArray,
        active_faults: FloatArray,
        memory: FloatArray,
        ftc_output: FloatArray,
        duration_us: float,
        jitter_us: float,
        overruns: int,
        stale: bool,
        motors: str,
    ) -> None:
        """Log one control tick; starts and ends flight logs at arming and disarming.
        ``ftc_output`` is the fault estimator's (``core.ftc.FO_*``), logged as FTC."""
        self._time_us = time_us
        if self._closing:
            self._end_log()
        armed = motors != "stopped"
        if armed != self._armed:
            self._arming(time_us, armed)
        if not self._open or self._closing:
            return
        if not armed:
            if time_us < self._next_disarmed_us:
                return
            self._next_disarmed_us = time_us + DISARMED_PERIOD_US
        # One type per argument (floats), so that one compiled specialization serves.
        work = self.workspace.work
        timing = (float(duration_us), float(jitter_us), float(overruns), 1.0 if stale else 0.0,
                  _MOTOR_CODES[motors])  # fmt: skip
        end, changed = pack_tick_one(work, self._used, time_us, state, setpoint, control,
                                     plant_output, active_faults, memory, ftc_output,
                                     *timing)  # fmt: skip
        if end < 0:  # the buffer is full
            self._handoff()
            end, changed = pack_tick_one(work, 0, time_us, state, setpoint, control,
                                         plant_output, active_faults, memory, ftc_output,
                                         *timing)  # fmt: skip
        self._used = end
        if changed:
            self._fault_onsets(time_us, active_faults)
        if self._home is not None and time_us >= self._next_position_us:
            self._next_position_us = time_us + POSITION_PERIOD_US
            self._position(time_us, state)
        self._ticks += 1
        if self._wall_clock() - self._handoff_at >= HANDOFF_S:
            self._handoff()
            self._watch_writer()

    def _position(self, time_us: int, state: FloatArray) -> None:
        """POS: as GLOBAL_POSITION_INT places the vehicle (NED offset from home)."""
        assert self._home is not None
        home, home_world = self._home
        offset = frames.ned_from_world(state[S_X : S_Z + 1] - home_world)
        lat, lon, alt = frames.global_from_ned(home, offset)
        above_home = float(state[S_Z] - home_world[2])
        self._event("POS", time_us, lat, lon, alt, above_home, above_home)

    def _fault_onsets(self, time_us: int, active: FloatArray) -> None:
        seen = self.workspace.inputs[TI_FAULTS_SEEN : TI_FAULTS_SEEN + ACTIVE_SIZE]
        for slot, (old, new) in enumerate(zip(seen, active, strict=True)):
            if old != new:
                state = dataflash.FAULT_ACTIVE if new > 0 else dataflash.FAULT_ENDED
                magnitude = float(new if new > 0 else old)
                self._event("FLT", time_us, _FAULT_MOTORS[slot], _FAULT_KINDS[slot], magnitude,
                            time_us / 1e6, state)  # fmt: skip
        seen[:] = active

    # -- events -----------------------------------------------------------------------------

    def parameter(self, name: str, value: float) -> None:
        """A parameter changed."""
        self._event("PARM", self._time_us, name, float(value), float(self.defaults.get(name, 0)))

    def mode(self, number: int, name: str) -> None:
        """The flight mode (called every tick; logs changes)."""
        if self._mode != (number, name):
            self._mode = (number, name)
            self._event("MODE", self._time_us, number, number, 0)

    def statustext(self, text: str) -> None:
        """A STATUSTEXT the vehicle sent."""
        self._event("MSG", self._time_us, text)

    def mission_item(self, seq: int, total: int, command: int, params: tuple[float, ...],
                     x: float, y: float, z: float, frame: int) -> None:  # fmt: skip
        """Mission item ``seq`` of ``total`` (home excluded) started."""
        self._event("CMD", self._time_us, total, seq, command, *params, x, y, z, frame)

    def faults_scheduled(self, specs: list[FaultSpec]) -> None:
        """The firmware handed the plant a new fault schedule (empty: all healthy)."""
        self._schedule = list(specs)
        self._log_schedule()

    def _log_schedule(self) -> None:
        if self._schedule is None:
            return  # none was ever set: all motors healthy
        if not self._schedule:
            self._event("FLT", self._time_us, 0, "none", 0.0, self._time_us / 1e6,
                        dataflash.FAULT_SCHEDULED)  # fmt: skip
        for spec in self._schedule:
            motor = 0 if len(spec.motors) == MOTOR_COUNT else spec.motors[0]
            self._event("FLT", self._time_us, motor, spec.kind, spec.magnitude, spec.start_s,
                        dataflash.FAULT_SCHEDULED)  # fmt: skip

    def _event(self, name: str, *values: int | float | str) -> None:
        if not self._open:
            return
        record = SCHEMA[name].encode(*values)
        if self._used + len(record) > BUFFER_BYTES:
            self._handoff()
        end = self._used + len(record)
        self._buffer[self._used : end] = np.frombuffer(record, dtype=np.uint8)
        self._used = end

    # -- log boundaries ---------------------------------------------------------------------

    def armed(self, armed: bool) -> None:
        """The arming state as soon as the commander changed it (its arming listener: before
        the tick that flies it, so that the flight log starts before "Arming motors" is told,
        and each change, so that a disarm and re-arm served in one tick still end a log)."""
        if armed != self._armed:
            self._arming(self._time_us, armed)

    def _arming(self, time_us: int, armed: bool) -> None:
        self._armed = armed
        if armed:
            if self._closing or self._ticks > 0 or not self._open:  # armed from tick 0: one log
                self._end_log()
                self._start_log(flight=True)
            self._event("EV", time_us, dataflash.EVENT_ARMED)
            self._event("ARM", time_us, 1, 0, 0, 0)
        else:
            self._event("EV", time_us, dataflash.EVENT_DISARMED)
            self._event("ARM", time_us, 0, 0, 0, 0)
            # The log ends at the next tick, so that what is told about the disarming (its
            # STATUSTEXT comes after this tick's controller) is still in it.
            self._closing = True

    def _start_log(self, flight: bool) -> None:
        values = self.parameters()
        header = self.header
        self.writer.open(
            dataflash.preamble(self._time_us)
            + SCHEMA["HDR"].encode(
                self._time_us,
                header.version,
                dataflash.parameter_hash(values),
                int(values.get("SIM_SEED", 0)),
                int(header.lockstep),
                header.loop_rate_hz,
                header.sim_rate_hz,
                int(values.get("SMC_TYPE", 0)),
            )
        )
        self._open = True
        self._flight = flight
        self._ticks = 0
        major, minor, patch = _version_numbers(header.version)
        self._event("VER", self._time_us, dataflash.BOARD_SITL, 0, major, minor, patch, 0, 0,
                    f"fcsim {header.version}", 0, dataflash.BUILD_COPTER, 0)  # fmt: skip
        # "ArduCopter" is what log viewers look for in the first MSG to name the vehicle.
        self._event("MSG", self._time_us, f"fcsim {header.version} (ArduCopter-compatible)")
        for name in sorted(values):
            self.parameter(name, float(values[name]))
        if self._mode is not None:
            self._event("MODE", self._time_us, self._mode[0], self._mode[0], 0)
        self._log_schedule()
        self._handoff()

    def _end_log(self) -> None:
        if self._open:
            self._handoff()
            self.writer.close()
        self._open = False
        self._closing = False

    def _handoff(self) -> None:
        self._handoff_at = self._wall_clock()
        if self._used == 0:
            return
        chunk = self._buffer[: self._used].tobytes()
        self._used = 0
        if self.writer.write(chunk) and self.writer.dropped_chunks != self._reported_drops:
            # Told once the writer takes data again, so that the log itself says it has a gap.
            self._reported_drops = self.writer.dropped_chunks
            text = f"Log: {self._reported_drops} chunks dropped so far (disk behind)"
            self.messages.append(text)
            self._event("MSG", self._time_us, text)

    @property
    def healthy(self) -> bool:
        """Whether logging works (False while it is stopped: a full disk, an I/O error)."""
        return self.writer.failed is None

    @property
    def lost_bytes(self) -> int:
        """Log data that never reached the disk since the start (see LogWriter.lost_bytes)."""
        return self.writer.lost_bytes

    def _watch_writer(self) -> None:
        """After a hand-off: tell a stop of logging once, start a new log when the writer says
        it may (its own preamble: a log stands alone), and tell where logging resumed."""
        writer = self.writer
        if writer.failed is not None and not self._stop_told:
            self._stop_told = True
            self.messages.append(
                f"Logging stopped: {writer.failed} (log {writer.stopped_log}); a new log "
                "starts when space returns"
            )
        resumed = writer.take_resumed()
        if resumed is not None:
            self._stop_told = False
            text = (
                f"Logging resumed in log {resumed}; {self.lost_bytes // 1000} kB of log lost so far"
            )
            self.messages.append(text)
            self._event("MSG", self._time_us, text)  # the new log says it follows a gap
        if writer.resume_wanted.is_set() and self._open and not self._closing:
            writer.resume_wanted.clear()
            self._end_log()
            self._start_log(flight=self._flight)

    def stop(self) -> None:
        """End the log being written and wait for the writer (at exit)."""
        self._end_log()
        self.writer.stop()
        if self.writer.dropped_chunks:
            log.warning(
                "onboard log: %d chunks (%d bytes) dropped because the disk was behind",
                self.writer.dropped_chunks,
                self.writer.dropped_bytes,
            )
        if self.writer.unwritten_bytes:
            log.warning(
                "onboard log: %d bytes not written while logging was stopped (%d stops)",
                self.writer.unwritten_bytes,
                self.writer.stops,
            )
