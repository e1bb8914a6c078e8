"""``firmware-sim --count N`` and ``--instance I`` as processes, in lockstep, with pymavlink as
the ground station: each instance's TCP port answers with its own system id, the shared GCS
port hears them all, an API port hears only its instance; an instance killed outright leaves
the others flying (their time goes on) and the plant names its vehicle as a lost controller;
SIGINT to the supervisor leaves no process; an instance the plant does not host, or whose TCP
port is taken, fails naming it."""

import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from firmware_sim.testing import SwarmProcess, free_port, launch_swarm
from firmware_sim.wire import keys
from tests.support import FIRMWARE, NO_LOGS, PLANT, Processes, alive, zenoh_endpoint

BOUND_S = 120.0
"""Bound on each wait, so that a broken build fails instead of hanging; not a speed assertion."""
COUNT = 3


@pytest.fixture
def swarm(tmp_path: Path) -> Iterator[SwarmProcess]:
    process = launch_swarm(tmp_path / "swarm", COUNT, ["--lockstep", *NO_LOGS])
    try:
        yield process
    finally:
        process.stop()


def _log(swarm: SwarmProcess) -> str:
    return swarm.log_path.read_text()[-4000:]


def _connect(url: str, swarm: SwarmProcess) -> Any:
    deadline = time.monotonic() + BOUND_S
    while True:
        assert swarm.process.poll() is None, f"the swarm exited\n{_log(swarm)}"
        try:
            return mavutil.mavlink_connection(url, source_system=255, retries=0)
        except ConnectionRefusedError:
            assert time.monotonic() < deadline, f"{url} not listening within {BOUND_S:g} s"
            time.sleep(0.1)  # the instance opens its port after its imports


def _read_until(connection: Any, what: str, done: Any, swarm: SwarmProcess) -> list[Any]:
    """Every message read until ``done(messages)`` holds; fails naming ``what``."""
    messages: list[Any] = []
    deadline = time.monotonic() + BOUND_S
    while not done(messages):
        assert time.monotonic() < deadline, (
            f"{what}: not within {BOUND_S:g} s; heard systems "
            f"{sorted({m.get_srcSystem() for m in messages})}\n{_log(swarm)}"
        )
        message = connection.recv_match(blocking=True, timeout=0.5)
        if message is not None and message.get_type() != "BAD_DATA":
            messages.append(message)
    return messages


def _heartbeat_systems(messages: list[Any]) -> set[int]:
    return {m.get_srcSystem() for m in messages if m.get_type() == "HEARTBEAT"}


def _vehicle_ms(connection: Any, swarm: SwarmProcess) -> int:
    """The newest vehicle time (``time_boot_ms``) a connection hears."""
    message = _read_until(
        connection,
        "a message with time_boot_ms",
        lambda ms: ms and hasattr(ms[-1], "time_boot_ms"),
        swarm,
    )[-1]
    return int(message.time_boot_ms)


def _wait_vehicle_ms(connection: Any, at_least_ms: int, swarm: SwarmProcess, what: str) -> int:
    deadline = time.monotonic() + BOUND_S
    while (now := _vehicle_ms(connection, swarm)) < at_least_ms:
        assert time.monotonic() < deadline, f"{what}: at {now} ms, not {at_least_ms}\n{_log(swarm)}"
    return now


def test_each_instance_speaks_with_its_own_system_id_on_its_own_ports(
    swarm: SwarmProcess,
) -> None:
    shared = mavutil.mavlink_connection(swarm.gcs_udp_url, source_system=255)
    api = [
        mavutil.mavlink_connection(swarm.api_udp_url(i), source_system=255) for i in range(COUNT)
    ]
    tcp = [_connect(swarm.tcp_url(i), swarm) for i in range(COUNT)]
    try:
        for instance, connection in enumerate(tcp):
            heard = _read_until(
                connection, f"instance {instance}'s TCP heartbeat", _heartbeat_systems, swarm
            )
            assert _heartbeat_systems(heard) == {instance + 1}, (
                f"TCP port of instance {instance} ({swarm.tcp_url(instance)}) heard systems "
                f"{_heartbeat_systems(heard)}, expected only {instance + 1}"
            )
        heard = _read_until(
            shared,
            "heartbeats of systems 1, 2, 3 on the shared GCS port",
            lambda ms: _heartbeat_systems(ms) >= {1, 2, 3},
            swarm,
        )
        assert _heartbeat_systems(heard) == {1, 2, 3}
        for instance, connection in enumerate(api):
            # Two heartbeats a port: everything between them came from that port's sender.
            heard = _read_until(
                connection,
                f"two heartbeats on instance {instance}'s API port",
                lambda ms: sum(m.get_type() == "HEARTBEAT" for m in ms) >= 2,
                swarm,
            )
            systems = {m.get_srcSystem() for m in heard}
            assert systems == {instance + 1}, (
                f"API port of instance {instance} ({swarm.api_udp_url(instance)}) heard "
                f"systems {systems} in {len(heard)} messages, expected only {instance + 1}"
            )
    finally:
        for connection in (shared, *api, *tcp):
            connection.close()


