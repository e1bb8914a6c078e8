"""The kill -9 matrix: a firmware SIGKILLed at random moments while it takes PARAM_SET bursts,
mission uploads and writes its onboard log, then started again on the same files and the
same command line, cycle after cycle.

After every kill, on the files, and after every start, over MAVLink:

- every change the ground station saw acknowledged before the kill is there: a PARAM_VALUE
  echo of a set, a MISSION_ACK ACCEPTED of an upload;
- every parameter holds its value before the cycle or one of the values sent to it, never an
  older one than the last echoed (sets are written in order), and nothing else changed;
- the mission is the one before the cycle or the uploaded one, whole (never a mix, never a
  file the next boot cannot read);
- the log being written reads up to the kill (within the logger's promised loss of at most
  the last second, checked in realtime, where vehicle time is wall time) with its torn tail
  reported by the reader rather than misread; every log closed earlier is byte-identical
  cycle after cycle, and log numbers never repeat;
- the vehicle always starts (a STANDBY heartbeat) and serves what the files hold; no
  temporary file of a killed writer is left behind once the next boot is up.

Cycles are drawn from one seeded generator (reproducible: the same seed gives the same
workloads, sizes, values and kill delays): realtime or lockstep (uncapped) vehicle, with the
plant in process (the test is about the firmware's files, not the processes' links), armed on
the ground or not (a flight log written at every tick), a burst of PARAM_SETs, a mission
upload, or both, and a kill delay drawn over the length of that work. The vehicles are forked
from a warmed-up parent (``firmware_sim.testing.launch_vehicle``'s zygote): a fresh process
start costs about two seconds of imports and kernel loading, which 50 cycles cannot afford;
the forked child is the same program, killed the same way.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import random
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.autopilot.logger import LASTLOG
from firmware_sim.autopilot.mission import load_mission
from firmware_sim.mavlink.missions import MissionItem
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.parm import read_parm
from firmware_sim.testing import VehicleProcess, launch_vehicle
from firmware_sim.wire.dataflash import read_log
from tests.mavlink_client import (
    GCS_COMPONENT,
    GCS_SYSTEM,
    REQUESTS,
    VEHICLE_COMPONENT,
    VEHICLE_SYSTEM,
    Gcs,
    float32,
)

SEED = 20261223
CYCLES = 50
BOUND_S = 30.0
"""Bound on each wait of a cycle: reached only when something is broken."""
KILL_LOSS_US = 1_000_000
"""The logger's promise (``autopilot.logger``): a kill loses at most the last second."""
GUIDED = 4
RELATIVE_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
"""Plain frame on the wire too: stored and reported as sent, whatever the frame policy."""
HOME_LAT_E7, HOME_LON_E7 = 473977418, 85455939
PLAIN_FRAMES = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: RELATIVE_ALT}
"""A download may report the ``_INT`` variant of the frame sent."""
TUNABLE = {
    "WPNAV_SPEED": (0.5, 19.5),
    "WPNAV_SPEED_UP": (0.5, 9.5),
    "WPNAV_SPEED_DN": (0.5, 9.5),
    "WPNAV_RADIUS": (0.1, 49.0),
    "LAND_SPEED": (0.2, 4.9),
    "RTL_ALT": (2.0, 299.0),
    "POS_XY_P": (0.1, 19.0),
    "POS_XY_D": (0.1, 19.0),
    "CSMC_Z_K_IN": (1.0, 499.0),
    "CSMC_YAW_C_OUT": (0.1, 99.0),
}
"""Parameters the bursts set, with ranges inside their limits: none is read at boot only, none
changes how the vehicle starts or where it writes."""
TEMPORARY_SUFFIXES = (".tmp",)


