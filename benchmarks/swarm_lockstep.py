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
- The bare world of the same N (the floor of the architecture, measured beside each N): a hub
  process that steps nothing but waits, as the plant does, for one command of every vehicle (a
  ``Callback`` per motors key, on zenoh's delivering thread) and then puts every vehicle's
  state, and N echo processes that do what a firmware does minus its tick: ``Inbox.receive`` of
  the state, ``Outbox.put`` of a command, same keys, QoS, payload sizes and transport (queued),
  same connect-only sessions. What it reaches is what N one-process-per-vehicle firmwares on
  this machine could reach with a controller and a world of zero cost; the real world's ratio to
  it is what the tick, the codec and the physics add. ``--bare-per-process K`` puts K vehicles
  in each echo process (the alternative of several firmwares in one process), ``--bare-only``
  measures the bare world alone.

The firmwares listen on nothing and connect to the plant (``--zenoh-config`` with no listen
endpoint): with a listener each, zenoh's gossip would link every firmware with every other (N²
links) for nothing, since only the plant talks to them.

Goal (issue 15): N = 64 at >= 1x real time.

    .venv/bin/python -m benchmarks.swarm_lockstep [--counts 1,2,4,8,16] [--window 10]
        [--bare-per-process K] [--bare-only]
"""

import argparse
import math
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import zenoh

from benchmarks._firmware_run import free_endpoint, join_or_kill, proportional_mb, resident_mb
from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX, reference
from firmware_sim.wire import keys, records
from firmware_sim.wire.errors import WireTimeoutError
from firmware_sim.wire.transport import (
    QUEUED_TUNING,
    Inbox,
    Outbox,
    close_session,
    open_session,
    undeclare,
)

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
    firmware_pss_mb: float
    """Mean proportional set of one firmware process (``_firmware_run``: what it adds)."""
    plant_rss_mb: float
    plant_cpu_percent: float
    """Plant CPU over the window, % of one core."""
    bare_speed: float = math.nan
    """The bare world's rounds per wall second over the loop rate (module docstring)."""

    @property
    def tick_us(self) -> float:
        """Wall µs of one world step."""
        return 1e6 / (self.speed * LOOP_RATE_HZ)

    @property
    def vehicle_tick_us(self) -> float:
        """Wall µs per vehicle per tick."""
        return self.tick_us / self.count

    @property
    def bare_vehicle_tick_us(self) -> float:
        """Wall µs per vehicle per round of the bare world."""
        return 1e6 / (self.bare_speed * LOOP_RATE_HZ * self.count)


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


QUIT = b"quit"
"""What the hub of the bare world puts on every state key when it is done."""


def _echo(endpoint: str, config_file: str, vehicles: list[str]) -> None:
    """Firmwares without their tick, ``vehicles`` in one process (module docstring): each
    state received, one command put, vehicle after vehicle. The first 8 bytes of the state
    (the hub's round) go back in the command."""
    session = open_session([], [endpoint], config_file, tuning=QUEUED_TUNING)
    links = [
        (Inbox(session, keys.state_key(v)), Outbox(session, keys.motors_key(v), lockstep=True))
        for v in vehicles
    ]
    command = bytearray(records.MotorCommand.SIZE)
    try:
        while True:
            for inbox, motors in links:
                if (state := inbox.receive(60.0)) == QUIT:
                    return
                command[:8] = state[:8]
                motors.put(bytes(command))
    except WireTimeoutError:
        pass  # the hub is gone
    finally:
        close_session(session)


class _BareHub:
    """The bare world's plant: a round ends when every vehicle has answered it, and the one
    answer that completes it puts the next round's states (on zenoh's thread, as the plant)."""

    def __init__(self, session: zenoh.Session, vehicles: list[str]) -> None:
        self.round = 0
        self._lock = threading.Lock()
        self._answered = [False] * len(vehicles)
        self._waiting = len(vehicles)
        self._state = bytearray(records.PlantState.SIZE)
        self._states = [Outbox(session, keys.state_key(v), lockstep=True) for v in vehicles]
        self._motors = [
            session.declare_subscriber(
                keys.motors_key(vehicle),
                zenoh.handlers.Callback(partial(self._on_command, row), indirect=False),
            )
            for row, vehicle in enumerate(vehicles)
        ]

    def _on_command(self, row: int, sample: zenoh.Sample) -> None:
        answered = int.from_bytes(sample.payload.to_bytes()[:8], "little")
        with self._lock:
            if answered != self.round or self._answered[row]:
                return  # a repeat of round 0 while the vehicles join
            self._answered[row] = True
            self._waiting -= 1
            if self._waiting == 0:
                self.round += 1
                self._answered = [False] * len(self._answered)
                self._waiting = len(self._answered)
                self._put_states()

    def _put_states(self) -> None:
        self._state[:8] = self.round.to_bytes(8, "little")
        payload = bytes(self._state)
        for outbox in self._states:
            outbox.put(payload)

    def offer_round_zero(self) -> None:
        """Round 0 again, for the vehicles whose subscription was not up at the last offer."""
        with self._lock:
            if self.round == 0:
                self._put_states()

    def quit(self) -> None:
        with self._lock:
            for outbox in self._states:
                outbox.put(QUIT)
            for subscriber in self._motors:
                undeclare(subscriber)
            self.round = -1  # late answers are dropped


