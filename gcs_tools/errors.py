"""The errors of the ground-station tools: one root, each also a builtin, each saying why.

Every error ``gcs_tools`` raises on purpose is a :class:`GcsError` (itself a
``firmware_sim.core.errors.FcsimError``), and also subclasses the builtin that describes it, so
that a caller can catch ``TimeoutError`` or ``ValueError`` without knowing this package. The
``gcs`` CLI maps them onto exit statuses (``EXIT_*``, shared by its commands):
:class:`GcsTimeoutError` is 3, a usage error 2, every other one 1.

Must not import: anything of the project but ``firmware_sim.core``; no third-party package.
"""

from firmware_sim.core.errors import FcsimError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_TIMEOUT = 3
EXIT_INTERRUPTED = 130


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
        message = f"{what} refused by the vehicle: {command} answered {result}"
        message += f": {reason}" if reason else " (no reason given)"
        super().__init__(message)
        self.what = what
        self.command = command
        self.result = result
        self.reason = reason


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
        message += f": {reason}" if reason else " (no reason given)"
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


class MissionRefusedError(GcsError, RuntimeError):
    """The vehicle answered a mission transfer with a MISSION_ACK other than ACCEPTED.

    ``result`` is the MAV_MISSION_RESULT name (``MAV_MISSION_UNSUPPORTED``), ``seq`` the item
    the vehicle last asked for when it refused (None if it refused the transfer itself) and
    ``command`` that item's MAV_CMD name ("" if unknown), ``reason`` the STATUSTEXT the vehicle
    sent with the refusal ("" if none arrived).
    """

    def __init__(
        self, what: str, result: str, reason: str, seq: int | None = None, command: str = ""
    ) -> None:
        message = f"{what} refused by the vehicle: MISSION_ACK {result}"
        if seq is not None:
            message += f" at item {seq}" + (f" ({command})" if command else "")
        message += f": {reason}" if reason else " (no reason given)"
        super().__init__(message)
        self.what = what
        self.result = result
        self.reason = reason
        self.seq = seq
        self.command = command


class FaultInjectionDisabledError(CommandRefusedError):
    """A fault injection asked of a vehicle whose FAULT_ENABLE is 0 (it would keep every motor
    healthy whatever the FLT_* parameters say, so the client refuses to set them)."""

    def __init__(self, what: str) -> None:
        reason = "fault injection is disabled on the vehicle (FAULT_ENABLE 0; set it to 1 first)"
        GcsError.__init__(self, f"{what} refused: {reason}")
        self.what = what
        self.command = "FAULT_ENABLE"
        self.result = "FAULT_ENABLE 0"
        self.reason = reason
