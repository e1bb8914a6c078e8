"""The errors of the parameter package: a bad declaration, name, value, file or save.

Each subclasses :class:`~firmware_sim.core.errors.ConfigError` (a ``ValueError``), except the
failure to save, which is an ``OSError``: the value was fine, the disk was not.

Must not import: anything of the project outside ``firmware_sim.core``; no third-party package.
"""

import numbers
from pathlib import Path

from firmware_sim.core.errors import ConfigError, FcsimError


def number_text(value: object) -> str:
    """A number as a person would type it: ``900`` for 900.0, ``0.916``, ``nan``, ``inf``.

    Anything that is not a number is shown by ``repr``, so a string reads as ``'abc'``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return repr(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    number = float(value)
    if number.is_integer() and abs(number) < 1e15:
        return str(int(number))
    return repr(number)


class ParamSpecError(ConfigError):
    """A parameter declaration breaks a rule (name, limits, type range); raised at import."""


class UnknownParameterError(ConfigError):
    """No parameter of that name, or none at that index, is declared."""

    def __init__(self, key: str | int, count: int | None = None) -> None:
        if isinstance(key, int):
            message = f"no parameter at index {key}"
            if count is not None:
                message += f" (indices run from 0 to {count - 1})"
        else:
            message = f"unknown parameter {key!r}"
        super().__init__(message)
        self.key = key


class ParameterRangeError(ConfigError):
    """A value is not acceptable for a parameter; the stored value is unchanged.

    The message names the parameter, the value and the limit or rule it broke, e.g.
    ``SMC_Z_K = 900 rejected: above maximum 500``, followed by ``; kept 155.5`` when it comes
    from a store (``kept`` is then the value still in force, which the refusal's STATUSTEXT
    tells the ground station).
    """

    def __init__(
        self, name: str, value: object, reason: str, kept: float | int | None = None
    ) -> None:
        message = f"{name} = {number_text(value)} rejected: {reason}"
        if kept is not None:
            message += f"; kept {number_text(kept)}"
        super().__init__(message)
        self.name = name
        self.value = value
        self.reason = reason
        self.kept = kept


class ParameterFileError(ConfigError):
    """A line of a ``.parm`` file is malformed or names a bad value; says file, line and why."""

    def __init__(self, path: Path | str, line: int, reason: str) -> None:
        super().__init__(f"{path}:{line}: {reason}")
        self.path = Path(path)
        self.line = line
        self.reason = reason


class ParameterPersistError(FcsimError, OSError):
    """An accepted value could not be written to the parameter file, so it was not applied.

    The store refuses a value it cannot persist because DESIGN.md promises that accepted values
    survive a restart; a value that would silently revert on reboot is worse than a refusal.
    """
