"""Mission upload and download of 700 items: a pymavlink client on UDP loopback.

The vehicle (``firmware-sim``, interactive, its plant as a child) runs in realtime at 400 Hz
and, with ``--mode lockstep``, in lockstep as fast as it goes (``--mode both``, the default,
runs both). The client uploads a 700-item mission (MISSION_COUNT, then each
MISSION_REQUEST_INT answered with MISSION_ITEM_INT, to MISSION_ACK), then downloads it
(MISSION_REQUEST_LIST, then MISSION_REQUEST_INT for each item), ``--repeats`` times, and
prints the median wall time of each and the retries counted: its own resends after
RESEND_S of silence plus the vehicle's repeated requests (0 expected on a clean link).
Goal: ≤ 0.5 s each.

Floor, measured in the same run by the same client code: a bare pymavlink responder in its
own process (no vehicle, no control loop) that answers the same 700 exchanges of each
transfer at once.

    .venv/bin/python -m benchmarks.mission_transfer [--mode both] [--repeats 5]
"""

import argparse
import math
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # mavutil picks its dialect from this at import

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks._firmware_run import firmware_command
from firmware_sim.testing import free_port

ITEMS = 700
GOAL_S = 0.5
RESEND_S = 0.5
"""The client's resend timer (as ``gcs_tools``): a step silent this long is sent again."""
BOUND_S = 60.0
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
HOME = (47.397742, 8.545594)


def item_fields(seq: int) -> tuple[Any, ...]:
    """MISSION_ITEM_INT fields after the target of item ``seq``: waypoints on a 50 m circle."""
    angle = 2 * math.pi * seq / ITEMS
    lat = HOME[0] + math.degrees(50.0 * math.cos(angle) / 6378137.0)
    lon = HOME[1] + math.degrees(50.0 * math.sin(angle) / 6378137.0 / math.cos(math.radians(47.4)))
    frame = mavlink.MAV_FRAME_GLOBAL_INT if seq == 0 else mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    return (
        seq, frame, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
        round(lat * 1e7), round(lon * 1e7), 5.0 + 0.01 * seq, MISSION,
    )  # fmt: skip


@dataclass
class Transfer:
    seconds: float
    retries: int


class Client:
    """The ground station: one pymavlink connection, the two transfers, retries counted."""

    def __init__(self, url: str) -> None:
        self.connection: Any = mavutil.mavlink_connection(url, source_system=255)
        deadline = time.monotonic() + BOUND_S
        beat = None
        while beat is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"no heartbeat on {url} within {BOUND_S} s")
            # Until the other side has heard us (a udpin peer answers only then), say hello.
            self.connection.mav.heartbeat_send(mavlink.MAV_TYPE_GCS,
                                               mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # fmt: skip
            beat = self.connection.wait_heartbeat(timeout=0.5)
        self.target = (beat.get_srcSystem(), beat.get_srcComponent())

    def _next(self, types: list[str], timeout_s: float) -> Any:
        return self.connection.recv_match(type=types, blocking=True, timeout=timeout_s)

    def upload(self) -> Transfer:
        mav, retries = self.connection.mav, 0
        began = time.perf_counter()
        mav.mission_count_send(*self.target, ITEMS, MISSION)
        last, answered = None, set()
        while time.perf_counter() - began < BOUND_S:
            message = self._next(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                                 RESEND_S)  # fmt: skip
            if message is None:
                retries += 1
                if last is None:
                    mav.mission_count_send(*self.target, ITEMS, MISSION)
                else:
                    mav.mission_item_int_send(*self.target, *item_fields(last))
                continue
            if message.get_type() == "MISSION_ACK":
                if message.type != mavlink.MAV_MISSION_ACCEPTED:
                    raise RuntimeError(f"upload refused: {message}")
                return Transfer(time.perf_counter() - began, retries)
            if message.seq in answered:
                retries += 1  # the vehicle asked again
            answered.add(message.seq)
            last = message.seq
            mav.mission_item_int_send(*self.target, *item_fields(message.seq))
        raise RuntimeError(f"upload not done within {BOUND_S} s")

    def download(self) -> Transfer:
        mav, retries = self.connection.mav, 0
        began = time.perf_counter()
        mav.mission_request_list_send(*self.target, MISSION)
        while (count := self._next(["MISSION_COUNT"], RESEND_S)) is None:
            retries += 1
            mav.mission_request_list_send(*self.target, MISSION)
        if count.count != ITEMS:
            raise RuntimeError(f"download: MISSION_COUNT {count.count}, uploaded {ITEMS}")
        for seq in range(ITEMS):
            mav.mission_request_int_send(*self.target, seq, MISSION)
            while True:
                item = self._next(["MISSION_ITEM_INT"], RESEND_S)
                if item is None:
                    retries += 1
                    mav.mission_request_int_send(*self.target, seq, MISSION)
                elif item.seq == seq:
                    break
            if seq > 0 and (item.x, item.y) != item_fields(seq)[9:11]:
                raise RuntimeError(f"download: item {seq} at {item.x}, {item.y}: not as sent")
        mav.mission_ack_send(*self.target, mavlink.MAV_MISSION_ACCEPTED, MISSION)
        return Transfer(time.perf_counter() - began, retries)

    def close(self) -> None:
        self.connection.close()


def echo(port: int) -> None:
    """The floor's responder: answers the mission protocol at once, keeps nothing but a count."""
    connection: Any = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1)
    mav = connection.mav
    count = 0
    while True:
        message = connection.recv_match(blocking=True, timeout=1.0)
        if message is None:
            mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                               0, 0, 0)  # fmt: skip
            continue
        kind, source = message.get_type(), (message.get_srcSystem(), message.get_srcComponent())
        if kind == "HEARTBEAT":
            mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                               0, 0, 0)  # fmt: skip
        elif kind == "MISSION_COUNT":
            count = message.count
            mav.mission_request_int_send(*source, 0, MISSION)
        elif kind == "MISSION_ITEM_INT":
            if message.seq + 1 < count:
                mav.mission_request_int_send(*source, message.seq + 1, MISSION)
            else:
                mav.mission_ack_send(*source, mavlink.MAV_MISSION_ACCEPTED, MISSION)
        elif kind == "MISSION_REQUEST_LIST":
            mav.mission_count_send(*source, count, MISSION)
        elif kind == "MISSION_REQUEST_INT":
            mav.mission_item_int_send(*source, *item_fields(message.seq))


