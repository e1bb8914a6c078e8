"""The fixed-rate flight loop: read the plant state, run the controller tick, send the motors.

In lockstep it waits for the plant's answer to tick n before running tick n+1, and time is the
tick counter; in realtime it ticks on absolute wall-clock deadlines with the newest state the
plant has published. Either way each tick runs the core's ``controller_tick_one`` on the same
setpoint the batch simulation would use, folds the tick into the run's metrics and, when
recording, into the run file.

Must not import: ``firmware_sim.plant``.
"""

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from firmware_sim.autopilot.clock import Clock, Pacer
from firmware_sim.autopilot.plant_link import PlantLink, PlantSample
from firmware_sim.autopilot.recorder import RunRecorder
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.control import CONTROL_OUTPUT_SIZE, O_MOTOR, controller_tick_one
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.faults import FaultSpec, fault_vector
from firmware_sim.core.gains import ControllerGains
from firmware_sim.core.guidance import SETPOINT_SIZE, reference_one
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.model import QuadrotorModel
from firmware_sim.core.sim import fill_record_one, new_metrics, update_metrics_one
from firmware_sim.core.smc import CHANNEL_COUNT, MEMORY_SIZE

log = logging.getLogger("firmware")


@dataclass(frozen=True)
class FlightConfig:
    """Everything a flight needs that is fixed for its whole duration."""

    gains: ControllerGains
    model: QuadrotorModel
    reference_kind: int | None
    """A ``guidance.REF_*`` kind, or None to stay idle on the ground (motors stopped)."""
    reference_params: FloatArray
    faults: tuple[FaultSpec, ...] = ()
    loop_rate_hz: int = 400
    sim_rate_hz: int = 1200
    lockstep: bool = True
    duration_s: float | None = None
    """Simulated seconds in lockstep, wall seconds in realtime; None runs until stopped."""
    settle_s: float = 10.0
    """Position errors count from this time on (the take-off transient is excluded)."""
    wait_method: str = "hybrid"
    plant_timeout_s: float = 2.0
    """Lockstep: how long to wait for the plant's answer to one tick. Realtime: how old the
    newest state may be before the plant counts as lost."""

    def __post_init__(self) -> None:
        if self.loop_rate_hz <= 0 or 1_000_000 % self.loop_rate_hz != 0:
            raise ConfigError(
                f"LOOP_RATE_HZ {self.loop_rate_hz} must divide 1000000 (whole µs per tick)"
            )
        if self.sim_rate_hz % self.loop_rate_hz != 0:
            raise ConfigError(
                f"SIM_RATE_HZ {self.sim_rate_hz} must be a multiple of LOOP_RATE_HZ "
                f"{self.loop_rate_hz}"
            )

    @property
    def period_us(self) -> int:
        """One tick, µs."""
        return 1_000_000 // self.loop_rate_hz

    @property
    def substeps(self) -> int:
        """Plant RK4 steps per tick."""
        return self.sim_rate_hz // self.loop_rate_hz


@dataclass
class FlightSummary:
    """What a flight measured: metrics (``core.sim.MT_*``), ticks, loop punctuality."""

    metrics: FloatArray
    ticks: int
    wall_s: float
    cpu_s: float
    """CPU time of the whole firmware process (all threads) during the flight."""
    start_errors_us: list[int] = field(default_factory=list)
    overruns: int = 0
    skipped: int = 0
    stale_ticks: int = 0
    """Realtime: ticks run without a fresh plant state."""


