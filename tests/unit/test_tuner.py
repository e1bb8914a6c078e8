"""The SMC tuner (``gcs_tools.tuning.tuner``): search boxes, reproducibility, the final joint
evaluation and tuning under a fault, on short step tests and small populations.

The sampled-data limit of the angle loops, (c + g k)·T < 2, is pinned against the numbers a
person can redo by hand (g = l/I_x = 0.24/8.1e-3 for roll, 1/I_z = 1/14.2e-3 for yaw), and
against a flight: just above it the roll force chatters tick by tick, just below it does not.
"""

from dataclasses import replace

import numpy as np
import pytest

from firmware_sim.core import faults, gains, guidance, sim
from firmware_sim.core.control import O_CONTROLS
from firmware_sim.core.delay import no_delays
from firmware_sim.core.fitness import StepTest, step_test_fitness
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import VehicleState
from gcs_tools.tuning.esa import EsaError
from gcs_tools.tuning.tuner import (
    TuneOptions,
    quantized,
    search_space,
    switching_gain_limit,
    tune,
)

pytestmark = pytest.mark.unit

SMALL = TuneOptions(
    test=StepTest(duration_s=0.5, steps="simultaneous"),
    generations=3,
    final_top=1,
    esa_overrides=(("prey_population", 12.0), ("predator_population", 2.0)),
)


def test_the_sampled_data_limit_of_the_angle_loops() -> None:
    roll_gain = 0.24 / 8.1e-3
    assert switching_gain_limit(1, 6.84, 400.0) == pytest.approx((800 - 6.84) / roll_gain)
    assert switching_gain_limit(1, 6.84, 400.0) == pytest.approx(26.77, abs=0.01)
    assert switching_gain_limit(1, 6.84, 1000.0) == pytest.approx(67.27, abs=0.01)
    assert switching_gain_limit(3, 4.37, 400.0) == pytest.approx((800 - 4.37) * 14.2e-3)


def test_the_stable_box_holds_the_tables_angle_gains_and_the_paper_box_does_not() -> None:
    tables = [gains.TABLE2_REGULAR, gains.TABLE6_REGULAR]
    for channel in (1, 2, 3):
        stable = search_space("regular", channel, "stable", 400.0)
        paper = search_space("regular", channel, "paper", 400.0)
        assert (paper.lower[1], paper.upper[1]) == (30.0, 200.0)
        assert stable.upper[1] < switching_gain_limit(channel, stable.upper[0], 400.0)
        for table in tables:
            k = table.k[channel]
            assert stable.lower[1] <= k <= stable.upper[1], (channel, k, stable)
            assert not paper.lower[1] <= k <= paper.upper[1]
    assert search_space("regular", 0, "stable") == search_space("regular", 0, "paper")


def test_a_seed_reproduces_a_tuning_run() -> None:
    start = gains.preset("table2", "regular")
    first, again = tune(start, SMALL, seed=7), tune(start, SMALL, seed=7)
    other = tune(start, SMALL, seed=8)
    assert first.gains == again.gains
    np.testing.assert_array_equal(first.fitness.fitness, again.fitness.fitness)
    assert first.phases[0].result.spaces[0].population == (
        again.phases[0].result.spaces[0].population
    )
    assert other.gains != first.gains


def test_the_reported_fitness_is_that_of_the_returned_gains() -> None:
    result = tune(gains.preset("table2", "regular"), SMALL, seed=1)
    assert result.gains == quantized(result.gains), "the gains are as the vehicle holds them"
    flown = step_test_fitness(result.gains.to_vector()[None], SMALL.test)
    np.testing.assert_array_equal(flown.fitness, result.fitness.fitness)
    assert result.fitness.total[0] >= result.start_fitness.total[0]
    assert result.simulations == result.phases[0].result.evaluate_calls + 1


def test_the_cascaded_schedule_searches_angles_then_height() -> None:
    options = replace(SMALL, controller="cascaded")
    result = tune(gains.preset("table2", "cascaded"), options, seed=2)
    assert [(p.name, p.channels) for p in result.phases] == [
        ("angles", (1, 2, 3)),
        ("height", (0,)),
    ]
    assert [len(s.best_position) for s in result.phases[0].result.spaces] == [4, 4, 4]
    assert result.gains.controller == "cascaded"


def test_tuning_under_a_fault_flies_every_flight_with_it() -> None:
    fault = (faults.parse_fault("motor1:speed:0.3"),)
    start = gains.preset("table6", "regular")
    healthy = tune(start, SMALL, seed=1)
    faulty = tune(start, replace(SMALL, faults=fault), seed=1)
    assert faulty.start_fitness.total[0] < healthy.start_fitness.total[0] - 0.1
    flown = step_test_fitness(
        faulty.gains.to_vector()[None], SMALL.test, faults.fault_vector(list(fault))
    )
    np.testing.assert_array_equal(flown.fitness, faulty.fitness.fitness)


