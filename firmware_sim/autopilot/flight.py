"""The fixed-rate flight loop: read the plant state, serve the ground stations, run the
controller tick, send the motors.

In lockstep it waits for the plant's answer to tick n before running tick n+1, and time is the
tick counter (``--speedup`` caps it at N× the wall clock); in realtime it ticks on absolute
wall-clock deadlines with the newest state the plant has published. Each tick:

1. the plant state of this tick (lockstep: the answer to the last command; realtime: the
   newest, with a staleness check that feeds the plant-lost failsafe);
2. if a parameter changed, the whole gain set is rebuilt (with it the bank's fault gain set
   and the fault-tolerance configuration, ``FTC_*``), so the controller sees either the
   old set or the new one, switching at this tick boundary (a change counts once it is
   applied: in realtime, once the parameter store's writer thread has put it in the file and
   the MAVLink endpoint, between two ticks on this thread, has applied it
   (``ParameterStore.apply_durable``; every request comes through the endpoint); in
   lockstep the store writes on this thread while the message is handled, so a change takes
   effect at the tick after the message, whatever the disk's speed, and runs stay
   deterministic);
3. the setpoint source (the commander, or a scripted reference) gives the setpoint and says
   whether the motors are stopped, idle or flying;
4. the core's ``ftc_tick_one`` (the controller's ``controller_tick_one`` with the fault
   estimator beside it and the reconfiguration ``FTC_MODE`` asks for; in passive mode the
   command is bit for bit ``controller_tick_one``'s) and the metrics; the motor command
   goes out; a fault's detection is announced once (``announcements``: STATUSTEXT, and the
   log's MSG) and kept for the summary (``detections``), and so is each other motor the
   estimator isolates later in the flight (the kernel latches its detection: the paper's
   second fault, motor 1 at 40 s after motor 2 at 20 s, shows as a new isolated motor);
   with ``--link-delay-ticks K`` the setpoint source and the controller see the state of K
   ticks ago, and with ``--command-delay-ticks K`` the plant gets the command of K ticks ago,
   through ``core.delay``'s line (the one ``core.sim.simulate`` flies); metrics, run file,
   onboard log and telemetry keep the state as received;
5. then the run-file row and the onboard log's records of the tick (``record``): they read
   what the tick computed and change nothing it uses, so they need not delay the motor
   command, and in lockstep they overlap the plant's integration (the logging cost of a
   tick drops from ~4 % of the tick's wall time to the noise, ``benchmarks/logging_cost``);
6. then, and only then, the MAVLink endpoint reads and answers what arrived and streams what
   is due: its work never delays a motor command, in lockstep it overlaps the plant's
   integration, and what it changes takes effect at the next tick's boundary.

Between ticks, the loop is also the one place that decides when the MAVLink endpoint serves
requests (its :class:`~firmware_sim.autopilot.clock.IdleWork`, ``idle``): in realtime the
pacer's wait for the next deadline waits for MAVLink input instead of sleeping and serves it
as it comes, until ``IDLE_MARGIN_US`` before the deadline; in lockstep, where a tick has no
idle time (the loop blocks on the plant's answer), it serves what arrived during that wait as
soon as the answer is in, before the next tick, for at most ``LOCKSTEP_IDLE_BUDGET_US``. A
request/response transfer (mission items) so advances many steps per tick instead of one.
Everything it changes still lands between two ticks.

Must not import: ``firmware_sim.plant``.
"""

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from firmware_sim.autopilot.clock import KEEP_SAMPLES, Clock, IdleWork, Pacer
from firmware_sim.autopilot.commander import Motors
from firmware_sim.autopilot.logger import OnboardLogger
from firmware_sim.autopilot.plant_link import PlantLink, PlantSample
from firmware_sim.autopilot.recorder import RunRecorder
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.control import CONTROL_OUTPUT_SIZE, O_MOTOR
from firmware_sim.core.delay import check_delay_ticks, delay_one, new_delay_line
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.faults import FaultSpec, fault_vector
from firmware_sim.core.ftc import (
    FM_GAP,
    FM_LINK_LAG,
    FO_ACTIVE_MODE,
    FO_DETECT_TIME,
    FO_DETECTED,
    FO_MOTOR,
    FO_SPEED_LOSS,
    FTC_MEMORY_SIZE,
    FTC_MODES,
    FTC_OUTPUT_SIZE,
    FTC_SCRATCH_SHAPE,
    ftc_tick_one,
    no_estimate_one,
)
from firmware_sim.core.guidance import SETPOINT_SIZE, reference_one
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.model import QuadrotorModel
from firmware_sim.core.sensors import is_noisy, sense_one
from firmware_sim.core.sim import (
    fill_record_one,
    finish_metrics_one,
    new_metrics,
    update_metrics_one,
)
from firmware_sim.core.smc import MEMORY_SIZE
from firmware_sim.parameters.controller import (
    bank_gains,
    controller_gains,
    ftc_configuration,
    sensor_noise_configuration,
)
from firmware_sim.parameters.store import ParameterStore

