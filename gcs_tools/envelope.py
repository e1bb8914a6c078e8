"""Fault-tolerance envelope: the largest motor fault at which a controller still tracks the helix.

Section 5.3 of the paper reports, for each controller and gain set, the largest motor fault
it survives on the helix of eqs (31)-(33). This module measures that figure with the flight
core itself (``firmware_sim.core.sim.simulate``, the code path the firmware and the plant
run, at their default rates of 400 Hz and 3 RK4 sub-steps): there is no second model.

- **Scenarios** (:data:`SCENARIOS`), those of section 5.3: motor 2 at 20 s and motor 1 at
  40 s with equal magnitudes (``pair``), motor 2 fixed at 40 % and motor 1 searched
  (``pair-m2-40``), motor 1 alone at 40 s, motor 2 alone at 20 s, and all motors at 40 s
  (``all``: the paper's supply drop in the speed model); beyond the paper
  (:data:`EXTRA_SCENARIOS`, by name only), the total loss of motor 1 at 40 s (one pass/fail
  flight: a total loss has no magnitude to search), a speed loss of motor 1 growing linearly
  over 10 s from 40 s to the searched magnitude, and an intermittent one (motor 1 at the
  searched magnitude for 1 s of every 2 s from 40 s). Each is searched in both fault models
  of ``core.faults``: ``speed`` (Ω_i ← (1 − f)Ω_i, thrust falls with (1 − f)²) and ``thrust``
  (thrust effectiveness × (1 − f), eq. 9).
- **Pass criterion** (:class:`TrackingCriterion`): the vehicle stays upright for the whole
  flight (``MT_UPRIGHT``: tilt under 1.2 rad, not below −1 m) and its largest distance from the
  reference after the take-off transient (``MT_MAX_POSITION_ERROR`` after ``settle_s`` = 10 s,
  as ``firmware-sim`` prints it) is at most ``max_error_m`` = 3 m. Why 3 m: fault-free, both
  controllers fly the helix 1.49 m behind the reference (the lag k_d·v/k_p of the position PD
  of eq. 37), and a vehicle that loses a fault is far off (tens of metres) or on the ground,
  so the verdict is insensitive to the threshold between about 2 and 10 m; 3 m is twice the
  fault-free lag. Non-finite metrics fail.
- **Search** (:func:`multisection_search`): per case, a first round on an even grid of
  ``grid_points`` magnitudes over [0, 1] (17: steps of 6.25 %), which also checks
  monotonicity; then rounds of ``candidates`` evenly spaced magnitudes inside the bracket
  [last pass, first failure], until the bracket is at most ``resolution`` (0.002, i.e. 0.2 %)
  wide. Every case of a table and every candidate of a round go into **one** ``simulate`` call
  per round. By default (``candidates`` 0) a round tries just enough magnitudes per bracket to
  give every core a flight: bisection (1) for a whole table, whose 20 cases already fill the
  cores, more for a single case. A flight costs the same whether it passes or falls, so fewer
  flights is what saves time once the cores are busy (measured: the table takes 430 flights
  by bisection, 502 with 3 candidates a round, 592 with 7; wall time follows the flights).
  Bisection assumes that a fault the vehicle survives is survived at every smaller magnitude;
  a grid point (or a candidate) that passes above a failure is reported as non-monotone,
  never hidden, and the envelope is the edge of the *first* failure.

- **Latency axis** (:func:`compute_latency`, ``gcs envelope --latency``): the largest
  control-loop delay, in whole ticks of ``core.delay``'s line (the one the firmware's loop
  flies with ``--link-delay-ticks`` / ``--command-delay-ticks``), each gain set tolerates on
  the helix, without faults and with the paper's two (:data:`PAPER_FAULTS`), by the same pass
  criterion; a first round over :func:`latency_grid`, then integer brackets to one tick, every
  case and delay of a round in one ``simulate`` call.

Result: :class:`EnvelopeRow` per case (tolerated magnitude = largest passing one found below
the first failure, the first failure, non-monotone magnitudes, the flight's error there), a
markdown table (:func:`markdown_table`) and a heat map of the tracking error over a grid of
(motor 1, motor 2) magnitudes (:func:`tracking_grid`, :func:`write_heatmap`).

Must not import: ``firmware_sim`` beyond ``core`` and ``parameters``; pymavlink. matplotlib is
imported only inside :func:`write_heatmap` (Agg backend, no display).
"""

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.delay import MAX_DELAY_TICKS, check_delay_ticks, no_delays
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.faults import FaultSpec, fault_vector
from firmware_sim.core.ftc import ftc_config
from firmware_sim.core.gains import ControllerGains, preset
from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX, reference
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.model import PELICAN, QuadrotorModel
from firmware_sim.core.sim import (
    METRIC_SIZE,
    MT_MAX_POSITION_ERROR,
    MT_SETTLED_TICKS,
    MT_SQUARED_POSITION_ERROR,
    MT_UPRIGHT,
    simulate,
)
from firmware_sim.core.state import VehicleState

BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

FAULT_MODELS = ("speed", "thrust")
"""``speed``: loss of motor speed (the paper's); ``thrust``: loss of thrust effectiveness."""

ALL_MOTORS: tuple[int, ...] = tuple(range(1, MOTOR_COUNT + 1))


# --- scenarios ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FaultPart:
    """One fault of a scenario: which motors, from when, and a fixed or the searched magnitude."""

    motors: tuple[int, ...]
    """Motors 1..4; all four means the all-motor fault (a supply drop in the speed model)."""
    start_s: float
    fixed: float | None = None
    """Magnitude in [0, 1] that does not change with the search; None: the searched one."""
    ramp_s: float = 0.0
    """Seconds over which the magnitude grows from 0 (``core.faults``' shapes); 0: a step."""
    period_s: float = 0.0
    """Period of an intermittent fault, s; 0: permanent."""
    on_s: float | None = None
    """Seconds in force per period (default half)."""


