"""A gain changed by PARAM_SET during a hover takes effect whole, at one tick boundary, and is
visible in the logged response; a rejected value changes nothing.

The cascaded SMC's height switching term is k_inner·sat(s_inner) (eq. 18 with the derived
sign), and the run file logs both the term and the surface at every tick, so the gain the
controller actually used is their ratio, tick by tick.
"""

import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

from firmware_sim.core.control import O_DIAGNOSTICS
from firmware_sim.core.smc import D_SURFACE, D_SWITCHING
from tests.support import Processes, start_vehicle

BOUND_S = 120.0
"""Bound on every wait, so a broken build fails instead of hanging; not a speed assertion."""


def wait(connection: Any, kind: str, condition: Any = lambda m: True) -> Any:
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        message = connection.recv_match(type=kind, blocking=True, timeout=1.0)
        if message is not None and condition(message):
            return message
        connection.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                      mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # fmt: skip
    raise AssertionError(f"no {kind} satisfying the condition within {BOUND_S:g} s")


def command(connection: Any, number: int, *params: float) -> None:
    values = [*params, *([0.0] * (7 - len(params)))]
    connection.mav.command_long_send(1, 1, number, 0, *values)
    ack = wait(connection, "COMMAND_ACK", lambda m: m.command == number)
    assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED, f"command {number}: {ack}"


def test_inner_height_gain_switches_at_one_tick_and_a_rejected_value_changes_nothing(
    processes: Processes, tmp_path: Path
) -> None:
    out = tmp_path / "hover.npz"
    # Capped: the flight ends after 30 s of vehicle time, and the ground station's commands
    # must land inside it (a climb after the change); uncapped it may be over before them.
    vehicle = start_vehicle(
        processes,
        tmp_path / "params.parm",
        ["--lockstep", "--speedup", "10", "--duration", "30", "--out", str(out)],
    )
    # One connect attempt a second: the firmware listens once its imports are done, which
    # on a loaded 2-core machine takes longer than pymavlink's default 6 attempts.
    gcs = mavutil.mavlink_connection(vehicle.tcp_url, source_system=255, retries=60)
    try:
        gcs.wait_heartbeat(timeout=BOUND_S)
        command(gcs, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, 4)  # GUIDED
        command(gcs, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        command(gcs, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3)
        hovering = wait(gcs, "GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > 12_000)
        gcs.mav.param_set_send(1, 1, b"CSMC_Z_K_IN", 900.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        wait(gcs, "PARAM_ERROR", lambda m: m.param_id == "CSMC_Z_K_IN")
        gcs.mav.param_set_send(1, 1, b"CSMC_Z_K_IN", 30.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        echo = wait(gcs, "PARAM_VALUE", lambda m: m.param_id == "CSMC_Z_K_IN")
        assert echo.param_value == 30.0, f"echo {echo.param_value}, sent 30"
        changed_ms = wait(gcs, "ATTITUDE").time_boot_ms
        # A 1 m climb after the change, so that the height surface leaves zero again.
        gcs.mav.set_position_target_local_ned_send(
            0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000,
            0, 0, -4, 0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip
        assert vehicle.process.wait(timeout=BOUND_S) == 0, vehicle.log_path.read_text()
    finally:
        gcs.close()
    with np.load(out) as run:
        time_s = run["time"][:, 0]
        diagnostics = run["control"][:, O_DIAGNOSTICS:]
    surface = diagnostics[:, D_SURFACE]
    switching = diagnostics[:, D_SWITCHING]
    # Inside the boundary layer sat(s) = s, so switching / s is the gain that tick used.
    usable = (np.abs(surface) > 1e-4) & (np.abs(surface) < 1.0) & (time_s > 1.0)
    gain = np.where(usable, switching / np.where(usable, surface, 1.0), np.nan)
    before = gain[(time_s < hovering.time_boot_ms / 1e3) & usable]
    after = gain[(time_s > changed_ms / 1e3) & usable]
    assert before.size > 100 and after.size > 100, f"{before.size} / {after.size} usable ticks"
    assert np.allclose(before, 15.0), f"inner k before the change {before.min()}..{before.max()}"
    assert np.allclose(after, 30.0), f"inner k after the change {after.min()}..{after.max()}"
    # One boundary: every tick used one gain or the other, never a mixture.
    used = gain[usable]
    assert np.all(np.isclose(used, 15.0) | np.isclose(used, 30.0)), "a tick used another gain"
    first_new = int(np.argmax(np.isclose(used, 30.0)))
    assert np.all(np.isclose(used[first_new:], 30.0)), "the gain switched back and forth"
