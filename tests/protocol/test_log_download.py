"""The MAVLink log service on a free loopback port, driven by a real pymavlink client: list
with 0, 1 and many logs, data at every kind of offset and count, repeated and overlapping
requests, erase during a download, LOG_REQUEST_END; every byte compared with the file on disk.

The vehicle side runs in this process (the real ``MavlinkServer`` dispatch and ``LogService``
over a real ``MavlinkLinks`` endpoint and a real ``LogDirectory``), pumped by the test between
reads, so the order of events is the test's: no sleeps, no races. The log files are random
bytes (the service does not care what is in them).
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.autopilot.ground import ScriptedControl
from firmware_sim.autopilot.logger import LogDirectory
from firmware_sim.mavlink.link import MAX_DATAGRAM_BYTES, MavlinkLinks, pack_frame
from firmware_sim.mavlink.logs import DATA_LENGTH, FRAMES_PER_DATAGRAM, TO_THE_END
from firmware_sim.mavlink.server import MavlinkServer
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.store import ParameterStore
from firmware_sim.testing import free_port

BOUND_S = 10.0
"""Wall-clock bound of any one wait: generous, reached only when something is broken."""


class Harness:
    """A vehicle's log service and a pymavlink ground station, stepped by the test."""

    def __init__(self, directory: LogDirectory | None) -> None:
        port = free_port(socket.SOCK_DGRAM)
        self.directory = directory
        self.links = MavlinkLinks([f"udpin:127.0.0.1:{port}"], 1)
        store = ParameterStore(PARAMETERS, None)
        self.server = MavlinkServer(self.links, store, ScriptedControl(), 1, "test",
                                    log_storage=directory)  # fmt: skip
        self.gcs = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", dialect="ardupilotmega", source_system=255,
            source_component=190,
        )  # fmt: skip
        self.gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self.step()
        assert self.links.peers, "the vehicle did not hear the ground station"

    def close(self) -> None:
        self.gcs.close()
        self.links.close()

    def step(self) -> None:
        """The vehicle reads what arrived and sends one budget of log data."""
        deadline = time.monotonic() + 0.05
        while True:
            received = self.links.poll(0.01)
            for peer, message in received:
                self.server.dispatch(peer, message)
            if received or time.monotonic() > deadline:
                break
        self.server.logs.pump(32)

    def dispatch(self, kind: str, count: int) -> None:
        """Read and dispatch until ``count`` messages of ``kind`` arrived, sending nothing."""
        seen = 0
        deadline = time.monotonic() + BOUND_S
        while seen < count:
            assert time.monotonic() < deadline, f"{seen} of {count} {kind} arrived"
            for peer, message in self.links.poll(0.01):
                self.server.dispatch(peer, message)
                seen += message.get_type() == kind

    def receive(self, kind: str, until: Any, step: bool = True) -> list[Any]:
        """Messages of ``kind`` until ``until(messages)`` holds, stepping the vehicle."""
        found: list[Any] = []
        deadline = time.monotonic() + BOUND_S
        while not until(found):
            assert time.monotonic() < deadline, f"waited {BOUND_S} s for {kind}: got {found[-3:]}"
            if step:
                self.step()
            while (message := self.gcs.recv_match(type=kind, blocking=False)) is not None:
                found.append(message)
        return found

    def request(self, log_id: int, offset: int, count: int) -> None:
        self.gcs.mav.log_request_data_send(1, 1, log_id, offset, count)

    def data_until_short(self, log_id: int) -> list[Any]:
        """LOG_DATA of ``log_id`` until a short packet."""
        return self.receive("LOG_DATA", lambda found: bool(found) and found[-1].count < DATA_LENGTH)


def _listing(harness: Harness, start: int = 0, end: int = 0xFFFF) -> list[Any]:
    harness.gcs.mav.log_request_list_send(1, 1, start, end)
    first = harness.receive("LOG_ENTRY", lambda found: len(found) > 0)
    total = first[0].num_logs
    wanted = 1 if total == 0 else min(end, total) - max(start, 1) + 1
    more = harness.receive("LOG_ENTRY", lambda found: len(found) >= wanted - len(first))
    return first + more


