"""The plant-lost failsafe in realtime: when the plant's state stops arriving, the firmware
commands idle motors, reports MAV_STATE_CRITICAL and says so in STATUSTEXT, and recovers
cleanly when the plant comes back: paused with SIGSTOP, then resumed; or killed with SIGKILL
in flight, then a new one started by hand on the same zenoh endpoint and vehicle id."""

import os
import random
import signal
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from tests.mavlink_client import Gcs
from tests.support import PLANT, Processes, child_pids, start_vehicle

BOUND_S = 60.0
"""Bound on each wait, so a broken build fails instead of hanging; not a speed assertion."""
GUIDED = 4
HOVER_M = 2.0
PLANT_SEED = 20261223
PLANT_CYCLES = 3
IDLE_PWM = 1240
CRITICAL = mavutil.mavlink.MAV_STATE_CRITICAL
ARMED = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
"""SERVO_OUTPUT_RAW at idle motor speed (Ω_min) is 1239 µs."""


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
    gcs = mavutil.mavlink_connection(vehicle.tcp_url, source_system=255, retries=60)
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


def _take_off(gcs: Gcs) -> None:
    gcs.expect(mavutil.mavlink.MAV_RESULT_ACCEPTED, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF,
               0, 0, 0, 0, 0, 0, HOVER_M)  # fmt: skip


def test_plants_killed_in_flight_fail_safe_and_plants_started_by_hand_are_picked_up(
    processes: Processes, tmp_path: Path
) -> None:
    """SIGKILL of the plant at a random moment of a flight (the climb or the hover, drawn
    from a seed), PLANT_CYCLES times: the failsafe acts (STATUSTEXT, CRITICAL, idle motors)
    and the loop goes on (a fault schedule set meanwhile waits for a plant instead of
    stalling it); a plant started by hand on the firmware's zenoh endpoint, as a
    ``--no-plant`` user starts one, is picked up: it starts at rest on the ground, where the
    vehicle waits, armed, takes off again with it and holds its hover, the fault schedule
    handed to the new plant. The first plant killed is firmware-sim's own child, the others
    were started by hand."""
    os.environ["MAVLINK20"] = "1"  # the pymavlink client of tests.mavlink_client speaks v2
    rng = random.Random(PLANT_SEED)
    vehicle = start_vehicle(processes, tmp_path / "params.parm", [], plant="process")
    gcs = Gcs(vehicle, vehicle.tcp_url)
    try:
        gcs.set_mode(GUIDED)
        gcs.arm()
        (plant,) = child_pids(vehicle.process.pid)
        for cycle in range(PLANT_CYCLES):
            _take_off(gcs)  # from the ground: the first plant's, then each new one's
            delay_s = rng.uniform(0.5, 4.0)  # the climb to 2 m takes about 2 s, then hover
            flying_ms = gcs.vehicle_ms + delay_s * 1000
            gcs.wait(f"cycle {cycle}: {delay_s:.2f} s of flight", "ATTITUDE",
                     lambda m, t=flying_ms: m.time_boot_ms >= t)  # fmt: skip
            height = gcs.wait("a position", "GLOBAL_POSITION_INT", since=gcs.mark())
            texts = len(gcs.texts)
            os.kill(plant, signal.SIGKILL)
            gcs.text_containing("Failsafe: plant state lost, motors idle", texts)
            lost = gcs.wait("CRITICAL", "HEARTBEAT", lambda m: m.system_status == CRITICAL)
            assert lost.base_mode & ARMED, f"cycle {cycle}: disarmed by the plant's loss"
            outputs = gcs.wait("SERVO_OUTPUT_RAW", "SERVO_OUTPUT_RAW", since=gcs.mark())
            pwm = [outputs.servo1_raw, outputs.servo2_raw, outputs.servo3_raw, outputs.servo4_raw]
            assert max(pwm) <= IDLE_PWM, f"cycle {cycle}: motors at {pwm} µs, idle ≤ 1240"
            if cycle == 0:  # the loop goes on: a fault schedule set now waits for a plant
                gcs.set_param("FLT_START", 600.0)  # far after arming: never active here
                gcs.set_param("FLT_SPD_M1", 0.5)
                lost_ms = gcs.vehicle_ms
                gcs.wait("2 s of vehicle time with the plant lost", "ATTITUDE",
                         lambda m, t=lost_ms: m.time_boot_ms >= t + 2000)  # fmt: skip
                assert not [t for t in gcs.texts[texts:] if "plant ack" in t], (
                    f"a fault schedule acknowledged by no plant: {gcs.texts[texts:]}"
                )
            assert vehicle.process.poll() is None, vehicle.log_path.read_text()[-2000:]
            by_hand = processes.start(
                [*PLANT, "--vehicle", "1", "--zenoh-connect", vehicle.zenoh_listen],
                stderr=(tmp_path / f"plant-by-hand-{cycle}.log").open("w"),
            )
            plant = by_hand.pid
            gcs.text_containing("Plant link restored: on the ground", texts)
            schedule = gcs.text_containing("plant ack #", texts)
            assert schedule.startswith("Fault: m1 speed 0.5@"), f"the schedule: {schedule}"
            print(f"cycle {cycle}: plant killed {delay_s:.2f} s after take-off, at "
                  f"{height.relative_alt / 1000:.2f} m; a new plant picked up")  # fmt: skip
        _take_off(gcs)
        start = gcs.mark()
        gcs.wait("1.8 m with the last plant", "GLOBAL_POSITION_INT",
                 lambda m: m.relative_alt > 1800)  # fmt: skip
        heights = [m.relative_alt / 1000 for m in gcs.collect(2.0, "GLOBAL_POSITION_INT")]
        assert max(abs(h - HOVER_M) for h in heights) < 0.3, (
            f"the hover with the last plant: {min(heights):.2f}..{max(heights):.2f} m, "
            f"{HOVER_M} ± 0.3 m"
        )
        climb = [m.relative_alt for m in gcs.since(start, "GLOBAL_POSITION_INT")]
        assert min(climb) < 500, f"the climb began on the ground: {climb[:3]} mm"
        assert vehicle.process.poll() is None
    finally:
        gcs.close()