@pytest.mark.parametrize(
    ("options", "named"),
    [
        ({"controller": "pid"}, "pid"),
        ({"schedule": "height-first"}, "height-first"),
        ({"pairing": "random"}, "random"),
        ({"box": "huge"}, "huge"),
        ({"final_top": 0}, "final top 0"),
        ({"esa_overrides": (("appetite", 1.0),)}, "appetite"),
    ],
)
def test_bad_options_are_refused_by_name(options: dict[str, object], named: str) -> None:
    with pytest.raises(EsaError, match=named):
        TuneOptions(**options)  # type: ignore[arg-type]


def test_beyond_the_sampled_data_limit_the_roll_loop_chatters() -> None:
    # Roll step alone, regular SMC at 400 Hz: U2 is steady once the step is held just below
    # the limit, and jumps tick by tick just above it.
    c = gains.TABLE2_REGULAR.c[1]
    limit = switching_gain_limit(1, c, 400.0)
    sets = []
    for k in (0.97 * limit, 1.05 * limit):
        regular = replace(gains.TABLE2_REGULAR, k=(155.5, k, 7.86, 2.68))
        sets.append(replace(gains.preset("table2", "regular"), regular=regular))
    params = np.zeros((2, 8))
    params[:, 0] = 1.0
    params[:, 2] = 0.3  # roll step only
    _, _, records = sim.simulate(
        VehicleState.at_rest((0.0, 0.0, 1.0), batch=2).vector,
        gains.stack(sets),
        PELICAN.to_vector(),
        faults.no_faults(2),
        guidance.REF_ATTITUDE_STEP,
        params,
        400.0,
        3,
        400,
        0.0,
        1,
        no_delays(2),
        no_delays(2),
    )
    roll_force = sim.split_record(records)["control"][:, 200:, O_CONTROLS + 1]
    below, above = roll_force.std(axis=1)
    assert below < 0.01, f"U2 rms {below:.4f} N below the limit"
    assert above > 1.0, f"U2 rms {above:.4f} N above the limit"


REDUCED = TuneOptions(generations=4, population_cap=8, final_top=1)
"""The default step test (2 s, height step apart) at a fraction of the default search budget."""


@pytest.mark.parametrize("controller", ["regular", "cascaded"])
@pytest.mark.parametrize("seed", [0, 3])
def test_the_result_flies_and_beats_table2_on_the_default_test(controller: str, seed: int) -> None:
    start = gains.preset("table2", controller)
    table2 = step_test_fitness(quantized(start).to_vector()[None], StepTest())
    assert bool(table2.upright[0]), "Table 2 flies the default step test"
    result = tune(start, replace(REDUCED, controller=controller), seed)
    assert result.flies and bool(result.fitness.upright[0])
    assert result.chosen == "tuned", "the search beat the start set"
    assert result.fitness.total[0] > table2.total[0] + 0.3, (result.fitness.total, table2.total)
    flown = step_test_fitness(result.gains.to_vector()[None], StepTest())
    np.testing.assert_array_equal(flown.fitness, result.fitness.fitness)


def test_a_fallen_set_never_wins_and_a_run_where_nothing_flies_says_so() -> None:
    # Table 2's cascaded SMC falls on the 1 s simultaneous step: the start set cannot win,
    # and the search finds a set that flies.
    simultaneous = replace(
        SMALL,
        controller="cascaded",
        test=StepTest(duration_s=1.0, steps="simultaneous"),
        generations=4,
        esa_overrides=(("prey_population", 16.0),),
    )
    result = tune(gains.preset("table2", "cascaded"), simultaneous, seed=5)
    assert not bool(result.start_fitness.upright[0])
    np.testing.assert_array_equal(result.start_fitness.fitness, np.zeros((1, 4)))
    assert result.flies and result.chosen == "tuned" and result.fitness.total[0] > 25.0
    # Motor 1 at 10 % of its speed (1 % of its thrust) from t = 0: every set falls, and the
    # run reports that no set flies rather than return a fallen one.
    fault = (faults.parse_fault("motor1:speed:0.9"),)
    doomed = replace(REDUCED, controller="cascaded", faults=fault)
    falls = tune(gains.preset("table2", "cascaded"), doomed, seed=1)
    assert not falls.flies and not bool(falls.fitness.upright[0])
    assert falls.fitness.fitness[0, 0] == 0.0, "the fallen height flight scores 0"