@dataclass(frozen=True)
class Scenario:
    """A fault schedule with one free magnitude f."""

    name: str
    """Short name on the command line (``pair``, ``motor1``, ...)."""
    title: str
    """What it is, for tables."""
    parts: tuple[FaultPart, ...]

    @property
    def searched(self) -> bool:
        """Whether a magnitude is searched; else the scenario is one pass/fail flight."""
        return any(part.fixed is None for part in self.parts)

    def specs(self, fault_model: str, magnitude: float) -> list[FaultSpec]:
        """The fault schedule at searched magnitude ``magnitude`` in ``fault_model``."""
        if fault_model not in FAULT_MODELS:
            raise ConfigError(
                f"fault model {fault_model!r} is not one of {', '.join(FAULT_MODELS)}"
            )
        specs = []
        for part in self.parts:
            value = magnitude if part.fixed is None else part.fixed
            kind = fault_model
            if fault_model == "speed" and part.motors == ALL_MOTORS:
                kind = "supply"  # the paper's "loss in voltage supply": every speed × (1 − f)
            specs.append(
                FaultSpec(
                    part.motors, kind, value, part.start_s, part.ramp_s, part.period_s, part.on_s
                )
            )
        return specs

    def vector(self, fault_model: str, magnitude: float) -> FloatArray:
        """The (18,) kernel fault vector of :meth:`specs`."""
        return fault_vector(self.specs(fault_model, magnitude))


SCENARIOS: tuple[Scenario, ...] = (
    Scenario(
        "pair",
        "motor 2 at 20 s + motor 1 at 40 s, equal",
        (FaultPart((2,), 20.0), FaultPart((1,), 40.0)),
    ),
    Scenario(
        "pair-m2-40",
        "motor 2 40 % at 20 s + motor 1 at 40 s",
        (FaultPart((2,), 20.0, fixed=0.40), FaultPart((1,), 40.0)),
    ),
    Scenario("motor1", "motor 1 at 40 s", (FaultPart((1,), 40.0),)),
    Scenario("motor2", "motor 2 at 20 s", (FaultPart((2,), 20.0),)),
    Scenario("all", "all motors at 40 s", (FaultPart(ALL_MOTORS, 40.0),)),
)
"""The scenarios of section 5.3, in the order of the tables."""

INTERMITTENT_PERIOD_S = 2.0
"""Period of the intermittent scenario: on for 1 s, off for 1 s (a loose connector); long
against the estimator's memory (1/(1 − λ) = 10 ticks, 25 ms) and the detection persistence
(0.2 s), so that every on-phase is a fault to detect and to reconfigure for, and short against
the 60 s it lasts (30 onsets)."""

EXTRA_SCENARIOS: tuple[Scenario, ...] = (
    Scenario(
        "motor1-total",
        "motor 1 lost at 40 s (pass/fail)",
        (FaultPart((1,), 40.0, fixed=1.0),),
    ),
    Scenario(
        "ramp",
        "motor 1 ramp over 10 s from 40 s",
        (FaultPart((1,), 40.0, ramp_s=10.0),),
    ),
    Scenario(
        "intermittent",
        "motor 1 on/off every 2 s from 40 s",
        (FaultPart((1,), 40.0, period_s=INTERMITTENT_PERIOD_S),),
    ),
)
"""Beyond the paper (issue 16): the total loss of a motor, a fault that grows, one that comes
and goes. Not in the default table (which stays the paper's); ``--scenario NAME`` picks them."""

ALL_SCENARIOS: tuple[Scenario, ...] = SCENARIOS + EXTRA_SCENARIOS


def scenario(name: str) -> Scenario:
    """The scenario called ``name``; ConfigError lists the known names."""
    for candidate in ALL_SCENARIOS:
        if candidate.name == name:
            return candidate
    names = ", ".join(s.name for s in ALL_SCENARIOS)
    raise ConfigError(f"scenario {name!r} is not one of {names}")


# --- flights and the pass criterion -------------------------------------------------------------


