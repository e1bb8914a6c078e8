"""Parameters, the client's ``vehicle.params``: read, set, list, and ``.parm`` files.

What it is for: :class:`ParamsPlugin` speaks the MAVLink parameter protocol: PARAM_REQUEST_READ
for one value, PARAM_REQUEST_LIST (with re-requests of the missing indices) for all of them,
PARAM_SET answered by the PARAM_VALUE echo (or PARAM_ERROR and the vehicle's STATUSTEXT
reason when it refuses), and MAV_CMD_PREFLIGHT_STORAGE to reset every value to its default.
Parameter values travel as float32: a set is judged against the requested value rounded to
float32, and values are printed as the shortest decimal of that float32 (17.1833, not
17.183300018310547). ``.parm`` files are read and written with
``firmware_sim.parameters.parm`` (the vehicle's own format), imported only when a file is.

Errors: ParameterRejectedError (the vehicle kept another value), ParameterNotFoundError (no
such name), GcsUsageError (a name or value that cannot be sent), GcsTimeoutError.

Must not import: ``firmware_sim`` beyond ``parameters.parm``; another concern module of this
package.
"""

from __future__ import annotations

import fnmatch
import math
import struct
import time
from collections.abc import Callable
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.client.link import REASON_WAIT_S, RESEND_S, Link, Message, enum_name, message_text
from gcs_tools.errors import GcsError, GcsTimeoutError, GcsUsageError, with_reason

PARAM_QUIET_S = 0.5
"""A parameter download silent this long re-requests the missing indices."""
PARAM_ID_LENGTH = 16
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
_DOES_NOT_EXIST = mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST


class ParameterRejectedError(GcsError, ValueError):
    """The vehicle did not take a parameter value; ``kept`` is the value still in force.

    ``reason`` is the vehicle's STATUSTEXT (naming the limit), ``error`` the MAV_PARAM_ERROR
    name when a PARAM_ERROR arrived ("" otherwise).
    """

    def __init__(
        self,
        name: str,
        requested: float,
        kept: float | None,
        reason: str,
        error: str = "",
    ) -> None:
        message = f"set {name} = {requested:g} refused by the vehicle"
        if error:
            message += f" ({error})"
        message = with_reason(message, reason)
        if kept is not None and f"kept {kept:g}" not in reason:
            message += f"; value in force {kept:g}"
        super().__init__(message)
        self.name = name
        self.requested = requested
        self.kept = kept
        self.reason = reason
        self.error = error


class ParameterNotFoundError(GcsError, LookupError):
    """The vehicle has no parameter of that name (or at that index)."""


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


def plain_value(value: float) -> int | float:
    """A parameter value as a person (and a JSON document) should read it: an integer as an
    int, any other value as its :func:`shortest_float32`."""
    if math.isfinite(value) and value.is_integer() and abs(value) < 1e15:
        return int(value)
    return shortest_float32(value)


def format_value(value: float) -> str:
    """A parameter value as text: ``2``, ``16.56``, ``nan``."""
    return repr(plain_value(value))


def check_name(name: str) -> str:
    """``name`` as a MAVLink param_id (upper case); GcsUsageError if it is empty or longer than
    16 characters."""
    text = name.strip().upper()
    if not text or len(text) > PARAM_ID_LENGTH:
        raise GcsUsageError(
            f"parameter name {name!r} must be 1 to {PARAM_ID_LENGTH} characters (MAVLink param_id)"
        )
    return text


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
        return f"{self.name}: {format_value(self.old)} -> {format_value(self.new)}"