def _bytes_of(packets: list[Any], start: int) -> bytes:
    """The data of consecutive LOG_DATA packets beginning at ``start``; checks contiguity."""
    data = b""
    for packet in packets:
        assert packet.ofs == start + len(data), (
            f"packet at {packet.ofs}, expected {start + len(data)}"
        )
        data += bytes(packet.data[: packet.count])
    return data


def _write_logs(directory: LogDirectory, sizes: list[int], seed: int = 1) -> list[bytes]:
    rng = np.random.default_rng(seed)
    contents = []
    for size in sizes:
        _number, handle = directory.create()
        content = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        os.write(handle, content)
        os.close(handle)
        contents.append(content)
    directory.active = None
    return contents


@pytest.fixture
def harness(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Harness]:
    monkeypatch.setenv("MAVLINK20", "1")  # mavutil picks its dialect from it per connection
    made = Harness(LogDirectory(tmp_path / "logs", 10**9))
    yield made
    made.close()


# --- listing --------------------------------------------------------------------------------


def test_no_logs_is_one_entry_with_id_0(harness: Harness) -> None:
    (entry,) = _listing(harness)
    assert (entry.id, entry.num_logs, entry.last_log_num, entry.size) == (0, 0, 0, 0)


def test_a_vehicle_that_keeps_no_logs_answers_as_one_without_logs(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # firmware-sim --log-dir none gives the server no storage: still the spec's answer for no
    # logs, not silence (a ground station would wait for its timeout).
    monkeypatch.setenv("MAVLINK20", "1")
    harness = Harness(None)
    try:
        (entry,) = _listing(harness)
        assert (entry.id, entry.num_logs, entry.last_log_num, entry.size) == (0, 0, 0, 0)
        harness.request(1, 0, TO_THE_END)
        (text,) = harness.receive("STATUSTEXT", lambda found: len(found) > 0)
        assert "no log 1" in text.text
        harness.gcs.mav.log_erase_send(1, 1)
        (entry,) = _listing(harness)
        assert entry.num_logs == 0
    finally:
        harness.close()


def test_one_log_is_listed_with_its_exact_size_and_time(harness: Harness) -> None:
    (_content,) = _write_logs(harness.directory, [12345])
    (entry,) = _listing(harness)
    path = harness.directory.path_of(1)
    assert (entry.id, entry.num_logs, entry.last_log_num, entry.size) == (1, 1, 1, 12345)
    assert entry.time_utc == int(path.stat().st_mtime) and entry.time_utc > 1_600_000_000


def test_many_logs_have_contiguous_ids_oldest_first(harness: Harness) -> None:
    sizes = [100, 900, 0, 4321, 77, 9000]
    _write_logs(harness.directory, sizes)
    for number in (2, 3):  # gaps in the file numbers (removed by hand) do not make gaps in ids
        harness.directory.path_of(number).unlink()
    del sizes[1:3]
    entries = _listing(harness)
    assert [e.id for e in entries] == [1, 2, 3, 4]
    assert [e.size for e in entries] == sizes
    assert {e.num_logs for e in entries} == {4} and {e.last_log_num for e in entries} == {4}
    middle = _listing(harness, 2, 3)
    assert [(e.id, e.size) for e in middle] == [(2, 4321), (3, 77)]


# --- data -----------------------------------------------------------------------------------


def test_whole_log_to_the_end_is_byte_exact_with_a_short_last_packet(harness: Harness) -> None:
    (content,) = _write_logs(harness.directory, [10_000])
    harness.request(1, 0, TO_THE_END)
    packets = harness.data_until_short(1)
    assert _bytes_of(packets, 0) == content
    assert len(packets) == 10_000 // DATA_LENGTH + 1 and packets[-1].count == 10_000 % DATA_LENGTH


def test_a_log_of_whole_packets_ends_with_an_empty_packet(harness: Harness) -> None:
    (content,) = _write_logs(harness.directory, [DATA_LENGTH * 7])
    harness.request(1, 0, TO_THE_END)
    packets = harness.data_until_short(1)
    assert _bytes_of(packets, 0) == content
    assert [p.count for p in packets] == [DATA_LENGTH] * 7 + [0]


@pytest.mark.parametrize(
    ("offset", "count"),
    [(0, 1), (1000, 500), (4999, 2), (0, DATA_LENGTH * 3), (4321, TO_THE_END), (4910, 200)],
)
def test_data_from_any_offset_and_count_is_byte_exact(
    harness: Harness, offset: int, count: int
) -> None:
    (content,) = _write_logs(harness.directory, [5000])
    harness.request(1, offset, count)
    expected = content[offset : None if count == TO_THE_END else offset + count]

    def answered(found: list[Any]) -> bool:
        sent = sum(p.count for p in found)
        # Done at a short packet, or when a count ending inside the log is met exactly.
        return bool(found) and (found[-1].count < DATA_LENGTH or sent == count)

    packets = harness.receive("LOG_DATA", answered)
    got = _bytes_of(packets, offset)
    assert got == expected, f"offset {offset} count {count}: {len(got)} bytes, want {len(expected)}"
    harness.gcs.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    harness.receive("LOG_ENTRY", lambda found: len(found) > 0)
    assert harness.gcs.recv_match(type="LOG_DATA", blocking=False) is None, "data after the end"


def test_past_the_end_and_count_zero_get_one_empty_packet(harness: Harness) -> None:
    _write_logs(harness.directory, [5000])
    harness.request(1, 5000, 100)
    harness.request(1, 123456, TO_THE_END)
    harness.request(1, 10, 0)
    packets = harness.receive("LOG_DATA", lambda found: len(found) >= 3)
    assert [(p.id, p.ofs, p.count) for p in packets] == [(1, 5000, 0), (1, 123456, 0), (1, 10, 0)]


def test_overlapping_requests_are_answered_once_in_order(harness: Harness) -> None:
    """Requests that overlap bytes already queued for the same station get only their other
    bytes: every byte asked for arrives, once, in the order asked."""
    first, second = _write_logs(harness.directory, [3000, 2000])
    requests = [(1, 0, 300), (1, 100, 300), (1, 100, 300), (2, 1950, TO_THE_END), (1, 2990, 90)]
    for request in requests:
        harness.request(*request)
    harness.dispatch("LOG_REQUEST_DATA", len(requests))  # all queued before any is sent
    # [0, 300); then [300, 400) of the second; nothing of the third; [1950, 2000) of log 2;
    # [2990, 3000) of log 1: 4 + 2 + 1 + 1 packets.
    answers = [(1, 0, 300), (1, 300, 100), (2, 1950, 50), (1, 2990, 10)]
    packets_per = [4, 2, 1, 1]
    packets = harness.receive("LOG_DATA", lambda found: len(found) >= sum(packets_per))
    harness.gcs.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    harness.receive("LOG_ENTRY", lambda found: len(found) > 0)
    more = harness.receive("LOG_DATA", lambda found: True, step=False)
    assert len(packets) + len(more) == sum(packets_per), "a byte was sent twice"
    files = {1: first, 2: second}
    at = 0
    for (log_id, offset, size), count in zip(answers, packets_per, strict=True):
        chunk = packets[at : at + count]
        at += count
        assert {p.id for p in chunk} == {log_id}
        assert _bytes_of(chunk, offset) == files[log_id][offset : offset + size]


def test_the_log_being_written_is_listed_and_read_at_its_current_size(harness: Harness) -> None:
    _number, handle = harness.directory.create()  # stays active, like the flight log
    os.write(handle, b"a" * 1000)
    try:
        (entry,) = _listing(harness)
        assert entry.size == 1000
        os.write(handle, b"b" * 500)
        (entry,) = _listing(harness)
        assert entry.size == 1500
        harness.request(1, 0, TO_THE_END)
        assert _bytes_of(harness.data_until_short(1), 0) == b"a" * 1000 + b"b" * 500
    finally:
        os.close(handle)


def test_a_datagram_carries_a_dozen_log_data_and_pymavlink_parses_them_all(
    harness: Harness,
) -> None:
    """Over UDP, LOG_DATA go several to a datagram (at most MAX_DATAGRAM_BYTES): pymavlink's
    parse of one datagram returns every frame in it, in order, with contiguous sequence
    numbers of this station's own."""
    (content,) = _write_logs(harness.directory, [DATA_LENGTH * 30])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station:
        station.settimeout(BOUND_S)
        encoder = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
        address = harness.links.endpoints[0].local_address
        for message in (
            mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 0, 0, 0, 0, 3),
            mavlink.MAVLink_log_request_data_message(1, 1, 1, 0, TO_THE_END),
        ):
            station.sendto(bytes(message.pack(encoder)), address)
            encoder.seq += 1
        harness.dispatch("LOG_REQUEST_DATA", 1)
        harness.server.logs.pump(FRAMES_PER_DATAGRAM)
        datagram = station.recv(65536)
    frames = mavlink.MAVLink(None).parse_buffer(datagram) or []
    assert len(datagram) <= MAX_DATAGRAM_BYTES
    assert [m.get_type() for m in frames] == ["LOG_DATA"] * FRAMES_PER_DATAGRAM == ["LOG_DATA"] * 12
    assert _bytes_of(frames, 0) == content[: 12 * DATA_LENGTH]
    assert [m.get_seq() for m in frames] == list(range(12)), "a new station's own numbers"


