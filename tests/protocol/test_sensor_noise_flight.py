"""Sensor noise set over MAVLink (SIM_SEED, SIM_NOISE_*), as a ground station sets any
parameter: a vehicle flying on noisy states takes off, goes to targets, returns and lands in
GUIDED as a noiseless one does, and a bad standard deviation is refused with the value kept.
Lockstep determinism and the batch equivalence: ``tests/e2e/test_sensor_noise.py``."""

import pytest

from firmware_sim.testing import VehicleFactory
from gcs_tools.client import ParameterRejectedError
from tests.protocol.test_gcs_client import fly_guided_takeoff_goto_rtl_land

NOISE = {
    "SIM_NOISE_POS": 0.002,
    "SIM_NOISE_VEL": 0.002,
    "SIM_NOISE_ATT": 0.0005,
    "SIM_NOISE_RATE": 0.001,
}
"""The motion-capture-grade estimate of docs/active-ftc.md#sensor-noise."""


def test_a_noisy_vehicle_flies_the_guided_sequence(vehicle_factory: VehicleFactory) -> None:
    client = vehicle_factory(seed=11)
    for name, value in NOISE.items():
        client.params.set(name, value)
    assert client.params.get("SIM_SEED") == 11
    fly_guided_takeoff_goto_rtl_land(client)


@pytest.mark.parametrize("bad", [-0.1, 11.0])
def test_a_standard_deviation_out_of_range_is_refused_and_the_old_value_kept(
    vehicle_factory: VehicleFactory, bad: float
) -> None:
    client = vehicle_factory()
    client.params.set("SIM_NOISE_VEL", 0.01)
    with pytest.raises(ParameterRejectedError, match="SIM_NOISE_VEL"):
        client.params.set("SIM_NOISE_VEL", bad)
    assert abs(client.params.get("SIM_NOISE_VEL") - 0.01) < 1e-6
