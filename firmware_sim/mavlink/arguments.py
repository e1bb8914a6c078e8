"""The parameters of a command: the kind of each one a handler reads, checked in one place
before any handler runs.

Every command of the dispatch table (``commands.CommandService``) declares a
:class:`Signature`: the kind of each of its seven parameters that it reads.
:func:`parse_arguments` checks what arrived against it, once, and hands the handler
:class:`Arguments`, whose accessors give each declared value already converted
(``integer(n)``, ``real(n)``). A value that does not fit its kind raises
:class:`CommandParameterError`, which the endpoint answers with one COMMAND_ACK
MAV_RESULT_DENIED and a STATUSTEXT naming the command, the parameter and the value; the handler
never runs. So no handler meets a float it cannot convert (``int(inf)`` raises), and none has
to check for itself.

The kinds:

- :class:`Ignored` (every parameter not declared): not read; any value passes, NaN and ±Inf
  included. The MAVLink command protocol lets a sender put 0 or NaN in a reserved parameter
  (``Reserved (default:NaN)``) and NaN in one whose meaning is "no change / use the default"
  (MAVSDK sends NaN as the yaw of NAV_LAND and DO_REPOSITION); a parameter this vehicle does
  not use is therefore never a reason to refuse a command.
- :class:`Integer`: a number the handler uses as an integer (an id, an interval, a mode, a
  magic number). It must be finite and, rounded to the nearest integer, lie in
  ``[low, high]``: the range of the field it ends up in where the spec gives one (a
  MESSAGE_INTERVAL message id is a uint16, a custom mode a uint32), else int32. A fraction
  is rounded rather than refused, because a client that computes ``1e6 / rate_hz`` sends one.
- :class:`Choice`: an integer-valued parameter with a closed set of meanings (arm's param1,
  0 or 1: "values not equal to 0 or 1 are invalid"); it must be one of them exactly.
- :class:`Flag`: a magic number that turns an option on only when the parameter holds it
  exactly (REBOOT_SHUTDOWN_CONDITIONS_FORCE, 20190226, in a reboot's param6); any other value,
  NaN included (a sender may leave the parameter at NaN), leaves it off. It is never refused.
- :class:`Real`: a float the handler uses as a float (an altitude); it must be finite.
- :class:`Coordinate`: a latitude or longitude in degrees, finite and within ``±limit_deg``.
  In COMMAND_INT it is the int32 x or y in degE7.

NaN in a parameter the vehicle reads: none of the commands this vehicle supports gives NaN a
"use the default" meaning in a parameter it reads (where the spec does, in yaw, the vehicle
ignores the parameter altogether), so NaN there is refused like ±Inf, naming the parameter.
A kind that ever needs one gets it here, declared, not in a handler.

COMMAND_INT carries params 5 and 6 as int32 x and y and param 7 as the float z: x and y are
degE7 for a :class:`Coordinate` and plain integers otherwise (the spec's "scaled integers ...
depending on the command"); they cannot be NaN, but they can be out of range.

Must not import: anything of the project but ``firmware_sim.core`` (no pymavlink: this is plain
arithmetic on seven numbers).
"""

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from firmware_sim.core.errors import FcsimError

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
UINT8_MAX = 2**8 - 1
UINT16_MAX = 2**16 - 1
UINT32_MAX = 2**32 - 1
MESSAGE_ID_MAX = 2**24 - 1
"""MAVLink 2 message ids are 24 bits."""
PARAM_COUNT = 7
DEGE7 = 1e7
"""COMMAND_INT x and y of a coordinate: degrees times 1e7."""


class CommandParameterError(FcsimError, ValueError):
    """A command parameter does not fit the kind its command declares: ``number`` (1-7), the
    ``value`` that arrived and why; ``str()`` says all three."""

    def __init__(self, command: str, number: int, name: str, value: float, why: str) -> None:
        super().__init__(f"{command} param{number} ({name}) {_shown(value)}: {why}")
        self.number = number
        self.value = value


class UndeclaredParameterError(FcsimError, LookupError):
    """A handler read a parameter its signature does not declare, or as another kind: a bug in
    the dispatch table, answered MAV_RESULT_FAILED by the endpoint's catch-all."""


def _shown(value: float) -> str:
    """A parameter value as a person reads it: 70000, -1, 0.5, inf, nan (ASCII: reasons go
    out in STATUSTEXT)."""
    if math.isfinite(value) and value.is_integer() and abs(value) < 1e16:
        return str(int(value))
    return f"{value:.9g}"


@dataclass(frozen=True)
class Ignored:
    """Not read by the handler: any value, NaN and ±Inf included (see the module docstring)."""


