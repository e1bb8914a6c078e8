"""Fuzz campaign: a million valid-CRC MAVLink 2 frames with mutated fields at a running vehicle,
over UDP and TCP, checking every 10 000 frames that it is still what it was.

What is sent (seeded, reproducible):

- for every message type the vehicle handles (the ``handle_<name>`` methods of its services),
  more often than anything else, and for a fixed sample of the dialect's other types: each
  field drawn from its type's edge values or at random (floats: NaN, ±Inf, ±0, denormals,
  float32 extremes; integers: their whole range with both ends; char arrays: without NUL,
  non-ASCII, empty), addressed to this vehicle (or broadcast) most of the time;
- command ids the vehicle supports with such parameters; mission, parameter and log protocol
  messages in any order with absurd counts, sequence numbers and offsets;
- payloads truncated at random (MAVLink 2 receivers zero-fill them, so the CRC stays valid);
- a share of byte-level mutations of those frames (flipped bits, cut or spliced frames), which
  the vehicle must drop as bad CRC or garbage.

A campaign must not change the vehicle by accident, or its invariants could not be checked: the
requests a ground station uses to change it are sent by the fuzzer only in forms the vehicle
refuses (:func:`defang`: no existing parameter name in a random PARAM_SET, no arm, reboot or
parameter reset, no mission clear and no upload that can complete, no fault injection), and
the valid changes it does make are the tracked PARAM_SETs it mixes in.

What is checked, on a second, clean link (TCP) read by its own thread: the process is alive;
no gap between the vehicle's heartbeats over 2 s; ``time_boot_ms`` follows the wall clock (the
loop ticks at rate: realtime vehicle); resident memory within +50 MB of the start; at the end,
the parameter table equals the start's plus the tracked sets, the mission is unchanged, the
vehicle is disarmed. It prints the frames sent per second.

    .venv/bin/python -m benchmarks.fuzz_campaign [--frames 1000000] [--seed 1]

``tests/protocol/test_fuzz_campaign.py`` runs 20 000 frames of it in the suite.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import random
import re
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks._firmware_run import resident_mb
from firmware_sim.mavlink.commands import CommandService
from firmware_sim.mavlink.link import pack_frame
from firmware_sim.mavlink.logs import LogService
from firmware_sim.mavlink.missions import MissionProtocol
from firmware_sim.mavlink.params import ParameterService
from firmware_sim.mavlink.server import MavlinkServer
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.testing import VehicleProcess, launch_vehicle

CHECK_EVERY = 10_000
HEARTBEAT_GAP_LIMIT_S = 2.0
RSS_GROWTH_LIMIT_MB = 50.0
TIME_RATE_FLOOR = 0.9
"""Vehicle seconds per wall second the loop must keep over a check interval (realtime)."""
TRACKED_SET_EVERY = 5_000
TRACKED_PARAMETER = "WPNAV_SPEED"
TRACKED_VALUES = (1.5, 2.5)
VEHICLE_SYSTEM = 1
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
FUZZ_SYSTEM, FUZZ_COMPONENT = 250, 190
CHECKER_SYSTEM = 251
BOUND_S = 60.0

FLOAT32_EDGES = (
    math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-45, -1e-45, 1.1754942e-38, 3.4028235e38,
    -3.4028235e38, 1.0, -1.0, 0.5, 2.0, 65535.0, 65536.0, 2147483648.0, -2147483649.0, 1e20,
)  # fmt: skip
FLOAT64_EDGES = (*FLOAT32_EDGES, 5e-324, 1.7976931348623157e308, -1.7976931348623157e308)
INT_RANGES = {
    "b": (-(2**7), 2**7 - 1), "B": (0, 2**8 - 1), "h": (-(2**15), 2**15 - 1),
    "H": (0, 2**16 - 1), "i": (-(2**31), 2**31 - 1), "I": (0, 2**32 - 1),
    "q": (-(2**63), 2**63 - 1), "Q": (0, 2**64 - 1),
}  # fmt: skip
FORMAT_ITEM = re.compile(r"(\d*)([a-zA-Z?])")


def handled_types() -> list[str]:
    """Names of the messages the vehicle's MAVLink services handle (``handle_<name>``)."""
    services = (MavlinkServer, ParameterService, MissionProtocol, CommandService, LogService)
    names = {
        attribute[len("handle_") :].upper()
        for service in services
        for attribute in dir(service)
        if attribute.startswith("handle_")
    }
    return sorted(names)


