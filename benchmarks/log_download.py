"""Onboard-log download throughput on loopback: our ``gcs logs pull``, MAVSDK's LogFiles and
MAVProxy's ``log download`` of the same log, over TCP and UDP, against a floor measured in the
same run.

Setup (stated, not flown): a valid DataFlash log (``firmware_sim.wire.dataflash``: the
preamble, a header, then per-tick EUL, TRK, MOT and CTL records of a synthetic helix; 10 MB
unless ``--size-mb``) is placed as ``00000001.BIN`` in the log directory of a realtime vehicle
(400 Hz, idle on the ground) before it starts; flying lockstep long enough would give the same
file size, slower. The vehicle serves MAVLink on TCP and UDP loopback ports. Each client
downloads it ``--runs`` times (a fresh process, so a fresh peer of the vehicle, each time);
the median and every run are printed.

Measured, each download checked byte-identical to the file:

- ``gcs logs pull 1`` over TCP and over UDP (its own figure: bytes over the seconds from the
  first request to the last byte, as it prints them);
- MAVSDK (the 4.x native binding, in a process of its own) over UDP: the seconds from
  ``download_log_file_async`` to its SUCCESS;
- MAVProxy ``log download 1`` over TCP and over UDP, with only its ``log`` module and with its
  default modules (the seconds it prints when it finishes, and its retries: the
  LOG_REQUEST_DATA it sent after the first); with the default modules the download starts
  once MAVProxy has its parameters, as a user's would;
- the vehicle's own send rate, to a bare TCP reader that parses nothing: the ceiling the
  vehicle sets, so that a figure below the goal can be told apart from a slow ground station;
- MAVProxy against the **ideal vehicle** (``ideal-mavproxy-tcp-log``, ``-default``): a process
  that answers from memory and never makes MAVProxy wait (:func:`ideal_vehicle`), so MAVProxy's
  rate against it is what MAVProxy itself takes in with those modules, on this machine, now: the
  ceiling no vehicle can beat, over TCP and (doing the same work per frame) over UDP. Each
  MAVProxy figure is printed as a fraction of it, and a goal above it is reported out of any
  vehicle's reach.

Floor: raw loopback UDP throughput of the same LOG_DATA frames (MAVLink 2, 90 data bytes,
packed once, one frame a datagram) from a bare sender process to a bare receiver, counting
data bytes: what a Python socket pair moves with no protocol work at all. Goals: ``gcs logs
pull`` ≥ 1 MB/s; MAVProxy over UDP ≥ 0.3 MB/s, over TCP with its default modules ≥ 1 MB/s.

With ``--signing``, the ``gcs`` downloads are run again after ``gcs signing setup`` (MAVLink 2
signing on: the vehicle signs every LOG_DATA, the client checks every one), printed as
``gcs-tcp+signing`` and ``gcs-udp+signing`` beside the figures with signing off, same run.

    .venv/bin/python -m benchmarks.log_download [--size-mb 10] [--runs 3] [--clients a,b]
        [--vehicle-log FILE] [--signing]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks._firmware_run import firmware_command
from firmware_sim.wire import dataflash

MB = 1e6
GOALS = {
    "gcs-tcp": 1.0,
    "gcs-udp": 1.0,
    "mavproxy-udp-log": 0.3,
    "mavproxy-udp-default": 0.3,
    "mavproxy-tcp-default": 1.0,
}
"""MB/s each client should reach (issue 12): ours ≥ 1, MAVProxy over UDP ≥ 0.3, over TCP with
its default modules ≥ 1."""
BOUND_S = 300.0
"""Wall-clock bound of any one step (a broken build, not a speed limit)."""
MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
GCS_LINE = re.compile(r"log 1: (?P<size>\d+) bytes to .* in (?P<seconds>[\d.]+) s")
MAVPROXY_DONE = re.compile(
    r"Finished downloading .* \((?P<size>\d+) bytes (?P<seconds>[\d.]+) seconds, .* "
    r"(?P<retries>\d+) retries\)"
)
MAVPROXY_STATUS = (
    r"Downloading .* - (?P<bytes>\d+)/(?P<size>\d+) bytes [\d.]+% (?P<speed>[\d.]+) kbyte/s "
    r"\((?P<retries>\d+) retries"
)
DOWNLOAD_BOUND_S = 300.0
"""A MAVProxy download still running after this long is cut, and its rate so far printed."""
LOG_DATA_ID = mavlink.MAVLINK_MSG_ID_LOG_DATA


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def synthetic_log(size: int) -> bytes:
    """A valid DataFlash log of at least ``size`` bytes: a helix flown at 400 Hz."""
    parts = [dataflash.preamble(0), dataflash.encode("HDR", 0, "bench", "0" * 16, 0, 1, 400,
                                                        1200, 1)]  # fmt: skip
    total = sum(len(p) for p in parts)
    tick = 0
    while total < size:
        t = tick / 400.0
        us = tick * 2500
        x, y, z = 10 * math.cos(0.1 * t) + 10, 10 * math.sin(0.1 * t) + 10, 0.1 * t
        velocity = (-math.sin(0.1 * t), math.cos(0.1 * t), 0.1)
        records = (
            dataflash.encode("EUL", us, 0.01, -0.01, 0.0, 0.01, -0.01, 0.0, 0.0, 0.0, 0.0),
            dataflash.encode("TRK", us, x, y, z, x, y, z, *velocity, *velocity),
            dataflash.encode("MOT", us, *([212.0] * 8), 0.0),
            dataflash.encode("CTL", us, 9.8, 0.0, 0.0, 0.0, 9.8, 0.0, 0.0, 0.0),
        )
        parts.extend(records)
        total += sum(len(r) for r in records)
        tick += 1
    return b"".join(parts)


def log_data_frames(data: bytes) -> list[bytes]:
    codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    for offset in range(0, len(data), 90):
        chunk = data[offset : offset + 90]
        message = mavlink.MAVLink_log_data_message(1, offset, len(chunk), list(chunk.ljust(90)))
        frames.append(bytes(message.pack(codec)))
    return frames


def floor_sender(port: int, size: int) -> None:
    """The floor's bare sender (run in a process of its own): every frame once, as fast as
    the socket takes them."""
    frames = log_data_frames(bytes(size))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        sender.connect(("127.0.0.1", port))
        for frame in frames:
            while True:
                try:
                    sender.send(frame)
                    break
                except (BlockingIOError, ConnectionRefusedError):
                    continue


def floor_mb_s(size: int) -> tuple[float, float]:
    """MB/s of LOG_DATA data bytes a bare UDP pair moves on loopback, and the fraction lost."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as receiver:
        receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        receiver.bind(("127.0.0.1", 0))
        port = receiver.getsockname()[1]
        sender = subprocess.Popen(
            [sys.executable, "-m", "benchmarks.log_download", "--floor-sender", str(port),
             "--size-mb", str(size / MB)],
            env={**os.environ, "PYTHONPATH": os.environ.get("PYTHONPATH", "")},
        )  # fmt: skip
        expected = math.ceil(size / 90)
        received = 0
        receiver.settimeout(30.0)  # the sender's start-up (packing the frames) first
        buffer = bytearray(512)
        started = 0.0
        last = 0.0
        try:
            while received < expected:
                receiver.recv_into(buffer)
                last = time.perf_counter()
                if received == 0:
                    started = last
                    receiver.settimeout(1.0)
                received += 1
        except TimeoutError:
            pass
        sender.wait(BOUND_S)
    seconds = last - started
    return (received - 1) * 90 / seconds / MB, 1 - received / expected


