"""A mission test to copy: the ``vehicle`` and ``vehicle_factory`` fixtures come from the
``fcsim`` pytest plugin (``firmware_sim.testing``), installed with the project; nothing else
is needed. Each test gets its own vehicle (plant + firmware, lockstep, free loopback ports),
stopped when the test ends, pass or fail.

Run it with ``.venv/bin/python -m pytest examples``; the project's suite runs it too."""

import math

from firmware_sim.testing import VehicleFactory, wait_vehicle_time
from gcs_tools.client import Vehicle


def test_take_off_hover_and_land(vehicle: Vehicle) -> None:
    vehicle.set_mode("GUIDED")
    vehicle.arm()
    vehicle.takeoff(5)
    vehicle.wait_altitude(5, 0.3, 120)
    wait_vehicle_time(vehicle, 3)
    height = vehicle.telemetry().relative_alt_m
    assert abs(height - 5) < 0.1, f"hover at {height:.3f} m after 3 s, target 5 ± 0.1 m"
    vehicle.land()
    vehicle.wait_disarmed(120)


def test_a_fault_set_before_flight_starts_at_its_time(vehicle_factory: VehicleFactory) -> None:
    vehicle = vehicle_factory(controller="cascaded", faults={"FLT_SPD_M2": 0.3, "FLT_START": 8})
    vehicle.set_mode("GUIDED")
    vehicle.arm()
    vehicle.takeoff(4)
    vehicle.wait_altitude(4, 0.3, 120)
    wait_vehicle_time(vehicle, 8)  # past the fault's start, 8 s after arming
    loss = vehicle.param("FLT_SPD_M2")
    assert math.isclose(loss, 0.3, rel_tol=1e-6), f"FLT_SPD_M2 {loss}, set 0.3"
    height = vehicle.telemetry().relative_alt_m
    assert abs(height - 4) < 0.5, f"{height:.2f} m with 30 % speed loss on motor 2, 4 ± 0.5 m"
