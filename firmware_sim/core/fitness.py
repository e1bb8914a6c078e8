"""The tuning fitness of eqs (24)-(25) on the step test of section 3.2, for B gain sets at once.

The paper measures a gain set by flying a step test and scoring each controlled variable
i ∈ {z, φ, θ, ψ} by

    Fitness_i = 1 / (MSE_i + 0.1),   MSE_i = (1 / size(E_i)) Σ_t e_it²        (24), (25)

with e_it = X_d − X at each control tick. The step test starts from rest at 1 m and steps the
height by 1 m and φ, θ, ψ by 0.3 rad at t = 0 (``guidance.REF_ATTITUDE_STEP``: the attitude is
commanded directly, the position loop is bypassed). Every gain set is flown by one call of
``sim.simulate``, the kernels the firmware flies, so the fitness of a gain set here equals the
fitness of the same set flown by ``firmware-sim --lockstep --trajectory attitude-step`` (the
simultaneous reading) bit for bit, for the float32 values parameters hold
(``fitness_from_metrics`` turns the run file's metrics into the same numbers).

**A fall is a failure.** A channel scored on a flight that fell (``sim.MT_UPRIGHT`` 0: a tilt
past 1.2 rad) scores 0, the least any flight can score (1/(MSE + 0.1) > 0), so a fallen set
never outranks one that flies; with several flights per set only the channels scored on the
fallen flight, so that a search keeps a gradient on the others. ``StepFitness.mse`` keeps the
fallen flight's errors.

What the paper leaves open is a field of :class:`StepTest`:

- **how the four steps are flown** (``steps``). ``height-apart`` (default): two flights per
  gain set, the 1 m height step alone on one (z scored there), the three 0.3 rad attitude steps
  together on the other (φ, θ, ψ scored there), both from hover at 1 m. ``simultaneous``: one
  flight with all four steps, Fig. 6 as drawn; ``attitude_delay_s`` then delays the attitude
  steps after the height step on that flight. ``separate``: four flights, each stepping one
  channel alone (4× the cost; no coupling between the attitude steps).
- **duration** (``duration_s``, default 2 s): the paper never says; 2 s holds the transient
  (which settles within about 1 s for a well-tuned set) and a second of hold, in which a limit
  cycle or a fall shows, at the cost of 800 ticks per flight (the tuner flies thousands). MSE
  divides by the tick count, so figures for different durations are not comparable.
- **the step sizes** (``height_step_m``, ``angle_step_rad``), kept at the paper's 1 m and 0.3 rad.

Why ``height-apart`` is the default: the paper tuned Table 2 on its step test, so its gains
should fly it; measured at 400 Hz for Tables 2 and 6, both controllers (totals out of 40,
docs/paper-reproduction.md section 5 for every figure), the simultaneous step of Fig. 6 is
flown only by the regular SMC with Table 6 gains (Table 2 regular 15.98 and cascaded 16.12
fall), and so is it at 3 s. The 1 m height step saturates the collective thrust (regular: k_z
= 155.5 N of switching thrust; cascaded: the outer z loop asks for c_o·e + k_o = 30 m/s), so the
mixer clamps the rotors at their speed limits and no speed difference is left for the 0.3 rad
roll and pitch steps; the commanded tilt is missed and overshot while the vehicle climbs (a
0.3 rad yaw step adds to it: k_ψ of Tables 2 and 6, 2.68 and 1.36 N·m, is 10-20 times the yaw
torque the rotors can give at hover thrust, about 0.13 N·m). Delaying the attitude steps 1 s or
2 s after the height step on the same flight still fails the cascaded SMC with Table 2 gains (its
climb is the slowest), a 0.5 m height step too; 0.1 rad attitude steps fly but are not the
paper's. With the paper's step sizes only the steps flown apart from the height step are flown
by every preset: ``separate`` (Table 2 regular 31.66, cascaded 30.98) and ``height-apart``
(31.33 and 30.75; Table 6 32.15 and 31.03), which keeps the three attitude steps of Fig. 6
together (their coupling is scored) for half the cost of ``separate``.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

from dataclasses import dataclass

import numpy as np

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.delay import no_delays
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.faults import FAULT_SIZE, no_faults
from firmware_sim.core.guidance import REF_ATTITUDE_STEP, REFERENCE_PARAM_SIZE
from firmware_sim.core.model import PELICAN, QuadrotorModel
from firmware_sim.core.sim import MT_SQUARED_ERROR, MT_UPRIGHT, simulate
from firmware_sim.core.smc import CHANNEL_COUNT
from firmware_sim.core.state import VehicleState

STEP_MODES = ("height-apart", "simultaneous", "separate")
"""How the four steps are flown (module docstring); the first is the default."""
SCORED_ON = {"height-apart": (0, 1, 1, 1), "simultaneous": (0, 0, 0, 0), "separate": (0, 1, 2, 3)}
"""Per mode, the flight of a gain set on which each channel z, φ, θ, ψ is scored."""

MSE_OFFSET = 0.1
"""The 0.1 of eq. (24): the largest fitness of one channel is 1/0.1 = 10."""


@dataclass(frozen=True)
class StepTest:
    """The step test of section 3.2 and the choices the paper leaves open (module docstring)."""

    duration_s: float = 2.0
    """Simulated seconds per flight."""
    steps: str = STEP_MODES[0]
    """``height-apart`` (default: the height step on one flight, the three attitude steps
    together on another), ``simultaneous`` (one flight, Fig. 6) or ``separate`` (one flight per
    channel)."""
    height_m: float = 1.0
    """Start height (m, z up): the vehicle starts at rest there."""
    height_step_m: float = 1.0
    angle_step_rad: float = 0.3
    """Step of φ, θ and ψ."""
    attitude_delay_s: float = 0.0
    """``simultaneous`` only: the attitude steps come this long after the height step (0: all
    four at t = 0, Fig. 6)."""
    loop_rate_hz: int = 400
    """Controller rate, as the vehicle's LOOP_RATE_HZ."""
    sim_rate_hz: int = 1200
    """Plant RK4 rate, as the vehicle's SIM_RATE_HZ."""

    def __post_init__(self) -> None:
        if self.steps not in STEP_MODES:
            raise ConfigError(f"step mode {self.steps!r} is not one of {', '.join(STEP_MODES)}")
        if not (np.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ConfigError(f"step test duration {self.duration_s!r} s must be positive")
        if self.loop_rate_hz <= 0 or self.sim_rate_hz % self.loop_rate_hz != 0:
            raise ConfigError(
                f"sim rate {self.sim_rate_hz} Hz must be a positive multiple of the loop rate "
                f"{self.loop_rate_hz} Hz"
            )
        if self.ticks < 1:
            raise ConfigError(f"step test duration {self.duration_s!r} s is under one tick")
        if not (0.0 <= self.attitude_delay_s < self.duration_s):
            raise ConfigError(
                f"attitude step delay {self.attitude_delay_s!r} s must be in [0, "
                f"{self.duration_s!r}) s, the step test's duration"
            )
        if self.attitude_delay_s and self.steps != "simultaneous":
            raise ConfigError(
                f"an attitude step delay ({self.attitude_delay_s!r} s) needs the height and "
                f"attitude steps on one flight (steps 'simultaneous'), not {self.steps!r}"
            )

    @property
    def ticks(self) -> int:
        """Control ticks per flight: size(E_i) of eq. (25)."""
        return round(self.duration_s * self.loop_rate_hz)

    @property
    def substeps(self) -> int:
        """Plant RK4 steps per control tick."""
        return self.sim_rate_hz // self.loop_rate_hz

    @property
    def scored_on(self) -> tuple[int, ...]:
        """The flight of a set on which each channel z, φ, θ, ψ is scored."""
        return SCORED_ON[self.steps]

    @property
    def flights_per_set(self) -> int:
        """Flights per gain set: 2 height-apart, 1 simultaneous, 4 separate."""
        return max(self.scored_on) + 1

    def reference_params(self) -> FloatArray:
        """(flights_per_set, 8) ``REF_ATTITUDE_STEP`` parameters; flight f steps the channels
        scored on it (``scored_on``), each by the test's step, from rest at ``height_m``."""
        steps = (self.height_step_m, *(self.angle_step_rad,) * 3)
        rows = np.zeros((self.flights_per_set, REFERENCE_PARAM_SIZE))
        rows[:, 0] = self.height_m
        rows[:, 6] = self.attitude_delay_s
        for channel, flight in enumerate(self.scored_on):
            rows[flight, 1 + channel] = steps[channel]
        return rows


@dataclass(frozen=True)
class StepFitness:
    """What the step test measured for B gain sets."""

    mse: FloatArray
    """(B, 4) MSE_i of eq. (25) over z (m²), φ, θ, ψ (rad²)."""
    fitness: FloatArray
    """(B, 4) Fitness_i of eq. (24), 0 for a channel scored on a flight that fell (the MSE
    keeps the fallen flight's errors)."""
    upright: FloatArray
    """(B,) bool: every flight of the set stayed upright (``sim.MT_UPRIGHT``)."""

    @property
    def total(self) -> FloatArray:
        """(B,) Σ_i Fitness_i, at most 40."""
        return np.asarray(self.fitness.sum(axis=1))


def fitness_from_mse(mse: FloatArray) -> FloatArray:
    """Eq. (24) elementwise."""
    return np.asarray(1.0 / (np.asarray(mse) + MSE_OFFSET))


def fitness_from_metrics(metrics: FloatArray, ticks: int) -> FloatArray:
    """(…, 4) Fitness_i from ``sim`` metrics (…, 10) of a ``ticks``-tick step flight, e.g. the
    metrics a firmware run file stores; 0 for a flight that fell, as ``step_test_fitness``."""
    metrics = np.asarray(metrics)
    squared = metrics[..., MT_SQUARED_ERROR : MT_SQUARED_ERROR + CHANNEL_COUNT]
    upright = metrics[..., MT_UPRIGHT : MT_UPRIGHT + 1] == 1.0
    return np.asarray(np.where(upright, fitness_from_mse(squared / ticks), 0.0))


def step_test_fitness(
    gains: FloatArray,
    test: StepTest | None = None,
    faults: FloatArray | None = None,
    model: QuadrotorModel = PELICAN,
) -> StepFitness:
    """Fly the step test with each of B gain vectors (B, 36) in one batched simulation.

    ``faults`` is one schedule (18,) for every set or one per set (B, 18); default healthy.
    """
    test = test if test is not None else StepTest()
    gains = np.ascontiguousarray(np.atleast_2d(gains), dtype=np.float64)
    batch = gains.shape[0]
    if faults is None:
        fault_rows = no_faults(batch)
    else:
        fault_rows = np.broadcast_to(np.asarray(faults, dtype=np.float64), (batch, FAULT_SIZE))
    flights = test.flights_per_set
    params = test.reference_params()
    # Flight f of set b is row b·flights + f: a set's flights sit together.
    all_gains = np.repeat(gains, flights, axis=0)
    all_faults = np.ascontiguousarray(np.repeat(fault_rows, flights, axis=0))
    all_params = np.ascontiguousarray(np.tile(params, (batch, 1)))
    initial = VehicleState.at_rest((0.0, 0.0, test.height_m), batch=batch * flights).vector
    _, metrics, _ = simulate(
        initial,
        all_gains,
        model.to_vector(),
        all_faults,
        REF_ATTITUDE_STEP,
        all_params,
        float(test.loop_rate_hz),
        test.substeps,
        test.ticks,
        0.0,
        0,
        no_delays(batch * flights),
        no_delays(batch * flights),
    )
    squared = metrics[:, MT_SQUARED_ERROR : MT_SQUARED_ERROR + CHANNEL_COUNT].reshape(
        batch, flights, CHANNEL_COUNT
    )
    scored_on = np.array(test.scored_on)
    channels = np.arange(CHANNEL_COUNT)
    mse = squared[:, scored_on, channels] / test.ticks
    flight_upright = metrics[:, MT_UPRIGHT].reshape(batch, flights) == 1.0
    # A fall is a failure: the channels scored on a fallen flight score 0, the least a flight
    # can (1/(MSE + 0.1) > 0), so no fallen set outranks one that flies. Only those channels:
    # with several flights per set the others keep their gradient for the search.
    fitness = np.where(flight_upright[:, scored_on], fitness_from_mse(mse), 0.0)
    return StepFitness(mse=mse, fitness=fitness, upright=flight_upright.all(axis=1))
