"""The runtime parameter store of one vehicle: current values, checked sets, persistence.

- **Values** are held in the spec's type: ``int`` for INT8/INT32, and for REAL32 the float32
  rounding of the value as a Python float (``float(np.float32(v))``), exactly what PARAM_VALUE
  carries, so a ground station reads back what the store holds.
- **Sets** are checked by the spec (:meth:`ParamSpec.coerce`). A rejected set raises
  UnknownParameterError or ParameterRangeError (message: name, value, limit, kept value) and
  changes nothing. An accepted set that equals the stored value reports UNCHANGED and writes
  nothing.
- **Tick boundaries**: ``version`` grows by one on every accepted change; the flight loop polls
  it between ticks and takes a :meth:`snapshot` (immutable, carrying the version it shows), so
  a gain set never lands halfway through a tick.
- **Persistence**: with a ``persist_path``, every accepted change rewrites that ``.parm`` file
  atomically (temp file, fsync, ``os.replace``, directory fsync) with the values that differ
  from their defaults, and a change is applied only once it is in the file: if the write
  fails the change is refused with ParameterPersistError and the old value stays in force,
  because an accepted value must survive a restart (never a value in force that is not saved).
- **Two-phase sets** (:meth:`request` and :meth:`apply_durable`). The write takes 1-9 ms, more
  than a 400 Hz tick, so the flight loop does not make it on its own thread in realtime:
  :meth:`request` checks and coerces at once on the caller's thread (a range error raises
  there and then) and queues the change; a background writer (:meth:`start_writer`) writes
  the newest complete candidate (the values in force plus every pending change, in order),
  so a burst of sets costs one or two writes; and the loop thread's next
  :meth:`apply_durable` applies every change that has become durable, in order (values,
  ``version``, listeners, then the request's ``on_done``), or refuses every change a failed
  write covered (``on_done`` gets the error, the old values stay). Without a running writer
  (no ``persist_path``, lockstep, startup, tests) :meth:`request` writes and applies on the
  caller's thread before it returns, exactly as :meth:`set` always did: that is what keeps a
  lockstep run deterministic (a change lands at the tick after the message that made it,
  whatever the disk's speed). :meth:`close` flushes the queue and stops the writer.
- **Loading** at construction first removes the temporary files of writes that a kill
  interrupted (``parm.remove_orphaned_temporaries``; the file itself holds the last complete
  write), then reads ``persist_path`` if it exists. A line that is malformed,
  names an unknown parameter or holds a value the parameter rejects is **skipped** with a
  message in :attr:`ParameterStore.load_warnings` (and the log), and that parameter keeps its
  default: a vehicle should boot with defaults rather than not at all. An unreadable file is
  reported the same way and the store boots on defaults. The file is left as it is until the
  next accepted change rewrites it.
- **Listeners** (:meth:`subscribe`) are called with ``(name, value)`` after each change is
  applied, on the thread that applies it (the one calling :meth:`request`, :meth:`set` or
  :meth:`apply_durable`: never the writer thread), outside the store's lock (so they may read
  the store).
  A listener that raises is logged and does not undo the change or stop other listeners.

The store is safe to use from several threads; with the writer running, :meth:`apply_durable`
and :meth:`set` belong to one thread (the flight loop's).

Must not import: anything of the project outside ``firmware_sim.core``; no third-party package
but numpy.
"""

import logging
import threading
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from firmware_sim.core.errors import ConfigError, storage_reason
from firmware_sim.parameters.errors import ParameterPersistError, ParameterRangeError
from firmware_sim.parameters.parm import remove_orphaned_temporaries, scan_parm, write_parm
from firmware_sim.parameters.spec import ParamSpec, Registry, float32_decimal

_LOG = logging.getLogger(__name__)

Value = float | int
Listener = Callable[[str, Value], None]

PERSIST_HEADER = (
    "Parameters of this vehicle that differ from their defaults.\n"
    "Written by the firmware on every accepted change; edit only while it is stopped."
)


class SetStatus(Enum):
    """Outcome of an accepted set."""

    CHANGED = "changed"
    """The value differed and is now stored (and persisted)."""
    UNCHANGED = "unchanged"
    """The value equals the stored one after coercion; nothing was written."""


