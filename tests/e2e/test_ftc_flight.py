"""Active fault tolerance over MAVLink, as a ground station drives it (issue 16): pymavlink sets
FTC_MODE = 1 (reallocate) by PARAM_SET (and sees FTC_MODE = 4 refused), schedules a 40 % speed
loss of motor 2 at 8 s after arming through the fault parameters, takes off in GUIDED and
hovers, in lockstep at five times real time with the plant in process. The vehicle must say
once, in a STATUSTEXT, which motor failed, how much and when; stream its estimate
(NAMED_VALUE_FLOAT ``FTC_E1``..``FTC_E4``, ``FTC_DET``, ``FTC_MOT``, and the "FTC"
DEBUG_FLOAT_ARRAY beside "SMC") within 0.03 of the injected fault's effectiveness, (1 − 0.4)² =
0.36; and log it as FTC records, every tick, in the flight log that ``gcs logs pull`` fetches,
read with pymavlink's DataFlash reader, where the detection follows the plant's onset (FLT)
within 0.5 s and the mode in force turns to reallocate.

Synchronisation is never a sleep: every wait reads the vehicle's messages until a condition
holds, inside a wall-clock bound that only a broken build reaches.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import DFReader
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mavlink_client import Gcs
from tests.support import Processes, expect, gcs, log_ends_disarmed, start_vehicle

BOUND_S = 120.0
"""Wall bound of every wait (the whole flight is ~25 vehicle s): only a broken build."""
GUIDED, LAND = 4, 9
FAULT_MOTOR = 2
FAULT_LOSS = 0.4
FAULT_AFTER_ARMING_S = 8.0
TRUE_ETA = (1 - FAULT_LOSS) ** 2
ETA_TOLERANCE = 0.03
DETECTION_LIMIT_S = 0.5
SETTLE_S = 2.0
"""Vehicle seconds after the detection before the estimate is compared with the truth."""
INT8 = mavlink.MAV_PARAM_TYPE_INT8
REALLOCATE = 1
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
TOLD = re.compile(r"FTC: motor (\d) fault, speed loss (\d+)% at ([\d.]+) s, reallocating")


@pytest.fixture(autouse=True)
def _mavlink2_clients(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MAVLINK20", "1")


def _named(gcs_: Gcs, since: int, name: str) -> list[tuple[int, float]]:
    """(time_boot_ms, value) of every NAMED_VALUE_FLOAT ``name`` read from ``since``."""
    return [
        (int(m.time_boot_ms), float(m.value))
        for m in gcs_.since(since, "NAMED_VALUE_FLOAT")
        if m.name == name
    ]


def _dataflash(path: Path) -> list[Any]:
    reader = DFReader.DFReader_binary(str(path))
    messages = []
    while (message := reader.recv_msg()) is not None:
        messages.append(message)
    return messages


def test_reallocate_detects_tells_streams_and_logs_a_motor_fault(
    processes: Processes, tmp_path: Path
) -> None:
    # Capped: the client reads 20 Hz streams over UDP, and uncapped (tens of times real
    # time) they outrun a Python reader on a busy machine, whose socket then drops datagrams,
    # the STATUSTEXT among them (seen in a suite at load 4).
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm", ["--lockstep", "--speedup", "5"])
    gcs_ = Gcs(vehicle, vehicle.udp_url, bound_s=BOUND_S)
    try:
        gcs_.set_param("FTC_MODE", REALLOCATE, INT8)
        refused_from = len(gcs_.texts)
        start = gcs_.mark()
        gcs_.send_set("FTC_MODE", 4, INT8)
        gcs_.wait("PARAM_ERROR for FTC_MODE = 4", "PARAM_ERROR", since=start)
        refusal = gcs_.text_containing("FTC_MODE = 4 rejected", refused_from)
        assert "above maximum 3" in refusal, refusal
        assert gcs_.read_param("FTC_MODE").param_value == REALLOCATE, "the old value kept"
        gcs_.set_param(f"FLT_SPD_M{FAULT_MOTOR}", FAULT_LOSS)
        gcs_.set_param(f"FLT_START_M{FAULT_MOTOR}", FAULT_AFTER_ARMING_S)
        gcs_.stream(mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, 20.0)
        gcs_.stream(mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, 5.0)
        gcs_.set_mode(GUIDED)
        texts_from = len(gcs_.texts)
        flying_from = gcs_.mark()
        gcs_.arm()
        gcs_.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3)

        told = gcs_.text_containing("FTC: motor", texts_from)
        match = TOLD.fullmatch(told)
        assert match is not None, f"STATUSTEXT {told!r} does not name motor, loss, time, mode"
        motor, told_percent, told_s = int(match[1]), int(match[2]), float(match[3])
        assert motor == FAULT_MOTOR
        assert 10 < told_percent <= 100 * FAULT_LOSS + 3, f"told a {told_percent} % loss"
        detected_ms = round(told_s * 1000)
        settled_ms = detected_ms + SETTLE_S * 1000
        deadline = time.monotonic() + BOUND_S
        while gcs_.vehicle_ms < settled_ms + 1000:
            assert time.monotonic() < deadline, f"vehicle time stuck at {gcs_.vehicle_ms} ms"
            gcs_.receive()
        # Before the onset, which the detection follows by up to DETECTION_LIMIT_S (checked in
        # the log below): from the onset on, the estimate is on its way to the fault's.
        healthy_until_ms = detected_ms - DETECTION_LIMIT_S * 1000
        for name in ("FTC_E1", "FTC_E2", "FTC_E3", "FTC_E4", "FTC_DET", "FTC_MOT"):
            before = [v for t, v in _named(gcs_, flying_from, name) if t < healthy_until_ms]
            after = [v for t, v in _named(gcs_, flying_from, name) if t >= settled_ms]
            assert before and after, f"{name}: {len(before)} values before, {len(after)} after"
            truth = {"FTC_E2": TRUE_ETA, "FTC_DET": 1.0, "FTC_MOT": float(FAULT_MOTOR)}
            expected = truth.get(name, 1.0)
            worst = max(abs(v - expected) for v in after)
            assert worst <= ETA_TOLERANCE, (
                f"{name} {after[-1]:.4f} (worst {worst:.4f} off) after the fault, expected "
                f"{expected:.4f} ± {ETA_TOLERANCE}"
            )
            healthy = {"FTC_DET": 0.0, "FTC_MOT": 0.0}.get(name, 1.0)
            assert max(abs(v - healthy) for v in before) <= ETA_TOLERANCE, (
                f"{name} before the fault: {min(before):.4f}..{max(before):.4f}, healthy {healthy}"
            )
        arrays = {(m.name, m.array_id) for m in gcs_.since(flying_from, "DEBUG_FLOAT_ARRAY")}
        assert {("SMC", 1), ("FTC", 3)} <= arrays, f"arrays streamed: {arrays}"
        assert [t for t in gcs_.texts[texts_from:] if t.startswith("FTC:")] == [told], "once"

        gcs_.set_mode(LAND)
        gcs_.wait("a disarmed heartbeat after touchdown", "HEARTBEAT",
                  lambda m: m.get_srcComponent() == 1 and not m.base_mode & ARMED)  # fmt: skip
        flight_log = tmp_path / "vehicle-logs" / "00000002.BIN"
        deadline = time.monotonic() + BOUND_S
        while not log_ends_disarmed(flight_log):
            assert time.monotonic() < deadline, f"{flight_log} not closed within {BOUND_S} s"
            gcs_.receive()
    finally:
        gcs_.close()

    pulled = tmp_path / "pulled"
    expect(gcs("--connect", vehicle.tcp_url, "logs", "pull", "--latest", "--out", str(pulled)), 0)
    [log] = pulled.iterdir()
    messages = _dataflash(log)
    [onset] = [m for m in messages if m.get_type() == "FLT" and m.State == 1]
    assert (onset.Motor, onset.Kind) == (FAULT_MOTOR, "speed")
    ftc = [m for m in messages if m.get_type() == "FTC"]
    assert len(ftc) == len([m for m in messages if m.get_type() == "TICK"]), "one a tick"
    detected = [m for m in ftc if m.Det == 1.0]
    assert detected and all(m.Det == 0.0 for m in ftc if m.TimeUS < onset.TimeUS)
    first = detected[0]
    # The STATUSTEXT has the time to 10 ms: within half of it, counted in whole µs (as
    # floats, a detection at 10.205 s told as 10.21 s was 0.005000000000000782 s apart).
    assert abs(first.TimeUS - round(told_s * 1e6)) <= 5000, (
        f"the log detects at {first.TimeUS} µs, the STATUSTEXT says {told_s} s"
    )
    delay_s = (first.TimeUS - onset.TimeUS) / 1e6
    assert 0.0 < delay_s <= DETECTION_LIMIT_S, (
        f"detected {delay_s:.4f} s after the plant's onset, limit {DETECTION_LIMIT_S} s"
    )
    assert (first.Mot, first.Mode) == (FAULT_MOTOR, REALLOCATE)
    hovering = [m for m in detected if detected_ms * 1000 + SETTLE_S * 1e6 <= m.TimeUS]
    hovering = hovering[: 400 * 1]  # the second of hover the telemetry was compared over
    worst = max(abs(m.E2 - TRUE_ETA) for m in hovering)
    assert worst <= ETA_TOLERANCE, f"logged η2 off the truth {TRUE_ETA} by up to {worst:.4f}"
    assert all(m.Mode == REALLOCATE for m in detected), "reallocating from the detection on"
    assert [str(m.Message) for m in messages if m.get_type() == "MSG"].count(told) == 1
