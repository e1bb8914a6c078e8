"""The ground side of the log protocol in process (``gcs_tools.client.logs``), against a scripted
vehicle that answers each request at once: lost packets re-requested, a download resumed
from its partial file and sidecar, a sidecar of another log ignored, a log shorter than its
listing refused, listings with missing entries completed; and the helpers (byte ranges, log
ids, file names, the progress line). The protocol against the real vehicle is in
``tests/protocol/test_log_download.py``."""

from __future__ import annotations

import json
import random
import re
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_tools.client import logs
from gcs_tools.client.logs import LogEntry, LogsPlugin, Ranges
from gcs_tools.errors import GcsTimeoutError, GcsUsageError
from gcs_tools.logs_cli import line, log_end_note

CHUNK = logs.DATA_CHUNK


class ScriptedVehicle:
    """A vehicle serving ``blobs`` (id 1, 2, ...) that answers every request on the spot,
    dropping the LOG_DATA offsets ``drop`` decides to (each offset's fate drawn per answer)."""

    url = "scripted"
    timeout_s = 0.5
    target_system = 1
    target_component = 1

    def __init__(
        self,
        blobs: list[bytes],
        drop: Callable[[int], bool] = lambda offset: False,
        listing_drop: set[int] | None = None,
    ) -> None:
        self.blobs = blobs
        self.drop = drop
        self.listing_drop = set(listing_drop or ())
        self.sent: list[Any] = []
        self.delivered_bytes = 0
        self._queues: list[tuple[set[str], Callable[[Any], bool] | None, deque[Any]]] = []

    def send(self, message: Any) -> None:
        self.sent.append(message)
        kind = message.get_type()
        if kind == "LOG_REQUEST_LIST":
            if not self.blobs:
                self._deliver(mavlink.MAVLink_log_entry_message(0, 0, 0, 0, 0))
            last = min(message.end, len(self.blobs))
            for identifier in range(max(1, message.start), last + 1):
                if identifier in self.listing_drop:
                    self.listing_drop.discard(identifier)  # lost once
                    continue
                size = len(self.blobs[identifier - 1])
                self._deliver(
                    mavlink.MAVLink_log_entry_message(
                        identifier, len(self.blobs), len(self.blobs), 1_700_000_000, size
                    )
                )
        elif kind == "LOG_REQUEST_DATA":
            blob = self.blobs[message.id - 1]
            end = len(blob) if message.count == 0xFFFFFFFF else message.ofs + message.count
            end = min(end, len(blob))
            if message.ofs >= len(blob):
                self._deliver(
                    mavlink.MAVLink_log_data_message(message.id, message.ofs, 0, [0] * 90)
                )
            for offset in range(message.ofs, end, CHUNK):
                data = blob[offset : min(offset + CHUNK, end)]
                if self.drop(offset):
                    continue
                self.delivered_bytes += len(data)
                padded = list(data) + [0] * (CHUNK - len(data))
                self._deliver(
                    mavlink.MAVLink_log_data_message(message.id, offset, len(data), padded)
                )
        elif kind == "LOG_ERASE":
            self.blobs = []

    def _deliver(self, message: Any) -> None:
        for types, match, items in self._queues:
            if message.get_type() in types and (match is None or match(message)):
                items.append(message)

    @contextmanager
    def subscribe(
        self, types: set[str], match: Callable[[Any], bool] | None = None
    ) -> Iterator[deque[Any]]:
        entry = (types, match, deque[Any]())
        self._queues.append(entry)
        try:
            yield entry[2]
        finally:
            self._queues.remove(entry)

    def take(self, subscription: deque[Any], deadline: float) -> list[Any]:
        items = list(subscription)
        subscription.clear()
        return items  # never waits: the answers are all there already

    def requests(self) -> list[tuple[int, int]]:
        return [(m.ofs, m.count) for m in self.sent if m.get_type() == "LOG_REQUEST_DATA"]


