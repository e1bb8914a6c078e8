"""Tuning the sliding-mode controllers with the ESA on the step test (sections 3.2-3.3, 5.2).

One search space per controlled variable (z, φ, θ, ψ): 2-D (c, k) for the regular SMC, 4-D
(c_inner, k_inner, c_outer, k_outer) for the cascaded SMC. Each ESA generation flies every
living aphid of every space in **one** batched ``core.fitness.step_test_fitness`` call (the
flight core's kernels), and each aphid is scored by its own channel's Fitness_i of eq. (24).

Choices where the paper is silent, each a field of :class:`TuneOptions`:

- **schedule**: ``joint`` searches the four spaces side by side (the paper's regular SMC, one
  set of Table 3 constants); ``angles-then-height`` first searches φ, θ, ψ with z held at the
  start gains, then z with the angles at their best (the paper's cascaded SMC, Table 4 then
  Table 5 constants). Default: the paper's for each controller. In an angles phase the step
  test keeps the height step unless ``angles_phase_height_step`` is False (default False:
  only angle errors count there, and the height channel is not tuned yet).
- **pairing** of the four spaces' aphids in one flight: ``index`` flies aphid j of every space
  together (the paper's "the c and k matrices each with four elements are loaded"); a space
  with fewer aphids fills its rows with its best so far. ``best`` flies each aphid with the
  other spaces at their best so far (clean credit, Σ n_s flights instead of max n_s).
- **box**: ``stable`` (default) or ``paper``. Table 3's angle interval k ∈ [30, 200] is beyond
  the sampled-data stability limit of the angle loops: inside the boundary layer the regular
  SMC is the linear loop ë = −(c + g k) ė − g k c e, and with the control held over a tick of
  T = 1/f its zero-order-hold discretization is stable only for (c + g k)·T < 2 (Jury), i.e.
  k < (2f − c)/g with g = l/I_x = 29.6 for φ, θ and 1/I_z = 70.4 for ψ: k < 26.8 (φ, θ) and
  k < 11.3 (ψ) at 400 Hz for c = 6.84, k < 67 and k < 28 at 1 kHz. Beyond it the loop chatters
  at the tick rate (measured: at 400 Hz U2 jumps by 3.6 N rms at k_φ = 28, none at 26; at
  1 kHz between 67 and 70), which eq. (25) barely sees (the MSE moves in the 3rd digit), so
  a tuner left there would pick chattering gains. Every k of Tables 2 and 6 for the angles
  (0.9-10) lies below 30. The stable box keeps the paper's c intervals and takes k from the
  paper's Lyapunov bound (eqs 26-28: k_φ, k_θ ≥ 0.562, k_ψ > 0) up to 90 % of the sampled
  limit at the box's largest c and the tuning loop rate; the cascaded inner k (the same rate
  loop with c_inner) is the paper's Table 4 box cut at the same limit. The z boxes are the
  paper's (their limit is about 780 N at 400 Hz).
- **integrator**: the paper tunes the regular SMC without its integrator (k_i = 0) and sets
  k_i = 2 afterwards. ``tune_without_integrator`` does that; by default the search flies the
  k_i the result will fly with (the start set's), so the reported fitness is the flown one.
- **final joint evaluation**: after the search, the ``final_top`` best distinct places of each
  space are combined (final_top⁴ sets), rounded to float32 as parameters travel, and flown
  together in one batch with the start set and with the best set the search flew whole and
  upright on the full test; the upright set with the largest total fitness is the result. So
  the result is never worse than the start set under the same test, its fitness is that of
  exactly the gains written to the ``.parm``, and it falls only when no candidate of the run
  flew (``TuneResult.flies`` False: ``gcs tune`` then writes no ``.parm`` and exits 4).
- **budget**: ``population_cap`` (default 12) caps each space's initial population (Tables
  3-5 give 80, 20 and 100), and ``generations`` (default 20) bounds each phase. Measured on
  the default step test from Table 2, seeds 0-9 (medians): the paper's populations and 40
  generations (the earlier default) fly 6008 (regular) and 3322 (cascaded) step-test flights
  to reach totals of 32.86 and 32.21; 20 aphids and 20 generations 1298 and 937 flights to
  32.78 and 32.26; the default 688 and 602 flights to 32.68 and 32.20 (Table 2: 31.33 and
  30.75; the start set is always a candidate, so any budget returns at least its fitness). At
  0.72 ms per flight on two idle cores that is about half a second of flights, beside about
  1.4 s of start-up (imports and the kernels' cache).

Tuning under a fault (section 5.2): ``faults`` is a schedule every flight of the search and the
final evaluation carries (``--fault motor1:speed:0.3`` is the paper's, from t = 0). Measured
with that fault: every preset of Tables 2 and 6 falls on the height step, alone or not (a
switching thrust k_z of 155-177 N drives every rotor to its limit, and motor 1, at
(1 − 0.3)² = 49 % of its thrust there, leaves an uncorrectable pitch torque; k_z up to about
30 N flies it). The fallen height flight scores z 0 and the attitude flight keeps its scores,
so the regular SMC's joint search finds a lower k_z that flies (seed 1: total 32.73). The
cascaded SMC searches z last, alone: when every z aphid's flight falls, every one scores 0,
none forages, and the space dies out in a generation (seed 1 with the default budget and with
the paper's populations: no set flies, exit 4; other seeds and budgets may find one).

Must not import: pymavlink, zenoh, or ``firmware_sim`` packages other than ``core`` and
``parameters``.
"""

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from firmware_sim.core.control import CG_SMC
from firmware_sim.core.faults import FaultSpec, fault_vector
from firmware_sim.core.fitness import StepFitness, StepTest, step_test_fitness
from firmware_sim.core.gains import Channels, ControllerGains
from firmware_sim.core.model import PELICAN, QuadrotorModel
from firmware_sim.core.smc import (
    CHANNELS,
    G_C,
    G_C_INNER,
    G_C_OUTER,
    G_K,
    G_K_INNER,
    G_K_OUTER,
)
from firmware_sim.parameters.controller import controller_gains, parameter_values
from gcs_tools.tuning.esa import (
    EsaError,
    EsaParameters,
    EsaResult,
    FloatArray,
    GenerationReport,
    SearchSpace,
    run_esa,
)

