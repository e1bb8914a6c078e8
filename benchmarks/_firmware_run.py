"""Shared by the benchmarks that run ``firmware-sim``: start it on a free loopback endpoint and
read the figures it prints; the shipped secured zenoh configuration beside fresh certificates
(also used by the tests); a process's memory.

Memory is read two ways. The resident set (RSS) counts every page a process maps, shared or
not: numba's LLVM, numpy and zenoh are file pages that N processes share, so N times one
process's RSS overstates what N cost. The proportional set (PSS) divides each shared page by
the number of processes that map it, so the PSS of N processes adds up to what they hold
together (one firmware alone on 2026-12-25: RSS 169 MB, PSS 120 MB, of which 71 MB its own
heap)."""

import math
import re
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any, overload

from pymavlink import mavutil

from firmware_sim.wire import certs

SHIPPED_ZENOH_CONFIGS = Path(__file__).resolve().parents[1] / "config" / "zenoh"
"""The repository's secured zenoh configurations (``config/zenoh``)."""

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
TICK_SPREAD = re.compile(
    r"tick wall time: p50 (?P<tick_p50>\d+) µs, p99 (?P<tick_p99>\d+) µs, max (?P<tick_max>\d+) µs"
)
JITTER = re.compile(
    r"tick start error: p50 (?P<p50>-?\d+) µs, p99 (?P<p99>-?\d+) µs, max (?P<max>-?\d+) µs; "
    r"overruns (?P<overruns>\d+), skipped (?P<skipped>\d+), stale (?P<stale>\d+)"
)


def resident_mb(pid: int) -> float:
    """The resident set of process ``pid``, MB (NaN once it has gone)."""
    return _memory_mb(pid, "Rss:")


def proportional_mb(pid: int) -> float:
    """The proportional set of process ``pid`` (module docstring), MB (NaN once it has gone)."""
    return _memory_mb(pid, "Pss:")


def _memory_mb(pid: int, field: str) -> float:
    try:
        rollup = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return math.nan
    for line in rollup.splitlines():
        if line.startswith(field):
            return int(line.split()[1]) / 1024
    return math.nan


def free_endpoint(scheme: str = "tcp") -> str:
    """A fresh loopback zenoh endpoint, ``tcp/`` or ``tls/``."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"{scheme}/127.0.0.1:{probe.getsockname()[1]}"


def firmware_command(arguments: list[str], scheme: str = "tcp") -> list[str]:
    """The command line of firmware-sim on a fresh zenoh endpoint (as its console script starts:
    ``firmware_sim.startup``)."""
    return [
        sys.executable, "-m", "firmware_sim.autopilot", "--zenoh-listen",
        free_endpoint(scheme), *arguments,
    ]  # fmt: skip


@dataclass(frozen=True)
class SecuredLink:
    """The shipped secured configuration of vehicle 1, ready to use."""

    firmware: Path
    """``firmware-1.json5``: for ``firmware-sim --zenoh-config``."""
    plant: Path
    """``plant-1.json5``: for ``plant-sim --zenoh-config`` or ``--plant-zenoh-config``."""
    certs: Path
    """The folder of the CA and certificates the two files name (``certs/``)."""

    def firmware_arguments(self) -> list[str]:
        """firmware-sim's options for a secured link to its plant-sim child."""
        return ["--zenoh-config", str(self.firmware), "--plant-zenoh-config", str(self.plant)]


def secured_link(folder: Path, names: Sequence[str] = ()) -> SecuredLink:
    """Copy the shipped ``config/zenoh`` files of vehicle 1 into ``folder`` and make a fresh
    CA and certificates beside them in ``folder/certs`` (those of vehicle 1's firmware and
    plant, and one per common name in ``names``)."""
    folder.mkdir(parents=True, exist_ok=True)
    certs.make_all(folder / "certs", ["1"], names)
    firmware = Path(shutil.copy(SHIPPED_ZENOH_CONFIGS / "firmware-1.json5", folder))
    plant = Path(shutil.copy(SHIPPED_ZENOH_CONFIGS / "plant-1.json5", folder))
    return SecuredLink(firmware, plant, folder / "certs")


def figures_of(stdout: str) -> dict[str, float]:
    """The figures of firmware-sim's summary lines."""
    figures: dict[str, float] = {}
    for pattern in (FLEW, TICK_SPREAD, JITTER, LINK):
        match = pattern.search(stdout)
        if match is not None:
            figures.update({name: float(value) for name, value in match.groupdict().items()})
    return figures


def run_firmware(
    arguments: list[str], timeout_s: float = 900.0, scheme: str = "tcp"
) -> dict[str, float]:
    """Run firmware-sim with ``arguments`` (listening on a fresh ``scheme`` endpoint) to its
    end; the figures of its summary lines."""
    result = subprocess.run(
        firmware_command(arguments, scheme), capture_output=True, text=True, timeout=timeout_s,
        check=False,
    )  # fmt: skip
    if result.returncode != 0:
        raise RuntimeError(f"firmware-sim exited {result.returncode}:\n{result.stderr}")
    return figures_of(result.stdout)


@overload
def connect_retrying(url: str, timeout_s: float = ...) -> Any: ...


@overload
def connect_retrying(
    url: str, timeout_s: float = ..., *, give_up: Callable[[], bool]
) -> Any | None: ...


def connect_retrying(
    url: str, timeout_s: float = 60.0, *, give_up: Callable[[], bool] = lambda: False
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


def join_or_kill(processes: Sequence[BaseProcess], grace_s: float = 10.0) -> None:
    """Wait up to ``grace_s`` for each of ``processes`` (multiprocessing children told to end)
    to end; kill the ones that do not."""
    for process in processes:
        process.join(timeout=grace_s)
        if process.is_alive():
            process.kill()
            process.join()
