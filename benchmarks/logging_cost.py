"""Logging cost: tick time with the onboard log on against off. Goal: at most 5 % more.

1. **Flight** (the figure of the goal): the two-process lockstep helix, 400 / 1200 Hz, MAVLink
   off, ``--seconds`` simulated seconds (default 30), once writing the log to a temporary
   directory and once with ``--log-dir none``, alternating, ``--repeats`` times (default 3);
   the wall time per tick, medians and minimums (on a loaded machine the minimum is the run
   least disturbed by others). The floor is the same flight without the log.
2. **Compute** (for the record): ``FlightLoop.tick`` alone in this process on a recorded
   state (controller, metrics and, when on, the log's records and hand-off to the writer
   thread), with and without the logger; the floor is the tick without it. The zenoh round
   trip is not in it, so this ratio is far above the flight's. Their difference added to the
   flight's tick without the log gives a third figure, the flight ratio estimated from
   in-process times, which the load of other processes disturbs much less than wall time.

    .venv/bin/python -m benchmarks.logging_cost [--seconds 30] [--repeats 3]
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
    started = time.perf_counter()
    for tick in range(200, 200 + COMPUTE_TICKS):
        loop.tick(sample, tick * period, True)
    return (time.perf_counter() - started) / COMPUTE_TICKS * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--repeats", type=int, default=3)
    arguments = parser.parse_args()
    directory = Path(tempfile.mkdtemp(prefix="fcsim-logging-cost-"))
    try:
        on, off = [], []
        for _ in range(arguments.repeats):
            off.append(_flight_tick_us(arguments.seconds, "none"))
            on.append(_flight_tick_us(arguments.seconds, str(directory / "flight")))
        logs = sorted((directory / "flight").glob("*.BIN"))
        size = logs[-1].stat().st_size if logs else 0
        flight_on, flight_off = statistics.median(on), statistics.median(off)
        store = ParameterStore(PARAMETERS, None)
        compute_off = _compute_tick_us(None, store)
        logger = OnboardLogger(
            LogDirectory(directory / "compute", 10**10),
            store.snapshot,
            {spec.name: spec.default for spec in PARAMETERS},
            LogHeader(__version__, True, 400, 1200),
            10**9,
        )
        compute_on = _compute_tick_us(logger, store)
        logger.stop()
    finally:
        shutil.rmtree(directory, ignore_errors=True)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(
        f"flight tick (lockstep helix, {arguments.seconds:g} s, median of "
        f"{arguments.repeats}): log on {flight_on:.1f} µs, off {flight_off:.1f} µs: "
        f"ratio {flight_on / flight_off:.3f} (goal ≤ 1.05); log {size / 1e6:.1f} MB, "
        f"{size / arguments.seconds / 1e3:.0f} kB per simulated second"
    )
    print(
        f"  minimums: on {min(on):.1f} µs, off {min(off):.1f} µs: ratio {min(on) / min(off):.3f}; "
        f"runs on {[round(v, 1) for v in on]} µs, off {[round(v, 1) for v in off]} µs"
    )
    print(
        f"compute tick (FlightLoop.tick in-process, {COMPUTE_TICKS} ticks): log on "
        f"{compute_on:.2f} µs, off {compute_off:.2f} µs: ratio {compute_on / compute_off:.2f}"
    )
    added = compute_on - compute_off
    print(
        f"estimated flight ratio: ({flight_off:.1f} + {added:.2f}) / {flight_off:.1f} = "
        f"{(flight_off + added) / flight_off:.3f} (goal ≤ 1.05); against the best run without "
        f"the log ({min(off):.1f} µs): {(min(off) + added) / min(off):.3f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