def test_a_killed_instance_leaves_the_others_flying_and_the_plant_names_it_lost(
    swarm: SwarmProcess,
) -> None:
    tcp = [_connect(swarm.tcp_url(i), swarm) for i in range(COUNT)]
    try:
        for connection in tcp:
            _vehicle_ms(connection, swarm)
        roles = swarm.children()
        assert {"plant", "instance 0", "instance 1", "instance 2"} <= set(roles), roles
        # Its link goes first: pymavlink would print every read of a hung-up socket.
        tcp[1].close()
        os.kill(roles["instance 1"], signal.SIGKILL)
        at_kill = {i: _vehicle_ms(tcp[i], swarm) for i in (0, 2)}
        # Lockstep: the world waits for vehicle 2's command until its controller timeout
        # (2 s wall), then steps without it; 10 s more of vehicle time shows the others fly.
        for instance in (0, 2):
            _wait_vehicle_ms(
                tcp[instance],
                at_kill[instance] + 10_000,
                swarm,
                f"instance {instance} after the kill",
            )
        log = swarm.log_path.read_text()
        assert "instance 1 (vehicle 2) exited with status -9" in log, _log(swarm)
        assert keys.motors_key("2") in log, f"the plant did not name vehicle 2 lost\n{_log(swarm)}"
        assert swarm.process.poll() is None, "the supervisor ended with two instances flying"
    finally:
        for connection in tcp:
            connection.close()  # again for instance 1's: a socket's close is idempotent


def test_sigint_to_the_supervisor_stops_every_process(swarm: SwarmProcess) -> None:
    tcp = [_connect(swarm.tcp_url(i), swarm) for i in range(COUNT)]
    try:
        for connection in tcp:
            _vehicle_ms(connection, swarm)
    finally:
        for connection in tcp:
            connection.close()
    pids = swarm.children()
    assert len(pids) == COUNT + 1, pids
    assert swarm.finish() == 0, _log(swarm)
    left = {role: pid for role, pid in pids.items() if alive(pid)}
    assert not left, f"still running after the supervisor ended: {left}"


def test_an_instance_the_plant_does_not_host_fails_naming_it(processes: Processes) -> None:
    endpoint = zenoh_endpoint()
    processes.start([*PLANT, "--vehicle", "2", "--lockstep", "--zenoh-listen", endpoint])
    result = subprocess.run(
        [
            *FIRMWARE,
            "--instance",
            "5",
            "--lockstep",
            "--zenoh-connect",
            endpoint,
            "--mavlink",
            "none",
            *NO_LOGS,
            "--startup-timeout",
            "30",
        ],
        capture_output=True,
        text=True,
        timeout=BOUND_S,
        stdin=subprocess.DEVNULL,
    )
    assert result.returncode == 1, result.stderr
    assert (
        "instance 5 (vehicle 6): the plant does not host vehicle 6: on fcsim/v1/*/plant/info "
        "answered vehicle 2"
    ) in result.stderr, result.stderr


def test_an_instance_whose_tcp_port_is_taken_names_the_endpoint(processes: Processes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = subprocess.run(
            [
                *FIRMWARE,
                "--instance",
                "2",
                "--lockstep",
                "--tcp-port-base",
                str(port - 20),
                "--gcs-udp-port",
                "0",
                "--api-udp-port-base",
                "0",
                "--zenoh-connect",
                f"tcp/127.0.0.1:{free_port()}",
                *NO_LOGS,
            ],
            capture_output=True,
            text=True,
            timeout=BOUND_S,
            stdin=subprocess.DEVNULL,
        )
    assert result.returncode == 1, result.stderr
    assert "instance 2 (vehicle 3): " in result.stderr, result.stderr
    assert f"tcpin:127.0.0.1:{port}" in result.stderr, result.stderr
