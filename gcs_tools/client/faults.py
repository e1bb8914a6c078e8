"""Motor faults, the client's ``vehicle.faults``: inject, switch motors off, clear, and what the
plant applies.

What it is for: :class:`FaultsPlugin` injects motor faults the two ways the vehicle takes
them. :meth:`FaultsPlugin.inject` sets the FLT_* parameters (any loss, any start; they persist
across restarts, and a refusal comes back as a parameter refusal with the vehicle's reason);
:meth:`FaultsPlugin.switch_off` / :meth:`FaultsPlugin.switch_on` send MAV_CMD_INJECT_FAILURE
(a motor off now, as MAVSDK's Failure plugin and PX4's ``failure motor off`` do: run-time
state that a restart clears). It keeps the newest "FAULTS" DEBUG_FLOAT_ARRAY the vehicle
sends (the faults the plant applies, whichever their source, and the motors off by command;
updated by the link's reader) and waits on it.

Errors: FaultInjectionDisabledError (FAULT_ENABLE 0), ParameterRejectedError,
CommandRefusedError, GcsUsageError (a motor, kind, magnitude or start that is none),
GcsTimeoutError.

Must not import: ``firmware_sim``; a concern module of this package but ``params``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.client.link import Link, Message, message_text
from gcs_tools.client.params import ParamsPlugin
from gcs_tools.errors import CommandRefusedError, GcsError, GcsTimeoutError, GcsUsageError
from gcs_tools.vocabulary import FAULT_KINDS, MOTOR_COUNT

FAULT_MAGNITUDES = (
    *(f"FLT_SPD_M{m}" for m in range(1, MOTOR_COUNT + 1)),
    *(f"FLT_THR_M{m}" for m in range(1, MOTOR_COUNT + 1)),
    "FLT_SUPPLY",
)
"""The fault magnitudes, in the order of the "FAULTS" array."""
FAULT_STARTS = ("FLT_START", *(f"FLT_START_M{m}" for m in range(1, MOTOR_COUNT + 1)))
"""The start times: shared (FLT_SUPPLY, and motors whose own start is -2), then per motor."""
FAULT_PARAMETERS = (
    "FAULT_ENABLE", *FAULT_STARTS, *FAULT_MAGNITUDES, "SIM_ENGINE_MUL", "SIM_ENGINE_FAIL",
)  # fmt: skip
"""Every parameter that shapes the vehicle's motor faults."""
FAULTS_ARRAY = ("FAULTS", 2)
"""name and array_id of the vehicle's DEBUG_FLOAT_ARRAY of active faults."""
FAULTS_OFF_BY_COMMAND = 9
"""Index in the "FAULTS" array of motor 1's switched-off-by-command flag (motors 1-4 follow)."""
FAULTS_WAIT_S = 2.5
"""How long :meth:`FaultsPlugin.state` waits for a first "FAULTS" array (the emulator sends it
at 1 Hz of vehicle time; another autopilot never does)."""
FAULT_START_NOW = -1.0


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


@dataclass(frozen=True)
class ActiveFaults:
    """The motor faults the plant applies, from the vehicle's DEBUG_FLOAT_ARRAY "FAULTS"
    (array_id 2): losses in [0, 1], 0 healthy, whichever their source; and which motors are
    switched off by command."""

    speed_loss: tuple[float, ...]
    """Speed loss of motors 1-4."""
    thrust_loss: tuple[float, ...]
    """Thrust-effectiveness loss of motors 1-4."""
    supply_drop: float
    """All-motor supply drop."""
    time_us: int
    """Vehicle time of the array (its ``time_usec``)."""
    number: int = 0
    """1 for the first array the client received, then counting up."""
    off_by_command: tuple[int, ...] = ()
    """Motors (1-4) switched off by MAV_CMD_INJECT_FAILURE (:meth:`FaultsPlugin.switch_off`):
    run-time state, which a restart of the vehicle clears, unlike the FLT_* parameters."""

    def values(self) -> tuple[float, ...]:
        """The nine values in array order (speed m1-m4, thrust m1-m4, supply)."""
        return (*self.speed_loss, *self.thrust_loss, self.supply_drop)

    def healthy(self, tolerance: float = 1e-6) -> bool:
        """Whether every loss is 0 (within ``tolerance``)."""
        return all(abs(value) <= tolerance for value in self.values())

    def summary(self) -> str:
        """One line for a person."""
        speed = " ".join(f"{v:.3g}" for v in self.speed_loss)
        thrust = " ".join(f"{v:.3g}" for v in self.thrust_loss)
        off = ", ".join(f"m{motor}" for motor in self.off_by_command) or "none"
        return (
            f"speed loss m1-m4 {speed}; thrust loss m1-m4 {thrust}; supply drop "
            f"{self.supply_drop:.3g}; off by command: {off} (vehicle time "
            f"{self.time_us / 1e6:.1f} s)"
        )