SCHEDULES = ("joint", "angles-then-height")
PAIRINGS = ("index", "best")
BOXES = ("stable", "paper")
ANGLES = (1, 2, 3)
HEIGHT = (0,)

TABLE3 = EsaParameters(
    prey_population=80,
    predator_population=5,
    initial_health=20.0,
    prey_gain=3.0,
    prey_hunger=0.98,
    prey_injury=0.8,
    attack_distance=0.05,
)
"""Regular SMC (Table 3 and section 3.3). Table 3 gives the attack distance for the angles
only; the height space uses the same."""
TABLE4 = EsaParameters(
    prey_population=20,
    predator_population=2,
    prey_gain=25.0,
    prey_hunger=0.999,
    prey_injury=0.99,
    attack_distance=0.3,
)
"""Cascaded SMC, angle spaces (Table 4 and section 3.3)."""
TABLE5 = replace(TABLE4, prey_population=100, predator_population=5, attack_distance=0.1)
"""Cascaded SMC, height space (Table 5 and section 3.3)."""

POPULATION_CAP = 12
"""Default cap on each space's initial aphid population: the budget that tunes either SMC from
Table 2 in about half a second of flights on two idle cores (module docstring)."""

SWITCHING_MARGIN = 0.9
"""The stable box's k reaches this fraction of the sampled-data limit."""
LYAPUNOV_K_MIN = (0.0, 0.562, 0.562, 0.0)
"""Eqs (26)-(28): the least switching gain per channel for s·ṡ < 0."""

SLOTS = {
    "regular": (G_C, G_K),
    "cascaded": (G_C_INNER, G_K_INNER, G_C_OUTER, G_K_OUTER),
}
"""Gain-vector slot (within the SMC block) of each coordinate of a channel's space."""
LABELS = {"regular": ("c", "k"), "cascaded": ("c_inner", "k_inner", "c_outer", "k_outer")}
FIELDS = {"regular": ("c", "k"), "cascaded": ("c_inner", "k_inner", "c_outer", "k_outer")}


class TuneError(EsaError):
    """A tuning option that cannot work; the message names the value."""


