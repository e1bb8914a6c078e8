"""The onboard log of a running vehicle (firmware and plant as processes, lockstep): a boot log
and a log per flight in ``--log-dir``, fetched byte-exact over MAVLink by pymavlink while
armed and by MAVProxy's ``log list`` / ``log download``, read by pymavlink's DataFlash reader;
and a firmware killed with SIGKILL mid-flight leaves a log readable up to the last second.

Synchronisation is never a sleep: every wait reads messages (or polls a file or MAVProxy's
output between reads) until a condition holds, inside a wall-clock bound that only a broken
build reaches. The kill test runs at real time (``--speedup 1``), because the guarantee it
checks (at most the last second lost) is about wall time.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink import DFReader
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.logs import DATA_LENGTH, TO_THE_END
from firmware_sim.wire.dataflash import read_log
from tests.mavlink_client import VEHICLE_COMPONENT, VEHICLE_SYSTEM, Gcs
from tests.mavproxy_client import MAVPROXY, MavProxy
from tests.support import (
    Processes,
    VehicleProcess,
    log_ends_disarmed,
    start_vehicle,
)

BOUND_S = 60.0
GUIDED = 4
KILL_LOSS_US = 1_000_000
"""A kill loses at most the last second of the log."""


@pytest.fixture(autouse=True)
def _mavlink2_clients(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MAVLINK20", "1")


def _log_dir(tmp_path: Path) -> Path:
    return tmp_path / "vehicle-logs"  # testing.launch_vehicle: <params stem>-logs


def _wait_for(gcs: Gcs, what: str, condition: Callable[[], bool]) -> None:
    """Read the vehicle (so no buffer fills) until ``condition()`` holds."""
    deadline = time.monotonic() + BOUND_S
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {BOUND_S} s"
        gcs.receive(0.05)


def _entries(gcs: Gcs) -> list[Any]:
    start = gcs.mark()
    gcs.conn.mav.log_request_list_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, 0, 0xFFFF)
    first = gcs.wait("LOG_ENTRY", "LOG_ENTRY", since=start)
    _wait_for(gcs, "every LOG_ENTRY", lambda: len(gcs.since(start, "LOG_ENTRY")) >= first.num_logs)
    return gcs.since(start, "LOG_ENTRY")


def _download(gcs: Gcs, log_id: int) -> bytes:
    """Log ``log_id`` from offset 0 to its end, as a ground station does it: packets lost on
    a busy machine (UDP, a full socket buffer) are asked for again once the stream pauses."""
    chunks: dict[int, bytes] = {}
    end: int | None = None
    requests = [(0, TO_THE_END)]
    deadline = time.monotonic() + BOUND_S
    while True:
        for offset, count in requests:
            gcs.conn.mav.log_request_data_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, log_id,
                                               offset, count)  # fmt: skip
        quiet_since = time.monotonic()
        while time.monotonic() - quiet_since < 0.5:  # the stream paused: all sent has arrived
            assert time.monotonic() < deadline, f"log {log_id}: {len(chunks)} packets, end {end}"
            message = gcs.receive(0.05)
            if message is not None and message.get_type() == "LOG_DATA" and message.id == log_id:
                quiet_since = time.monotonic()
                chunks[message.ofs] = bytes(message.data[: message.count])
                if message.count < DATA_LENGTH:
                    end = message.ofs + message.count
        if end is None:
            top = max(chunks, default=-DATA_LENGTH) + DATA_LENGTH
            requests = [(top, TO_THE_END)]
        else:
            requests = [(o, DATA_LENGTH) for o in range(0, end, DATA_LENGTH) if o not in chunks]
        missing = [o for o in range(0, end or 1, DATA_LENGTH) if o not in chunks]
        if end is not None and not missing:
            return b"".join(chunks[o] for o in range(0, end, DATA_LENGTH))
        requests = requests[:200]


def _arm_and_disarm_on_the_ground(gcs: Gcs) -> None:
    gcs.arm()
    gcs.wait("an armed heartbeat", "HEARTBEAT",
             lambda m: bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))  # fmt: skip
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)


def test_mavproxy_lists_and_downloads_logs_byte_identical(
    processes: Processes, tmp_path: Path
) -> None:
    assert MAVPROXY.exists(), f"no {MAVPROXY}: MAVProxy is a dev dependency"
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm")
    gcs = Gcs(vehicle, vehicle.udp_url)
    try:
        _arm_and_disarm_on_the_ground(gcs)
        flight = _log_dir(tmp_path) / "00000002.BIN"
        _wait_for(gcs, "the flight log closed", lambda: log_ends_disarmed(flight))
        mavproxy = MavProxy(processes, vehicle.tcp_url, tmp_path / "mavproxy", "log")

        def printed(pattern: str) -> Any:
            found: list[Any] = []

            def seen() -> bool:
                assert mavproxy.process.poll() is None, f"MAVProxy exited:\n{mavproxy.output}"
                match = mavproxy.printed(pattern)
                if match is not None:
                    found.append(match)
                return bool(found)

            _wait_for(gcs, f"MAVProxy printing {pattern!r}:\n{mavproxy.output[-2000:]}", seen)
            return found[0]

        printed(r"online system 1")
        mavproxy.send("log list")
        sizes = {}
        for log_id in (1, 2):
            match = printed(rf"Log {log_id}\s+numLogs 2 lastLog 2 size (\d+)")
            sizes[log_id] = int(match.group(1))
        assert sizes[2] == flight.stat().st_size
        for log_id in (2, 1):
            target = tmp_path / f"mavproxy-{log_id}.bin"
            mavproxy.send(f"log download {log_id} {target}")
            printed(rf"Finished downloading {target}")
            on_disk = (_log_dir(tmp_path) / f"{log_id:08d}.BIN").read_bytes()
            assert target.read_bytes() == on_disk, (
                f"log {log_id}: MAVProxy got {target.stat().st_size} bytes, the file has "
                f"{len(on_disk)}, first difference at "
                f"{next((i for i, (a, b) in enumerate(zip(target.read_bytes(), on_disk, strict=False)) if a != b), None)}"  # noqa: E501
            )
        mavproxy.stop()
    finally:
        gcs.close()


def test_mavproxy_hears_no_logs_from_a_vehicle_that_keeps_none(
    processes: Processes, tmp_path: Path
) -> None:
    # --log-dir none: the spec's answer for no logs (LOG_ENTRY id 0, num_logs 0), which
    # MAVProxy prints as "No logs", instead of no answer at all.
    vehicle = start_vehicle(
        processes, tmp_path / "vehicle.parm", ["--lockstep", "--log-dir", "none"]
    )
    mavproxy = MavProxy(processes, vehicle.tcp_url, tmp_path / "mavproxy", "log")
    mavproxy.wait_printed(r"online system 1", "the vehicle heard")
    mavproxy.send("log list")
    mavproxy.wait_printed(r"No logs", "the answer to log list")
    assert not _log_dir(tmp_path).exists()
    mavproxy.stop()


def test_download_while_armed_and_a_kill_loses_at_most_the_last_second(
    processes: Processes, tmp_path: Path
) -> None:
    vehicle: VehicleProcess = start_vehicle(
        processes, tmp_path / "vehicle.parm", ["--lockstep", "--speedup", "1"]
    )
    gcs = Gcs(vehicle, vehicle.udp_url)
    try:
        gcs.set_mode(GUIDED)
        gcs.arm()
        gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2)
        gcs.wait("1.5 m up", "GLOBAL_POSITION_INT", lambda m: m.relative_alt > 1500)
        entries = _entries(gcs)
        assert [e.id for e in entries] == [1, 2], "a boot log and the flight log"
        boot = (_log_dir(tmp_path) / "00000001.BIN").read_bytes()
        assert _download(gcs, 1) == boot, "the boot log, downloaded while armed"
        live = _download(gcs, 2)
        on_disk = (_log_dir(tmp_path) / "00000002.BIN").read_bytes()
        assert len(live) >= entries[1].size and on_disk.startswith(live), (
            "the log being written, up to where the download caught up with the writer"
        )
        gcs.set_param("LAND_SPEED", 0.75)
        downloaded_ms = gcs.vehicle_ms
        gcs.wait("5 more s of flight", "GLOBAL_POSITION_INT",
                 lambda m: m.time_boot_ms > downloaded_ms + 5000)  # fmt: skip
        seen_us = gcs.vehicle_ms * 1000
        os.kill(vehicle.process.pid, signal.SIGKILL)
        vehicle.process.wait()
    finally:
        gcs.close()
    path = _log_dir(tmp_path) / "00000002.BIN"
    ours = read_log(path.read_bytes())
    last_us = int(ours.named("TICK")[-1]["TimeUS"])
    assert last_us >= seen_us - KILL_LOSS_US, (
        f"the log ends at {last_us} µs, the vehicle was seen at {seen_us} µs before the kill "
        f"(torn tail {ours.torn_tail_bytes} bytes)"
    )
    reader = DFReader.DFReader_binary(str(path))  # pymavlink reads it to the end, torn or not
    ticks = 0
    last_pymavlink = 0
    while (message := reader.recv_match(type="TICK")) is not None:
        ticks += 1
        last_pymavlink = int(message.TimeUS)
    assert ticks == len(ours.named("TICK")) and last_pymavlink == last_us
    reader.rewind()
    modes = []
    while (message := reader.recv_match(type=["MODE", "ARM"])) is not None:
        modes.append((message.get_type(), message.ModeNum if message.get_type() == "MODE"
                      else message.ArmState))  # fmt: skip
    assert ("MODE", GUIDED) in modes and ("ARM", 1) in modes, modes
    texts = [str(m["Message"]) for m in ours.named("MSG")]
    assert "Arming motors" in texts and "Takeoff to 2 m" in texts, f"MSG records: {texts}"
    changes = [m["Value"] for m in ours.named("PARM") if m["Name"] == "LAND_SPEED"]
    assert changes[-1] == 0.75 and len(changes) >= 2, f"LAND_SPEED in PARM: {changes}"
