"""MAVSDK (the 4.x native binding) as a real client: it finds the vehicle, its health checks
pass, and it arms, takes off to 5 m and lands it with the Action plugin; a refused parameter
set fails with VALUE_OUT_OF_RANGE and leaves the next set and read right (Param plugin); it
uploads the helix mission with MissionRaw, downloads it back (commands, frames and positions
as uploaded: the plain frames the file has), starts it and switches a motor off with the
Failure plugin."""

from collections.abc import Callable
from pathlib import Path

import pytest
from mavsdk.plugins.action import Action
from mavsdk.plugins.failure import Failure, FailureResult, FailureType, FailureUnit
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw
from mavsdk.plugins.param import Param, ParamError, ParamResult
from mavsdk.plugins.telemetry import Telemetry

from firmware_sim.testing import wait_vehicle_time
from gcs_tools.missions import read_mission
from tests.mavsdk_client import mavsdk_vehicle, wait_until
from tests.support import Processes, connect_client, expect, gcs


def test_mavsdk_health_arm_takeoff_land(processes: Processes, tmp_path: Path) -> None:
    _vehicle, _sdk, system = mavsdk_vehicle(processes, tmp_path / "params.parm")
    telemetry, action = Telemetry(system), Action(system)
    wait_until(telemetry.health_all_ok, "MAVSDK health_all_ok")
    health = telemetry.health()
    assert health.is_armable, f"MAVSDK health {vars(health)}: not armable"
    action.set_takeoff_altitude(5.0)
    action.arm()
    action.takeoff()
    wait_until(lambda: telemetry.position().relative_altitude_m > 4.7, "5 m (MAVSDK position)")
    action.land()
    wait_until(lambda: not telemetry.armed(), "disarmed after landing")
    height = telemetry.position().relative_altitude_m
    assert height < 0.2, f"disarmed at {height:.2f} m, on the ground < 0.2 m"


REJECTION_ROUNDS = 20
"""Rounds of refused set, valid set, read. With a second answer to the refusal (the old value
echoed in PARAM_VALUE, before PARAM_ERROR or after it) MAVSDK got 105 and 85 of 150 results of
50 such rounds wrong, the first in round 0 or 1 (measured): valid sets failing
VALUE_OUT_OF_RANGE, reads returning the value before the set; 20 rounds catch it."""


def param_result(request: Callable[..., object], *arguments: object) -> ParamResult:
    """The result of the Param request ``request(*arguments)``: SUCCESS, or the one its
    ParamError carries. (Returned, not raised: a kept exception's traceback would keep the
    plugin alive past the Mavsdk instance, which MAVSDK answers by aborting the process.)"""
    try:
        request(*arguments)
    except ParamError as error:
        return ParamResult(error.result)
    return ParamResult.SUCCESS


