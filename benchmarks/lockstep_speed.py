"""Lockstep speed: simulated seconds per wall second of the two-process helix, 400 / 1200 Hz.

The firmware flies the paper's helix in lockstep with its plant (cascaded SMC, Table 2) for
``--seconds`` simulated seconds (default 60). The floor, measured in the same run, is a bare
zenoh ping-pong between two processes with the same payload sizes (motor command out, plant
state back), ``benchmarks/zenoh_roundtrip.py``. Goals: ≥ 25× real time (a whole tick under
100 µs) and a tick ≤ 2× the bare round trip. Prints the median of ``--repeats`` runs.

    .venv/bin/python -m benchmarks.lockstep_speed [--seconds 60] [--repeats 3]
"""

import argparse
import statistics

from benchmarks._firmware_run import run_firmware
from benchmarks.zenoh_roundtrip import measure_roundtrip_us


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=3)
    arguments = parser.parse_args()
    speeds, ticks_us, cpus, floors = [], [], [], []
    for _ in range(arguments.repeats):
        floors.append(measure_roundtrip_us(5000)["median"])
        run = run_firmware(
            [
                "--lockstep",
                "--mavlink",
                "none",
                "--trajectory",
                "helix",
                "--duration",
                str(arguments.seconds),
            ]
        )
        speeds.append(run["speed"])
        ticks_us.append(run["wall"] / run["ticks"] * 1e6)
        cpus.append(run["cpu"])
    speed = statistics.median(speeds)
    tick = statistics.median(ticks_us)
    floor = statistics.median(floors)
    print(
        f"lockstep helix, 400 Hz loop / 1200 Hz RK4, {arguments.seconds:g} s simulated, median "
        f"of {arguments.repeats}: {speed:.1f}x real time (goal ≥ 25: "
        f"{'met' if speed >= 25 else 'NOT met'}), {tick:.1f} µs per tick, firmware CPU "
        f"{statistics.median(cpus):.0f} %"
    )
    print(
        f"floor: bare zenoh round trip {floor:.1f} µs (median); ratio tick / round trip "
        f"{tick / floor:.2f} (goal ≤ 2: {'met' if tick / floor <= 2 else 'NOT met'})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