def control_gain(channel: int, model: QuadrotorModel = PELICAN) -> float:
    """g(X) of the controllers' model at level attitude for ``channel`` (0 z .. 3 ψ)."""
    return (
        1.0 / model.mass,
        model.arm_length / model.inertia_x,
        model.arm_length / model.inertia_y,
        1.0 / model.inertia_z,
    )[channel]


def switching_gain_limit(
    channel: int, c: float, loop_rate_hz: float, model: QuadrotorModel = PELICAN
) -> float:
    """The largest k for which the sampled loop (c + g k)·T < 2 is stable (module docstring)."""
    return (2.0 * loop_rate_hz - c) / control_gain(channel, model)


def _paper_space(controller: str, channel: int) -> tuple[list[float], list[float], list[float]]:
    """Lower, upper, step of the printed boxes (Tables 3-5)."""
    if controller == "regular":
        if channel == 0:
            return [1.0, 30.0], [20.0, 200.0], [0.2, 0.2]
        return [1.0, 30.0], [20.0, 200.0], [0.5, 5.0]
    if channel == 0:
        return [1.0, 1.0, 1.0, 1.0], [30.0, 70.0, 30.0, 5.0], [0.5] * 4
    inner_high = {1: (20.0, 20.0), 2: (20.0, 20.0), 3: (10.0, 15.0)}[channel]
    outer_high = {1: (10.0, 10.0), 2: (5.0, 5.0), 3: (5.0, 5.0)}[channel]
    return [1.0, 1.0, 1.0, 1.0], [*inner_high, *outer_high], [0.2] * 4


def search_space(
    controller: str,
    channel: int,
    box: str = "stable",
    loop_rate_hz: float = 400.0,
    model: QuadrotorModel = PELICAN,
) -> SearchSpace:
    """The search space of ``channel`` (0 z, 1 φ, 2 θ, 3 ψ) for ``controller``."""
    if box not in BOXES:
        raise TuneError(f"box {box!r} is not one of {', '.join(BOXES)}")
    lower, upper, step = _paper_space(controller, channel)
    if box == "stable" and channel != 0:
        c_max = upper[0]
        limit = SWITCHING_MARGIN * switching_gain_limit(channel, c_max, loop_rate_hz, model)
        if controller == "regular":
            # Table 3's k box lies wholly beyond the limit: from the Lyapunov bound up to it,
            # with the paper's relative step (5 in a box 170 wide).
            lower[1] = max(LYAPUNOV_K_MIN[channel], 0.1)
            upper[1] = round(limit, 2)
            step[1] = round((upper[1] - lower[1]) * 5.0 / 170.0, 3)
        else:
            upper[1] = round(min(upper[1], limit), 2)
        if upper[1] <= lower[1]:
            raise TuneError(
                f"loop rate {loop_rate_hz:g} Hz leaves no stable switching gain for "
                f"{CHANNELS[channel]} (limit {limit:.3g})"
            )
    return SearchSpace(
        name=CHANNELS[channel],
        labels=LABELS[controller],
        lower=tuple(lower),
        upper=tuple(upper),
        step=tuple(step),
    )


