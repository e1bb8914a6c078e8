"""The tuning fitness of eqs (24)-(25) on the step test of section 3.2 (``core.fitness``).

Pins: eq. (24) on known MSEs; the batched fitness equals one flight per set computed from the
simulation's metrics by hand; the default test (height step apart from the attitude steps),
which every preset of Tables 2 and 6 flies, with its figures; simultaneous versus separate
steps; a fallen flight scores 0 on the channels scored on it; a fault changes the figures as
it should; bad options are refused by name.
"""

import numpy as np
import pytest

from firmware_sim.core import faults, fitness, gains, guidance, sim
from firmware_sim.core.delay import no_delays
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import VehicleState

pytestmark = pytest.mark.unit

SHORT = fitness.StepTest(duration_s=1.0, steps="simultaneous")


def test_eq24_on_known_mse() -> None:
    got = fitness.fitness_from_mse(np.array([0.0, 0.1, 0.9, 9.9]))
    np.testing.assert_allclose(got, [10.0, 5.0, 1.0, 0.1], rtol=1e-15)


def test_batched_fitness_equals_one_flight_by_hand() -> None:
    sets = [gains.preset("table6", "regular"), gains.preset("table2", "cascaded")]
    result = fitness.step_test_fitness(gains.stack(sets), SHORT)
    for row, chosen in enumerate(sets):
        _, metrics, _ = sim.simulate(
            VehicleState.at_rest((0.0, 0.0, 1.0)).vector,
            chosen.to_vector()[None],
            PELICAN.to_vector(),
            faults.no_faults(1),
            guidance.REF_ATTITUDE_STEP,
            guidance.PAPER_TUNING_STEP[None].copy(),
            400.0,
            3,
            400,
            0.0,
            0,
            no_delays(1),
            no_delays(1),
        )
        squared = metrics[0, sim.MT_SQUARED_ERROR : sim.MT_SQUARED_ERROR + 4]
        np.testing.assert_allclose(result.mse[row], squared / 400, rtol=1e-12)
        upright = metrics[0, sim.MT_UPRIGHT] == 1.0
        expected = 1.0 / (squared / 400 + 0.1) if upright else np.zeros(4)
        np.testing.assert_allclose(result.fitness[row], expected, rtol=1e-12)
        np.testing.assert_allclose(fitness.fitness_from_metrics(metrics[0], 400), expected)
    assert result.total.shape == (2,)
    # Table 6 regular flies the simultaneous step, Table 2 cascaded falls (and scores 0).
    assert list(result.upright) == [True, False]
    assert np.all(result.fitness[0] > 0.0) and np.all(result.fitness[0] <= 10.0)


def test_paper_step_matches_the_guidance_preset() -> None:
    np.testing.assert_array_equal(SHORT.reference_params()[0], guidance.PAPER_TUNING_STEP)


DEFAULT_TOTALS = {
    ("regular", "table2"): 31.33,
    ("regular", "table6"): 32.15,
    ("cascaded", "table2"): 30.75,
    ("cascaded", "table6"): 31.03,
}
"""Total fitness of each preset on the default test (docs/paper-reproduction.md section 5)."""


def test_the_default_test_steps_height_apart_and_every_preset_flies_it() -> None:
    test = fitness.StepTest()
    assert (test.steps, test.duration_s, test.flights_per_set) == ("height-apart", 2.0, 2)
    params = test.reference_params()
    np.testing.assert_array_equal(params[:, :5], [[1.0, 1.0, 0, 0, 0], [1.0, 0, 0.3, 0.3, 0.3]])
    presets = list(DEFAULT_TOTALS)
    sets = gains.stack([gains.preset(name, controller) for controller, name in presets])
    scored = fitness.step_test_fitness(sets, test)
    assert bool(np.all(scored.upright)), scored.upright
    np.testing.assert_allclose(scored.total, list(DEFAULT_TOTALS.values()), atol=0.006)
    # z is scored on the height flight, the angles on the attitude flight
    one = fitness.step_test_fitness(sets[:1], fitness.StepTest(steps="separate"))
    np.testing.assert_allclose(scored.fitness[0, 0], one.fitness[0, 0], rtol=1e-12)