class ParamsPlugin:
    """The vehicle's parameters (``vehicle.params``)."""

    def __init__(self, link: Link) -> None:
        self._link = link
        self._types: dict[str, int] = {}
        self.count: int | None = None
        """``param_count`` of the newest PARAM_VALUE (None before the first)."""

    def all(self, pattern: str | None = None, timeout_s: float | None = None) -> dict[str, float]:
        """Every parameter of the vehicle by name, in index order; only the names matching
        the shell glob ``pattern`` (case-insensitive) if given. GcsTimeoutError lists the
        indices still missing after ``timeout_s`` seconds.

        PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for every index still missing
        whenever the download goes quiet for PARAM_QUIET_S, until all ``param_count`` came.
        """
        link = self._link
        timeout = link.timeout(timeout_s)
        deadline = time.monotonic() + timeout
        by_index: dict[int, tuple[str, float]] = {}
        count: int | None = None
        request_list = mavlink2.MAVLink_param_request_list_message(
            link.target_system, link.target_component
        )
        with link.subscribe({"PARAM_VALUE"}) as subscription:
            link.send(request_list)
            quiet_at = time.monotonic() + PARAM_QUIET_S
            while count is None or len(by_index) < count:
                message = link.next_message(subscription, min(deadline, quiet_at))
                now = time.monotonic()
                if message is not None:
                    name = message_text(message.param_id)
                    self._types[name] = int(message.param_type)
                    count = int(message.param_count)
                    self.count = count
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
                    raise GcsTimeoutError(f"every parameter from {link.url}", timeout, detail)
                if count is None:
                    link.send(request_list)
                else:
                    for index in range(count):
                        if index not in by_index:
                            link.send(
                                mavlink2.MAVLink_param_request_read_message(
                                    link.target_system, link.target_component, b"", index
                                )
                            )
                quiet_at = now + PARAM_QUIET_S
        values = {name: value for _, (name, value) in sorted(by_index.items())}
        if pattern is None:
            return values
        wanted = pattern.upper()
        return {name: v for name, v in values.items() if fnmatch.fnmatchcase(name.upper(), wanted)}

    def get(self, name: str, timeout_s: float | None = None) -> float:
        """The vehicle's value of parameter ``name`` (PARAM_REQUEST_READ by name).
        ParameterNotFoundError if the vehicle answers PARAM_ERROR (no such name),
        GcsUsageError for a name longer than 16 characters, GcsTimeoutError."""
        link = self._link
        key = check_name(name)
        timeout = link.timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = link.text_mark()
        request = mavlink2.MAVLink_param_request_read_message(
            link.target_system, link.target_component, key.encode("ascii"), -1
        )
        with link.subscribe({"PARAM_VALUE", "PARAM_ERROR"}, self._about(key)) as subscription:
            message = link.request(subscription, request, deadline, timeout, f"{key} value")
            if message.get_type() == "PARAM_ERROR":
                reason = link.reason(mark)
                error = enum_name("MAV_PARAM_ERROR", int(message.error), strip=False)
                raise ParameterNotFoundError(
                    f"{link.url} has no parameter {key} ({error})"
                    + (f": {reason}" if reason else "")
                )
            self._types[key] = int(message.param_type)
            self.count = int(message.param_count)
            return float(message.param_value)

    def set(self, name: str, value: float, timeout_s: float | None = None) -> float:
        """Set parameter ``name`` to ``value``; return the value the vehicle echoed.
        ParameterRejectedError (with the vehicle's reason and the value in force),
        ParameterNotFoundError, GcsUsageError for a value that is no float32, GcsTimeoutError.

        Waits for the PARAM_VALUE of that name. If PARAM_ERROR arrives, or the echoed value
        is not ``value`` rounded to float32, the set was refused. The emulator answers a
        refused set with STATUSTEXT and PARAM_ERROR alone (no PARAM_VALUE, for MAVSDK's sake;
        see ``firmware_sim.mavlink.params``), so after a PARAM_ERROR the value in force is
        read (PARAM_REQUEST_READ); a vehicle that echoes the old value without PARAM_ERROR
        gets a moment for a PARAM_ERROR that may follow.
        """
        link = self._link
        key = check_name(name)
        wanted = float(value)
        float32(wanted)  # fits a PARAM_SET at all
        timeout = link.timeout(timeout_s)
        deadline = time.monotonic() + timeout
        if key not in self._types:
            self.get(key, timeout)  # its type, and whether it exists
        mark = link.text_mark()
        request = mavlink2.MAVLink_param_set_message(
            link.target_system,
            link.target_component,
            key.encode("ascii"),
            wanted,
            self._types[key],
        )
        with link.subscribe({"PARAM_VALUE", "PARAM_ERROR"}, self._about(key)) as subscription:
            answer = link.request(
                subscription, request, deadline, timeout, f"the PARAM_VALUE echo of {key}"
            )
            error: Message | None = answer if answer.get_type() == "PARAM_ERROR" else None
            echoed = None if error is not None else float(answer.param_value)
            if echoed is not None and same_float32(echoed, wanted):
                return echoed
            if error is None:
                # The old value echoed: a vehicle that says why does so in a PARAM_ERROR
                # that follows the value (ArduPilot's PERMISSION_DENIED does).
                late = link.next_message(subscription, time.monotonic() + REASON_WAIT_S)
                if late is not None and late.get_type() == "PARAM_ERROR":
                    error = late
        reason = link.reason(mark)
        if error is not None and int(error.error) == _DOES_NOT_EXIST:
            raise ParameterNotFoundError(f"{link.url} has no parameter {key}: {reason}")
        if echoed is None:
            with suppress(GcsTimeoutError):  # the refusal is the news; its value a detail
                echoed = self.get(key, max(deadline - time.monotonic(), RESEND_S))
        code = "" if error is None else enum_name("MAV_PARAM_ERROR", int(error.error), False)
        raise ParameterRejectedError(key, wanted, echoed, reason, code)

    def diff(self, path: Path | str, timeout_s: float | None = None) -> list[Change]:
        """The parameters the ``.parm`` file ``path`` sets to other values than the vehicle
        has (beyond float32 rounding), in file order; the later line wins for a name set
        twice. ParameterFileError for a malformed file, ParameterNotFoundError naming every
        line whose name the vehicle does not have, OSError for a file that cannot be read."""
        # Imported here: a session that does not touch .parm files need not load it (``parm``
        # alone, without the parameter declarations, whose flight-core imports pull numba).
        from firmware_sim.parameters import parm

        entries = parm.read_parm(path)
        current = self.all(timeout_s=timeout_s)
        wanted: dict[str, parm.ParmEntry] = {}
        for entry in entries:
            wanted.pop(entry.name, None)  # keep file order of the line that wins
            wanted[entry.name] = entry
        unknown = [entry for entry in wanted.values() if entry.name not in current]
        if unknown:
            lines = ", ".join(f"{path}:{entry.line} {entry.name}" for entry in unknown)
            raise ParameterNotFoundError(f"{self._link.url} has no parameter(s): {lines}")
        return [
            Change(entry.name, current[entry.name], entry.value, entry.line)
            for entry in wanted.values()
            if not same_float32(current[entry.name], entry.value)
        ]

    def load(
        self, path: Path | str, dry_run: bool = False, timeout_s: float | None = None
    ) -> list[Change]:
        """Set the parameters of the ``.parm`` file ``path`` that differ from the vehicle's
        (only those) and return that diff; ``dry_run`` only computes it. Errors as
        :meth:`diff`, checked before anything is set; a value the vehicle refuses raises
        ParameterRejectedError naming the file line and how many changes were applied."""
        changes = self.diff(path, timeout_s)
        if dry_run:
            return changes
        for applied, change in enumerate(changes):
            try:
                self.set(change.name, change.new, timeout_s)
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

    def save(self, path: Path | str, timeout_s: float | None = None) -> dict[str, float]:
        """Write every parameter of the vehicle to the ``.parm`` file ``path`` (atomically,
        with ``firmware_sim.parameters.parm.write_parm``) and return what was written;
        OSError for a file that cannot be written, GcsTimeoutError."""
        from firmware_sim.parameters import parm  # here for the reason in diff

        values = self.all(timeout_s=timeout_s)
        written: dict[str, float | int] = {}
        for name, value in values.items():
            if self._types.get(name) in INTEGER_PARAM_TYPES and value.is_integer():
                written[name] = int(value)
            else:
                written[name] = shortest_float32(value)
        header = (
            f"Parameters of system {self._link.target_system} at {self._link.url}, saved by "
            f"gcs_tools.\n{len(written)} parameters."
        )
        parm.write_parm(path, written, header)
        return values

    def reset(self, timeout_s: float | None = None) -> None:
        """Every parameter back to its default (MAV_CMD_PREFLIGHT_STORAGE param1 2), answered
        once the vehicle has written its parameter file; CommandRefusedError, GcsTimeoutError."""
        self._link.command(
            mavlink2.MAV_CMD_PREFLIGHT_STORAGE,
            (2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            "parameter reset",
            timeout_s,
        )

    def _about(self, key: str) -> Callable[[Message], bool]:
        """Match PARAM_VALUE of ``key``, and PARAM_ERROR of ``key`` addressed to us."""

        def match(message: Message) -> bool:
            if message_text(message.param_id) != key:
                return False
            if message.get_type() == "PARAM_ERROR":
                return int(message.target_system) in (0, self._link.source_system)
            return True

        return match
