"""Many vehicles in realtime: ``firmware-sim --count N`` at 400 Hz, per vehicle, against the
bare loop measured beside it in the same run.

For each N of ``--counts`` (default 1, 4, 8, 16, 32): a swarm of N instances hovering in
realtime (``--trajectory hover``, on an offset line 5 m apart, MAVLink on its numbered free
loopback ports, no onboard logs) for ``--seconds`` each (``--duration``), one plant-sim
hosting the N vehicles. While it runs, this process runs the bare loop (the same ``Pacer``,
rate and waiting method as ``realtime_jitter.py``'s floor, no work) from the moment every
instance's heartbeat is heard on the shared GCS port until the swarm has ended: the floor
under the same load. Printed per N:

- CPU per vehicle: the whole swarm's CPU (plant, instances, supervisor: the rusage of this
  process's waited-for descendants) over its wall time, divided by N; and the instances' own
  CPU (each one's summary) on average;
- RSS and PSS per vehicle: the resident and the proportional memory of every process of the
  swarm (read from /proc once, when all instances are up), divided by N; the PSS counts each
  page the processes share once among them, so it is what a vehicle adds (``_firmware_run``);
- tick start error p99 and overruns per vehicle (each instance's printed summary at exit):
  the median and the worst instance;
- the bare loop's p99 and overruns, over its own window; and overruns per minute of both,
  since the windows differ (an instance's flight spans the others' start-up too);
- each flight's wall time and speed: a loop that cannot keep up flies its ``--duration`` of
  ticks over a longer wall time.

Goal (issue 15): 32 vehicles with per-vehicle overruns ≤ the bare loop's (compared per
minute, and met only if the flights kept real time).

Beside each swarm, the bare swarm of the same N (the floor of the architecture): a hub process
that does what the realtime plant does minus its physics (at 400 Hz: the latest command of every
vehicle, then every vehicle's state put) and N instance processes that do what a firmware does
minus its tick and its MAVLink (the same ``Pacer`` and waiting method: at each tick the latest
state, a command put), on the same keys, QoS, payload sizes and transport (queued), the
instances connect-only (no listener, so no gossip among them; the real swarm's cost of that is
its own); the bare loop runs beside it likewise. Its overruns are what N one-process-per-vehicle
firmwares on this machine would have with a controller and a MAVLink endpoint of zero cost.

    .venv/bin/python -m benchmarks.swarm_realtime [--counts 1,4,8,16,32] [--seconds 30]
        [--wait sleep]
"""

import argparse
import contextlib
import math
import multiprocessing as mp
import queue
import resource
import shutil
import tempfile
import time
from collections.abc import Callable
from multiprocessing.synchronize import Event
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from benchmarks._firmware_run import (
    FLEW,
    JITTER,
    figures_of,
    free_endpoint,
    join_or_kill,
    proportional_mb,
    resident_mb,
)
from benchmarks.realtime_jitter import RATE_HZ
from benchmarks.swarm_lockstep import NO_LISTENER
from firmware_sim.autopilot.clock import WAIT_METHODS, Pacer
from firmware_sim.autopilot.main import default_wait_method
from firmware_sim.testing import SwarmProcess, launch_swarm
from firmware_sim.wire import keys, records
from firmware_sim.wire.transport import (
    QUEUED_TUNING,
    Inbox,
    Outbox,
    close_session,
    open_session,
)

START_BOUND_S = 600.0
"""How long N instances may take to start on a busy machine (imports of 32 interpreters)."""


def _wait_all_up(swarm: SwarmProcess) -> float:
    """Wall seconds until every instance's HEARTBEAT is heard on the shared GCS port."""
    started = time.monotonic()
    connection = mavutil.mavlink_connection(swarm.gcs_udp_url, source_system=255)
    heard: set[int] = set()
    try:
        while len(heard) < swarm.count:
            if time.monotonic() - started > START_BOUND_S or swarm.process.poll() is not None:
                raise RuntimeError(
                    f"{len(heard)} of {swarm.count} instances up (systems {sorted(heard)}); "
                    f"log:\n{swarm.log_path.read_text()[-3000:]}"
                )
            message = connection.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if message is not None:
                heard.add(message.get_srcSystem())
    finally:
        connection.close()
    return time.monotonic() - started


