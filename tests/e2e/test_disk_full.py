"""A vehicle whose disk fills in flight: its parameter file, mission file and logs on a small
tmpfs that the test mounts, fills with a filler file, then frees again.

While the disk is full:

- logging stops with one STATUSTEXT (``Logging stopped: disk full (ENOSPC) (log N)``); the
  log data lost is counted where a ground station sees it (NAMED_VALUE_INT ``LOG_LOSTKB``,
  SYS_STATUS's logging bit unhealthy), and it grows at the rate the log grew before: the
  loop goes on packing every tick;
- the flight goes on: the vehicle holds its hover;
- PARAM_SET is refused (PARAM_ERROR, STATUSTEXT naming the file and ``disk full
  (ENOSPC)``, the old value kept) and so is a mission upload (MISSION_ACK MAV_MISSION_ERROR,
  STATUSTEXT, the old mission still served);
- nothing stored before is damaged: the parameter file, the mission file and the closed logs
  are byte-identical, and the log that was being written reads to where the disk cut it,
  its torn tail reported (by the reader and by ``gcs logs pull``).

When the test deletes the filler, logging resumes in a new log (STATUSTEXT, SYS_STATUS
healthy, ``LOG_LOSTKB`` stops growing) and sets and uploads are accepted again.

Realtime, with the plant in process: a disk fills in a real flight, at the log's real rate
(uncapped lockstep would write about 11 MB of log a wall second and fill the small disk again
the moment it is freed).
"""

from __future__ import annotations

import errno
import hashlib
import itertools
import os
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.autopilot.logger import RESUME_FREE_BYTES
from firmware_sim.parameters.parm import read_parm
from firmware_sim.wire.dataflash import index_log, read_log
from tests.mavlink_client import Gcs, float32, home_item, waypoint
from tests.support import Processes, expect, gcs, start_vehicle, stop_gracefully

DISK_BYTES = 24 * 1024 * 1024
"""The tmpfs: room for the logs of the flight and a filler; freed, well over
RESUME_FREE_BYTES."""
LEFT_FOR_THE_LOG = 12 * 1024
"""What the filler leaves: less than one hand-off of the flight log (about 35 kB), so the
log's next write is cut short by the disk, inside a record."""
GUIDED = 4
HOVER_M = 2.0
HOVER_TOLERANCE_M = 0.3
"""The hover holds within this while the disk is full (it holds within a few cm)."""
RATE_RATIO = (0.7, 1.3)
"""Lost-log bytes per vehicle second while full, over log bytes per vehicle second before:
the loop packs its ticks at the same rate whether or not the disk takes them."""
LOGGING = mavlink.MAV_SYS_STATUS_LOGGING


