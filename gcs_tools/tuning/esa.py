"""The ecological systems algorithm (ESA) of section 3.1-3.3, vectorized over the population.

Agents (aphids) and predators (ladybugs) live in bounded search spaces, one space per tuned
variable. The engine knows nothing of quadrotors: it hands the positions of every space's
living aphids to an ``evaluate`` callback once per generation (so a caller can fly the whole
population in one batched simulation) and gets one fitness per aphid back.

One generation, for each space that is not extinct, in this order:

1. **Move.** Every living aphid and ladybug steps each coordinate by ± its step size (random
   sign). A step that would leave the box is negated ("directed towards the space by negating
   the last step direction", section 3.3); a box narrower than one step clips.
2. **Evaluate** the aphids at their new places (one ``evaluate`` call for all spaces).
3. **Forage.** An aphid forages when the fitness at its new place passes EpsF (see
   ``EPS_MEANINGS``): its health is multiplied by AugA and it gives birth to one baby at its
   place (health = initial health, age 0); otherwise its health is multiplied by DecA. The
   population is capped at ``max_prey`` (the fittest parents give birth first).
4. **Predation.** Each ladybug attacks the nearest aphid within the attack distance (Euclidean,
   in the space's own units, as the paper's step sizes are). A healthier ladybug eats it
   (the aphid dies; the ladybug's health × Aug and it gives birth to a ladybug baby); otherwise
   the aphid escapes ``escape_steps`` steps in a random direction, injured (health × Dec). A
   ladybug that did not eat starves (health × DecP).
5. **Deaths.** Any individual whose health falls below the threshold dies, and so does one
   that has lived ``lifetime`` generations. A space whose aphid population falls below
   ``min_population`` goes **extinct**: it stops searching, keeps the best it found, and the
   result says at which generation (the paper: "in some scarce cases the algorithm search
   individuals extinct"). Extinction of the whole search is the ESA's normal end; the
   ``generations`` cap bounds it.

Health factors are multiplicative ("increases by a factor of AugA"). With the paper's initial
health equal to its threshold (20), an aphid that does not forage at its first move dies
(20 × 0.98 < 20): selection is that sharp by design.

**EpsF.** The paper calls EpsF (0.01) "the minimum accepted value to increase the health of an
aphid". Read as an absolute fitness threshold it accepts every flight whose MSE is under 99.9,
so every aphid would forage and the population would never shrink (the ESA would be a random
walk). The default reading, ``improvement``, makes foraging mean "this place is better than my
last one by at least EpsF" (a newborn compares with its parent's place); ``threshold`` is the
literal reading, kept as an option.

The best place each space ever evaluated is kept (with its ``top_count`` runners-up), so
extinction never loses a result. All randomness comes from one ``numpy.random.Generator``
drawn in a fixed order, so a seed reproduces a run exactly.

Must not import: anything of the project but ``gcs_tools.errors``; no third-party package but
numpy (the engine is pure numpy; the flight core comes in through the caller's ``evaluate``).
"""

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gcs_tools.errors import GcsError

FloatArray = NDArray[np.float64]

EPS_MEANINGS = ("improvement", "threshold")
"""How EpsF decides that an aphid foraged: its fitness rose by at least EpsF over its last
place (``improvement``, default), or its fitness is at least EpsF (``threshold``, literal)."""


class EsaError(GcsError, ValueError):
    """A search space or ESA parameter that cannot work; the message names the value."""


@dataclass(frozen=True)
class SearchSpace:
    """A box with a step size per coordinate; ``labels`` name the coordinates (e.g. c, k)."""

    name: str
    labels: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    step: tuple[float, ...]

    def __post_init__(self) -> None:
        sizes = {len(self.labels), len(self.lower), len(self.upper), len(self.step)}
        if len(sizes) != 1 or not self.labels:
            raise EsaError(f"search space {self.name}: labels, bounds and steps differ in length")
        for label, low, high, step in zip(
            self.labels, self.lower, self.upper, self.step, strict=True
        ):
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise EsaError(f"search space {self.name}: {label} box [{low}, {high}] is empty")
            if not (math.isfinite(step) and step > 0.0):
                raise EsaError(f"search space {self.name}: {label} step {step} must be positive")

    @property
    def dimension(self) -> int:
        return len(self.labels)


