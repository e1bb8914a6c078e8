"""Reboot in place: wall time from sending MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN to the vehicle's
ACCEPTED answer to an arm command of its new boot (goal ≤ 100 ms), for a realtime vehicle with
its plant in process and with a plant-sim child.

Each cycle: the client sends the reboot, reads until the reboot's COMMAND_ACK, then sends
COMPONENT_ARM_DISARM 1 until one is ACCEPTED (one that reaches the vehicle after it accepted
the reboot waits for the new boot, which answers it; until 2026-12-24 the ending boot answered
it, and the figure was that answer, 1.1 ms), and disarms.
The floor, measured in the same run on the same connection between reboots, is one arm command
answered ACCEPTED (a MAVLink round trip through a realtime tick): the ratio says what the
reboot costs over what arming costs anyway.

    .venv/bin/python -m benchmarks.reboot_time [--cycles 20]
"""

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from firmware_sim.testing import launch_vehicle

GOAL_MS = 100.0
BOUND_S = 30.0
ARM_RETRY_S = 0.005
"""How long to wait before sending an arm again that was refused (one arm at a time: answers
to several in flight would be taken for the disarm's and the next arm's)."""


def _connect(url: str) -> Any:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    deadline = time.monotonic() + BOUND_S
    while True:
        try:
            connection = mavutil.mavlink_connection(url, source_system=255, retries=0)
            break
        except ConnectionRefusedError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    if connection.wait_heartbeat(timeout=BOUND_S) is None:
        raise SystemExit(f"no heartbeat on {url}")
    return connection


def _until(connection: Any, kind: str, condition: Any, timeout_s: float = BOUND_S) -> Any:
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        message = connection.recv_match(type=kind, blocking=True, timeout=remaining)
        if message is not None and condition(message):
            return message
    return None


def _arm(connection: Any, mavlink: Any) -> float:
    """Arm until ACCEPTED; seconds it took."""
    began = time.perf_counter()
    while True:
        connection.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        ack = _until(
            connection, "COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        )
        if ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED:
            return time.perf_counter() - began
        if time.perf_counter() - began > BOUND_S:
            raise SystemExit("the vehicle never accepted the arm command")
        time.sleep(ARM_RETRY_S)


def _disarm(connection: Any, mavlink: Any) -> None:
    connection.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0
    )
    _until(connection, "COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)


def measure(plant: str, cycles: int) -> tuple[list[float], list[float]]:
    """(reboot-to-armed ms, floor arm ms) per cycle."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    with tempfile.TemporaryDirectory() as folder:
        vehicle = launch_vehicle(Path(folder) / "vehicle.parm", [], plant=plant)
        try:
            connection = _connect(vehicle.tcp_url)
            reboots: list[float] = []
            floors: list[float] = []
            for _ in range(cycles):
                floors.append(_arm(connection, mavlink) * 1e3)
                _disarm(connection, mavlink)
                began = time.perf_counter()
                connection.mav.command_long_send(
                    1, 1, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0, 0, 0
                )
                ack = _until(
                    connection,
                    "COMMAND_ACK",
                    lambda m: m.command == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                )
                if ack is None or ack.result != mavlink.MAV_RESULT_ACCEPTED:
                    raise SystemExit(f"reboot not accepted: {ack}")
                _arm(connection, mavlink)
                reboots.append((time.perf_counter() - began) * 1e3)
                _disarm(connection, mavlink)
            connection.close()
        finally:
            vehicle.stop()
    return reboots, floors


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20)
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}; {args.cycles} reboots per placement")
    met = True
    for plant in ("inproc", "process"):
        reboots, floors = measure(plant, args.cycles)
        median, floor = statistics.median(reboots), statistics.median(floors)
        met = met and median <= GOAL_MS
        print(
            f"--plant {plant}: reboot to armed median {median:.1f} ms (p90 "
            f"{statistics.quantiles(reboots, n=10)[-1]:.1f}, max {max(reboots):.1f}; goal ≤ "
            f"{GOAL_MS:g} ms: {'met' if median <= GOAL_MS else 'NOT met'}); floor (one arm "
            f"command) {floor:.1f} ms; ratio {median / floor:.2f}"
        )
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