def _check_motor(motor: int) -> int:
    if isinstance(motor, bool) or not isinstance(motor, int) or not 0 <= motor <= MOTOR_COUNT:
        raise GcsUsageError(f"motor {motor!r} is not 0 (all) or 1-{MOTOR_COUNT}")
    return motor


def fault_parameter_names(motor: int, kind: str) -> list[str]:
    """The FLT_* magnitudes a fault of ``kind`` (speed, thrust, supply) on ``motor`` (1-4, 0
    all) sets; GcsUsageError naming a bad motor or kind and the allowed ones."""
    if kind not in FAULT_KINDS:
        raise GcsUsageError(f"fault type {kind!r} unknown; types are {', '.join(FAULT_KINDS)}")
    _check_motor(motor)
    if kind == "supply":
        if motor != 0:
            raise GcsUsageError(
                f"a supply drop affects all motors: motor {motor} given, use motor 0 (all)"
            )
        return ["FLT_SUPPLY"]
    prefix = "FLT_SPD_M" if kind == "speed" else "FLT_THR_M"
    motors = range(1, MOTOR_COUNT + 1) if motor == 0 else [motor]
    return [f"{prefix}{m}" for m in motors]


def check_magnitude(magnitude: float) -> float:
    """``magnitude`` if it is a fault magnitude (a number in [0, 1]); GcsUsageError
    otherwise."""
    if not (
        isinstance(magnitude, int | float) and math.isfinite(magnitude) and 0.0 <= magnitude <= 1.0
    ):
        raise GcsUsageError(f"fault magnitude {magnitude!r} is not a number in [0, 1]")
    return float(magnitude)


