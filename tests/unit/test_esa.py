"""The ESA's rules (``gcs_tools.tuning.esa``) on toy fitness landscapes whose optimum is known.

Pins: it finds a known optimum in one and in several spaces searched side by side with one
``evaluate`` call per generation; every evaluated place stays in its box (step negation at the
bounds); births, the population cap and the lifetime; a ladybug eats a weaker aphid and a
stronger aphid escapes injured; a population that dies out is reported as extinct with the
best it had found; and a seed reproduces a run exactly.
"""

import numpy as np
import pytest

from gcs_tools.tuning.esa import (
    EsaError,
    EsaParameters,
    FloatArray,
    SearchSpace,
    run_esa,
)

pytestmark = pytest.mark.unit

BOX = SearchSpace("toy", ("x", "y"), (0.0, 0.0), (10.0, 10.0), (0.1, 0.1))
OPTIMUM = np.array([7.3, 2.4])


def bowl(positions: list[FloatArray], bests: list[FloatArray]) -> list[FloatArray]:
    return [1.0 / (((p - OPTIMUM) ** 2).sum(axis=1) + 0.1) for p in positions]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_it_finds_a_known_optimum(seed: int) -> None:
    result = run_esa([BOX], [EsaParameters()], bowl, np.random.default_rng(seed), 150)
    found = result.spaces[0]
    distance = float(np.linalg.norm(found.best_position - OPTIMUM))
    assert distance < 0.15, f"best {found.best_position} is {distance:.3f} from {OPTIMUM}"
    assert found.best_fitness > 1.0 / (0.15**2 + 0.1)
    assert found.best_history == sorted(found.best_history), "the best so far never worsens"


def test_spaces_side_by_side_share_one_evaluation_per_generation() -> None:
    optima = [np.array([1.0, 9.0]), np.array([5.0, 5.0]), np.array([9.5, 0.5])]
    calls: list[list[int]] = []

    def evaluate(positions: list[FloatArray], bests: list[FloatArray]) -> list[FloatArray]:
        calls.append([p.shape[0] for p in positions])
        return [
            1.0 / (((p - o) ** 2).sum(axis=1) + 0.1) for p, o in zip(positions, optima, strict=True)
        ]

    spaces = [BOX, BOX, BOX]
    result = run_esa(spaces, [EsaParameters()] * 3, evaluate, np.random.default_rng(5), 120)
    assert result.evaluate_calls == len(calls) == result.generations + 1
    for found, optimum in zip(result.spaces, optima, strict=True):
        assert np.linalg.norm(found.best_position - optimum) < 0.2, (found.best_position, optimum)
    assert calls[0] == [80, 80, 80]


def test_every_evaluated_place_stays_in_the_box() -> None:
    narrow = SearchSpace("edge", ("c", "k"), (1.0, 30.0), (2.0, 31.0), (0.5, 5.0))
    seen: list[FloatArray] = []

    def corner(positions: list[FloatArray], bests: list[FloatArray]) -> list[FloatArray]:
        seen.append(positions[0].copy())
        return [positions[0].sum(axis=1)]  # best at the upper corner

    result = run_esa([narrow], [EsaParameters()], corner, np.random.default_rng(3), 40)
    places = np.concatenate(seen)
    assert places[:, 0].min() >= 1.0 and places[:, 0].max() <= 2.0
    assert places[:, 1].min() >= 30.0 and places[:, 1].max() <= 31.0
    np.testing.assert_allclose(result.spaces[0].best_position, [2.0, 31.0], atol=0.5)


def test_births_fill_the_cap_and_the_first_generation_dies_of_age() -> None:
    # threshold mode with EpsF 0: every aphid forages every generation.
    everyone = EsaParameters(eps_meaning="threshold", eps_fitness=0.0, predator_population=0)
    result = run_esa([BOX], [everyone], bowl, np.random.default_rng(0), 12)
    population = result.spaces[0].population
    assert population[:3] == [80, 160, 160], population
    # The 80 of generation 0 forage and die at their 10th generation; the cap (160) was full,
    # so they left no babies that time.
    assert population[10] == 80, population
    assert population[9] == 160, population
    assert result.spaces[0].extinct_generation is None