@dataclass(frozen=True)
class TrackingCriterion:
    """When a flight counts as still tracking the helix (the module docstring says why)."""

    max_error_m: float = 3.0
    """Largest allowed distance from the reference after ``settle_s``, m."""
    settle_s: float = 10.0
    """End of the take-off transient, s: errors count from here (``firmware-sim --settle``)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_error_m) and self.max_error_m > 0.0):
            raise ConfigError(f"maximum tracking error {self.max_error_m!r} m must be > 0")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0.0):
            raise ConfigError(f"settle time {self.settle_s!r} s must be finite and >= 0")

    def passes(self, metrics: FloatArray) -> BoolArray:
        """Per flight of ``metrics`` (..., METRIC_SIZE): upright, finite, close to the reference."""
        used = metrics[..., [MT_UPRIGHT, MT_MAX_POSITION_ERROR, MT_SQUARED_POSITION_ERROR]]
        finite = np.isfinite(used).all(axis=-1)
        settled = metrics[..., MT_SETTLED_TICKS] > 0.0
        upright = metrics[..., MT_UPRIGHT] == 1.0
        close = metrics[..., MT_MAX_POSITION_ERROR] <= self.max_error_m
        return np.asarray(finite & settled & upright & close)


@dataclass(frozen=True)
class HelixFlight:
    """The flight every envelope case flies: the paper's helix from rest on the ground."""

    duration_s: float = 100.0
    """Simulated seconds (the paper's figures span 100 s)."""
    loop_rate_hz: float = 400.0
    """The firmware's LOOP_RATE_HZ default."""
    substeps: int = 3
    """SIM_RATE_HZ / LOOP_RATE_HZ with the defaults (1200 / 400)."""
    reference_params: FloatArray = field(default_factory=lambda: PAPER_HELIX.copy())
    """Helix parameters (``guidance.REF_HELIX``), eqs (31)-(33) by default."""
    model: QuadrotorModel = PELICAN
    ftc_mode: str = "passive"
    """``core.ftc`` mode every flight flies (``gcs envelope --ftc``), with the estimator
    settings of ``ftc.ftc_config`` and :attr:`ftc_settings`; mode ``bank`` switches to
    :func:`bank_gains`."""
    ftc_settings: Mapping[str, float] = field(default_factory=dict)
    """``ftc.ftc_config`` keywords over its defaults (``gcs envelope --ftc-param``: the
    vehicle's FTC_* parameters), e.g. {"persistence_s": 0.2}."""

    def __post_init__(self) -> None:
        self.ftc_configuration()  # ConfigError names a bad mode or setting and its range
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ConfigError(f"flight duration {self.duration_s!r} s must be > 0")
        if self.loop_rate_hz <= 0.0 or self.substeps < 1:
            raise ConfigError(
                f"loop rate {self.loop_rate_hz!r} Hz and sub-steps {self.substeps!r} must be > 0"
            )

    def ftc_settings_text(self) -> str:
        """The estimator settings flown, as a table's footnote says them."""
        if not self.ftc_settings:
            return "defaults of `core.ftc.ftc_config`"
        given = ", ".join(f"{key} {value:g}" for key, value in self.ftc_settings.items())
        return f"defaults of `core.ftc.ftc_config` but {given}"

    def ftc_configuration(self, estimate: bool = True) -> FloatArray:
        """The ``core.ftc`` configuration every flight flies."""
        settings: dict[str, Any] = dict(self.ftc_settings)
        return ftc_config(self.ftc_mode, estimate=estimate, **settings)

    @property
    def ticks(self) -> int:
        """Control ticks of one flight."""
        return round(self.duration_s * self.loop_rate_hz)

    def start(self) -> FloatArray:
        """(12,) initial state: at rest on the ground below the reference at t = 0."""
        first = reference(REF_HELIX, self.reference_params[None], 0.0)[0]
        start = VehicleState.at_rest((float(first[0]), float(first[1]), 0.0)).vector
        return np.array(start[0], dtype=np.float64)

    def fly(
        self,
        gains: FloatArray,
        faults: FloatArray,
        settle_s: float,
        state_delay_ticks: IntArray | None = None,
        command_delay_ticks: IntArray | None = None,
        fault_gains: FloatArray | None = None,
    ) -> FloatArray:
        """Metrics (n, METRIC_SIZE) of n flights, gains (n, 36), faults (n, 45): one batched call.

        Flight i's controller sees the state ``state_delay_ticks[i]`` ticks late and its
        plant gets the commands ``command_delay_ticks[i]`` ticks late (``core.delay``;
        default none); mode ``bank`` switches to ``fault_gains`` (n, 36) (default
        ``gains``) after a detection."""
        count = gains.shape[0]
        if count == 0:
            return np.zeros((0, METRIC_SIZE))
        state_delays = no_delays(count) if state_delay_ticks is None else state_delay_ticks
        command_delays = no_delays(count) if command_delay_ticks is None else command_delay_ticks
        if fault_gains is None:
            fault_gains = gains
        _, metrics, _ = simulate(
            np.tile(self.start(), (count, 1)),
            np.ascontiguousarray(gains),
            self.model.to_vector(),
            np.ascontiguousarray(faults),
            REF_HELIX,
            np.tile(self.reference_params, (count, 1)),
            self.loop_rate_hz,
            self.substeps,
            self.ticks,
            settle_s,
            0,
            np.ascontiguousarray(state_delays, dtype=np.int64),
            np.ascontiguousarray(command_delays, dtype=np.int64),
            np.ascontiguousarray(fault_gains),
            # A passive envelope never reads the estimate: flown without it, at half the cost.
            np.tile(self.ftc_configuration(estimate=self.ftc_mode != "passive"), (count, 1)),
        )
        return metrics