@dataclass(frozen=True)
class TuneOptions:
    """Everything a tuning run depends on besides the start gains and the seed."""

    controller: str = "regular"
    test: StepTest = field(default_factory=StepTest)
    schedule: str = ""
    """``joint`` or ``angles-then-height``; empty: the paper's for the controller."""
    pairing: str = "index"
    box: str = "stable"
    generations: int = 20
    """Cap on generations per phase."""
    patience: int = 10
    """End a phase after this many generations without a better place (0: never)."""
    faults: tuple[FaultSpec, ...] = ()
    final_top: int = 2
    """Best distinct places per space combined in the final joint evaluation."""
    seed_start: bool = True
    """Aphid 0 of every space starts at the start gains."""
    tune_without_integrator: bool = False
    angles_phase_height_step: bool = False
    eps_meaning: str = "improvement"
    esa_overrides: tuple[tuple[str, float], ...] = ()
    """(EsaParameters field, value) applied to every phase's constants, e.g. prey_population."""
    population_cap: int = POPULATION_CAP
    """Every space's initial aphid population is at most this (0: the tables' 80, 20 and 100);
    a ``prey_population`` in ``esa_overrides`` is taken as given."""

    def __post_init__(self) -> None:
        if self.controller not in SLOTS:
            raise TuneError(f"controller {self.controller!r} is not one of regular, cascaded")
        if self.schedule and self.schedule not in SCHEDULES:
            raise TuneError(f"schedule {self.schedule!r} is not one of {', '.join(SCHEDULES)}")
        if self.pairing not in PAIRINGS:
            raise TuneError(f"pairing {self.pairing!r} is not one of {', '.join(PAIRINGS)}")
        if self.box not in BOXES:
            raise TuneError(f"box {self.box!r} is not one of {', '.join(BOXES)}")
        if self.generations < 0:
            raise TuneError(f"generations {self.generations} must be >= 0")
        if self.final_top < 1:
            raise TuneError(f"final top {self.final_top} must be at least 1")
        if self.population_cap < 0 or 0 < self.population_cap < 4:
            raise TuneError(
                f"population cap {self.population_cap} must be 0 (the tables') or at least 4, "
                "the ESA's least living population"
            )
        valid = set(EsaParameters.__dataclass_fields__)
        for name, _ in self.esa_overrides:
            if name not in valid:
                raise TuneError(f"ESA parameter {name!r} is not one of {', '.join(sorted(valid))}")
        self.phases()  # the constants must build

    @property
    def effective_schedule(self) -> str:
        if self.schedule:
            return self.schedule
        return "joint" if self.controller == "regular" else "angles-then-height"

    def _constants(self, channels: tuple[int, ...]) -> list[EsaParameters]:
        out = []
        for channel in channels:
            base = TABLE3 if self.controller == "regular" else TABLE5 if channel == 0 else TABLE4
            base = replace(base, eps_meaning=self.eps_meaning)
            if self.population_cap:
                population = min(base.prey_population, self.population_cap)
                base = replace(base, prey_population=population)
            overrides = {name: value for name, value in self.esa_overrides}
            for name in ("prey_population", "predator_population", "lifetime", "min_population"):
                if name in overrides:
                    overrides[name] = int(overrides[name])
            out.append(replace(base, **overrides))  # type: ignore[arg-type]
        return out

    def phases(self) -> list[tuple[str, tuple[int, ...], list[EsaParameters]]]:
        """(name, channels, ESA constants per channel) in the order they are searched."""
        if self.effective_schedule == "joint":
            return [("joint", (0, 1, 2, 3), self._constants((0, 1, 2, 3)))]
        return [
            ("angles", ANGLES, self._constants(ANGLES)),
            ("height", HEIGHT, self._constants(HEIGHT)),
        ]

    def describe(self) -> dict[str, object]:
        """The options as JSON-ready values (for the report)."""
        return {
            "controller": self.controller,
            "schedule": self.effective_schedule,
            "pairing": self.pairing,
            "box": self.box,
            "generations": self.generations,
            "patience": self.patience,
            "final_top": self.final_top,
            "seed_start": self.seed_start,
            "tune_without_integrator": self.tune_without_integrator,
            "angles_phase_height_step": self.angles_phase_height_step,
            "eps_meaning": self.eps_meaning,
            "esa_overrides": dict(self.esa_overrides),
            "population_cap": self.population_cap,
            "faults": [
                {
                    "motors": list(f.motors),
                    "kind": f.kind,
                    "magnitude": f.magnitude,
                    "start_s": f.start_s,
                }
                for f in self.faults
            ],
            "step_test": {
                "duration_s": self.test.duration_s,
                "steps": self.test.steps,
                "height_m": self.test.height_m,
                "height_step_m": self.test.height_step_m,
                "angle_step_rad": self.test.angle_step_rad,
                "loop_rate_hz": self.test.loop_rate_hz,
                "sim_rate_hz": self.test.sim_rate_hz,
                "attitude_delay_s": self.test.attitude_delay_s,
            },
            "spaces": {
                CHANNELS[ch]: {
                    "labels": list(space.labels),
                    "lower": list(space.lower),
                    "upper": list(space.upper),
                    "step": list(space.step),
                }
                for ch in range(4)
                for space in [search_space(self.controller, ch, self.box, self.test.loop_rate_hz)]
            },
        }


@dataclass
class PhaseReport:
    """One phase of the search."""

    name: str
    channels: tuple[int, ...]
    result: EsaResult
    simulated_flights: int


