"""Reading, writing and validating MAVProxy / ArduPilot ``.parm`` parameter files.

Format, as MAVProxy's ``param save`` writes it and Mission Planner's ``NAME,VALUE`` variant:
one ``NAME VALUE`` per line, separated by spaces, tabs or one comma; ``#`` starts a comment
(whole line or after the value); blank lines are ignored. Names follow the parameter-name rule
(at most 16 characters, ``^[A-Z][A-Z0-9_]*$``); values are finite decimal numbers. Anything
else on a line is an error, because a validator that guesses hides mistakes. QGroundControl's
five-column ``.params`` format is a different format and is not read here.

Files are written atomically: a temporary file in the same directory is written, flushed and
fsynced, renamed over the target with ``os.replace``, and the directory is fsynced, so that a
crash leaves either the old file or the new one, never a torn one. A writer killed before the
rename leaves its temporary file behind; its name, ``.<NAME>.<pid>.<random>.tmp``, says whose
it was, so that the next start removes those of writers that no longer run
(:func:`remove_orphaned_temporaries`) and never one that another running process is writing.

Must not import: anything of the project outside ``firmware_sim.core``; no third-party package
but numpy.
"""

import contextlib
import math
import os
import re
import stat
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from firmware_sim.parameters.errors import ParameterFileError, ParameterRangeError
from firmware_sim.parameters.spec import Registry, name_problem

_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
"""Strict decimal: ``float()`` alone would also take ``nan``, ``inf`` and ``1_000``."""
_SEPARATOR = re.compile(r"\s*,\s*|\s+")
NAME_COLUMN = 16
"""Names are padded to this width when written, so the values line up."""
TEMPORARY_SUFFIX = ".tmp"
"""Ends the name of the temporary file of an atomic write."""


class ParmEntry(NamedTuple):
    """One parameter line of a ``.parm`` file: 1-based line number, name and value."""

    line: int
    name: str
    value: float


@dataclass(frozen=True)
class ParmProblem:
    """A line of a ``.parm`` file that is not acceptable, and why."""

    path: Path
    line: int
    reason: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.reason}"

    def error(self) -> ParameterFileError:
        """This problem as the exception :func:`read_parm` raises."""
        return ParameterFileError(self.path, self.line, self.reason)


def _parse_line(text: str) -> tuple[str, float] | str | None:
    """(name, value) of one line, None for a blank or comment line, or the reason it is bad."""
    content = text.split("#", 1)[0].strip()
    if not content:
        return None
    fields = _SEPARATOR.split(content)
    if len(fields) != 2:
        return f"expected NAME VALUE, found {len(fields)} field(s) in {content!r}"
    name, value_text = fields
    problem = name_problem(name)
    if problem is not None:
        return problem
    if _NUMBER.fullmatch(value_text) is None:
        return f"value {value_text!r} of {name} is not a decimal number"
    value = float(value_text)
    if not math.isfinite(value):
        # Only a literal too large for a double gets here (e.g. 1e999).
        return f"value {value_text!r} of {name} is not a finite number"
    return name, value


def parse_parm(text: str, path: Path | str) -> tuple[list[ParmEntry], list[ParmProblem]]:
    """Every good line of ``text`` and every bad one; ``path`` only names the source."""
    source = Path(path)
    entries: list[ParmEntry] = []
    problems: list[ParmProblem] = []
    for number, line in enumerate(text.splitlines(), start=1):
        parsed = _parse_line(line)
        if parsed is None:
            continue
        if isinstance(parsed, str):
            problems.append(ParmProblem(source, number, parsed))
        else:
            entries.append(ParmEntry(number, parsed[0], parsed[1]))
    return entries, problems


def _read_text(path: Path) -> str:
    # utf-8-sig: tools on Windows may start the file with a byte-order mark.
    return path.read_text(encoding="utf-8-sig")


def scan_parm(path: Path | str) -> tuple[list[ParmEntry], list[ParmProblem]]:
    """Like :func:`read_parm`, but returns the bad lines instead of raising on the first.

    OSError and UnicodeDecodeError propagate: a file that cannot be read has no lines.
    """
    source = Path(path)
    return parse_parm(_read_text(source), source)


def read_parm(path: Path | str) -> list[ParmEntry]:
    """Every ``(line, name, value)`` of a ``.parm`` file, in file order.

    Raises ParameterFileError naming the file, line and reason at the first malformed line;
    OSError if the file cannot be read. Names are not checked against a registry here (see
    :func:`validate_parm`).
    """
    entries, problems = scan_parm(path)
    if problems:
        raise problems[0].error()
    return entries