# --- erase, end, bad requests ---------------------------------------------------------------


def test_erase_while_a_download_runs(harness: Harness) -> None:
    big, _small = _write_logs(harness.directory, [200_000, 100])
    number, handle = harness.directory.create()  # the log being written survives an erase
    os.write(handle, b"live")
    try:
        harness.request(1, 0, TO_THE_END)
        packets = harness.receive("LOG_DATA", lambda found: len(found) >= 32)
        harness.gcs.mav.log_erase_send(1, 1)
        harness.step()
        # What arrived before the erase is exact; after it, nothing more of the old log.
        more = harness.receive("LOG_DATA", lambda found: True)
        received = packets + more
        assert _bytes_of(received, 0) == big[: len(received) * DATA_LENGTH]
        assert len(received) < 200_000 // DATA_LENGTH, "the download went on after LOG_ERASE"
        entries = _listing(harness)
        assert [(e.id, e.size) for e in entries] == [(1, 4)]
        assert [p.name for p in harness.directory.directory.glob("*.BIN")] == [f"{number:08d}.BIN"]
        harness.request(1, 0, TO_THE_END)
        assert _bytes_of(harness.data_until_short(1), 0) == b"live"
    finally:
        os.close(handle)


def test_request_end_drops_the_queued_requests(harness: Harness) -> None:
    _write_logs(harness.directory, [200_000])
    harness.request(1, 0, TO_THE_END)
    harness.receive("LOG_DATA", lambda found: len(found) > 0)
    harness.gcs.mav.log_request_end_send(1, 1)
    harness.step()
    assert not harness.server.logs.pending


