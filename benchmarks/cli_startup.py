"""``gcs`` start-up: wall time of ``gcs --help`` (goal ≤ 0.3 s) and of ``gcs tune --controller
regular --seed 0`` (goal ≤ 3 s including start-up), each a fresh process as a user runs it.

Floors, measured in the same run: for ``--help`` the start-up of the interpreter itself
(``python -c pass``); for ``tune`` the tuning work alone, ``gcs_tools.tuning.tuner.tune`` with
the CLI's defaults (Table 2 start, regular SMC, seed 0) called in this process once its
kernels are loaded. The ratio over the tune floor is what start-up adds: the imports (numpy,
numba, the flight core, the parameters, the tuner), loading the cached kernels (numba's own
first-call set-up is most of it) and writing the ``.parm`` and report. The runs alternate
(a ``gcs`` run, then its floor) so that a change of load on this shared machine hits both.

    .venv/bin/python -m benchmarks.cli_startup [--repeats 5]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOALS_S = {"help": 0.3, "tune": 3.0}


def gcs_command() -> list[str]:
    """The installed ``gcs`` script beside this interpreter, else ``python -m gcs_tools.cli``."""
    script = Path(sys.executable).with_name("gcs")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "gcs_tools.cli"]


def wall_s(command: list[str]) -> float:
    began = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - began


def tune_floor_s() -> tuple[float, float]:
    """The tuning work in process: (wall s, total fitness) of the CLI's default run, seed 0."""
    from firmware_sim.core.gains import PRESETS
    from gcs_tools.tuning.tuner import TuneOptions, tune

    result = tune(PRESETS["table2"], TuneOptions(controller="regular"), 0)
    return result.wall_s, float(result.fitness.total[0])


def line(name: str, walls: list[float], floors: list[float], floor_name: str) -> str:
    wall, floor = statistics.median(walls), statistics.median(floors)
    goal = GOALS_S[name]
    return (
        f"{name}: median {wall:.3f} s (min {min(walls):.3f}, goal ≤ {goal:g} s: "
        f"{'met' if wall <= goal else 'NOT met'}); floor ({floor_name}) {floor:.3f} s; "
        f"ratio {wall / floor:.2f}, start-up over the floor {wall - floor:.3f} s"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    arguments = parser.parse_args()
    gcs = gcs_command()
    load_before = os.getloadavg()
    help_walls, help_floors = [], []
    for _ in range(arguments.repeats):
        help_walls.append(wall_s([*gcs, "--help"]))
        help_floors.append(wall_s([sys.executable, "-c", "pass"]))
    tune_floor_s()  # load the kernels (and warm the cache) before the first floor
    tune_walls, tune_floors = [], []
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "tune.parm"
        tune = [*gcs, "tune", "--controller", "regular", "--seed", "0", "--quiet"]
        tune += ["--out", str(out)]
        for _ in range(arguments.repeats):
            tune_walls.append(wall_s(tune))
            floor, total = tune_floor_s()
            tune_floors.append(floor)
        report = json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))
    if abs(report["total_fitness"] - total) > 1e-9:
        raise SystemExit(
            f"the CLI's tuned fitness {report['total_fitness']} is not the floor's {total}: "
            "the floor is not the same work"
        )
    load_after = os.getloadavg()
    print(
        f"{' '.join(gcs)}; median of {arguments.repeats}; load average "
        f"{load_before[0]:.2f} before, {load_after[0]:.2f} after"
    )
    print(line("help", help_walls, help_floors, "python -c pass"))
    print(line("tune", tune_walls, tune_floors, "tuner in process, kernels loaded"))
    print(
        f"tune: the CLI run's own tuner call took {report['wall_s']:.3f} s (its first kernel "
        f"call loads the cache), the whole run {report['wall_s_total']:.3f} s after parsing"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