log = logging.getLogger("firmware")

LOCKSTEP_IDLE_BUDGET_US = 200
"""Lockstep: wall time the MAVLink endpoint may take at a tick boundary beyond its per-tick
service (about half a lockstep tick), so that a flood of requests slows simulated time by at
most that much per tick."""


LOCKSTEP_PACE_BURST_US = 2000
"""Lockstep under ``--speedup``: ticks run back to back until they are this far ahead of the
cap, then the loop waits (``Pacer``'s burst). A wait per tick cost more than the tick on this
VM (a sleeping thread's wake-up): an idle vehicle at ``--speedup 10`` took 53 % of a core for
4000 ticks a second, against 98 % for 22 000 uncapped; in bursts of 2 ms, 33 % (of 10 ms,
30 %)."""


FTC_MODE_NAMES = {number: name for name, number in FTC_MODES.items()}
"""FTC_MODE number → name (``core.ftc.FTC_MODES``)."""
_REACTIONS = {
    "passive": "passive",
    "reallocate": "reallocating",
    "bank": "bank gains",
    "relaxed": "relaxed hover",
}
"""What the vehicle does about a detection, by the mode in force at it."""
ANNOUNCEMENT_CHARS = 64
"""The longest announcement: what the log's MSG record holds (its Z column), so that the log
tells it whole (up to 99 999.99 s of vehicle time)."""


@dataclass(frozen=True)
class FtcDetection:
    """A fault the estimator detected: when, which motor, how much, and what was done."""

    time_s: float
    """Vehicle time of the detection tick."""
    motor: int
    """1-4, or 5 for a drop common to all motors (``core.ftc.FO_MOTOR``)."""
    speed_loss: float
    """Estimated speed loss of that motor, 1 − √η."""
    mode: str
    """The reconfiguration in force at detection (``FTC_MODES``' name)."""

    def describe(self) -> str:
        """The STATUSTEXT: ``FTC: motor 2 fault, speed loss 41% at 20.03 s, reallocating``
        (a drop common to all motors: ``FTC: supply fault, ...``); at most
        ANNOUNCEMENT_CHARS."""
        who = "supply" if self.motor == 5 else f"motor {self.motor}"
        reaction = _REACTIONS.get(self.mode, self.mode)
        return (
            f"FTC: {who} fault, speed loss {self.speed_loss:.0%} at {self.time_s:.2f} s, {reaction}"
        )


class SetpointSource(Protocol):
    """Gives each tick's setpoint and what to do with the motors."""

    def update(self, time_us: int, state: FloatArray, setpoint_out: FloatArray) -> Motors:
        """Fill ``setpoint_out`` (10,) for ``time_us`` given ``state`` (12,)."""


# Read every tick: a module name costs less than an enum class attribute (measured 0.3 µs a
# read on this machine, ``plant.barrier``).
_FLYING, _IDLE, _STOPPED = Motors.FLYING, Motors.IDLE, Motors.STOPPED


class ScriptedReference:
    """A ``core.guidance`` reference flown from t = 0, armed throughout (the paper's runs)."""

    def __init__(self, kind: int, params: FloatArray) -> None:
        self.kind = kind
        self.params = params

    def update(self, time_us: int, state: FloatArray, setpoint_out: FloatArray) -> Motors:
        reference_one(self.kind, self.params, time_us / 1e6, setpoint_out)
        return _FLYING


class TickObserver(Protocol):
    """Called once per tick, after the motor command went out: the MAVLink endpoint and the
    failsafes that depend on it."""

    def on_tick(
        self, loop: "FlightLoop", sample: PlantSample, time_us: int, plant_fresh: bool
    ) -> None:
        """See the tick's state; may change parameters, modes and setpoints."""


