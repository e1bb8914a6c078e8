"""The commander: arming, flight modes, failsafes, and the setpoint each mode flies.

Modes (ArduCopter numbers): GUIDED (hold, take off, go to targets), LOITER (hold where the
mode was entered), LAND (descend at LAND_SPEED, detect touchdown, disarm), RTL (climb to
RTL_ALT if lower, fly home, land), AUTO (the uploaded mission, run by ``mission``).

AUTO may be entered disarmed on the ground; arming in AUTO then starts the mission on the
arming tick (from item 1 again once a mission has been completed), as ArduCopter does with
AUTO_OPTIONS "allow arming" and "allow take-off without raising throttle" (there is no
throttle stick here). That is what makes a lockstep mission flight deterministic relative to
arming: nothing that a ground station sends after the arming command changes when it starts.

The setpoint never jumps: a reference point moves toward the target at WPNAV_SPEED
horizontally and WPNAV_SPEED_UP / WPNAV_SPEED_DN vertically, and its velocity is handed on as
the setpoint velocity, so the position PD loop and the SMC's height channel follow a smooth
path (as ArduPilot's waypoint navigation does). Everything here runs on vehicle time (the
simulated clock in lockstep); only the ground-station failsafe uses the wall clock, because a
ground station beats on its own clock.

Armed on the ground before a take-off, the motors turn at idle (Ω_min); disarmed they stop.

Plant lost (no fresh state for FS_PLANT_TIMEOUT): motors idle, MAV_STATE_CRITICAL. When a plant
answers again, the vehicle holds where it now is, not where the reference had got to; on the
ground (a plant started again begins at rest) it waits, armed, for a take-off.

Must not import: ``firmware_sim.plant``.
"""

import math
from collections.abc import Callable
from enum import Enum

import numpy as np

from firmware_sim.autopilot.faults import FaultTracker
from firmware_sim.autopilot.mission import MissionRunner, Report
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import FcsimError
from firmware_sim.core.guidance import P_VX, P_X, P_YAW, SETPOINT_SIZE
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.state import S_VZ, S_X, S_YAW, S_Z
from firmware_sim.mavlink import frames
from firmware_sim.mavlink import interface as mavlink
from firmware_sim.mavlink.interface import (
    MODE_AUTO,
    MODE_GUIDED,
    MODE_LAND,
    MODE_LOITER,
    MODE_NAMES,
    MODE_RTL,
    LaterOutcome,
    Outcome,
)
from firmware_sim.mavlink.missions import MissionItem
from firmware_sim.parameters.store import Completion, ParameterStore

TOUCHDOWN_HEIGHT_M = 0.05
TOUCHDOWN_SPEED_M_S = 0.15
TOUCHDOWN_HOLD_US = 1_000_000
"""Height and climb rate must stay under these for this long to count as landed."""
LIFTOFF_HEIGHT_M = 0.2
ARRIVAL_M = 0.01


class Motors(Enum):
    """What the flight loop does with the motors this tick."""

    STOPPED = "stopped"
    IDLE = "idle"
    FLYING = "flying"