class FlightLoop:
    """Runs a flight against a connected plant; one instance per flight."""

    def __init__(
        self,
        config: FlightConfig,
        link: PlantLink,
        recorder: RunRecorder | None = None,
    ) -> None:
        self.config = config
        self.link = link
        self.recorder = recorder
        self.clock = Clock(simulated=config.lockstep)
        self.gains = config.gains.to_vector()
        self.model = config.model.to_vector()
        self.dt = 1.0 / config.loop_rate_hz
        self.memory = np.zeros(MEMORY_SIZE)
        self.setpoint = np.zeros(SETPOINT_SIZE)
        self.control = np.zeros(CONTROL_OUTPUT_SIZE)
        self.metrics = new_metrics(1)[0]
        self._scratch = np.empty((9, CHANNEL_COUNT))
        self._idle = np.zeros(MOTOR_COUNT)

    def run(self, should_stop: Callable[[], bool] = lambda: False) -> FlightSummary:
        """Fly until the duration is over or ``should_stop()`` says so."""
        applied = self.link.send_faults(fault_vector(list(self.config.faults)))
        log.info(
            "flight started: %s, %s SMC, fault schedule %d applied by the plant",
            "lockstep" if self.config.lockstep else "realtime",
            self.config.gains.controller,
            applied.sequence,
        )
        if self.config.lockstep:
            return self._run_lockstep(should_stop)
        return self._run_realtime(should_stop)

    def _ticks_limit(self) -> int | None:
        if self.config.duration_s is None:
            return None
        return round(self.config.duration_s * self.config.loop_rate_hz)

    def _run_lockstep(self, should_stop: Callable[[], bool]) -> FlightSummary:
        limit = self._ticks_limit()
        started = time.perf_counter()
        cpu_started = time.process_time()
        sample = self.link.initial_sample()
        tick = 0
        while (limit is None or tick < limit) and not should_stop():
            time_us = tick * self.config.period_us
            self.clock.advance_to(time_us)
            command = self._control(sample, time_us)
            self.link.send_motors(
                tick, time_us, command, armed=self.config.reference_kind is not None
            )
            sample = self.link.receive_state(tick + 1, self.config.plant_timeout_s)
            tick += 1
        return FlightSummary(
            self.metrics, tick, time.perf_counter() - started, time.process_time() - cpu_started
        )

    def _run_realtime(self, should_stop: Callable[[], bool]) -> FlightSummary:
        limit = self._ticks_limit()
        pacer = Pacer(self.config.period_us, self.config.wait_method)
        started = time.perf_counter()
        cpu_started = time.process_time()
        sample = self.link.initial_sample()
        fresh_us = self.clock.now_us()
        stale = 0
        tick = 0
        while (limit is None or tick < limit) and not should_stop():
            pacer.wait()
            time_us = self.clock.now_us()
            newest = self.link.latest_state()
            if newest is not None:
                sample = newest
                fresh_us = time_us
            if time_us - fresh_us > self.config.plant_timeout_s * 1e6:
                stale += 1
                command = self._idle  # plant lost: motors to idle (failsafes come with MAVLink)
            else:
                command = self._control(sample, time_us)
            self.link.send_motors(
                tick, time_us, command, armed=self.config.reference_kind is not None
            )
            tick += 1
        return FlightSummary(
            self.metrics,
            tick,
            time.perf_counter() - started,
            time.process_time() - cpu_started,
            start_errors_us=pacer.stats.start_errors_us,
            overruns=pacer.stats.overruns,
            skipped=pacer.stats.skipped,
            stale_ticks=stale,
        )

    def _control(self, sample: PlantSample, time_us: int) -> FloatArray:
        """One controller tick on ``sample``: returns the motor command (4,) rad/s."""
        time_s = time_us / 1e6
        if self.config.reference_kind is None:
            self.control[:] = 0.0
            command = self._idle
        else:
            reference_one(
                self.config.reference_kind, self.config.reference_params, time_s, self.setpoint
            )
            controller_tick_one(
                sample.state,
                self.setpoint,
                self.gains,
                self.model,
                self.dt,
                self.memory,
                self.control,
                self._scratch,
            )
            update_metrics_one(
                self.metrics,
                time_s,
                self.config.settle_s,
                sample.state,
                self.setpoint,
                self.control,
            )
            command = self.control[O_MOTOR : O_MOTOR + MOTOR_COUNT]
        if self.recorder is not None:
            fill_record_one(
                self.recorder.next_row(time_us),
                time_s,
                sample.state,
                self.setpoint,
                self.control,
                sample.plant_output,
                sample.active_faults,
            )
        return command
