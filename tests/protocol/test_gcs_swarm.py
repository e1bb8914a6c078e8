"""The client on a port several vehicles share (a swarm's ground-station UDP port): it lists
the systems it hears, talks to one system id only, and a client that picked the first
autopilot heard warns once of the second instead of mixing it in; of a system, only its
autopilot's component is taken, and frames go to the autopilot's address only; ``gcs
--sysid`` and ``gcs swarm status`` on the shared port."""

import contextlib
import json
import logging
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_sim.testing import VehicleProcess, free_port
from gcs_tools.client import Vehicle, list_systems
from gcs_tools.errors import GcsTimeoutError, GcsUsageError
from tests.support import (
    CLIENT_BOUND_S,
    CLIENT_CONNECT_S,
    Processes,
    connect_client,
    expect,
    gcs,
    start_vehicles_on_one_port,
)

SYSTEM_IDS = [3, 4]
GIMBAL = 154
"""MAV_COMP_ID_GIMBAL."""
LISTEN_S = 3.0
"""Wall seconds a listing listens: a lockstep vehicle beats at 1 Hz of its time, faster."""


@pytest.fixture
def shared_port(processes: Processes, tmp_path: Path) -> Iterator[tuple[str, list[VehicleProcess]]]:
    """Two vehicles, system ids 3 and 4, sending to one UDP port; its ``udpin`` URL."""
    port = free_port(socket.SOCK_DGRAM)
    vehicles = start_vehicles_on_one_port(processes, tmp_path, SYSTEM_IDS, port)
    for vehicle in vehicles:  # both are up (a TCP connect waits for a process start)
        connect_client(vehicle).close()
    yield f"udpin:127.0.0.1:{port}", vehicles


def test_list_systems_hears_each_vehicle(shared_port: tuple[str, list[VehicleProcess]]) -> None:
    url, _ = shared_port
    heard = list_systems(url, LISTEN_S)
    assert [system.system_id for system in heard] == SYSTEM_IDS, heard
    for system in heard:
        assert (system.component_id, system.vehicle_type, system.autopilot) == (
            1, "QUADROTOR", "ARDUPILOTMEGA"
        ), system  # fmt: skip
        assert not system.armed and system.heartbeats >= 1, system


def test_system_id_talks_to_that_vehicle_only(
    shared_port: tuple[str, list[VehicleProcess]],
) -> None:
    url, (three, four) = shared_port
    with connect_client(four) as over_tcp:
        before = over_tcp.params.get("SMC_PIT_K")
    with Vehicle.connect(url, timeout_s=CLIENT_CONNECT_S, system_id=3) as shared:
        shared.link.timeout_s = CLIENT_BOUND_S
        assert (shared.link.target_system, shared.link.target_component) == (3, 1)
        assert shared.params.get("SYSID_THISMAV") == 3
        assert shared.params.set("SMC_PIT_K", before + 1.5) == pytest.approx(before + 1.5)
        assert shared.telemetry.latest().heartbeats >= 1
    with Vehicle.connect(url, timeout_s=CLIENT_CONNECT_S, system_id=4) as shared:
        shared.link.timeout_s = CLIENT_BOUND_S
        assert shared.params.get("SYSID_THISMAV") == 4
        assert shared.params.get("SMC_PIT_K") == pytest.approx(before), (
            "a PARAM_SET addressed to system 3 changed system 4"
        )
    with connect_client(three) as over_tcp:
        assert over_tcp.params.get("SMC_PIT_K") == pytest.approx(before + 1.5)


def test_first_autopilot_heard_warns_of_the_second_once(
    shared_port: tuple[str, list[VehicleProcess]], caplog: pytest.LogCaptureFixture
) -> None:
    url, _ = shared_port
    with (
        caplog.at_level(logging.WARNING, logger="gcs_tools.client.link"),
        Vehicle.connect(url, timeout_s=CLIENT_CONNECT_S) as first,
    ):
        first.link.timeout_s = CLIENT_BOUND_S
        target = first.link.target_system
        other = ({3, 4} - {target}).pop()
        first.link.wait_until(
            lambda: len(first.link.heard_systems()) == 2, "both systems' HEARTBEATs"
        )
        first.link.wait_until(
            lambda: any(
                s.heartbeats >= 3 for s in first.link.heard_systems() if s.system_id == other
            ),
            "three HEARTBEATs of the other system",
        )
        assert first.params.get("SYSID_THISMAV") == target
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, warnings
    assert f"system {other}" in warnings[0] and f"--sysid {other}" in warnings[0], warnings


def test_a_system_id_not_heard_times_out_naming_what_was_heard(
    shared_port: tuple[str, list[VehicleProcess]],
) -> None:
    url, _ = shared_port
    with pytest.raises(GcsTimeoutError) as raised:
        Vehicle.connect(url, timeout_s=LISTEN_S, system_id=9)
    assert "of system 9" in str(raised.value), raised.value
    assert "heard autopilots of system 3, 4 only" in str(raised.value), raised.value


