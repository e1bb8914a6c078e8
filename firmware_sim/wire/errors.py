"""Errors raised by the zenoh wire contract (``firmware_sim.wire``).

Every wire error is defined here, in one place. Each subclasses the project's root exception
and the builtin that describes it, so callers may catch either.

Must not import: anything of the project but ``firmware_sim.core.errors``; no zenoh or numpy.
"""

from firmware_sim.core.errors import FcsimError


class WireFormatError(FcsimError, ValueError):
    """A payload is not the record its key promises (size, magic, version or kind), or a record
    cannot be encoded; the message names the key and both the received and expected values."""


class WireTimeoutError(FcsimError, TimeoutError):
    """No sample arrived on a key within the wall-clock timeout; the message names both."""


class WireClosedError(FcsimError, RuntimeError):
    """The inbox was closed, before or while a caller waited on it; the message names the key."""


class WireConfigError(FcsimError, ValueError):
    """A zenoh config file, endpoint or session setting is not acceptable; says which and why."""
