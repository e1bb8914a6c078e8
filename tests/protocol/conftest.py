"""Fixtures shared by the protocol tests: MAVLink 2 pymavlink clients, and a vehicle per test.

The ``vehicle`` of a test is the module's one firmware process, made fresh before the test by
``firmware_sim.testing.reboot_fresh`` (parameters to defaults, no mission, rebooted in place,
earlier logs erased): a process start costs about a second, a reboot tens of milliseconds.
A test that needs a process of its own (it kills or restarts the vehicle, reads its first
moments, or its log numbering) is marked ``fresh_vehicle``; a test that breaks the shared one
gets it replaced for the next test.
"""

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from firmware_sim.testing import VehicleProcess, reboot_fresh
from gcs_tools.client import Vehicle
from gcs_tools.errors import GcsError
from tests.support import Processes, connect_client, start_vehicle


@pytest.fixture
def mavlink2_clients(monkeypatch: pytest.MonkeyPatch) -> None:
    """pymavlink clients speak MAVLink 2: mavutil picks its dialect (v10 or v20) from this
    process-wide variable when a connection is made; without it a client starts as v10."""
    monkeypatch.setenv("MAVLINK20", "1")


@dataclass
class SharedVehicle:
    """The module's one vehicle process (replaced when a test broke it)."""

    processes: Processes
    vehicle: VehicleProcess | None = None


@pytest.fixture(scope="module")
def shared_vehicle() -> Iterator[SharedVehicle]:
    shared = SharedVehicle(Processes())
    try:
        yield shared
    finally:
        shared.processes.stop_all()


@pytest.fixture
def vehicle(
    request: pytest.FixtureRequest,
    processes: Processes,
    shared_vehicle: SharedVehicle,
    tmp_path: Path,
    tmp_path_factory: pytest.TempPathFactory,
) -> VehicleProcess:
    """A lockstep vehicle, fresh for this test (see the module docstring); its parameters in
    ``vehicle.params_file``."""
    if request.node.get_closest_marker("fresh_vehicle") is not None:
        return start_vehicle(processes, tmp_path / "vehicle.parm")
    current = shared_vehicle.vehicle
    if current is not None and current.process.poll() is None:
        try:
            reboot_fresh(current)
            return current
        except GcsError:
            current.stop()  # the test before broke it: a new one
    folder = tmp_path_factory.mktemp("shared-vehicle")
    shared_vehicle.vehicle = start_vehicle(shared_vehicle.processes, folder / "vehicle.parm")
    return shared_vehicle.vehicle


@pytest.fixture
def client(vehicle: VehicleProcess) -> Iterator[Vehicle]:
    """A ``gcs_tools`` client of :func:`vehicle` over TCP, closed at the end."""
    with connect_client(vehicle) as connected:
        yield connected
