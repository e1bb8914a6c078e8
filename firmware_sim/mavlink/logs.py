"""The MAVLink log download service: LOG_REQUEST_LIST / LOG_ENTRY, LOG_REQUEST_DATA /
LOG_DATA, LOG_ERASE, LOG_REQUEST_END (MAVLink dev guide, "Log Files (ArduPilot)").

- **Ids** are 1..N, contiguous, oldest first, over the logs on disk now (the log being written
  included, with its size at the moment of asking). LOG_ENTRY carries N as ``num_logs`` and
  ``last_log_num``, the exact size and ``time_utc`` (the file's last write). With no logs, one
  LOG_ENTRY with id 0 and num_logs 0 answers, as the spec says.
- **Data.** Any offset and count; count 0xFFFFFFFF reads to the end (of a log being written:
  to its end when the reader catches up with the writer). The last packet of a request is
  short (fewer than 90 bytes, possibly 0) unless the count ends on a 90-byte boundary inside
  the log; a request at or past the end gets one LOG_DATA of count 0 at the requested offset,
  and a request of count 0 one of count 0. A request for an id that does not exist is
  answered with STATUSTEXT only. Requests are queued per arrival and answered in order, each
  to the peer that sent it; repeated and overlapping requests are answered in full (ArduPilot
  drops a transfer when a new request arrives; a queue loses nothing the GCS asked for).
- **Allowed while armed** (ArduPilot refuses to list and download while armed; logging here
  never stops for a download). LOG_ERASE removes every log but the one being written, and
  drops the queued requests; LOG_REQUEST_END drops the requester's queued requests.

Output is budgeted: :meth:`LogService.pump` sends at most ``budget`` LOG_DATA per call and
says whether more is pending, so the caller can call again in idle time between ticks without
a download ever delaying the control loop. LOG_DATA frames are packed directly (a ``struct``
header and pymavlink's fast CRC) rather than through a pymavlink message object: ~3 µs instead
of ~27 µs per packet (``benchmarks/log_data_encode.py``), tested byte-identical to pymavlink.

Must not import: ``firmware_sim.autopilot`` (it provides the storage), ``firmware_sim.plant``.
"""

import logging
import struct
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.link import MavlinkLinks, Peer

log = logging.getLogger("mavlink")

DATA_LENGTH = 90
"""Bytes of log data in one LOG_DATA."""
TO_THE_END = 0xFFFFFFFF
LAST_ID = 0xFFFF
READ_BLOCK = DATA_LENGTH * 64
"""Bytes read from the file at once (one system call feeds 64 packets)."""
MAX_QUEUED = 256
"""Most requests waiting; more are refused with STATUSTEXT (a hostile flood, not a GCS)."""

_LOG_DATA_ID = mavlink.MAVLINK_MSG_ID_LOG_DATA
_LOG_DATA_CRC = mavlink.MAVLink_log_data_message.crc_extra
_LOG_DATA_HEAD = struct.Struct("<IHB")  # ofs, id, count: the wire order, before data[90]
_PAD = bytes(DATA_LENGTH)


class StoredLog(Protocol):
    """One log as the storage lists it."""

    @property
    def number(self) -> int:
        """Stable file number (never reused)."""

    @property
    def size(self) -> int:
        """Bytes on disk now."""

    @property
    def time_utc(self) -> int:
        """Seconds since 1970 of its last write."""


class LogStorage(Protocol):
    """Where the logs are (``autopilot.logger.LogDirectory``)."""

    def logs(self) -> Sequence[StoredLog]:
        """Every log, oldest first."""

    def read(self, number: int, offset: int, count: int) -> bytes | None:
        """Up to ``count`` bytes from ``offset``; None if the log is gone."""

    def erase(self) -> int:
        """Remove every log but the one being written."""


@dataclass
class PendingRequest:
    peer: Peer
    log_id: int
    number: int
    offset: int
    end: int | None
    """Offset where the request ends; None: the end of the log."""
    block: bytes = b""
    block_offset: int = 0