@pytest.fixture(autouse=True)
def _mavlink2_clients(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MAVLINK20", "1")


def _exact(rng: random.Random, low: float, high: float) -> float:
    """A value in [low, high] that float32 and the .parm text carry exactly (a multiple of
    1/64), so that what the file holds can be compared with what was sent."""
    return float32(round(rng.uniform(low, high) * 64) / 64)


@dataclass
class Cycle:
    """What one cycle did and what the ground station saw before the kill."""

    number: int
    realtime: bool
    armed: bool
    sets: list[tuple[str, float]] = field(default_factory=list)
    upload: list[MissionItem] | None = None
    echoed: dict[str, list[float]] = field(default_factory=dict)
    mission_ack: int | None = None
    delay_s: float = 0.0
    after_ack: bool = False
    """The killer's timer starts at the upload's MISSION_ACK, not with the work: every fourth
    upload, so that some kills land after an acknowledged upload however fast the machine
    runs (the others' kills land wherever the machine's speed puts them)."""
    cut_at: int | None = None
    """The upload stops at the vehicle's request for this item, which is never sent, and the
    killer's timer starts there: every fourth upload (the third of each four), so that some
    kills land inside an upload however fast the machine runs."""
    seen_vehicle_us: int = -1

    def describe(self) -> str:
        work = [f"{len(self.sets)} sets"] if self.sets else []
        if self.upload is not None:
            work.append(f"upload of {len(self.upload)} items")
        return (
            f"cycle {self.number} ({'realtime' if self.realtime else 'lockstep'}"
            f"{', armed' if self.armed else ''}; {', '.join(work) or 'no work'}; "
            f"kill {self.delay_s * 1000:.0f} ms after {self._kill_start()})"
        )

    def _kill_start(self) -> str:
        if self.after_ack:
            return "the MISSION_ACK"
        return "the start" if self.cut_at is None else f"the request for item {self.cut_at}"


def _mission(rng: random.Random, number: int) -> list[MissionItem]:
    """A mission of 10-150 waypoints whose every item carries the cycle ``number`` (param1,
    the hold time), so that two uploads never look alike."""
    count = rng.randint(10, 150)
    items = [MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, frame=RELATIVE_ALT,
                         x=HOME_LAT_E7 / 1e7, y=HOME_LON_E7 / 1e7)]  # fmt: skip
    for seq in range(1, count):
        items.append(
            MissionItem(
                command=mavlink.MAV_CMD_NAV_WAYPOINT,
                frame=RELATIVE_ALT,
                param1=float(number),
                param2=float(seq % 7),
                x=(HOME_LAT_E7 + rng.randint(-9000, 9000)) / 1e7,
                y=(HOME_LON_E7 + rng.randint(-9000, 9000)) / 1e7,
                z=rng.randint(4, 400) / 4,
            )
        )
    return items


def _wire(item: MissionItem) -> tuple[Any, ...]:
    """What identifies an item on the wire and in the file: command, frame, params, degE7
    position and float32 altitude."""
    return (item.command, item.frame, item.param1, item.param2, item.param3, item.param4,
            round(item.x * 1e7), round(item.y * 1e7), float32(item.z))  # fmt: skip


def _send_item(gcs: Gcs, seq: int, item: MissionItem) -> None:
    gcs.conn.mav.mission_item_int_send(
        VEHICLE_SYSTEM, VEHICLE_COMPONENT, seq, item.frame, item.command, 0, 1,
        item.param1, item.param2, item.param3, item.param4, round(item.x * 1e7),
        round(item.y * 1e7), item.z, mavlink.MAV_MISSION_TYPE_MISSION,
    )  # fmt: skip


def _addressed_to_us(message: Any) -> bool:
    return (message.target_system, message.target_component) == (GCS_SYSTEM, GCS_COMPONENT)


class Killer:
    """SIGKILLs a process after a delay, from a timer thread (the main thread keeps working)."""

    def __init__(self, pid: int, delay_s: float) -> None:
        self.done = threading.Event()
        self._pid = pid
        self._timer = threading.Timer(delay_s, self._kill)
        self._timer.start()

    def _kill(self) -> None:
        try:
            os.kill(self._pid, signal.SIGKILL)
        finally:
            self.done.set()

    def cancel(self) -> None:
        self._timer.cancel()


