"""The MAVLink log download service: LOG_REQUEST_LIST / LOG_ENTRY, LOG_REQUEST_DATA /
LOG_DATA, LOG_ERASE, LOG_REQUEST_END (MAVLink dev guide, "Log Files (ArduPilot)").

- **Ids** are 1..N, contiguous, oldest first, over the logs on disk now (the log being written
  included, with its size at the moment of asking). LOG_ENTRY carries N as ``num_logs`` and
  ``last_log_num``, the exact size and ``time_utc`` (the file's last write). With no logs, one
  LOG_ENTRY with id 0 and num_logs 0 answers, as the spec says; so does a vehicle that keeps
  none (:class:`NoLogs`).
- **Data.** Any offset and count; count 0xFFFFFFFF reads to the end (of a log being written:
  to its end when the reader catches up with the writer). The last packet of a request is
  short (fewer than 90 bytes, possibly 0) unless the count ends on a 90-byte boundary inside
  the log; a request at or past the end gets one LOG_DATA of count 0 at the requested offset,
  and a request of count 0 one of count 0. A request for an id that does not exist is
  answered with STATUSTEXT only. Requests are queued per ground station (peer) and answered
  in order, each to the peer that sent it; the peers' queues are served in turn.
- **Overlap.** Bytes a request asks for that are already queued for the same peer (asked
  before and not sent yet) are not queued again: an overlapping re-request is answered once,
  by the request queued first; only its other bytes are queued (ArduPilot drops a transfer
  when a new request arrives; a queue loses nothing the GCS asked for, and answering every
  overlap in full sent twice what a station re-asks for while it is still coming, as MAVSDK
  does for the rest of a missing range). A request from offset 0 while nothing is queued for
  that peer and log starts a new download of it.
- **Allowed while armed** (ArduPilot refuses to list and download while armed; logging here
  never stops for a download). LOG_ERASE removes every log but the one being written, and
  drops the queued requests; LOG_REQUEST_END drops the requester's queued requests.

**Pacing.** A UDP peer gets LOG_DATA at the rate it takes, learnt from its requests
(:class:`SendPace`, AIMD): a request for bytes already sent to it shows it lost some, and
halves its rate (once per loss event: re-requests of bytes sent before the last cut do not
cut again); a request for bytes neither sent nor queued shows the earlier ones arrived (the
next chunk, as MAVSDK asks), and raises the rate, doubling until the first loss, then by a
step (bounded by :class:`PaceLimits`). A round of re-requests that asks only for holes
older than the last cut, once frames have gone out at the cut rate, shows those frames arrived
(a station that asks for its lowest holes first, as MAVProxy does, would have asked for them
first otherwise) and raises the rate a step, once a round: without it a station that never
asks for new bytes (MAVProxy mending the holes of its first pass) was held at the rate of
its worst moment. With no requests, the rate stays: a ground station
that asks for the whole log once and re-asks only after a silence tells nothing until the
end, so the rate every peer starts at is one a slow reader takes. That reader is MAVProxy: it
reads one datagram per pass of its main loop, re-asks after 0.7 s of silence and then for at
most 20 holes a round, so a first pass faster than it reads leaves holes it mends at about 20
datagrams a second; with its default modules it took 0.52 MB/s over TCP in issue 12's
measurement, so peers start at 0.4 MB/s (above the 0.3 MB/s it is to get over UDP; on a
machine too loaded for MAVProxy to read that fast, its first pass loses datagrams, and the
rounds that mend them halve the rate until they are whole). Clients that ask chunk by chunk
(MAVSDK: 11.5 kB; ``gcs_tools``: windows of 64.8 kB doubling to 1 MB) speed up within a few
chunks. Frames go several to a datagram (``MavlinkLinks.send_packed_many``), so a reader of
one datagram a pass reads twelve frames in it. A TCP peer is not paced: TCP's own flow
control is the pace, and a frame its full buffer refuses is kept and sent later, never lost
(a lost frame cost MAVProxy a 0.7 s silence before it re-asked).

Output is budgeted: :meth:`LogService.pump` sends at most ``budget`` LOG_DATA per call and
says whether more can go now (a peer waiting for its pace is not "more now": the next tick's
call sends it), so the caller can call again in idle time between ticks without a download
ever delaying the control loop or spinning on a paced peer. LOG_DATA frames are packed
directly (a ``struct`` header and pymavlink's fast CRC) rather than through a pymavlink message
object: ~3 µs instead of ~27 µs per packet (``benchmarks/log_data_encode.py``), tested
byte-identical to pymavlink.

Pacing uses the wall clock (``time.monotonic``), not the simulated clock: how fast a ground
station reads is a real-world question even in lockstep.

Must not import: ``firmware_sim.autopilot`` (it provides the storage), ``firmware_sim.plant``.
"""