@dataclass
class TuneResult:
    """The tuned gains and how they were found."""

    gains: ControllerGains
    """The chosen set, float32-rounded as the vehicle will hold it."""
    fitness: StepFitness
    """The chosen set on the full step test (B = 1): what its ``.parm`` flies."""
    start_fitness: StepFitness
    """The start set on the same test."""
    chosen: str
    """``tuned`` or ``start`` (no tuned combination beat the start set)."""
    flies: bool
    """The chosen set stays upright on every flight of the test. False only when no candidate
    of the run did (every flight the search flew whole fell, and so did the start set)."""
    phases: list[PhaseReport]
    wall_s: float
    simulated_flights: int
    """Step-test flights flown in all (search and final evaluation)."""
    simulations: int
    """Batched simulation calls (one per generation, plus the final evaluation)."""


def quantized(gains: ControllerGains) -> ControllerGains:
    """``gains`` as the vehicle holds them: through its parameters (REAL32) and back."""
    return controller_gains(parameter_values(gains))


def _with_channel(
    gains: ControllerGains, controller: str, channel: int, position: FloatArray
) -> ControllerGains:
    """``gains`` with ``channel``'s coordinates of ``controller`` set to ``position``."""
    block = gains.regular if controller == "regular" else gains.cascaded
    changes: dict[str, Channels] = {}
    for name, value in zip(FIELDS[controller], position, strict=True):
        values = list(getattr(block, name))
        values[channel] = float(value)
        changes[name] = (values[0], values[1], values[2], values[3])
    if controller == "regular":
        return replace(gains, regular=replace(gains.regular, **changes))
    return replace(gains, cascaded=replace(gains.cascaded, **changes))


def _position_of(gains: ControllerGains, controller: str, channel: int) -> FloatArray:
    block = gains.regular if controller == "regular" else gains.cascaded
    return np.array([getattr(block, name)[channel] for name in FIELDS[controller]])


ProgressCallback = Callable[[str, GenerationReport], None]
"""(phase name, report) after each generation."""


def _phase_progress(
    progress: ProgressCallback | None, phase: str
) -> Callable[[GenerationReport], None] | None:
    if progress is None:
        return None
    callback = progress

    def report(generation: GenerationReport) -> None:
        callback(phase, generation)

    return report


