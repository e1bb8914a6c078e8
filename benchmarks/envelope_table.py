"""The whole fault-tolerance envelope table: wall time of ``gcs envelope`` over both
controllers, Tables 2 and 6, every scenario of section 5.3, one fault model. Goal ≤ 90 s.

Floor, measured in the same run: the flight core's own throughput on the same flights (the
paper's helix at 400 Hz with 3 RK4 sub-steps, one batched ``simulate`` call of ``--floor-batch``
vehicles), times the vehicle-seconds the table needed. The ratio (wall over floor) is what the
search costs beyond simulating its flights: per-round batches too small for the cores, the
Python between rounds.

    .venv/bin/python -m benchmarks.envelope_table [--fault-model speed] [--candidates K]
"""

import argparse
import os
import time

import numpy as np

from firmware_sim.core.faults import no_faults
from firmware_sim.core.gains import preset
from gcs_tools.envelope import (
    SCENARIOS,
    HelixFlight,
    SearchOptions,
    compute_envelope,
    envelope_cases,
    markdown_table,
    preset_gain_sets,
)

GOAL_S = 90.0


def core_throughput(flight: HelixFlight, batch: int, seconds: float) -> float:
    """Vehicle-seconds per wall second of one batched fault-free helix call."""
    short = HelixFlight(
        duration_s=seconds, loop_rate_hz=flight.loop_rate_hz, substeps=flight.substeps
    )
    gains = np.tile(preset("table2", "cascaded").to_vector(), (batch, 1))
    began = time.perf_counter()
    short.fly(gains, no_faults(batch), 10.0)
    return batch * seconds / (time.perf_counter() - began)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fault-model", choices=("speed", "thrust"), default="speed")
    parser.add_argument("--candidates", type=int, default=SearchOptions().candidates)
    parser.add_argument("--grid", type=int, default=SearchOptions().grid_points)
    parser.add_argument("--floor-batch", type=int, default=512)
    arguments = parser.parse_args()
    flight = HelixFlight()
    core_throughput(flight, 2, 0.05)  # compile (or load from the cache) before timing
    cases = envelope_cases(preset_gain_sets(), SCENARIOS, (arguments.fault_model,))
    options = SearchOptions(candidates=arguments.candidates, grid_points=arguments.grid)
    before = core_throughput(flight, arguments.floor_batch, 20.0)
    load_before = os.getloadavg()[0]
    began = time.perf_counter()
    table = compute_envelope(cases, flight, options=options)
    wall = time.perf_counter() - began
    # The machine is shared: the floor is the better of two measurements, before and after.
    throughput = max(core_throughput(flight, arguments.floor_batch, 20.0), before)
    floor = table.vehicle_seconds / throughput
    print(markdown_table(table))
    print(
        f"{len(cases)} cases ({arguments.fault_model}), {table.flights} flights of "
        f"{flight.duration_s:g} s in {table.rounds} rounds: {wall:.1f} s wall (goal "
        f"{GOAL_S:g} s: {'met' if wall <= GOAL_S else 'NOT met'})"
    )
    print(
        f"floor: {table.vehicle_seconds:.0f} vehicle-s at {throughput:.0f} vehicle-s/s "
        f"(B = {arguments.floor_batch}) = {floor:.1f} s; ratio {wall / floor:.2f}x; "
        f"load average {load_before:.2f} before, {os.getloadavg()[0]:.2f} after"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