@pytest.fixture(autouse=True)
def _quick_rounds(monkeypatch: pytest.MonkeyPatch) -> None:
    # The scripted vehicle answers at once: no need to wait out a real link's quiet time.
    monkeypatch.setattr(logs, "GAP_QUIET_S", 0.0)
    monkeypatch.setattr(logs, "LIST_QUIET_S", 0.0)
    monkeypatch.setattr(logs, "TAIL_QUIET_S", 0.0)


def blob(size: int, seed: int = 0) -> bytes:
    return random.Random(seed).randbytes(size)


def test_download_is_byte_exact_with_a_short_final_packet(tmp_path: Path) -> None:
    data = blob(10 * CHUNK + 17)
    vehicle = ScriptedVehicle([data])
    [entry] = LogsPlugin(vehicle).entries()
    done = LogsPlugin(vehicle).download(entry, tmp_path)
    assert done.path.read_bytes() == data
    assert done.path.name == entry.filename == "log_1_2023-11-14_22-13-20.bin"
    assert done.fetched == len(data) and done.resumed == 0 and done.retries == 0
    assert vehicle.requests() == [(0, len(data))], "one request for a clean link"
    assert sorted(p.name for p in tmp_path.iterdir()) == [entry.filename], "no .part left"


def test_a_long_log_is_asked_for_in_doubling_windows_one_round_after_the_other(
    tmp_path: Path,
) -> None:
    """A log longer than the first window: on a clean link each round asks for the next
    window (64.8 kB, then doubling to 1.04 MB) once the last one has all arrived, so a pacing
    vehicle hears of delivered data as the download goes on; none of them is a retry."""
    data = blob(3_000_000 + 17, seed=5)
    vehicle = ScriptedVehicle([data])
    [entry] = LogsPlugin(vehicle).entries()
    done = LogsPlugin(vehicle).download(entry, tmp_path)
    assert done.path.read_bytes() == data
    window = logs.WINDOW_START_BYTES
    expected = []
    offset = 0
    while offset < len(data):
        expected.append((offset, min(window, len(data) - offset)))
        offset += window
        window = min(logs.WINDOW_MAX_BYTES, 2 * window)
    assert vehicle.requests() == expected
    assert done.retries == 0 and done.requests == len(expected)
    assert vehicle.delivered_bytes == len(data)


def test_lost_packets_are_requested_again_until_the_file_is_whole(tmp_path: Path) -> None:
    data = blob(2000 * CHUNK + 5, seed=1)  # 180 kB: three windows
    fate = random.Random(7)
    vehicle = ScriptedVehicle([data], drop=lambda offset: fate.random() < 0.2)
    [entry] = LogsPlugin(vehicle).entries()
    done = LogsPlugin(vehicle).download(entry, tmp_path)
    assert done.path.read_bytes() == data
    requests = vehicle.requests()
    assert done.retries > 0, "20 % loss must have needed re-requests"
    asked: set[int] = set()
    again = 0
    for offset, count in requests:
        again += any(o in asked for o in range(offset, offset + count, CHUNK))
        asked.update(range(offset, offset + count, CHUNK))
    assert done.retries == again and done.requests == len(requests)
    # Every re-request asks only for bytes that were missing: the data delivered stays near
    # the size (each lost packet costs one more delivery, not a restart).
    assert vehicle.delivered_bytes == len(data), (
        f"{vehicle.delivered_bytes} bytes delivered for {len(data)}: a range was fetched twice"
    )


