"""MAVSDK (the 4.x native binding) as a real client: it finds the vehicle, its health checks
pass, and it arms, takes off to 5 m and lands it with the Action plugin."""

import time
from pathlib import Path

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.telemetry import Telemetry

from firmware_sim.testing import free_port
from tests.support import Processes, start_vehicle

BOUND_S = 60.0
"""Bound on each wait, so a broken build fails instead of hanging; not a speed assertion."""


def wait_until(condition: object, what: str) -> None:
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        if condition():  # type: ignore[operator]
            return
        time.sleep(0.1)  # polling MAVSDK's latest-value getters; the bound is the deadline
    raise AssertionError(f"{what} not within {BOUND_S:g} s")


def test_mavsdk_health_arm_takeoff_land(processes: Processes, tmp_path: Path) -> None:
    port = free_port()
    vehicle = start_vehicle(
        processes,
        tmp_path / "params.parm",
        ["--lockstep", "--speedup", "2", "--mavlink", f"udpout:127.0.0.1:{port}"],
    )
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = sdk.first_autopilot(BOUND_S)
    assert system is not None, f"MAVSDK found no autopilot: {vehicle.log_path.read_text()}"
    telemetry, action = Telemetry(system), Action(system)
    wait_until(telemetry.health_all_ok, "MAVSDK health_all_ok")
    health = telemetry.health()
    assert health.is_armable, f"MAVSDK health {vars(health)}: not armable"
    action.set_takeoff_altitude(5.0)
    action.arm()
    action.takeoff()
    wait_until(lambda: telemetry.position().relative_altitude_m > 4.7, "5 m (MAVSDK position)")
    action.land()
    wait_until(lambda: not telemetry.armed(), "disarmed after landing")
    height = telemetry.position().relative_altitude_m
    assert height < 0.2, f"disarmed at {height:.2f} m, on the ground < 0.2 m"