def _work(gcs: Gcs, cycle: Cycle, vehicle: VehicleProcess) -> None:
    """Send the cycle's sets and upload while the killer's timer runs; record every answer
    read, until the vehicle is gone (everything read was sent before the kill)."""
    timed_from_start = not cycle.after_ack and cycle.cut_at is None
    killer = Killer(vehicle.process.pid, cycle.delay_s) if timed_from_start else None
    try:
        for name, value in cycle.sets:
            gcs.send_set(name, value)
        if cycle.upload is not None:
            gcs.send_count(len(cycle.upload))
    except OSError:
        pass  # the kill came while sending
    deadline = time.monotonic() + BOUND_S
    quiet_after_kill = 0
    while quiet_after_kill < 5:
        assert time.monotonic() < deadline, f"{cycle.describe()}: the kill never came"
        try:
            message = gcs.receive(0.02)
        except OSError:
            message = None
        if message is None:
            quiet_after_kill += 1 if killer is not None and killer.done.is_set() else 0
            continue
        kind = message.get_type()
        if kind == "PARAM_VALUE":
            cycle.echoed.setdefault(str(message.param_id), []).append(float(message.param_value))
        elif kind in REQUESTS and cycle.upload is not None and _addressed_to_us(message):
            seq = int(message.seq)
            assert 0 <= seq < len(cycle.upload), f"{cycle.describe()}: request for {seq}"
            if seq == cycle.cut_at:
                if killer is None:  # a re-request of the item held back starts nothing
                    killer = Killer(vehicle.process.pid, cycle.delay_s)
                continue
            with contextlib.suppress(OSError):  # the kill came while sending
                _send_item(gcs, seq, cycle.upload[seq])
        elif kind == "MISSION_ACK" and _addressed_to_us(message):
            cycle.mission_ack = int(message.type)
            if killer is None:
                killer = Killer(vehicle.process.pid, cycle.delay_s)
    if killer is not None:
        killer.cancel()
    cycle.seen_vehicle_us = gcs.vehicle_ms * 1000


def _file_parameters(path: Path) -> dict[str, float]:
    """Every parameter's value as the next boot reads it: the defaults, and the file on top."""
    values = {name: float(value) for name, value in PARAMETERS.defaults().items()}
    if path.exists():
        for entry in read_parm(path):
            values[entry.name] = float32(entry.value)
    return values


def _check_parameters(cycle: Cycle, before: dict[str, float], after: dict[str, float]) -> None:
    sent: dict[str, list[float]] = {}
    for name, value in cycle.sets:
        sent.setdefault(name, []).append(value)
    for name, value in after.items():
        values = sent.get(name, [])
        echoed = [v for v in cycle.echoed.get(name, []) if v in values]
        if echoed:
            # Written in order: at least the newest echoed value, or one sent after it.
            allowed = values[max(values.index(v) for v in echoed) :]
        else:
            allowed = [before[name], *values]
        assert value in allowed, (
            f"{cycle.describe()}: {name} = {value} after the kill; before {before[name]}, "
            f"sent {values}, echoed {cycle.echoed.get(name, [])}: allowed {allowed}"
        )


def _check_mission(cycle: Cycle, before: list[MissionItem], path: Path) -> list[MissionItem]:
    items, warning = load_mission(path)
    assert warning is None, f"{cycle.describe()}: the mission file cannot be read: {warning}"
    stored = [_wire(item) for item in items]
    old = [_wire(item) for item in before]
    new = None if cycle.upload is None else [_wire(item) for item in cycle.upload]
    if cycle.mission_ack == mavlink.MAV_MISSION_ACCEPTED:
        assert stored == new, (
            f"{cycle.describe()}: the upload was acknowledged ACCEPTED, the file holds "
            f"{len(stored)} items, not the {len(cycle.upload or [])} uploaded"
        )
    else:
        assert cycle.mission_ack is None, (
            f"{cycle.describe()}: the upload ended in MISSION_ACK {cycle.mission_ack}"
        )
        assert stored in (old, new), (
            f"{cycle.describe()}: the file holds {len(stored)} items, neither the old mission "
            f"({len(old)}) nor the uploaded one ({len(new or [])}) whole"
        )
    return items


@dataclass
class LogBook:
    """Every log closed so far (by a disarming or a kill): number -> SHA-256 of its bytes."""

    closed: dict[int, str] = field(default_factory=dict)
    torn: list[int] = field(default_factory=list)
    """Torn-tail sizes of the logs a kill cut, one per cycle."""