def test_an_unknown_log_id_is_told_in_statustext(harness: Harness) -> None:
    _write_logs(harness.directory, [100])
    harness.request(7, 0, TO_THE_END)
    (text,) = harness.receive("STATUSTEXT", lambda found: len(found) > 0)
    assert "no log 7" in text.text


# --- the fast frame packer ------------------------------------------------------------------


@pytest.mark.parametrize("tail_zeros", [0, 1, 45, 90])
def test_packed_log_data_frames_are_pymavlink_bytes(tail_zeros: int) -> None:
    rng = np.random.default_rng(tail_zeros)
    data = rng.integers(1, 256, DATA_LENGTH - tail_zeros, dtype=np.uint8).tobytes()
    data += bytes(tail_zeros)
    for version, module in ((2, mavlink), (1, mavlink1)):
        encoder = module.MAVLink(None, srcSystem=3, srcComponent=1)
        encoder.seq = 200
        reference = module.MAVLink_log_data_message(9, 123456, DATA_LENGTH - tail_zeros, data)
        expected = reference.pack(encoder)
        payload = (123456).to_bytes(4, "little") + (9).to_bytes(2, "little")
        payload += bytes((DATA_LENGTH - tail_zeros,)) + data
        frame = pack_frame(mavlink.MAVLINK_MSG_ID_LOG_DATA, reference.crc_extra, payload, 200,
                           3, 1, version)  # fmt: skip
        assert frame == bytes(expected), f"MAVLink {version}, {tail_zeros} trailing zeros"
