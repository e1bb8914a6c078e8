"""The plant-lost failsafe in realtime: when the plant's state stops arriving, the firmware
commands idle motors, reports MAV_STATE_CRITICAL and says so in STATUSTEXT, and recovers
cleanly when the plant comes back (here: the plant is paused with SIGSTOP, then resumed)."""

import os
import signal
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from tests.support import Processes, child_pids, start_vehicle

BOUND_S = 60.0
"""Bound on each wait, so a broken build fails instead of hanging; not a speed assertion."""


def wait_for(connection: Any, what: str, condition: Any) -> Any:
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        message = connection.recv_match(blocking=True, timeout=0.5)
        if message is not None and condition(message):
            return message
    raise AssertionError(f"no {what} within {BOUND_S:g} s")


def is_status(text: str) -> Any:
    return lambda m: m.get_type() == "STATUSTEXT" and text in m.text


def heartbeat_state(state: int) -> Any:
    return lambda m: (
        m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.system_status == state
    )


def test_plant_loss_gives_critical_idle_and_recovery(processes: Processes, tmp_path: Path) -> None:
    # Realtime, and a plant process: the test stops and kills it.
    vehicle = start_vehicle(processes, tmp_path / "params.parm", [], plant="process")
    gcs = mavutil.mavlink_connection(vehicle.tcp_url, source_system=255)
    try:
        wait_for(gcs, "STANDBY heartbeat", heartbeat_state(mavutil.mavlink.MAV_STATE_STANDBY))
        for command, params in (
            (mavutil.mavlink.MAV_CMD_DO_SET_MODE, (1, 4)),
            (mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0)),
            (mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 2)),
        ):
            values = [*params, *([0.0] * (7 - len(params)))]
            gcs.mav.command_long_send(1, 1, command, 0, *values)
            ack = wait_for(gcs, f"ACK of {command}", lambda m, c=command: (
                m.get_type() == "COMMAND_ACK" and m.command == c))  # fmt: skip
            assert ack.result == 0, f"command {command} refused: {ack}"
        wait_for(gcs, "1.5 m", lambda m: m.get_type() == "GLOBAL_POSITION_INT"
                 and m.relative_alt > 1500)  # fmt: skip
        (plant,) = child_pids(vehicle.process.pid)
        os.kill(plant, signal.SIGSTOP)
        try:
            wait_for(gcs, "plant-lost STATUSTEXT", is_status("plant state lost"))
            wait_for(gcs, "CRITICAL heartbeat", heartbeat_state(mavutil.mavlink.MAV_STATE_CRITICAL))
            outputs = wait_for(
                gcs, "SERVO_OUTPUT_RAW", lambda m: m.get_type() == "SERVO_OUTPUT_RAW"
            )
            pwm = [outputs.servo1_raw, outputs.servo2_raw, outputs.servo3_raw, outputs.servo4_raw]
            assert max(pwm) <= 1240, f"motor outputs {pwm} µs while the plant is lost, idle ≤ 1240"
        finally:
            os.kill(plant, signal.SIGCONT)
        wait_for(gcs, "plant-restored STATUSTEXT", is_status("Plant link restored"))
        wait_for(gcs, "ACTIVE heartbeat", heartbeat_state(mavutil.mavlink.MAV_STATE_ACTIVE))
        assert vehicle.process.poll() is None, vehicle.log_path.read_text()
    finally:
        gcs.close()