@dataclass(frozen=True)
class EsaParameters:
    """The constants of section 3.3 (defaults: the regular SMC's, Table 3 and the text)."""

    prey_population: int = 80
    predator_population: int = 5
    initial_health: float = 20.0
    health_threshold: float = 20.0
    prey_gain: float = 3.0
    """AugA: aphid health factor when it forages."""
    prey_hunger: float = 0.98
    """DecA: aphid health factor when it does not."""
    prey_injury: float = 0.8
    """Dec: aphid health factor after escaping an attack."""
    predator_gain: float = 1.2
    """Aug: ladybug health factor when it eats."""
    predator_hunger: float = 0.8
    """DecP: ladybug health factor when it does not."""
    lifetime: int = 10
    """Generations an individual lives at most."""
    eps_fitness: float = 0.01
    """EpsF."""
    eps_meaning: str = "improvement"
    min_population: int = 4
    """Fewer living aphids than this: the space is extinct."""
    attack_distance: float = 0.05
    escape_steps: float = 2.0
    """How many steps an aphid that escapes a ladybug jumps (the paper: "rapidly")."""
    max_prey: int = 0
    """Population cap (bounds the batch); 0 means twice ``prey_population``."""
    max_predators: int = 0
    """Ladybug cap; 0 means twice ``predator_population``."""

    def __post_init__(self) -> None:
        if self.eps_meaning not in EPS_MEANINGS:
            raise EsaError(
                f"EpsF meaning {self.eps_meaning!r} is not one of {', '.join(EPS_MEANINGS)}"
            )
        for name in ("prey_population", "lifetime", "min_population"):
            if getattr(self, name) < 1:
                raise EsaError(f"ESA {name} {getattr(self, name)} must be at least 1")
        if self.predator_population < 0:
            raise EsaError(f"ESA predator_population {self.predator_population} is negative")
        for name in ("prey_gain", "prey_hunger", "prey_injury", "predator_gain"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise EsaError(f"ESA {name} {value} must be positive")

    @property
    def prey_capacity(self) -> int:
        return self.max_prey if self.max_prey > 0 else 2 * self.prey_population

    @property
    def predator_capacity(self) -> int:
        return self.max_predators if self.max_predators > 0 else 2 * self.predator_population


@dataclass
class SpaceResult:
    """What the search found in one space."""

    space: SearchSpace
    best_position: FloatArray
    best_fitness: float
    top_positions: FloatArray
    """(≤ top_count, d) the best distinct places ever evaluated, best first."""
    top_fitness: FloatArray
    extinct_generation: int | None = None
    """The generation at which the aphids fell below the minimum population, or None."""
    population: list[int] = field(default_factory=list)
    """Living aphids after each generation (generation 0: the initial population)."""
    best_history: list[float] = field(default_factory=list)
    """Best fitness so far after each generation."""
    evaluations: int = 0


@dataclass(frozen=True)
class GenerationReport:
    """Handed to the progress callback after each generation."""

    generation: int
    generations: int
    populations: tuple[int, ...]
    best_fitness: tuple[float, ...]
    extinct: tuple[bool, ...]


Evaluate = Callable[[list[FloatArray], list[FloatArray]], list[FloatArray]]
"""(positions per space (n_s, d_s), best place so far per space (d_s,)) → fitness per space
(n_s,). A space that is extinct gets an empty (0, d_s) array."""


class _Population:
    """One space's aphids and ladybugs as fixed-capacity arrays with an alive mask."""

    def __init__(
        self,
        space: SearchSpace,
        parameters: EsaParameters,
        rng: np.random.Generator,
        seed_position: FloatArray | None,
        top_count: int,
    ) -> None:
        self.space = space
        self.p = parameters
        self.lower = np.asarray(space.lower, dtype=np.float64)
        self.upper = np.asarray(space.upper, dtype=np.float64)
        self.step = np.asarray(space.step, dtype=np.float64)
        d = space.dimension
        capacity = parameters.prey_capacity
        self.position = np.zeros((capacity, d))
        self.health = np.zeros(capacity)
        self.age = np.zeros(capacity, dtype=np.int64)
        self.alive = np.zeros(capacity, dtype=bool)
        self.last_fitness = np.full(capacity, -math.inf)
        n = min(parameters.prey_population, capacity)
        self.position[:n] = rng.uniform(self.lower, self.upper, size=(n, d))
        if seed_position is not None:
            self.position[0] = np.clip(seed_position, self.lower, self.upper)
        self.health[:n] = parameters.initial_health
        self.alive[:n] = True
        predators = parameters.predator_capacity
        self.predator_position = np.zeros((predators, d))
        self.predator_health = np.zeros(predators)
        self.predator_age = np.zeros(predators, dtype=np.int64)
        self.predator_alive = np.zeros(predators, dtype=bool)
        m = min(parameters.predator_population, predators)
        self.predator_position[:m] = rng.uniform(self.lower, self.upper, size=(m, d))
        self.predator_health[:m] = parameters.initial_health
        self.predator_alive[:m] = True
        self.top_count = top_count
        self.top_position = np.zeros((0, d))
        self.top_fitness = np.zeros(0)
        self.extinct_generation: int | None = None
        self.evaluations = 0

    @property
    def extinct(self) -> bool:
        return self.extinct_generation is not None

    def living(self) -> FloatArray:
        return self.position[self.alive]

    def best(self) -> FloatArray | None:
        return self.top_position[0].copy() if self.top_fitness.size else None

    def _step(self, position: FloatArray, rng: np.random.Generator, scale: float) -> FloatArray:
        signs = rng.choice(np.array([-1.0, 1.0]), size=position.shape)
        move = signs * self.step * scale
        moved = position + move
        outside = (moved < self.lower) | (moved > self.upper)
        moved = np.where(outside, position - move, moved)  # negate the step at the bounds
        return np.asarray(np.clip(moved, self.lower, self.upper))

    def move(self, rng: np.random.Generator) -> None:
        self.position[self.alive] = self._step(self.position[self.alive], rng, 1.0)
        live = self.predator_alive
        self.predator_position[live] = self._step(self.predator_position[live], rng, 1.0)

    def _remember(self, positions: FloatArray, fitness: FloatArray) -> None:
        """Merge evaluated places into the archive of the best distinct ones."""
        merged_position = np.concatenate([self.top_position, positions])
        merged_fitness = np.concatenate([self.top_fitness, fitness])
        finite = np.isfinite(merged_fitness)
        merged_position, merged_fitness = merged_position[finite], merged_fitness[finite]
        order = np.argsort(-merged_fitness, kind="stable")
        keep_position: list[FloatArray] = []
        keep_fitness: list[float] = []
        for index in order:
            candidate = merged_position[index]
            if any(np.array_equal(candidate, kept) for kept in keep_position):
                continue
            keep_position.append(candidate)
            keep_fitness.append(float(merged_fitness[index]))
            if len(keep_position) == self.top_count:
                break
        d = self.space.dimension
        self.top_position = np.array(keep_position).reshape(-1, d)
        self.top_fitness = np.array(keep_fitness)

    def first_evaluation(self, fitness: FloatArray) -> None:
        self.last_fitness[self.alive] = fitness
        self.evaluations += fitness.size
        self._remember(self.living(), fitness)

    def generation(self, number: int, fitness: FloatArray, rng: np.random.Generator) -> None:
        p = self.p
        self.evaluations += fitness.size
        index = np.flatnonzero(self.alive)
        self._remember(self.position[index], fitness)
        if p.eps_meaning == "improvement":
            forage = fitness - self.last_fitness[index] >= p.eps_fitness
        else:
            forage = fitness >= p.eps_fitness
        self.health[index] *= np.where(forage, p.prey_gain, p.prey_hunger)
        self.last_fitness[index] = fitness
        self.age[index] += 1
        # Births: one baby per foraging aphid, fittest parents first, while there is room.
        parents = index[forage][np.argsort(-fitness[forage], kind="stable")]
        free = np.flatnonzero(~self.alive)[: parents.size]
        parents = parents[: free.size]
        self.position[free] = self.position[parents]
        self.health[free] = p.initial_health
        self.age[free] = 0
        self.last_fitness[free] = self.last_fitness[parents]
        self.alive[free] = True
        self._predation(rng)
        self.alive &= (self.health >= p.health_threshold) & (self.age < p.lifetime)
        self.predator_alive &= (self.predator_health >= p.health_threshold) & (
            self.predator_age < p.lifetime
        )
        if int(self.alive.sum()) < p.min_population:
            self.extinct_generation = number

    def _predation(self, rng: np.random.Generator) -> None:
        p = self.p
        for hunter in np.flatnonzero(self.predator_alive):
            self.predator_age[hunter] += 1
            prey = np.flatnonzero(self.alive)
            ate = False
            if prey.size:
                offset = self.position[prey] - self.predator_position[hunter]
                distance = np.sqrt((offset * offset).sum(axis=1))
                nearest = int(np.argmin(distance))
                if distance[nearest] <= p.attack_distance:
                    victim = prey[nearest]
                    if self.predator_health[hunter] > self.health[victim]:
                        self.alive[victim] = False
                        ate = True
                    else:
                        escaped = self._step(self.position[victim][None], rng, p.escape_steps)
                        self.position[victim] = escaped[0]
                        self.health[victim] *= p.prey_injury
            if ate:
                self.predator_health[hunter] *= p.predator_gain
                free = np.flatnonzero(~self.predator_alive)
                if free.size:
                    baby = free[0]
                    self.predator_position[baby] = self.predator_position[hunter]
                    self.predator_health[baby] = p.initial_health
                    self.predator_age[baby] = 0
                    self.predator_alive[baby] = True
            else:
                self.predator_health[hunter] *= p.predator_hunger


@dataclass
class EsaResult:
    """One ESA run over several spaces searched side by side."""

    spaces: list[SpaceResult]
    generations: int
    """Generations run (the initial evaluation not counted)."""
    evaluate_calls: int
    """How many times ``evaluate`` ran (one batched simulation each)."""
    stopped: str = "generations"
    """Why the search ended: ``generations`` (the cap), ``extinct`` (every space), or
    ``converged`` (``patience`` generations without a better place)."""


def run_esa(
    spaces: Sequence[SearchSpace],
    parameters: Sequence[EsaParameters],
    evaluate: Evaluate,
    rng: np.random.Generator,
    generations: int,
    seeds: Sequence[FloatArray | None] | None = None,
    anchors: Sequence[FloatArray] | None = None,
    top_count: int = 1,
    progress: Callable[[GenerationReport], None] | None = None,
    patience: int = 0,
) -> EsaResult:
    """Search ``spaces`` side by side for at most ``generations`` generations.

    ``seeds`` (optional, per space) places aphid 0 of a space at a given point (clipped into
    the box), e.g. the gains a vehicle flies now. ``anchors`` (per space) is what ``evaluate``
    gets as the "best so far" before a space has evaluated anything; default the box centre.
    ``patience`` > 0 ends the search once that many generations in a row improved no space's
    best (``EsaResult.stopped`` says why the search ended).
    """
    if len(parameters) != len(spaces):
        raise EsaError(f"{len(spaces)} search spaces but {len(parameters)} parameter sets")
    if generations < 0:
        raise EsaError(f"generations {generations} must be >= 0")
    seed_list: Sequence[FloatArray | None] = seeds if seeds is not None else [None] * len(spaces)
    populations = [
        _Population(space, params, rng, seed, max(1, top_count))
        for space, params, seed in zip(spaces, parameters, seed_list, strict=True)
    ]
    if anchors is None:
        anchors = [0.5 * (pop.lower + pop.upper) for pop in populations]

    def bests() -> list[FloatArray]:
        out: list[FloatArray] = []
        for pop, anchor in zip(populations, anchors, strict=True):
            best = pop.best()
            out.append(best if best is not None else np.asarray(anchor, dtype=np.float64))
        return out

    def positions() -> list[FloatArray]:
        return [
            pop.living() if not pop.extinct else np.zeros((0, pop.space.dimension))
            for pop in populations
        ]

    history_population: list[list[int]] = [[] for _ in populations]
    history_best: list[list[float]] = [[] for _ in populations]

    def record(number: int) -> None:
        for i, pop in enumerate(populations):
            history_population[i].append(int(pop.alive.sum()))
            history_best[i].append(float(pop.top_fitness[0]) if pop.top_fitness.size else -1.0)
        if progress is not None:
            progress(
                GenerationReport(
                    generation=number,
                    generations=generations,
                    populations=tuple(h[-1] for h in history_population),
                    best_fitness=tuple(h[-1] for h in history_best),
                    extinct=tuple(pop.extinct for pop in populations),
                )
            )

    calls = 1
    for pop, fitness in zip(populations, evaluate(positions(), bests()), strict=True):
        pop.first_evaluation(np.asarray(fitness, dtype=np.float64))
    record(0)
    ran = 0
    stopped = "generations"
    stale = 0
    for number in range(1, generations + 1):
        if all(pop.extinct for pop in populations):
            stopped = "extinct"
            break
        if patience > 0 and stale >= patience:
            stopped = "converged"
            break
        before = [float(pop.top_fitness[0]) for pop in populations]
        for pop in populations:
            if not pop.extinct:
                pop.move(rng)
        results = evaluate(positions(), bests())
        calls += 1
        for pop, fitness in zip(populations, results, strict=True):
            if not pop.extinct:
                pop.generation(number, np.asarray(fitness, dtype=np.float64), rng)
        ran = number
        improved = any(
            float(pop.top_fitness[0]) > old for pop, old in zip(populations, before, strict=True)
        )
        stale = 0 if improved else stale + 1
        record(number)
    else:
        if all(pop.extinct for pop in populations):
            stopped = "extinct"

    spaces_out = [
        SpaceResult(
            space=pop.space,
            best_position=pop.top_position[0].copy(),
            best_fitness=float(pop.top_fitness[0]),
            top_positions=pop.top_position.copy(),
            top_fitness=pop.top_fitness.copy(),
            extinct_generation=pop.extinct_generation,
            population=history_population[i],
            best_history=history_best[i],
            evaluations=pop.evaluations,
        )
        for i, pop in enumerate(populations)
    ]
    return EsaResult(spaces=spaces_out, generations=ran, evaluate_calls=calls, stopped=stopped)
