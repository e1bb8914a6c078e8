"""Glue between the flight loop and the MAVLink endpoint: builds the vehicle's view each tick,
lets the endpoint serve the ground stations, and applies the failsafes that depend on them.

Must not import: ``firmware_sim.plant``.
"""

import numpy as np

from firmware_sim.autopilot.commander import Commander
from firmware_sim.autopilot.flight import FlightLoop
from firmware_sim.autopilot.logger import OnboardLogger
from firmware_sim.autopilot.plant_link import PlantSample, PlantTimeoutError
from firmware_sim.core.arrays import FloatArray
from firmware_sim.mavlink import interface as mavlink
from firmware_sim.mavlink.interface import (
    MODE_GUIDED,
    MODE_NAMES,
    LaterOutcome,
    Outcome,
    VehicleView,
)
from firmware_sim.mavlink.server import MavlinkServer

SCRIPTED = "scripted flight (--trajectory): ground-station commands are disabled"


class ScriptedControl:
    """The vehicle's answers while it flies a scripted reference: it reports, it obeys no one."""

    def __init__(self) -> None:
        self.armed = True
        self.mode = MODE_GUIDED
        self.landed = False
        self.plant_connected = True
        self.system_status = mavlink.STATE_ACTIVE
        self.messages: list[tuple[int, str]] = []
        self.reboot_requested = False

    def arm(self, force: bool) -> Outcome:
        return Outcome(mavlink.RESULT_DENIED, SCRIPTED)

    def disarm(self, force: bool) -> Outcome:
        return Outcome(mavlink.RESULT_DENIED, SCRIPTED)

    def set_mode(self, mode: int) -> Outcome:
        return Outcome(mavlink.RESULT_DENIED, SCRIPTED)

    def takeoff(self, altitude_m: float) -> Outcome:
        return Outcome(mavlink.RESULT_DENIED, SCRIPTED)

    def goto(self, position: FloatArray, yaw: float | None) -> Outcome:
        return Outcome(mavlink.RESULT_DENIED, SCRIPTED)

    def reset_parameters(self) -> Outcome | LaterOutcome:
        return Outcome(mavlink.RESULT_DENIED, SCRIPTED)

    def start_mission(self, first: int) -> Outcome:
        return Outcome(mavlink.RESULT_DENIED, SCRIPTED)

    def inject_failure(self, unit: int, kind: int, instance: int) -> Outcome:
        return Outcome(mavlink.RESULT_DENIED, SCRIPTED)

    def reboot(self, force: bool) -> Outcome:
        return Outcome(mavlink.RESULT_DENIED, SCRIPTED)

    def plant_link(self, connected: bool) -> None:
        self.plant_connected = connected

    def ground_station(self, silent_s: float | None) -> None:
        """No failsafe in a scripted flight."""