import bisect
import itertools
import logging
import math
import struct
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.link import MAX_DATAGRAM_BYTES, EndpointKind, MavlinkLinks, Peer

log = logging.getLogger("mavlink")

DATA_LENGTH = 90
"""Bytes of log data in one LOG_DATA."""
TO_THE_END = 0xFFFFFFFF
LAST_ID = 0xFFFF
READ_BLOCK = DATA_LENGTH * 64
"""Bytes read from the file at once (one system call feeds 64 packets)."""
MAX_QUEUED = 256
"""Most requests waiting per peer; more are refused with STATUSTEXT (a hostile flood, not a
GCS)."""
LOG_DATA_FRAME_BYTES = 12 + 4 + 2 + 1 + DATA_LENGTH + 2
"""A full LOG_DATA frame in MAVLink 2: header, ofs, id, count, data, CRC."""
FRAMES_PER_DATAGRAM = MAX_DATAGRAM_BYTES // LOG_DATA_FRAME_BYTES
"""LOG_DATA frames in one UDP datagram (12)."""


@dataclass(frozen=True)
class PaceLimits:
    """The LOG_DATA rates of a UDP peer, in frames (of 90 data bytes) per wall second."""

    initial: float = 4_500.0
    """Where every peer starts: 0.4 MB/s (see the module docstring)."""
    minimum: float = 200.0
    """The floor a run of losses stops at (18 kB/s): a download always moves."""
    maximum: float = 60_000.0
    """The ceiling (5.4 MB/s), above what any ground station we test takes on loopback."""
    decrease: float = 0.5
    """A loss multiplies the rate by this. (A gentler 0.7, with a step up for each mending
    round that showed the bytes resent since the cut arrived, was tried: MAVProxy over UDP
    with its default modules was no faster, 0.10-0.13 MB/s against 0.11-0.12, alternating
    runs at load 2-5.)"""
    increase: float = 1_000.0
    """After the first loss, a request for new bytes adds this (before it, the rate doubles)."""
    burst_s: float = 0.01
    """Tokens saved while idle at most: this long at the rate, or a datagram's worth."""