@dataclass(frozen=True)
class FlightConfig:
    """Everything a flight needs that is fixed for its whole duration."""

    model: QuadrotorModel
    faults: tuple[FaultSpec, ...] = ()
    loop_rate_hz: int = 400
    sim_rate_hz: int = 1200
    lockstep: bool = True
    duration_s: float | None = None
    """Simulated seconds in lockstep, wall seconds in realtime; None runs until stopped."""
    speedup: float | None = None
    """Lockstep: at most this many simulated seconds per wall second; None: as fast as it goes."""
    settle_s: float = 10.0
    """Position errors count from this time on (the take-off transient is excluded)."""
    wait_method: str = "hybrid"
    plant_timeout_s: float = 2.0
    """Lockstep: how long to wait for the plant's answer to one tick."""
    first_answer_timeout_s: float = 60.0
    """Lockstep: how long to wait for the answer to the first tick, which alone may be slow on
    a loaded machine (the first message on a fresh zenoh route, the plant's first step on
    cold caches); it is not a plant lost in flight, which ``plant_timeout_s`` detects."""
    plant_stale_s: float = 0.5
    """Realtime: how old the newest state may be before the plant counts as lost."""
    state_delay_ticks: int = 0
    """The controller sees the plant's state this many ticks late (``core.delay``)."""
    command_delay_ticks: int = 0
    """The plant gets each motor command this many ticks late (``core.delay``)."""
    bank_gains: Mapping[str, float] = field(default_factory=dict)
    """FTC_MODE bank: the controller-gain parameters (``SMC_*``, ``CSMC_*``) of the set
    flown after a detected fault, over the flown ones (``--ftc-bank-gains``; empty: the
    flown set). Not parameters: 36 of them would double the gain table."""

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
        if self.speedup is not None and not self.speedup > 0:
            raise ConfigError(f"speedup {self.speedup} must be positive")
        check_delay_ticks(self.state_delay_ticks, "--link-delay-ticks")
        check_delay_ticks(self.command_delay_ticks, "--command-delay-ticks")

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
    tick_wall_us: list[int] = field(default_factory=list)
    """Lockstep: the wall time of each tick after the first (its start to the next one's), in
    µs, the first ``clock.KEEP_SAMPLES``: how steady the loop ran, beside its average speed."""
    overruns: int = 0
    skipped: int = 0
    stale_ticks: int = 0
    """Realtime: ticks run without a fresh plant state."""
    ftc_mode: int = 0
    """FTC_MODE at the end of the flight."""
    detections: list[FtcDetection] = field(default_factory=list)
    """Every fault detection of the flight (one per flight from arming, at most)."""


def finished_metrics(metrics: FloatArray) -> FloatArray:
    """A copy of a flight's folded metrics with their flags and thrust tilt derived
    (``core.sim.finish_metrics_one``)."""
    finished = metrics.copy()
    finish_metrics_one(finished)
    return finished


def link_lag(tick: int, command_frame: int | None) -> int:
    """Realtime: the ticks by which the command the plant's step integrated (its frame
    ``command_frame``, mod 2**32, as the plant names it) is older than the command of the tick
    before ``tick``, the one the estimator pairs a transition with in lockstep. A command that
    reached the plant after its step, or a state that reached the loop a tick late, lag it by
    one. 0 where the plant names none (a plant older than wire 1.2): the lockstep pairing."""
    if command_frame is None:
        return 0
    return (tick - 1 - command_frame) % (1 << 32)


