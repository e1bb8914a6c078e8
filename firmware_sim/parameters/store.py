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
  from their defaults. The write happens on the caller's thread before the change is applied;
  if it fails the set is refused with ParameterPersistError, because an accepted value must
  survive a restart.
- **Loading** at construction reads ``persist_path`` if it exists. A line that is malformed,
  names an unknown parameter or holds a value the parameter rejects is **skipped** with a
  message in :attr:`ParameterStore.load_warnings` (and the log), and that parameter keeps its
  default: a vehicle should boot with defaults rather than not at all. An unreadable file is
  reported the same way and the store boots on defaults. The file is left as it is until the
  next accepted change rewrites it.
- **Listeners** (:meth:`subscribe`) are called with ``(name, value)`` after each change is
  applied, on the thread that made it, outside the store's lock (so they may read the store).
  A listener that raises is logged and does not undo the change or stop other listeners.

The store is safe to use from several threads (MAVLink service, flight loop).

Must not import: anything of the project outside ``firmware_sim.core``; no third-party package
but numpy.
"""

import logging
import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from firmware_sim.core.errors import ConfigError
from firmware_sim.parameters.errors import ParameterPersistError, ParameterRangeError
from firmware_sim.parameters.parm import scan_parm, write_parm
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
        self._listeners: list[Listener] = []
        self._persist_path = None if persist_path is None else Path(persist_path)
        warnings: list[str] = []
        if self._persist_path is not None:
            if not self._persist_path.parent.is_dir():
                raise ConfigError(
                    f"parameter file directory {self._persist_path.parent} does not exist"
                )
            warnings = self._load(self._persist_path)
        self._load_warnings = tuple(warnings)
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
        """Check, store and persist ``value`` for ``name``.

        Raises UnknownParameterError for an undeclared name, ParameterRangeError for a value
        the spec rejects (not a number, NaN, inf, out of range, non-integral for an integer
        type) and ParameterPersistError if the file cannot be written; in each case the stored
        value is unchanged.
        """
        spec = self._registry.spec(name)
        with self._lock:
            previous = self._values[name]
            try:
                coerced = spec.coerce(value)
            except ParameterRangeError as error:
                raise ParameterRangeError(name, value, error.reason, kept=previous) from None
            if coerced == previous:
                return SetResult(
                    name, previous, previous, SetStatus.UNCHANGED, spec.reboot_required
                )
            updated = dict(self._values)
            updated[name] = coerced
            self._persist(updated)
            self._values = updated
            self._version += 1
            listeners = tuple(self._listeners)
        self._notify(listeners, [(name, coerced)])
        return SetResult(name, coerced, previous, SetStatus.CHANGED, spec.reboot_required)

    def reset_to_defaults(self) -> tuple[str, ...]:
        """Put every parameter back to its default; returns the names that changed.

        Counts as one change for ``version`` and rewrites the file once (with no values).
        """
        with self._lock:
            changed = tuple(self._non_defaults(self._values))
            if not changed:
                return ()
            updated = dict(self._defaults)
            self._persist(updated)
            self._values = updated
            self._version += 1
            listeners = tuple(self._listeners)
        self._notify(listeners, [(name, self._defaults[name]) for name in changed])
        return changed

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
                f"cannot write parameter file {self._persist_path}: {error}; "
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
