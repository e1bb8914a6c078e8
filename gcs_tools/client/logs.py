"""Onboard logs, the client's ``vehicle.logs``: list, download to disk with resume, erase.

What it is for: :class:`LogsPlugin` (and the ``gcs logs`` CLI through it) fetches the
DataFlash logs a vehicle keeps, with the MAVLink log protocol (devguide ``services/log.md``),
as ArduPilot and PX4 serve it:

- **list**: LOG_REQUEST_LIST (ids 0..0xFFFF), answered by one LOG_ENTRY per log, ids 1..N with
  ``num_logs`` N (one LOG_ENTRY with id 0 and ``num_logs`` 0 when there is none). Entries still
  missing when the answers go quiet are asked for one by one (LOG_REQUEST_LIST id..id).
- **download**: LOG_REQUEST_DATA for the ranges still missing, answered by LOG_DATA of up to
  90 bytes each (``count`` 0: the offset is at or past the end). Each packet is written at its
  offset straight into ``<file>.part``; which ranges have arrived is kept in memory and, at
  least every SIDECAR_PERIOD_S and whenever the download stops, in the small sidecar
  ``<file>.part.json`` (after the data it describes is on disk). A round asks for what is
  missing up to a window beyond the first missing byte (WINDOW_START_BYTES, doubling each
  round to WINDOW_MAX_BYTES), so that a round ends while the download goes on: each round's
  request for new bytes tells a vehicle that paces its sending (ours) that what it sent
  arrived, and a request for bytes it sent that they were lost, which is how it learns the
  rate this station takes. The next round starts as soon as the last packet of the round's
  last request arrives (a vehicle answers requests in order; a vehicle that replaces a
  transfer on a new request, as ArduPilot does, is never asked twice at once by a clean
  round), or when the stream goes quiet for GAP_QUIET_S (that packet was lost too): then the
  holes behind the furthest byte received, which are lost for sure, and after TAIL_QUIET_S of
  silence a short probe beyond it (asking again for data that is only late would have a
  vehicle that queues requests send it twice). Done
  when every byte of the LOG_ENTRY size has arrived; the file is then checked against that
  size, synced and renamed to its final name, and the sidecar removed. An interrupted or
  timed-out download leaves the partial file and its sidecar: the same download later fetches
  only what is missing, if the vehicle still lists a log of that id, size and time (otherwise
  it starts over).
- **erase**: LOG_ERASE (the protocol has no answer), confirmed by listing again.
- **end**: LOG_REQUEST_END, which lets a vehicle resume logging it paused for the transfer.

Files are named as QGroundControl names them, ``log_<id>_<UTC time>.bin`` (``log_<id>.bin``
for a vehicle that does not know the time), so a second log with the same id after an erase
does not overwrite the first.

The plugin reaches the vehicle through :class:`MessageLink`, the part of
:class:`gcs_tools.client.link.Link` it uses, so that a unit test can serve it a scripted
vehicle in process.

Errors: LogNotFoundError, LogDownloadError, GcsTimeoutError (the partial file is kept).

Must not import: ``firmware_sim``; another module of this package but ``link`` (for types
only).
"""

from __future__ import annotations

import bisect
import contextlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.errors import GcsError, GcsTimeoutError, GcsUsageError

Message = Any
"""A pymavlink message object (pymavlink ships no type information)."""

LIST_ALL = (0, 0xFFFF)
"""LOG_REQUEST_LIST start and end of every log."""
DATA_CHUNK = 90
"""Bytes in a full LOG_DATA."""
LIST_QUIET_S = 0.5
"""A listing silent this long asks again for the entries still missing."""
GAP_QUIET_S = 0.5
"""A download silent this long requests again the ranges still missing."""
WINDOW_START_BYTES = 720 * DATA_CHUNK
"""The first round asks for at most this much (64.8 kB, whole packets) beyond the first
missing byte."""
WINDOW_MAX_BYTES = 16 * WINDOW_START_BYTES
"""Each round's window doubles up to this (1.04 MB, about a third of a second at 3 MB/s)."""
MAX_GAP_REQUESTS = 64
"""At most this many ranges are requested at once (the first ones missing): a lossy link
that left thousands of holes is mended over several rounds instead of flooding the vehicle."""
TAIL_QUIET_S = 2.0
"""Beyond the furthest byte received, data is asked for again only after this long without
any (the vehicle may just be busy: a second request would have it all sent twice)."""
TAIL_PROBE = 16 * DATA_CHUNK
"""Bytes of that probe; once it is answered, the round is over and the rest is asked for."""
SIDECAR_PERIOD_S = 1.0
"""The partial file is synced and the sidecar rewritten at least this often, so a killed
download loses at most this much of what it received."""
SIDECAR_FORMAT = "gcs-log-partial 1"
PART_SUFFIX = ".part"
SIDECAR_SUFFIX = ".part.json"