def value_text(value: float | int) -> str:
    """``value`` as written to a file: ints as ints, floats by ``repr`` (exact round trip)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"parameter value {value!r} is not an int or float")
    if isinstance(value, int):
        return str(value)
    if not math.isfinite(value):
        raise ValueError(f"parameter value {value!r} is not finite")
    return repr(value)


def format_parm(values: Mapping[str, float | int], header: str) -> str:
    """The text of a ``.parm`` file: ``header`` as ``#`` comment lines, then one line a value.

    Values are written in the mapping's order, names padded so the values line up.
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    for name, value in values.items():
        problem = name_problem(name)
        if problem is not None:
            raise ValueError(problem)
        lines.append(f"{name:<{NAME_COLUMN}} {value_text(value)}")
    return "\n".join(lines) + "\n"


def _fsync_directory(directory: Path) -> None:
    # The rename is durable only once the directory entry is on disk.
    if os.name != "posix":
        return
    descriptor = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def atomic_write_text(path: Path | str, text: str, mode: int | None = None) -> None:
    """Replace ``path`` by a file holding ``text`` so that a crash leaves old or new, intact.

    The temporary file lives in the target's directory (``os.replace`` is atomic only within
    one file system) and is removed if anything fails before the rename. The new file gets
    ``mode``, or when None the mode of the file it replaces (0644 for a new one). The
    temporary is created 0600 and only then given the mode, so a secret written with
    ``mode=0o600`` is never readable by anyone else, not even for a moment.
    """
    target = Path(path)
    directory = target.parent
    descriptor, temporary = tempfile.mkstemp(
        prefix=f".{target.name}.{os.getpid()}.", suffix=TEMPORARY_SUFFIX, dir=directory
    )
    try:
        with os.fdopen(descriptor, "w", encoding="utf-8", newline="\n") as stream:
            if mode is None:
                # mkstemp creates 0600; keep the mode of the file replaced.
                try:
                    mode = stat.S_IMODE(target.stat().st_mode)
                except FileNotFoundError:
                    mode = 0o644
            os.fchmod(stream.fileno(), mode)
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise
    _fsync_directory(directory)


def _running(pid: int) -> bool:
    """Whether process ``pid`` exists (possibly another user's)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_orphaned_temporaries(path: Path | str) -> list[Path]:
    """Remove the temporary files that writers of ``path`` killed mid-write left beside it
    (``.<NAME>.<pid>.<random>.tmp`` whose process no longer runs); returns them. The target
    itself is never touched: the rename had not happened, so it holds the old contents."""
    target = Path(path)
    removed = []
    prefix = f".{target.name}."
    with contextlib.suppress(FileNotFoundError):
        for candidate in target.parent.iterdir():
            name = candidate.name
            if not (name.startswith(prefix) and name.endswith(TEMPORARY_SUFFIX)):
                continue
            pid_text = name[len(prefix) :].split(".", 1)[0]
            if not pid_text.isdigit() or _running(int(pid_text)):
                continue
            with contextlib.suppress(FileNotFoundError):
                candidate.unlink()
                removed.append(candidate)
    return removed


def write_parm(path: Path | str, values: Mapping[str, float | int], header: str) -> None:
    """Write ``values`` as a ``.parm`` file atomically (see :func:`format_parm` for the text)."""
    atomic_write_text(path, format_parm(values, header))


def validate_parm(path: Path | str, registry: Registry) -> list[str]:
    """Every problem of a ``.parm`` file against ``registry``; an empty list means it is good.

    Reported, each as ``file:line: reason``: malformed lines, names the registry does not
    declare, values the parameter would reject (non-integral, out of range), and a name set
    twice (the later line wins when loaded). OSError if the file cannot be read.
    """
    entries, problems = scan_parm(path)
    source = Path(path)
    found = [(problem.line, str(problem)) for problem in problems]
    first_line: dict[str, int] = {}
    for entry in entries:
        spec = registry.get(entry.name)
        if spec is None:
            found.append((entry.line, f"{source}:{entry.line}: unknown parameter {entry.name}"))
            continue
        try:
            spec.coerce(entry.value)
        except ParameterRangeError as error:
            found.append((entry.line, f"{source}:{entry.line}: {error}"))
        if entry.name in first_line:
            found.append(
                (
                    entry.line,
                    f"{source}:{entry.line}: {entry.name} already set on line "
                    f"{first_line[entry.name]}; this later line wins",
                )
            )
        else:
            first_line[entry.name] = entry.line
    return [message for _, message in sorted(found, key=lambda item: item[0])]