def _memory_mb(swarm: SwarmProcess) -> tuple[float, float]:
    """Resident and proportional memory of every process of the swarm, MB (``_firmware_run``;
    a process that has gone counts nothing)."""
    pids = [swarm.process.pid, *swarm.children().values()]
    resident = [resident_mb(pid) for pid in pids]
    proportional = [proportional_mb(pid) for pid in pids]
    return (
        sum(m for m in resident if not math.isnan(m)),
        sum(m for m in proportional if not math.isnan(m)),
    )


def _bare_loop_until(finished: Callable[[], bool], method: str) -> dict[str, float]:
    """The bare loop until ``finished()`` (asked once a second)."""
    pacer = Pacer(1_000_000 // RATE_HZ, method)
    wall = time.perf_counter()
    ticks = 0
    while True:
        pacer.wait()
        ticks += 1
        if ticks % RATE_HZ == 0 and finished():
            break
    seconds = time.perf_counter() - wall
    errors = np.asarray(pacer.stats.start_errors_us)
    return {
        "p99": float(np.percentile(errors, 99)),
        "overruns": float(pacer.stats.overruns),
        "seconds": seconds,
    }


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(count: int, seconds: float, method: str) -> dict[str, float]:
    """The figures of one swarm of ``count``."""
    folder = Path(tempfile.mkdtemp(prefix="fcsim-swarm-bench-"))
    cpu_before = _children_cpu_s()
    wall = time.perf_counter()
    swarm = launch_swarm(
        folder,
        count,
        ["--trajectory", "hover", "--duration", f"{seconds:g}", "--wait", method,
         "--offset-line", "0,5", "--log-dir", "none"],
    )  # fmt: skip
    try:
        up_s = _wait_all_up(swarm)
        rss, pss = _memory_mb(swarm)
        bare = _bare_loop_until(lambda: swarm.process.poll() is not None, method)
        status = swarm.process.wait()
        wall_s = time.perf_counter() - wall
        output = swarm.log_path.read_text()
    finally:
        swarm.stop()
    cpu_s = _children_cpu_s() - cpu_before
    # The instances print into one file, so one's lines may fall between another's: the
    # flight lines and the jitter lines are taken apart (the figures are per vehicle anyway).
    flights = [figures_of(match.group(0)) for match in FLEW.finditer(output)]
    jitters = [figures_of(match.group(0)) for match in JITTER.finditer(output)]
    if status != 0 or len(flights) != count or len(jitters) != count:
        raise RuntimeError(
            f"swarm of {count} exited {status} with {len(flights)} flight and {len(jitters)} "
            f"jitter lines:\n{output[-3000:]}"
        )
    shutil.rmtree(folder, ignore_errors=True)
    p99 = np.array([j["p99"] for j in jitters])
    overruns = np.array([j["overruns"] for j in jitters])
    flight_s = float(np.median([f["wall"] for f in flights]))
    return {
        "count": count,
        "up_s": up_s,
        "cpu_per_vehicle": 100.0 * cpu_s / wall_s / count,
        "instance_cpu": float(np.mean([f["cpu"] for f in flights])),
        "rss_per_vehicle": rss / count,
        "pss_per_vehicle": pss / count,
        "p99_median": float(np.median(p99)),
        "p99_worst": float(p99.max()),
        "overruns_median": float(np.median(overruns)),
        "overruns_worst": float(overruns.max()),
        "overruns_per_min": float(np.median(overruns)) / flight_s * 60.0,
        "speed": float(np.median([f["speed"] for f in flights])),
        "flight_s": flight_s,
        "bare_p99": bare["p99"],
        "bare_overruns": bare["overruns"],
        "bare_per_min": bare["overruns"] / bare["seconds"] * 60.0,
        "bare_s": bare["seconds"],
    }


BARE_JOIN_S = 300.0
"""How long the bare swarm's processes may take to start (N = 32 on two cores: a minute)."""


def _bare_hub(endpoint: str, config_file: str, count: int, ready: Event, stop: Event) -> None:
    """The realtime plant without its physics (module docstring), until ``stop``."""
    session = open_session([endpoint], [], config_file, tuning=QUEUED_TUNING)
    vehicles = [str(vehicle) for vehicle in range(1, count + 1)]
    motors = [Inbox(session, keys.motors_key(vehicle)) for vehicle in vehicles]
    states = [Outbox(session, keys.state_key(vehicle), lockstep=False) for vehicle in vehicles]
    state = bytes(records.PlantState.SIZE)
    period_ns = 1_000_000_000 // RATE_HZ
    next_ns = time.monotonic_ns()
    ready.set()
    try:
        while not stop.is_set():
            next_ns += period_ns
            delay = (next_ns - time.monotonic_ns()) / 1e9
            if delay > 0:
                time.sleep(delay)
            for inbox in motors:
                inbox.latest()
            for outbox in states:
                outbox.put(state)
    finally:
        close_session(session)


def _bare_instance(
    endpoint: str,
    config_file: str,
    vehicle: str,
    seconds: float,
    method: str,
    up: "mp.Queue[str]",
    go: Event,
    results: "mp.Queue[dict[str, float]]",
) -> None:
    """A firmware instance without its tick and MAVLink (module docstring): ``seconds`` of
    ticks once ``go`` is set; its tick-start p99, overruns, wall time and CPU (% of a core, as
    the firmware's summary counts it: every thread of the process) go to ``results``."""
    session = open_session([], [endpoint], config_file, tuning=QUEUED_TUNING)
    inbox = Inbox(session, keys.state_key(vehicle))
    motors = Outbox(session, keys.motors_key(vehicle), lockstep=False)
    command = bytes(records.MotorCommand.SIZE)
    try:
        up.put(vehicle)
        go.wait()
        pacer = Pacer(1_000_000 // RATE_HZ, method)
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(round(seconds * RATE_HZ)):
            pacer.wait()
            inbox.latest()
            motors.put(command)
        errors = np.asarray(pacer.stats.start_errors_us)
        results.put(
            {
                "p99": float(np.percentile(errors, 99)),
                "overruns": float(pacer.stats.overruns),
                "seconds": time.perf_counter() - wall,
                "cpu": 100.0 * (time.process_time() - cpu) / (time.perf_counter() - wall),
            }
        )
    finally:
        close_session(session)


def measure_bare_swarm(count: int, seconds: float, method: str) -> dict[str, float]:
    """The bare swarm of ``count`` (module docstring) and the bare loop beside it."""
    folder = Path(tempfile.mkdtemp(prefix="fcsim-bare-swarm-"))
    no_listener = folder / "no-listener.json5"
    no_listener.write_text(NO_LISTENER)
    endpoint = free_endpoint()
    context = mp.get_context("spawn")  # fresh processes, as the swarm's are
    hub_ready, stop, go = context.Event(), context.Event(), context.Event()
    up: mp.Queue[str] = context.Queue()
    results: mp.Queue[dict[str, float]] = context.Queue()
    hub = context.Process(
        target=_bare_hub, args=(endpoint, str(no_listener), count, hub_ready, stop)
    )
    instances = [
        context.Process(
            target=_bare_instance,
            args=(endpoint, str(no_listener), str(v), seconds, method, up, go, results),
        )
        for v in range(1, count + 1)
    ]
    try:
        hub.start()
        if not hub_ready.wait(BARE_JOIN_S):
            raise RuntimeError(f"bare swarm of {count}: the hub did not start")
        for instance in instances:
            instance.start()
        for _ in instances:
            up.get(timeout=BARE_JOIN_S)
        go.set()
        done: list[dict[str, float]] = []

        def all_done() -> bool:
            with contextlib.suppress(queue.Empty):
                while True:
                    done.append(results.get_nowait())
            if any(i.exitcode not in (None, 0) for i in instances):
                raise RuntimeError(f"bare swarm of {count}: an instance failed")
            return len(done) == count

        bare = _bare_loop_until(all_done, method)
    finally:
        stop.set()
        join_or_kill([*instances, hub])
        shutil.rmtree(folder, ignore_errors=True)
    overruns = np.array([result["overruns"] for result in done])
    flight_s = float(np.median([result["seconds"] for result in done]))
    return {
        "p99_median": float(np.median([result["p99"] for result in done])),
        "overruns_median": float(np.median(overruns)),
        "overruns_worst": float(overruns.max()),
        "overruns_per_min": float(np.median(overruns)) / flight_s * 60.0,
        "speed": seconds / flight_s,
        "instance_cpu": float(np.mean([result["cpu"] for result in done])),
        "bare_p99": bare["p99"],
        "bare_overruns": bare["overruns"],
        "bare_per_min": bare["overruns"] / bare["seconds"] * 60.0,
        "bare_s": bare["seconds"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", default="1,4,8,16,32", help="N values, comma-separated")
    parser.add_argument("--seconds", type=float, default=30.0, help="each instance's flight")
    parser.add_argument(
        "--wait", choices=WAIT_METHODS, default=default_wait_method(instance=0)
    )  # an instance's own default unless told
    arguments = parser.parse_args()
    try:
        counts = [int(text) for text in arguments.counts.split(",")]
    except ValueError:
        parser.error(f"--counts {arguments.counts!r}: comma-separated integers, e.g. 1,4,8")
    print(
        f"realtime {RATE_HZ} Hz, {arguments.wait} wait, {arguments.seconds:g} s flights; "
        "per vehicle: CPU % of a core (whole swarm / N; the instance's own), RSS MB, tick "
        "start error p99 µs and overruns (median / worst instance; median per minute); "
        "bare loop beside it over its window"
    )
    results = []
    for count in counts:
        row = measure(count, arguments.seconds, arguments.wait)
        results.append(row)
        # Per minute, and only if the flights kept real time: a loop that falls behind flies
        # its ticks over a longer wall time, so its count alone would flatter it.
        kept_up = row["speed"] >= 0.95
        met = kept_up and row["overruns_per_min"] <= row["bare_per_min"]
        verdict = "met" if met else "NOT met" + ("" if kept_up else " (behind real time)")
        print(
            f"N={count:3d} (all up in {row['up_s']:.0f} s): CPU {row['cpu_per_vehicle']:.0f} % "
            f"(instance {row['instance_cpu']:.0f} %), RSS {row['rss_per_vehicle']:.0f} MB "
            f"(PSS {row['pss_per_vehicle']:.0f} MB); "
            f"p99 {row['p99_median']:.0f} / {row['p99_worst']:.0f} µs, overruns "
            f"{row['overruns_median']:.0f} / {row['overruns_worst']:.0f} "
            f"({row['overruns_per_min']:.0f}/min), flights {row['flight_s']:.0f} s wall "
            f"({row['speed']:.2f}x real time) | bare loop ({row['bare_s']:.0f} s): p99 "
            f"{row['bare_p99']:.0f} µs, overruns {row['bare_overruns']:.0f} "
            f"({row['bare_per_min']:.0f}/min) | per-vehicle overruns ≤ bare loop's: {verdict}",
            flush=True,
        )
        floor = measure_bare_swarm(count, arguments.seconds, arguments.wait)
        print(
            f"      the bare swarm of {count} (no tick, no MAVLink, no physics): p99 "
            f"{floor['p99_median']:.0f} µs, overruns {floor['overruns_median']:.0f} / "
            f"{floor['overruns_worst']:.0f} ({floor['overruns_per_min']:.0f}/min), "
            f"{floor['speed']:.2f}x real time, instance CPU {floor['instance_cpu']:.0f} % "
            f"| bare loop ({floor['bare_s']:.0f} s): p99 "
            f"{floor['bare_p99']:.0f} µs, overruns {floor['bare_overruns']:.0f} "
            f"({floor['bare_per_min']:.0f}/min)",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
