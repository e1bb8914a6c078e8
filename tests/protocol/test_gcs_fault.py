"""Motor faults through ``gcs_tools`` against a real vehicle (firmware-sim and its plant in
lockstep, ``tests.support.start_vehicle``): the client's ``vehicle.faults`` (``inject``,
``clear``, ``switch_off``, ``switch_on``, ``state``), the ``gcs fault`` CLI as a subprocess,
and MAVSDK-style MAV_CMD_INJECT_FAILURE from a pymavlink ground station.

Covered: a 30 % speed loss of motor 2 while hovering at 5 m, reported by the vehicle's "FAULTS"
array within a few vehicle seconds while the cascaded SMC holds the hover point to 1 m, then
cleared; a loss out of [0, 1] and a motor 5 as usage errors; FAULT_ENABLE 0 refusing an
injection by name; MAV_CMD_INJECT_FAILURE on a vehicle armed on the ground, accepted (motor 3
off, reported off by command, no FLT_* parameter changed), undone by FAILURE_TYPE_OK and by
``faults.clear``, instance 0 for every motor, forgotten and DENIED with FAULT_ENABLE 0; and
the two sources across a restart of the firmware on the same parameter file: motors switched
off by command (pymavlink MAV_CMD_INJECT_FAILURE, ``gcs fault off``) are healthy again, a
fault set by PARAM_SET is still there.

Synchronisation is never a sleep: every wait is a bounded wait on a condition.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.parameters.definitions import PARAMETERS
from gcs_tools.client import ActiveFaults, FaultInjectionDisabledError, Telemetry, Vehicle
from gcs_tools.client.faults import FAULT_PARAMETERS, check_magnitude
from gcs_tools.errors import CommandRefusedError, GcsUsageError
from tests.mavlink_client import Gcs, float32
from tests.support import (
    Processes,
    VehicleProcess,
    connect_client,
    expect,
    gcs,
    start_vehicle,
    stop_gracefully,
)

pytestmark = pytest.mark.protocol

BOUND_S = 20.0
HOVER_M = 5.0
SPEED_LOSS = 0.3
REPORT_LIMIT_S = 3.0
"""Vehicle seconds from the injection to the first "FAULTS" array that shows it (1 Hz)."""
WATCH_S = 10.0
"""Vehicle seconds the hover is watched after the fault."""
HOLD_LIMIT_M = 1.0
FLOAT32_TOLERANCE = 1e-6
CASCADED = 1.0
"""SMC_TYPE of the cascaded SMC (the default)."""

MAV_CMD_INJECT_FAILURE = 420
FAILURE_UNIT_SYSTEM_MOTOR = 101
FAILURE_TYPE_OFF = 1
DEFAULTS = {spec.name: float32(float(spec.default)) for spec in PARAMETERS}


def _position(t: Telemetry) -> tuple[float, float, float]:
    return t.north_m, t.east_m, t.down_m


def test_speed_loss_in_hover_is_reported_held_by_the_cascaded_smc_and_cleared(
    client: Vehicle,
) -> None:
    assert client.params.get("SMC_TYPE") == CASCADED, "the default controller is the cascaded SMC"
    client.action.set_mode("GUIDED")
    client.action.arm()
    client.action.takeoff(HOVER_M)
    client.telemetry.wait_altitude(HOVER_M, 0.1, BOUND_S)
    settled = client.telemetry.wait_for(
        lambda t: math.hypot(t.vn_m_s, t.ve_m_s, t.vd_m_s) < 0.05,
        "a settled hover (speed below 0.05 m/s)",
        BOUND_S,
    )
    hover = _position(settled)
    injected_ms = client.telemetry.latest().time_boot_ms

    applied = client.faults.inject(2, "speed", SPEED_LOSS)
    assert applied["FLT_SPD_M2"] == pytest.approx(SPEED_LOSS, abs=FLOAT32_TOLERANCE), applied
    assert applied["FLT_START_M2"] == -1.0, f"FLT_START_M2 of an injection now: {applied}"

    def shows_loss(f: ActiveFaults) -> bool:
        return abs(f.speed_loss[1] - SPEED_LOSS) <= FLOAT32_TOLERANCE

    reported = client.faults.wait_active(shows_loss, "speed loss 0.3 on motor 2", BOUND_S)
    delay_s = reported.time_us / 1e6 - injected_ms / 1e3
    assert delay_s <= REPORT_LIMIT_S, (
        f"FAULTS showed the loss {delay_s:.2f} vehicle s after the injection "
        f"(limit {REPORT_LIMIT_S:g} s)"
    )
    others = [v for i, v in enumerate(reported.values()) if i != 1]
    assert all(abs(v) <= FLOAT32_TOLERANCE for v in others), f"other faults: {reported.summary()}"
    state = client.faults.state()
    assert state["FLT_SPD_M2"] == pytest.approx(SPEED_LOSS, abs=FLOAT32_TOLERANCE), state
    assert state["ACTIVE_SPD_M2"] == pytest.approx(SPEED_LOSS, abs=FLOAT32_TOLERANCE), state

    worst = [0.0]
    until_ms = injected_ms + round(WATCH_S * 1e3)

    def watched(t: Telemetry) -> bool:
        worst[0] = max(worst[0], math.dist(_position(t), hover))
        return t.time_boot_ms >= until_ms

    last = client.telemetry.wait_for(
        watched, f"{WATCH_S:g} vehicle s after the fault", BOUND_S + WATCH_S
    )
    assert last.armed and last.mode == "GUIDED", f"after the fault: {last.summary()}"
    assert worst[0] <= HOLD_LIMIT_M, (
        f"drifted {worst[0]:.3f} m from the hover point with motor 2 at 70 % speed "
        f"(limit {HOLD_LIMIT_M:g} m)"
    )

    cleared = client.faults.clear()
    assert all(cleared[f"FLT_SPD_M{m}"] == 0.0 for m in range(1, 5)), cleared
    assert cleared["SIM_ENGINE_MUL"] == 1.0, cleared
    healthy = client.faults.wait_active(lambda f: f.healthy(), "every motor healthy", BOUND_S)
    assert healthy.values() == (0.0,) * 9, f"FAULTS after faults.clear: {healthy.summary()}"


def test_cli_usage_errors_name_the_bad_value() -> None:
    # Rejected by the argument parser, before any connection (none would answer here).
    loss = gcs("fault", "inject", "--motor", "2", "--type", "speed", "--loss", "1.5")
    expect(loss, 2)
    assert "1.5" in loss.stderr and "[0, 1]" in loss.stderr, f"names the loss: {loss.stderr}"
    motor = gcs("fault", "inject", "--motor", "5", "--type", "thrust", "--loss", "0.2")
    expect(motor, 2)
    assert "motor 5" in motor.stderr, f"names the motor: {motor.stderr}"
    supply = gcs("fault", "inject", "--motor", "1", "--type", "supply", "--loss", "0.2")
    expect(supply, 2)
    assert "motor 1" in supply.stderr and "all" in supply.stderr, supply.stderr
    with pytest.raises(GcsUsageError, match=r"1\.5 is not a number in \[0, 1\]"):
        check_magnitude(1.5)  # what faults.inject checks before it sends anything


def test_cli_inject_show_clear_and_fault_enable_0_refuses(
    vehicle: VehicleProcess, client: Vehicle
) -> None:
    url = ["--connect", vehicle.tcp_url]
    scheduled = gcs(*url, "fault", "inject", "--motor", "0", "--type", "thrust", "--loss", "0.2",
                    "--at", "30")  # fmt: skip
    expect(scheduled, 0)
    assert all(f"FLT_START_M{m} = 30" in scheduled.stdout for m in range(1, 5)), (
        f"each motor's own start: {scheduled.stdout}"
    )
    shown = gcs(*url, "fault", "show")
    expect(shown, 0)
    rows = dict(line.split(maxsplit=1) for line in shown.stdout.splitlines())
    for motor in range(1, 5):
        assert float(rows[f"FLT_THR_M{motor}"]) == pytest.approx(0.2, abs=FLOAT32_TOLERANCE), (
            f"FLT_THR_M{motor} shown as {rows.get(f'FLT_THR_M{motor}')}:\n{shown.stdout}"
        )
    assert rows["FLT_START_M3"] == "30", shown.stdout
    assert "thrust loss m1-m4 0 0 0 0" in rows["active:"], (
        f"disarmed, a fault 30 s after arming is not active yet:\n{shown.stdout}"
    )
    as_json = gcs(*url, "fault", "show", "--json")
    expect(as_json, 0)
    state = json.loads(as_json.stdout)
    assert list(state["parameters"]) == list(FAULT_PARAMETERS), state
    assert all(state["parameters"][f"FLT_THR_M{m}"] == 0.2 for m in range(1, 5)), state
    assert state["parameters"]["FLT_START_M3"] == 30 and state["parameters"]["FLT_SPD_M1"] == 0
    active = state["active"]
    assert active["thrust_loss"] == [0, 0, 0, 0] and active["off_by_command"] == [], active
    assert active["supply_drop"] == 0 and active["time_s"] > 0, active
    expect(gcs(*url, "fault", "clear"), 0)
    assert all(client.params.get(f"FLT_THR_M{m}") == 0.0 for m in range(1, 5)), "after fault clear"

    client.params.set("FAULT_ENABLE", 0)
    refused = gcs(*url, "fault", "inject", "--motor", "1", "--type", "speed", "--loss", "0.5")
    expect(refused, 1)
    assert "FAULT_ENABLE" in refused.stderr, f"refusal does not name FAULT_ENABLE: {refused.stderr}"
    assert client.params.get("FLT_SPD_M1") == 0.0, "a refused injection set FLT_SPD_M1"
    with pytest.raises(FaultInjectionDisabledError, match="FAULT_ENABLE 0") as caught:
        client.faults.inject(1, "speed", 0.5)
    assert isinstance(caught.value, CommandRefusedError)


def test_mav_cmd_inject_failure_switches_motors_off_until_ok_clear_or_fault_enable_0(
    client: Vehicle,
) -> None:
    client.action.set_mode("GUIDED")
    client.action.arm()  # on the ground, armed: the motors idle
    off_motor_3 = (float(FAILURE_UNIT_SYSTEM_MOTOR), float(FAILURE_TYPE_OFF), 3.0, 0, 0, 0, 0)
    client.link.command(
        MAV_CMD_INJECT_FAILURE, off_motor_3, "motor 3 off"
    )  # raises unless ACCEPTED
    off = client.faults.wait_active(
        lambda f: f.speed_loss[2] == 1.0, "motor 3 off (speed loss 1)", BOUND_S
    )
    assert off.speed_loss == (0.0, 0.0, 1.0, 0.0), f"FAULTS: {off.summary()}"
    assert off.off_by_command == (3,), f"FAULTS: {off.summary()}"
    state = client.faults.state()
    changed = {name: state[name] for name in FAULT_PARAMETERS if state[name] != DEFAULTS[name]}
    assert not changed, f"MAV_CMD_INJECT_FAILURE set parameters (run-time state only): {changed}"

    def healthy(f: ActiveFaults) -> bool:
        return f.healthy() and f.off_by_command == ()

    client.faults.switch_on(3)  # MAV_CMD_INJECT_FAILURE OK
    client.faults.wait_active(healthy, "motor 3 back on after FAILURE_TYPE_OK", BOUND_S)
    client.faults.switch_off(3)
    client.faults.wait_active(lambda f: f.off_by_command == (3,), "motor 3 off again", BOUND_S)
    client.faults.clear()  # both sources
    client.faults.wait_active(healthy, "every motor healthy after faults.clear", BOUND_S)
    client.faults.switch_off(0)
    every = client.faults.wait_active(
        lambda f: f.off_by_command == (1, 2, 3, 4), "every motor off (instance 0)", BOUND_S
    )
    assert every.speed_loss == (1.0,) * 4, f"FAULTS: {every.summary()}"

    mark = client.telemetry.statustexts()[-1].number
    client.params.set("FAULT_ENABLE", 0)
    # FAULT_ENABLE 0 heals the motors, and the vehicle says so in a warning STATUSTEXT; wait for
    # it, or the client would take it for the reason of the refusal below (it attributes the
    # first warning after a command was sent).
    client.telemetry.wait_for(
        lambda _: any("Faults cleared" in t.text for t in client.telemetry.statustexts(mark)),
        "the STATUSTEXT of FAULT_ENABLE 0 healing the motors",
        BOUND_S,
    )
    with pytest.raises(CommandRefusedError) as caught:
        client.link.command(MAV_CMD_INJECT_FAILURE, off_motor_3, "motor 3 off, injection disabled")
    assert caught.value.result == "MAV_RESULT_DENIED", f"with FAULT_ENABLE 0: {caught.value}"
    assert "FAULT_ENABLE" in caught.value.reason, f"reason: {caught.value.reason!r}"
    client.params.set("FAULT_ENABLE", 1)
    enabled = client.faults.active()  # the newest array before the echoed change took effect
    assert enabled is not None
    forgotten = client.faults.wait_active(
        lambda f: f.number > enabled.number + 1, "two FAULTS arrays after FAULT_ENABLE 1", BOUND_S
    )
    assert forgotten.healthy() and forgotten.off_by_command == (), (
        f"FAULT_ENABLE 0 forgets the motors off by command, also once it is 1 again: "
        f"{forgotten.summary()}"
    )


def _faults_array(message: Any) -> bool:
    return message.get_type() == "DEBUG_FLOAT_ARRAY" and str(message.name) == "FAULTS"


def _speed_losses(message: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in message.data[0:4])


def _off_by_command(message: Any) -> tuple[int, ...]:
    return tuple(m for m in range(1, 5) if message.data[8 + m] == 1.0)


PARAMETER_LOSS = 0.3
"""Motor 2's speed loss set by PARAM_SET (the source that persists)."""