def vehicle_send_rate(port: int, size: int) -> float:
    """MB/s of log data the vehicle sends to a bare TCP reader: it walks the frames by their
    length bytes and adds up LOG_DATA ``count`` fields, with no CRC, no decode, no file: the
    ceiling the vehicle sets for any ground station."""
    codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with socket.create_connection(("127.0.0.1", port), timeout=BOUND_S) as reader:
        reader.sendall(bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(codec)))
        request = mavlink.MAVLink_log_request_data_message(1, 1, 1, 0, size)
        began = time.perf_counter()
        reader.sendall(bytes(request.pack(codec)))
        pending = bytearray()
        data_bytes = 0
        while data_bytes < size:
            chunk = reader.recv(1 << 20)
            if not chunk:
                raise RuntimeError("the vehicle closed the connection")
            pending += chunk
            position = 0
            while len(pending) - position >= 12:
                if pending[position] != 0xFD:
                    raise RuntimeError(f"not a MAVLink 2 frame at {position}: a desynced stream")
                frame = 12 + pending[position + 1] + (13 if pending[position + 2] & 1 else 0)
                if len(pending) - position < frame:
                    break
                message_id = int.from_bytes(pending[position + 7 : position + 10], "little")
                if message_id == LOG_DATA_ID and frame > 16:
                    data_bytes += pending[position + 16]  # payload byte 6: count
                position += frame
            del pending[:position]
        return data_bytes / (time.perf_counter() - began) / MB