class SendPace:
    """The send rate of one peer: a token bucket at an AIMD rate (see the module docstring).

    Times are wall seconds; tokens are frames.
    """

    def __init__(self, limits: PaceLimits, now: float) -> None:
        self.limits = limits
        self.rate = limits.initial
        """Frames per second now."""
        self.slow_start = True
        """Doubling on progress until the first loss."""
        self.losses = 0
        """Rate cuts so far."""
        self.cut_at = -math.inf
        """Wall time of the last cut: losses of bytes sent before it were reacted to."""
        self.changed_at = -math.inf
        """Wall time of the last cut or rise."""
        self.sent_since_cut = False
        """Whether frames went out at the rate the last cut set."""
        self._tokens = float(FRAMES_PER_DATAGRAM)
        self._at = now

    def available(self, now: float) -> int:
        """Whole frames that may go now."""
        burst = max(float(FRAMES_PER_DATAGRAM), self.rate * self.limits.burst_s)
        self._tokens = min(burst, self._tokens + (now - self._at) * self.rate)
        self._at = now
        return int(self._tokens)

    def spend(self, frames: int) -> None:
        self._tokens -= frames
        self.sent_since_cut = self.sent_since_cut or frames > 0

    def lost(self, now: float) -> None:
        """The peer re-asked for bytes sent since the last cut: cut the rate."""
        self.rate = max(self.limits.minimum, self.rate * self.limits.decrease)
        self.slow_start = False
        self.losses += 1
        self.cut_at = self.changed_at = now
        self.sent_since_cut = False

    def delivered(self, now: float) -> None:
        """The peer asked for bytes never sent: what it had was delivered; speed up."""
        if self.slow_start:
            self.rate = min(self.limits.maximum, self.rate * 2.0)
        else:
            self.rate = min(self.limits.maximum, self.rate + self.limits.increase)
        self.changed_at = now

    def recovered(self, now: float) -> bool:
        """The peer asked again only for bytes lost before the last cut, after frames went out
        at the cut rate: a station that asks for its lowest holes first (MAVProxy) would
        have asked for those frames first had they been lost, so they arrived; speed up by a
        step, at most once a :data:`RECOVERY_ROUND_S` (one round of its re-requests). True if
        the rate rose."""
        if self.slow_start or not self.sent_since_cut or now - self.changed_at < RECOVERY_ROUND_S:
            return False
        self.rate = min(self.limits.maximum, self.rate + self.limits.increase)
        self.changed_at = now
        return True


class SentBytes:
    """When each byte of one log was last sent to one peer: disjoint ``[start, end)`` runs in
    offset order, one per batch sent (a resend replaces what it covers)."""

    def __init__(self) -> None:
        self._starts: list[int] = []
        self._runs: list[tuple[int, int, float]] = []
        """(start, end, wall time sent)."""

    def add(self, start: int, end: int, at: float) -> None:
        """``[start, end)`` was sent at ``at``, over whatever was sent of it before."""
        if end <= start:
            return
        if self._runs and start == self._runs[-1][1] and at == self._runs[-1][2]:
            self._runs[-1] = (self._runs[-1][0], end, at)  # the next packet of a batch
            return
        if not self._runs or start >= self._runs[-1][1]:
            self._runs.append((start, end, at))  # the common case: the next batch of a pass
            self._starts.append(start)
            return
        # The runs that overlap [start, end) are contiguous: [first, last).
        first = bisect.bisect_right(self._starts, start) - 1
        if first < 0 or self._runs[first][1] <= start:
            first += 1
        last = bisect.bisect_left(self._starts, end)
        pieces: list[tuple[int, int, float]] = []
        if first < last and self._runs[first][0] < start:
            pieces.append((self._runs[first][0], start, self._runs[first][2]))
        pieces.append((start, end, at))
        if first < last and self._runs[last - 1][1] > end:
            pieces.append((end, self._runs[last - 1][1], self._runs[last - 1][2]))
        self._runs[first:last] = pieces
        self._starts[first:last] = [piece[0] for piece in pieces]

    def sent_at(self, start: int, end: float) -> list[float]:
        """When the bytes of ``[start, end)`` that were sent were sent (one time per run)."""
        index = max(bisect.bisect_right(self._starts, start) - 1, 0)
        times: list[float] = []
        for run_start, run_end, run_at in itertools.islice(self._runs, index, None):
            if run_start >= end:
                break
            if run_end > start:
                times.append(run_at)
        return times

    def ranges(self) -> list[tuple[int, float]]:
        """The runs as ranges (for :func:`_subtract`)."""
        return [(start, float(end)) for start, end, _at in self._runs]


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


