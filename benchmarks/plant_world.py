"""A plant world's step: ``dynamics.plant_tick`` of N vehicles, as a plant process calls it.

For each N of ``--counts`` (default 1, 16, 64, 1024): N vehicles in flight (rates of a few
rad/s, motors near hover, no faults), stepped ``--steps`` times (a world of more than 64, as
many vehicle sub-steps as 64 take) at three RK4 sub-steps of a 1200 Hz plant under a 400 Hz
loop, from a compiled loop (no Python between steps), on one thread as a plant process runs
it. Printed: µs per world step and ns per vehicle sub-step
(medians of ``--repeats``), beside the floor measured in the same run: the compiled
multiply-add loop of ``batch_throughput`` over the same vehicle sub-steps on one thread, what
any compiled loop over the vehicles' states costs before it computes anything. A vehicle
alone is a block of one lane (``core.lanes``); N ≥ 8 fills vector registers.

    .venv/bin/python -m benchmarks.plant_world [--counts 1,16,64,1024] [--steps 2000]
        [--repeats 5]
"""

import argparse
import statistics
import time

import numba
import numpy as np

from benchmarks.batch_throughput import floor_loop
from firmware_sim.core.arrays import FloatArray, IntArray
from firmware_sim.core.dynamics import PLANT_OUTPUT_SIZE, PLANT_SCRATCH_SHAPE, plant_tick
from firmware_sim.core.faults import no_faults
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import STATE_SIZE, VehicleState

SIM_RATE_HZ = 1200.0
SUBSTEPS = 3
HOVER_SPEED = 560.0
"""rad/s on each motor: about the Pelican's hover."""


@numba.njit(cache=True)
def step_world(
    states: FloatArray,
    commands: FloatArray,
    faults: FloatArray,
    model: FloatArray,
    steps: IntArray,
    outputs: FloatArray,
    scratch: FloatArray,
    count: int,
) -> None:
    """``count`` world steps with no Python between them."""
    for _ in range(count):
        plant_tick(states, commands, faults, model, steps, SIM_RATE_HZ, SUBSTEPS, outputs, scratch)


def world_step_us(vehicles: int, count: int) -> float:
    rng = np.random.default_rng(vehicles)
    start = np.tile(VehicleState.at_rest((0.0, 0.0, 10.0)).vector, (vehicles, 1))
    start[:, 6:12] = rng.uniform(-3.0, 3.0, (vehicles, 6))  # angles and rates in flight
    commands = HOVER_SPEED + rng.uniform(-20.0, 20.0, (vehicles, MOTOR_COUNT))
    faults = no_faults(vehicles)
    steps = np.zeros(vehicles, dtype=np.int64)
    outputs = np.zeros((vehicles, PLANT_OUTPUT_SIZE))
    scratch = np.empty(PLANT_SCRATCH_SHAPE)
    model = PELICAN.to_vector()
    began = time.perf_counter()
    step_world(start, commands, faults, model, steps, outputs, scratch, count)
    return (time.perf_counter() - began) / count * 1e6


def floor_ns(vehicles: int, count: int) -> float:
    """The multiply-add loop, ns per vehicle sub-step."""
    states = np.zeros((vehicles, STATE_SIZE))
    began = time.perf_counter()
    floor_loop(states, count * SUBSTEPS)
    return (time.perf_counter() - began) / (vehicles * count * SUBSTEPS) * 1e9


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", default="1,16,64,1024")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    arguments = parser.parse_args()
    counts = [int(count) for count in arguments.counts.split(",")]
    numba.set_num_threads(1)
    world_step_us(2, 1)  # compile (or load from the cache) before timing
    floor_ns(2, 1)
    print(f"one thread; {SUBSTEPS} RK4 sub-steps of a {SIM_RATE_HZ:.0f} Hz plant a step")
    for vehicles in counts:
        steps = max(10, arguments.steps * 64 // max(vehicles, 64))
        step_us = statistics.median(
            world_step_us(vehicles, steps) for _ in range(arguments.repeats)
        )
        floor = statistics.median(floor_ns(vehicles, steps) for _ in range(arguments.repeats))
        per_vehicle = step_us * 1e3 / (vehicles * SUBSTEPS)
        print(
            f"N = {vehicles:5d}: {step_us:9.2f} µs a world step, {per_vehicle:6.1f} ns a vehicle "
            f"sub-step; floor {floor:.1f} ns; ratio {per_vehicle / floor:.1f}x"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
