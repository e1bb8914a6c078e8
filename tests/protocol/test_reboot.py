"""Reboot in place (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 1), driven by a pymavlink ground
station: no process restarts, the link stays open and heartbeats go on, and the autopilot that
comes back is the one a fresh start would give: ``time_boot_ms`` from 0, the default mode,
parameters and mission as their files hold them, a new onboard log, the plant back on the
ground at home. Armed, the reboot is DENIED unless param6 carries
REBOOT_SHUTDOWN_CONDITIONS_FORCE (20190226, what MAVProxy's ``reboot force`` sends).

Lockstep vehicles unless a test says otherwise; the realtime test flies both plant placements,
because there the plant's clock runs on its own and is reset over zenoh (``fc/reset``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_tools.client import Vehicle
from tests.mavlink_client import ARMED, Gcs, home_item, item_position, waypoint
from tests.support import Processes, VehicleProcess, expect, start_vehicle
from tests.support import gcs as run_gcs

pytestmark = pytest.mark.usefixtures("mavlink2_clients")

REBOOT = mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
FORCE = mavlink.REBOOT_SHUTDOWN_CONDITIONS_FORCE
GUIDED, LOITER = 4, 5
TAKEOFF_M = 1.0


@pytest.fixture
def gcs(vehicle: VehicleProcess) -> Any:
    station = Gcs(vehicle, vehicle.tcp_url)
    yield station
    station.close()


def boot_ms_after(gcs: Gcs, mark: int) -> list[int]:
    """``time_boot_ms`` of the ATTITUDE messages read since ``mark``."""
    return [int(m.time_boot_ms) for m in gcs.since(mark, "ATTITUDE")]


def reboot(gcs: Gcs, *params: float) -> int:
    """Reboot (accepted) and wait for the new boot's first ATTITUDE; the history mark taken
    just before the command."""
    mark = gcs.mark()
    before = gcs.attitude_ms()
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, REBOOT, 1, *params)
    gcs.wait("an ATTITUDE of the new boot", "ATTITUDE", lambda m: m.time_boot_ms < before)
    return mark


def log_count(gcs: Gcs) -> int:
    start = gcs.mark()
    gcs.conn.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    entry = gcs.wait("a LOG_ENTRY", "LOG_ENTRY", since=start)
    return int(entry.num_logs)


def test_a_reboot_starts_a_fresh_boot_on_the_open_link(vehicle: VehicleProcess, gcs: Gcs) -> None:
    home = gcs.home()
    target = waypoint(home, 5.0, 0.0, 3.0)
    gcs.upload([home_item(home), target])
    gcs.set_param("SMC_PIT_K", 8.25)
    gcs.set_mode(GUIDED)
    logs_before = log_count(gcs)
    gcs.wait("2 s of vehicle time", "ATTITUDE", lambda m: m.time_boot_ms >= 2000)
    # A value written to the file behind the vehicle's back is what the next boot reads.
    vehicle.params_file.write_text(vehicle.params_file.read_text() + "SMC_RLL_K 9.5\n")

    mark = reboot(gcs)

    after = boot_ms_after(gcs, mark)
    restart = next(i for i in range(1, len(after)) if after[i] < after[i - 1])
    assert after[restart] < 1000, f"time_boot_ms after the reboot: {after[restart:][:5]}"
    assert after[restart:] == sorted(after[restart:])
    assert gcs.since(mark, "STATUSTEXT") and "Rebooting" in gcs.texts
    beat = gcs.wait("a heartbeat of the new boot", "HEARTBEAT", lambda m: True)
    assert beat.custom_mode == LOITER, "the mode is the boot default again"
    assert not beat.base_mode & ARMED
    assert gcs.value("SMC_PIT_K") == pytest.approx(8.25)
    assert gcs.value("SMC_RLL_K") == pytest.approx(9.5)
    items = gcs.download()
    assert len(items) == 2
    assert item_position(items[1]) == pytest.approx((target.lat, target.lon, target.alt))
    assert log_count(gcs) == logs_before + 1, "a new onboard log begins with the new boot"
    assert vehicle.process.poll() is None
    gcs.arm()  # ready to fly again


def test_armed_the_reboot_is_denied_unless_forced(gcs: Gcs) -> None:
    gcs.set_mode(GUIDED)
    gcs.arm()
    before = gcs.attitude_ms()
    ack = gcs.expect(mavlink.MAV_RESULT_DENIED, REBOOT, 1)
    assert ack.command == REBOOT
    assert gcs.text_containing("Reboot refused")
    assert gcs.attitude_ms() >= before, "no reboot happened"
    assert gcs.armed()

    reboot(gcs, 0, 0, 0, 0, FORCE)
    assert not gcs.armed()


def _frame(gcs: Gcs, command: int, *params: float) -> bytes:
    """A COMMAND_LONG frame, numbered as the client numbers what it sends."""
    padded = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    message = gcs.conn.mav.command_long_encode(1, 1, command, 0, *padded)
    frame = bytes(message.pack(gcs.conn.mav))
    gcs.conn.mav.seq = (gcs.conn.mav.seq + 1) % 256
    return frame


def test_a_command_behind_an_accepted_reboot_is_left_to_the_next_boot(gcs: Gcs) -> None:
    """An arm in the same TCP write as the reboot is the new boot's to handle: ACCEPTED, and
    the vehicle armed. The ending boot handled it before: ACCEPTED, then lost with that boot
    (the new boot came up disarmed), or, read but not yet handled, dropped unanswered."""
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    before = gcs.attitude_ms()
    mark = gcs.mark()
    gcs.conn.write(_frame(gcs, REBOOT, 1) + _frame(gcs, arm, 1))
    answers = {}
    while len(answers) < 2:
        ack = gcs.wait("the two COMMAND_ACKs", "COMMAND_ACK",
                       lambda m: m.command in (REBOOT, arm) and m.command not in answers,
                       since=mark)  # fmt: skip
        answers[int(ack.command)] = int(ack.result)
    assert answers == {REBOOT: mavlink.MAV_RESULT_ACCEPTED, arm: mavlink.MAV_RESULT_ACCEPTED}
    gcs.wait("an ATTITUDE of the new boot", "ATTITUDE", lambda m: m.time_boot_ms < before)
    assert gcs.armed()


def test_only_action_1_reboots(gcs: Gcs) -> None:
    before = gcs.attitude_ms()
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, REBOOT, 0)  # "do nothing" for the autopilot
    gcs.expect(mavlink.MAV_RESULT_UNSUPPORTED, REBOOT, 2)  # shutdown: stop the process
    assert gcs.attitude_ms() >= before, "neither rebooted"


@pytest.mark.parametrize("plant", ["inproc", "process"])
def test_a_realtime_reboot_puts_the_vehicle_back_on_the_ground_at_home(
    processes: Processes, tmp_path: Path, plant: str
) -> None:
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm", [], plant=plant)
    gcs = Gcs(vehicle, vehicle.tcp_url)
    try:
        gcs.set_mode(GUIDED)
        gcs.arm()
        gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_NAV_TAKEOFF,
                   0, 0, 0, 0, 0, 0, TAKEOFF_M)  # fmt: skip
        gcs.wait("half the take-off height", "LOCAL_POSITION_NED",
                 lambda m: -m.z > TAKEOFF_M / 2)  # fmt: skip

        mark = reboot(gcs, 0, 0, 0, 0, FORCE)

        first = gcs.wait("a position of the new boot", "LOCAL_POSITION_NED",
                         lambda m: m.time_boot_ms < 1000, since=mark)  # fmt: skip
        assert abs(first.z) < 0.05 and abs(first.x) < 0.05 and abs(first.y) < 0.05
        later = gcs.wait("a position 1 s into the new boot", "LOCAL_POSITION_NED",
                         lambda m: 1000 <= m.time_boot_ms < 5000)  # fmt: skip
        assert abs(later.z) < 0.05 and abs(later.vz) < 0.05, "at rest on the ground"
        assert not gcs.armed()
    finally:
        gcs.close()


def test_gcs_reboot_reboots_and_refuses_while_armed(vehicle: VehicleProcess, gcs: Gcs) -> None:
    url = ("--connect", vehicle.tcp_url)
    gcs.set_mode(GUIDED)
    done = run_gcs(*url, "action", "reboot")
    expect(done, 0)
    assert "rebooted" in done.stdout
    gcs.wait("a heartbeat of the new boot, in the default mode", "HEARTBEAT",
             lambda m: m.custom_mode == LOITER)  # fmt: skip
    gcs.set_mode(GUIDED)
    gcs.arm()
    refused = run_gcs(*url, "action", "reboot")
    expect(refused, 1)
    assert "Reboot refused: armed" in refused.stderr
    assert gcs.armed()
    beat = gcs.wait("a vehicle heartbeat", "HEARTBEAT", lambda m: m.get_srcComponent() == 1)
    assert beat.custom_mode == GUIDED, "still the same boot"


def test_a_reboot_clears_a_motor_switched_off_by_command_but_keeps_parameter_faults(
    client: Vehicle,
) -> None:
    client.params.set("FLT_SPD_M2", 0.25)  # a parameter fault: persists
    client.faults.switch_off(3)  # MAV_CMD_INJECT_FAILURE: run-time state
    client.faults.wait_active(lambda f: f.off_by_command == (3,), what="motor 3 off by command")
    client.action.reboot()
    faults = client.faults.wait_active(
        lambda f: f.off_by_command == () and f.time_us < 2_000_000, what="the new boot's faults"
    )
    assert faults.off_by_command == ()
    assert client.params.get("FLT_SPD_M2") == pytest.approx(0.25)