class NoLogs:
    """The storage of a vehicle that keeps no logs (``firmware-sim --log-dir none``): a ground
    station that asks gets the answer for none (one LOG_ENTRY with id 0 and num_logs 0, a
    STATUSTEXT for a log id), as from a vehicle whose logs were erased, not the silence that
    left MAVProxy's ``log list`` and ``gcs logs list`` waiting for their timeouts."""

    def logs(self) -> Sequence[StoredLog]:
        return ()

    def read(self, number: int, offset: int, count: int) -> bytes | None:
        return None

    def erase(self) -> int:
        return 0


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


@dataclass
class PeerOutput:
    """What one peer is owed and how fast it may get it."""

    peer: Peer
    pace: SendPace | None
    """None for TCP (not paced)."""
    queue: deque[PendingRequest] = field(default_factory=deque)
    sent: dict[int, SentBytes] = field(default_factory=dict)
    """Per log number: what was sent to this peer in its current download of it."""
    retry_at: float = 0.0
    """Wall time before which nothing is tried (after a socket refused a write)."""

    def unsent(self, number: int) -> list[tuple[int, float]]:
        """The byte ranges of log ``number`` queued and not sent yet (``inf``: to the end)."""
        return [
            (request.offset, math.inf if request.end is None else request.end)
            for request in self.queue
            if request.number == number
        ]


LOSS_AGE_S = 0.02
"""Bytes sent less than this long before a request asks for them again are not counted lost:
the peer cannot have seen them missing yet (MAVSDK re-asks for the rest of a range while it
is still arriving)."""
RECOVERY_ROUND_S = 0.7
"""A rate rises on recovery (:meth:`SendPace.recovered`) at most this often: MAVProxy's silence
before a round of re-requests, so one round raises it once however many holes it asks for."""
SOCKET_RETRY_S = 0.001
"""A write the socket refused (a full TCP buffer) is tried again after this long (the next
tick in realtime), not in a loop."""

_LOG_DATA_ID = mavlink.MAVLINK_MSG_ID_LOG_DATA
_LOG_DATA_CRC = mavlink.MAVLink_log_data_message.crc_extra
_LOG_DATA_HEAD = struct.Struct("<IHB")  # ofs, id, count: the wire order, before data[90]
_PAD = bytes(DATA_LENGTH)


@dataclass
class _Packet:
    request: PendingRequest
    offset: int
    data: bytes
    last: bool
    """The request's last packet (short, or its count met)."""


