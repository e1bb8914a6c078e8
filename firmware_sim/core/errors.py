"""The project's root exception and the errors raised by the pure core.

Every package raises subclasses of :class:`FcsimError`; each also subclasses the builtin that
describes it (``ValueError``, ``TimeoutError``) so that callers can catch either.

Must not import: anything of the project.
"""


class FcsimError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(FcsimError, ValueError):
    """A value given by a user (option, parameter, file) is not acceptable; says which and why."""
