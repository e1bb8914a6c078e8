"""The paper's fault experiment as a mission, in lockstep, from upload to landing.

A vehicle (plant and firmware, lockstep, no speed cap) gets the Table 2 cascaded gains, the
helix mission of ``gcs mission helix --land`` (100 s of helix, then NAV_LAND), the paper's
faults (motor 2 speed loss 0.54 at 20 s, motor 1 0.55 at 40 s after arming) and AUTO; the
clock runs from the start of the upload to the disarm after touchdown. Figure: wall time and
the speed-up, simulated seconds over wall seconds (goal ≥ 20×). Floor, measured in the same
run: the bare zenoh round trip of ``benchmarks/zenoh_roundtrip.py`` (two processes, the same
payload sizes) times the ticks simulated, the wall time a lockstep run cannot go below.

    .venv/bin/python -m benchmarks.helix_mission
"""

import argparse
import os
import tempfile
import time
from pathlib import Path

from benchmarks.zenoh_roundtrip import measure_roundtrip_us
from firmware_sim.testing import CONNECT_BOUND_S, launch_vehicle
from gcs_tools.client import Vehicle
from gcs_tools.missions import Helix, helix_mission

PARAMS = Path(__file__).resolve().parents[1] / "params" / "table2-cascaded.parm"
FAULTS = ((2, 0.54, 20.0), (1, 0.55, 40.0))
LOOP_RATE_HZ = 400
BOUND_S = 900.0
GOAL = 20.0


def fly(workdir: Path) -> dict[str, float]:
    """One mission flight; wall seconds and simulated seconds from upload to landing."""
    vehicle = launch_vehicle(workdir / "bench.parm", ["--lockstep"])
    try:
        with Vehicle.connect(vehicle.tcp_url, timeout_s=CONNECT_BOUND_S) as client:
            client.link.timeout_s = 60.0
            client.params.load(PARAMS)
            home = (
                client.params.get("HOME_LAT"),
                client.params.get("HOME_LON"),
                client.params.get("HOME_ALT"),
            )
            mission = helix_mission(Helix(), *home, land=True)
            started = time.perf_counter()
            started_ms = client.telemetry.latest().time_boot_ms
            client.mission.upload(mission)
            for motor, loss, at in FAULTS:
                client.faults.inject(motor, "speed", loss, at)
            client.action.set_mode("AUTO")
            client.action.arm()
            armed = time.perf_counter()
            armed_ms = client.telemetry.latest().time_boot_ms
            client.mission.wait_reached(len(mission.all_items()) - 1, BOUND_S)
            landed = client.telemetry.wait_disarmed(60.0)
            wall = time.perf_counter() - started
            return {
                "wall": wall,
                "simulated": (landed.time_boot_ms - started_ms) / 1e3,
                "flight_wall": time.perf_counter() - armed,
                "flight_simulated": (landed.time_boot_ms - armed_ms) / 1e3,
                "setup_wall": armed - started,
            }
    finally:
        vehicle.stop()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="helix-mission-") as directory:
        flight = fly(Path(directory))
    roundtrip = measure_roundtrip_us(5000)["median"]
    ticks = flight["simulated"] * LOOP_RATE_HZ
    floor_s = roundtrip * 1e-6 * ticks
    speed = flight["simulated"] / flight["wall"]
    load = ", ".join(f"{value:.2f}" for value in os.getloadavg())
    print(
        f"helix mission (100 s helix, 2 faults, land), upload to landing: {flight['wall']:.2f} s "
        f"wall for {flight['simulated']:.2f} s simulated: {speed:.1f}x real time "
        f"(goal ≥ {GOAL:g}: {'met' if speed >= GOAL else 'NOT met'})"
    )
    print(
        f"  of which upload, faults, AUTO, arm {flight['setup_wall']:.2f} s wall; arming to "
        f"touchdown {flight['flight_wall']:.2f} s wall for {flight['flight_simulated']:.2f} s "
        f"({flight['flight_simulated'] / flight['flight_wall']:.1f}x)"
    )
    print(
        f"floor: bare zenoh round trip {roundtrip:.1f} µs (median) x {ticks:.0f} ticks = "
        f"{floor_s:.2f} s; ratio wall / floor {flight['wall'] / floor_s:.2f} "
        f"(the floor's speed-up: {flight['simulated'] / floor_s:.1f}x); load average {load}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