# --- the search ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SearchOptions:
    """How finely and in how many rounds the magnitudes are searched."""

    resolution: float = 0.002
    """Width of the final bracket [last pass, first failure]: 0.2 % of magnitude."""
    grid_points: int = 17
    """First round: this many magnitudes evenly over [low, high] (also the monotonicity check)."""
    candidates: int = 0
    """Later rounds: this many evenly spaced magnitudes inside each bracket (1: bisection);
    0: ⌈workers / open brackets⌉, so that each round has a flight for every worker."""
    low: float = 0.0
    high: float = 1.0
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    """Parallel flights the machine runs at once (for ``candidates`` 0)."""

    def __post_init__(self) -> None:
        if not (0.0 <= self.low < self.high <= 1.0):
            raise ConfigError(f"search interval [{self.low}, {self.high}] is not inside [0, 1]")
        if not (math.isfinite(self.resolution) and self.resolution > 0.0):
            raise ConfigError(f"resolution {self.resolution!r} must be > 0")
        if self.grid_points < 2 or self.candidates < 0 or self.workers < 1:
            raise ConfigError(
                f"grid points {self.grid_points} must be >= 2, candidates {self.candidates} "
                f">= 0 and workers {self.workers} >= 1"
            )

    def per_bracket(self, open_brackets: int) -> int:
        """Magnitudes to try in each of ``open_brackets`` brackets this round."""
        if self.candidates > 0:
            return self.candidates
        return max(1, -(-self.workers // max(open_brackets, 1)))


@dataclass(frozen=True)
class SearchResult:
    """What the search found for one case."""

    tolerated: float | None
    """Largest magnitude that passed below the first failure; None if even ``low`` failed."""
    first_failure: float | None
    """Smallest magnitude seen to fail; None if every magnitude tried passed."""
    non_monotone: tuple[float, ...]
    """Magnitudes that passed although a smaller one failed (bisection's assumption broken)."""
    evaluations: int
    """Flights this case took."""

    @property
    def bracket(self) -> float:
        """Width of the final bracket (0 when the search ended at an end of the interval)."""
        if self.tolerated is None or self.first_failure is None:
            return 0.0
        return self.first_failure - self.tolerated


Evaluate = Callable[[FloatArray, IntArray], BoolArray]
"""(magnitudes (n,), case index (n,)) → passed (n,): one batched evaluation of many cases."""


def multisection_search(
    evaluate: Evaluate, cases: int, options: SearchOptions | None = None
) -> tuple[list[SearchResult], int]:
    """Search ``cases`` independent pass/fail edges at once; returns results and rounds.

    Each round calls ``evaluate`` once with every case's magnitudes of that round. A case's
    bracket [lo, hi] always holds a passing lo and a failing hi; a magnitude that passes above
    a failing one is recorded as non-monotone and does not move the bracket up.
    """
    opts = options or SearchOptions()
    grid = np.linspace(opts.low, opts.high, opts.grid_points)
    owners = np.repeat(np.arange(cases, dtype=np.int64), grid.size)
    passed = np.asarray(evaluate(np.tile(grid, cases), owners), dtype=bool).reshape(cases, -1)
    evaluations = [grid.size] * cases
    brackets: dict[int, tuple[float, float]] = {}
    tolerated: list[float | None] = [None] * cases
    first_failure: list[float | None] = [None] * cases
    strays: list[list[float]] = [[] for _ in range(cases)]
    for case in range(cases):
        fails = np.flatnonzero(~passed[case])
        if fails.size == 0:
            tolerated[case] = float(grid[-1])
            continue
        edge = int(fails[0])
        first_failure[case] = float(grid[edge])
        strays[case] = [float(m) for m in grid[edge + 1 :][passed[case, edge + 1 :]]]
        if edge > 0:
            tolerated[case] = float(grid[edge - 1])
            brackets[case] = (float(grid[edge - 1]), float(grid[edge]))
    rounds = 1
    while True:
        active = [c for c, (lo, hi) in brackets.items() if hi - lo > opts.resolution]
        if not active:
            break
        count = opts.per_bracket(len(active))
        steps = np.arange(1, count + 1) / (count + 1)
        magnitudes = np.concatenate(
            [brackets[c][0] + (brackets[c][1] - brackets[c][0]) * steps for c in active]
        )
        owners = np.repeat(np.asarray(active, dtype=np.int64), steps.size)
        verdicts = np.asarray(evaluate(magnitudes, owners), dtype=bool).reshape(len(active), -1)
        rounds += 1
        for row, case in enumerate(active):
            lo, hi = brackets[case]
            tried = lo + (hi - lo) * steps
            evaluations[case] += steps.size
            fails = np.flatnonzero(~verdicts[row])
            edge = int(fails[0]) if fails.size else steps.size
            if edge > 0:
                lo = float(tried[edge - 1])
            if edge < steps.size:
                hi = float(tried[edge])
                strays[case].extend(float(m) for m in tried[edge + 1 :][verdicts[row, edge + 1 :]])
            brackets[case] = (lo, hi)
            tolerated[case], first_failure[case] = lo, hi
    results = [
        SearchResult(
            tolerated=tolerated[c],
            first_failure=first_failure[c],
            non_monotone=tuple(sorted(strays[c])),
            evaluations=evaluations[c],
        )
        for c in range(cases)
    ]
    return results, rounds


# --- the envelope -------------------------------------------------------------------------------


@dataclass(frozen=True)
class GainSet:
    """A controller and its gains, with the label tables show (``table2``, a file name)."""

    label: str
    gains: ControllerGains

    @property
    def controller(self) -> str:
        """``regular`` or ``cascaded``."""
        return self.gains.controller


def bank_gains(gain_set: GainSet) -> ControllerGains:
    """The set mode ``bank`` switches to after a detection: Table 6's for the same controller
    (the paper's set tuned under faults) with the flight set's anti-windup switch."""
    return replace(preset("table6", gain_set.controller), anti_windup=gain_set.gains.anti_windup)


def preset_gain_sets(
    tables: Sequence[str] = ("table2", "table6"),
    controllers: Sequence[str] = ("regular", "cascaded"),
) -> list[GainSet]:
    """The paper's presets, each table with each controller."""
    return [GainSet(t, preset(t, c)) for c in controllers for t in tables]


@dataclass(frozen=True)
class EnvelopeCase:
    """One search: a gain set, a scenario and a fault model."""

    gain_set: GainSet
    scenario: Scenario
    fault_model: str


@dataclass(frozen=True)
class EnvelopeRow:
    """A searched case and what was found."""

    case: EnvelopeCase
    result: SearchResult
    error_at_tolerated_m: float
    """Max distance from the reference after the settle time, flying at the tolerated
    magnitude (NaN when nothing was tolerated)."""


@dataclass(frozen=True)
class EnvelopeTable:
    """Every row of one envelope computation and what it cost."""

    rows: list[EnvelopeRow]
    rounds: int
    flights: int
    flight: HelixFlight
    criterion: TrackingCriterion
    options: SearchOptions

    @property
    def vehicle_seconds(self) -> float:
        """Simulated vehicle-seconds of every flight flown."""
        return self.flights * self.flight.duration_s


def envelope_cases(
    gain_sets: Sequence[GainSet],
    scenarios: Sequence[Scenario] = SCENARIOS,
    fault_models: Sequence[str] = ("speed",),
) -> list[EnvelopeCase]:
    """Every combination, fault model slowest, then gain set, then scenario."""
    return [EnvelopeCase(g, s, m) for m in fault_models for g in gain_sets for s in scenarios]


def compute_envelope(
    cases: Sequence[EnvelopeCase],
    flight: HelixFlight | None = None,
    criterion: TrackingCriterion | None = None,
    options: SearchOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> EnvelopeTable:
    """Search every case at once: one batched ``simulate`` call per round for all of them.

    ``progress(round, flights)`` is called after each round.
    """
    flight = flight or HelixFlight()
    criterion = criterion or TrackingCriterion()
    options = options or SearchOptions()
    gain_vectors = np.stack([case.gain_set.gains.to_vector() for case in cases])
    fault_gain_vectors = np.stack([bank_gains(case.gain_set).to_vector() for case in cases])
    seen: dict[tuple[int, float], FloatArray] = {}
    counter = {"rounds": 0, "flights": 0}

    def evaluate(magnitudes: FloatArray, owners: IntArray) -> BoolArray:
        faults = np.stack(
            [
                cases[int(c)].scenario.vector(cases[int(c)].fault_model, float(m))
                for m, c in zip(magnitudes, owners, strict=True)
            ]
        )
        metrics = flight.fly(
            gain_vectors[owners], faults, criterion.settle_s,
            fault_gains=fault_gain_vectors[owners],
        )  # fmt: skip
        for m, c, row in zip(magnitudes, owners, metrics, strict=True):
            seen[(int(c), float(m))] = row
        counter["rounds"] += 1
        counter["flights"] += magnitudes.size
        if progress is not None:
            progress(counter["rounds"], counter["flights"])
        return criterion.passes(metrics)

    searched = [i for i, case in enumerate(cases) if case.scenario.searched]
    fixed = [i for i, case in enumerate(cases) if not case.scenario.searched]
    results_of: dict[int, SearchResult] = {}
    rounds = 0
    if searched:

        def evaluate_searched(magnitudes: FloatArray, owners: IntArray) -> BoolArray:
            return evaluate(magnitudes, np.asarray(searched, dtype=np.int64)[owners])

        found, rounds = multisection_search(evaluate_searched, len(searched), options)
        results_of.update(zip(searched, found, strict=True))
    if fixed:  # one flight each: the magnitudes are the scenario's own (1.0 is a placeholder)
        verdicts = evaluate(np.ones(len(fixed)), np.asarray(fixed, dtype=np.int64))
        rounds += 1
        for index, verdict in zip(fixed, verdicts, strict=True):
            results_of[index] = SearchResult(
                tolerated=1.0 if verdict else None,
                first_failure=None if verdict else 1.0,
                non_monotone=(),
                evaluations=1,
            )
    results = [results_of[i] for i in range(len(cases))]
    rows = []
    for index, (case, result) in enumerate(zip(cases, results, strict=True)):
        error = math.nan
        if result.tolerated is not None:
            error = float(seen[(index, result.tolerated)][MT_MAX_POSITION_ERROR])
        rows.append(EnvelopeRow(case, result, error))
    return EnvelopeTable(rows, rounds, counter["flights"], flight, criterion, options)


def fly_case(
    case: EnvelopeCase,
    magnitude: float,
    flight: HelixFlight | None = None,
    criterion: TrackingCriterion | None = None,
) -> tuple[bool, FloatArray]:
    """One direct flight (B = 1) of ``case`` at ``magnitude``: (passes, metrics (10,))."""
    flight = flight or HelixFlight()
    criterion = criterion or TrackingCriterion()
    metrics = flight.fly(
        case.gain_set.gains.to_vector()[None],
        case.scenario.vector(case.fault_model, magnitude)[None],
        criterion.settle_s,
        fault_gains=bank_gains(case.gain_set).to_vector()[None],
    )
    return bool(criterion.passes(metrics)[0]), metrics[0]


# --- output -------------------------------------------------------------------------------------


def percent(value: float) -> str:
    """A magnitude in [0, 1] as a percentage with one decimal."""
    return f"{100.0 * value:.1f} %"


def cell_text(result: SearchResult, searched: bool = True) -> str:
    """The table cell of one result: the tolerated magnitude, or what prevented one; for a
    pass/fail scenario (``searched`` False), whether it passed."""
    if not searched:
        return "passes" if result.tolerated is not None else "fails"
    if result.tolerated is None:
        return "fails at 0 %"
    if result.first_failure is None:
        return f"≥ {percent(result.tolerated)}"
    mark = " (non-monotone)" if result.non_monotone else ""
    return f"{percent(result.tolerated)}{mark}"


def markdown_table(table: EnvelopeTable) -> str:
    """Markdown: one table per fault model, a row per gain set, a column per scenario, then
    the non-monotone cases and how the figures were measured."""
    lines: list[str] = []
    models = list(dict.fromkeys(row.case.fault_model for row in table.rows))
    scenarios = list(dict.fromkeys(row.case.scenario for row in table.rows))
    for model in models:
        rows = [row for row in table.rows if row.case.fault_model == model]
        gain_sets = list(dict.fromkeys(row.case.gain_set for row in rows))
        lines.append(f"Fault model **{model}** (largest tolerated magnitude):")
        lines.append("")
        lines.append("| controller | gains | " + " | ".join(s.title for s in scenarios) + " |")
        lines.append("|---|---|" + "---|" * len(scenarios))
        for gain_set in gain_sets:
            cells = []
            for s in scenarios:
                found = [r for r in rows if r.case.gain_set == gain_set and r.case.scenario == s]
                cells.append(cell_text(found[0].result, s.searched) if found else "")
            lines.append(
                f"| {gain_set.controller} | {gain_set.label} | " + " | ".join(cells) + " |"
            )
        lines.append("")
    strays = [row for row in table.rows if row.result.non_monotone]
    if strays:
        lines.append("Non-monotone cases (a larger fault passed although a smaller one failed):")
        lines.append("")
        for row in strays:
            passed = ", ".join(percent(m) for m in row.result.non_monotone)
            failure = row.result.first_failure
            lines.append(
                f"- {row.case.gain_set.controller} {row.case.gain_set.label}, "
                f"{row.case.scenario.title}, {row.case.fault_model}: fails at "
                f"{percent(failure or 0.0)} but passes at {passed}"
            )
        lines.append("")
    else:
        lines.append("Every case was monotone on the grid and in every refinement round.")
        lines.append("")
    lines.append(
        f"Pass: upright throughout and within {table.criterion.max_error_m:g} m of the helix "
        f"after t = {table.criterion.settle_s:g} s; {table.flight.duration_s:g} s flights at "
        f"{table.flight.loop_rate_hz:g} Hz with {table.flight.substeps} RK4 sub-steps; "
        f"bracket at most {percent(table.options.resolution)} wide; {table.flights} flights "
        f"in {table.rounds} batched rounds."
        + (
            ""
            if table.flight.ftc_mode == "passive"
            else f" Fault tolerance: `{table.flight.ftc_mode}`, estimator "
            f"{table.flight.ftc_settings_text()}."
        )
    )
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class TrackingGrid:
    """Flights over a grid of (motor 1, motor 2) magnitudes of the ``pair`` schedule."""

    gain_set: GainSet
    fault_model: str
    motor1: FloatArray
    """(n1,) magnitudes of motor 1 (at 40 s)."""
    motor2: FloatArray
    """(n2,) magnitudes of motor 2 (at 20 s)."""
    metrics: FloatArray
    """(n2, n1, METRIC_SIZE) metrics, motor 2 along the first axis."""
    passed: BoolArray
    """(n2, n1) the criterion's verdict."""


def tracking_grid(
    gain_set: GainSet,
    fault_model: str = "speed",
    steps: int = 21,
    flight: HelixFlight | None = None,
    criterion: TrackingCriterion | None = None,
) -> TrackingGrid:
    """Fly motor 2 (at 20 s) × motor 1 (at 40 s) magnitudes on [0, 1]² in one batched call."""
    if steps < 2:
        raise ConfigError(f"heat-map steps {steps} must be >= 2")
    flight = flight or HelixFlight()
    criterion = criterion or TrackingCriterion()
    values = np.linspace(0.0, 1.0, steps)
    if fault_model not in FAULT_MODELS:
        raise ConfigError(f"fault model {fault_model!r} is not one of {', '.join(FAULT_MODELS)}")
    faults = [
        fault_vector(
            [
                FaultSpec((2,), fault_model, float(m2), 20.0),
                FaultSpec((1,), fault_model, float(m1), 40.0),
            ]
        )
        for m2 in values
        for m1 in values
    ]
    gains = np.tile(gain_set.gains.to_vector(), (len(faults), 1))
    metrics = flight.fly(gains, np.stack(faults), criterion.settle_s)
    metrics = metrics.reshape(steps, steps, METRIC_SIZE)
    return TrackingGrid(gain_set, fault_model, values, values, metrics, criterion.passes(metrics))


def write_heatmap(
    grids: Sequence[TrackingGrid], path: Path | str, criterion: TrackingCriterion | None = None
) -> None:
    """Write a PNG: per grid, the max tracking error (log colour) with failed cells marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    criterion = criterion or TrackingCriterion()
    count = len(grids)
    columns = min(count, 2)
    rows = -(-count // columns)
    figure, axes = plt.subplots(
        rows, columns, figsize=(4.4 * columns + 1.2, 4.0 * rows + 0.5), squeeze=False,
        layout="constrained",
    )  # fmt: skip
    for unused in axes.flat[count:]:
        unused.set_visible(False)
    image = None
    for axis, grid in zip(axes.flat, grids, strict=False):
        error = np.where(
            np.isfinite(grid.metrics[..., MT_MAX_POSITION_ERROR]),
            grid.metrics[..., MT_MAX_POSITION_ERROR],
            1e3,
        )
        step = grid.motor1[1] - grid.motor1[0]
        extent = (
            100 * (grid.motor1[0] - step / 2),
            100 * (grid.motor1[-1] + step / 2),
            100 * (grid.motor2[0] - step / 2),
            100 * (grid.motor2[-1] + step / 2),
        )
        image = axis.imshow(
            np.clip(error, 1.0, 100.0),
            origin="lower",
            extent=extent,
            norm=LogNorm(vmin=1.0, vmax=100.0),
            cmap="viridis",
            aspect="equal",
        )
        fallen = grid.metrics[..., MT_UPRIGHT] != 1.0
        m1, m2 = np.meshgrid(100 * grid.motor1, 100 * grid.motor2)
        axis.scatter(m1[fallen], m2[fallen], marker="x", s=10, c="white", linewidths=0.7)
        axis.contour(
            100 * grid.motor1, 100 * grid.motor2, grid.passed.astype(float), levels=[0.5],
            colors="red", linewidths=1.2,
        )  # fmt: skip
        axis.set_title(f"{grid.gain_set.controller} {grid.gain_set.label} ({grid.fault_model})")
        axis.set_xlabel("motor 1 fault at 40 s (%)")
        axis.set_ylabel("motor 2 fault at 20 s (%)")
    if image is not None:
        bar = figure.colorbar(image, ax=axes.ravel().tolist(), shrink=0.85)
        bar.set_label(f"max distance from helix after {criterion.settle_s:g} s (m)")
    figure.suptitle(
        f"tracking error; red: pass boundary ({criterion.max_error_m:g} m, upright); x: fell",
        fontsize=10,
    )
    figure.savefig(path, dpi=110)
    plt.close(figure)


# --- the latency axis ---------------------------------------------------------------------------

PAPER_FAULTS: tuple[FaultSpec, ...] = (
    FaultSpec((2,), "speed", 0.54, 20.0),
    FaultSpec((1,), "speed", 0.55, 40.0),
)
"""The paper's experiment (docs/paper.md): motor 2 loses 54 % of its speed at 20 s, motor 1
55 % at 40 s."""

LATENCY_FAULTS: dict[str, tuple[FaultSpec, ...]] = {"none": (), "paper": PAPER_FAULTS}
"""The fault conditions of the latency table, by name."""

DELAY_PATHS = ("state", "command")
"""Where a latency case puts its delay: on the state the controller sees (``firmware-sim
--link-delay-ticks``) or on the command the plant gets (``--command-delay-ticks``)."""


def latency_grid(max_ticks: int) -> IntArray:
    """First-round delays, ticks: every one up to 4, then about 1.5x apart, and ``max_ticks``
    (fine where controllers are known to give up, coarse where they have long fallen)."""
    steps = [0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384]
    return np.array(sorted({s for s in steps if s < max_ticks} | {max_ticks}), dtype=np.int64)


@dataclass(frozen=True)
class LatencyCase:
    """One latency search: a gain set, a fault condition and the delayed path."""

    gain_set: GainSet
    faults: str
    """A key of :data:`LATENCY_FAULTS`."""
    path: str = "state"
    """One of :data:`DELAY_PATHS`."""

    def __post_init__(self) -> None:
        if self.faults not in LATENCY_FAULTS:
            raise ConfigError(f"faults {self.faults!r} is not one of {', '.join(LATENCY_FAULTS)}")
        if self.path not in DELAY_PATHS:
            raise ConfigError(f"delay path {self.path!r} is not one of {', '.join(DELAY_PATHS)}")


@dataclass(frozen=True)
class LatencyRow:
    """What the search found for one latency case (delays in ticks)."""

    case: LatencyCase
    tolerated: int | None
    """Largest delay that passed below the first failure; None if even no delay failed."""
    first_failure: int | None
    """Smallest delay seen to fail; None if every delay tried passed."""
    non_monotone: tuple[int, ...]
    """Delays that passed although a smaller one failed."""
    error_at_tolerated_m: float
    """Max distance from the helix after the settle time at the tolerated delay (NaN if none)."""
    flights: int


@dataclass(frozen=True)
class LatencyTable:
    """Every row of one latency computation and what it cost."""

    rows: list[LatencyRow]
    rounds: int
    flights: int
    flight: HelixFlight
    criterion: TrackingCriterion
    max_ticks: int

    def milliseconds(self, ticks: int) -> float:
        """A delay of ``ticks`` control ticks in ms at the flight's loop rate."""
        return 1000.0 * ticks / self.flight.loop_rate_hz


def latency_cases(
    gain_sets: Sequence[GainSet],
    faults: Sequence[str] = tuple(LATENCY_FAULTS),
    paths: Sequence[str] = ("state",),
) -> list[LatencyCase]:
    """Every combination, path slowest, then gain set, then fault condition."""
    return [LatencyCase(g, f, p) for p in paths for g in gain_sets for f in faults]


def compute_latency(
    cases: Sequence[LatencyCase],
    flight: HelixFlight | None = None,
    criterion: TrackingCriterion | None = None,
    max_ticks: int = MAX_DELAY_TICKS,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> LatencyTable:
    """The largest delay each case tolerates, in whole ticks: a first round over
    :func:`latency_grid`, then rounds inside each bracket [last pass, first failure] until it
    is one tick wide; every case and delay of a round in **one** ``simulate`` call (the delays
    are per flight). A round tries ⌈workers / open brackets⌉ delays per bracket, as
    :class:`SearchOptions` does. ``progress(round, flights)`` after each round."""
    flight = flight or HelixFlight()
    criterion = criterion or TrackingCriterion()
    check_delay_ticks(max_ticks, "largest delay")
    workers = workers or os.cpu_count() or 1
    gain_vectors = np.stack([case.gain_set.gains.to_vector() for case in cases])
    fault_vectors = np.stack([fault_vector(list(LATENCY_FAULTS[c.faults])) for c in cases])
    on_state = np.array([case.path == "state" for case in cases])
    seen: dict[tuple[int, int], FloatArray] = {}
    counter = {"rounds": 0, "flights": 0}

    def evaluate(delays: IntArray, owners: IntArray) -> BoolArray:
        zero = np.zeros_like(delays)
        metrics = flight.fly(
            gain_vectors[owners],
            fault_vectors[owners],
            criterion.settle_s,
            np.where(on_state[owners], delays, zero),
            np.where(on_state[owners], zero, delays),
        )
        for d, c, row in zip(delays, owners, metrics, strict=True):
            seen[(int(c), int(d))] = row
        counter["rounds"] += 1
        counter["flights"] += delays.size
        if progress is not None:
            progress(counter["rounds"], counter["flights"])
        return criterion.passes(metrics)

    grid = latency_grid(max_ticks)
    count = len(cases)
    owners = np.repeat(np.arange(count, dtype=np.int64), grid.size)
    passed = evaluate(np.tile(grid, count), owners).reshape(count, grid.size)
    tolerated: list[int | None] = [None] * count
    failure: list[int | None] = [None] * count
    strays: list[list[int]] = [[] for _ in range(count)]
    flights = [grid.size] * count
    for case in range(count):
        fails = np.flatnonzero(~passed[case])
        if fails.size == 0:
            tolerated[case] = int(grid[-1])
            continue
        edge = int(fails[0])
        failure[case] = int(grid[edge])
        strays[case] = [int(d) for d in grid[edge + 1 :][passed[case, edge + 1 :]]]
        if edge > 0:
            tolerated[case] = int(grid[edge - 1])
    while True:
        open_cases = [
            c
            for c in range(count)
            if tolerated[c] is not None and failure[c] is not None and failure[c] - tolerated[c] > 1  # type: ignore[operator]
        ]
        if not open_cases:
            break
        per_bracket = max(1, -(-workers // len(open_cases)))
        tried: list[IntArray] = []
        for c in open_cases:
            lo, hi = tolerated[c], failure[c]
            assert lo is not None and hi is not None
            inside = np.arange(lo + 1, hi, dtype=np.int64)
            pick = np.linspace(0, inside.size - 1, min(per_bracket, inside.size) + 2)[1:-1]
            chosen = inside[np.unique(np.round(pick).astype(np.int64))]
            tried.append(chosen)
        delays = np.concatenate(tried)
        owners = np.concatenate(
            [np.full(t.size, c, dtype=np.int64) for c, t in zip(open_cases, tried, strict=True)]
        )
        verdicts = evaluate(delays, owners)
        start = 0
        for c, t in zip(open_cases, tried, strict=True):
            verdict = verdicts[start : start + t.size]
            start += t.size
            flights[c] += t.size
            fails = np.flatnonzero(~verdict)
            edge = int(fails[0]) if fails.size else t.size
            if edge > 0:
                tolerated[c] = int(t[edge - 1])
            if edge < t.size:
                failure[c] = int(t[edge])
                strays[c].extend(int(d) for d in t[edge + 1 :][verdict[edge + 1 :]])
    rows = []
    for c, latency_case in enumerate(cases):
        found = tolerated[c]
        error = math.nan if found is None else float(seen[(c, found)][MT_MAX_POSITION_ERROR])
        rows.append(
            LatencyRow(latency_case, found, failure[c], tuple(sorted(strays[c])), error, flights[c])
        )
    return LatencyTable(rows, counter["rounds"], counter["flights"], flight, criterion, max_ticks)


def latency_cell(table: LatencyTable, row: LatencyRow) -> str:
    """The table cell of one latency row: ticks and ms tolerated, or what prevented it."""
    if row.tolerated is None:
        return "fails without delay"
    ms = table.milliseconds(row.tolerated)
    ticks = f"{row.tolerated} tick{'' if row.tolerated == 1 else 's'}"
    if row.first_failure is None:
        return f"≥ {ticks} (≥ {ms:g} ms)"
    mark = " (non-monotone)" if row.non_monotone else ""
    return f"{ticks} ({ms:g} ms), {row.error_at_tolerated_m:.2f} m{mark}"


def latency_markdown(table: LatencyTable) -> str:
    """Markdown: one table per delayed path, a row per gain set, a column per fault
    condition; then the non-monotone cases and how the figures were measured."""
    lines: list[str] = []
    faults = list(dict.fromkeys(row.case.faults for row in table.rows))
    titles = {
        "none": "no fault",
        "paper": "paper's faults (motor 2 54 % at 20 s, motor 1 55 % at 40 s)",
    }
    for path in dict.fromkeys(row.case.path for row in table.rows):
        rows = [row for row in table.rows if row.case.path == path]
        where = "state the controller sees" if path == "state" else "command the plant gets"
        lines.append(f"Delay on the **{where}** (largest tolerated; max error there):")
        lines.append("")
        lines.append("| controller | gains | " + " | ".join(titles[f] for f in faults) + " |")
        lines.append("|---|---|" + "---|" * len(faults))
        for gain_set in dict.fromkeys(row.case.gain_set for row in rows):
            cells = []
            for f in faults:
                found = [r for r in rows if r.case.gain_set == gain_set and r.case.faults == f]
                cells.append(latency_cell(table, found[0]) if found else "")
            lines.append(
                f"| {gain_set.controller} | {gain_set.label} | " + " | ".join(cells) + " |"
            )
        lines.append("")
    strays = [row for row in table.rows if row.non_monotone]
    if strays:
        lines.append("Non-monotone cases (a longer delay passed although a shorter one failed):")
        lines.append("")
        for row in strays:
            lines.append(
                f"- {row.case.gain_set.controller} {row.case.gain_set.label}, {row.case.faults}, "
                f"{row.case.path}: fails at {row.first_failure} ticks but passes at "
                + ", ".join(str(d) for d in row.non_monotone)
            )
        lines.append("")
    else:
        lines.append("Every case was monotone on the grid and in every refinement round.")
        lines.append("")
    lines.append(
        f"Pass: upright throughout and within {table.criterion.max_error_m:g} m of the helix "
        f"after t = {table.criterion.settle_s:g} s; {table.flight.duration_s:g} s flights at "
        f"{table.flight.loop_rate_hz:g} Hz (1 tick = {table.milliseconds(1):g} ms) with "
        f"{table.flight.substeps} RK4 sub-steps; delays searched to one tick in "
        f"0..{table.max_ticks}; {table.flights} flights in {table.rounds} batched rounds."
    )
    return "\n".join(lines) + "\n"