def measure_bare(
    count: int, settle_s: float, window_s: float, folder: Path, per_process: int = 1
) -> float:
    """The bare world of ``count`` (module docstring), ``per_process`` vehicles in each echo
    process: rounds per wall second / loop rate."""
    endpoint = free_endpoint()
    no_listener = folder / "no-listener.json5"
    no_listener.write_text(NO_LISTENER)
    context = mp.get_context("spawn")  # fresh processes, as a firmware is
    groups = [
        [str(v) for v in range(first, min(first + per_process, count + 1))]
        for first in range(1, count + 1, per_process)
    ]
    echoes = [
        context.Process(target=_echo, args=(endpoint, str(no_listener), group)) for group in groups
    ]
    session = open_session([endpoint], [], str(no_listener), tuning=QUEUED_TUNING)
    try:
        hub = _BareHub(session, [str(vehicle) for vehicle in range(1, count + 1)])
        for echo in echoes:
            echo.start()
        started = time.monotonic()
        while hub.round == 0:
            if time.monotonic() - started > JOIN_BOUND_S:
                raise RuntimeError(f"bare world of {count}: not joined in {JOIN_BOUND_S} s")
            if any(not echo.is_alive() for echo in echoes):
                raise RuntimeError(f"bare world of {count}: an echo process ended")
            hub.offer_round_zero()
            time.sleep(0.1)
        time.sleep(settle_s)
        first_round, first_wall = hub.round, time.monotonic()
        time.sleep(window_s)
        last_round, last_wall = hub.round, time.monotonic()
        hub.quit()
    finally:
        join_or_kill(echoes)
        close_session(session)
    return (last_round - first_round) / (last_wall - first_wall) / LOOP_RATE_HZ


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
                [python, "-m", "firmware_sim.plant", "--vehicles", str(count), "--lockstep",
                 "--zenoh-listen", endpoint, "--initial-position", helix_start(),
                 "--join-timeout", str(JOIN_BOUND_S), "--controller-timeout", "60"],
                stdin=subprocess.DEVNULL, stderr=plant_log,
            )  # fmt: skip
        processes.append(plant)
        for vehicle in range(1, count + 1):
            params = folder / f"params-{vehicle}.parm"
            params.touch()
            firmware = [
                python, "-m", "firmware_sim.autopilot", "--no-plant",
                "--vehicle", str(vehicle), "--zenoh-connect", endpoint,
                "--zenoh-config", str(no_listener), "--lockstep", "--trajectory", "helix",
                "--duration", "1000000", "--mavlink", "none", "--log-dir", "none",
                "--params-file", str(params), "--plant-timeout", "120",
                "--startup-timeout", str(JOIN_BOUND_S),
            ]  # fmt: skip
            with (folder / f"firmware-{count}-{vehicle}.log").open("w") as firmware_log:
                processes.append(
                    subprocess.Popen(
                        firmware,
                        stdin=subprocess.DEVNULL,
                        stdout=subprocess.DEVNULL,
                        stderr=firmware_log,
                    )
                )
        session = open_session([], [endpoint], str(no_listener), tuning=QUEUED_TUNING)
        try:
            while (now := simulated_s(session, "1")) is None or now == 0.0:
                if time.monotonic() - started > JOIN_BOUND_S:
                    raise RuntimeError(f"N = {count}: the world did not start in {JOIN_BOUND_S} s")
                ended = next((k for k, p in enumerate(processes) if p.poll() is not None), None)
                if ended is not None:
                    log = folder / (
                        f"plant-{count}.log" if ended == 0 else f"firmware-{count}-{ended}.log"
                    )
                    raise RuntimeError(
                        f"N = {count}: {'the plant' if ended == 0 else f'firmware {ended}'} "
                        f"ended (exit {processes[ended].returncode}) before the world started; "
                        f"the end of its log:\n{log.read_text()[-2000:]}"
                    )
                time.sleep(0.2)
            join_s = time.monotonic() - started
            time.sleep(settle_s)
            first_sim, first_wall = simulated_s(session, "1"), time.monotonic()
            first_cpu = cpu_s(plant.pid)
            time.sleep(window_s)
            last_sim, last_wall = simulated_s(session, "1"), time.monotonic()
            last_cpu = cpu_s(plant.pid)
        finally:
            close_session(session)
        if first_sim is None or last_sim is None:
            raise RuntimeError(f"N = {count}: the plant stopped answering its info")
        wall = last_wall - first_wall
        firmware_rss = [resident_mb(process.pid) for process in processes[1:]]
        firmware_pss = [proportional_mb(process.pid) for process in processes[1:]]
        return WorldFigures(
            count,
            (last_sim - first_sim) / wall,
            join_s,
            sum(firmware_rss) / len(firmware_rss),
            sum(firmware_pss) / len(firmware_pss),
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
    parser.add_argument(
        "--bare-per-process",
        type=int,
        default=1,
        help="vehicles in each echo process of the bare world (1: as the swarm; more: the "
        "alternative of several firmwares in one process)",
    )
    parser.add_argument(
        "--bare-only", action="store_true", help="the bare world alone, without the real one"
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
    if arguments.bare_per_process < 1:
        parser.error(f"--bare-per-process {arguments.bare_per_process}: must be at least 1")
    if arguments.bare_only:
        with tempfile.TemporaryDirectory(prefix="swarm-lockstep-") as temporary:
            for count in counts:
                speed = measure_bare(count, arguments.settle, arguments.window, Path(temporary),
                                     arguments.bare_per_process)  # fmt: skip
                print(
                    f"  bare world of N = {count}, {arguments.bare_per_process} vehicle(s) an "
                    f"echo process: {speed:.2f}x real time, "
                    f"{1e6 / (speed * LOOP_RATE_HZ * count):.1f} µs a vehicle a round",
                    flush=True,
                )
        return 0
    if counts[0] != 1:
        counts.insert(0, 1)  # the floor is measured in the same run
    results: list[WorldFigures] = []
    with tempfile.TemporaryDirectory(prefix="swarm-lockstep-") as temporary:
        for count in counts:
            figures = measure(count, arguments.settle, arguments.window, Path(temporary))
            figures.bare_speed = measure_bare(
                count, arguments.settle, arguments.window, Path(temporary),
                arguments.bare_per_process,
            )  # fmt: skip
            results.append(figures)
            print(f"  N = {count}: {figures.speed:.2f}x real time, bare world "
                  f"{figures.bare_speed:.2f}x", file=sys.stderr, flush=True)  # fmt: skip
    floor = results[0].tick_us
    print(
        f"lockstep world, helix, 400 Hz loop / 1200 Hz RK4, {arguments.window:g} s window after "
        f"all joined + {arguments.settle:g} s; floor: the N = 1 tick, {floor:.1f} µs; bare "
        f"world: {arguments.bare_per_process} vehicle(s) an echo process"
    )
    print(
        "      N   x real time   world tick µs   per-vehicle tick µs   / floor   join s   "
        "firmware RSS / PSS MB   plant RSS MB (per vehicle)   plant CPU %   bare world x   "
        "bare per-vehicle µs   / bare"
    )
    for figures in results:
        print(
            f"  {figures.count:5d}   {figures.speed:11.2f}   {figures.tick_us:13.1f}   "
            f"{figures.vehicle_tick_us:19.1f}   {figures.vehicle_tick_us / floor:7.2f}   "
            f"{figures.join_s:6.1f}   "
            f"{figures.firmware_rss_mb:9.1f} / {figures.firmware_pss_mb:7.1f}   "
            f"{figures.plant_rss_mb:12.1f} ({figures.plant_rss_mb / figures.count:6.2f})   "
            f"{figures.plant_cpu_percent:11.0f}   {figures.bare_speed:12.2f}   "
            f"{figures.bare_vehicle_tick_us:19.1f}   "
            f"{figures.vehicle_tick_us / figures.bare_vehicle_tick_us:6.2f}"
        )
    goal = next((figures for figures in results if figures.count == GOAL_COUNT), None)
    if goal is None:
        print(f"  goal N = {GOAL_COUNT} at >= {SPEED_GOAL:g}x real time: not measured")
    else:
        met = "met" if goal.speed >= SPEED_GOAL and math.isfinite(goal.speed) else "NOT met"
        print(f"  goal N = {GOAL_COUNT} at >= {SPEED_GOAL:g}x real time: {goal.speed:.2f}x, {met}; "
              f"the bare world of {GOAL_COUNT}: {goal.bare_speed:.2f}x")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
