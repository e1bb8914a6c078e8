"""Bad and hostile input to the running vehicle, on its TCP and UDP endpoints: random bytes,
frames with a bad CRC, an unknown message id, truncated frames and MAVLink 1 frames. None of
them may change a parameter, stop the flight loop (vehicle time keeps advancing) or deafen the
endpoint (the same socket still gets an answer to a PARAM_REQUEST_READ). And two ground
stations at once both get heartbeats and both can set parameters.

Hostile bytes go out on raw sockets (no client would send them); a real pymavlink ground
station watches the vehicle alongside. Synchronisation is never a sleep: every wait reads until
a condition holds, inside a wall-clock bound that only a broken build reaches.
"""

from __future__ import annotations

import random
import socket
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mavlink_client import (
    GCS_COMPONENT,
    GCS_SYSTEM,
    VEHICLE_COMPONENT,
    VEHICLE_SYSTEM,
    Gcs,
    log_tail,
)
from tests.support import Processes, VehicleProcess, start_two_station_vehicle

pytestmark = pytest.mark.usefixtures("mavlink2_clients")

BOUND_S = 30.0
"""Wall-clock bound of any one wait: generous, reached only when something is broken."""
HOSTILE_COMPONENT = 191
RETRY_S = 0.2
"""How often a raw socket repeats its request while waiting for the answer."""
ADVANCE_MS = 2000
"""Vehicle time that must pass after the hostile input for the loop to count as running."""
UNKNOWN_ID = 0x010000 | mavlink.MAVLINK_MSG_ID_PARAM_SET
"""An id no dialect has, whose low byte is PARAM_SET's: a parser that read one byte of the
id would apply the payload."""


# --- a ground station -----------------------------------------------------------------------


def _ground_stations(vehicle: VehicleProcess) -> Iterator[Callable[[str], Gcs]]:
    """Make ground stations ("tcp" or "udp") on ``vehicle``, each its own component, and close
    them all at the end."""
    made: list[Gcs] = []

    def make(transport: str) -> Gcs:
        url = vehicle.tcp_url if transport == "tcp" else vehicle.udp_url
        made.append(
            Gcs(vehicle, url, component=GCS_COMPONENT + len(made), bound_s=BOUND_S, standby=False)
        )
        return made[-1]

    yield make
    for gcs in made:
        gcs.close()


@pytest.fixture
def gcs_factory(vehicle: VehicleProcess) -> Iterator[Callable[[str], Gcs]]:
    """Ground stations on the module's vehicle."""
    yield from _ground_stations(vehicle)


@pytest.fixture
def capped_gcs_factory(processes: Processes, tmp_path: Path) -> Iterator[Callable[[str], Gcs]]:
    """Ground stations on a vehicle of their own, capped (``start_two_station_vehicle``)."""
    vehicle = start_two_station_vehicle(processes, tmp_path / "vehicle.parm")
    yield from _ground_stations(vehicle)


# --- hostile bytes --------------------------------------------------------------------------


def _param_set(encoder: Any, value: float) -> Any:
    return encoder.param_set_encode(
        VEHICLE_SYSTEM, VEHICLE_COMPONENT, b"SMC_Z_K", value, mavlink.MAV_PARAM_TYPE_REAL32
    )


def _flip_crc(frame: bytes) -> bytes:
    return frame[:-1] + bytes([frame[-1] ^ 0x5A])


