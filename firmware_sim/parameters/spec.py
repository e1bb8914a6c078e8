"""What a parameter is: its declaration (:class:`ParamSpec`), its MAVLink type and the registry.

A spec checks itself when it is declared, so a bad declaration fails at import rather than in
flight: the name fits MAVLink's 16-character ``param_id`` and ``^[A-Z][A-Z0-9_]*$``, the
limits are ordered and hold the default, integer values are integral and fit their type, and
REAL32 values are finite float32 numbers. The same spec then checks every value offered to it
(:meth:`ParamSpec.coerce`), which is the one place the range rules live.

REAL32 values are compared and kept at float32 precision, because that is what PARAM_VALUE
carries: the store holds exactly what a ground station will read back.

Must not import: anything of the project outside ``firmware_sim.core``; no third-party package
but numpy.
"""

import math
import numbers
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from enum import IntEnum
from types import MappingProxyType

import numpy as np

from firmware_sim.parameters.errors import (
    ParameterRangeError,
    ParamSpecError,
    UnknownParameterError,
    number_text,
)

NAME_MAX_LENGTH = 16
"""MAVLink's ``param_id`` is a 16-byte field, not NUL-terminated when full."""
NAME_PATTERN = re.compile(r"^[A-Z][A-Z0-9_]*$")
FLOAT32_MAX = float(np.finfo(np.float32).max)


class ParamType(IntEnum):
    """The parameter types we use, valued with their MAV_PARAM_TYPE numbers."""

    INT8 = 2
    INT32 = 6
    REAL32 = 9

    @property
    def is_integer(self) -> bool:
        """True for the integer types (their values are Python ints)."""
        return self is not ParamType.REAL32


INTEGER_RANGES: Mapping[ParamType, tuple[int, int]] = MappingProxyType(
    {
        ParamType.INT8: (-(2**7), 2**7 - 1),
        ParamType.INT32: (-(2**31), 2**31 - 1),
    }
)
"""Inclusive value range of each integer type."""


def float32(value: float) -> float:
    """``value`` rounded to the nearest float32, as a Python float (|value| ≤ FLOAT32_MAX)."""
    return float(np.float32(value))


def float32_decimal(value: float) -> float:
    """The shortest decimal that rounds to the same float32 as ``value``.

    16.559999465942383 (float32 of 16.56) gives 16.56 back: the number a person typed before
    it travelled as float32. Used where a value leaves the float32 world (controller gains,
    ``.parm`` text) so that a round trip through the store changes nothing.
    """
    return float(str(np.float32(value)))


def name_problem(name: object) -> str | None:
    """Why ``name`` cannot be a parameter name, or None if it can."""
    if not isinstance(name, str):
        return f"name {name!r} is not a string"
    if len(name) > NAME_MAX_LENGTH:
        return f"name {name!r} has {len(name)} characters, more than {NAME_MAX_LENGTH}"
    if NAME_PATTERN.fullmatch(name) is None:
        return f"name {name!r} does not match {NAME_PATTERN.pattern}"
    return None