@dataclass
class Tally:
    """Where the kills landed: how much of each cycle's work the ground station saw answered."""

    acked: int = 0
    cut: int = 0
    echoed_all: int = 0
    echoed_part: int = 0
    echoed_none: int = 0

    def add(self, cycle: Cycle) -> None:
        if cycle.upload is not None:
            if cycle.mission_ack == mavlink.MAV_MISSION_ACCEPTED:
                self.acked += 1
            else:
                self.cut += 1
        if cycle.sets:
            echoed = sum(value in cycle.echoed.get(name, []) for name, value in cycle.sets)
            if echoed == len(cycle.sets):
                self.echoed_all += 1
            elif echoed:
                self.echoed_part += 1
            else:
                self.echoed_none += 1


def _check_logs(cycle: Cycle, directory: Path, book: LogBook) -> None:
    last = int((directory / LASTLOG).read_text())
    numbers = sorted(int(p.stem) for p in directory.glob("*.BIN"))
    # A kill between a log's creation and LASTLOG's update leaves LASTLOG one behind; the
    # file itself keeps the number taken.
    assert numbers and numbers[-1] - 1 <= last <= numbers[-1], (
        f"{cycle.describe()}: LASTLOG.TXT says {last}, the logs are {numbers[-3:]}"
    )
    new = [number for number in numbers if number not in book.closed]
    assert new and min(new) > max(book.closed, default=0), (
        f"{cycle.describe()}: this boot's logs {new} reuse a number of {sorted(book.closed)}"
    )
    for number, digest in book.closed.items():
        data = (directory / f"{number:08d}.BIN").read_bytes()
        assert hashlib.sha256(data).hexdigest() == digest, (
            f"{cycle.describe()}: log {number}, closed in an earlier cycle, changed"
        )
    newest_us = 0
    for number in numbers:
        if number in book.closed:
            continue
        data = (directory / f"{number:08d}.BIN").read_bytes()
        log = read_log(data)  # raises on damage anywhere but a torn tail
        assert log.valid_bytes + log.torn_tail_bytes == len(data)
        # A kill right after the log was created leaves it empty, or cut inside its first
        # record; whatever was written starts with the preamble.
        assert log.valid_bytes == 0 or (log.messages[0].name == "FMT" and log.named("HDR")), (
            f"{cycle.describe()}: log {number} ({len(data)} bytes) lacks its preamble"
        )
        if number == numbers[-1]:
            book.torn.append(log.torn_tail_bytes)
        stamps = [int(m["TimeUS"]) for m in log.messages if "TimeUS" in m.values]
        newest_us = max([newest_us, *stamps])
        book.closed[number] = hashlib.sha256(data).hexdigest()
    if cycle.realtime:  # vehicle time is wall time, in which the logger's loss bound is
        assert newest_us >= cycle.seen_vehicle_us - KILL_LOSS_US, (
            f"{cycle.describe()}: this boot's logs end at {newest_us} µs, the vehicle was "
            f"seen at {cycle.seen_vehicle_us} µs"
        )


def _leftovers(folder: Path, running_pid: int) -> list[str]:
    """Temporary files of atomic writes (``.NAME.PID.*.tmp``) in ``folder`` that a writer
    other than the running vehicle left: the running one's may be there for the moment its
    write takes (its boot log's LASTLOG.TXT update, an fsync that a loaded disk makes slow)."""
    return sorted(
        p.name
        for p in folder.iterdir()
        if p.name.startswith(".")
        and p.name.endswith(TEMPORARY_SUFFIXES)
        and f".{running_pid}." not in p.name
    )


def _check_vehicle(
    gcs: Gcs, previous: Cycle | None, parameters: dict[str, float], mission: list[MissionItem]
) -> None:
    """The (re)started vehicle serves what the files hold: it started."""
    after = previous.describe() if previous is not None else "the first start"
    table = gcs.table()
    for name in TUNABLE:
        assert table[name] == parameters[name], (
            f"after {after}: the vehicle says {name} = {table[name]}, the file {parameters[name]}"
        )
    downloaded = gcs.download()
    served = [_wire(item) for item in mission[1:]]
    got = [
        (m.command, PLAIN_FRAMES.get(m.frame, m.frame), m.param1, m.param2, m.param3,
         m.param4, m.x, m.y, m.z)
        for m in downloaded[1:]
    ]  # fmt: skip
    assert len(downloaded) == len(mission) and got == served, (
        f"after {after}: the vehicle serves {len(downloaded)} items, the file holds {len(mission)}"
    )


