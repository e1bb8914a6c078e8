"""Logging cost: tick time with the onboard log on against off. Goal: at most 5 % more.

1. **Flight** (the figure of the goal): the two-process lockstep helix, 400 / 1200 Hz, MAVLink
   off, ``--seconds`` simulated seconds (default 10), once writing the log to a temporary
   directory and once with ``--log-dir none``, ``--repeats`` pairs (default 10), the order
   within a pair alternating so that a drift of the machine's load favours neither side. The
   figure is the median of the pairs' ratios (each pair ran within seconds, under about the
   same load); the medians and minimums of the wall time per tick are printed beside it. The
   floor is the same flight without the log.
2. **Compute** (for the record): ``FlightLoop.tick`` and ``FlightLoop.record`` alone in this
   process on a recorded state (controller, metrics and, when on, the log's records and
   hand-off to the writer thread), with and without the logger; the floor is the tick
   without it. The log's records are written after the motor command goes out, so in the
   flight their cost overlaps the plant's integration: the flight ratio is far below this one.

    .venv/bin/python -m benchmarks.logging_cost [--seconds 10] [--repeats 10]
"""

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._firmware_run import run_firmware
from firmware_sim import __version__
from firmware_sim.autopilot.flight import FlightConfig, FlightLoop, ScriptedReference
from firmware_sim.autopilot.logger import LogDirectory, LogHeader, OnboardLogger
from firmware_sim.autopilot.plant_link import PlantSample
from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX
from firmware_sim.core.model import PELICAN
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.store import ParameterStore

COMPUTE_TICKS = 20_000


def _flight_tick_us(seconds: float, log_dir: str) -> float:
    run = run_firmware(
        ["--lockstep", "--mavlink", "none", "--trajectory", "helix", "--duration",
         str(seconds), "--log-dir", log_dir]
    )  # fmt: skip
    return run["wall"] / run["ticks"] * 1e6


def _compute_tick_us(logger: OnboardLogger | None, store: ParameterStore) -> float:
    config = FlightConfig(model=PELICAN)
    source = ScriptedReference(REF_HELIX, np.array(PAPER_HELIX, dtype=np.float64))
    link: Any = None  # tick() never touches the plant link
    loop = FlightLoop(config, link, store, source, logger=logger)
    state = np.zeros(12)
    state[2] = 1.0
    sample = PlantSample(0, 0, state, np.zeros(9), np.zeros(9))
    period = config.period_us
    for tick in range(200):  # warm: compile caches, first hand-offs
        loop.tick(sample, tick * period, True)
        loop.record(sample, tick * period, True)
    started = time.perf_counter()
    for tick in range(200, 200 + COMPUTE_TICKS):
        loop.tick(sample, tick * period, True)
        loop.record(sample, tick * period, True)
    return (time.perf_counter() - started) / COMPUTE_TICKS * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=10)
    arguments = parser.parse_args()
    directory = Path(tempfile.mkdtemp(prefix="fcsim-logging-cost-"))
    try:
        on, off = [], []
        for pair in range(arguments.repeats):
            log_dir = str(directory / f"flight-{pair}")
            if pair % 2 == 0:
                off.append(_flight_tick_us(arguments.seconds, "none"))
                on.append(_flight_tick_us(arguments.seconds, log_dir))
            else:
                on.append(_flight_tick_us(arguments.seconds, log_dir))
                off.append(_flight_tick_us(arguments.seconds, "none"))
        logs = sorted((directory / f"flight-{arguments.repeats - 1}").glob("*.BIN"))
        size = logs[-1].stat().st_size if logs else 0
        store = ParameterStore(PARAMETERS, None)
        compute_off = _compute_tick_us(None, store)
        logger = OnboardLogger(
            LogDirectory(directory / "compute", 10**10),
            store.snapshot,
            PARAMETERS.defaults(),
            LogHeader(__version__, True, 400, 1200),
            10**9,
        )
        compute_on = _compute_tick_us(logger, store)
        logger.stop()
    finally:
        shutil.rmtree(directory, ignore_errors=True)
    ratios = [a / b for a, b in zip(on, off, strict=True)]
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(
        f"flight tick (lockstep helix, {arguments.seconds:g} s, {arguments.repeats} pairs): "
        f"ratio log on / off {statistics.median(ratios):.3f}, median of the pairs (goal ≤ 1.05); "
        f"log {size / 1e6:.1f} MB, {size / arguments.seconds / 1e3:.0f} kB per simulated second"
    )
    print(f"  pair ratios {[round(r, 3) for r in ratios]}")
    print(
        f"  wall per tick: medians on {statistics.median(on):.1f} µs, off (floor) "
        f"{statistics.median(off):.1f} µs: {statistics.median(on) / statistics.median(off):.3f}; "
        f"minimums on {min(on):.1f} µs, off {min(off):.1f} µs: {min(on) / min(off):.3f}"
    )
    print(
        f"compute (FlightLoop.tick + record in-process, {COMPUTE_TICKS} ticks): log on "
        f"{compute_on:.2f} µs, off {compute_off:.2f} µs: ratio {compute_on / compute_off:.2f}, "
        f"+{compute_on - compute_off:.2f} µs (overlapped with the plant in the flight)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
