"""A mission test to copy: the ``vehicle`` and ``vehicle_factory`` fixtures come from the
``fcsim`` pytest plugin (``firmware_sim.testing``), installed with the project; nothing else
is needed. Each test gets its own vehicle (plant + firmware, lockstep, free loopback ports),
stopped when the test ends, pass or fail; or, with ``rebooted_vehicle``, the module's one
vehicle rebooted fresh before it.

Run it with ``.venv/bin/python -m pytest examples``; the project's suite runs it too."""

import math

from firmware_sim.testing import VehicleFactory, wait_vehicle_time
from gcs_tools.client import Vehicle


def test_take_off_hover_and_land(vehicle: Vehicle) -> None:
    vehicle.action.set_mode("GUIDED")
    vehicle.action.arm()
    vehicle.action.takeoff(5)
    vehicle.telemetry.wait_altitude(5, 0.3, 120)
    wait_vehicle_time(vehicle, 3)
    height = vehicle.telemetry.latest().relative_alt_m
    assert abs(height - 5) < 0.1, f"hover at {height:.3f} m after 3 s, target 5 ± 0.1 m"
    vehicle.action.land()
    vehicle.telemetry.wait_disarmed(120)


def test_a_fault_set_before_flight_starts_at_its_time(vehicle_factory: VehicleFactory) -> None:
    vehicle = vehicle_factory(controller="cascaded", faults={"FLT_SPD_M2": 0.3, "FLT_START": 8})
    vehicle.action.set_mode("GUIDED")
    vehicle.action.arm()
    vehicle.action.takeoff(4)
    vehicle.telemetry.wait_altitude(4, 0.3, 120)
    wait_vehicle_time(vehicle, 8)  # past the fault's start, 8 s after arming
    loss = vehicle.params.get("FLT_SPD_M2")
    assert math.isclose(loss, 0.3, rel_tol=1e-6), f"FLT_SPD_M2 {loss}, set 0.3"
    height = vehicle.telemetry.latest().relative_alt_m
    assert abs(height - 4) < 0.5, f"{height:.2f} m with 30 % speed loss on motor 2, 4 ± 0.5 m"


# ``rebooted_vehicle``: one firmware process for the whole module, reset to defaults and
# rebooted in place before each test, which saves a process start (about a second) per test.
# The first test leaves the vehicle changed and in the air; the second gets it fresh.


def test_shared_vehicle_first_flies_with_a_changed_parameter(rebooted_vehicle: Vehicle) -> None:
    rebooted_vehicle.params.set("WPNAV_SPEED", 3.0)
    rebooted_vehicle.action.set_mode("GUIDED")
    rebooted_vehicle.action.arm()
    rebooted_vehicle.action.takeoff(3)
    rebooted_vehicle.telemetry.wait_altitude(3, 0.3, 120)


def test_shared_vehicle_then_starts_fresh(rebooted_vehicle: Vehicle) -> None:
    telemetry = rebooted_vehicle.telemetry.wait_for(
        lambda t: not math.isnan(t.relative_alt_m), "a position report", 60
    )
    assert not telemetry.armed and telemetry.mode == "LOITER", telemetry.summary()
    assert abs(telemetry.relative_alt_m) < 0.05, f"{telemetry.relative_alt_m:.2f} m, on the ground"
    assert rebooted_vehicle.params.get("WPNAV_SPEED") == 2.0, "WPNAV_SPEED back to its default"