def _is_number(value: object) -> bool:
    # bool is an int subclass, but True as a gain is a bug, not a number.
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class ParamSpec:
    """The one declaration of a parameter; checks itself on construction.

    Integer-typed limits and default are stored as ``int``, REAL32 ones as ``float`` (as
    declared, e.g. 16.56; the store keeps their float32 rounding). ``values`` labels the
    meaningful values of an integer parameter (an enumeration or a switch) and is kept
    read-only.
    """

    name: str
    type: ParamType
    default: float | int
    minimum: float | int
    maximum: float | int
    units: str
    group: str
    description: str
    reboot_required: bool = False
    values: Mapping[int, str] | None = None

    def __post_init__(self) -> None:
        problem = name_problem(self.name)
        if problem is not None:
            raise ParamSpecError(problem)
        if not isinstance(self.type, ParamType):
            raise ParamSpecError(f"{self.name}: type {self.type!r} is not a ParamType")
        default = self._declared("default", self.default)
        minimum = self._declared("minimum", self.minimum)
        maximum = self._declared("maximum", self.maximum)
        # Frozen dataclass: normalisation has to go around __setattr__.
        object.__setattr__(self, "default", default)
        object.__setattr__(self, "minimum", minimum)
        object.__setattr__(self, "maximum", maximum)
        if self._wire(minimum) > self._wire(maximum):
            raise ParamSpecError(
                f"{self.name}: minimum {number_text(minimum)} is above "
                f"maximum {number_text(maximum)}"
            )
        if not self._wire(minimum) <= self._wire(default) <= self._wire(maximum):
            raise ParamSpecError(
                f"{self.name}: default {number_text(default)} is outside "
                f"[{number_text(minimum)}, {number_text(maximum)}]"
            )
        for label, text in (("units", self.units), ("group", self.group)):
            if not isinstance(text, str):
                raise ParamSpecError(f"{self.name}: {label} {text!r} is not a string")
        if NAME_PATTERN.fullmatch(self.group) is None:
            raise ParamSpecError(
                f"{self.name}: group {self.group!r} does not match {NAME_PATTERN.pattern}"
            )
        if not isinstance(self.description, str) or not self.description.strip():
            raise ParamSpecError(f"{self.name}: description is empty")
        if not isinstance(self.reboot_required, bool):
            raise ParamSpecError(f"{self.name}: reboot_required must be a bool")
        if self.values is not None:
            object.__setattr__(self, "values", self._checked_values(self.values))

    def __hash__(self) -> int:
        # The generated hash would hash ``values``, a read-only mapping that is unhashable;
        # equal specs have equal names, so the name is a valid hash.
        return hash(self.name)

    def _declared(self, label: str, value: object) -> float | int:
        """A declared default or limit, checked against the type and normalised."""
        if not _is_number(value):
            raise ParamSpecError(f"{self.name}: {label} {value!r} is not a number")
        assert isinstance(value, numbers.Real)  # narrowed for mypy by _is_number
        number = float(value)
        if not math.isfinite(number):
            raise ParamSpecError(f"{self.name}: {label} {number_text(value)} is not finite")
        if self.type.is_integer:
            if not number.is_integer():
                raise ParamSpecError(
                    f"{self.name}: {label} {number_text(value)} is not an integer "
                    f"({self.type.name})"
                )
            integer = int(value) if isinstance(value, numbers.Integral) else int(number)
            low, high = INTEGER_RANGES[self.type]
            if not low <= integer <= high:
                raise ParamSpecError(
                    f"{self.name}: {label} {integer} is outside the {self.type.name} "
                    f"range [{low}, {high}]"
                )
            return integer
        if abs(number) > FLOAT32_MAX:
            raise ParamSpecError(
                f"{self.name}: {label} {number_text(value)} is not representable as REAL32"
            )
        return number

    def _checked_values(self, values: Mapping[int, str]) -> Mapping[int, str]:
        if not self.type.is_integer:
            raise ParamSpecError(f"{self.name}: value labels need an integer type")
        checked: dict[int, str] = {}
        for key, label in values.items():
            if not isinstance(key, int) or isinstance(key, bool):
                raise ParamSpecError(f"{self.name}: value label key {key!r} is not an int")
            if not self.minimum <= key <= self.maximum:
                raise ParamSpecError(
                    f"{self.name}: labelled value {key} is outside [{self.minimum}, {self.maximum}]"
                )
            if not isinstance(label, str) or not label.strip():
                raise ParamSpecError(f"{self.name}: value {key} has an empty label")
            checked[key] = label
        if self.default not in checked:
            raise ParamSpecError(f"{self.name}: default {self.default} has no label")
        return MappingProxyType(checked)

    def _wire(self, value: float | int) -> float | int:
        """``value`` as it travels: float32-rounded for REAL32, unchanged for integers."""
        return value if self.type.is_integer else float32(value)

    @property
    def stored_default(self) -> float | int:
        """The default as the store holds it (float32-rounded for REAL32)."""
        return self._wire(self.default)

    def coerce(self, value: object) -> float | int:
        """``value`` converted to this parameter's type, or ParameterRangeError saying why not.

        Rejected: anything that is not a real number (bool included), NaN and infinities,
        a non-integral value for an integer type, and values outside [minimum, maximum]. A
        REAL32 value is rounded to float32 first and then compared with the float32-rounded
        limits, so that the declared limits themselves are always accepted.
        """
        if not _is_number(value):
            raise ParameterRangeError(self.name, value, "not a number")
        assert isinstance(value, numbers.Real)  # narrowed for mypy by _is_number
        number = float(value)
        if not math.isfinite(number):
            raise ParameterRangeError(self.name, value, "not a finite number")
        coerced: float | int
        if self.type.is_integer:
            if isinstance(value, numbers.Integral):
                coerced = int(value)
            elif number.is_integer():
                coerced = int(number)
            else:
                raise ParameterRangeError(self.name, value, f"not an integer ({self.type.name})")
        elif abs(number) > FLOAT32_MAX:
            # Beyond float32 the rounding would give inf; any declared limit is finite.
            coerced = number
        else:
            coerced = float32(number)
        if coerced < self._wire(self.minimum):
            raise ParameterRangeError(
                self.name, value, f"below minimum {number_text(self.minimum)}"
            )
        if coerced > self._wire(self.maximum):
            raise ParameterRangeError(
                self.name, value, f"above maximum {number_text(self.maximum)}"
            )
        return coerced

    def label(self, value: float | int) -> str | None:
        """The label of ``value`` if this parameter has value labels and one for it."""
        if self.values is None or not float(value).is_integer():
            return None
        return self.values.get(int(value))


