"""``firmware_sim.testing.free_port``: ports for processes a test starts, drawn where the kernel
never hands a port out by itself, so that nothing takes one between the draw and the bind."""

import socket
from pathlib import Path

import pytest

from firmware_sim.testing import EPHEMERAL_PORTS, fixed_port_range, free_port, free_port_run


@pytest.mark.parametrize(
    ("ephemeral", "expected"),
    [
        ("32768\t60999\n", range(16384, 32768)),  # Linux's default
        ("10000 60999\n", range(1024, 10000)),
        ("1100 60999\n", range(61000, 65536)),  # too little below: above it
        ("1024 65535\n", None),
        ("32768\n", None),
        ("many ports\n", None),
    ],
)
def test_the_fixed_ports_lie_outside_the_ephemeral_range(
    tmp_path: Path, ephemeral: str, expected: range | None
) -> None:
    path = tmp_path / "ip_local_port_range"
    path.write_text(ephemeral)
    assert fixed_port_range(path) == expected


def test_no_ephemeral_range_known_gives_none(tmp_path: Path) -> None:
    assert fixed_port_range(tmp_path / "absent") is None


@pytest.mark.skipif(not EPHEMERAL_PORTS.exists(), reason="no Linux ephemeral port range here")
@pytest.mark.parametrize("kind", [socket.SOCK_STREAM, socket.SOCK_DGRAM])
def test_free_ports_are_fixed_ports_in_order_that_bind_and_skip_a_held_one(kind: int) -> None:
    ports = fixed_port_range()
    assert ports is not None
    drawn = [free_port(kind) for _ in range(40)]
    assert all(port in ports for port in drawn), drawn
    assert len(set(drawn)) == len(drawn), drawn
    for port in drawn:
        with socket.socket(socket.AF_INET, kind) as vehicle:
            vehicle.bind(("127.0.0.1", port))
    last = drawn[-1]
    held = ports[(ports.index(last) + 1) % len(ports)]
    after = ports[(ports.index(last) + 2) % len(ports)]
    with socket.socket(socket.AF_INET, kind) as holder:
        try:
            holder.bind(("127.0.0.1", held))
        except OSError:
            pytest.skip(f"port {held} is taken by something else on this machine")
        assert free_port(kind) == after


@pytest.mark.skipif(not EPHEMERAL_PORTS.exists(), reason="no Linux ephemeral port range here")
def test_a_swarm_of_32_finds_its_port_runs_clear_of_each_other() -> None:
    # launch_swarm's plan: 32 TCP ports 10 apart, then 32 consecutive UDP ports clear of
    # them (free_port walks in order, so the second run's first bases all fall among the
    # first run's ports).
    ports = fixed_port_range()
    assert ports is not None
    tcp_base = free_port_run(socket.SOCK_STREAM, 32, 10, set())
    tcp_ports = {tcp_base + 10 * i for i in range(32)}
    udp_base = free_port_run(socket.SOCK_DGRAM, 32, 1, tcp_ports)
    udp_ports = set(range(udp_base, udp_base + 32))
    assert not tcp_ports & udp_ports
    assert all(port in ports for port in tcp_ports | udp_ports)
