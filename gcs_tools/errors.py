"""The errors of the ground-station tools: one root, each also a builtin, each saying why.

Every error ``gcs_tools`` raises on purpose is a :class:`GcsError` (itself a
``firmware_sim.core.errors.FcsimError``), and also subclasses the builtin that describes it, so
that a caller can catch ``TimeoutError`` or ``ValueError`` without knowing this package. This
module holds the root and the errors every part shares (a timeout, a lost link, a usage
error, a refused command); an error of one concern lives with it (``ParameterRejectedError``
in ``gcs_tools.client.params``, ``MissionRefusedError`` in ``gcs_tools.client.mission``, ...,
all exported by ``gcs_tools.client``). The ``gcs`` CLI maps them onto exit statuses
(``EXIT_*``, shared by its commands): :class:`GcsTimeoutError` is 3, a usage error 2, every
other one 1; ``gcs tune`` ends with 4 when no gain set of its run flies the step test.

Must not import: anything of the project but ``firmware_sim.core``; no third-party package.
"""

from firmware_sim.core.errors import FcsimError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_TIMEOUT = 3
EXIT_NO_FLYING_SET = 4
"""``gcs tune``: no gain set of the whole run stays upright on the step test."""
EXIT_INTERRUPTED = 130


def with_reason(message: str, reason: str) -> str:
    """``message`` with the vehicle's ``reason`` for a refusal appended, or that it gave none."""
    return message + (f": {reason}" if reason else " (no reason given)")


class GcsError(FcsimError):
    """Root of the errors of ``gcs_tools``."""


class GcsTimeoutError(GcsError, TimeoutError):
    """Something the client waited for did not happen in time; says what and how long."""

    def __init__(self, what: str, timeout_s: float, detail: str = "") -> None:
        message = f"timed out after {timeout_s:g} s waiting for {what}"
        if detail:
            message += f" ({detail})"
        super().__init__(message)
        self.what = what
        self.timeout_s = timeout_s


class GcsConnectionError(GcsError, ConnectionError):
    """The link to the vehicle could not be opened or was lost."""


class GcsUsageError(GcsError, ValueError):
    """A request that cannot be sent as asked (an unknown mode name, a malformed URL)."""


class CommandRefusedError(GcsError, RuntimeError):
    """The vehicle answered a command with anything but MAV_RESULT_ACCEPTED.

    ``result`` is the MAV_RESULT name (``MAV_RESULT_DENIED``), ``reason`` the STATUSTEXT the
    vehicle sent with it ("" if none arrived).
    """

    def __init__(self, what: str, command: str, result: str, reason: str) -> None:
        super().__init__(
            with_reason(f"{what} refused by the vehicle: {command} answered {result}", reason)
        )
        self.what = what
        self.command = command
        self.result = result
        self.reason = reason