def supported_commands() -> list[int]:
    """Command ids the vehicle's command service has a handler for."""
    return sorted(CommandService.COMMANDS)


def message_classes() -> dict[str, type[Any]]:
    """Message class by name, for every message of the dialect."""
    return {cls.msgname: cls for cls in mavlink.mavlink_map.values()}


# --- frames ---------------------------------------------------------------------------------


def defang(name: str, values: dict[str, Any], rng: random.Random) -> None:
    """Turn a random message the vehicle would obey into one it refuses (module docstring)."""
    if name == "PARAM_SET":
        while values["param_id"].split(b"\0", 1)[0].decode("latin-1") in PARAMETERS:
            values["param_id"] = bytes(rng.randrange(1, 256) for _ in range(16))
    elif name in ("COMMAND_LONG", "COMMAND_INT"):
        command, first = values["command"], values["param1"]
        whole = round(first) if math.isfinite(first) else None
        obeyed = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: first == 1.0,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: whole in (1, 3),
            mavlink.MAV_CMD_PREFLIGHT_STORAGE: whole == 2,  # reset to defaults
            mavlink.MAV_CMD_INJECT_FAILURE: whole == mavlink.FAILURE_UNIT_SYSTEM_MOTOR,
        }
        if obeyed.get(command, False):
            values["param1"] = 7.0  # not an action of any of them
    elif name == "MISSION_CLEAR_ALL":
        values["mission_type"] = mavlink.MAV_MISSION_TYPE_FENCE  # unsupported: refused
    elif name == "MISSION_COUNT" and values["count"] == 0:
        values["count"] = 2  # 0 would clear the mission
    elif name in ("MISSION_ITEM", "MISSION_ITEM_INT") and values["seq"] == 0:
        values["seq"] = 1  # an upload never gets its item 0, so never completes