class Registry:
    """Parameter specs in declaration order, looked up by name or by 0-based index.

    The index is MAVLink's ``param_index``, so the declaration order is part of the wire
    contract for clients that cache the table; append new parameters rather than insert.
    """

    def __init__(self, specs: Iterable[ParamSpec]) -> None:
        self._specs: tuple[ParamSpec, ...] = tuple(specs)
        self._index: dict[str, int] = {}
        for index, spec in enumerate(self._specs):
            if not isinstance(spec, ParamSpec):
                raise ParamSpecError(f"registry entry {index} is not a ParamSpec: {spec!r}")
            if spec.name in self._index:
                raise ParamSpecError(
                    f"parameter {spec.name} declared twice (indices "
                    f"{self._index[spec.name]} and {index})"
                )
            self._index[spec.name] = index
        if len(self._specs) > 2**16 - 1:
            # param_count and param_index are uint16 on the wire.
            raise ParamSpecError(f"{len(self._specs)} parameters do not fit MAVLink's uint16")

    def __len__(self) -> int:
        return len(self._specs)

    def __iter__(self) -> Iterator[ParamSpec]:
        return iter(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    @property
    def names(self) -> tuple[str, ...]:
        """Every name, in declaration order."""
        return tuple(spec.name for spec in self._specs)

    @property
    def groups(self) -> tuple[str, ...]:
        """Every group, in order of first declaration."""
        return tuple(dict.fromkeys(spec.group for spec in self._specs))

    def spec(self, name: str) -> ParamSpec:
        """The spec called ``name``; UnknownParameterError if there is none."""
        return self._specs[self.index_of(name)]

    def get(self, name: str) -> ParamSpec | None:
        """The spec called ``name``, or None."""
        index = self._index.get(name)
        return None if index is None else self._specs[index]

    def index_of(self, name: str) -> int:
        """The 0-based index of ``name``; UnknownParameterError if there is none."""
        try:
            return self._index[name]
        except (KeyError, TypeError):
            raise UnknownParameterError(str(name)) from None

    def at(self, index: int) -> ParamSpec:
        """The spec at 0-based ``index``; UnknownParameterError outside [0, len)."""
        if isinstance(index, bool) or not isinstance(index, int):
            raise UnknownParameterError(str(index))
        if not 0 <= index < len(self._specs):
            raise UnknownParameterError(index, len(self._specs))
        return self._specs[index]

    def defaults(self) -> dict[str, float | int]:
        """Every default as a store holds it (float32-rounded for REAL32), in order."""
        return {spec.name: spec.stored_default for spec in self._specs}

    def in_group(self, group: str) -> tuple[ParamSpec, ...]:
        """The specs of ``group``, in declaration order."""
        return tuple(spec for spec in self._specs if spec.group == group)