@dataclass
class Result:
    """One download: its MB/s (as the client measures it) and what to print beside it."""

    mb_s: float
    note: str
    finished: bool = True
    """False: a MAVProxy download cut at the bound; ``mb_s`` is its rate so far."""


SIGNING_PASSPHRASE = "benchmark"


def run_gcs(url: str, out: Path, cwd: Path, signing: bool = False) -> Result:
    """``gcs logs pull 1`` (signing with the benchmark's key if ``signing``): its own MB/s;
    the command's wall time and output line beside."""
    began = time.perf_counter()
    key = ["--passphrase", SIGNING_PASSPHRASE] if signing else []
    result = subprocess.run(
        [sys.executable, "-m", "gcs_tools.cli", "--tlog", "none", "--connect", url, *key,
         "--timeout", "30", "logs", "pull", "1", "--out", str(out)],
        capture_output=True, text=True, timeout=BOUND_S, cwd=cwd, check=False,
    )  # fmt: skip
    wall = time.perf_counter() - began
    match = GCS_LINE.search(result.stdout)
    if result.returncode != 0 or match is None:
        raise RuntimeError(f"gcs logs pull failed ({result.returncode}): {result.stderr}")
    rate = int(match["size"]) / float(match["seconds"]) / MB
    return Result(rate, f"command wall time {wall:.2f} s")


def mavsdk_client(port: int, out: Path) -> None:
    """The MAVSDK download (run in a process of its own): prints the seconds it took."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.log_files import LogFiles, LogFilesResult

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
    system = sdk.first_autopilot(60.0)
    if system is None:
        raise RuntimeError("MAVSDK found no autopilot")
    log_files = LogFiles(system)
    entry = next(e for e in log_files.get_entries() if e.id == 1)
    results: list[Any] = []
    done = threading.Event()

    def progress(result: Any, _data: Any, _user: Any) -> None:
        if result != LogFilesResult.NEXT:
            results.append(result)
            done.set()

    began = time.perf_counter()
    log_files.download_log_file_async(entry, str(out), progress)
    if not done.wait(BOUND_S) or results != [LogFilesResult.SUCCESS]:
        raise RuntimeError(f"MAVSDK's download did not succeed: {results}")
    print(f"seconds {time.perf_counter() - began:.3f}")


def run_mavsdk(port: int, out: Path) -> Result:
    """MAVSDK over UDP (``udpout`` to the vehicle's ``udpin``): MB/s of the whole log."""
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks.log_download", "--mavsdk-client", str(port),
         "--out", str(out)],
        capture_output=True, text=True, timeout=BOUND_S + 60, check=False,
    )  # fmt: skip
    match = re.search(r"seconds (?P<seconds>[\d.]+)", result.stdout)
    if result.returncode != 0 or match is None:
        raise RuntimeError(f"MAVSDK failed ({result.returncode}): {result.stderr[-2000:]}")
    return Result(out.stat().st_size / float(match["seconds"]) / MB, "")


