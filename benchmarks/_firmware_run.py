"""Shared by the benchmarks that run ``firmware-sim``: start it on a free loopback endpoint and
read the figures it prints."""

import re
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

FLEW = re.compile(
    r"flew (?P<simulated>[\d.]+) s \((?P<ticks>\d+) ticks at (?P<rate>\d+) Hz\) in "
    r"(?P<wall>[\d.]+) s wall: (?P<speed>[\d.]+)x real time; firmware CPU (?P<cpu>\d+) %"
)
LINK = re.compile(
    r"MAVLink input: (?P<messages>\d+) messages, (?P<ignored>\d+) ignored, (?P<bad>\d+) bad; "
    r"(?P<kernel_drops>\d+) datagrams dropped by full socket buffers; input budget spent on "
    r"(?P<budget_spent>\d+) ticks; (?P<texts_held>\d+) refusal texts held; "
    r"(?P<streams_deferred>\d+) stream messages deferred"
)
JITTER = re.compile(
    r"tick start error: p50 (?P<p50>-?\d+) µs, p99 (?P<p99>-?\d+) µs, max (?P<max>-?\d+) µs; "
    r"overruns (?P<overruns>\d+), skipped (?P<skipped>\d+), stale (?P<stale>\d+)"
)


def free_endpoint() -> str:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


def firmware_command(arguments: list[str]) -> list[str]:
    """The command line of firmware-sim on a fresh zenoh endpoint."""
    return [
        sys.executable, "-m", "firmware_sim.autopilot.main", "--zenoh-listen", free_endpoint(),
        *arguments,
    ]  # fmt: skip


def figures_of(stdout: str) -> dict[str, float]:
    """The figures of firmware-sim's summary lines."""
    figures: dict[str, float] = {}
    for pattern in (FLEW, JITTER, LINK):
        match = pattern.search(stdout)
        if match is not None:
            figures.update({name: float(value) for name, value in match.groupdict().items()})
    return figures


def run_firmware(arguments: list[str], timeout_s: float = 900.0) -> dict[str, float]:
    """Run firmware-sim with ``arguments`` to its end; the figures of its summary lines."""
    result = subprocess.run(
        firmware_command(arguments), capture_output=True, text=True, timeout=timeout_s,
        check=False,
    )  # fmt: skip
    if result.returncode != 0:
        raise RuntimeError(f"firmware-sim exited {result.returncode}:\n{result.stderr}")
    return figures_of(result.stdout)


def connect_retrying(
    url: str, timeout_s: float = 60.0, give_up: Callable[[], bool] = lambda: False
) -> Any | None:
    """A pymavlink ground-station connection to ``url``, retried while the vehicle is still
    starting (a ``tcp:`` connection refused) for up to ``timeout_s``; None if ``give_up()``
    says so first, OSError after the timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return mavutil.mavlink_connection(url, source_system=255, autoreconnect=False)
        except OSError:
            if give_up():
                return None
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