@dataclass(frozen=True)
class Integer:
    """An integer in ``[low, high]`` after rounding to the nearest (see the module docstring)."""

    name: str
    low: int = INT32_MIN
    high: int = INT32_MAX

    def convert(self, value: float) -> int | str:
        """The integer, or why ``value`` is not one of this kind."""
        if not math.isfinite(value):
            return "not a finite number"
        rounded = round(value)
        if not self.low <= rounded <= self.high:
            return f"out of range {self.low}..{self.high}"
        return rounded


@dataclass(frozen=True)
class Choice:
    """An integer that must be exactly one of ``values``."""

    name: str
    values: tuple[int, ...]

    def convert(self, value: float) -> int | str:
        """The integer, or why ``value`` is not one of this kind."""
        if not math.isfinite(value):
            return "not a finite number"
        if not value.is_integer() or int(value) not in self.values:
            return "not one of " + ", ".join(str(v) for v in self.values)
        return int(value)


@dataclass(frozen=True)
class Flag:
    """On (1) only when the parameter is exactly ``value``; off (0) for anything else."""

    name: str
    value: int

    def convert(self, value: float) -> int:
        """1 if ``value`` is the magic number, else 0."""
        return 1 if value == self.value else 0


@dataclass(frozen=True)
class Real:
    """A finite float."""

    name: str

    def convert(self, value: float) -> float | str:
        """The float, or why ``value`` is not one of this kind."""
        return float(value) if math.isfinite(value) else "not a finite number"


@dataclass(frozen=True)
class Coordinate:
    """Degrees of latitude (``limit_deg`` 90) or longitude (180); degE7 in COMMAND_INT."""

    name: str
    limit_deg: float

    def convert(self, value: float) -> float | str:
        """The float, or why ``value`` is not one of this kind."""
        if not math.isfinite(value):
            return "not a finite number"
        if abs(value) > self.limit_deg:
            return f"outside -{self.limit_deg:g}..{self.limit_deg:g} degrees"
        return float(value)


Kind = Ignored | Integer | Choice | Flag | Real | Coordinate
IGNORED = Ignored()
LATITUDE = Coordinate("latitude", 90.0)
LONGITUDE = Coordinate("longitude", 180.0)


@dataclass(frozen=True)
class Signature:
    """What a command reads: the kind of each parameter by number (1-7); every other one is
    :class:`Ignored`."""

    declared: Mapping[int, Kind] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for number in self.declared:
            if not 1 <= number <= PARAM_COUNT:
                raise ValueError(f"a command has params 1-{PARAM_COUNT}, not {number}")

    def kind(self, number: int) -> Kind:
        """The kind of param ``number`` (1-7)."""
        return self.declared.get(number, IGNORED)


class Arguments:
    """A command's parameters once checked against its :class:`Signature`: the declared ones,
    converted. Reading any other one, or one as another kind, raises
    :class:`UndeclaredParameterError`."""

    def __init__(self, command: str, values: Mapping[int, int | float]) -> None:
        self.command = command
        self._values = dict(values)

    def integer(self, number: int) -> int:
        """Param ``number``, declared :class:`Integer`, :class:`Choice` or :class:`Flag`."""
        value = self._values.get(number)
        if not isinstance(value, int):
            raise UndeclaredParameterError(
                f"{self.command}: param{number} read as an integer, not declared as one"
            )
        return value

    def real(self, number: int) -> float:
        """Param ``number``, declared :class:`Real` or :class:`Coordinate`."""
        value = self._values.get(number)
        if not isinstance(value, float):
            raise UndeclaredParameterError(
                f"{self.command}: param{number} read as a float, not declared as one"
            )
        return value


def parse_arguments(
    command: str, signature: Signature, params: Sequence[float], int_xy: bool = False
) -> Arguments:
    """Check the seven ``params`` of ``command`` (its name, for the reasons) against
    ``signature``; the converted values, or :class:`CommandParameterError` for the first
    declared parameter that does not fit. ``int_xy``: the params came in COMMAND_INT, so
    params 5 and 6 are its int32 x and y (degE7 for a :class:`Coordinate`)."""
    if len(params) != PARAM_COUNT:
        raise ValueError(f"a command has {PARAM_COUNT} params, not {len(params)}")
    values: dict[int, int | float] = {}
    for number, raw in enumerate(params, start=1):
        kind = signature.kind(number)
        if isinstance(kind, Ignored):
            continue
        value = float(raw)
        if int_xy and number in (5, 6) and isinstance(kind, Coordinate):
            value = raw / DEGE7
        converted = kind.convert(value)
        if isinstance(converted, str):
            raise CommandParameterError(command, number, kind.name, value, converted)
        values[number] = converted
    return Arguments(command, values)