def run_mavproxy(url: str, out: Path, home: Path, modules: str | None) -> Result:
    """MAVProxy ``log list`` then ``log download 1`` with ``modules`` (None: its defaults):
    its MB/s and its retries."""
    home.mkdir()
    output = home / "mavproxy.out"
    chosen = [] if modules is None else [f"--default-modules={modules}"]
    with output.open("w") as stream:
        process = subprocess.Popen(
            [sys.executable, str(MAVPROXY), f"--master={url}", *chosen,
             f"--state-basedir={home}"],
            stdin=subprocess.PIPE, stdout=stream, stderr=subprocess.STDOUT, text=True,
            cwd=home, env={**os.environ, "HOME": str(home), "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
    assert process.stdin is not None
    try:
        deadline = time.monotonic() + BOUND_S
        wait_for(output, r"online system", deadline)
        if modules is None or "param" in modules:
            wait_for(output, r"Received \d+ parameters", deadline)
        process.stdin.write("log list\n")
        process.stdin.flush()
        wait_for(output, r"Log 1 ", deadline)
        process.stdin.write(f"log download 1 {out}\n")
        process.stdin.flush()
        try:
            done = wait_for(output, MAVPROXY_DONE.pattern, time.monotonic() + DOWNLOAD_BOUND_S)
        except RuntimeError:
            # Too slow to wait for: its own status line says how far it got.
            process.stdin.write("log status\n")
            process.stdin.flush()
            status = wait_for(output, MAVPROXY_STATUS, time.monotonic() + 30.0)
            note = (f"unfinished after {DOWNLOAD_BOUND_S:g} s: {status['bytes']} of "
                    f"{status['size']} bytes, {status['retries']} retries")  # fmt: skip
            return Result(float(status["speed"]) * 1e3 / MB, note, finished=False)
    finally:
        process.kill()
        process.wait()
    return Result(int(done["size"]) / float(done["seconds"]) / MB, f"{done['retries']} retries")


def wait_for(path: Path, pattern: str, deadline: float) -> re.Match[str]:
    """Poll MAVProxy's output for ``pattern`` (its prints are the only completion signal)."""
    compiled = re.compile(pattern)
    pause = 0.05
    while time.monotonic() < deadline:
        found = compiled.search(path.read_text(errors="replace"))
        if found is not None:
            return found
        time.sleep(pause)  # a benchmark's poll interval, not a synchronisation in a test
    raise RuntimeError(f"MAVProxy never printed {pattern!r}:\n{path.read_text()[-2000:]}")


def ideal_vehicle(port: int, log_path: Path) -> None:
    """The ideal vehicle (run in a process of its own): a TCP listener for one ground station
    that answers from memory what MAVProxy asks before and during ``log download`` (a
    heartbeat a second, three parameters, empty missions, one log entry) and sends the
    requested LOG_DATA, packed beforehand, with blocking writes of 150 frames: it never
    makes the station wait and never loses a byte, so MAVProxy's rate against it is the rate
    MAVProxy itself takes LOG_DATA in (its intake ceiling) on this machine now, which no
    vehicle can beat. Over UDP MAVProxy does the same work per frame (its per-message module
    dispatch is most of its time) and reads one datagram per pass instead of 16 kB, so its
    TCP intake bounds its UDP rate too."""
    data = log_path.read_bytes()
    frames = log_data_frames(data)
    codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with socket.create_server(("127.0.0.1", port)) as listener:
        print("listening", flush=True)
        connection, _ = listener.accept()
    lock = threading.Lock()

    def send(*chunks: bytes) -> None:
        with lock:
            for chunk in chunks:
                connection.sendall(chunk)

    def heartbeats() -> None:
        heartbeat = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3)
        with contextlib.suppress(OSError):  # the station gone
            while True:
                send(bytes(heartbeat.pack(codec)))
                time.sleep(1.0)  # the heartbeat period

    threading.Thread(target=heartbeats, daemon=True).start()
    parser = mavlink.MAVLink(None)
    with contextlib.suppress(OSError):  # the station gone (killed when its download ends)
        while chunk := connection.recv(4096):
            for message in parser.parse_buffer(chunk) or []:
                kind = message.get_type()
                if kind == "PARAM_REQUEST_LIST":
                    send(*(bytes(mavlink.MAVLink_param_value_message(
                        f"IDEAL_{index}".encode(), 1.0, 9, 3, index).pack(codec))
                        for index in range(3)))  # fmt: skip
                elif kind == "MISSION_REQUEST_LIST":
                    send(bytes(mavlink.MAVLink_mission_count_message(
                        message.get_srcSystem(), message.get_srcComponent(), 0,
                        message.mission_type).pack(codec)))  # fmt: skip
                elif kind == "LOG_REQUEST_LIST":
                    send(
                        bytes(mavlink.MAVLink_log_entry_message(1, 1, 1, 0, len(data)).pack(codec))
                    )
                elif kind == "LOG_REQUEST_DATA":
                    first = message.ofs // 90
                    end = min(len(frames), -(-min(message.ofs + message.count, len(data)) // 90))
                    for start in range(first, end, 150):
                        send(b"".join(frames[start : min(start + 150, end)]))


def run_ideal_mavproxy(work: Path, log_path: Path, out: Path, modules: str | None) -> Result:
    """MAVProxy's ``log download`` of the log from the ideal vehicle over TCP."""
    port = free_port()
    vehicle = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.log_download", "--ideal-vehicle", str(port),
         "--out", str(log_path)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert vehicle.stdout is not None
        if vehicle.stdout.readline().strip() != "listening":
            raise RuntimeError("the ideal vehicle did not start")
        return run_mavproxy(f"tcp:127.0.0.1:{port}", out, work, modules)
    finally:
        vehicle.kill()
        vehicle.wait()


CLIENTS = (
    "gcs-tcp", "gcs-udp", "mavsdk-udp", "mavproxy-tcp-log", "mavproxy-tcp-default",
    "mavproxy-udp-log", "mavproxy-udp-default", "ideal-mavproxy-tcp-log",
    "ideal-mavproxy-tcp-default",
)  # fmt: skip
"""What ``--clients`` may name, in the order they run (``ideal-``: MAVProxy against the ideal
vehicle instead of ours, its intake ceiling)."""


def download(
    client: str, tcp: int, udp: int, work: Path, run: int, signing: bool = False
) -> tuple[Result, Path]:
    """One download of log 1 by ``client`` (a ``gcs`` one signing, if ``signing``); the
    result and the file it wrote."""
    place = work / f"{client}-{run}{'-signed' if signing else ''}"
    if client.startswith("gcs-"):
        url = f"tcp:127.0.0.1:{tcp}" if client == "gcs-tcp" else f"udpout:127.0.0.1:{udp}"
        result = run_gcs(url, place, work, signing)
        return result, next(place.iterdir())
    if client == "mavsdk-udp":
        target = work / f"{client}-{run}.bin"
        return run_mavsdk(udp, target), target
    *_, transport, modules = client.split("-")
    target = work / f"{client}-{run}.bin"
    chosen = "log" if modules == "log" else None
    if client.startswith("ideal-"):
        log_path = work / "vehicle-logs" / "00000001.BIN"
        return run_ideal_mavproxy(place, log_path, target, chosen), target
    url = f"tcp:127.0.0.1:{tcp}" if transport == "tcp" else f"udpout:127.0.0.1:{udp}"
    result = run_mavproxy(url, target, place, chosen)
    return result, target


def _gcs_over_tcp(tcp: int, *arguments: str) -> subprocess.CompletedProcess[str]:
    """``gcs ARGUMENTS`` run to completion against the vehicle's TCP port (no tlog)."""
    return subprocess.run(
        [sys.executable, "-m", "gcs_tools.cli", "--tlog", "none", "--connect",
         f"tcp:127.0.0.1:{tcp}", "--timeout", "60", *arguments],
        capture_output=True, text=True, timeout=BOUND_S, check=False,
    )  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size-mb", type=float, default=10.0)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--clients", default=",".join(CLIENTS),
                        help=f"comma-separated, of {', '.join(CLIENTS)}")  # fmt: skip
    parser.add_argument("--vehicle-log", type=Path, default=None, metavar="FILE",
                        help="write the vehicle's DEBUG log (its pacing) to FILE")  # fmt: skip
    parser.add_argument("--signing", action="store_true",
                        help="run the gcs downloads again with MAVLink 2 signing on")  # fmt: skip
    parser.add_argument("--floor-sender", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--mavsdk-client", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--ideal-vehicle", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    size = int(arguments.size_mb * MB)
    if arguments.floor_sender is not None:
        floor_sender(arguments.floor_sender, size)
        return 0
    if arguments.ideal_vehicle is not None:
        ideal_vehicle(arguments.ideal_vehicle, arguments.out)
        return 0
    if arguments.mavsdk_client is not None:
        mavsdk_client(arguments.mavsdk_client, arguments.out)
        return 0
    clients = [name.strip() for name in arguments.clients.split(",") if name.strip()]
    unknown = [name for name in clients if name not in CLIENTS]
    if unknown:
        parser.error(f"unknown client(s) {', '.join(unknown)}; expected {', '.join(CLIENTS)}")
    load_before = os.getloadavg()
    work = Path(tempfile.mkdtemp(prefix="fcsim-logbench-"))
    log_dir = work / "vehicle-logs"
    log_dir.mkdir()
    original = log_dir / "00000001.BIN"
    original.write_bytes(synthetic_log(size))
    data = original.read_bytes()
    assert dataflash.read_log(data).torn_tail_bytes == 0
    tcp, udp = free_port(), free_port(socket.SOCK_DGRAM)
    vehicle = subprocess.Popen(
        firmware_command(
            ["--mavlink", f"tcpin:127.0.0.1:{tcp}", "--mavlink", f"udpin:127.0.0.1:{udp}",
             "--params-file", str(work / "params.parm"), "--log-dir", str(log_dir),
             *(["--log-level", "DEBUG"] if arguments.vehicle_log else [])]
        ),
        stdout=subprocess.DEVNULL,
        stderr=arguments.vehicle_log.open("w") if arguments.vehicle_log else subprocess.DEVNULL,
    )  # fmt: skip
    results: dict[str, list[Result]] = {name: [] for name in clients}
    signed_clients = [name for name in clients if arguments.signing and name.startswith("gcs-")]
    results.update({f"{name}+signing": [] for name in signed_clients})
    try:
        ready = _gcs_over_tcp(tcp, "logs", "list")
        if ready.returncode != 0:
            raise RuntimeError(f"the vehicle did not list its logs: {ready.stderr}")
        for run in range(arguments.runs):
            for name in clients:
                result, written = download(name, tcp, udp, work, run)
                if result.finished and written.read_bytes() != data:
                    raise RuntimeError(f"{name}: the download differs from the file")
                written.unlink(missing_ok=True)
                results[name].append(result)
        sent = vehicle_send_rate(tcp, len(data))
        if signed_clients:
            setup = _gcs_over_tcp(tcp, "signing", "setup", "--passphrase", SIGNING_PASSPHRASE)
            if setup.returncode != 0:
                raise RuntimeError(f"gcs signing setup failed: {setup.stderr}")
            for run in range(arguments.runs):
                for name in signed_clients:
                    result, written = download(name, tcp, udp, work, run, signing=True)
                    if written.read_bytes() != data:
                        raise RuntimeError(f"{name} signing: the download differs from the file")
                    written.unlink(missing_ok=True)
                    results[f"{name}+signing"].append(result)
    finally:
        vehicle.terminate()
        vehicle.wait(10)
    floor, lost = floor_mb_s(size)
    load = os.getloadavg()
    print(
        f"log download of a {len(data) / MB:.2f} MB DataFlash log on loopback, realtime vehicle "
        f"at 400 Hz, {arguments.runs} run(s) each (1-min load average {load_before[0]:.2f} "
        f"before, {load[0]:.2f} after):"
    )
    medians: dict[str, float] = {}
    for name, runs in results.items():
        medians[name] = statistics.median(r.mb_s for r in runs)
        each = ", ".join(f"{r.mb_s:.3f}" + (f" ({r.note})" if r.note else "") for r in runs)
        if not all(r.finished for r in runs):
            each += "; an unfinished run's figure is its rate when cut"
        print(f"  {name}: median {medians[name]:.3f} MB/s, ratio to the floor "
              f"{medians[name] / floor:.3f} [runs: {each}]")  # fmt: skip
    print(f"  vehicle's send rate to a bare TCP reader (no parsing): {sent:.2f} MB/s")
    print(
        f"floor: bare loopback UDP of the same LOG_DATA frames {floor:.2f} MB/s of data "
        f"({lost:.1%} lost)"
    )
    for name, median in medians.items():
        ceiling = medians.get(f"ideal-mavproxy-tcp-{name.rpartition('-')[2]}")
        if name.startswith("mavproxy-") and ceiling:
            print(f"  {name}: {median / ceiling:.2f} of MAVProxy's intake ceiling with the same "
                  f"modules ({ceiling:.3f} MB/s, the ideal vehicle over TCP)")  # fmt: skip
    for name, goal in GOALS.items():
        if name in medians:
            verdict = "met" if medians[name] >= goal else "NOT met"
            ceiling = medians.get(f"ideal-mavproxy-tcp-{name.rpartition('-')[2]}")
            if verdict != "met" and ceiling is not None and ceiling < goal:
                verdict += f"; out of any vehicle's reach here: the ideal vehicle got {ceiling:.3f}"
            print(f"goal {name} >= {goal:g} MB/s: {verdict} ({medians[name]:.3f})")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