def measure(url: str, repeats: int) -> tuple[list[Transfer], list[Transfer]]:
    client = Client(url)
    try:
        uploads, downloads = [], []
        for _ in range(repeats):
            uploads.append(client.upload())
            downloads.append(client.download())
        return uploads, downloads
    finally:
        client.close()


def start(command: list[str], cwd: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=cwd)


def stop(process: subprocess.Popen[bytes]) -> None:
    process.terminate()
    try:
        process.wait(10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def median_s(transfers: list[Transfer]) -> float:
    return statistics.median(t.seconds for t in transfers)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("realtime", "lockstep", "both"), default="both")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--echo", type=int, default=None, help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    if arguments.echo is not None:
        echo(arguments.echo)
        return 0
    state = tempfile.mkdtemp(prefix="fcsim-bench-")
    try:
        port = free_port(socket.SOCK_DGRAM)
        responder = start([sys.executable, "-m", "benchmarks.mission_transfer", "--echo",
                           str(port)], os.getcwd())  # fmt: skip
        try:
            floor_up, floor_down = measure(f"udpout:127.0.0.1:{port}", arguments.repeats)
        finally:
            stop(responder)
        floor = {"upload": median_s(floor_up), "download": median_s(floor_down)}
        print(
            f"floor: bare pymavlink responder, {ITEMS} items over UDP loopback, median of "
            f"{arguments.repeats}: upload {floor['upload']:.3f} s, download "
            f"{floor['download']:.3f} s"
        )
        modes = ("realtime", "lockstep") if arguments.mode == "both" else (arguments.mode,)
        met = True
        for mode in modes:
            port = free_port(socket.SOCK_DGRAM)
            vehicle = start(
                firmware_command(
                    [
                        *(["--lockstep"] if mode == "lockstep" else []),
                        "--mavlink", f"udpin:127.0.0.1:{port}",
                        "--params-file", f"{state}/params-{mode}.parm",
                        "--wipe-params",
                    ]
                ),
                state,
            )  # fmt: skip
            try:
                uploads, downloads = measure(f"udpout:127.0.0.1:{port}", arguments.repeats)
            finally:
                stop(vehicle)
            for name, transfers in (("upload", uploads), ("download", downloads)):
                seconds = median_s(transfers)
                retries = sum(t.retries for t in transfers)
                ok = seconds <= GOAL_S and retries == 0
                met = met and ok
                print(
                    f"{mode:8s} {name:8s} {ITEMS} items, median of {arguments.repeats}: "
                    f"{seconds:.3f} s (goal ≤ {GOAL_S}: {'met' if ok else 'NOT met'}), "
                    f"retries {retries}, ratio to the floor {seconds / floor[name]:.1f}"
                )
    finally:
        shutil.rmtree(state, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