def test_an_interrupted_download_resumes_from_its_sidecar(tmp_path: Path) -> None:
    data = blob(100 * CHUNK, seed=2)
    cut_at = 40 * CHUNK
    # The first vehicle goes silent after byte 3600: the download times out, keeping what came.
    silent = ScriptedVehicle([data], drop=lambda offset: offset >= cut_at)
    [entry] = LogsPlugin(silent).entries()
    with pytest.raises(GcsTimeoutError, match=r"received 3600 of 9000 bytes.*resumes"):
        LogsPlugin(silent).download(entry, tmp_path, timeout_s=0.05)
    final, part, sidecar = logs.partial_paths(tmp_path, entry)
    assert not final.exists()
    assert part.read_bytes()[:cut_at] == data[:cut_at]
    assert json.loads(sidecar.read_text())["received"] == [[0, cut_at]]

    healthy = ScriptedVehicle([data])
    done = LogsPlugin(healthy).download(entry, tmp_path)
    assert done.path.read_bytes() == data
    assert done.resumed == cut_at and done.fetched == len(data) - cut_at
    assert healthy.requests() == [(cut_at, len(data) - cut_at)], "only the missing part"
    assert not part.exists() and not sidecar.exists()

    again = LogsPlugin(healthy).download(entry, tmp_path)
    assert again.skipped and len(healthy.requests()) == 1, "a complete file is not fetched again"


def test_a_sidecar_of_another_log_is_not_trusted(tmp_path: Path) -> None:
    data = blob(30 * CHUNK, seed=3)
    vehicle = ScriptedVehicle([data])
    [entry] = LogsPlugin(vehicle).entries()
    _, part, sidecar = logs.partial_paths(tmp_path, entry)
    part.write_bytes(b"\xff" * len(data))
    stale = {"format": logs.SIDECAR_FORMAT, "id": 1, "size": len(data) + 1,
             "time_utc": entry.time_utc, "received": [[0, len(data)]]}  # fmt: skip
    sidecar.write_text(json.dumps(stale))
    done = LogsPlugin(vehicle).download(entry, tmp_path)
    assert done.path.read_bytes() == data, "bytes of another log were kept"
    assert done.resumed == 0


def test_a_sidecar_claiming_more_than_the_partial_file_holds_is_not_trusted(
    tmp_path: Path,
) -> None:
    data = blob(30 * CHUNK, seed=4)
    vehicle = ScriptedVehicle([data])
    [entry] = LogsPlugin(vehicle).entries()
    _, part, sidecar = logs.partial_paths(tmp_path, entry)
    part.write_bytes(data[:100])
    claim = {"format": logs.SIDECAR_FORMAT, "id": 1, "size": len(data),
             "time_utc": entry.time_utc, "received": [[0, 2000]]}  # fmt: skip
    sidecar.write_text(json.dumps(claim))
    done = LogsPlugin(vehicle).download(entry, tmp_path)
    assert done.path.read_bytes() == data and done.resumed == 0


def test_a_log_shorter_than_its_listing_is_refused(tmp_path: Path) -> None:
    data = blob(10 * CHUNK)
    vehicle = ScriptedVehicle([data])
    listed = LogEntry(1, len(data) + 500, 0)  # the listing promised more than there is
    with pytest.raises(logs.LogDownloadError, match=r"ends at byte 900 but its LOG_ENTRY said"):
        LogsPlugin(vehicle).download(listed, tmp_path)
    assert not (tmp_path / listed.filename).exists()


def test_listing_none_one_many_and_lost_entries() -> None:
    assert LogsPlugin(ScriptedVehicle([])).entries() == []
    one = ScriptedVehicle([b"x" * 10])
    assert LogsPlugin(one).entries() == [LogEntry(1, 10, 1_700_000_000)]
    blobs = [b"y" * (100 + i) for i in range(12)]
    lossy = ScriptedVehicle(blobs, listing_drop={3, 7})
    entries = LogsPlugin(lossy).entries()
    assert [e.id for e in entries] == list(range(1, 13))
    assert [e.size for e in entries] == [100 + i for i in range(12)]
    asked = [(m.start, m.end) for m in lossy.sent]
    assert asked == [(0, 0xFFFF), (3, 3), (7, 7)], f"the lost entries asked for alone: {asked}"


def test_a_missing_id_is_named() -> None:
    entries = [LogEntry(1, 5, 0), LogEntry(2, 5, 0)]
    with pytest.raises(logs.LogNotFoundError, match=r"no log 9 \(it lists ids 1-2\)"):
        logs.find_entry(entries, 9, "tcp:x")


