"""Swarm lockstep speed: simulated seconds per wall second of one batched plant world of N
vehicles, each flown by its own firmware process.

For each N of ``--counts`` (default 1, 2, 4, 8, 16, 32, 64): ``plant-sim --vehicles N
--lockstep`` and N ``firmware-sim --no-plant --vehicle K --trajectory helix --mavlink none
--log-dir none`` processes (the vehicles at the helix start, as a firmware puts its own plant).
The world steps behind its barrier, so it goes at the pace of its slowest vehicle.

- Speed: steady state, after all N have joined (the world's first step waits for every tick 0)
  and ``--settle`` seconds more: the simulated time of vehicle 1 (the plant's info answer)
  over a ``--window`` of wall seconds. Start-up is excluded.
- World tick: wall time of one step of the whole world; per-vehicle tick: that / N; its ratio
  to the N = 1 tick cost measured in the same run (the floor). On this machine's two cores a
  ratio under 1 means the N firmware processes overlap; the growth of the ratio with N is the
  cost of the batch, the barrier and the scheduler.
- Memory: resident set of each firmware process (mean) and of the plant (and its share per
  vehicle); the plant's CPU over the window, in % of one core.

The firmwares listen on nothing and connect to the plant (``--zenoh-config`` with no listen
endpoint): with a listener each, zenoh's gossip would link every firmware with every other (N²
links) for nothing, since only the plant talks to them.

Goal (issue 15): N = 64 at >= 1x real time.

    .venv/bin/python -m benchmarks.swarm_lockstep [--counts 1,2,4,8,16] [--window 10]
"""

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from benchmarks._firmware_run import free_endpoint
from benchmarks.fuzz_campaign import resident_mb
from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX, reference
from firmware_sim.wire import keys, records
from firmware_sim.wire.transport import open_session

LOOP_RATE_HZ = 400
DEFAULT_COUNTS = (1, 2, 4, 8, 16, 32, 64)
SPEED_GOAL = 1.0
GOAL_COUNT = 64
JOIN_BOUND_S = 900.0
"""How long the N processes may take to start and join (N = 64 on two busy cores: minutes)."""
NO_LISTENER = "{ listen: { endpoints: [] } }\n"


@dataclass
class WorldFigures:
    """What one N measured."""

    count: int
    speed: float
    """Simulated seconds per wall second."""
    join_s: float
    """Wall seconds from the first process start to the world's first step."""
    firmware_rss_mb: float
    """Mean resident set of one firmware process."""
    plant_rss_mb: float
    plant_cpu_percent: float
    """Plant CPU over the window, % of one core."""

    @property
    def tick_us(self) -> float:
        """Wall µs of one world step."""
        return 1e6 / (self.speed * LOOP_RATE_HZ)

    @property
    def vehicle_tick_us(self) -> float:
        """Wall µs per vehicle per tick."""
        return self.tick_us / self.count


def helix_start() -> str:
    start = reference(REF_HELIX, PAPER_HELIX[None], 0.0)[0]
    return f"{start[0]:.17g},{start[1]:.17g},0"