def _draw(rng: random.Random, number: int) -> Cycle:
    realtime = rng.random() < 0.7
    cycle = Cycle(number, realtime, armed=realtime and rng.random() < 0.4)
    work = rng.choice(("sets", "upload", "both"))
    if work in ("sets", "both"):
        for _ in range(rng.randint(3, 30)):
            name = rng.choice(list(TUNABLE))
            used = {value for other, value in cycle.sets if other == name}
            while (value := _exact(rng, *TUNABLE[name])) in used:
                pass
            cycle.sets.append((name, value))
    if work in ("upload", "both"):
        cycle.upload = _mission(rng, number)
    cycle.delay_s = rng.uniform(0.0, 0.25)
    cycle.after_ack = cycle.upload is not None and number % 4 == 0
    if cycle.upload is not None and number % 4 == 2:
        cycle.cut_at = rng.randrange(len(cycle.upload))
    return cycle


def test_sigkill_at_random_moments_loses_nothing_acknowledged(tmp_path: Path) -> None:
    rng = random.Random(SEED)
    params_file = tmp_path / "vehicle.parm"
    mission_file = tmp_path / "mission-1.json"
    log_dir = tmp_path / "vehicle-logs"  # firmware_sim.testing: <params stem>-logs
    parameters = _file_parameters(params_file)
    mission: list[MissionItem] = []
    book = LogBook()
    tally = Tally()
    ports: tuple[int, int, int] | None = None
    previous: Cycle | None = None
    started = time.monotonic()
    for number in range(CYCLES):
        cycle = _draw(rng, number)
        arguments = [] if cycle.realtime else ["--lockstep"]
        vehicle = launch_vehicle(params_file, arguments, ports=ports)
        ports = (vehicle.tcp_port, vehicle.udp_port, int(vehicle.zenoh_listen.rsplit(":", 1)[1]))
        gcs = Gcs(vehicle, vehicle.tcp_url, bound_s=BOUND_S, standby=None)
        try:
            _check_vehicle(gcs, previous, parameters, mission)
            left = _leftovers(tmp_path, vehicle.process.pid) + _leftovers(
                log_dir, vehicle.process.pid
            )
            assert left == [], (
                f"after {previous.describe() if previous else 'the first start'}: temporary "
                f"files of killed writers left: {left}"
            )
            if cycle.armed:  # the ACKs are enough: a heartbeat saying so comes once a second
                gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_DO_SET_MODE,
                           mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)  # fmt: skip
                gcs.arm()
            _work(gcs, cycle, vehicle)
        finally:
            gcs.close()
            vehicle.stop()
        assert vehicle.process.returncode == -signal.SIGKILL, (
            f"{cycle.describe()}: the vehicle ended with {vehicle.process.returncode} before "
            f"the kill; log:\n{vehicle.log_path.read_text()[-2000:]}"
        )
        after = _file_parameters(params_file)
        _check_parameters(cycle, parameters, after)
        parameters = after
        mission = _check_mission(cycle, mission, mission_file)
        _check_logs(cycle, log_dir, book)
        tally.add(cycle)
        previous = cycle
    vehicle = launch_vehicle(params_file, [], ports=ports)
    gcs = Gcs(vehicle, vehicle.tcp_url, bound_s=BOUND_S, standby=None)
    try:
        _check_vehicle(gcs, previous, parameters, mission)
    finally:
        gcs.close()
        vehicle.stop()
    wall_s = time.monotonic() - started
    torn = [size for size in book.torn if size]
    print(
        f"{CYCLES} kill cycles in {wall_s:.1f} s wall: uploads acknowledged {tally.acked}, "
        f"cut {tally.cut}; bursts wholly echoed {tally.echoed_all}, partly {tally.echoed_part}, "
        f"not at all {tally.echoed_none}; {len(book.closed)} logs, {len(torn)} with a torn "
        f"tail ({', '.join(map(str, torn)) or 'none'} bytes)"
    )
    # The kills must land inside the work, not only after it: else the matrix proves little.
    assert tally.acked >= 3 and tally.cut >= 3, f"uploads: {tally}"
    assert tally.echoed_part >= 3 and tally.echoed_all >= 3, f"PARAM_SET bursts: {tally}"
