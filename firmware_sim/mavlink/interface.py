"""What the MAVLink endpoint sees of the vehicle, and what it may ask of it.

The endpoint never reaches into the flight loop: each tick the autopilot hands it a
:class:`VehicleView` (core-typed, world frame z up) and implements :class:`VehicleControl`,
the commands a ground station may give. Results are MAV_RESULT numbers with a reason that the
endpoint turns into COMMAND_ACK and STATUSTEXT.

Must not import: ``firmware_sim.autopilot`` (it implements this), ``firmware_sim.plant``.
"""

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.core.arrays import FloatArray

# MAVLink numbers the rest of the firmware needs, so that only this package imports pymavlink.
RESULT_ACCEPTED: int = mavlink.MAV_RESULT_ACCEPTED
RESULT_TEMPORARILY_REJECTED: int = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
RESULT_DENIED: int = mavlink.MAV_RESULT_DENIED
RESULT_UNSUPPORTED: int = mavlink.MAV_RESULT_UNSUPPORTED
RESULT_FAILED: int = mavlink.MAV_RESULT_FAILED
SEVERITY_CRITICAL: int = mavlink.MAV_SEVERITY_CRITICAL
SEVERITY_ERROR: int = mavlink.MAV_SEVERITY_ERROR
SEVERITY_WARNING: int = mavlink.MAV_SEVERITY_WARNING
SEVERITY_NOTICE: int = mavlink.MAV_SEVERITY_NOTICE
SEVERITY_INFO: int = mavlink.MAV_SEVERITY_INFO
STATE_BOOT: int = mavlink.MAV_STATE_BOOT
STATE_STANDBY: int = mavlink.MAV_STATE_STANDBY
STATE_ACTIVE: int = mavlink.MAV_STATE_ACTIVE
STATE_CRITICAL: int = mavlink.MAV_STATE_CRITICAL
FAILURE_UNIT_MOTOR: int = mavlink.FAILURE_UNIT_SYSTEM_MOTOR
FAILURE_OK: int = mavlink.FAILURE_TYPE_OK
FAILURE_OFF: int = mavlink.FAILURE_TYPE_OFF

# ArduCopter custom-mode numbers of the modes the emulator has (DESIGN.md section 4 point 5).
MODE_AUTO = 3
MODE_GUIDED = 4
MODE_LOITER = 5
MODE_RTL = 6
MODE_LAND = 9
MODE_NAMES = {
    MODE_AUTO: "AUTO",
    MODE_GUIDED: "GUIDED",
    MODE_LOITER: "LOITER",
    MODE_RTL: "RTL",
    MODE_LAND: "LAND",
}


@dataclass(frozen=True)
class Outcome:
    """The answer to a command: a MAV_RESULT number and, for anything but success, why."""

    result: int
    reason: str = ""


class LaterOutcome:
    """The Outcome of a command that is known only later: one that sets parameters, answered
    once they are in the parameter file (``ParameterStore.request``), a write that in realtime
    runs off the loop's thread and takes a few ms.

    The endpoint sends the one COMMAND_ACK when :meth:`resolve` is called. It sends no
    MAV_RESULT_IN_PROGRESS first: the MAVLink command protocol keeps IN_PROGRESS for commands
    that run for seconds, and pymavlink, MAVProxy and MAVSDK scripts wait for the final ACK,
    which comes well inside their ACK timeout (a write takes milliseconds).
    """

    def __init__(self) -> None:
        self.outcome: Outcome | None = None
        self._callbacks: list[Callable[[Outcome], None]] = []

    def then(self, callback: Callable[[Outcome], None]) -> None:
        """Call ``callback(outcome)`` when resolved (at once if it already is)."""
        if self.outcome is not None:
            callback(self.outcome)
        else:
            self._callbacks.append(callback)

    def resolve(self, outcome: Outcome) -> None:
        """The command's final outcome: tell whoever waits for it."""
        self.outcome = outcome
        callbacks, self._callbacks = self._callbacks, []
        for callback in callbacks:
            callback(outcome)

    def settled(self) -> "Outcome | LaterOutcome":
        """The Outcome itself if already known, else this."""
        return self.outcome if self.outcome is not None else self