@dataclass
class FrameFactory:
    """Seeded frames of the campaign (see the module docstring)."""

    rng: random.Random
    handled: list[str]
    others: list[str]
    commands: list[int]
    classes: dict[str, type[Any]] = field(default_factory=message_classes)
    sequence: int = 0

    def value(self, code: str, field_name: str) -> Any:
        rng = self.rng
        if code in "fd":
            if rng.random() < 0.6:
                return rng.choice(FLOAT32_EDGES if code == "f" else FLOAT64_EDGES)
            return rng.uniform(-1e6, 1e6) * 10.0 ** rng.randint(-6, 6 if code == "f" else 30)
        if field_name == "target_system":
            return rng.choice((VEHICLE_SYSTEM,) * 3 + (0, rng.randrange(256)))
        if field_name == "command" and code == "H" and rng.random() < 0.8:
            return rng.choice(self.commands)
        low, high = INT_RANGES[code]
        if rng.random() < 0.5:
            return rng.choice((low, high, 0, 1, min(high, 2), max(low, -1)))
        return rng.randint(low, high)

    def text(self, length: int) -> bytes:
        rng = self.rng
        kind = rng.randrange(4)
        if kind == 0:  # printable, no NUL, full length
            return bytes(rng.randrange(33, 127) for _ in range(length))
        if kind == 1:  # non-ASCII
            return bytes(rng.randrange(128, 256) for _ in range(length))
        if kind == 2:  # empty
            return b"\0" * length
        return bytes(rng.randrange(256) for _ in range(length))

    def payload(self, name: str) -> tuple[type[Any], bytes]:
        cls = self.classes[name]
        values: dict[str, Any] = {}
        packed: list[Any] = []
        items = FORMAT_ITEM.findall(cls.unpacker.format.lstrip("<"))
        for field_name, (count, code) in zip(cls.ordered_fieldnames, items, strict=True):
            if code == "s":
                values[field_name] = self.text(int(count or 1))
            elif count:
                values[field_name] = [self.value(code, field_name) for _ in range(int(count))]
            else:
                values[field_name] = self.value(code, field_name)
        defang(name, values, self.rng)
        for field_name in cls.ordered_fieldnames:
            value = values[field_name]
            packed.extend(value if isinstance(value, list) else [value])
        return cls, cls.unpacker.pack(*packed)

    def frame(self) -> bytes:
        """One frame: valid CRC (truncated or not), or a byte-level mutation of one."""
        rng = self.rng
        pool = self.handled if rng.random() < 0.8 else self.others
        cls, payload = self.payload(rng.choice(pool))
        if rng.random() < 0.2:
            payload = payload[: rng.randint(1, len(payload))]
        self.sequence = (self.sequence + 1) % 256
        frame = pack_frame(cls.id, cls.crc_extra, payload, self.sequence, FUZZ_SYSTEM,
                           FUZZ_COMPONENT, 2)  # fmt: skip
        if rng.random() < 0.1:
            frame = self.mutate(frame)
        return frame

    def mutate(self, frame: bytes) -> bytes:
        rng = self.rng
        raw = bytearray(frame)
        kind = rng.randrange(3)
        if kind == 0:
            for _ in range(rng.randint(1, 4)):
                raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
            return bytes(raw)
        if kind == 1:
            return bytes(raw[: rng.randrange(1, len(raw))])
        return bytes(raw[: rng.randrange(len(raw))]) + bytes(raw[rng.randrange(len(raw)) :])


# --- the clean link ---------------------------------------------------------------------------


