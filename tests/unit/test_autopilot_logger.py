"""The onboard logger: the compiled tick packer against the schema, log files per flight,
the writer queue that drops instead of blocking, pruning, and pymavlink reading the result."""

import errno
import math
import os
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from pymavlink import DFReader, mavutil

from firmware_sim.autopilot import logger as logger_module
from firmware_sim.autopilot.logger import (
    LASTLOG,
    LogDirectory,
    LogHeader,
    LogWriter,
    OnboardLogger,
    TickWorkspace,
    pack_tick_one,
    tick_layout,
)
from firmware_sim.core.control import O_ATTITUDE_TARGET, O_CONTROLS, O_DIAGNOSTICS, O_MOTOR
from firmware_sim.core.faults import FaultSpec
from firmware_sim.core.ftc import (
    FO_ACTIVE_MODE,
    FO_DETECTED,
    FO_EFFECTIVENESS,
    FO_MOTOR,
    FO_SPEED_LOSS,
    FTC_OUTPUT_SIZE,
)
from firmware_sim.core.smc import D_SURFACE, MEMORY_INNER_INTEGRAL
from firmware_sim.core.state import S_PITCH, S_ROLL, S_X, S_YAW, S_Z
from firmware_sim.wire.dataflash import SCHEMA, preamble, read_log

HEADER = LogHeader("9.9.9", True, 400, 1200)


def _arrays(seed: int = 3) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "state": rng.normal(size=12),
        "setpoint": rng.normal(size=10),
        "control": rng.normal(size=31),
        "plant": rng.normal(size=9),
        "faults": np.zeros(9),
        "memory": rng.normal(size=8),
        "ftc": rng.normal(size=FTC_OUTPUT_SIZE),
    }


def _pack(arrays: dict[str, np.ndarray], time_us: int, timing: np.ndarray) -> bytes:
    workspace = TickWorkspace(tick_layout(), 4096)
    end, _changed = pack_tick_one(
        workspace.work, 0, time_us, arrays["state"], arrays["setpoint"], arrays["control"],
        arrays["plant"], arrays["faults"], arrays["memory"], arrays["ftc"],
        *(float(t) for t in timing),
    )  # fmt: skip
    return workspace.buffer[:end].tobytes()


def test_packed_tick_equals_the_schema_encoding_of_the_documented_sources() -> None:
    a = _arrays()
    s, p, c, pl, m = a["state"], a["setpoint"], a["control"], a["plant"], a["memory"]
    timing = np.array([12.5, 3.0, 7.0, 1.0, 2.0])
    t = O_ATTITUDE_TARGET
    deg = math.degrees
    expected = [
        SCHEMA["ATT"].encode(5, deg(c[t]), deg(s[6]), -deg(c[t + 1]), -deg(s[7]),
                             (-deg(c[t + 2])) % 360, (-deg(s[8])) % 360),
        SCHEMA["EUL"].encode(5, *s[6:9], *c[t : t + 3], *s[9:12]),
        SCHEMA["TRK"].encode(5, *s[0:3], *p[0:3], *s[3:6], *p[3:6]),
        SCHEMA["MOT"].encode(5, *c[O_MOTOR : O_MOTOR + 4], *pl[0:4], pl[8]),
        SCHEMA["CTL"].encode(5, *c[O_CONTROLS : O_CONTROLS + 4], *pl[4:8]),
    ]  # fmt: skip
    d = O_DIAGNOSTICS
    for ch in range(4):
        parts = [c[d + slot + ch] for slot in (0, 4, 8, 12, 16)]
        expected.append(SCHEMA["SMC"].encode(5, ch, *parts, m[ch], m[4 + ch]))
    expected.append(SCHEMA["TICK"].encode(5, *timing))
    f = a["ftc"]
    expected.append(SCHEMA["FTC"].encode(5, *f[FO_EFFECTIVENESS : FO_EFFECTIVENESS + 4],
                                         f[FO_DETECTED], f[FO_MOTOR], f[FO_SPEED_LOSS],
                                         f[FO_ACTIVE_MODE]))  # fmt: skip
    packed = _pack(a, 5, timing)
    assert packed == b"".join(expected), "the packed tick differs from the schema's encoding"