class LogNotFoundError(GcsError, LookupError):
    """The vehicle lists no log of the id asked for."""


class LogDownloadError(GcsError, RuntimeError):
    """The vehicle's data contradicts its listing (a log shorter than its LOG_ENTRY size)."""


class MessageLink(Protocol):
    """What this module needs of a link (:class:`gcs_tools.client.link.Link` has it)."""

    url: str
    timeout_s: float
    target_system: int
    target_component: int

    def send(self, message: Message) -> None: ...

    def subscribe(
        self, types: set[str], match: Callable[[Message], bool] | None = None
    ) -> contextlib.AbstractContextManager[Any]: ...

    def take(self, subscription: Any, deadline: float) -> list[Message]: ...


@dataclass(frozen=True)
class LogEntry:
    """One log the vehicle lists (a LOG_ENTRY)."""

    id: int
    """1..N, as the vehicle numbers its logs now."""
    size: int
    """Bytes."""
    time_utc: int
    """Seconds since the Unix epoch of the log's start; 0 if the vehicle does not know."""

    @property
    def filename(self) -> str:
        """``log_<id>_<YYYY-MM-DD_HH-MM-SS>.bin`` (UTC), ``log_<id>.bin`` without a time."""
        if self.time_utc <= 0:
            return f"log_{self.id}.bin"
        moment = datetime.fromtimestamp(self.time_utc, UTC)
        return f"log_{self.id}_{moment.strftime('%Y-%m-%d_%H-%M-%S')}.bin"

    def when(self) -> str:
        """The start time for a person (UTC), or ``unknown``."""
        if self.time_utc <= 0:
            return "unknown"
        return datetime.fromtimestamp(self.time_utc, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


@dataclass
class Progress:
    """How a download is going; handed to the progress callback."""

    entry: LogEntry
    received: int = 0
    """Bytes of the log on disk so far (resumed ones included)."""
    resumed: int = 0
    """Bytes that were already on disk from an earlier, interrupted download."""
    started: float = field(default_factory=time.monotonic)
    """Monotonic time the download started."""
    requests: int = 0
    """LOG_REQUEST_DATA sent."""
    retries: int = 0
    """Of them, those that asked again for data lost on the way."""
    done: bool = False
    clock: Callable[[], float] = field(default=time.monotonic, repr=False, compare=False)
    """The clock of ``started`` (monotonic seconds)."""

    @property
    def elapsed_s(self) -> float:
        return self.clock() - self.started

    @property
    def rate_bytes_s(self) -> float:
        """Bytes per second fetched by this download (resumed bytes not counted)."""
        elapsed = self.elapsed_s
        return (self.received - self.resumed) / elapsed if elapsed > 0 else 0.0

    @property
    def remaining_s(self) -> float:
        """Estimated seconds left at the current rate (inf before any data arrived)."""
        rate = self.rate_bytes_s
        missing = self.entry.size - self.received
        return missing / rate if rate > 0 else (0.0 if missing == 0 else math.inf)


ProgressCallback = Callable[[Progress], None]


@dataclass(frozen=True)
class Download:
    """What :meth:`LogsPlugin.download` did."""

    entry: LogEntry
    path: Path
    """The complete file."""
    fetched: int
    """Bytes received in this download (0 if the file was already complete)."""
    resumed: int
    """Bytes that an earlier, interrupted download had already stored."""
    seconds: float
    requests: int
    """LOG_REQUEST_DATA sent."""
    retries: int
    """Of them, those that asked again for data lost on the way."""

    @property
    def skipped(self) -> bool:
        """The file was already complete; nothing was fetched."""
        return self.fetched == 0 and self.resumed == self.entry.size


class Ranges:
    """Disjoint sorted half-open byte ranges [start, end): what has arrived."""

    def __init__(self, pairs: list[tuple[int, int]] | None = None) -> None:
        self._starts: list[int] = []
        self._ends: list[int] = []
        self.total = 0
        """Bytes covered."""
        for start, end in pairs or []:
            self.add(start, end)

    def add(self, start: int, end: int) -> None:
        """Cover [start, end); overlaps merge."""
        if end <= start:
            return
        if self._ends and start == self._ends[-1]:  # the common case: the stream's next packet
            self._ends[-1] = end
            self.total += end - start
            return
        # Every range that touches [start, end) merges into one.
        first = bisect.bisect_left(self._ends, start)
        last = bisect.bisect_right(self._starts, end)
        if first < last:
            start = min(start, self._starts[first])
            end = max(end, self._ends[last - 1])
            self.total -= sum(self._ends[i] - self._starts[i] for i in range(first, last))
        self._starts[first:last] = [start]
        self._ends[first:last] = [end]
        self.total += end - start

    def pairs(self) -> list[tuple[int, int]]:
        return list(zip(self._starts, self._ends, strict=True))

    def missing(self, size: int) -> list[tuple[int, int]]:
        """The ranges of [0, size) not covered."""
        gaps: list[tuple[int, int]] = []
        position = 0
        for start, end in zip(self._starts, self._ends, strict=True):
            if start >= size:
                break
            if start > position:
                gaps.append((position, start))
            position = max(position, end)
        if position < size:
            gaps.append((position, size))
        return gaps


# --- entries and files ------------------------------------------------------------------------


def find_entry(entries: list[LogEntry], identifier: int, url: str) -> LogEntry:
    """The entry of ``identifier``; LogNotFoundError naming it and the ids there are."""
    for entry in entries:
        if entry.id == identifier:
            return entry
    there = f"ids 1-{entries[-1].id}" if entries else "no logs"
    raise LogNotFoundError(f"{url} has no log {identifier} (it lists {there})")


def _read_sidecar(sidecar: Path, part: Path, entry: LogEntry) -> Ranges | None:
    """The ranges an earlier download of ``entry`` stored, or None (none, or another log)."""
    try:
        record = json.loads(sidecar.read_text())
        if record.get("format") != SIDECAR_FORMAT or (
            record.get("id"),
            record.get("size"),
            record.get("time_utc"),
        ) != (entry.id, entry.size, entry.time_utc):
            return None
        ranges = Ranges([(int(a), int(b)) for a, b in record["received"]])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    stored = ranges.pairs()
    if not part.exists() or (stored and part.stat().st_size < stored[-1][1]):
        return None  # the sidecar claims bytes the partial file does not hold: trust neither
    return ranges


def _write_sidecar(sidecar: Path, entry: LogEntry, ranges: Ranges) -> None:
    """Rewrite the sidecar atomically (temp file, fsync, rename)."""
    record = {
        "format": SIDECAR_FORMAT,
        "id": entry.id,
        "size": entry.size,
        "time_utc": entry.time_utc,
        "received": ranges.pairs(),
    }
    temporary = sidecar.with_name(sidecar.name + ".tmp")
    with temporary.open("w") as stream:
        json.dump(record, stream)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(temporary, sidecar)


def partial_paths(directory: Path, entry: LogEntry) -> tuple[Path, Path, Path]:
    """The final file of ``entry`` in ``directory``, its partial file and its sidecar."""
    final = directory / entry.filename
    return (
        final,
        final.with_name(final.name + PART_SUFFIX),
        final.with_name(final.name + SIDECAR_SUFFIX),
    )


def _fetch(
    link: MessageLink,
    entry: LogEntry,
    stream: Any,
    ranges: Ranges,
    state: Progress,
    progress: ProgressCallback | None,
    timeout: float,
    sidecar: Path,
) -> None:
    """Request and store every missing byte of ``entry``; see :meth:`LogsPlugin.download`."""
    size = entry.size

    window = WINDOW_START_BYTES
    asked_to = 0
    """End of the furthest byte requested in this download: a request below it asks again."""

    def request(wanted: list[tuple[int, int]]) -> int:
        """Request ``wanted`` (the first MAX_GAP_REQUESTS), cut at the round's window; the end
        of the last (the round's end), 0 if nothing was asked."""
        nonlocal window, asked_to
        if wanted:
            limit = wanted[0][0] + window
            wanted = [(start, min(end, limit)) for start, end in wanted if start < limit]
            window = min(WINDOW_MAX_BYTES, window * 2)
        last = 0
        for start, end in wanted[:MAX_GAP_REQUESTS]:
            link.send(
                mavlink2.MAVLink_log_request_data_message(
                    link.target_system, link.target_component, entry.id, start, end - start
                )
            )
            if start < asked_to:
                state.retries += 1
            state.requests += 1
            asked_to = max(asked_to, end)
            last = end
        return last

    with link.subscribe({"LOG_DATA"}, lambda m: int(m.id) == entry.id) as subscription:
        if ranges.total >= size:
            return
        round_end = request(ranges.missing(size))
        # End of the furthest byte received in this download: the vehicle answers in order,
        # so a hole behind it was lost, while what lies beyond may still be on its way.
        head = 0
        now = time.monotonic()
        last_data = now
        quiet_at = now + GAP_QUIET_S
        saved_at = now
        while ranges.total < size:
            batch = link.take(subscription, min(quiet_at, last_data + timeout))
            now = time.monotonic()
            round_over = False
            for message in batch:
                count = int(message.count)
                offset = int(message.ofs)
                if count == 0:
                    if offset < size:
                        raise LogDownloadError(
                            f"log {entry.id} from {link.url} ends at byte {offset} but its "
                            f"LOG_ENTRY said {size} bytes"
                        )
                    continue
                end = min(offset + count, size)
                if end <= offset:
                    continue
                stream.seek(offset)
                stream.write(bytes(message.data[: end - offset]))
                ranges.add(offset, end)
                head = max(head, end)
                # The last packet of the round's last request: the round is over, and what is
                # still missing was lost.
                round_over = round_over or end == round_end
            state.received = ranges.total
            if round_over and ranges.total < size:
                round_end = request(ranges.missing(size))
            if batch:
                last_data = now
                quiet_at = now + GAP_QUIET_S
                if progress is not None:
                    progress(state)
                if now - saved_at >= SIDECAR_PERIOD_S:
                    stream.flush()
                    os.fsync(stream.fileno())
                    _write_sidecar(sidecar, entry, ranges)
                    saved_at = now
                continue
            silent = now - last_data
            if silent >= timeout:
                gaps = ranges.missing(size)
                raise GcsTimeoutError(
                    f"LOG_DATA of log {entry.id} from {link.url}",
                    timeout,
                    f"received {ranges.total} of {size} bytes, {len(gaps)} range(s) missing "
                    f"from byte {gaps[0][0]}; the partial file is kept: the same download "
                    "again resumes it",
                )
            if now < quiet_at:
                continue
            missing = ranges.missing(size)
            if head == 0:
                wanted = missing  # nothing came at all: the requests themselves were lost
            else:
                # Holes behind the head are lost; the rest may only be late (a busy vehicle)
                # and asking for it again would have it sent twice, so it is probed with a
                # short request only after a long silence.
                wanted = [(a, b) for a, b in missing if b <= head]
                tail = [(a, b) for a, b in missing if b > head]
                if tail and silent >= TAIL_QUIET_S:
                    a, b = tail[0]
                    wanted.append((a, min(b, a + TAIL_PROBE)))
            if wanted:
                round_end = request(wanted)
            quiet_at = now + GAP_QUIET_S


def parse_log_ids(texts: list[str]) -> list[int]:
    """Log ids from the command line (``3``, ``2-5``); GcsUsageError naming a bad one."""
    ids: list[int] = []
    for text in texts:
        low, _, high = text.partition("-")
        try:
            first = int(low)
            last = int(high) if high else first
        except ValueError:
            raise GcsUsageError(f"log id {text!r} is not a number or a range N-M") from None
        if first < 1 or last < first or last > 0xFFFF:
            raise GcsUsageError(f"log id {text!r} is not in 1-65535 (or a range N-M, N <= M)")
        ids.extend(range(first, last + 1))
    return list(dict.fromkeys(ids))


# --- the plugin -------------------------------------------------------------------------------


class LogsPlugin:
    """The vehicle's onboard logs (``vehicle.logs``)."""

    def __init__(self, link: MessageLink) -> None:
        self._link = link

    def entries(self, timeout_s: float | None = None) -> list[LogEntry]:
        """Every onboard log the vehicle lists, by id (LOG_REQUEST_LIST / LOG_ENTRY);
        GcsTimeoutError naming the ids still missing if the listing is not whole in
        ``timeout_s`` seconds."""
        link = self._link
        timeout = link.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout
        entries: dict[int, LogEntry] = {}
        count: int | None = None
        requests = 0

        def request(start: int, end: int) -> None:
            nonlocal requests
            link.send(
                mavlink2.MAVLink_log_request_list_message(
                    link.target_system, link.target_component, start, end
                )
            )
            requests += 1

        with link.subscribe({"LOG_ENTRY"}) as subscription:
            request(*LIST_ALL)
            quiet_at = time.monotonic() + LIST_QUIET_S
            while count is None or len(entries) < count:
                batch = link.take(subscription, min(deadline, quiet_at))
                now = time.monotonic()
                for message in batch:
                    count = int(message.num_logs)
                    identifier = int(message.id)
                    if count > 0 and identifier > 0:
                        entries[identifier] = LogEntry(
                            identifier, int(message.size), int(message.time_utc)
                        )
                if batch:
                    quiet_at = now + LIST_QUIET_S
                    continue
                if now >= deadline:
                    detail = "no LOG_ENTRY arrived"
                    if count is not None:
                        missing = [i for i in range(1, count + 1) if i not in entries]
                        detail = f"{len(entries)} of {count} entries; missing ids {missing[:20]}"
                    raise GcsTimeoutError(
                        f"the log list of {link.url}",
                        timeout,
                        f"{detail}; sent {requests} requests",
                    )
                if count is None:
                    request(*LIST_ALL)
                else:
                    for identifier in range(1, count + 1):
                        if identifier not in entries:
                            request(identifier, identifier)
                quiet_at = now + LIST_QUIET_S
        return [entries[i] for i in sorted(entries)]

    def download(
        self,
        entry: LogEntry,
        directory: Path | str,
        progress: ProgressCallback | None = None,
        timeout_s: float | None = None,
    ) -> Download:
        """Download ``entry`` into ``directory`` (LOG_REQUEST_DATA / LOG_DATA, see the module
        docstring) and return what was done; GcsTimeoutError after ``timeout_s`` s of silence,
        LogDownloadError for a log shorter than its listing.

        ``timeout_s`` (default the link's) bounds the silence, not the whole download: it raises
        GcsTimeoutError once no data has come for that long, keeping the partial file and its
        sidecar for a later resume. A file of the entry's name and size already in ``directory``
        is taken as done (``progress`` is not called). ``progress`` is called after each batch of
        data that arrives (a batch is what queued since the last; keep it cheap) and once at the
        end. Raises LogDownloadError if the vehicle ends the log
        before its listed size.
        """
        link = self._link
        timeout = link.timeout_s if timeout_s is None else timeout_s
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        final, part, sidecar = partial_paths(directory, entry)
        started = time.monotonic()
        if final.exists() and final.stat().st_size == entry.size:
            return Download(entry, final, 0, entry.size, 0.0, 0, 0)
        ranges = _read_sidecar(sidecar, part, entry)
        if ranges is None:
            ranges = Ranges()
            part.write_bytes(b"")
            sidecar.unlink(missing_ok=True)
        state = Progress(entry, ranges.total, ranges.total, started)
        stream = part.open("r+b")
        try:
            _fetch(link, entry, stream, ranges, state, progress, timeout, sidecar)
            stream.truncate(entry.size)
            stream.flush()
            os.fsync(stream.fileno())
        except BaseException:
            # Interrupted, timed out, refused: keep what arrived for a resume.
            with contextlib.suppress(OSError):
                stream.flush()
                os.fsync(stream.fileno())
                _write_sidecar(sidecar, entry, ranges)
            raise
        finally:
            stream.close()
        on_disk = part.stat().st_size
        if on_disk != entry.size or ranges.total != entry.size:
            raise LogDownloadError(
                f"log {entry.id} from {link.url}: {on_disk} bytes on disk, {ranges.total} "
                f"received, but LOG_ENTRY said {entry.size}"
            )
        os.replace(part, final)
        sidecar.unlink(missing_ok=True)
        state.done = True
        if progress is not None:
            progress(state)
        return Download(
            entry,
            final,
            entry.size - state.resumed,
            state.resumed,
            time.monotonic() - started,
            state.requests,
            state.retries,
        )

    def erase(self, timeout_s: float | None = None) -> list[LogEntry]:
        """Erase every onboard log (LOG_ERASE) and return what the vehicle lists afterwards (a
        vehicle may keep the log it is writing); GcsTimeoutError."""
        link = self._link
        link.send(mavlink2.MAVLink_log_erase_message(link.target_system, link.target_component))
        return self.entries(timeout_s)

    def end_transfer(self) -> None:
        """LOG_REQUEST_END: the transfer is over (a vehicle may resume logging it paused)."""
        link = self._link
        link.send(
            mavlink2.MAVLink_log_request_end_message(link.target_system, link.target_component)
        )
