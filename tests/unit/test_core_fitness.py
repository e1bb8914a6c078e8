"""The tuning fitness of eqs (24)-(25) on the step test of section 3.2 (``core.fitness``).

Pins: eq. (24) on known MSEs; the batched fitness equals one flight per set computed from the
simulation's metrics by hand; simultaneous versus separate steps; a fault and the fall penalty
change the figures as they should; bad options are refused by name.
"""

import numpy as np
import pytest

from firmware_sim.core import faults, fitness, gains, guidance, sim
from firmware_sim.core.delay import no_delays
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import VehicleState

pytestmark = pytest.mark.unit

SHORT = fitness.StepTest(duration_s=1.0)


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
        expected = 1.0 / (squared / 400 + 0.1)
        np.testing.assert_allclose(result.fitness[row], expected, rtol=1e-12)
        np.testing.assert_allclose(fitness.fitness_from_metrics(metrics[0], 400), expected)
    assert result.total.shape == (2,)
    assert np.all(result.fitness > 0.0) and np.all(result.fitness <= 10.0)


def test_paper_step_matches_the_guidance_preset() -> None:
    np.testing.assert_array_equal(
        fitness.StepTest().reference_params()[0], guidance.PAPER_TUNING_STEP
    )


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


def test_fall_penalty_zeroes_a_fallen_set_only() -> None:
    sets = gains.stack([gains.preset("table6", "regular"), gains.preset("table2", "cascaded")])
    plain = fitness.step_test_fitness(sets, SHORT)
    penalized = fitness.step_test_fitness(sets, fitness.StepTest(duration_s=1.0, fall_penalty=True))
    assert list(plain.upright) == [True, False]
    np.testing.assert_array_equal(penalized.fitness[0], plain.fitness[0])
    np.testing.assert_array_equal(penalized.fitness[1], np.zeros(4))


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
    ],
)
def test_bad_options_are_refused_by_name(options: dict[str, object], named: str) -> None:
    with pytest.raises(ConfigError, match=named):
        fitness.StepTest(**options)  # type: ignore[arg-type]


def test_fall_penalty_with_separate_steps_zeroes_only_the_channel_that_fell() -> None:
    # Under a 30 % speed loss of motor 1 from t = 0, Table 2's regular SMC falls on the height
    # step (k_z saturates the collective thrust) and holds the angle steps one at a time.
    fault = faults.fault_vector([faults.parse_fault("motor1:speed:0.3")])
    table2 = gains.stack([gains.preset("table2", "regular")])
    test = fitness.StepTest(duration_s=1.0, steps="separate")
    plain = fitness.step_test_fitness(table2, test, fault)
    penalized = fitness.step_test_fitness(
        table2, fitness.StepTest(duration_s=1.0, steps="separate", fall_penalty=True), fault
    )
    assert not bool(plain.upright[0])
    assert penalized.fitness[0, 0] == 0.0 < plain.fitness[0, 0]
    np.testing.assert_array_equal(penalized.fitness[0, 1:3], plain.fitness[0, 1:3])
    assert np.all(penalized.fitness[0, 1:3] > 5.0), penalized.fitness