def test_att_is_in_degrees_ned_and_the_paper_frame_stays_in_eul() -> None:
    a = _arrays()
    a["state"][:] = 0.0
    a["state"][S_ROLL] = 0.1  # right wing down: positive in both frames
    a["state"][S_PITCH] = 0.1  # paper pitch up (z up frame) is nose down in NED: negative
    a["state"][S_YAW] = math.pi / 2  # facing West: heading 270°
    a["state"][S_X], a["state"][S_Z] = 2.0, 1.5
    a["control"][O_DIAGNOSTICS + D_SURFACE + 2] = 0.25
    a["memory"][MEMORY_INNER_INTEGRAL + 3] = -0.5
    log = read_log(preamble() + _pack(a, 7, np.zeros(5)))
    att = log.named("ATT")[0]
    assert att["Roll"] == pytest.approx(5.7296, abs=1e-4)
    assert att["Pitch"] == pytest.approx(-5.7296, abs=1e-4)
    assert att["Yaw"] == pytest.approx(270.0, abs=1e-4)
    eul = log.named("EUL")[0]
    assert eul["P"] == pytest.approx(0.1) and eul["Y"] == pytest.approx(math.pi / 2)
    trk = log.named("TRK")[0]
    assert (trk["X"], trk["Z"]) == (2.0, 1.5)
    smc = log.named("SMC")
    assert [m["C"] for m in smc] == [0, 1, 2, 3]
    assert smc[2]["S"] == 0.25 and smc[3]["IV"] == -0.5


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _logger(tmp_path: Path, params: dict[str, float]) -> tuple[OnboardLogger, FakeClock]:
    clock = FakeClock()
    directory = LogDirectory(tmp_path / "logs", 10**9)
    logger = OnboardLogger(directory, lambda: dict(params), {"A_PARAM": 1.0}, HEADER, 10**7, clock)
    return logger, clock


def _tick(
    logger: OnboardLogger, time_us: int, motors: str, faults: np.ndarray | None = None
) -> None:
    a = _arrays()
    logger.tick(time_us, a["state"], a["setpoint"], a["control"], a["plant"],
                np.zeros(9) if faults is None else faults, a["memory"], a["ftc"], 10.0, 0.0, 0,
                False,
                motors)  # fmt: skip


def test_a_boot_log_and_one_log_per_flight_readable_by_pymavlink(tmp_path: Path) -> None:
    params = {"A_PARAM": 2.0, "SIM_SEED": 42.0, "SMC_TYPE": 1.0}
    logger, _clock = _logger(tmp_path, params)
    logger.mode(5, "LOITER")
    for tick in range(10):  # disarmed: 10 Hz of the 400 Hz
        _tick(logger, tick * 25_000, "stopped")
    _tick(logger, 250_000, "idle")  # armed on the ground
    logger.faults_scheduled([FaultSpec((2,), "speed", 0.54, 20.0)])
    faults = np.zeros(9)
    faults[1] = 0.54
    for tick in range(11, 31):
        _tick(logger, 250_000 + (tick - 10) * 2500, "flying", faults if tick >= 20 else None)
    logger.parameter("A_PARAM", 3.0)
    logger.mode(4, "GUIDED")
    logger.statustext("Hello log")
    _tick(logger, 400_000, "stopped")  # disarmed: the flight log ends
    _tick(logger, 500_000, "stopped")
    logger.stop()
    directory = tmp_path / "logs"
    assert sorted(p.name for p in directory.iterdir()) == ["00000001.BIN", "00000002.BIN", LASTLOG]
    assert (directory / LASTLOG).read_text().strip() == "2"
    boot = read_log((directory / "00000001.BIN").read_bytes())
    assert [m["TimeUS"] for m in boot.named("TICK")] == [0, 100_000, 200_000]
    assert boot.torn_tail_bytes == 0
    flight_path = directory / "00000002.BIN"
    flight = read_log(flight_path.read_bytes())
    assert flight.torn_tail_bytes == 0
    assert len(flight.named("TICK")) == 21, "ticks from arming (idle) to the last armed tick"
    reader = DFReader.DFReader_binary(str(flight_path))
    found: dict[str, list[object]] = {}
    while (message := reader.recv_msg()) is not None:
        found.setdefault(message.get_type(), []).append(message)
    (hdr,) = found["HDR"]
    assert (hdr.Version, hdr.Seed, hdr.LoopHz, hdr.Ctrl) == ("9.9.9", 42, 400, 1)
    parm = [(m.Name, m.Value, m.Default) for m in found["PARM"]]
    assert ("A_PARAM", 2.0, 1.0) in parm and parm[-1] == ("A_PARAM", 3.0, 1.0)
    assert [m.ModeNum for m in found["MODE"]] == [5, 4]
    assert [m.ArmState for m in found["ARM"]] == [1, 0]
    # What log viewers need to show a Copter flight: arming as EV, the build in VER and MSG.
    assert [m.Id for m in found["EV"]] == [10, 11]
    (ver,) = found["VER"]
    assert (ver.BU, ver.Maj, ver.Min, ver.Pat, ver.FWS) == (2, 9, 9, 9, "fcsim 9.9.9")
    assert "ArduCopter" in found["MSG"][0].Message
    assert reader.mav_type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    modes = reader.flightmode_list()  # (name, start, end); before the first MODE "UNKNOWN"
    assert [mode for mode, _, _ in modes if mode != "UNKNOWN"] == ["LOITER", "GUIDED"], modes
    assert all(start == end for mode, start, end in modes if mode == "UNKNOWN"), modes
    assert [m.Message for m in found["MSG"]][-1] == "Hello log"
    flt = [(m.Motor, m.Kind, round(m.Mag, 6), round(m.Start, 6), m.State) for m in found["FLT"]]
    assert flt == [(2, "speed", 0.54, 20.0, 0), (2, "speed", 0.54, 0.275, 1)], flt