def test_a_ladybug_eats_a_weaker_aphid_and_multiplies() -> None:
    # Nobody forages (health × 0.98 each generation, threshold 10 so hunger alone kills no
    # one soon); the ladybugs reach everything and are healthier (20, then 24) than the prey.
    hungry = EsaParameters(
        eps_meaning="threshold", eps_fitness=1e9, health_threshold=10.0, attack_distance=1e9,
        lifetime=100,
    )  # fmt: skip
    result = run_esa([BOX], [hungry], bowl, np.random.default_rng(0), 2)
    assert result.spaces[0].population == [80, 75, 65]


def test_a_stronger_aphid_escapes_injured_and_the_ladybug_starves() -> None:
    # Everyone forages (health 60 > the ladybugs' 20): attacked aphids escape, none is eaten;
    # the ladybugs starve (20 × 0.8 < 20) and die after their first generation.
    fed = EsaParameters(eps_meaning="threshold", eps_fitness=0.0, attack_distance=1e9, max_prey=80)
    result = run_esa([BOX], [fed], bowl, np.random.default_rng(0), 3)
    assert result.spaces[0].population == [80, 80, 80, 80]


def test_a_population_that_dies_out_is_reported_extinct_with_its_best() -> None:
    flat_calls: list[int] = []

    def flat(positions: list[FloatArray], bests: list[FloatArray]) -> list[FloatArray]:
        flat_calls.append(positions[0].shape[0])
        return [np.ones(positions[0].shape[0])]  # no place is better than another

    result = run_esa([BOX], [EsaParameters()], flat, np.random.default_rng(0), 50)
    found = result.spaces[0]
    assert found.extinct_generation == 1
    assert result.stopped == "extinct" and result.generations == 1
    assert found.population == [80, 0]
    assert found.best_fitness == 1.0 and found.best_position.shape == (2,)
    assert flat_calls == [80, 80], "no evaluation after the extinction"


def test_one_extinct_space_does_not_stop_the_others() -> None:
    def mixed(positions: list[FloatArray], bests: list[FloatArray]) -> list[FloatArray]:
        return [
            np.ones(positions[0].shape[0]),
            1.0 / (((positions[1] - OPTIMUM) ** 2).sum(1) + 0.1),
        ]

    result = run_esa([BOX, BOX], [EsaParameters()] * 2, mixed, np.random.default_rng(1), 30)
    assert result.spaces[0].extinct_generation == 1
    assert result.spaces[1].extinct_generation is None
    assert result.generations == 30


def test_a_seed_reproduces_a_run_exactly() -> None:
    def run(seed: int) -> tuple[FloatArray, list[int], list[float]]:
        out = run_esa([BOX], [EsaParameters()], bowl, np.random.default_rng(seed), 30)
        found = out.spaces[0]
        return found.best_position, found.population, found.best_history

    first, again, other = run(42), run(42), run(43)
    np.testing.assert_array_equal(first[0], again[0])
    assert first[1:] == again[1:]
    assert first[1] != other[1]


def test_the_seed_point_is_evaluated_first() -> None:
    seen: list[FloatArray] = []

    def record(positions: list[FloatArray], bests: list[FloatArray]) -> list[FloatArray]:
        seen.append(positions[0].copy())
        return bowl(positions, bests)

    start = np.array([7.3, 2.4])
    result = run_esa([BOX], [EsaParameters()], record, np.random.default_rng(0), 0, seeds=[start])
    np.testing.assert_array_equal(seen[0][0], start)
    np.testing.assert_array_equal(result.spaces[0].best_position, start)


@pytest.mark.parametrize(
    ("build", "named"),
    [
        (lambda: EsaParameters(eps_meaning="sometimes"), "sometimes"),
        (lambda: EsaParameters(prey_population=0), "prey_population 0"),
        (lambda: EsaParameters(prey_gain=-1.0), "prey_gain -1.0"),
        (lambda: SearchSpace("s", ("c",), (2.0,), (1.0,), (0.1,)), r"\[2.0, 1.0\]"),
        (lambda: SearchSpace("s", ("c",), (0.0,), (1.0,), (0.0,)), "step 0.0"),
    ],
)
def test_bad_parameters_are_refused_by_name(build: "object", named: str) -> None:
    with pytest.raises(EsaError, match=named):
        build()  # type: ignore[operator]