def test_failures_injected_by_command_are_gone_after_a_restart_and_parameter_faults_are_not(
    processes: Processes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MAVLINK20", "1")  # the pymavlink ground station speaks MAVLink 2
    params_file = tmp_path / "vehicle.parm"
    first = start_vehicle(processes, params_file)
    station = Gcs(first, first.tcp_url, bound_s=BOUND_S)
    try:
        station.expect(mavlink.MAV_RESULT_ACCEPTED, MAV_CMD_INJECT_FAILURE,
                       FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_OFF, 3)  # fmt: skip
        off = gcs("--connect", first.tcp_url, "fault", "off", "--motor", "1")
        expect(off, 0)
        assert "motor 1 off" in off.stdout and "restart clears it" in off.stdout, off.stdout
        station.set_param("FLT_START_M2", -1.0)  # now: the start first, then the loss
        station.set_param("FLT_SPD_M2", PARAMETER_LOSS)
        before = station.wait(
            "FAULTS with motors 1 and 3 off by command and motor 2 at 0.3 by parameter",
            "DEBUG_FLOAT_ARRAY",
            lambda m: _faults_array(m) and _speed_losses(m) == (1.0, float32(0.3), 1.0, 0.0),
        )
        assert _off_by_command(before) == (1, 3), f"off by command: {list(before.data[:13])}"
        shown = gcs("--connect", first.tcp_url, "fault", "show")
        expect(shown, 0)
        rows = dict(line.split(maxsplit=1) for line in shown.stdout.splitlines())
        assert rows["FLT_SPD_M1"] == "0" and rows["FLT_SPD_M3"] == "0", shown.stdout
        assert float(rows["FLT_SPD_M2"]) == pytest.approx(PARAMETER_LOSS), shown.stdout
        assert "off by command: 1, 3 (" in shown.stdout, shown.stdout
        assert "speed loss m1-m4 1 0.3 1 0;" in rows["active:"], shown.stdout
    finally:
        station.close()
    stop_gracefully(first)

    persisted = params_file.read_text()
    assert "FLT_SPD_M2" in persisted, f"the PARAM_SET fault is not in the file:\n{persisted}"
    for motor in (1, 3):
        assert f"FLT_SPD_M{motor}" not in persisted and f"FLT_START_M{motor}" not in persisted, (
            f"a failure injected by command reached the parameter file:\n{persisted}"
        )

    second = start_vehicle(processes, params_file)
    with connect_client(second) as client:
        after = client.faults.wait_active(
            lambda f: f.speed_loss[1] > 0.0, "motor 2's parameter fault after restart", BOUND_S
        )
        assert after.speed_loss == (0.0, float32(PARAMETER_LOSS), 0.0, 0.0), after.summary()
        assert after.off_by_command == (), f"after the restart: {after.summary()}"
        assert client.params.get("FLT_SPD_M2") == float32(PARAMETER_LOSS)
        assert client.params.get("FLT_SPD_M1") == 0.0 and client.params.get("FLT_SPD_M3") == 0.0