def test_erase_leaves_an_empty_listing() -> None:
    vehicle = ScriptedVehicle([b"a" * 10, b"b" * 20])
    assert len(LogsPlugin(vehicle).entries()) == 2
    assert LogsPlugin(vehicle).erase() == []


def test_ranges_merge_and_report_gaps() -> None:
    ranges = Ranges()
    for start, end in [(0, 90), (90, 180), (360, 450), (200, 300), (170, 210)]:
        ranges.add(start, end)
    assert ranges.pairs() == [(0, 300), (360, 450)]
    assert ranges.total == 390
    assert ranges.missing(500) == [(300, 360), (450, 500)]
    ranges.add(0, 500)
    assert ranges.pairs() == [(0, 500)] and ranges.total == 500 and ranges.missing(500) == []


def test_log_ids_from_the_command_line() -> None:
    assert logs.parse_log_ids(["3", "5-7", "3"]) == [3, 5, 6, 7]
    for bad in ("0", "x", "7-5", "70000"):
        with pytest.raises(GcsUsageError, match=repr(bad)):
            logs.parse_log_ids([bad])


def test_file_names_without_a_time_and_the_progress_line() -> None:
    assert LogEntry(4, 10, 0).filename == "log_4.bin"
    progress = logs.Progress(LogEntry(3, 10_000_000, 0), 4_200_000, 0, 10.0, clock=lambda: 12.0)
    text = line(progress)
    # 42 % of 30 columns; 4.2 MB in 2 s is 2.1 MB/s, so 5.8 MB take about 2.8 s more.
    assert re.fullmatch(r"log 3 \[#{13}\.{17}\] 4\.20/10\.00 MB  2\.10 MB/s  0:03 left", text), text


def test_the_sidecar_on_disk_never_claims_more_than_the_partial_file_holds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A kill can come at any moment: whatever the sidecar says then must be on disk. With the
    # sidecar rewritten after every batch, check it at every progress call (one packet each).
    monkeypatch.setattr(logs, "SIDECAR_PERIOD_S", 0.0)
    data = blob(40 * CHUNK + 7, seed=5)

    class OneAtATime(ScriptedVehicle):
        def take(self, subscription: deque[Any], deadline: float) -> list[Any]:
            return [subscription.popleft()] if subscription else []

    vehicle = OneAtATime([data])
    [entry] = LogsPlugin(vehicle).entries()
    _, part, sidecar = logs.partial_paths(tmp_path, entry)
    checked = []

    def check(progress: logs.Progress) -> None:
        if progress.done or not sidecar.exists():
            return
        claimed = json.loads(sidecar.read_text())["received"]
        on_disk = part.read_bytes()
        for start, end in claimed:
            assert on_disk[start:end] == data[start:end], f"sidecar claims {start}-{end}"
        checked.append(sum(end - start for start, end in claimed))

    done = LogsPlugin(vehicle).download(entry, tmp_path, check)
    assert done.path.read_bytes() == data
    assert len(checked) >= 39 and checked == sorted(checked), checked


def test_a_log_cut_inside_a_record_is_reported_with_its_torn_tail(tmp_path: Path) -> None:
    from firmware_sim.wire.dataflash import SCHEMA, preamble

    whole = preamble(0) + SCHEMA["MSG"].encode(5, "hello")
    path = tmp_path / "log.bin"
    path.write_bytes(whole)
    assert log_end_note(path) is None, "a log that ends on a whole record needs no note"
    path.write_bytes(whole + SCHEMA["MSG"].encode(6, "cut")[:20])
    assert log_end_note(path) == (
        "torn tail: the last 20 bytes are a record cut short (the vehicle stopped writing "
        f"inside it: a crash or a full disk); the log reads to byte {len(whole)}"
    )
    path.write_bytes(whole + b"\xa3\x95\xfe" + bytes(30))
    note = log_end_note(path)
    assert note is not None and note.startswith("damaged DataFlash log: record of undeclared")
    path.write_bytes(b"ULog\x01\x12\x35" + bytes(100))  # PX4's format: not ours to judge
    assert log_end_note(path) is None