class FaultsPlugin:
    """The vehicle's motor faults (``vehicle.faults``)."""

    def __init__(self, link: Link, params: ParamsPlugin) -> None:
        """Observe the "FAULTS" DEBUG_FLOAT_ARRAY of ``link`` (before it starts)."""
        self._link = link
        self._params = params
        self._active: ActiveFaults | None = None
        link.observe({"DEBUG_FLOAT_ARRAY"}, self._update)

    def inject(
        self,
        motor: int,
        kind: str,
        magnitude: float,
        at_s: float | None = None,
        timeout_s: float | None = None,
    ) -> dict[str, float]:
        """Inject a motor fault through the vehicle's FLT_* parameters and return the values
        the vehicle echoed, by name; FaultInjectionDisabledError (before anything is set),
        ParameterRejectedError with the vehicle's reason, GcsUsageError, GcsTimeoutError.

        ``kind``: ``speed`` (FLT_SPD_M<motor>), ``thrust`` (FLT_THR_M<motor>) or ``supply``
        (FLT_SUPPLY, all motors: ``motor`` 0); ``motor`` 1-4, 0 all; ``magnitude`` the loss in
        [0, 1]; ``at_s`` seconds after arming at which the faults start, None now (-1). The
        start is set for exactly the faults this call sets (FLT_START_M<motor> for each motor
        hit, FLT_START for a supply drop), so that faults injected one after the other keep
        their own times (the paper's motor 2 at 20 s, motor 1 at 40 s). Parameters persist:
        the vehicle boots with the fault after a restart (:meth:`switch_off` is the run-time
        kind).
        """
        names = fault_parameter_names(motor, kind)
        loss = check_magnitude(magnitude)
        if at_s is not None and not (isinstance(at_s, int | float) and math.isfinite(at_s)):
            raise GcsUsageError(f"fault start {at_s!r} s is not a finite number")
        if at_s is not None and at_s < 0:
            raise GcsUsageError(f"fault start {at_s!r} s is before arming (must be 0 or more)")
        who = "all motors" if motor == 0 else f"motor {motor}"
        when = "now" if at_s is None else f"{at_s:g} s after arming"
        what = f"{kind} loss {loss:g} on {who} {when}"
        timeout = self._link.timeout(timeout_s)
        if self._params.get("FAULT_ENABLE", timeout) == 0:
            raise FaultInjectionDisabledError(f"fault injection ({what})")
        start = FAULT_START_NOW if at_s is None else float(at_s)
        motors = range(1, MOTOR_COUNT + 1) if motor == 0 else [motor]
        starts = ["FLT_START"] if kind == "supply" else [f"FLT_START_M{m}" for m in motors]
        # Starts first: a magnitude set before its start would begin at once.
        applied = {name: self._params.set(name, start, timeout) for name in starts}
        for name in names:
            applied[name] = self._params.set(name, loss, timeout)
        return applied

    def switch_off(self, motor: int, timeout_s: float | None = None) -> None:
        """Switch ``motor`` (1-4, 0 all) off now with MAV_CMD_INJECT_FAILURE
        (FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_OFF), run-time state that a restart clears;
        CommandRefusedError with the vehicle's reason (FAULT_ENABLE 0: DENIED), GcsUsageError,
        GcsTimeoutError."""
        self._inject_failure(motor, mavlink2.FAILURE_TYPE_OFF, "off", timeout_s)

    def switch_on(self, motor: int, timeout_s: float | None = None) -> None:
        """Undo :meth:`switch_off` for ``motor`` (1-4, 0 all): MAV_CMD_INJECT_FAILURE
        FAILURE_TYPE_OK (faults set through FLT_* parameters stay: :meth:`clear`);
        CommandRefusedError, GcsUsageError, GcsTimeoutError."""
        self._inject_failure(motor, mavlink2.FAILURE_TYPE_OK, "back on", timeout_s)

    def clear(self, timeout_s: float | None = None) -> dict[str, float]:
        """Heal every motor, both sources, and return the echoed parameter values by name:
        every FLT_* magnitude 0 and SIM_ENGINE_MUL 1, then every motor off by command back on
        (allowed whatever FAULT_ENABLE says); ParameterRejectedError, CommandRefusedError,
        GcsTimeoutError. A vehicle without MAV_CMD_INJECT_FAILURE (UNSUPPORTED) has no motor
        off by command, so that is no error."""
        timeout = self._link.timeout(timeout_s)
        applied = {name: self._params.set(name, 0.0, timeout) for name in FAULT_MAGNITUDES}
        applied["SIM_ENGINE_MUL"] = self._params.set("SIM_ENGINE_MUL", 1.0, timeout)
        try:
            self.switch_on(0, timeout)
        except CommandRefusedError as error:
            if error.result != "MAV_RESULT_UNSUPPORTED":
                raise
        return applied

    def active(self) -> ActiveFaults | None:
        """The newest "FAULTS" DEBUG_FLOAT_ARRAY (None before the first)."""
        return self._active

    def wait_active(
        self,
        predicate: Callable[[ActiveFaults], bool],
        what: str = "the active faults",
        timeout_s: float | None = None,
    ) -> ActiveFaults:
        """Wait for a "FAULTS" array for which ``predicate`` holds and return it;
        GcsTimeoutError naming ``what`` and the last array after ``timeout_s`` seconds."""

        def holds() -> bool:
            return self._active is not None and predicate(self._active)

        def last() -> str:
            seen = self._active
            return "no FAULTS array came" if seen is None else f"last: {seen.summary()}"

        self._link.wait_until(holds, f"{what} (FAULTS array)", timeout_s, last)
        assert self._active is not None
        return self._active

    def state(self, timeout_s: float | None = None) -> dict[str, float]:
        """The fault state by name: every parameter of FAULT_PARAMETERS, then the faults the
        plant applies from the newest "FAULTS" array as ``ACTIVE_SPD_M1``-``4``,
        ``ACTIVE_THR_M1``-``4``, ``ACTIVE_SUPPLY`` and ``ACTIVE_TIME_S`` (its vehicle time, s),
        NaN if no array came within FAULTS_WAIT_S (a vehicle that sends none);
        GcsTimeoutError."""
        timeout = self._link.timeout(timeout_s)
        state = {name: self._params.get(name, timeout) for name in FAULT_PARAMETERS}
        try:
            active: ActiveFaults | None = self.wait_active(
                lambda _: True, timeout_s=min(timeout, FAULTS_WAIT_S)
            )
        except GcsTimeoutError:
            active = None
        names = [f"ACTIVE_{name[4:]}" for name in FAULT_MAGNITUDES]
        values = active.values() if active is not None else (math.nan,) * len(names)
        state.update(zip(names, values, strict=True))
        state["ACTIVE_TIME_S"] = active.time_us / 1e6 if active is not None else math.nan
        return state

    def _inject_failure(self, motor: int, kind: int, verb: str, timeout_s: float | None) -> None:
        _check_motor(motor)
        who = "every motor" if motor == 0 else f"motor {motor}"
        params = (float(mavlink2.FAILURE_UNIT_SYSTEM_MOTOR), float(kind), float(motor), 0.0,
                  0.0, 0.0, 0.0)  # fmt: skip
        self._link.command(mavlink2.MAV_CMD_INJECT_FAILURE, params, f"{who} {verb}", timeout_s)

    def _update(self, m: Message) -> None:
        if (message_text(m.name), int(m.array_id)) != FAULTS_ARRAY or len(m.data) < len(
            FAULT_MAGNITUDES
        ):
            return
        data = [float(v) for v in m.data[: len(FAULT_MAGNITUDES)]]
        flags = [float(v) for v in m.data[FAULTS_OFF_BY_COMMAND:]][:MOTOR_COUNT]
        previous = self._active
        self._active = ActiveFaults(
            speed_loss=tuple(data[0:MOTOR_COUNT]),
            thrust_loss=tuple(data[MOTOR_COUNT : 2 * MOTOR_COUNT]),
            supply_drop=data[2 * MOTOR_COUNT],
            time_us=int(m.time_usec),
            number=1 if previous is None else previous.number + 1,
            off_by_command=tuple(i + 1 for i, flag in enumerate(flags) if flag == 1.0),
        )