@dataclass(frozen=True)
class SetResult:
    """What an accepted :meth:`ParameterStore.set` did; a rejected set raises instead."""

    name: str
    value: Value
    """The value now stored, coerced to the parameter's type (what PARAM_VALUE echoes)."""
    previous: Value
    status: SetStatus
    reboot_required: bool
    """The parameter is read at boot: the new value takes effect after a restart."""

    @property
    def changed(self) -> bool:
        """True when the stored value changed."""
        return self.status is SetStatus.CHANGED


@dataclass(frozen=True)
class Completion:
    """What became of a :meth:`ParameterStore.request`: applied, or refused with ``error``."""

    results: tuple[SetResult, ...]
    """One per change, in order: the value in force now (the kept one if refused)."""
    error: ParameterPersistError | None = None
    """Why the changes were refused (the file could not be written); None if applied."""

    @property
    def changed(self) -> bool:
        """True when the request changed a value in force."""
        return self.error is None and any(result.changed for result in self.results)


Done = Callable[[Completion], None]


class PendingRequest:
    """One accepted request waiting for its write (numbered in submission order)."""

    __slots__ = ("changes", "completion", "done", "error", "on_done", "seq")

    def __init__(
        self, seq: int, changes: tuple[tuple[str, Value], ...], on_done: Done | None
    ) -> None:
        self.seq = seq
        self.changes = changes
        self.on_done = on_done
        self.error: ParameterPersistError | None = None
        """Set by the writer when a failed write covered this request."""
        self.completion: Completion | None = None
        self.done = threading.Event()


class ParameterSnapshot(Mapping[str, Value]):
    """An immutable copy of every value at one ``version``, in declaration order."""

    __slots__ = ("_values", "_version")

    def __init__(self, values: Mapping[str, Value], version: int) -> None:
        self._values = dict(values)
        self._version = version

    @property
    def version(self) -> int:
        """The store's version when the snapshot was taken."""
        return self._version

    def __getitem__(self, name: str) -> Value:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        return f"ParameterSnapshot(version={self._version}, {len(self._values)} values)"


