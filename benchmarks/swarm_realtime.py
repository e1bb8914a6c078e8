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
- RSS per vehicle: the resident memory of every process of the swarm (read from /proc once,
  when all instances are up), divided by N;
- tick start error p99 and overruns per vehicle (each instance's printed summary at exit):
  the median and the worst instance;
- the bare loop's p99 and overruns, over its own window; and overruns per minute of both,
  since the windows differ (an instance's flight spans the others' start-up too);
- each flight's wall time and speed: a loop that cannot keep up flies its ``--duration`` of
  ticks over a longer wall time.

Goal (issue 15): 32 vehicles with per-vehicle overruns ≤ the bare loop's (compared per
minute, and met only if the flights kept real time).

    .venv/bin/python -m benchmarks.swarm_realtime [--counts 1,4,8,16,32] [--seconds 30]
        [--wait sleep]
"""

import argparse
import contextlib
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from benchmarks._firmware_run import FLEW, JITTER, figures_of
from benchmarks.realtime_jitter import RATE_HZ
from firmware_sim.autopilot.clock import WAIT_METHODS, Pacer
from firmware_sim.autopilot.main import default_wait_method
from firmware_sim.testing import SwarmProcess, launch_swarm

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


def _rss_mb(swarm: SwarmProcess) -> float:
    """Resident memory of every process of the swarm, MB."""
    total_kb = 0
    for pid in [swarm.process.pid, *swarm.children().values()]:
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total_kb += int(line.split()[1])
    return total_kb / 1024.0


def _bare_loop_until(swarm: SwarmProcess, method: str) -> dict[str, float]:
    """The bare loop until the swarm's supervisor has ended (looked at once a second)."""
    pacer = Pacer(1_000_000 // RATE_HZ, method)
    wall = time.perf_counter()
    ticks = 0
    while True:
        pacer.wait()
        ticks += 1
        if ticks % RATE_HZ == 0 and swarm.process.poll() is not None:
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
        rss = _rss_mb(swarm)
        bare = _bare_loop_until(swarm, method)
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
            f"(instance {row['instance_cpu']:.0f} %), RSS {row['rss_per_vehicle']:.0f} MB; "
            f"p99 {row['p99_median']:.0f} / {row['p99_worst']:.0f} µs, overruns "
            f"{row['overruns_median']:.0f} / {row['overruns_worst']:.0f} "
            f"({row['overruns_per_min']:.0f}/min), flights {row['flight_s']:.0f} s wall "
            f"({row['speed']:.2f}x real time) | bare loop ({row['bare_s']:.0f} s): p99 "
            f"{row['bare_p99']:.0f} µs, overruns {row['bare_overruns']:.0f} "
            f"({row['bare_per_min']:.0f}/min) | per-vehicle overruns ≤ bare loop's: {verdict}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