class Checker:
    """A ground station on its own TCP link, read by a thread that timestamps what arrives."""

    def __init__(self, url: str) -> None:
        deadline = time.monotonic() + BOUND_S
        while True:
            try:
                self.connection: Any = mavutil.mavlink_connection(
                    url, source_system=CHECKER_SYSTEM, dialect="ardupilotmega", retries=0
                )
                break
            except ConnectionRefusedError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)  # the vehicle opens its listener after its imports
        self.lock = threading.Lock()
        self.heartbeats: list[float] = []
        self.armed = False
        self.boot_ms: list[tuple[float, int]] = []
        self.replies: list[Any] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="checker", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        beat_at = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - beat_at > 0.5:
                self.connection.mav.heartbeat_send(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                )
                beat_at = now
            message = self.connection.recv_match(blocking=True, timeout=0.05)
            if message is None or message.get_srcSystem() != VEHICLE_SYSTEM:
                continue
            kind = message.get_type()
            with self.lock:
                if kind == "HEARTBEAT" and message.get_srcComponent() == 1:
                    self.heartbeats.append(time.monotonic())
                    self.armed = bool(message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                elif kind == "ATTITUDE":
                    self.boot_ms.append((time.monotonic(), int(message.time_boot_ms)))
                elif kind in ("PARAM_VALUE", "MISSION_COUNT", "MISSION_ITEM_INT"):
                    self.replies.append(message)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.connection.close()

    def _await(self, send: Callable[[], None], done: Callable[[list[Any]], bool]) -> list[Any]:
        with self.lock:
            self.replies.clear()
        deadline = time.monotonic() + BOUND_S
        resend = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() > resend:
                send()
                resend = time.monotonic() + 2.0
            with self.lock:
                if done(self.replies):
                    return list(self.replies)
            time.sleep(0.01)  # the reader thread collects; this only polls its list
        raise SystemExit("the vehicle did not answer the checker within the bound")

    def parameters(self) -> dict[str, float]:
        mav = self.connection.mav

        def complete(replies: list[Any]) -> bool:
            seen = {m.param_index for m in replies if m.get_type() == "PARAM_VALUE"}
            return bool(replies) and len(seen) >= len(PARAMETERS)

        replies = self._await(lambda: mav.param_request_list_send(VEHICLE_SYSTEM, 1), complete)
        values = (m for m in replies if m.get_type() == "PARAM_VALUE")
        return {str(m.param_id): float(m.param_value) for m in values}

    def mission(self) -> list[tuple[Any, ...]]:
        mav = self.connection.mav
        replies = self._await(
            lambda: mav.mission_request_list_send(VEHICLE_SYSTEM, 1),
            lambda found: any(m.get_type() == "MISSION_COUNT" for m in found),
        )
        count = next(m.count for m in replies if m.get_type() == "MISSION_COUNT")
        items = []
        for seq in range(count):

            def item_of(found: list[Any], seq: int = seq) -> Any:
                return next(
                    (m for m in found if m.get_type() == "MISSION_ITEM_INT" and m.seq == seq), None
                )

            def ask(seq: int = seq) -> None:
                mav.mission_request_int_send(VEHICLE_SYSTEM, 1, seq)

            answer = self._await(ask, lambda found: item_of(found) is not None)
            item = item_of(answer)
            items.append((item.seq, item.frame, item.command, item.x, item.y, item.z))
        mav.mission_ack_send(VEHICLE_SYSTEM, 1, mavlink.MAV_MISSION_ACCEPTED)
        return items


@dataclass
class Report:
    frames: int
    seconds: float
    problems: list[str]
    max_heartbeat_gap_s: float
    min_time_rate: float
    rss_growth_mb: float

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds


def run_campaign(vehicle: VehicleProcess, frames: int, seed: int) -> Report:
    """Fuzz ``vehicle`` (realtime, disarmed, on loopback) with ``frames`` frames; the report
    lists every invariant that broke."""
    rng = random.Random(seed)
    handled = handled_types()
    others = sorted(set(message_classes()) - set(handled))
    sample = random.Random(seed).sample(others, 30)
    factory = FrameFactory(rng, handled, sample, supported_commands())
    checker = Checker(vehicle.tcp_url)
    problems: list[str] = []
    tcp = socket.create_connection(("127.0.0.1", vehicle.tcp_port))
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for fuzz in (tcp, udp):
        fuzz.setblocking(False)
    try:
        while not checker.heartbeats:
            time.sleep(0.05)  # waiting for the checker thread's first heartbeat
        parameters = checker.parameters()
        mission = checker.mission()
        expected = dict(parameters)
        rss_start = resident_mb(vehicle.process.pid)
        started = time.monotonic()
        last_check: tuple[float, int | None] = (started, None)
        rates: list[float] = []
        tracked = 0
        for sent in range(1, frames + 1):
            frame = factory.frame()
            over_udp = (sent // CHECK_EVERY) % 2 == 1
            _send(udp if over_udp else tcp, frame, vehicle.udp_port, over_udp)
            if sent % TRACKED_SET_EVERY == 0:
                value = TRACKED_VALUES[tracked % 2]
                tracked += 1
                message = mavlink.MAVLink_param_set_message(
                    VEHICLE_SYSTEM, 1, TRACKED_PARAMETER.encode(), value, REAL32
                )
                checker.connection.mav.send(message)
                expected[TRACKED_PARAMETER] = value
            if sent % CHECK_EVERY == 0 or sent == frames:
                _drain(tcp, udp)
                last_check, rate = _check(vehicle, checker, last_check, problems, rss_start)
                if rate is not None:
                    rates.append(rate)
        seconds = time.monotonic() - started
        time.sleep(0.5)  # the last tracked set's echo; then the table is compared
        final = checker.parameters()
        changed = {n: (expected.get(n), v) for n, v in final.items() if expected.get(n) != v}
        if changed:
            problems.append(f"parameters changed beyond the tracked sets: {changed}")
        if checker.mission() != mission:
            problems.append("the mission changed")
        if checker.armed:
            problems.append("the vehicle is armed")
        with checker.lock:
            beats = list(checker.heartbeats)
        gaps = [b - a for a, b in itertools.pairwise(beats)]
        gap = max(gaps, default=math.inf)
        rss_growth = resident_mb(vehicle.process.pid) - rss_start
        return Report(frames, seconds, problems, gap, min(rates, default=math.nan), rss_growth)
    finally:
        tcp.close()
        udp.close()
        checker.close()


def _send(sock: socket.socket, frame: bytes, udp_port: int, over_udp: bool) -> None:
    if over_udp:
        while True:
            try:
                sock.sendto(frame, ("127.0.0.1", udp_port))
                return
            except BlockingIOError:
                time.sleep(0.0005)  # the kernel's send buffer is full: let the vehicle read
    view = memoryview(frame)
    while view:
        try:
            view = view[sock.send(view) :]
        except BlockingIOError:
            _drain(sock)
            time.sleep(0.0005)  # back-pressure: the vehicle reads at its own pace


def _drain(*sockets: socket.socket) -> None:
    for sock in sockets:
        try:
            while sock.recv(65536):
                pass
        except (BlockingIOError, OSError):
            pass


def _check(
    vehicle: VehicleProcess,
    checker: Checker,
    last: tuple[float, int | None],
    problems: list[str],
    rss_start: float,
) -> tuple[tuple[float, int | None], float | None]:
    now = time.monotonic()
    if vehicle.process.poll() is not None:
        raise SystemExit(f"the vehicle exited with {vehicle.process.returncode}")
    with checker.lock:
        beats = list(checker.heartbeats)
        boot = checker.boot_ms[-1] if checker.boot_ms else None
    gaps = [b - a for a, b in itertools.pairwise(beats)] + [now - beats[-1]]
    if max(gaps) > HEARTBEAT_GAP_LIMIT_S:
        problems.append(f"heartbeat gap {max(gaps):.2f} s")
    growth = resident_mb(vehicle.process.pid) - rss_start
    if growth > RSS_GROWTH_LIMIT_MB:
        problems.append(f"resident memory grew {growth:.1f} MB")
    rate = None
    if boot is not None and last[1] is not None and boot[0] > last[0]:
        rate = (boot[1] - last[1]) / 1e3 / (boot[0] - last[0])
        if rate < TIME_RATE_FLOOR:
            problems.append(f"vehicle time advanced at {rate:.2f}x the wall clock")
    return ((boot[0], boot[1]) if boot is not None else (now, None)), rate


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as folder:
        vehicle = launch_vehicle(Path(folder) / "vehicle.parm", [])
        try:
            report = run_campaign(vehicle, args.frames, args.seed)
        finally:
            vehicle.stop()
    print(
        f"{report.frames} frames in {report.seconds:.1f} s: {report.frames_per_s:.0f} frames/s; "
        f"process alive; max heartbeat gap {report.max_heartbeat_gap_s:.2f} s (≤ "
        f"{HEARTBEAT_GAP_LIMIT_S:g}); slowest vehicle time rate {report.min_time_rate:.2f}x "
        f"(≥ {TIME_RATE_FLOOR}); resident memory {report.rss_growth_mb:+.1f} MB (≤ "
        f"+{RSS_GROWTH_LIMIT_MB:g})"
    )
    for problem in report.problems:
        print(f"PROBLEM: {problem}")
    print("invariants: " + ("all held" if not report.problems else f"{len(report.problems)} broke"))
    return 0 if not report.problems else 1


if __name__ == "__main__":
    sys.exit(main())