@dataclass
class VehicleView:
    """The vehicle as the endpoint reports it at one tick. Arrays are the core's slots."""

    time_us: int
    """Vehicle time (simulated in lockstep), µs since boot."""
    state: FloatArray
    """(12,) ``core.state`` slots: world frame, x North, y West, z Up."""
    setpoint: FloatArray
    """(10,) ``core.guidance.P_*`` slots."""
    control: FloatArray
    """(31,) ``core.control.O_*`` slots: motor command, controls, attitude target, diagnostics."""
    plant_output: FloatArray
    """(9,) delivered motor speeds, delivered controls, on-ground flag."""
    armed: bool
    mode: int
    """ArduCopter custom mode."""
    system_status: int
    """MAV_STATE."""
    landed: bool
    plant_connected: bool
    home: tuple[float, float, float]
    """Home latitude (deg), longitude (deg), altitude (m AMSL)."""
    home_world: FloatArray
    """(3,) home in the world frame, m."""
    active_faults: FloatArray | None = None
    """(9,) fault magnitudes the plant reports in force (speed loss ×4, thrust loss ×4, supply
    drop): telemetry and logs only, never fed to the controller."""
    injected_off: tuple[int, ...] = ()
    """Motors (1-4) switched off by MAV_CMD_INJECT_FAILURE: run-time state, which a restart
    clears (faults set through parameters are not in here)."""
    tick_jitter_us: int = 0
    overruns: int = 0
    logging_healthy: bool | None = None
    """The onboard log: True while it writes, False while stopped (a full disk, an I/O
    error), None when there is none (``--log-dir none``, LOG_BACKEND_TYPE 0)."""
    log_lost_bytes: int = 0
    """Onboard log data that never reached the disk since boot (stopped, or dropped)."""
    ftc_output: FloatArray | None = None
    """(FTC_OUTPUT_SIZE,) the fault estimator's output (``core.ftc.FO_*`` slots): what the
    controller estimates from its own measurements, never the plant's truth."""


class VehicleControl(Protocol):
    """Commands a ground station may give; implemented by the autopilot's commander."""

    reboot_requested: bool
    """A reboot was accepted and happens at the end of this tick: this boot handles no further
    input (the next boot's server does, ``MavlinkServer.take_backlog``)."""

    def arm(self, force: bool) -> Outcome:
        """Arm (pre-arm checks unless ``force``)."""

    def disarm(self, force: bool) -> Outcome:
        """Disarm (only on the ground unless ``force``)."""

    def set_mode(self, mode: int) -> Outcome:
        """Switch to ArduCopter custom mode ``mode``."""

    def takeoff(self, altitude_m: float) -> Outcome:
        """GUIDED: climb to ``altitude_m`` above home."""

    def goto(self, position: FloatArray, yaw: float | None) -> Outcome:
        """GUIDED: fly to ``position`` (3,), world frame, m; ``yaw`` in the world frame, rad."""

    def reset_parameters(self) -> "Outcome | LaterOutcome":
        """Every parameter back to its default (MAV_CMD_PREFLIGHT_STORAGE); answered once the
        file is written."""

    def start_mission(self, first: int) -> Outcome:
        """AUTO from mission item ``first`` (MAV_CMD_MISSION_START, mode AUTO)."""

    def inject_failure(self, unit: int, kind: int, instance: int) -> Outcome:
        """MAV_CMD_INJECT_FAILURE: FAILURE_UNIT, FAILURE_TYPE, instance (0 = all). Run-time
        state of the running vehicle: it sets no parameter, and a restart clears it."""

    def reboot(self, force: bool) -> Outcome:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 1: reboot in place once this command is
        answered; disarmed only unless ``force`` (param6 REBOOT_SHUTDOWN_CONDITIONS_FORCE)."""


class ParameterSpec(Protocol):
    """What the parameter protocol needs of one declared parameter."""

    @property
    def name(self) -> str: ...

    @property
    def type(self) -> int:
        """MAV_PARAM_TYPE number."""
        ...


class SetCompletion(Protocol):
    """What the parameter protocol needs to know of a finished set: applied or refused."""

    @property
    def changed(self) -> bool:
        """The set changed the value in force (False when refused or equal)."""
        ...

    @property
    def error(self) -> Exception | None:
        """Why the set was refused (it could not be persisted); None when applied."""
        ...


class ParameterTable(Protocol):
    """The vehicle's parameters as the endpoint uses them (the autopilot hands it the store).

    ``index_of`` raises a ``ConfigError`` for an unknown name; ``request_set`` raises a
    ``ConfigError`` at once for a rejected value (old value kept), and otherwise calls its
    ``on_done`` once the value is persisted and applied, or refused because it could not be
    persisted (``error``), from ``apply_durable`` on the loop's thread (or at once when
    nothing is written in the background). ``pending`` counts the sets not yet answered;
    ``wait_written`` waits up to ``timeout_s`` for their write, True once nothing is left to
    write (so ``apply_durable`` has work).
    """

    @property
    def count(self) -> int: ...

    def spec_at(self, index: int) -> ParameterSpec: ...

    def index_of(self, name: str) -> int: ...

    def get(self, name: str) -> float | int: ...

    def request_set(
        self, name: str, value: float, on_done: Callable[[SetCompletion], None]
    ) -> None: ...

    def apply_durable(self) -> int: ...

    @property
    def pending(self) -> int: ...

    def wait_written(self, timeout_s: float) -> bool: ...

    def subscribe(self, callback: Callable[[str, float | int], None]) -> Callable[[], None]: ...