def simulated_s(session: zenoh.Session, vehicle: str) -> float | None:
    """Vehicle ``vehicle``'s simulated time from the plant's info answer, s; None if none."""
    key = keys.info_key(vehicle)
    for reply in session.get(key, timeout=5.0):
        if reply.ok is not None:
            header, _ = records.decode(key, reply.ok.payload.to_bytes(), records.PlantInfo)
            return header.time_us / 1e6
    return None


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(count: int, settle_s: float, window_s: float, folder: Path) -> WorldFigures:
    """Start a world of ``count`` and its firmwares, measure it, stop everything."""
    endpoint = free_endpoint()
    no_listener = folder / "no-listener.json5"
    no_listener.write_text(NO_LISTENER)
    python = sys.executable
    started = time.monotonic()
    processes: list[subprocess.Popen[bytes]] = []
    try:
        with (folder / f"plant-{count}.log").open("w") as plant_log:
            plant = subprocess.Popen(
                [python, "-m", "firmware_sim.plant.main", "--vehicles", str(count), "--lockstep",
                 "--zenoh-listen", endpoint, "--initial-position", helix_start(),
                 "--join-timeout", str(JOIN_BOUND_S), "--controller-timeout", "60"],
                stdin=subprocess.DEVNULL, stderr=plant_log,
            )  # fmt: skip
        processes.append(plant)
        for vehicle in range(1, count + 1):
            params = folder / f"params-{vehicle}.parm"
            params.touch()
            firmware = [
                python, "-m", "firmware_sim.autopilot.main", "--no-plant",
                "--vehicle", str(vehicle), "--zenoh-connect", endpoint,
                "--zenoh-config", str(no_listener), "--lockstep", "--trajectory", "helix",
                "--duration", "1000000", "--mavlink", "none", "--log-dir", "none",
                "--params-file", str(params), "--plant-timeout", "120",
                "--startup-timeout", str(JOIN_BOUND_S),
            ]  # fmt: skip
            processes.append(
                subprocess.Popen(
                    firmware,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        session = open_session([], [endpoint], str(no_listener))
        try:
            while (now := simulated_s(session, "1")) is None or now == 0.0:
                if time.monotonic() - started > JOIN_BOUND_S:
                    raise RuntimeError(f"N = {count}: the world did not start in {JOIN_BOUND_S} s")
                if any(process.poll() is not None for process in processes):
                    raise RuntimeError(f"N = {count}: a process ended before the world started")
                time.sleep(0.2)
            join_s = time.monotonic() - started
            time.sleep(settle_s)
            first_sim, first_wall = simulated_s(session, "1"), time.monotonic()
            first_cpu = cpu_s(plant.pid)
            time.sleep(window_s)
            last_sim, last_wall = simulated_s(session, "1"), time.monotonic()
            last_cpu = cpu_s(plant.pid)
        finally:
            session.close()
        if first_sim is None or last_sim is None:
            raise RuntimeError(f"N = {count}: the plant stopped answering its info")
        wall = last_wall - first_wall
        firmware_rss = [resident_mb(process.pid) for process in processes[1:]]
        return WorldFigures(
            count,
            (last_sim - first_sim) / wall,
            join_s,
            sum(firmware_rss) / len(firmware_rss),
            resident_mb(plant.pid),
            100.0 * (last_cpu - first_cpu) / wall,
        )
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
        for process in processes:
            process.wait()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--counts",
        default=",".join(str(n) for n in DEFAULT_COUNTS),
        help="vehicle counts, comma-separated (1 first: it is the floor)",
    )
    parser.add_argument("--settle", type=float, default=2.0, help="wall s after the join")
    parser.add_argument("--window", type=float, default=10.0, help="wall s measured")
    arguments = parser.parse_args()
    try:
        counts = [int(text) for text in arguments.counts.split(",")]
    except ValueError:
        parser.error(f"--counts {arguments.counts!r} is not comma-separated integers")
    if not counts or any(not 1 <= n <= 256 for n in counts):
        parser.error(f"--counts {arguments.counts!r}: each count must be in 1..256")
    if counts[0] != 1:
        counts.insert(0, 1)  # the floor is measured in the same run
    results: list[WorldFigures] = []
    with tempfile.TemporaryDirectory(prefix="swarm-lockstep-") as temporary:
        for count in counts:
            results.append(measure(count, arguments.settle, arguments.window, Path(temporary)))
            figures = results[-1]
            print(f"  N = {count}: {figures.speed:.2f}x real time", file=sys.stderr, flush=True)
    floor = results[0].tick_us
    print(
        f"lockstep world, helix, 400 Hz loop / 1200 Hz RK4, {arguments.window:g} s window after "
        f"all joined + {arguments.settle:g} s; floor: the N = 1 tick, {floor:.1f} µs"
    )
    print(
        "      N   x real time   world tick µs   per-vehicle tick µs   / floor   join s   "
        "firmware RSS MB   plant RSS MB (per vehicle)   plant CPU %"
    )
    for figures in results:
        print(
            f"  {figures.count:5d}   {figures.speed:11.2f}   {figures.tick_us:13.1f}   "
            f"{figures.vehicle_tick_us:19.1f}   {figures.vehicle_tick_us / floor:7.2f}   "
            f"{figures.join_s:6.1f}   {figures.firmware_rss_mb:15.1f}   "
            f"{figures.plant_rss_mb:12.1f} ({figures.plant_rss_mb / figures.count:6.2f})   "
            f"{figures.plant_cpu_percent:11.0f}"
        )
    goal = next((figures for figures in results if figures.count == GOAL_COUNT), None)
    if goal is None:
        print(f"  goal N = {GOAL_COUNT} at >= {SPEED_GOAL:g}x real time: not measured")
    else:
        met = "met" if goal.speed >= SPEED_GOAL and math.isfinite(goal.speed) else "NOT met"
        print(f"  goal N = {GOAL_COUNT} at >= {SPEED_GOAL:g}x real time: {goal.speed:.2f}x, {met}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
