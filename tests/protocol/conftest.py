"""Fixtures shared by the protocol tests: MAVLink 2 pymavlink clients, one vehicle per test."""

from collections.abc import Iterator
from pathlib import Path

import pytest

from firmware_sim.testing import VehicleProcess
from gcs_tools.client import Vehicle
from tests.support import Processes, connect_client, start_vehicle


@pytest.fixture
def mavlink2_clients(monkeypatch: pytest.MonkeyPatch) -> None:
    """pymavlink clients speak MAVLink 2: mavutil picks its dialect (v10 or v20) from this
    process-wide variable when a connection is made; without it a client starts as v10."""
    monkeypatch.setenv("MAVLINK20", "1")


@pytest.fixture
def vehicle(processes: Processes, tmp_path: Path) -> VehicleProcess:
    """A lockstep vehicle with its parameters in ``tmp_path / "vehicle.parm"``."""
    return start_vehicle(processes, tmp_path / "vehicle.parm")


@pytest.fixture
def client(vehicle: VehicleProcess) -> Iterator[Vehicle]:
    """A ``gcs_tools`` client of :func:`vehicle` over TCP, closed at the end."""
    with connect_client(vehicle) as connected:
        yield connected