@pytest.mark.parametrize("system_id", [0, 256, -1])
def test_a_system_id_out_of_range_is_a_usage_error(system_id: int) -> None:
    with pytest.raises(GcsUsageError, match=f"system id {system_id} is not 1-255"):
        Vehicle.connect(
            f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}", timeout_s=1.0, system_id=system_id
        )


def test_gcs_sysid_and_swarm_status(shared_port: tuple[str, list[VehicleProcess]]) -> None:
    url, _ = shared_port
    got = gcs("--connect", url, "--sysid", "4", "params", "get", "SYSID_THISMAV")
    expect(got, 0)
    assert got.stdout.strip() == "4", got.stdout
    injected = gcs(
        "--connect", url, "--sysid", "4",
        "fault", "inject", "--motor", "2", "--type", "speed", "--loss", "0.3",
    )  # fmt: skip
    expect(injected, 0)
    try:
        status = gcs("--connect", url, "swarm", "status", "--json")
        expect(status, 0)
        rows = json.loads(status.stdout)
        assert [row["sysid"] for row in rows] == SYSTEM_IDS, rows
        for row in rows:
            assert row["mode"] and row["armed"] is False, row
            assert abs(row["relative_alt_m"]) < 0.05, f"a vehicle on the ground: {row}"
            assert -90 <= row["lat_deg"] <= 90 and -180 <= row["lon_deg"] <= 180, row
        assert rows[0]["faults"] == [], rows[0]
        assert rows[1]["faults"] == ["m2 speed 0.3"], rows[1]
        assert rows[1]["active"]["speed_loss"][1] == pytest.approx(0.3), rows[1]
        one = gcs("--connect", url, "--sysid", "3", "swarm", "status")
        expect(one, 0)
        lines = one.stdout.splitlines()
        assert len(lines) == 1 and lines[0].startswith("sysid 3 "), lines
        assert "disarmed" in lines[0] and lines[0].endswith("faults: none"), lines
    finally:
        expect(gcs("--connect", url, "--sysid", "4", "fault", "clear"), 0)


def test_only_the_autopilot_component_of_the_system_is_taken() -> None:
    """A gimbal of the same system (its own component, MAV_AUTOPILOT_INVALID) never becomes
    the target, and its messages reach no concern; frames go back to the autopilot's address
    only, not to the gimbal's."""
    port = free_port(socket.SOCK_DGRAM)
    encoder = {
        component: mavlink2.MAVLink(None, srcSystem=5, srcComponent=component)
        for component in (1, GIMBAL)
    }
    senders = {component: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for component in encoder}
    for sender in senders.values():
        sender.bind(("127.0.0.1", 0))
        sender.settimeout(CLIENT_BOUND_S)

    def send(component: int, message: object) -> None:
        frame = bytes(message.pack(encoder[component]))  # type: ignore[attr-defined]
        senders[component].sendto(frame, ("127.0.0.1", port))

    gimbal_beat = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_GIMBAL, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )
    autopilot_beat = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0, 3
    )
    done = threading.Event()

    def beat() -> None:  # a vehicle beats whether anybody listens or not
        while not done.wait(0.05):
            send(GIMBAL, gimbal_beat)
            send(GIMBAL, mavlink2.MAVLink_statustext_message(4, b"gimbal text"))
            send(1, autopilot_beat)

    beater = threading.Thread(target=beat, daemon=True)
    beater.start()
    try:
        with Vehicle.connect(f"udpin:127.0.0.1:{port}", timeout_s=CLIENT_BOUND_S) as client:
            assert (client.link.target_system, client.link.target_component) == (5, 1)
            heard = [(s.system_id, s.component_id) for s in client.link.heard_systems()]
            assert heard == [(5, 1)], f"only the autopilot is an autopilot: {heard}"
            send(1, mavlink2.MAVLink_statustext_message(4, b"autopilot text"))
            client.link.wait_until(
                lambda: any(t.text == "autopilot text" for t in client.telemetry.statustexts()),
                "the autopilot's STATUSTEXT",
            )
            texts = [t.text for t in client.telemetry.statustexts()]
            assert "gimbal text" not in texts, texts
            assert client.telemetry.latest().vehicle_type == "QUADROTOR"
            # Once the target is known, what the client sends (its 1 Hz HEARTBEAT) goes to
            # the autopilot's address only: drain what the gimbal got before, then two beats.
            senders[GIMBAL].setblocking(False)
            with contextlib.suppress(BlockingIOError):
                while True:
                    senders[GIMBAL].recv(65536)
            beats = client.link.heartbeats_sent
            while client.link.heartbeats_sent < beats + 2:
                assert senders[1].recv(65536), "the autopilot's address got nothing"
            with pytest.raises(BlockingIOError):
                senders[GIMBAL].recv(65536)
    finally:
        done.set()
        beater.join()
        for sender in senders.values():
            sender.close()