class ParameterStore:
    """Current parameter values of one vehicle, checked, versioned and persisted.

    See the module docstring for the rules; ``persist_path`` None keeps values in memory only.
    """

    def __init__(self, registry: Registry, persist_path: Path | None = None) -> None:
        self._registry = registry
        self._defaults: dict[str, Value] = registry.defaults()
        self._values: dict[str, Value] = dict(self._defaults)
        self._version = 0
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._write_lock = threading.Lock()
        """Held across one whole write, so two writers (thread and caller) never interleave."""
        self._listeners: list[Listener] = []
        self._pending: deque[PendingRequest] = deque()
        self._submitted = 0
        """Number of the newest request."""
        self._written = 0
        """Newest request a finished write (successful or not) covered."""
        self._durable = 0
        """Newest request a successful write covered."""
        self._writes = 0
        self._writer: threading.Thread | None = None
        self._stopping = False
        self._persist_path = None if persist_path is None else Path(persist_path)
        warnings: list[str] = []
        if self._persist_path is not None:
            if not self._persist_path.parent.is_dir():
                raise ConfigError(
                    f"parameter file directory {self._persist_path.parent} does not exist"
                )
            for orphan in remove_orphaned_temporaries(self._persist_path):
                _LOG.info("removed %s, left by a write that was killed", orphan)
            warnings = self._load(self._persist_path)
        self._load_warnings = tuple(warnings)
        self._projected: dict[str, Value] = dict(self._values)
        """The candidate: values in force plus every pending change, in order."""
        self._durable_values: dict[str, Value] = dict(self._values)
        """What the last successful write put in the file (or what was loaded)."""
        for warning in self._load_warnings:
            _LOG.warning("%s", warning)

    def _load(self, path: Path) -> list[str]:
        """Apply the good lines of ``path``; return a message for each line skipped."""
        if not path.exists():
            return []
        try:
            entries, problems = scan_parm(path)
        except (OSError, UnicodeDecodeError) as error:
            return [f"{path}: cannot read parameter file, booting on defaults: {error}"]
        found = [(problem.line, f"{problem}; skipped") for problem in problems]
        seen: dict[str, int] = {}
        for entry in entries:
            where = f"{path}:{entry.line}"
            spec = self._registry.get(entry.name)
            if spec is None:
                found.append((entry.line, f"{where}: unknown parameter {entry.name}; skipped"))
                continue
            try:
                value = spec.coerce(entry.value)
            except ParameterRangeError as error:
                found.append((entry.line, f"{where}: {error}; skipped"))
                continue
            if entry.name in seen:
                found.append(
                    (
                        entry.line,
                        f"{where}: {entry.name} already set on line {seen[entry.name]}; "
                        "this later line wins",
                    )
                )
            seen[entry.name] = entry.line
            self._values[entry.name] = value
        return [message for _, message in sorted(found, key=lambda item: item[0])]

    @property
    def registry(self) -> Registry:
        """The declarations this store holds values for."""
        return self._registry

    @property
    def persist_path(self) -> Path | None:
        """The ``.parm`` file accepted values are written to, or None."""
        return self._persist_path

    @property
    def load_warnings(self) -> tuple[str, ...]:
        """One message per line of the parameter file skipped at construction."""
        return self._load_warnings

    @property
    def count(self) -> int:
        """Number of parameters (MAVLink's ``param_count``)."""
        return len(self._registry)

    @property
    def version(self) -> int:
        """Grows by one on every accepted change (a set that changed a value, or a reset)."""
        with self._lock:
            return self._version

    def spec(self, name: str) -> ParamSpec:
        """The declaration of ``name``; UnknownParameterError if there is none."""
        return self._registry.spec(name)

    def spec_at(self, index: int) -> ParamSpec:
        """The declaration at 0-based ``index``; UnknownParameterError if there is none."""
        return self._registry.at(index)

    def index_of(self, name: str) -> int:
        """The 0-based index (``param_index``) of ``name``; UnknownParameterError if none."""
        return self._registry.index_of(name)

    def get(self, name: str) -> Value:
        """The current value of ``name`` (int or float32-rounded float)."""
        self._registry.index_of(name)  # raises UnknownParameterError for a bad name
        with self._lock:
            return self._values[name]

    def snapshot(self) -> ParameterSnapshot:
        """Every current value and the version they belong to, as one consistent copy."""
        with self._lock:
            return ParameterSnapshot(self._values, self._version)

    def non_defaults(self) -> dict[str, Value]:
        """The values that differ from their defaults, in declaration order."""
        with self._lock:
            return self._non_defaults(self._values)

    def _non_defaults(self, values: Mapping[str, Value]) -> dict[str, Value]:
        return {name: value for name, value in values.items() if value != self._defaults[name]}

    def set(self, name: str, value: object) -> SetResult:
        """Check, store and persist ``value`` for ``name``; returns once it is applied.

        Raises UnknownParameterError for an undeclared name, ParameterRangeError for a value
        the spec rejects (not a number, NaN, inf, out of range, non-integral for an integer
        type) and ParameterPersistError if the file cannot be written; in each case the stored
        value is unchanged. With the writer running this waits for the write and applies every
        durable change on the calling thread (startup and tests; the flight loop uses
        :meth:`request`).
        """
        completion = self._wait(self.request({name: value}))
        if completion.error is not None:
            raise completion.error
        return completion.results[0]

    def reset_to_defaults(self) -> tuple[str, ...]:
        """Put every parameter back to its default; returns the names that changed.

        Counts as one change for ``version`` and rewrites the file once (with no values).
        ParameterPersistError (nothing changed) if the file cannot be written.
        """
        completion = self._wait(self.request(self._defaults))
        if completion.error is not None:
            raise completion.error
        return tuple(result.name for result in completion.results if result.changed)

    def request(
        self, changes: Mapping[str, object], on_done: Done | None = None
    ) -> "PendingRequest | Completion":
        """Check ``changes`` now, apply them together once they are in the file.

        A name or value the spec rejects raises UnknownParameterError or ParameterRangeError
        at once and nothing is queued. Otherwise ``on_done(Completion)`` is called once, on
        the thread that applies the changes: at once when they change nothing (no write) or
        when no writer runs (the write happens here, as :meth:`set` always did), else from the
        loop thread's :meth:`apply_durable` after the writer's write (applied) or its failure
        (refused, ``Completion.error``, old values kept). The changes count as one for
        ``version``. Returns the Completion when it is known at once, else the pending request.
        """
        coerced = self._check(changes)
        request: PendingRequest | None = None
        with self._lock:
            if not self._pending and all(self._values[n] == v for n, v in coerced):
                immediate = Completion(self._results(coerced, changed=False))
            else:
                self._submitted += 1
                request = PendingRequest(self._submitted, coerced, on_done)
                self._pending.append(request)
                self._projected.update(coerced)
                if self._writer is not None:
                    self._wake.notify_all()
                    return request
        if request is None:
            self._finish(on_done, immediate)
            return immediate
        # No writer thread: write and apply here, before returning (lockstep, startup, tests).
        self._write_step()
        self.apply_durable()
        return request

    def request_set(self, name: str, value: object, on_done: Done | None = None) -> None:
        """:meth:`request` of one value (the PARAM_SET handler's call)."""
        self.request({name: value}, on_done)

    def request_reset(self, on_done: Done | None = None) -> None:
        """:meth:`request` of every default (MAV_CMD_PREFLIGHT_STORAGE)."""
        self.request(self._defaults, on_done)

    @property
    def pending(self) -> int:
        """Requests accepted but neither applied nor refused yet."""
        return len(self._pending)

    @property
    def writes(self) -> int:
        """File writes made so far (one may cover several requests)."""
        with self._lock:
            return self._writes

    @property
    def writer_running(self) -> bool:
        """Whether writes happen on the background writer thread (:meth:`start_writer`)."""
        with self._lock:
            return self._writer is not None

    def apply_durable(self) -> int:
        """Apply, in order, every pending request whose write has finished: written ones take
        effect (values, ``version``, listeners, ``on_done``), those a failed write covered are
        refused (``on_done`` with the error). Call it from the flight loop's thread at a tick
        boundary or service pass; returns the number of requests finished."""
        if not self._pending:  # the loop's fast path: no lock when nothing is queued
            return 0
        finished: list[tuple[PendingRequest, Completion, list[tuple[str, Value]]]] = []
        with self._lock:
            listeners = tuple(self._listeners)
            while self._pending:
                request = self._pending[0]
                if request.error is not None:
                    completion = Completion(self._results(request.changes, False), request.error)
                    finished.append((request, completion, []))
                elif request.seq <= self._durable:
                    results = self._results(request.changes, changed=True)
                    updated = dict(self._values)
                    updated.update(request.changes)
                    changes = [(r.name, r.value) for r in results if r.changed]
                    if changes:
                        self._values = updated
                        self._version += 1
                    finished.append((request, Completion(results), changes))
                else:
                    break
                self._pending.popleft()
        for request, completion, changes in finished:
            self._notify(listeners, changes)
            self._finish(request.on_done, completion)
            request.completion = completion
            request.done.set()
        return len(finished)

    def start_writer(self) -> None:
        """Write the file on a background thread from now on (realtime); a no-op without a
        ``persist_path`` or when it already runs. :meth:`close` stops it."""
        if self._persist_path is None:
            return
        with self._lock:
            if self._writer is not None:
                return
            self._stopping = False
            self._writer = threading.Thread(
                target=self._write_loop, name="param-writer", daemon=True
            )
            self._writer.start()
        _LOG.info("parameter file writes run on thread param-writer")

    def flush(self) -> None:
        """Wait until every request made so far has been written (or its write failed)."""
        with self._wake:
            while self._written < self._submitted and self._writer is not None:
                self._wake.wait()
        if self._written < self._submitted:
            self._write_step()

    def wait_written(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the writer to finish every requested write; True once
        it has (so :meth:`apply_durable` has pending requests to finish, if any)."""
        with self._wake:
            if self._written < self._submitted and self._writer is not None and timeout_s > 0:
                self._wake.wait_for(lambda: self._written >= self._submitted, timeout_s)
            return self._written >= self._submitted

    def close(self) -> None:
        """Flush pending writes, stop the writer thread, and apply what they made durable (on
        the calling thread: the firmware's shutdown, on the loop's thread). Later requests are
        written synchronously again."""
        with self._wake:
            writer = self._writer
            self._stopping = True
            self._wake.notify_all()
        if writer is not None:
            writer.join()
        with self._lock:
            self._writer = None
            self._stopping = False
        self._write_step()  # anything queued while the writer was stopping
        self.apply_durable()

    # -- internals ------------------------------------------------------------------------

    def _check(self, changes: Mapping[str, object]) -> tuple[tuple[str, Value], ...]:
        """Every change coerced; UnknownParameterError or ParameterRangeError (naming the
        value in force as kept) for the first bad one."""
        coerced: list[tuple[str, Value]] = []
        for name, value in changes.items():
            spec = self._registry.spec(name)
            try:
                coerced.append((name, spec.coerce(value)))
            except ParameterRangeError as error:
                kept = self.get(name)
                raise ParameterRangeError(name, value, error.reason, kept=kept) from None
        return tuple(coerced)

    def _results(
        self, changes: tuple[tuple[str, Value], ...], changed: bool
    ) -> tuple[SetResult, ...]:
        """SetResults of ``changes`` against the values in force (caller holds the lock):
        applied if ``changed``, else kept."""
        results = []
        for name, value in changes:
            previous = self._values[name]
            spec = self._registry.spec(name)
            if changed and value != previous:
                results.append(SetResult(name, value, previous, SetStatus.CHANGED,
                                         spec.reboot_required))  # fmt: skip
            else:
                results.append(SetResult(name, previous, previous, SetStatus.UNCHANGED,
                                         spec.reboot_required))  # fmt: skip
        return tuple(results)

    def _wait(self, outcome: "PendingRequest | Completion") -> "Completion":
        """The Completion of ``outcome``, waiting for the write and applying it here if need be."""
        if isinstance(outcome, Completion):
            return outcome
        while outcome.completion is None:
            if outcome in self._pending:
                self.flush()
                self.apply_durable()
            if outcome.completion is None:
                # Another thread is applying it (its on_done runs there): wait for that.
                outcome.done.wait()
        return outcome.completion

    def _write_loop(self) -> None:
        """The writer thread: write while requests are unwritten; end once stopping and idle."""
        while True:
            with self._wake:
                while self._written == self._submitted and not self._stopping:
                    self._wake.wait()
                if self._written == self._submitted:
                    return
            self._write_step()

    def _write_step(self) -> None:
        """Write the newest candidate (values in force plus every pending change) if some
        request is not yet written, and record the outcome for :meth:`apply_durable`."""
        with self._write_lock:
            with self._lock:
                if self._written == self._submitted:
                    return
                seq = self._submitted
                candidate = dict(self._projected)
            error: ParameterPersistError | None = None
            try:
                self._persist(candidate)
            except ParameterPersistError as failure:
                error = failure
            except Exception as failure:  # the writer must never die with requests waiting
                _LOG.exception("writing the parameter file")
                error = ParameterPersistError(
                    f"cannot write parameter file {self._persist_path}: {failure}; "
                    "the change was not applied"
                )
            # Logged before the outcome is recorded, so the line precedes any echo it allows.
            _LOG.info(
                "parameter file %s on thread %s (requests up to #%d)",
                "written" if error is None else "NOT written",
                threading.current_thread().name,
                seq,
            )
            with self._wake:
                self._writes += 1
                if error is None:
                    self._durable_values = candidate
                    self._durable = seq
                else:
                    # Every change this write covered is refused; later ones are written
                    # next on top of what the file really holds.
                    for request in self._pending:
                        if self._durable < request.seq <= seq and request.error is None:
                            request.error = error
                    self._projected = dict(self._durable_values)
                    for request in self._pending:
                        if request.seq > seq:
                            self._projected.update(request.changes)
                self._written = seq
                self._wake.notify_all()

    def _finish(self, on_done: Done | None, completion: "Completion") -> None:
        if on_done is None:
            return
        try:
            on_done(completion)
        except Exception:
            _LOG.exception("parameter request callback %r failed", on_done)

    def subscribe(self, callback: Listener) -> Callable[[], None]:
        """Call ``callback(name, value)`` after every change; returns a function to unsubscribe."""
        with self._lock:
            self._listeners.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._listeners:
                    self._listeners.remove(callback)

        return unsubscribe

    def _persist(self, values: Mapping[str, Value]) -> None:
        """Write the non-default ``values`` to the file; ParameterPersistError on failure."""
        if self._persist_path is None:
            return
        # Shortest decimals: 16.56 rather than 16.559999465942383, the same float32 on reload.
        text_values = {
            name: value if isinstance(value, int) else float32_decimal(value)
            for name, value in self._non_defaults(values).items()
        }
        try:
            write_parm(self._persist_path, text_values, PERSIST_HEADER)
        except OSError as error:
            raise ParameterPersistError(
                f"cannot write parameter file {self._persist_path}: {storage_reason(error)}; "
                "the change was not applied"
            ) from error

    @staticmethod
    def _notify(listeners: tuple[Listener, ...], changes: list[tuple[str, Value]]) -> None:
        for name, value in changes:
            for listener in listeners:
                try:
                    listener(name, value)
                except Exception:
                    # The change is applied and persisted; a subscriber's bug must not make
                    # it look rejected to the caller, nor starve the other subscribers.
                    _LOG.exception("parameter listener %r failed on %s", listener, name)