class FlightLoop:
    """Runs a flight against a connected plant; one instance per flight."""

    def __init__(
        self,
        config: FlightConfig,
        link: PlantLink,
        store: ParameterStore,
        source: SetpointSource,
        observer: TickObserver | None = None,
        recorder: RunRecorder | None = None,
        logger: OnboardLogger | None = None,
        idle: IdleWork | None = None,
    ) -> None:
        self.config = config
        self.link = link
        self.store = store
        self.source = source
        self.observer = observer
        self.idle = idle
        self.recorder = recorder
        self.logger = logger
        self.clock = Clock(simulated=config.lockstep)
        self.model = config.model.to_vector()
        self.dt = 1.0 / config.loop_rate_hz
        self.memory = np.zeros(MEMORY_SIZE)
        self.setpoint = np.zeros(SETPOINT_SIZE)
        self.control = np.zeros(CONTROL_OUTPUT_SIZE)
        self.metrics = new_metrics(1)[0]
        self.tick_jitter_us = 0
        self.tick_duration_us = 0.0
        """The controller's part of the last tick (setpoint, control law, metrics), µs."""
        self.overruns = 0
        self.motors = Motors.STOPPED
        self._gains_version = -1
        self.gains = np.zeros(0)
        self.fault_gains = np.zeros(0)
        """The bank's gain set after a detected fault (``FlightConfig.bank_gains``)."""
        self.ftc_config = np.zeros(0)
        self.ftc_memory = np.zeros(FTC_MEMORY_SIZE)
        """The estimator's memory, zeroed with the controller's whenever not flying."""
        self.ftc_output = np.empty(FTC_OUTPUT_SIZE)
        no_estimate_one(self.ftc_output)
        self.detections: list[FtcDetection] = []
        self.announcements: list[str] = []
        """Detections to tell (STATUSTEXT), taken by the tick observer."""
        self._isolated: set[int] = set()
        """Motors (1-4, 5 for all) announced in this flight."""
        self._scratch = np.empty(FTC_SCRATCH_SHAPE)
        self._stopped = np.zeros(MOTOR_COUNT)
        self._idle = np.full(MOTOR_COUNT, config.model.motor_speed_min)
        self._ticks = 0
        """Ticks run so far: the index of the delay lines' rows."""
        self._state_line = np.zeros((0, 0))
        """(K, 12) state delay line, filled with the first sample's state at tick 0."""
        stopped = np.zeros((1, MOTOR_COUNT))
        self._command_line = new_delay_line(stopped, config.command_delay_ticks)[0]
        """(K, 4) command delay line, filled with stopped motors."""
        self._sent_command = np.zeros(MOTOR_COUNT)
        self.sensor_noise = np.zeros(0)
        """``core.sensors`` configuration from SIM_SEED and SIM_NOISE_*."""
        self._noisy = False
        self._flight_ticks = 0
        """Ticks since the motors last stood stopped (since arming): the noise's counter, so
        that a flight's noise is the same whenever it is armed."""
        self.state_gap = False
        """Realtime: this tick's state is not the plant's state one loop period after the
        previous tick's (set by the loop before each tick; ``ftc.FM_GAP``). Lockstep: never."""
        self.link_lag = 0
        """Realtime: ticks by which the command the plant's step integrated into this tick's
        state is older than the tick before's (set by the loop before each tick;
        ``link_lag``, ``ftc.FM_LINK_LAG``). Lockstep: 0."""
        self._warm_up()

    def _warm_up(self) -> None:
        """Run the tick's kernels once on scratch copies: on a cold compile cache that takes
        seconds, which must not happen inside the first lockstep tick (the plant would wait)."""
        state = np.zeros(12)
        state[2] = 1.0
        setpoint = self.setpoint.copy()
        reference_one(0, np.zeros(8), 0.0, setpoint)
        self._rebuild_gains()
        control = self.control.copy()
        output = self.ftc_output.copy()
        ftc_tick_one(
            state, setpoint, self.gains, self.fault_gains, self.ftc_config, self.model,
            self.dt, 0.0, self.memory.copy(), self.ftc_memory.copy(), control, output,
            self._scratch,
        )  # fmt: skip
        update_metrics_one(new_metrics(1)[0], 0.0, 0.0, state, setpoint, control)
        delay_one(np.zeros((1, 12)), 1, 0, state, np.zeros(12))
        sense_one(self.sensor_noise, 0, state, np.zeros(12))
        fill_record_one(np.zeros(72), 0.0, state, setpoint, control, np.zeros(9), np.zeros(9))

    def _rebuild_gains(self) -> None:
        """The gain sets and the FTC configuration from the store's parameters now."""
        values = self.store.snapshot()
        self._gains_version = values.version
        self.gains = controller_gains(values).to_vector()
        self.fault_gains = bank_gains(values, self.config.bank_gains).to_vector()
        delay = self.config.state_delay_ticks + self.config.command_delay_ticks
        self.ftc_config = ftc_configuration(values, loop_delay_ticks=delay, model=self.model)
        self.sensor_noise = sensor_noise_configuration(values)
        self._noisy = bool(is_noisy(self.sensor_noise))

    def run(self, should_stop: Callable[[], bool] = lambda: False) -> FlightSummary:
        """Fly until the duration is over or ``should_stop()`` says so."""
        applied = self.link.send_faults(fault_vector(list(self.config.faults)))
        if self.logger is not None and self.config.faults:
            self.logger.faults_scheduled(list(self.config.faults))
        log.info(
            "flight started: %s, fault schedule %d applied by the plant",
            "lockstep" if self.config.lockstep else "realtime",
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
        pacer = None
        if self.config.speedup is not None:
            period_us = max(1, round(self.config.period_us / self.config.speedup))
            pacer = Pacer(period_us, "sleep", burst_us=LOCKSTEP_PACE_BURST_US)
        started = time.perf_counter()
        cpu_started = time.process_time()
        sample = self.link.initial_sample()
        tick = 0
        timeout_s = max(self.config.plant_timeout_s, self.config.first_answer_timeout_s)
        tick_wall_us: list[int] = []
        clock_ns = time.perf_counter_ns
        tick_started_ns = 0
        while (limit is None or tick < limit) and not should_stop():
            now_ns = clock_ns()
            if tick > 1 and len(tick_wall_us) < KEEP_SAMPLES:  # tick 0 waited for the plant
                tick_wall_us.append((now_ns - tick_started_ns) // 1000)
            tick_started_ns = now_ns
            time_us = tick * self.config.period_us
            self.clock.advance_to(time_us)
            command = self.tick(sample, time_us, plant_fresh=True)
            self.link.send_motors(tick, time_us, command, armed=self.motors is not _STOPPED)
            self.record(sample, time_us, plant_fresh=True)
            if self.observer is not None:
                self.observer.on_tick(self, sample, time_us, True)
            else:
                self._log_announcements()
            sample = self.link.receive_state(tick + 1, timeout_s)
            if tick == 0:
                log.info(
                    "the plant answered the first tick after %.0f ms; from now on it must "
                    "answer within %g s",
                    (time.perf_counter() - started) * 1e3,
                    self.config.plant_timeout_s,
                )
                timeout_s = self.config.plant_timeout_s
            tick += 1
            if self.idle is not None:
                self.idle.serve_idle(time.monotonic_ns() + LOCKSTEP_IDLE_BUDGET_US * 1000)
            if pacer is not None:
                pacer.wait(self.idle)
        return FlightSummary(
            finished_metrics(self.metrics),
            tick,
            time.perf_counter() - started,
            time.process_time() - cpu_started,
            tick_wall_us=tick_wall_us,
            ftc_mode=int(self.store.get("FTC_MODE")),
            detections=list(self.detections),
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
            self.tick_jitter_us = pacer.wait(self.idle)
            self.overruns = pacer.stats.overruns
            time_us = self.clock.now_us()
            newest = self.link.latest_state()
            # The estimator pairs a state with the one a tick before: only the plant's next
            # state, one period on, makes that pair (not a repeat, a skip, a late sample).
            self.state_gap = newest is None or not (
                newest.frame == sample.frame + 1
                and newest.time_us - sample.time_us == self.config.period_us
            )
            if newest is not None:
                self.link_lag = link_lag(tick, newest.command_frame)
                sample = newest
                fresh_us = time_us
            fresh = time_us - fresh_us <= self.config.plant_stale_s * 1e6
            stale += 0 if fresh else 1
            command = self.tick(sample, time_us, plant_fresh=fresh)
            self.link.send_motors(tick, time_us, command, armed=self.motors is not _STOPPED)
            self.record(sample, time_us, plant_fresh=fresh)
            if self.observer is not None:
                self.observer.on_tick(self, sample, time_us, fresh)
            else:
                self._log_announcements()
            tick += 1
        return FlightSummary(
            finished_metrics(self.metrics),
            tick,
            time.perf_counter() - started,
            time.process_time() - cpu_started,
            start_errors_us=pacer.stats.start_errors_us,
            overruns=pacer.stats.overruns,
            skipped=pacer.stats.skipped,
            stale_ticks=stale,
            ftc_mode=int(self.store.get("FTC_MODE")),
            detections=list(self.detections),
        )

    def _log_announcements(self) -> None:
        """Without a tick observer (no MAVLink endpoint) the log's MSG still tells them."""
        if self.logger is not None:
            for text in self.announcements:
                self.logger.statustext(text)
        self.announcements.clear()

    def tick(self, sample: PlantSample, time_us: int, plant_fresh: bool) -> FloatArray:
        """One control tick on ``sample``: returns the motor command (4,) rad/s to send, the
        command of ``command_delay_ticks`` ticks ago."""
        started_ns = time.perf_counter_ns()
        time_s = time_us / 1e6
        if self.store.version != self._gains_version:
            self._rebuild_gains()
        tick = self._ticks
        self._ticks += 1
        seen = sample.state
        if self._noisy:  # a fresh array: the setpoint source may keep it
            seen = np.empty_like(sample.state)
            sense_one(self.sensor_noise, self._flight_ticks, sample.state, seen)
        if self.config.state_delay_ticks:  # no delay is the identity: no kernel call a tick
            if tick == 0:
                # Before t = 0 the vehicle stood at the first sample's state (``core.delay``).
                self._state_line = new_delay_line(
                    sample.state[None], self.config.state_delay_ticks
                )[0]
            # A fresh array a tick, as the samples are: the setpoint source may keep it.
            measured = seen
            seen = np.empty_like(sample.state)
            delay_one(self._state_line, self.config.state_delay_ticks, tick, measured, seen)
        self.motors = self.source.update(time_us, seen, self.setpoint)
        self._flight_ticks = 0 if self.motors is _STOPPED else self._flight_ticks + 1
        if not plant_fresh and self.motors is _FLYING:
            self.motors = _IDLE
        if self.motors is _FLYING:
            self.ftc_memory[FM_GAP] = 1.0 if self.state_gap else 0.0
            self.ftc_memory[FM_LINK_LAG] = self.link_lag
            ftc_tick_one(
                seen,
                self.setpoint,
                self.gains,
                self.fault_gains,
                self.ftc_config,
                self.model,
                self.dt,
                time_s,
                self.memory,
                self.ftc_memory,
                self.control,
                self.ftc_output,
                self._scratch,
            )
            if self.ftc_output[FO_DETECTED] != 0.0:
                motor = int(self.ftc_output[FO_MOTOR])
                if motor and motor not in self._isolated:
                    self._detection(motor, time_s)
            settle_s = self.config.settle_s
            update_metrics_one(
                self.metrics, time_s, settle_s, sample.state, self.setpoint, self.control
            )
            command = self.control[O_MOTOR : O_MOTOR + MOTOR_COUNT]
        else:
            # On the ground the integrators must not wind up against the ground, and the
            # estimator starts each flight from healthy motors.
            self.memory[:] = 0.0
            self.ftc_memory[:] = 0.0
            no_estimate_one(self.ftc_output)
            self._isolated.clear()
            self.control[:] = 0.0
            command = self._idle if self.motors is _IDLE else self._stopped
            self.control[O_MOTOR : O_MOTOR + MOTOR_COUNT] = command
        if self.config.command_delay_ticks:
            delay_one(
                self._command_line, self.config.command_delay_ticks, tick, command,
                self._sent_command,
            )  # fmt: skip
            command = self._sent_command
        self.tick_duration_us = (time.perf_counter_ns() - started_ns) / 1e3
        return command

    def _detection(self, motor: int, time_s: float) -> None:
        """The estimator has isolated ``motor`` for the first time in this flight: at its
        detection (its time), or later, a motor other than those before (this tick's time).
        Keep it, announce it once."""
        output = self.ftc_output
        first = not self._isolated
        self._isolated.add(motor)
        detection = FtcDetection(
            time_s=float(output[FO_DETECT_TIME]) if first else time_s,
            motor=motor,
            speed_loss=float(output[FO_SPEED_LOSS]),
            mode=FTC_MODE_NAMES.get(int(output[FO_ACTIVE_MODE]), str(output[FO_ACTIVE_MODE])),
        )
        self.detections.append(detection)
        self.announcements.append(detection.describe())
        log.info("%s", detection.describe())

    def record(self, sample: PlantSample, time_us: int, plant_fresh: bool) -> None:
        """The run-file row and the onboard log's records of the tick :meth:`tick` just ran on
        ``sample``; called once its motor command is out (see the module docstring, step 5)."""
        if self.recorder is not None:
            fill_record_one(
                self.recorder.next_row(time_us),
                time_us / 1e6,
                sample.state,
                self.setpoint,
                self.control,
                sample.plant_output,
                sample.active_faults,
            )
            self.recorder.ftc_row()[:] = self.ftc_output
        if self.logger is not None:
            self.logger.tick(
                time_us,
                sample.state,
                self.setpoint,
                self.control,
                sample.plant_output,
                sample.active_faults,
                self.memory,
                self.ftc_output,
                self.tick_duration_us,
                self.tick_jitter_us,
                self.overruns,
                not plant_fresh,
                self.motors.value,
            )
