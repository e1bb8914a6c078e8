"""Realtime jitter: tick-start error of the firmware loop at 400 Hz against a bare loop.

The firmware flies a hover in realtime with its plant for ``--seconds`` (default 60); the bare
loop is the same ``Pacer`` (same rate, same waiting method) with no work, run just before it in
this process. Goal: the firmware's p99 ≤ 1.5× the bare loop's, no overruns on an idle machine.
Prints p50/p99/max, overruns and CPU for both, and the p99 ratio.

    .venv/bin/python -m benchmarks.realtime_jitter [--seconds 60] [--wait hybrid]
"""

import argparse
import time

import numpy as np

from benchmarks._firmware_run import run_firmware
from firmware_sim.autopilot.clock import WAIT_METHODS, Pacer

RATE_HZ = 400


def bare_loop(seconds: float, method: str) -> dict[str, float]:
    pacer = Pacer(1_000_000 // RATE_HZ, method)
    cpu = time.process_time()
    wall = time.perf_counter()
    for _ in range(round(seconds * RATE_HZ)):
        pacer.wait()
    errors = np.asarray(pacer.stats.start_errors_us)
    return {
        "p50": float(np.percentile(errors, 50)),
        "p99": float(np.percentile(errors, 99)),
        "max": float(errors.max()),
        "overruns": float(pacer.stats.overruns),
        "cpu": 100.0 * (time.process_time() - cpu) / (time.perf_counter() - wall),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--wait", choices=WAIT_METHODS, default="hybrid")
    arguments = parser.parse_args()
    floor = bare_loop(arguments.seconds, arguments.wait)
    loop = run_firmware(
        ["--trajectory", "hover", "--duration", str(arguments.seconds), "--wait", arguments.wait]
    )
    for name, figures in (("bare loop", floor), ("firmware", loop)):
        print(
            f"{name:9s} ({arguments.wait}, {RATE_HZ} Hz, {arguments.seconds:g} s): "
            f"p50 {figures['p50']:.0f} µs, p99 {figures['p99']:.0f} µs, max {figures['max']:.0f} "
            f"µs, overruns {figures['overruns']:.0f}, CPU {figures['cpu']:.0f} % of a core"
        )
    ratio = loop["p99"] / max(floor["p99"], 1.0)
    verdict = "met" if ratio <= 1.5 and loop["overruns"] == 0 else "NOT met"
    print(f"p99 ratio firmware / bare loop: {ratio:.2f} (goal ≤ 1.5 and no overruns: {verdict})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
