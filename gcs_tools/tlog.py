"""Telemetry logs (``.tlog``) of ground-station sessions, in MAVProxy's format.

What it is for: the client's link (:class:`gcs_tools.client.link.Link`) records every MAVLink
packet of a session it is asked to record (received from the vehicle and sent by the client)
into a ``.tlog``, which pymavlink (``mavutil.mavlink_connection("x.tlog")``), MAVProxy,
MAVExplorer and ``gcs plot`` read back.

The format is MAVProxy's: each packet as it was on the wire, prefixed by its arrival (or send)
time as a big-endian unsigned 64-bit count of microseconds since the Unix epoch. Wall-clock
time is the right stamp here: a ground station's log says when things happened for a person,
and pymavlink's reader rejects stamps far from their neighbours, not from 1970.

Where logs go (:func:`open_tlog`): an option ``none`` records nothing; a name ending in
``.tlog`` is that file (appended to, so a second session never destroys the first); any other
name is a directory in which each session gets its own file named after its start time
(``gcs-20261214-134512.345.tlog``), as MAVProxy writes a fresh log per session. The ``gcs`` CLI
records into ``logs/`` of the current directory by default; the library records only when asked.

Writes are buffered and flushed at least every FLUSH_PERIOD_S, so a killed ground station
loses at most that much; every record is whole (a packet is written with its stamp in one
call).

Must not import: anything of ``firmware_sim``; no pymavlink (the packets arrive as bytes).
"""

from __future__ import annotations

import threading
import time
from datetime import datetime
from pathlib import Path
from typing import BinaryIO

from gcs_tools.errors import GcsUsageError

TLOG_SUFFIX = ".tlog"
NO_TLOG = "none"
DEFAULT_TLOG_DIR = "logs"
"""The ``gcs`` CLI's default: a fresh file per session under ``logs/`` of the current
directory (MAVProxy writes its ``mav.tlog`` in the current directory, or per-session files
under a logs directory)."""
FLUSH_PERIOD_S = 1.0
"""Buffered records reach the file at least this often (what a kill can lose)."""


def open_tlog(option: str | Path | None, now: datetime | None = None) -> TlogWriter | None:
    """The writer a session records into for ``option`` (see the module docstring): None for
    None or ``none``; the file itself, appended to, if it ends in ``.tlog``; otherwise a new
    file named after ``now`` (local time) inside that directory, created with it. Raises
    GcsUsageError for an empty option or a file that cannot be written."""
    if option is None:
        return None
    text = str(option).strip()
    if text.lower() == NO_TLOG:
        return None
    if not text:
        raise GcsUsageError("tlog option is empty: give a .tlog file, a directory or 'none'")
    path = Path(text)
    try:
        if path.suffix.lower() == TLOG_SUFFIX:
            path.parent.mkdir(parents=True, exist_ok=True)
            return TlogWriter(path, path.open("ab"))
        path.mkdir(parents=True, exist_ok=True)
        moment = now if now is not None else datetime.now()
        stem = "gcs-" + moment.strftime("%Y%m%d-%H%M%S") + f".{moment.microsecond // 1000:03d}"
        # Two sessions started in the same millisecond each get a file of their own.
        for number in range(1, 1000):
            candidate = path / (stem + (f"-{number}" if number > 1 else "") + TLOG_SUFFIX)
            try:
                return TlogWriter(candidate, candidate.open("xb"))
            except FileExistsError:
                continue
    except OSError as error:
        raise GcsUsageError(f"cannot record the tlog {path}: {error}") from None
    raise GcsUsageError(f"cannot find a free tlog name in {path}")


class TlogWriter:
    """Appends timestamped packets to one ``.tlog``. Thread-safe (the client's reader and its
    senders record concurrently); :meth:`close` is idempotent."""

    def __init__(self, path: Path, stream: BinaryIO) -> None:
        """Use :func:`open_tlog`; this takes the opened ``stream`` of ``path``."""
        self.path = path
        self._file = stream
        self._lock = threading.Lock()
        self._flushed_at = time.monotonic()
        self.packets = 0
        """Packets recorded so far."""

    def record(self, packet: bytes, time_us: int | None = None) -> None:
        """Append ``packet`` stamped ``time_us`` (µs since the epoch; default now)."""
        stamp = time.time_ns() // 1000 if time_us is None else time_us
        record = stamp.to_bytes(8, "big") + packet
        with self._lock:
            if self._file.closed:
                return
            self._file.write(record)
            self.packets += 1
            now = time.monotonic()
            if now - self._flushed_at >= FLUSH_PERIOD_S:
                self._file.flush()
                self._flushed_at = now

    def close(self) -> None:
        """Flush and close the file."""
        with self._lock:
            if not self._file.closed:
                self._file.close()