class LogService:
    """Lists, sends and erases the vehicle's logs for every ground station."""

    def __init__(
        self,
        storage: LogStorage,
        links: MavlinkLinks,
        send: Callable[[Any, Peer | None], None],
        statustext: Callable[[int, str, Peer | None], None],
        limits: PaceLimits | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.storage = storage
        self.links = links
        self.send = send
        self.statustext = statustext
        self.limits = limits if limits is not None else PaceLimits()
        self._clock = clock
        self.outputs: dict[Peer, PeerOutput] = {}
        """Every peer that asked for data, in the order they first did."""
        self._turn = 0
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
        output = self._output(peer)
        if len(output.queue) >= MAX_QUEUED:
            self.statustext(
                mavlink.MAV_SEVERITY_WARNING,
                f"LOG_REQUEST_DATA: {MAX_QUEUED} requests already queued; log {log_id} "
                f"offset {offset} refused",
                peer,
            )
            return
        stored = logs[log_id - 1]
        number = stored.number
        end = None if count == TO_THE_END else offset + count
        if count == 0 or offset >= stored.size:
            # Answered by one empty LOG_DATA: nothing to overlap, nothing learnt.
            output.queue.append(PendingRequest(peer, log_id, number, offset, end))
            return
        queued = output.unsent(number)
        if offset == 0 and not queued:
            output.sent.pop(number, None)  # a new download of this log
        else:
            self._learn(output, number, offset, math.inf if end is None else end, queued)
        for start, stop in _subtract(offset, math.inf if end is None else end, queued):
            output.queue.append(
                PendingRequest(peer, log_id, number, start, None if stop == math.inf else int(stop))
            )

    def handle_log_erase(self, peer: Peer, message: Any) -> None:
        for output in self.outputs.values():
            output.queue.clear()
            output.sent.clear()
        removed = self.storage.erase()
        log.info("LOG_ERASE: %d logs removed", removed)

    def handle_log_request_end(self, peer: Peer, message: Any) -> None:
        output = self.outputs.get(peer)
        if output is not None:
            output.queue.clear()
            output.sent.clear()

    def _output(self, peer: Peer) -> PeerOutput:
        output = self.outputs.get(peer)
        if output is None or not output.peer.connected:
            paced = peer.kind is not EndpointKind.TCPIN
            pace = SendPace(self.limits, self._clock()) if paced else None
            output = PeerOutput(peer, pace)
            self.outputs[peer] = output
        return output

    def _learn(
        self,
        output: PeerOutput,
        number: int,
        start: int,
        end: float,
        queued: list[tuple[int, float]],
    ) -> None:
        """What a request for ``[start, end)`` of log ``number`` tells of ``output``'s link:
        bytes sent and asked again were lost (a rate cut, unless they were sent before the
        last cut, or too recently for the peer to know: :data:`LOSS_AGE_S`); bytes neither
        sent nor queued mean what was sent before them arrived (a rate rise)."""
        pace = output.pace
        if pace is None:
            return
        sent = output.sent.get(number)
        if sent is not None:
            times = sent.sent_at(start, end)
            if times:
                now = self._clock()
                if any(pace.cut_at < at <= now - LOSS_AGE_S for at in times):
                    pace.lost(now)
                    log.debug("LOG_DATA to %s: bytes %d.. asked again, lost: %.0f frames/s",
                              output.peer, start, pace.rate)  # fmt: skip
                elif all(at <= pace.cut_at for at in times) and pace.recovered(now):
                    log.debug("LOG_DATA to %s: bytes %d.. lost before the cut asked, what "
                              "followed it delivered: %.0f frames/s",
                              output.peer, start, pace.rate)  # fmt: skip
                return
        fresh = _subtract(start, end, queued)
        if sent is not None:
            fresh = [piece for run in fresh for piece in _subtract(*run, sent.ranges())]
        if fresh:
            pace.delivered(self._clock())
            log.debug("LOG_DATA to %s: new bytes %d.. asked, delivered: %.0f frames/s",
                      output.peer, start, pace.rate)  # fmt: skip

    # -- output -----------------------------------------------------------------------------

    @property
    def pending(self) -> bool:
        """Whether LOG_DATA is waiting to be sent (now or once a pace allows)."""
        return any(output.queue for output in self.outputs.values())

    def pump(self, budget: int) -> bool:
        """Send at most ``budget`` LOG_DATA; True if more could go now (see the module
        docstring: a peer waiting for its pace or for its socket is not counted)."""
        if not self.outputs:
            return False  # no download: nothing to forget or send (most ticks, twice each)
        now = self._clock()
        self._forget_gone()
        waiting = [output for output in self.outputs.values() if output.queue]
        if not waiting:
            return False
        self._turn = (self._turn + 1) % len(waiting)
        order = waiting[self._turn :] + waiting[: self._turn]
        for output in order:
            if budget <= 0:
                break
            budget -= self._serve(output, budget, now)
        return any(self._allowance(output, now, FRAMES_PER_DATAGRAM) > 0 for output in order)

    def _allowance(self, output: PeerOutput, now: float, budget: int) -> int:
        """Frames ``output`` may be sent now, at most ``budget``: none while its socket
        refuses; for a paced peer what its tokens allow, in whole datagrams (a datagram's
        worth of tokens is waited for, also by a tail shorter than a datagram: at most
        12 / rate, 2.7 ms at the initial rate)."""
        if not output.queue or not output.peer.connected or now < output.retry_at:
            return 0
        if output.pace is None:
            return budget
        tokens = min(budget, output.pace.available(now))
        if budget < FRAMES_PER_DATAGRAM:
            return tokens  # a caller's small round is honoured as it is
        return tokens - tokens % FRAMES_PER_DATAGRAM

    def _serve(self, output: PeerOutput, budget: int, now: float) -> int:
        """Send ``output`` what it may have now; the frames sent."""
        allowance = self._allowance(output, now, budget)
        if allowance <= 0:
            return 0
        packets = self._peek(output, allowance)
        if not packets:
            return 0
        payloads = []
        for packet in packets:
            payload = _LOG_DATA_HEAD.pack(packet.offset, packet.request.log_id, len(packet.data))
            payload += packet.data
            if len(packet.data) < DATA_LENGTH:
                payload += _PAD[len(packet.data) :]
            payloads.append(payload)
        taken = self.links.send_packed_many(_LOG_DATA_ID, _LOG_DATA_CRC, payloads, output.peer)
        if taken < len(packets):
            output.retry_at = now + SOCKET_RETRY_S
        if output.pace is not None:
            output.pace.spend(taken)
        for packet in packets[:taken]:
            request = packet.request
            request.offset = packet.offset + len(packet.data)
            if packet.data:
                output.sent.setdefault(request.number, SentBytes()).add(
                    packet.offset, request.offset, now
                )
            if packet.last:
                output.queue.popleft()
        self.sent_packets += taken
        return taken

    def _peek(self, output: PeerOutput, limit: int) -> list[_Packet]:
        """The next ``limit`` packets of ``output``'s queue (at most), without sending them;
        requests whose log is gone are dropped."""
        packets: list[_Packet] = []
        for request in list(output.queue):
            if len(packets) >= limit:
                break
            taken = self._packets_of(request, limit - len(packets))
            if taken is None:  # erased or pruned under the request
                if not packets:
                    output.queue.popleft()
                    continue
                break
            packets.extend(taken)
            if not taken or not taken[-1].last:
                break
        return packets

    def _packets_of(self, request: PendingRequest, limit: int) -> list[_Packet] | None:
        """Up to ``limit`` packets of ``request`` from its current offset; None if its log is
        gone."""
        packets: list[_Packet] = []
        offset = request.offset
        while len(packets) < limit:
            wanted = DATA_LENGTH if request.end is None else min(DATA_LENGTH, request.end - offset)
            start = offset - request.block_offset
            if wanted > 0 and not 0 <= start <= len(request.block) - wanted:
                block_size = (
                    READ_BLOCK if request.end is None else min(READ_BLOCK, request.end - offset)
                )
                block = self.storage.read(request.number, offset, max(block_size, wanted))
                if block is None:
                    return packets if packets else None
                request.block, request.block_offset, start = block, offset, 0
            data = request.block[start : start + wanted] if wanted > 0 else b""
            end_of_count = request.end is not None and offset + len(data) >= request.end
            last = len(data) < DATA_LENGTH or end_of_count
            packets.append(_Packet(request, offset, data, last))
            offset += len(data)
            if last:
                break
        return packets

    def _forget_gone(self) -> None:
        """Drop the state (and queue) of peers the link has forgotten: a TCP client that
        left, a UDP remote silent too long."""
        gone = [peer for peer in self.outputs if not peer.connected]
        for peer in gone:
            del self.outputs[peer]


def _subtract(
    start: float, end: float, taken: Sequence[tuple[float, float]]
) -> list[tuple[int, float]]:
    """``[start, end)`` less every range of ``taken`` (``inf`` ends: to the end), in order."""
    pieces: list[tuple[float, float]] = [(start, end)]
    for cut_start, cut_end in sorted(taken):
        kept: list[tuple[float, float]] = []
        for piece_start, piece_end in pieces:
            if cut_end <= piece_start or cut_start >= piece_end:
                kept.append((piece_start, piece_end))
                continue
            if piece_start < cut_start:
                kept.append((piece_start, cut_start))
            if cut_end < piece_end:
                kept.append((cut_end, piece_end))
        pieces = kept
    return [(int(a), b) for a, b in pieces if b > a]