@pytest.fixture(autouse=True)
def _mavlink2_clients(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MAVLINK20", "1")


@pytest.fixture
def small_disk(tmp_path: Path, processes: Processes) -> Iterator[Path]:
    """A tmpfs of DISK_BYTES mounted for the test (skipped, saying why, where mounting is
    refused: not root, or a container without the capability); unmounted after it, once the
    processes the test started (which hold files on it) are stopped."""
    mount_point = tmp_path / "disk"
    mount_point.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={DISK_BYTES}", "tmpfs", str(mount_point)],
        capture_output=True,
        text=True,
        check=False,
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs (root and CAP_SYS_ADMIN needed): {mounted.stderr}")
    try:
        yield mount_point
    finally:
        processes.stop_all()
        unmounted = subprocess.run(["umount", str(mount_point)], capture_output=True, text=True,
                                   check=False)  # fmt: skip
        assert unmounted.returncode == 0, f"umount {mount_point}: {unmounted.stderr}"


def _fill(path: Path, leave: int) -> int:
    """Write ``path`` until the disk has at most ``leave`` bytes free; its size."""
    status = os.statvfs(path.parent)
    size = max(0, status.f_bavail * status.f_frsize - leave)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    block = b"\0" * 65536
    written = 0
    try:
        while written < size:
            written += os.write(descriptor, block[: min(len(block), size - written)])
    except OSError as error:
        assert error.errno == errno.ENOSPC, error  # the log took the last bytes first
    finally:
        os.close(descriptor)
    return written


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _lost_kb(gcs_: Gcs, since: int) -> list[tuple[int, int]]:
    """(time_boot_ms, LOG_LOSTKB) of every NAMED_VALUE_INT read from ``since``."""
    return [
        (int(m.time_boot_ms), int(m.value))
        for m in gcs_.since(since, "NAMED_VALUE_INT")
        if m.name == "LOG_LOSTKB"
    ]


def _log_rate_bytes_s(path: Path) -> float:
    """Log bytes per vehicle second between the first and the last TICK of a log."""
    index = index_log(path.read_bytes())
    tick = index.format_named("TICK")
    assert tick is not None
    offsets = [o for o, t in zip(index.offsets, index.type_ids, strict=True) if t == tick.type_id]
    times = [int(m["TimeUS"]) for m in index.messages("TICK")]
    return (offsets[-1] - offsets[0]) / ((times[-1] - times[0]) / 1e6)


def _logging_health(gcs_: Gcs, since: int) -> list[bool]:
    """The logging bit of every SYS_STATUS read from ``since`` (asserted present)."""
    found = []
    for status in gcs_.since(since, "SYS_STATUS"):
        assert status.onboard_control_sensors_present & LOGGING, "logging is not reported"
        found.append(bool(status.onboard_control_sensors_health & LOGGING))
    return found


def _refused_set(gcs_: Gcs, name: str, value: float) -> tuple[Any, str]:
    """PARAM_SET ``name`` = ``value`` that the vehicle cannot store: its PARAM_ERROR and the
    STATUSTEXT saying why."""
    start, texts = gcs_.mark(), len(gcs_.texts)
    gcs_.send_set(name, value)
    error = gcs_.wait(f"PARAM_ERROR for {name}", "PARAM_ERROR", lambda m: m.param_id == name,
                      since=start)  # fmt: skip
    text = gcs_.text_containing("disk full", texts)
    echoed = [m for m in gcs_.since(start, "PARAM_VALUE")
              if m.param_id == name and m.param_value == float32(value)]  # fmt: skip
    assert echoed == [], f"a PARAM_VALUE carried {value}, which could not be stored"
    return error, text


def test_a_full_disk_stops_logging_refuses_changes_and_damages_nothing(
    processes: Processes, small_disk: Path, tmp_path: Path
) -> None:
    vehicle = start_vehicle(processes, small_disk / "vehicle.parm", [])  # realtime
    params_file, mission_file = small_disk / "vehicle.parm", small_disk / "mission-1.json"
    logs = small_disk / "vehicle-logs"
    gcs_ = Gcs(vehicle, vehicle.tcp_url)
    try:
        # Stored before the disk fills: a parameter, a mission, two closed logs.
        gcs_.set_param("RTL_ALT", 20.0)
        home = gcs_.home()
        mission = [home_item(home), waypoint(home, 10, 0, 5), waypoint(home, 0, 10, 5)]
        gcs_.accept(mission)
        gcs_.arm()  # GUIDED is not needed to arm: the boot log (1) closes, log 2 opens
        gcs_.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        gcs_.set_mode(GUIDED)
        gcs_.arm()  # log 2 closed by the disarming; log 3 is the flight's
        gcs_.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_NAV_TAKEOFF,
                    0, 0, 0, 0, 0, 0, HOVER_M)  # fmt: skip
        gcs_.wait("the hover", "GLOBAL_POSITION_INT",
                  lambda m: abs(m.relative_alt / 1000 - HOVER_M) < 0.1)  # fmt: skip
        gcs_.collect(2.0, "ATTITUDE")  # two seconds of flight log to measure its rate by
        kept = (params_file, mission_file, logs / "00000001.BIN", logs / "00000002.BIN")
        stored = {path: _digest(path) for path in kept}

        # The disk fills.
        filled_ms = gcs_.vehicle_ms
        filler = small_disk / "filler"
        filler_bytes = _fill(filler, LEFT_FOR_THE_LOG)
        texts = len(gcs_.texts)
        stop = gcs_.text_containing("Logging stopped", texts)
        # The log's number depends on how many logs the start made (wall-clock boundaries).
        assert re.fullmatch(r"Logging stopped: disk full \(ENOSPC\) \(log \d+\); a new log "
                            r"starts when space returns", stop), stop  # fmt: skip
        counting = gcs_.mark()
        heights = [m.relative_alt / 1000 for m in gcs_.collect(4.0, "GLOBAL_POSITION_INT")]
        assert max(abs(h - HOVER_M) for h in heights) < HOVER_TOLERANCE_M, (
            f"the hover while the disk is full: {min(heights):.3f}..{max(heights):.3f} m, "
            f"{HOVER_M} ± {HOVER_TOLERANCE_M} m"
        )
        lost = _lost_kb(gcs_, counting)
        assert len(lost) >= 3 and all(b[1] > a[1] for a, b in itertools.pairwise(lost)), (
            f"LOG_LOSTKB while the disk is full, at 1 Hz: {lost}"
        )
        rate_full = (lost[-1][1] - lost[0][1]) * 1000 / ((lost[-1][0] - lost[0][0]) / 1000)
        rate_before = _log_rate_bytes_s(logs / "00000003.BIN")
        ratio = rate_full / rate_before
        assert RATE_RATIO[0] <= ratio <= RATE_RATIO[1], (
            f"log data lost at {rate_full / 1000:.1f} kB/s while full, written at "
            f"{rate_before / 1000:.1f} kB/s before: ratio {ratio:.2f}, limits {RATE_RATIO}"
        )
        assert not any(_logging_health(gcs_, counting)), "SYS_STATUS: logging still healthy"

        error, text = _refused_set(gcs_, "RTL_ALT", 25.0)
        assert error.error == mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED, error
        assert f"cannot write parameter file {params_file}: disk full (ENOSPC)" in text, text
        assert gcs_.value("RTL_ALT") == 20.0, "the old value stays in force"
        texts = len(gcs_.texts)
        ack = gcs_.upload([home_item(home), waypoint(home, 5, 5, 8)])
        assert ack.type == mavlink.MAV_MISSION_ERROR, f"MISSION_ACK {ack.type} on a full disk"
        refusal = gcs_.text_containing("Mission not stored", texts)
        assert refusal == (f"Mission not stored, old mission kept: cannot write mission file "
                           f"{mission_file}: disk full (ENOSPC)"), refusal  # fmt: skip
        served = gcs_.download()
        assert [(m.x, m.y) for m in served[1:]] == [
            (round(item.lat * 1e7), round(item.lon * 1e7)) for item in mission[1:]
        ], "the old mission is still the one served"
        stops = [t for t in gcs_.texts if t.startswith("Logging stopped")]
        assert len(stops) == 1, f"one STATUSTEXT for the stop: {stops}"
        for path, digest in stored.items():
            assert _digest(path) == digest, f"{path.name} changed while the disk was full"
        boot, ground = (read_log((logs / f"{n:08d}.BIN").read_bytes()) for n in (1, 2))
        assert boot.torn_tail_bytes == 0 and boot.named("TICK"), "the boot log, closed"
        assert ground.torn_tail_bytes == 0 and [m["ArmState"] for m in ground.named("ARM")] == [
            1,
            0,
        ], "the armed-on-the-ground log, closed"
        cut_bytes = (logs / "00000003.BIN").read_bytes()
        cut = read_log(cut_bytes)
        assert cut.valid_bytes + cut.torn_tail_bytes == len(cut_bytes)
        cut_ticks = [int(m["TimeUS"]) for m in cut.named("TICK")]
        assert cut_ticks == sorted(cut_ticks) and cut_ticks[-1] >= (filled_ms - 1000) * 1000, (
            f"log 3 ends at {cut_ticks[-1]} µs, the disk filled at {filled_ms} ms"
        )

        # Space returns: logging resumes in a new log; changes are stored again.
        filler.unlink()
        texts = len(gcs_.texts)
        resumed = gcs_.text_containing("Logging resumed", texts)
        assert resumed.startswith("Logging resumed in log 4; "), resumed
        after = gcs_.mark()
        gcs_.collect(3.0, "SYS_STATUS")
        health = _logging_health(gcs_, after)
        assert health[-2:] == [True, True], f"SYS_STATUS logging health after the resume: {health}"
        steady = _lost_kb(gcs_, after)[1:]
        assert len(steady) >= 2 and len({value for _, value in steady}) == 1, (
            f"LOG_LOSTKB after the resume: {steady}"
        )
        gcs_.set_param("RTL_ALT", 25.0)
        gcs_.accept([home_item(home), waypoint(home, 5, 5, 8)])
        pulled = gcs("--connect", vehicle.tcp_url, "logs", "pull", "3", "--out",
                     str(tmp_path / "pulled"))  # fmt: skip
        expect(pulled, 0)
        note = [line for line in pulled.stdout.splitlines() if line.startswith("log 3: torn")]
        if cut.torn_tail_bytes:
            assert note == [
                f"log 3: torn tail: the last {cut.torn_tail_bytes} bytes are a record cut short "
                f"(the vehicle stopped writing inside it: a crash or a full disk); the log "
                f"reads to byte {cut.valid_bytes}"
            ], pulled.stdout
        else:  # the disk's last page ended on a record boundary: nothing torn to report
            assert note == [], pulled.stdout
        print(
            f"disk full after a {filler_bytes / 1e6:.1f} MB filler: log data lost at "
            f"{rate_full / 1000:.1f} kB/s (written at {rate_before / 1000:.1f} kB/s before, "
            f"ratio {ratio:.2f}); log 3 cut with a torn tail of {cut.torn_tail_bytes} bytes; "
            f"{lost[-1][1]} kB lost in all; resumed once {RESUME_FREE_BYTES / 1e6:.0f} MB free"
        )
    finally:
        gcs_.close()
    stop_gracefully(vehicle)
    new = read_log((logs / "00000004.BIN").read_bytes())
    assert new.messages[0].name == "FMT" and new.named("HDR") and new.torn_tail_bytes == 0
    assert any(str(m["Message"]).startswith("Logging resumed in log 4") for m in new.named("MSG"))
    first_new = int(new.named("TICK")[0]["TimeUS"])
    assert first_new > cut_ticks[-1], "log 4 continues the flight after log 3's cut"
    assert {e.name: e.value for e in read_parm(params_file)}["RTL_ALT"] == 25.0
