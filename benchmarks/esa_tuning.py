"""ESA tuning wall time: the regular SMC (goal ≤ 3 s) and the cascaded SMC (goal ≤ 10 s), each
reaching a total step-test fitness at least that of Table 2's gains under the same fitness.

Each run is ``gcs_tools.tuning.tuner.tune`` with its defaults (the CLI's: 2 s height-apart
step test at 400 Hz with 3 RK4 sub-steps, stable box, index pairing, Tables 3-5 constants with
at most 12 aphids per space, 20 generations per phase), by default without an aphid placed at
the start gains (``seed_start=False``; ``--seed-start`` places one, as ``gcs tune`` does), so
the search has to find its gains from random places; Table 2's gains are flown separately under
the same test for the comparison. Reported per controller: the median wall time over the
seeds, every seed's tuned total fitness against Table 2's (and Table 6's), generations and
step-test flights.

On a loaded machine the wall time is the machine's, not the tuner's: the CPU time (all threads)
is printed beside it; on an idle machine the wall time is about CPU time / threads.

Floor, measured in the same run: the time of one batched simulation of the population (the
run's mean batch per generation, ``step_test_fitness`` alone), times the number of batched
simulations the run made. The ratio (wall time over floor) is what the ESA's bookkeeping and
the Python between generations add to the simulations themselves.

    .venv/bin/python -m benchmarks.esa_tuning [--seeds 1 2 3] [--seed-start]
        [--steps height-apart|simultaneous|separate]
"""

import argparse
import os
import statistics
import time

import numba
import numpy as np

from firmware_sim.core.fitness import STEP_MODES, StepTest, step_test_fitness
from firmware_sim.core.gains import preset
from gcs_tools.tuning.tuner import TuneOptions, TuneResult, quantized, tune

GOALS_S = {"regular": 3.0, "cascaded": 10.0}


def floor_s(result: TuneResult, test: StepTest, controller: str) -> float:
    """One batched step-test simulation of the run's mean population, times its simulations."""
    rows = max(1, round(result.simulated_flights / test.flights_per_set / result.simulations))
    gains = np.tile(preset("table2", controller).to_vector(), (rows, 1))
    began = time.perf_counter()
    step_test_fitness(gains, test)
    return (time.perf_counter() - began) * result.simulations


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--steps", default=STEP_MODES[0], choices=STEP_MODES)
    parser.add_argument("--seed-start", action="store_true", help="an aphid at Table 2's gains")
    arguments = parser.parse_args()
    test = StepTest(steps=arguments.steps)
    step_test_fitness(preset("table2", "regular").to_vector()[None], test)  # compile / load
    print(
        f"threads: {numba.get_num_threads()}; step test {test.duration_s:g} s {test.steps}, "
        f"{test.loop_rate_hz} Hz loop, {test.sim_rate_hz} Hz RK4; load average "
        + " ".join(f"{v:.2f}" for v in os.getloadavg())
    )
    for controller, goal in GOALS_S.items():
        tables = {
            name: float(
                step_test_fitness(
                    quantized(preset(name, controller)).to_vector()[None], test
                ).total[0]
            )
            for name in ("table2", "table6")
        }
        options = TuneOptions(controller=controller, test=test, seed_start=arguments.seed_start)
        walls, floors, totals, cpus = [], [], [], []
        for seed in arguments.seeds:
            cpu_began = time.process_time()
            result = tune(preset("table2", controller), options, seed)
            cpus.append(time.process_time() - cpu_began)
            walls.append(result.wall_s)
            floors.append(floor_s(result, test, controller))
            totals.append(float(result.fitness.total[0]))
            generations = sum(p.result.generations for p in result.phases)
            extinct = [
                s.space.name for p in result.phases for s in p.result.spaces
                if s.extinct_generation is not None
            ]  # fmt: skip
            print(
                f"  {controller} seed {seed}: {result.wall_s:.2f} s (CPU {cpus[-1]:.2f} s), "
                f"{generations} generations, "
                f"{result.simulations} batched simulations, {result.simulated_flights} flights, "
                f"total fitness {totals[-1]:.3f} (upright {bool(result.fitness.upright[0])})"
                + (f", extinct: {' '.join(extinct)}" if extinct else "")
            )
        wall = statistics.median(walls)
        floor = statistics.median(floors)
        reached = all(total >= tables["table2"] for total in totals)
        print(
            f"{controller}: median {wall:.2f} s (goal {goal:g} s: "
            f"{'met' if wall <= goal else 'NOT met'}); tuned total fitness "
            f"{min(totals):.3f}..{max(totals):.3f} vs Table 2 {tables['table2']:.3f} "
            f"({'reached' if reached else 'NOT reached'}), Table 6 {tables['table6']:.3f}; "
            f"floor {floor:.2f} s; ratio {wall / floor:.2f}x; median CPU "
            f"{statistics.median(cpus):.2f} s over {numba.get_num_threads()} threads"
        )
    print("load average after: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
