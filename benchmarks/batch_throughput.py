"""Batch throughput: vehicle-seconds simulated per wall second, plant + controller in process.

RK4 at 1 kHz, controller at 1 kHz (one sub-step per tick), cascaded SMC with Table 2 gains on
the paper's helix, at B = 1 and B = 4096. Goals (issue 11): B = 1 ≥ 2000, B = 4096 ≥ 20000.

Floor, measured in the same run: the same (vehicle, tick) loops in compiled code doing one
multiply-add per state element and tick — what any compiled batch simulation costs before it
computes anything. The ratio (our cost per vehicle-tick over the floor's) says how much of the
time is the model and controller rather than the loop machinery.

    .venv/bin/python -m benchmarks.batch_throughput [--repeats 5]
"""

import argparse
import statistics
import time

import numba
import numpy as np

from firmware_sim.core.delay import no_delays
from firmware_sim.core.faults import no_faults
from firmware_sim.core.gains import preset
from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX
from firmware_sim.core.model import PELICAN
from firmware_sim.core.sim import simulate
from firmware_sim.core.state import VehicleState

GOALS = {1: 2000.0, 4096: 20000.0}
RATE_HZ = 1000.0


@numba.njit(parallel=True, cache=True)
def floor_loop(states: np.ndarray, ticks: int) -> np.ndarray:
    """One multiply-add per state element per tick, vehicles in parallel."""
    for vehicle in numba.prange(states.shape[0]):
        for _ in range(ticks):
            for i in range(states.shape[1]):
                states[vehicle, i] = states[vehicle, i] * 0.999 + 1e-3
    return states


def vehicle_seconds_per_second(batch: int, simulated_s: float) -> float:
    gains = np.tile(preset("table2", "cascaded").to_vector(), (batch, 1))
    start = np.tile(VehicleState.at_rest((20.0, 10.0, 0.0)).vector, (batch, 1))
    faults = no_faults(batch)
    params = np.tile(PAPER_HELIX, (batch, 1))
    model = PELICAN.to_vector()
    ticks = round(simulated_s * RATE_HZ)
    began = time.perf_counter()
    simulate(
        start, gains, model, faults, REF_HELIX, params, RATE_HZ, 1, ticks, 0.0, 0,
        no_delays(batch), no_delays(batch),
    )  # fmt: skip
    return batch * simulated_s / (time.perf_counter() - began)


def floor_vehicle_ticks_per_second(batch: int, ticks: int) -> float:
    states = np.zeros((batch, 12))
    began = time.perf_counter()
    floor_loop(states, ticks)
    return batch * ticks / (time.perf_counter() - began)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    arguments = parser.parse_args()
    vehicle_seconds_per_second(2, 0.01)  # compile (or load from cache) before timing
    floor_vehicle_ticks_per_second(2, 10)
    print(f"threads: {numba.get_num_threads()}; RK4 and controller at {RATE_HZ:.0f} Hz")
    for batch, goal in GOALS.items():
        simulated = 30.0 if batch == 1 else 2.0
        figures = [vehicle_seconds_per_second(batch, simulated) for _ in range(arguments.repeats)]
        floors = [
            floor_vehicle_ticks_per_second(batch, round(simulated * RATE_HZ))
            for _ in range(arguments.repeats)
        ]
        figure = statistics.median(figures)
        floor = statistics.median(floors)
        ns_per_tick = 1e9 / (figure * RATE_HZ)
        floor_ns = 1e9 / floor
        print(
            f"B = {batch:5d}: {figure:8.0f} vehicle-s/s (goal {goal:.0f}: "
            f"{'met' if figure >= goal else 'NOT met'}), {ns_per_tick:.0f} ns per vehicle-tick; "
            f"floor {floor_ns:.1f} ns per vehicle-tick; ratio {ns_per_tick / floor_ns:.1f}x"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