def test_armed_from_the_first_tick_is_one_log(tmp_path: Path) -> None:
    logger, _ = _logger(tmp_path, {"A_PARAM": 1.0})
    for tick in range(5):
        _tick(logger, tick * 2500, "flying")
    logger.stop()
    assert [p.name for p in sorted((tmp_path / "logs").glob("*.BIN"))] == ["00000001.BIN"]


def test_a_disarm_and_re_arm_served_in_one_tick_still_end_the_log(tmp_path: Path) -> None:
    """The commander tells the logger each change at once: a ground station fast enough to
    disarm and arm again between two ticks (one service of the endpoint) still gets a log
    for each arming (the full-disk test's arm, disarm, GUIDED, arm did, once the endpoint
    served several commands a tick)."""
    from firmware_sim.autopilot.commander import Commander
    from firmware_sim.autopilot.ground import GroundStations
    from firmware_sim.mavlink.frames import Home
    from firmware_sim.parameters.definitions import PARAMETERS
    from firmware_sim.parameters.store import ParameterStore

    logger, _ = _logger(tmp_path, {"A_PARAM": 1.0})
    commander = Commander(ParameterStore(PARAMETERS, None), np.zeros(3), Home(47.0, 8.0, 400.0))
    commander.plant_link(True)
    server: Any = SimpleNamespace(text_listeners=[])
    GroundStations(server, commander, (47.0, 8.0, 400.0), np.zeros(3), logger)
    _tick(logger, 0, "stopped")  # the boot log
    for step in (commander.arm, commander.disarm, commander.arm):
        assert step(False).result == 0, step  # MAV_RESULT_ACCEPTED, no tick in between
    _tick(logger, 2500, "idle")
    _tick(logger, 5000, "idle")
    logger.stop()
    logs = sorted((tmp_path / "logs").glob("*.BIN"))
    assert [p.name for p in logs] == ["00000001.BIN", "00000002.BIN", "00000003.BIN"]
    arming = [[m["ArmState"] for m in read_log(p.read_bytes()).named("ARM")] for p in logs]
    assert arming == [[], [1, 0], [1]], arming
    assert len(read_log(logs[2].read_bytes()).named("TICK")) == 2


def test_a_full_queue_drops_and_counts_and_never_blocks(tmp_path: Path) -> None:
    directory = LogDirectory(tmp_path, 10**9)
    writer = LogWriter(directory, limit_bytes=1000)
    with directory._lock:  # the writer thread stalls in create(), like a disk that hangs
        writer.open(b"")
        accepted = [writer.write(b"x" * 400) for _ in range(5)]
        assert accepted == [True, True, False, False, False], "1000 bytes queue: 2 of 400 fit"
        assert (writer.dropped_chunks, writer.dropped_bytes) == (3, 1200)
    writer.stop()
    (log,) = directory.logs()
    assert log.size == 800, "the two accepted chunks were written once the disk came back"