def tune(
    start: ControllerGains,
    options: TuneOptions,
    seed: int,
    progress: ProgressCallback | None = None,
) -> TuneResult:
    """Tune ``options.controller`` from ``start`` with the ESA; reproducible for a ``seed``."""
    started = time.perf_counter()
    controller = options.controller
    rng = np.random.default_rng(seed)
    start = quantized(replace(start, controller=controller))
    fault_row = fault_vector(list(options.faults))
    slots = SLOTS[controller]
    search_gains = start
    if options.tune_without_integrator and controller == "regular":
        search_gains = replace(start, regular=replace(start.regular, ki=(0.0, 0.0, 0.0, 0.0)))
    current = search_gains  # the best found so far, channel by channel
    phases: list[PhaseReport] = []
    flights = 0
    simulations = 0
    # The best set the search flew whole and upright on the full test: a final candidate, so
    # that a run in which any such flight flew never ends with a set that falls.
    best_flown: list[tuple[float, FloatArray]] = []
    for name, channels, constants in options.phases():
        test = options.test
        if name == "angles" and not options.angles_phase_height_step:
            test = replace(test, height_step_m=0.0)
        spaces = [search_space(controller, ch, options.box, test.loop_rate_hz) for ch in channels]
        base_vector = current.to_vector()
        phase_flights = 0

        def evaluate(
            positions: list[FloatArray],
            bests: list[FloatArray],
            base_vector: FloatArray = base_vector,
            channels: tuple[int, ...] = channels,
            test: StepTest = test,
        ) -> list[FloatArray]:
            nonlocal phase_flights
            counts = [p.shape[0] for p in positions]
            if options.pairing == "index":
                rows = max(max(counts), 1)
                vectors = np.tile(base_vector, (rows, 1))
                owners = [np.arange(n) for n in counts]
                for ch, pos, best in zip(channels, positions, bests, strict=True):
                    for coordinate, slot in enumerate(slots):
                        column = vectors[:, CG_SMC + slot + ch]
                        column[:] = best[coordinate]
                        column[: pos.shape[0]] = pos[:, coordinate]
            else:
                rows = max(sum(counts), 1)
                vectors = np.tile(base_vector, (rows, 1))
                for ch, best in zip(channels, bests, strict=True):
                    for coordinate, slot in enumerate(slots):
                        vectors[:, CG_SMC + slot + ch] = best[coordinate]
                owners = []
                first = 0
                for ch, pos in zip(channels, positions, strict=True):
                    block = slice(first, first + pos.shape[0])
                    for coordinate, slot in enumerate(slots):
                        vectors[block, CG_SMC + slot + ch] = pos[:, coordinate]
                    owners.append(np.arange(first, first + pos.shape[0]))
                    first += pos.shape[0]
            scored = step_test_fitness(vectors, test, fault_row)
            phase_flights += rows * test.flights_per_set
            if test == options.test:  # an angles phase without the height step is not the test
                totals = np.where(scored.upright, scored.total, -1.0)
                top = int(np.argmax(totals))
                if totals[top] >= 0.0 and (not best_flown or totals[top] > best_flown[0][0]):
                    best_flown[:] = [(float(totals[top]), vectors[top].copy())]
            return [scored.fitness[owner, ch] for owner, ch in zip(owners, channels, strict=True)]

        seeds: list[FloatArray | None] = [
            _position_of(current, controller, ch) if options.seed_start else None for ch in channels
        ]
        anchors = [_position_of(current, controller, ch) for ch in channels]
        result = run_esa(
            spaces,
            constants,
            evaluate,
            rng,
            options.generations,
            seeds=seeds,
            anchors=anchors,
            top_count=options.final_top,
            progress=_phase_progress(progress, name),
            patience=options.patience,
        )
        for ch, space_result in zip(channels, result.spaces, strict=True):
            current = _with_channel(current, controller, ch, space_result.best_position)
        phases.append(PhaseReport(name, channels, result, phase_flights))
        flights += phase_flights
        simulations += result.evaluate_calls
    # Final joint evaluation: combinations of each channel's best places, and the start set.
    tops: dict[int, FloatArray] = {}
    for phase in phases:
        for ch, space_result in zip(phase.channels, phase.result.spaces, strict=True):
            tops[ch] = space_result.top_positions
    candidates = [start]
    if best_flown:
        flown = start
        for ch in range(4):
            position = np.array([best_flown[0][1][CG_SMC + slot + ch] for slot in slots])
            flown = _with_channel(flown, controller, ch, position)
        candidates.append(quantized(flown))
    for combination in itertools.product(*(range(tops[ch].shape[0]) for ch in range(4))):
        gains = start
        for ch, index in enumerate(combination):
            gains = _with_channel(gains, controller, ch, tops[ch][index])
        candidates.append(quantized(gains))
    scored = step_test_fitness(
        np.stack([c.to_vector() for c in candidates]), options.test, fault_row
    )
    simulations += 1
    flights += len(candidates) * options.test.flights_per_set
    order = sorted(
        range(len(candidates)),
        key=lambda i: (bool(scored.upright[i]), float(scored.total[i]), -i),
        reverse=True,
    )
    pick = order[0]

    def row(i: int) -> StepFitness:
        return StepFitness(
            mse=scored.mse[i : i + 1], fitness=scored.fitness[i : i + 1],
            upright=scored.upright[i : i + 1],
        )  # fmt: skip

    return TuneResult(
        gains=candidates[pick],
        fitness=row(pick),
        start_fitness=row(0),
        chosen="start" if pick == 0 else "tuned",
        flies=bool(scored.upright[pick]),
        phases=phases,
        wall_s=time.perf_counter() - started,
        simulated_flights=flights,
        simulations=simulations,
    )


def gains_summary(gains: ControllerGains, controller: str) -> dict[str, dict[str, float]]:
    """The tuned controller's gains by channel and coordinate, for the JSON report."""
    block = gains.regular if controller == "regular" else gains.cascaded
    names = FIELDS[controller] + (("ki",) if controller == "regular" else ())
    return {
        CHANNELS[ch]: {name: float(getattr(block, name)[ch]) for name in names} for ch in range(4)
    }