class GroundStations:
    """The flight loop's tick observer when a MAVLink endpoint is open."""

    def __init__(
        self,
        server: MavlinkServer,
        vehicle: Commander | ScriptedControl,
        home: tuple[float, float, float],
        home_world: FloatArray,
        logger: OnboardLogger | None = None,
    ) -> None:
        self.server = server
        self.vehicle = vehicle
        self.home = home
        self.home_world = np.asarray(home_world, dtype=np.float64)
        self._plant_was_lost = False
        self.logger = logger
        if logger is not None:
            server.text_listeners.append(lambda severity, text: logger.statustext(text))
            if isinstance(vehicle, Commander):
                vehicle.arming_listeners.append(logger.armed)

    def on_tick(
        self, loop: FlightLoop, sample: PlantSample, time_us: int, plant_fresh: bool
    ) -> None:
        self.vehicle.plant_link(plant_fresh)
        view = VehicleView(
            time_us=time_us,
            state=sample.state,
            setpoint=loop.setpoint,
            control=loop.control,
            plant_output=sample.plant_output,
            armed=self.vehicle.armed,
            mode=self.vehicle.mode,
            system_status=self.vehicle.system_status,
            landed=self.vehicle.landed,
            plant_connected=self.vehicle.plant_connected,
            home=self.home,
            home_world=self.home_world,
            active_faults=sample.active_faults,
            injected_off=(
                self.vehicle.faults.injected if isinstance(self.vehicle, Commander) else ()
            ),
            tick_jitter_us=loop.tick_jitter_us,
            overruns=loop.overruns,
            logging_healthy=None if self.logger is None else self.logger.healthy,
            log_lost_bytes=0 if self.logger is None else self.logger.lost_bytes,
            ftc_output=loop.ftc_output,
        )
        self.server.service(view)
        self.vehicle.ground_station(self.server.gcs_silent_s())
        if isinstance(self.vehicle, Commander):
            self._apply_faults(loop, time_us)
        for severity, text in self.vehicle.messages:
            self.server.statustext(severity, text)
        self.vehicle.messages.clear()
        for text in loop.announcements:  # a detected fault: critical, as a motor lost is
            self.server.statustext(mavlink.SEVERITY_CRITICAL, text)
        loop.announcements.clear()
        if self.logger is not None:
            mode = self.vehicle.mode
            self.logger.mode(mode, MODE_NAMES.get(mode, str(mode)))
            for text in self.logger.messages:
                self.server.statustext(mavlink.SEVERITY_WARNING, text)
            self.logger.messages.clear()

    def _apply_faults(self, loop: FlightLoop, time_us: int) -> None:
        """Hand the plant a new fault schedule when the fault parameters, the failures
        injected by command or arming changed; announce what the plant acknowledged. Not while
        the plant is lost (its answer would never come, and waiting for it would stall the
        loop): a change waits, and the whole schedule is handed again when a plant answers
        again, which may be a new one that has none."""
        assert isinstance(self.vehicle, Commander)
        if not self.vehicle.plant_connected:
            self._plant_was_lost = True
            return
        if self._plant_was_lost:
            self._plant_was_lost = False
            self.vehicle.faults.resend()  # forget what the lost plant had: send it all again
        armed_at = self.vehicle.armed_at_us
        schedule = self.vehicle.faults.update(loop.store.snapshot(), armed_at, time_us)
        if schedule is None:
            return
        try:
            applied = loop.link.send_faults(schedule.vector)
        except PlantTimeoutError as error:
            # Lost in the staleness window, before plant_connected said so: the same as above.
            self._plant_was_lost = True
            self.server.statustext(
                mavlink.SEVERITY_WARNING, f"Fault schedule not applied, handed again later: {error}"
            )
            return
        if self.logger is not None:
            self.logger.faults_scheduled(schedule.specs)
        self.server.statustext(
            mavlink.SEVERITY_WARNING, f"{schedule.describe()} (plant ack #{applied.sequence})"
        )


class MissionEvents:
    """Mission progress from the commander's runner to every ground station."""

    def __init__(
        self, server: MavlinkServer, vehicle: "Commander", logger: OnboardLogger | None = None
    ) -> None:
        self.server = server
        self.vehicle = vehicle
        self.logger = logger
        server.missions.on_set_current = vehicle.jump_to

    def current(self, seq: int) -> None:
        self.server.missions.set_current(seq)
        if isinstance(self.vehicle, Commander):
            self.vehicle.mission_current = seq
            mission = self.vehicle.mission
            if self.logger is not None and 0 <= seq < len(mission):
                item = mission[seq]
                self.logger.mission_item(
                    seq,
                    len(mission) - 1,
                    item.command,
                    (item.param1, item.param2, item.param3, item.param4),
                    item.x,
                    item.y,
                    item.z,
                    item.frame,
                )

    def reached(self, seq: int) -> None:
        self.server.missions.reached(seq)

    def say(self, text: str) -> None:
        self.server.statustext(mavlink.SEVERITY_INFO, text)
