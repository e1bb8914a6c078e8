"""MAVProxy as a real peer of a running vehicle over UDP: the loss its ``link`` command counts
while another station gets traffic of its own (every link numbers its frames on its own,
DESIGN.md section 4 point 6), and its ``log download`` of a log placed on the vehicle,
byte-identical to the file (paced and several LOG_DATA to a datagram, which MAVProxy reads one
datagram per pass of its main loop and re-asks for only after 0.7 s of silence).

MAVProxy runs headless with its ``log`` module only (``tests.mavproxy_client``); every wait
is on one of its prints or on a station's messages, inside a bound only a broken build
reaches.
"""

from __future__ import annotations

import random
import time
from pathlib import Path

import pytest

from firmware_sim.parameters.definitions import PARAMETERS
from tests.mavlink_client import Gcs
from tests.mavproxy_client import MAVPROXY, MavProxy
from tests.support import Processes, start_vehicle

BOUND_S = 60.0
DOWNLOAD_BOUND_S = 600.0
"""Bound of the download: MAVProxy on a loaded machine takes tens of kB/s; not a speed test."""
LOG_BYTES = 1_500_000
MIN_PACKETS = 300
"""Messages MAVProxy must have counted on its link before its loss count is read."""


@pytest.fixture(autouse=True)
def _mavlink2_clients(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MAVLINK20", "1")  # mavutil picks its dialect from it per connection


def test_mavproxy_counts_no_loss_while_another_station_gets_its_own_messages(
    processes: Processes, tmp_path: Path
) -> None:
    """MAVProxy on the UDP endpoint, a pymavlink station on TCP downloading the whole
    parameter table again and again (PARAM_VALUE to it alone) between MAVProxy's ``link``
    queries: MAVProxy counts 0 lost of its ≥ 300 messages. With one sequence number shared by
    the links, every PARAM_VALUE the station got would be a gap in MAVProxy's sequence."""
    assert MAVPROXY.exists(), f"no {MAVPROXY}: MAVProxy is a dev dependency"
    # Real time (--speedup 1): MAVProxy counts datagrams lost on loopback, and an uncapped
    # lockstep vehicle streams telemetry (in vehicle time) many times faster than real time,
    # more than MAVProxy's reader takes on a loaded machine; the kernel would then drop
    # datagrams for real.
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm", ["--lockstep", "--speedup", "1"])
    station = Gcs(vehicle, vehicle.tcp_url, bound_s=BOUND_S)
    try:
        mavproxy = MavProxy(processes, vehicle.udp_url, tmp_path / "mavproxy", "log")
        mavproxy.wait_printed(r"online system 1", "MAVProxy hearing the vehicle")
        tables = 0
        deadline = time.monotonic() + BOUND_S
        while True:
            assert len(station.table()) == len(PARAMETERS)
            tables += 1
            status = mavproxy.link_status()
            if int(status["packets"]) >= MIN_PACKETS:
                break
            assert time.monotonic() < deadline, (
                f"MAVProxy counted {status['packets']} packets in {BOUND_S} s: {status[0]}"
            )
        assert tables >= 2, "the station got its own traffic while MAVProxy listened"
        assert (int(status["lost"]), float(status["loss"])) == (0, 0.0), (
            f"MAVProxy counts loss on a loopback link while the TCP station downloaded the "
            f"parameter table {tables} times ({tables * len(PARAMETERS)} PARAM_VALUE): "
            f"{status[0]}"
        )
        mavproxy.stop()
    finally:
        station.close()


def test_mavproxy_log_download_over_udp_is_byte_identical_to_the_file(
    processes: Processes, tmp_path: Path
) -> None:
    assert MAVPROXY.exists(), f"no {MAVPROXY}: MAVProxy is a dev dependency"
    logs = tmp_path / "vehicle-logs"  # testing.launch_vehicle: <params stem>-logs
    logs.mkdir()
    placed = random.Random(12).randbytes(LOG_BYTES)
    (logs / "00000001.BIN").write_bytes(placed)
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm")
    mavproxy = MavProxy(processes, vehicle.udp_url, tmp_path / "mavproxy", "log")
    mavproxy.wait_printed(r"online system 1", "MAVProxy hearing the vehicle")
    mavproxy.send("log list")
    listed = mavproxy.wait_printed(r"Log 1\s+numLogs \d+ lastLog \d+ size (\d+)", "log list")
    assert int(listed.group(1)) == LOG_BYTES
    target = tmp_path / "mavproxy-1.bin"
    mavproxy.send(f"log download 1 {target}")
    mavproxy.wait_printed(rf"Finished downloading {target}", "log download", DOWNLOAD_BOUND_S)
    got = target.read_bytes()
    pairs = enumerate(zip(got, placed, strict=False))
    first_difference = next((i for i, (a, b) in pairs if a != b), None)
    assert got == placed, (
        f"MAVProxy got {len(got)} bytes, the file has {len(placed)}; first difference at "
        f"{first_difference}"
    )
    mavproxy.stop()
