"""Motor faults through ``gcs_tools`` against a real vehicle (firmware-sim and its plant,
lockstep at 5x real time, ``tests.support.start_vehicle``): the client's ``inject_fault``,
``clear_faults`` and ``faults``, the ``gcs fault`` CLI as a subprocess, and MAVSDK-style
MAV_CMD_INJECT_FAILURE.

Covered: a 30 % speed loss of motor 2 while hovering at 5 m, reported by the vehicle's "FAULTS"
array within a few vehicle seconds while the cascaded SMC holds the hover point to 1 m, then
cleared; a loss out of [0, 1] and a motor 5 as usage errors; FAULT_ENABLE 0 refusing an
injection by name; MAV_CMD_INJECT_FAILURE on a vehicle armed on the ground, accepted (motor 3
off, FLT_SPD_M3 1) and DENIED with FAULT_ENABLE 0.

Synchronisation is never a sleep: every wait is a bounded wait on a condition.
"""

from __future__ import annotations

import math

import pytest

from gcs_tools.client import ActiveFaults, Telemetry, Vehicle, check_loss
from gcs_tools.errors import (
    CommandRefusedError,
    FaultInjectionDisabledError,
    GcsUsageError,
)
from tests.support import VehicleProcess, expect, gcs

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


def _position(t: Telemetry) -> tuple[float, float, float]:
    return t.north_m, t.east_m, t.down_m


def test_speed_loss_in_hover_is_reported_held_by_the_cascaded_smc_and_cleared(
    client: Vehicle,
) -> None:
    assert client.param("SMC_TYPE") == CASCADED, "the default controller is the cascaded SMC"
    client.set_mode("GUIDED")
    client.arm()
    client.takeoff(HOVER_M)
    client.wait_altitude(HOVER_M, 0.1, BOUND_S)
    settled = client.wait_for(
        lambda t: math.hypot(t.vn_m_s, t.ve_m_s, t.vd_m_s) < 0.05,
        BOUND_S,
        "a settled hover (speed below 0.05 m/s)",
    )
    hover = _position(settled)
    injected_ms = client.telemetry().time_boot_ms

    applied = client.inject_fault(2, "speed", SPEED_LOSS)
    assert applied["FLT_SPD_M2"] == pytest.approx(SPEED_LOSS, abs=FLOAT32_TOLERANCE), applied
    assert applied["FLT_START_M2"] == -1.0, f"FLT_START_M2 of an injection now: {applied}"

    def shows_loss(f: ActiveFaults) -> bool:
        return abs(f.speed_loss[1] - SPEED_LOSS) <= FLOAT32_TOLERANCE

    reported = client.wait_active_faults(shows_loss, BOUND_S, "speed loss 0.3 on motor 2")
    delay_s = reported.time_us / 1e6 - injected_ms / 1e3
    assert delay_s <= REPORT_LIMIT_S, (
        f"FAULTS showed the loss {delay_s:.2f} vehicle s after the injection "
        f"(limit {REPORT_LIMIT_S:g} s)"
    )
    others = [v for i, v in enumerate(reported.values()) if i != 1]
    assert all(abs(v) <= FLOAT32_TOLERANCE for v in others), f"other faults: {reported.summary()}"
    state = client.faults()
    assert state["FLT_SPD_M2"] == pytest.approx(SPEED_LOSS, abs=FLOAT32_TOLERANCE), state
    assert state["ACTIVE_SPD_M2"] == pytest.approx(SPEED_LOSS, abs=FLOAT32_TOLERANCE), state

    worst = [0.0]
    until_ms = injected_ms + round(WATCH_S * 1e3)

    def watched(t: Telemetry) -> bool:
        worst[0] = max(worst[0], math.dist(_position(t), hover))
        return t.time_boot_ms >= until_ms

    last = client.wait_for(watched, BOUND_S + WATCH_S, f"{WATCH_S:g} vehicle s after the fault")
    assert last.armed and last.mode == "GUIDED", f"after the fault: {last.summary()}"
    assert worst[0] <= HOLD_LIMIT_M, (
        f"drifted {worst[0]:.3f} m from the hover point with motor 2 at 70 % speed "
        f"(limit {HOLD_LIMIT_M:g} m)"
    )

    cleared = client.clear_faults()
    assert all(cleared[f"FLT_SPD_M{m}"] == 0.0 for m in range(1, 5)), cleared
    assert cleared["SIM_ENGINE_MUL"] == 1.0, cleared
    healthy = client.wait_active_faults(lambda f: f.healthy(), BOUND_S, "every motor healthy")
    assert healthy.values() == (0.0,) * 9, f"FAULTS after clear_faults: {healthy.summary()}"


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
        check_loss(1.5)  # what inject_fault checks before it sends anything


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
    expect(gcs(*url, "fault", "clear"), 0)
    assert all(client.param(f"FLT_THR_M{m}") == 0.0 for m in range(1, 5)), "after fault clear"

    client.set_param("FAULT_ENABLE", 0)
    refused = gcs(*url, "fault", "inject", "--motor", "1", "--type", "speed", "--loss", "0.5")
    expect(refused, 1)
    assert "FAULT_ENABLE" in refused.stderr, f"refusal does not name FAULT_ENABLE: {refused.stderr}"
    assert client.param("FLT_SPD_M1") == 0.0, "a refused injection set FLT_SPD_M1"
    with pytest.raises(FaultInjectionDisabledError, match="FAULT_ENABLE 0") as caught:
        client.inject_fault(1, "speed", 0.5)
    assert isinstance(caught.value, CommandRefusedError)


def test_mav_cmd_inject_failure_turns_motor_3_off_and_is_denied_when_disabled(
    client: Vehicle,
) -> None:
    client.set_mode("GUIDED")
    client.arm()  # on the ground, armed: the motors idle
    off_motor_3 = (float(FAILURE_UNIT_SYSTEM_MOTOR), float(FAILURE_TYPE_OFF), 3.0, 0, 0, 0, 0)
    client.command(MAV_CMD_INJECT_FAILURE, off_motor_3, "motor 3 off")  # raises unless ACCEPTED
    assert client.param("FLT_SPD_M3") == 1.0, "FLT_SPD_M3 after MAV_CMD_INJECT_FAILURE motor 3 OFF"
    off = client.wait_active_faults(
        lambda f: f.speed_loss[2] == 1.0, BOUND_S, "motor 3 off (speed loss 1)"
    )
    assert off.speed_loss == (0.0, 0.0, 1.0, 0.0), f"FAULTS: {off.summary()}"

    mark = client.statustexts()[-1].number
    client.set_param("FAULT_ENABLE", 0)
    # FAULT_ENABLE 0 heals motor 3, and the vehicle says so in a warning STATUSTEXT; wait for
    # it, or the client would take it for the reason of the refusal below (it attributes the
    # first warning after a command was sent).
    client.wait_for(
        lambda _: any("Faults cleared" in t.text for t in client.statustexts(mark)),
        BOUND_S,
        "the STATUSTEXT of FAULT_ENABLE 0 healing the motors",
    )
    with pytest.raises(CommandRefusedError) as caught:
        client.command(MAV_CMD_INJECT_FAILURE, off_motor_3, "motor 3 off, injection disabled")
    assert caught.value.result == "MAV_RESULT_DENIED", f"with FAULT_ENABLE 0: {caught.value}"
    assert "FAULT_ENABLE" in caught.value.reason, f"reason: {caught.value.reason!r}"