def test_prune_removes_the_oldest_but_never_the_active_log(tmp_path: Path) -> None:
    directory = LogDirectory(tmp_path, max_bytes=2500)
    for _ in range(4):
        number, handle = directory.create()
        os.write(handle, b"y" * 1000)
        os.close(handle)
    directory.active = 1  # pretend the oldest is being written
    removed = directory.prune()
    assert removed == [2, 3], f"total 4000 over 2500: removed {removed}"
    assert [entry.number for entry in directory.logs()] == [1, 4]
    directory.active = None
    assert directory.erase() == 2 and directory.logs() == []
    number, handle = directory.create()
    os.close(handle)
    assert number == 5, "numbers are never reused after an erase"


def test_mission_progress_and_statustext_reach_the_log(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from firmware_sim.autopilot.commander import Commander
    from firmware_sim.autopilot.ground import MissionEvents
    from firmware_sim.mavlink.frames import Home
    from firmware_sim.mavlink.missions import MissionItem
    from firmware_sim.parameters.definitions import PARAMETERS
    from firmware_sim.parameters.store import ParameterStore

    logger, _ = _logger(tmp_path, {"A_PARAM": 1.0})
    _tick(logger, 0, "flying")
    commander = Commander(ParameterStore(PARAMETERS, None), np.zeros(3), Home(47.0, 8.0, 400.0))
    commander.mission = [
        MissionItem(16, x=47.0, y=8.0, z=400.0),
        MissionItem(22, z=5.0),
        MissionItem(16, param1=2.0, x=47.001, y=8.002, z=10.0, frame=3),
    ]
    server: Any = SimpleNamespace(missions=SimpleNamespace(set_current=lambda seq: None))
    events = MissionEvents(server, commander, logger)
    _tick(logger, 2500, "flying")
    events.current(1)
    _tick(logger, 5000, "flying")
    events.current(2)
    logger.stop()
    log = read_log((tmp_path / "logs" / "00000001.BIN").read_bytes())
    cmd = [(m["TimeUS"], m["CNum"], m["CTot"], m["CId"], m["Prm1"], m["Lat"], m["Lng"], m["Alt"],
            m["Frame"]) for m in log.named("CMD")]  # fmt: skip
    assert cmd == [
        (2500, 1, 2, 22, 0.0, 0.0, 0.0, 5.0, 3),
        (5000, 2, 2, 16, 2.0, 47.001, 8.002, 10.0, 3),
    ], cmd


def test_ticks_that_overflow_the_buffer_are_all_logged_in_order(tmp_path: Path) -> None:
    logger, _clock = _logger(tmp_path, {"A_PARAM": 1.0})  # the clock never forces a hand-off
    for tick in range(1000):  # 422 bytes a tick: the 64 KiB buffer fills six times
        _tick(logger, tick * 2500, "flying")
    logger.stop()
    log = read_log((tmp_path / "logs" / "00000001.BIN").read_bytes())
    assert [m["TimeUS"] for m in log.named("TICK")] == [t * 2500 for t in range(1000)]
    assert len(log.named("SMC")) == 4000 and log.torn_tail_bytes == 0


def test_position_records_place_the_vehicle_as_global_position_int_does(tmp_path: Path) -> None:
    clock = FakeClock()
    home_world = np.array([1.0, 2.0, 0.0])
    logger = OnboardLogger(LogDirectory(tmp_path / "logs", 10**9), lambda: {}, {}, HEADER, 10**7,
                           clock, home=((47.0, 8.0, 400.0), home_world))  # fmt: skip
    state = np.zeros(12)
    state[0:3] = [11.0, 2.0, 5.0]  # 10 m north of home, 5 m up
    for tick in range(80):  # 0.2 s at 400 Hz: POS at 0 and 100 ms
        logger.tick(tick * 2500, state, np.zeros(10), np.zeros(31), np.zeros(9), np.zeros(9),
                    np.zeros(8), np.zeros(FTC_OUTPUT_SIZE), 1.0, 0, 0, False,
                    "flying")  # fmt: skip
    logger.stop()
    positions = read_log((tmp_path / "logs" / "00000001.BIN").read_bytes()).named("POS")
    assert [p["TimeUS"] for p in positions] == [0, 100_000]
    north_deg = math.degrees(10.0 / 6378137.0)
    assert positions[0]["Lat"] == pytest.approx(47.0 + north_deg, abs=2e-7)
    assert positions[0]["Lng"] == pytest.approx(8.0, abs=2e-7)
    assert (positions[0]["Alt"], positions[0]["RelHomeAlt"]) == (405.0, 5.0)


class DiskWithRoom:
    """``os`` as the log writer sees it, on a disk with ``room`` bytes left for log data:
    a write gets what fits, then ENOSPC; statvfs reports ``free`` bytes."""

    def __init__(self, room: int, free: int = 0) -> None:
        self.room = room
        self.free = free

    def __getattr__(self, name: str) -> Any:
        return getattr(os, name)

    def write(self, descriptor: int, data: Any) -> int:
        if self.room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        count = os.write(descriptor, bytes(data[: self.room]))
        self.room -= count
        return count

    def statvfs(self, path: Any) -> Any:
        return SimpleNamespace(f_bavail=self.free, f_frsize=1)


def _until(what: str, condition: Any) -> None:
    deadline = time.monotonic() + 10.0
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within 10 s"
        time.sleep(0.001)


def test_a_full_disk_stops_logging_once_counts_the_loss_and_resumes_in_a_new_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    disk = DiskWithRoom(room=10**9)
    monkeypatch.setattr(logger_module, "os", disk)
    monkeypatch.setattr(logger_module, "RETRY_S", 0.001)
    logger, clock = _logger(tmp_path, {"A_PARAM": 1.0})

    def ticks(first: int, count: int) -> None:
        for tick in range(first, first + count):
            clock.now += 2 * logger_module.HANDOFF_S  # every tick is handed off
            _tick(logger, tick * 2500, "flying")

    ticks(0, 20)
    # Every byte handed off so far on the disk, so that the 300 bytes of room left are the
    # next hand-off's (while some were still queued, they took part of the room: flaky).
    _until("the first ticks written", lambda: logger.writer.pending_bytes == 0)
    disk.room = 300  # the next hand-off is cut inside a record
    ticks(20, 1)
    _until("logging stopped", lambda: not logger.healthy)
    ticks(21, 30)
    tick_bytes = len(_pack(_arrays(), 0, np.zeros(5)))  # one tick a hand-off
    _until("the lost ticks counted", lambda: logger.lost_bytes >= 30 * tick_bytes)
    stops = [text for text in logger.messages if text.startswith("Logging stopped")]
    assert stops == ["Logging stopped: disk full (ENOSPC) (log 1); a new log starts when "
                     "space returns"], logger.messages  # fmt: skip
    disk.room, disk.free = 10**9, logger_module.RESUME_FREE_BYTES
    _until("space seen again", logger.writer.resume_wanted.is_set)
    ticks(51, 1)  # the logger starts the new log at its next hand-off
    _until("the new log created", lambda: logger.healthy)
    ticks(52, 10)
    assert (
        logger.messages[-1]
        == f"Logging resumed in log 2; {logger.lost_bytes // 1000} kB of log lost so far"
    )
    logger.stop()
    cut = (tmp_path / "logs" / "00000001.BIN").read_bytes()
    first = read_log(cut)
    assert first.torn_tail_bytes > 0 and first.valid_bytes + first.torn_tail_bytes == len(cut)
    kept = [m["TimeUS"] for m in first.named("TICK")]
    assert kept == [t * 2500 for t in range(len(kept))], "log 1 holds the ticks up to the cut"
    second = read_log((tmp_path / "logs" / "00000002.BIN").read_bytes())
    assert second.messages[0].name == "FMT" and second.named("HDR") and second.named("PARM")
    assert second.torn_tail_bytes == 0
    assert "Logging resumed in log 2" in str(second.named("MSG")[-1]["Message"])
    resumed = [m["TimeUS"] for m in second.named("TICK")]
    assert resumed == [t * 2500 for t in range(52, 62)], "log 2 from the tick after the resume"
    # Every tick is in a log or counted lost: the 300 bytes that fitted are the cut tick's.
    missing = 62 - len(kept) - len(resumed)
    assert logger.lost_bytes == missing * tick_bytes - 300, (
        f"{missing} ticks of {tick_bytes} bytes not in a log, 300 of them written: "
        f"{logger.lost_bytes} bytes counted lost"
    )
