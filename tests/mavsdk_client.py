"""MAVSDK (the 4.x native binding) as a test's ground station: a vehicle it is connected to,
and a bounded wait on MAVSDK's latest-value getters."""

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mavsdk import ComponentType, Configuration, Mavsdk

from firmware_sim.testing import VehicleProcess, free_port
from tests.support import Processes, start_vehicle

BOUND_S = 60.0
"""Bound on each wait, so a broken build fails instead of hanging; not a speed assertion."""


def wait_until(condition: Callable[[], Any], what: str) -> None:
    """Poll ``condition`` (MAVSDK getters, a file) until it is true; fail after BOUND_S."""
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.1)  # polling latest-value getters; the bound is the deadline
    raise AssertionError(f"{what} not within {BOUND_S:g} s")


def mavsdk_vehicle(processes: Processes, params_file: Path) -> tuple[VehicleProcess, Mavsdk, Any]:
    """A lockstep vehicle at 2x real time that sends to a MAVSDK ground station, and the
    MAVSDK instance (keep it alive as long as the system) and the autopilot it found."""
    port = free_port()
    vehicle = start_vehicle(
        processes,
        params_file,
        ["--lockstep", "--speedup", "2", "--mavlink", f"udpout:127.0.0.1:{port}"],
    )
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = sdk.first_autopilot(BOUND_S)
    assert system is not None, f"MAVSDK found no autopilot: {vehicle.log_path.read_text()}"
    return vehicle, sdk, system