def _unknown_id_frame(payload: bytes) -> bytes:
    """A well-formed MAVLink 2 frame of :data:`UNKNOWN_ID`, CRC'd as PARAM_SET would be."""
    header = struct.pack(
        "<BBBBBBB", mavlink.PROTOCOL_MARKER_V2, len(payload), 0, 0, 7, GCS_SYSTEM,
        HOSTILE_COMPONENT,
    ) + UNKNOWN_ID.to_bytes(3, "little")  # fmt: skip
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([mavlink.MAVLink_param_set_message.crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def hostile_payloads() -> list[tuple[str, bytes]]:
    """(what, bytes): every kind of bad input, each aimed at SMC_Z_K where it could be."""
    v2 = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=HOSTILE_COMPONENT)
    v1 = mavlink1.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=HOSTILE_COMPONENT)
    good_v2 = bytes(_param_set(v2, 123.0).pack(v2))
    good_v1 = bytes(_param_set(v1, 124.0).pack(v1))
    noise = random.Random(20240501).randbytes(3000)
    return [
        *[(f"random bytes {i}", noise[i : i + 500]) for i in range(0, len(noise), 500)],
        ("PARAM_SET with a bad CRC", _flip_crc(good_v2)),
        ("unknown message id", _unknown_id_frame(good_v2[10:-2])),
        ("truncated PARAM_SET", good_v2[: len(good_v2) // 2]),
        ("MAVLink 1 PARAM_SET with a bad CRC", _flip_crc(good_v1)),
        ("truncated MAVLink 1 PARAM_SET", good_v1[: len(good_v1) - 5]),
        ("MAVLink 1 PARAM_SET with a length that lies", good_v1[:1] + b"\xff" + good_v1[2:]),
    ]


class RawPeer:
    """A raw TCP or UDP socket to the vehicle that sends bytes and parses what comes back."""

    def __init__(self, vehicle: VehicleProcess, transport: str) -> None:
        self.transport = transport
        if transport == "tcp":
            deadline = time.monotonic() + BOUND_S
            while True:
                assert vehicle.process.poll() is None, f"vehicle exited\n{log_tail(vehicle)}"
                try:
                    self.sock = socket.create_connection(("127.0.0.1", vehicle.tcp_port))
                    break
                except ConnectionRefusedError:
                    assert time.monotonic() < deadline, f"TCP not listening within {BOUND_S} s"
                    time.sleep(0.05)  # the firmware opens its listener after its imports
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.connect(("127.0.0.1", vehicle.udp_port))
        self.sock.settimeout(RETRY_S)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.parser1 = mavlink1.MAVLink(None)
        self.parser1.robust_parsing = True
        self.encoder = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=HOSTILE_COMPONENT)

    def send(self, data: bytes) -> None:
        self.sock.sendall(data) if self.transport == "tcp" else self.sock.send(data)

    def receive(self, parser: Any) -> list[Any]:
        try:
            data = self.sock.recv(65536)
        except TimeoutError:
            return []
        except ConnectionRefusedError:  # UDP: an ICMP error from an earlier datagram
            return []
        return [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]

    def request(self, frame: bytes, answered: Callable[[Any], bool], parser: Any) -> Any:
        """Send ``frame`` every :data:`RETRY_S` until a message satisfies ``answered``.

        Repeating matters on TCP: a truncated frame is the start of a frame the parser must
        wait out, and the bytes that complete it (then found bad) come from what follows.
        """
        deadline = time.monotonic() + BOUND_S
        while time.monotonic() < deadline:
            self.send(frame)
            for message in self.receive(parser):
                if answered(message):
                    return message
        raise AssertionError(f"no answer on the raw {self.transport} socket within {BOUND_S} s")

    def close(self) -> None:
        self.sock.close()


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_hostile_input_changes_nothing_and_the_vehicle_keeps_serving(
    vehicle: VehicleProcess, gcs_factory: Callable[[str], Gcs], transport: str
) -> None:
    watcher = gcs_factory("udp" if transport == "tcp" else "tcp")
    before = watcher.table()
    started_ms = watcher.attitude_ms()
    raw = RawPeer(vehicle, transport)
    try:
        for _what, data in hostile_payloads():
            raw.send(data)
        read = raw.encoder.param_request_read_encode(
            VEHICLE_SYSTEM, VEHICLE_COMPONENT, b"SMC_Z_K", -1
        )
        answer = raw.request(
            bytes(read.pack(raw.encoder)),
            lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SMC_Z_K",
            raw.parser,
        )
        assert answer.param_value == before["SMC_Z_K"], (
            f"SMC_Z_K = {answer.param_value} after hostile input on {transport}, "
            f"was {before['SMC_Z_K']}"
        )
    finally:
        raw.close()
    later = watcher.wait(
        f"ATTITUDE at least {ADVANCE_MS} ms after {started_ms} ms",
        "ATTITUDE",
        lambda m: m.time_boot_ms >= started_ms + ADVANCE_MS,
    )
    assert later.time_boot_ms > started_ms
    after = watcher.table()
    changed = {n: (before[n], after[n]) for n in before if after.get(n) != before[n]}
    assert not changed, f"parameters changed by hostile input on {transport}: {changed}"
    assert watcher.read_param("SYSID_THISMAV").param_value == 1.0


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_a_mavlink1_peer_is_answered_in_mavlink1(vehicle: VehicleProcess, transport: str) -> None:
    raw = RawPeer(vehicle, transport)
    v1 = mavlink1.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=HOSTILE_COMPONENT)
    try:
        heartbeat = v1.heartbeat_encode(
            mavlink1.MAV_TYPE_GCS, mavlink1.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )
        read = v1.param_request_read_encode(VEHICLE_SYSTEM, VEHICLE_COMPONENT, b"SMC_Z_K", -1)
        answer = raw.request(
            bytes(heartbeat.pack(v1)) + bytes(read.pack(v1)),
            lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SMC_Z_K",
            raw.parser1,  # a MAVLink 1 parser: it sees only MAVLink 1 frames
        )
        frame = bytes(answer.get_msgbuf())
        assert frame[0] == mavlink1.PROTOCOL_MARKER_V1, (
            f"PARAM_VALUE to a MAVLink 1 peer starts with {frame[0]:#x}, expected 0xfe"
        )
        assert answer.param_value == 155.5, f"SMC_Z_K = {answer.param_value} over MAVLink 1"
    finally:
        raw.close()


# --- two ground stations --------------------------------------------------------------------


@pytest.mark.parametrize("pair", [("tcp", "udp"), ("tcp", "tcp"), ("udp", "udp")])
def test_two_ground_stations_both_get_heartbeats_and_both_set(
    capped_gcs_factory: Callable[[str], Gcs], pair: tuple[str, str]
) -> None:
    first, second = capped_gcs_factory(pair[0]), capped_gcs_factory(pair[1])
    for gcs in (first, second):
        start = gcs.mark()
        gcs.wait(
            f"a vehicle HEARTBEAT on {gcs.url} (component {gcs.component})",
            "HEARTBEAT",
            lambda m: m.get_srcComponent() == VEHICLE_COMPONENT,
            since=start,
        )
    watched = second.mark()
    first.set_param("SMC_Z_K", 150.0)
    second.wait(
        "the first GCS's change broadcast to the second",
        "PARAM_VALUE",
        lambda m: m.param_id == "SMC_Z_K" and m.param_value == 150.0,
        since=watched,
    )
    watched = first.mark()
    second.set_param("WPNAV_SPEED", 3.0)
    first.wait(
        "the second GCS's change broadcast to the first",
        "PARAM_VALUE",
        lambda m: m.param_id == "WPNAV_SPEED" and m.param_value == 3.0,
        since=watched,
    )
    assert first.read_param("WPNAV_SPEED").param_value == 3.0
    assert second.read_param("SMC_Z_K").param_value == 150.0