def test_attitude_steps_after_the_height_step_on_one_flight() -> None:
    # Table 2 cascaded flies the attitude steps 1 s after the climb for 1 s, falls within 2 s.
    test = fitness.StepTest(duration_s=2.0, steps="simultaneous", attitude_delay_s=1.0)
    assert test.reference_params()[0, 6] == 1.0
    table2 = gains.stack([gains.preset("table2", "cascaded")])
    assert bool(fitness.step_test_fitness(table2, test).upright[0])
    longer = fitness.StepTest(duration_s=3.0, steps="simultaneous", attitude_delay_s=1.0)
    assert not bool(fitness.step_test_fitness(table2, longer).upright[0])


def test_separate_steps_score_each_channel_on_its_own_flight() -> None:
    test = fitness.StepTest(duration_s=1.0, steps="separate")
    params = test.reference_params()
    assert params.shape == (4, 8)
    np.testing.assert_array_equal(params[:, 1:5], np.diag([1.0, 0.3, 0.3, 0.3]))
    table2_cascaded = gains.stack([gains.preset("table2", "cascaded")])
    separate = fitness.step_test_fitness(table2_cascaded, test)
    simultaneous = fitness.step_test_fitness(table2_cascaded, SHORT)
    # Table 2 cascaded falls when the height and tilt steps come together, not one at a time.
    assert bool(separate.upright[0]) and not bool(simultaneous.upright[0])
    assert separate.total[0] > simultaneous.total[0] + 10.0, (separate.total, simultaneous.total)


def test_a_fallen_flight_scores_zero_and_keeps_its_errors() -> None:
    sets = gains.stack([gains.preset("table6", "regular"), gains.preset("table2", "cascaded")])
    scored = fitness.step_test_fitness(sets, SHORT)
    assert list(scored.upright) == [True, False]
    np.testing.assert_array_equal(scored.fitness[0], fitness.fitness_from_mse(scored.mse[0]))
    np.testing.assert_array_equal(scored.fitness[1], np.zeros(4))
    assert scored.mse[1, 1] > 0.1, scored.mse  # the fallen flight's roll error is large


def test_a_motor_fault_lowers_the_fitness() -> None:
    table6 = gains.stack([gains.preset("table6", "regular")])
    healthy = fitness.step_test_fitness(table6, SHORT)
    faulty = fitness.step_test_fitness(
        table6, SHORT, faults.fault_vector([faults.parse_fault("motor1:speed:0.3")])
    )
    assert faulty.total[0] < healthy.total[0] - 0.1, (faulty.total, healthy.total)


@pytest.mark.parametrize(
    ("options", "named"),
    [
        ({"steps": "sequential"}, "sequential"),
        ({"duration_s": -1.0}, "-1.0"),
        ({"duration_s": 1e-4}, "0.0001"),
        ({"sim_rate_hz": 1000}, "1000"),
        ({"steps": "simultaneous", "attitude_delay_s": 2.0}, "2.0"),
        ({"steps": "separate", "attitude_delay_s": 0.5}, "separate"),
    ],
)
def test_bad_options_are_refused_by_name(options: dict[str, object], named: str) -> None:
    with pytest.raises(ConfigError, match=named):
        fitness.StepTest(**options)  # type: ignore[arg-type]


def test_with_separate_steps_a_fall_zeroes_only_the_channel_scored_on_it() -> None:
    # Under a 30 % speed loss of motor 1 from t = 0, Table 2's regular SMC falls on the height
    # step (k_z saturates the collective thrust) and holds the angle steps one at a time.
    fault = faults.fault_vector([faults.parse_fault("motor1:speed:0.3")])
    table2 = gains.stack([gains.preset("table2", "regular")])
    test = fitness.StepTest(duration_s=1.0, steps="separate")
    scored = fitness.step_test_fitness(table2, test, fault)
    assert not bool(scored.upright[0])
    assert scored.fitness[0, 0] == 0.0
    np.testing.assert_array_equal(
        scored.fitness[0, 1:3], fitness.fitness_from_mse(scored.mse[0, 1:3])
    )
    assert np.all(scored.fitness[0, 1:3] > 5.0), scored.fitness