class Commander:
    """Arming state, mode and navigation of one vehicle; implements ``VehicleControl``."""

    def __init__(self, store: ParameterStore, home_world: FloatArray, home: frames.Home) -> None:
        self.store = store
        self.home_world = np.asarray(home_world, dtype=np.float64).copy()
        self.home = home
        self.mission: list[MissionItem] = []
        """The mission in force (item 0 is home), kept current by the mission protocol."""
        self.mission_current = 1
        self.mission_report: Report | None = None
        self._runner: MissionRunner | None = None
        self._speed_override: float | None = None
        self.armed = False
        self.arming_listeners: list[Callable[[bool], None]] = []
        """Called with the new state at each arming and disarming, at once: a listener that
        polled ``armed`` once a tick would miss a disarm and re-arm served in one tick (the
        onboard logger's log boundaries)."""
        self.armed_at_us: int | None = None
        """Vehicle time of the last arming (fault start times count from it)."""
        self.faults = FaultTracker()
        """The motor faults of both sources, and the failures injected by command (run-time
        state: ``faults.clear_injected_faults()`` is what a reboot calls)."""
        self.mode = MODE_LOITER
        self.landed = True
        self.plant_connected = False
        self.critical = False
        self.messages: list[tuple[int, str]] = []
        """STATUSTEXT (severity, text) for the ground stations, taken by the flight loop."""
        self._position = self.home_world.copy()  # the moving reference point
        self._velocity = np.zeros(3)
        self._target = self.home_world.copy()
        self._yaw = 0.0
        self._rtl_phase = 0
        self._low_since_us: int | None = None
        self._time_us = 0
        self._state = np.zeros(12)
        self._gcs_failsafe = False
        self._mission_landing = False
        self._mission_return = False
        self.reboot_requested = False
        """Set by an accepted reboot: the flight loop ends after this tick and the autopilot
        boots again in place (``firmware_sim.autopilot.main``)."""

    # -- VehicleControl ---------------------------------------------------------------------

    def arm(self, force: bool) -> Outcome:
        if self.armed:
            return Outcome(mavlink.RESULT_ACCEPTED)
        if not force:
            if not self.plant_connected:
                return Outcome(mavlink.RESULT_DENIED, "PreArm: plant not connected")
            if self.store.load_warnings:
                problem = self.store.load_warnings[0]
                return Outcome(mavlink.RESULT_DENIED, f"PreArm: bad parameters: {problem}")
            if self.mode not in (MODE_GUIDED, MODE_LOITER, MODE_AUTO):
                return Outcome(
                    mavlink.RESULT_DENIED, f"PreArm: cannot arm in {MODE_NAMES[self.mode]}"
                )
            if self.mode == MODE_AUTO and len(self.mission) < 2:
                return Outcome(mavlink.RESULT_DENIED, "PreArm: AUTO: no mission loaded")
        self.armed = True
        self._tell_arming()
        self.armed_at_us = self._time_us
        self.landed = self._state[S_Z] < LIFTOFF_HEIGHT_M
        self._hold_here()
        self._say(mavlink.SEVERITY_INFO, "Arming motors" + (" (forced)" if force else ""))
        if self.mode == MODE_AUTO:
            # Armed in AUTO, the mission starts on the arming tick (ArduCopter with
            # AUTO_OPTIONS "allow arming" and "take off without raising throttle"): the flight
            # then depends on the arming time alone, not on when a later command arrives.
            done = self._runner is not None and self._runner.finished
            return self.start_mission(1 if done else self.mission_current)
        return Outcome(mavlink.RESULT_ACCEPTED)

    def disarm(self, force: bool) -> Outcome:
        if not self.armed:
            return Outcome(mavlink.RESULT_ACCEPTED)
        if not self.landed and not force:
            return Outcome(mavlink.RESULT_DENIED, "Disarm refused: flying (force: 21196)")
        self._disarm("Disarming motors")
        return Outcome(mavlink.RESULT_ACCEPTED)

    def reboot(self, force: bool) -> Outcome:
        if self.armed and not force:
            return Outcome(mavlink.RESULT_DENIED, "Reboot refused: armed (disarm first)")
        self.reboot_requested = True
        self._say(mavlink.SEVERITY_INFO, "Rebooting" + (" (forced, armed)" if self.armed else ""))
        return Outcome(mavlink.RESULT_ACCEPTED)

    def set_mode(self, mode: int) -> Outcome:
        if mode not in MODE_NAMES:
            return Outcome(mavlink.RESULT_UNSUPPORTED, f"mode {mode} does not exist here")
        if mode == MODE_AUTO:
            return self.start_mission(self.mission_current, on_mode_change=True)

        self._runner = None
        self._speed_override = None
        self._mission_landing = self._mission_return = False
        self.mode = mode
        self._rtl_phase = 0
        self._low_since_us = None
        if mode in (MODE_GUIDED, MODE_LOITER):
            self._hold_here()
        self._say(mavlink.SEVERITY_INFO, f"Mode {MODE_NAMES[mode]}")
        return Outcome(mavlink.RESULT_ACCEPTED)

    def jump_to(self, seq: int) -> None:
        """The current mission item is now ``seq``: AUTO flies on from there."""
        self.mission_current = seq
        if self._runner is not None and self.mode == MODE_AUTO:
            self.start_mission(seq)

    def start_mission(self, first: int, on_mode_change: bool = False) -> Outcome:
        """AUTO from item ``first``. Armed, the mission starts now. Disarmed, MISSION_START
        is refused, while a mode change to AUTO (``on_mode_change``) is accepted and the
        mission starts when the vehicle arms (as ArduCopter does on the ground)."""
        if len(self.mission) < 2:
            return Outcome(mavlink.RESULT_DENIED, "AUTO: no mission loaded")
        if self.mission_report is None:
            return Outcome(mavlink.RESULT_FAILED, "AUTO: no mission endpoint")
        if not self.armed:
            if not on_mode_change:
                return Outcome(mavlink.RESULT_DENIED, "AUTO: arm first")
            self._speed_override = None
            self.mode = MODE_AUTO
            self.mission_current = first
            self._say(mavlink.SEVERITY_INFO, f"Mode AUTO: item {first} on, from arming")
            return Outcome(mavlink.RESULT_ACCEPTED)
        self.mode = MODE_AUTO
        self._mission_landing = self._mission_return = False
        self._rtl_phase = 0
        self._low_since_us = None
        if not self.landed:
            self._hold_here()
        self._runner = MissionRunner(
            self.mission, self.home, self.home_world, self, self.mission_report, first
        )
        self._say(mavlink.SEVERITY_INFO, f"Mode AUTO from item {first}")
        return Outcome(mavlink.RESULT_ACCEPTED)

    def takeoff(self, altitude_m: float) -> Outcome:
        if self.mode != MODE_GUIDED:
            return Outcome(mavlink.RESULT_DENIED, "takeoff needs GUIDED")
        if not self.armed:
            return Outcome(mavlink.RESULT_DENIED, "takeoff needs the vehicle armed")
        if not self.landed:
            return Outcome(mavlink.RESULT_TEMPORARILY_REJECTED, "already flying")
        self.landed = False
        self._position = self._state[S_X : S_X + 3].copy()
        self._target = self._position.copy()
        self._target[2] = self.home_world[2] + altitude_m
        self._say(mavlink.SEVERITY_INFO, f"Takeoff to {altitude_m:g} m")
        return Outcome(mavlink.RESULT_ACCEPTED)

    def goto(self, position: FloatArray, yaw: float | None) -> Outcome:
        if self.mode != MODE_GUIDED:
            return Outcome(mavlink.RESULT_DENIED, "position targets need GUIDED")
        if not self.armed or self.landed:
            return Outcome(mavlink.RESULT_DENIED, "position targets need the vehicle flying")
        self._target = np.asarray(position, dtype=np.float64).copy()
        if yaw is not None:
            self._yaw = yaw
        return Outcome(mavlink.RESULT_ACCEPTED)

    def inject_failure(self, unit: int, kind: int, instance: int) -> Outcome:
        """MAV_CMD_INJECT_FAILURE for motors: OFF switches motor ``instance`` (0: all) off, OK
        undoes that. Run-time state, held by :attr:`faults` and never written to the parameter
        file, so a restart clears it (as in PX4); faults set through the FLT_* parameters are
        another source, which persists. OFF needs FAULT_ENABLE 1; OK is always allowed
        (healing, as ``gcs fault clear`` is). The plant gets the new schedule at the next tick
        boundary."""
        if kind == mavlink.FAILURE_OFF and not int(self.store.get("FAULT_ENABLE")):
            return Outcome(mavlink.RESULT_DENIED, "fault injection disabled (FAULT_ENABLE 0)")
        if unit != mavlink.FAILURE_UNIT_MOTOR:
            return Outcome(mavlink.RESULT_UNSUPPORTED, f"failure unit {unit}: motors only")
        if kind not in (mavlink.FAILURE_OK, mavlink.FAILURE_OFF):
            return Outcome(mavlink.RESULT_UNSUPPORTED, f"failure type {kind}: OK and OFF only")
        if not 0 <= instance <= MOTOR_COUNT:
            return Outcome(
                mavlink.RESULT_DENIED, f"motor {instance} is not 0 (all) or 1..{MOTOR_COUNT}"
            )
        motors = range(1, MOTOR_COUNT + 1) if instance == 0 else [instance]
        if kind == mavlink.FAILURE_OFF:
            self.faults.switch_off(motors)
        else:
            self.faults.restore(motors)
        return Outcome(mavlink.RESULT_ACCEPTED)

    def reset_parameters(self) -> Outcome | LaterOutcome:
        if self.armed:
            return Outcome(mavlink.RESULT_DENIED, "parameters can be reset only disarmed")
        later = LaterOutcome()

        def done(completion: Completion) -> None:
            if completion.error is not None:
                later.resolve(Outcome(mavlink.RESULT_FAILED, str(completion.error)))
                return
            self._say(mavlink.SEVERITY_INFO, "Parameters reset to defaults")
            later.resolve(Outcome(mavlink.RESULT_ACCEPTED))

        self.store.request_reset(done)
        return later.settled()

    # -- each tick --------------------------------------------------------------------------

    @property
    def system_status(self) -> int:
        """MAV_STATE for the heartbeat."""
        if not self.plant_connected and self._time_us == 0:
            return mavlink.STATE_BOOT
        if self.critical or self._gcs_failsafe:
            return mavlink.STATE_CRITICAL
        return mavlink.STATE_ACTIVE if self.armed else mavlink.STATE_STANDBY

    def plant_link(self, connected: bool) -> None:
        """Report whether the plant's state is fresh; losing it is a failsafe."""
        if connected == self.plant_connected:
            return
        self.plant_connected = connected
        if connected and self.critical:
            self.critical = False
            # The vehicle is not where the reference was: a plant started again begins at
            # rest on the ground, a resumed one has fallen with its motors idle. Flying on
            # from the old reference would be a step of metres; hold where it is instead,
            # and on the ground wait, armed, for a take-off.
            self._hold_here()
            if self.armed and self._state[S_Z] - self.home_world[2] < LIFTOFF_HEIGHT_M:
                self.landed = True
                self._runner = None
                self._say(mavlink.SEVERITY_NOTICE, "Plant link restored: on the ground")
            else:
                self._say(mavlink.SEVERITY_NOTICE, "Plant link restored")
        elif not connected and self._time_us > 0:
            self.critical = True
            self._say(mavlink.SEVERITY_CRITICAL, "Failsafe: plant state lost, motors idle")

    def ground_station(self, silent_s: float | None) -> None:
        """Apply the ground-station failsafe given how long no GCS heartbeat arrived."""
        timeout = float(self.store.get("FS_GCS_TIMEOUT"))
        action = int(self.store.get("FS_GCS_ENABLE"))
        lost = silent_s is not None and silent_s > timeout
        if lost and not self._gcs_failsafe and self.armed and not self.landed and action:
            self._gcs_failsafe = True
            mode = MODE_RTL if action == 1 else MODE_LAND
            self.set_mode(mode)
            self._say(mavlink.SEVERITY_CRITICAL, f"Failsafe: GCS lost, {MODE_NAMES[mode]}")
        elif not lost and self._gcs_failsafe:
            self._gcs_failsafe = False
            self._say(mavlink.SEVERITY_NOTICE, "GCS link restored")

    def update(self, time_us: int, state: FloatArray, setpoint_out: FloatArray) -> Motors:
        """Advance navigation to ``time_us`` given the vehicle ``state`` (12,); fills the
        setpoint (10,) and says what to do with the motors."""
        dt = max(0, time_us - self._time_us) / 1e6
        self._time_us = time_us
        self._state = state
        if not self.armed:
            self._fill(setpoint_out, state[S_X : S_X + 3], np.zeros(3))
            return Motors.STOPPED
        if self.critical:
            self._fill(setpoint_out, state[S_X : S_X + 3], np.zeros(3))
            return Motors.IDLE
        if self._runner is not None:
            self._runner.step(time_us)
            if self._runner is not None and self._runner.finished:
                self._runner = None
                if not self.landed:
                    self.set_mode(MODE_LOITER)  # a mission that ends in the air holds there
        if self._landing:
            self._descend(time_us, state)
        elif self._returning:
            self._return(state)
        if self.landed:
            self._fill(setpoint_out, state[S_X : S_X + 3], np.zeros(3))
            return Motors.IDLE if self.armed else Motors.STOPPED
        self._advance(dt)
        self._fill(setpoint_out, self._position, self._velocity)
        return Motors.FLYING

    # -- internals --------------------------------------------------------------------------

    @property
    def _returning(self) -> bool:
        return self.mode == MODE_RTL or (self.mode == MODE_AUTO and self._mission_return)

    @property
    def _landing(self) -> bool:
        return (
            self.mode == MODE_LAND
            or (self.mode == MODE_AUTO and self._mission_landing)
            or (self._returning and self._rtl_phase == 2)
        )

    # -- mission.Navigation -------------------------------------------------------------------

    def reference(self) -> FloatArray:
        return self._position.copy()

    def vehicle_position(self) -> FloatArray:
        return self._state[S_X : S_X + 3].copy()

    def fly_to(self, target: FloatArray) -> None:
        self._target = np.asarray(target, dtype=np.float64).copy()

    def arrived(self) -> bool:
        return bool(np.linalg.norm(self._target - self._position) < ARRIVAL_M)

    def is_landed(self) -> bool:
        return self.landed

    def start_takeoff(self, altitude_world: float) -> None:
        self.landed = False
        self._position = self._state[S_X : S_X + 3].copy()
        self._target = self._position.copy()
        self._target[2] = altitude_world

    def start_landing(self) -> None:
        self._mission_landing = True

    def start_return(self) -> None:
        self._mission_return = True
        self._rtl_phase = 0

    def set_speed(self, speed_m_s: float | None) -> None:
        self._speed_override = speed_m_s

    def set_parameter(self, index: int, value: float) -> None:
        """DO_SET_PARAMETER: takes effect once persisted (at once in lockstep, where the store
        writes on the loop's thread; a write later in realtime)."""
        name = self.store.spec_at(index).name

        def done(completion: Completion) -> None:
            if completion.error is not None:
                self._say(mavlink.SEVERITY_WARNING, f"Mission: {completion.error}")

        try:
            self.store.request_set(name, value, done)
        except FcsimError as error:
            self._say(mavlink.SEVERITY_WARNING, f"Mission: {error}")

    def acceptance_radius(self) -> float:
        return float(self.store.get("WPNAV_RADIUS"))

    def _advance(self, dt: float) -> None:
        """Move the reference point toward the target along the straight line to it, at
        WPNAV_SPEED horizontally unless the climb or descent rate limit (WPNAV_SPEED_UP,
        WPNAV_SPEED_DN, LAND_SPEED) is the slower, as ArduPilot's waypoint navigation does: a
        leg that climbs a little climbs steadily all along, so a dense waypoint list of a
        helix gives a smooth climb rate, not a staircase of climbs at the vertical limit."""
        offset = self._target - self._position
        horizontal = math.hypot(offset[0], offset[1])
        speed_xy = self._speed_override or float(self.store.get("WPNAV_SPEED"))
        if offset[2] > 0:
            speed_z = float(self.store.get("WPNAV_SPEED_UP"))
        elif self._landing:
            speed_z = float(self.store.get("LAND_SPEED"))
        else:
            speed_z = float(self.store.get("WPNAV_SPEED_DN"))
        velocity = np.zeros(3)
        if dt > 0 and (horizontal > ARRIVAL_M * 1e-3 or offset[2] != 0):
            # The time the leg's rest takes at the slower of the two limits.
            needed = max(horizontal / speed_xy, abs(offset[2]) / speed_z)
            velocity = offset * min(1.0, dt / needed) / dt
            if horizontal <= ARRIVAL_M * 1e-3:
                velocity[0:2] = 0.0
        self._position = self._position + velocity * dt
        self._velocity = velocity

    def _fill(self, setpoint: FloatArray, position: FloatArray, velocity: FloatArray) -> None:
        for i in range(SETPOINT_SIZE):
            setpoint[i] = 0.0
        setpoint[P_X : P_X + 3] = position
        setpoint[P_VX : P_VX + 3] = velocity
        setpoint[P_YAW] = self._yaw

    def _hold_here(self) -> None:
        self._position = self._state[S_X : S_X + 3].copy()
        self._target = self._position.copy()
        self._velocity = np.zeros(3)
        self._yaw = float(self._state[S_YAW])

    def _descend(self, time_us: int, state: FloatArray) -> None:
        if self.landed:
            return
        self._target = self._position.copy()
        self._target[2] = self.home_world[2] - 10.0  # through the ground: keep descending
        height = state[S_Z] - self.home_world[2]
        if height < TOUCHDOWN_HEIGHT_M and abs(state[S_VZ]) < TOUCHDOWN_SPEED_M_S:
            if self._low_since_us is None:
                self._low_since_us = time_us
            elif time_us - self._low_since_us >= TOUCHDOWN_HOLD_US:
                self.landed = True
                if self._runner is not None:
                    self._runner.step(time_us)  # the landing item is reached on touchdown
                self._disarm("Landed: disarming")
        else:
            self._low_since_us = None

    def _return(self, state: FloatArray) -> None:
        altitude = max(float(self.store.get("RTL_ALT")) + self.home_world[2], state[S_Z])
        if self._rtl_phase == 0:
            self._target = np.array([state[S_X], state[S_X + 1], altitude])
            self._rtl_phase = 1
        elif self._rtl_phase == 1 and np.linalg.norm(self._position - self._target) < ARRIVAL_M:
            if math.hypot(*(self._target[0:2] - self.home_world[0:2])) > ARRIVAL_M:
                self._target = np.array([self.home_world[0], self.home_world[1], self._target[2]])
            elif math.hypot(*(state[S_X : S_X + 2] - self.home_world[0:2])) <= float(
                self.store.get("WPNAV_RADIUS")
            ):
                # Descend once the vehicle, not only its reference point, is over home: the
                # position loop trails a moving reference by k_d·v/k_p.
                self._rtl_phase = 2

    def _disarm(self, text: str) -> None:
        self.armed = False
        self._tell_arming()
        self._gcs_failsafe = False
        self._say(mavlink.SEVERITY_INFO, text)

    def _tell_arming(self) -> None:
        for listener in self.arming_listeners:
            listener(self.armed)

    def _say(self, severity: int, text: str) -> None:
        self.messages.append((severity, text))  # logged when the endpoint sends it