def test_mavsdk_sets_and_reads_a_parameter_right_after_a_refused_set(
    processes: Processes, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Param.set_param_float of 1e9 (SMC_PIT_K's maximum is 500) fails VALUE_OUT_OF_RANGE at
    once, MAVSDK does not send it again, and the valid set and the read right after it
    succeed with the valid value, round after round."""
    _vehicle, sdk, system = mavsdk_vehicle(processes, tmp_path / "params.parm")
    param = Param(system)
    try:
        for round_ in range(REJECTION_ROUNDS):
            valid = 5.0 + 0.25 * round_  # exact in float32
            refused = param_result(param.set_param_float, "SMC_PIT_K", 1e9)
            assert refused == ParamResult.VALUE_OUT_OF_RANGE, (
                f"round {round_}: set SMC_PIT_K = 1e9 gave {refused.name}, expected "
                "VALUE_OUT_OF_RANGE"
            )
            accepted = param_result(param.set_param_float, "SMC_PIT_K", valid)
            assert accepted == ParamResult.SUCCESS, (
                f"round {round_}: the valid set of {valid} after a refused one gave {accepted.name}"
            )
            got = param.get_param_float("SMC_PIT_K")
            assert got == valid, f"round {round_}: SMC_PIT_K read {got} after setting {valid}"
        captured = capfd.readouterr()  # MAVSDK logs to the process's stderr
        logged = captured.out + captured.err
        assert "sending again" not in logged.lower(), f"MAVSDK sent a request again:\n{logged}"
    finally:
        del param, system  # before the Mavsdk instance, whatever happened (see param_result)
        del sdk


SHORT_HELIX_S = 20.0
"""The paper's helix shortened to 20 s of its 100 (suite time); tests/e2e/test_helix_mission.py
flies all of it."""
FAILED_MOTOR = 3
FAULT_AFTER_ITEM = 8
"""The motor is switched off once the mission has reached this item (well into the helix)."""


def mission_items(path: Path) -> list[MissionItem]:
    """The mission file as MAVSDK's raw items (MISSION_ITEM_INT: degrees·1e7), home first."""
    raw = []
    for seq, item in enumerate(read_mission(path).all_items()):
        p1, p2, p3, p4 = item.params
        raw.append(
            MissionItem(
                seq=seq,
                frame=item.frame,
                command=item.command,
                current=int(seq == 0),
                autocontinue=int(item.autocontinue),
                param1=p1,
                param2=p2,
                param3=p3,
                param4=p4,
                x=round(item.x * 1e7),
                y=round(item.y * 1e7),
                z=item.z,
                mission_type=0,
            )
        )
    return raw


def test_mavsdk_uploads_the_helix_starts_it_and_switches_a_motor_off(
    processes: Processes, tmp_path: Path
) -> None:
    """mission_raw uploads the ``gcs mission helix`` file, Action arms, mission_raw starts it
    (AUTO), and the Failure plugin switches motor 3 off in flight: the command succeeds, the
    vehicle says so in STATUSTEXT, and the vehicle, with three motors, comes down. Motor OK
    then heals it, also announced. (A quadrotor does not fly on three motors, so this flight
    ends on the ground, not at the mission's end.)"""
    path = tmp_path / "helix.waypoints"
    expect(gcs("mission", "helix", str(path), "--duration", f"{SHORT_HELIX_S:g}", "--land"), 0)
    items = mission_items(path)
    _vehicle, _sdk, system = mavsdk_vehicle(processes, tmp_path / "params.parm")
    telemetry, action = Telemetry(system), Action(system)
    mission, failure = MissionRaw(system), Failure(system)
    texts: list[str] = []
    telemetry.subscribe_status_text(lambda status, _: texts.append(status.text))
    progress: list[int] = []
    mission.subscribe_mission_progress(lambda p, _: progress.append(p.current))
    wait_until(telemetry.health_all_ok, "MAVSDK health_all_ok")
    mission.upload_mission(items)
    downloaded = mission.download_mission()
    assert [(i.command, i.frame, i.x, i.y) for i in downloaded[1:]] == [
        (i.command, i.frame, i.x, i.y) for i in items[1:]
    ], "the mission MAVSDK downloads is not the one it uploaded (command, frame, position)"
    action.arm()
    mission.start_mission()
    wait_until(lambda: bool(progress) and progress[-1] >= FAULT_AFTER_ITEM,
               f"mission item {FAULT_AFTER_ITEM} (progress {progress[-1:]})")  # fmt: skip
    flying = telemetry.position().relative_altitude_m
    assert flying > 1.0, f"{flying:.2f} m at item {FAULT_AFTER_ITEM}: not flying the helix"
    result = failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, FAILED_MOTOR)
    assert result == FailureResult.SUCCESS, f"motor {FAILED_MOTOR} OFF: {result!r}"
    wait_until(lambda: any(f"m{FAILED_MOTOR} speed 1@" in text for text in texts),
               f"a STATUSTEXT announcing motor {FAILED_MOTOR} off")  # fmt: skip
    wait_until(lambda: telemetry.position().relative_altitude_m < 0.3,
               f"the vehicle down from {flying:.2f} m on three motors")  # fmt: skip
    result = failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, FAILED_MOTOR)
    assert result == FailureResult.SUCCESS, f"motor {FAILED_MOTOR} OK: {result!r}"
    wait_until(lambda: any("Faults cleared" in text for text in texts),
               "a STATUSTEXT announcing every motor healthy again")  # fmt: skip


def test_mavsdk_action_reboot_reboots_in_place(processes: Processes, tmp_path: Path) -> None:
    """``Action.reboot()`` (it sets params 1-4: autopilot, onboard computer, camera, gimbal):
    accepted, the process stays, and a second client on the TCP link sees the new boot."""
    vehicle, _sdk, system = mavsdk_vehicle(processes, tmp_path / "params.parm")
    with connect_client(vehicle) as watcher:
        wait_vehicle_time(watcher, 1.0)
        before = watcher.telemetry.latest().time_boot_ms
        Action(system).reboot()
        watcher.telemetry.wait_for(
            lambda t: t.time_boot_ms < before, "telemetry of the new boot", 60.0
        )
        assert vehicle.process.poll() is None
        Action(system).arm()  # MAVSDK can arm the rebooted vehicle
        watcher.telemetry.wait_for(lambda t: t.armed, "armed after the reboot", 60.0)
