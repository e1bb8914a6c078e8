"""The sensor noise of ``core.sensors``: its statistics, its determinism, its configuration,
and the noise ``core.sim.simulate`` flies with it."""

import math

import numpy as np
import pytest

from firmware_sim.core import faults, gains, guidance, sensors, sim
from firmware_sim.core.delay import no_delays
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import VehicleState

LOOP_HZ = 400.0
SUBSTEPS = 3
STDS = (0.02, 0.03, 0.004, 0.006)
"""Position, velocity, attitude, rate standard deviations of the tests' noise."""


def draws(config: np.ndarray, ticks: range) -> np.ndarray:
    """(ticks, 12): the noise alone (the state is zero)."""
    out = np.empty((len(ticks), 12))
    for row, tick in enumerate(ticks):
        sensors.sense_one(config, tick, np.zeros(12), out[row])
    return out


def test_each_slot_gets_a_zero_mean_gaussian_of_its_groups_deviation() -> None:
    samples = draws(sensors.sensor_noise(11, *STDS), range(40_000))
    expected = np.repeat(STDS, 3)
    deviation = samples.std(axis=0)
    # The sample deviation of n normals has a relative spread of 1/sqrt(2n): 0.35 % here.
    np.testing.assert_allclose(deviation, expected, rtol=0.02)
    assert np.all(np.abs(samples.mean(axis=0)) < 4 * expected / math.sqrt(len(samples)))
    correlation = np.corrcoef((samples / expected).T)
    off_diagonal = np.abs(correlation - np.eye(12)).max()
    assert off_diagonal < 0.03, f"slots correlate by {off_diagonal:.3f}"
    # Gaussian tails: |x| > 3 sigma in 0.27 % of draws (within 3 standard errors of it).
    beyond = float(np.mean(np.abs(samples / expected) > 3.0))
    assert abs(beyond - 0.0027) < 3 * math.sqrt(0.0027 / samples.size), beyond


def test_the_noise_is_a_function_of_seed_and_tick_alone() -> None:
    config = sensors.sensor_noise(5, *STDS)
    forward = draws(config, range(200))
    backward = draws(config, range(199, -1, -1))[::-1]
    np.testing.assert_array_equal(forward, backward)
    other_seed = draws(sensors.sensor_noise(6, *STDS), range(200))
    assert np.all(forward != other_seed), "seeds 5 and 6 drew an equal number"
    assert np.all(forward[1:] != forward[:-1]), "two ticks drew an equal number"


def test_no_noise_passes_the_state_through_bit_for_bit() -> None:
    state = np.array([1.5, -0.0, 2.0, 1e-300, 0.0, -3.0, 0.1, -0.2, math.pi, 5.0, -0.0, 7.0])
    measured = np.empty(12)
    sensors.sense_one(sensors.sensor_noise(123), 9, state, measured)
    assert measured.tobytes() == state.tobytes()


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ({"seed": -1}, r"seed -1 is not in 0\.\.2147483647"),
        ({"seed": 2**31}, r"seed 2147483648 is not in"),
        ({"seed": 1.5}, r"seed 1\.5 is not a whole number"),
        ({"position_m": -0.1}, r"position standard deviation -0\.1 is not >= 0"),
        ({"rate_rads": math.nan}, r"rate standard deviation nan is not >= 0"),
        ({"attitude_rad": math.inf}, r"attitude standard deviation inf is not >= 0"),
    ],
)
def test_a_bad_noise_configuration_is_refused_naming_the_value(
    arguments: dict[str, float], message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        sensors.sensor_noise(**arguments)  # type: ignore[arg-type]


def fly(
    noise: np.ndarray | None, seconds: float = 3.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The helix for each row of ``noise`` (B, SENSOR_NOISE_SIZE); None: one flight flown
    without the argument."""
    count = 1 if noise is None else noise.shape[0]
    return sim.simulate(
        np.tile(VehicleState.at_rest((20.0, 10.0, 0.0)).vector, (count, 1)),
        np.tile(gains.preset("table2", "cascaded").to_vector(), (count, 1)),
        PELICAN.to_vector(),
        faults.no_faults(count),
        guidance.REF_HELIX,
        np.tile(guidance.PAPER_HELIX, (count, 1)),
        LOOP_HZ,
        SUBSTEPS,
        round(seconds * LOOP_HZ),
        0.0,
        1,
        no_delays(count),
        no_delays(count),
        sensor_noise=noise,
    )


def test_simulate_without_noise_is_the_noiseless_flight_bit_for_bit() -> None:
    silent = fly(sensors.no_noise(1))
    for name, noisy, noiseless in zip(
        ("finals", "metrics", "records"), silent, fly(None), strict=True
    ):
        assert noisy.tobytes() == noiseless.tobytes(), name


def test_a_batch_of_seeds_equals_one_flight_per_seed_and_each_seed_flies_its_own() -> None:
    noise = np.array([sensors.sensor_noise(seed, *STDS) for seed in (0, 1, 2, 3)])
    finals, metrics, records = fly(noise)
    for row in range(4):
        final, metric, record = fly(noise[row : row + 1])
        assert finals[row].tobytes() == final[0].tobytes(), f"seed {row}: final state"
        assert metrics[row].tobytes() == metric[0].tobytes(), f"seed {row}: metrics"
        assert records[row].tobytes() == record[0].tobytes(), f"seed {row}: records"
    positions = sim.split_record(records[:, -1])["state"][:, :3]
    spread = float(np.ptp(positions, axis=0).max())
    assert spread > 1e-4, f"four seeds ended within {spread:.1e} m of each other"


def test_the_record_keeps_the_true_state_and_the_controller_flies_the_noisy_one() -> None:
    # The true state is the plant's: it is continuous, so the record's position moves by at
    # most a tick's travel (< 2 cm at the helix's speeds) from one row to the next, while the
    # noise the controller sees jumps by ~2 sigma = 4 cm.
    _, _, records = fly(np.array([sensors.sensor_noise(4, *STDS)]))
    positions = sim.split_record(records[0])["state"][:, :3]
    step = float(np.abs(np.diff(positions, axis=0)).max())
    assert step < 0.02, f"the recorded position jumped {step:.3f} m in one tick"
    _, noiseless, _ = fly(sensors.no_noise(1))
    _, noisy, _ = fly(np.array([sensors.sensor_noise(4, *STDS)]))
    assert not np.array_equal(noisy, noiseless), "the noise did not change the flight"