class LogService:
    """Lists, sends and erases the vehicle's logs for every ground station."""

    def __init__(
        self,
        storage: LogStorage,
        links: MavlinkLinks,
        send: Callable[[Any, Peer | None], None],
        statustext: Callable[[int, str, Peer | None], None],
    ) -> None:
        self.storage = storage
        self.links = links
        self.send = send
        self.statustext = statustext
        self.queue: deque[PendingRequest] = deque()
        self.sent_packets = 0

    # -- handlers ---------------------------------------------------------------------------

    def handle_log_request_list(self, peer: Peer, message: Any) -> None:
        logs = self.storage.logs()
        count = len(logs)
        if count == 0:
            self.send(mavlink.MAVLink_log_entry_message(0, 0, 0, 0, 0), peer)
            return
        first = max(1, int(message.start))
        last = count if int(message.end) == LAST_ID else min(int(message.end), count)
        for log_id in range(first, last + 1):
            entry = logs[log_id - 1]
            self.send(
                mavlink.MAVLink_log_entry_message(log_id, count, count, entry.time_utc, entry.size),
                peer,
            )

    def handle_log_request_data(self, peer: Peer, message: Any) -> None:
        log_id, offset, count = int(message.id), int(message.ofs), int(message.count)
        logs = self.storage.logs()
        if not 1 <= log_id <= len(logs):
            self.statustext(
                mavlink.MAV_SEVERITY_WARNING, f"LOG_REQUEST_DATA: no log {log_id}", peer
            )
            return
        if len(self.queue) >= MAX_QUEUED:
            self.statustext(
                mavlink.MAV_SEVERITY_WARNING,
                f"LOG_REQUEST_DATA: {MAX_QUEUED} requests already queued; log {log_id} "
                f"offset {offset} refused",
                peer,
            )
            return
        end = None if count == TO_THE_END else offset + count
        self.queue.append(PendingRequest(peer, log_id, logs[log_id - 1].number, offset, end))

    def handle_log_erase(self, peer: Peer, message: Any) -> None:
        self.queue.clear()
        removed = self.storage.erase()
        log.info("LOG_ERASE: %d logs removed", removed)

    def handle_log_request_end(self, peer: Peer, message: Any) -> None:
        self.queue = deque(request for request in self.queue if request.peer is not peer)

    # -- output -----------------------------------------------------------------------------

    @property
    def pending(self) -> bool:
        """Whether LOG_DATA is waiting to be sent."""
        return bool(self.queue)

    def pump(self, budget: int) -> bool:
        """Send at most ``budget`` LOG_DATA; True if more are pending."""
        while budget > 0 and self.queue:
            request = self.queue[0]
            finished = self._send_next(request)
            budget -= 1
            if finished:
                self.queue.popleft()
        return bool(self.queue)

    def _send_next(self, request: PendingRequest) -> bool:
        """Send the next packet of ``request``; True when it was its last."""
        offset = request.offset
        wanted = DATA_LENGTH if request.end is None else min(DATA_LENGTH, request.end - offset)
        start = offset - request.block_offset
        if wanted > 0 and not 0 <= start <= len(request.block) - wanted:
            block_size = (
                READ_BLOCK if request.end is None else min(READ_BLOCK, request.end - offset)
            )
            block = self.storage.read(request.number, offset, max(block_size, wanted))
            if block is None:  # erased or pruned under the request
                return True
            request.block, request.block_offset, start = block, offset, 0
        data = request.block[start : start + wanted] if wanted > 0 else b""
        self._send_data(request, offset, data)
        request.offset = offset + len(data)
        if len(data) < DATA_LENGTH:
            return True  # short: the end of the log, or of the count
        return request.end is not None and request.offset >= request.end

    def _send_data(self, request: PendingRequest, offset: int, data: bytes) -> None:
        payload = _LOG_DATA_HEAD.pack(offset, request.log_id, len(data)) + data
        if len(data) < DATA_LENGTH:
            payload += _PAD[len(data) :]
        self.links.send_packed(_LOG_DATA_ID, _LOG_DATA_CRC, payload, request.peer)
        self.sent_packets += 1
