"""The log service's output rules in process (``firmware_sim.mavlink.logs``), with a scripted
link and clock: the per-peer pace (AIMD: halved on a re-request that shows loss, doubled then
stepped up on a request for new bytes, bounded, tokens at the rate), the overlap rule (an
overlapping re-request is answered once), TCP's refused writes kept, not lost. The protocol
over real sockets is in ``tests/protocol/test_log_download.py``."""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink import logs
from firmware_sim.mavlink.link import Peer, parse_endpoint
from firmware_sim.mavlink.logs import (
    DATA_LENGTH,
    FRAMES_PER_DATAGRAM,
    LOSS_AGE_S,
    RECOVERY_ROUND_S,
    LogService,
    PaceLimits,
    SendPace,
)

LIMITS = PaceLimits(initial=1000.0, minimum=100.0, maximum=5000.0, decrease=0.5, increase=300.0)
SIZE = 90 * 400
"""The scripted log: 400 full packets."""


@dataclass(frozen=True)
class Stored:
    number: int
    size: int
    time_utc: int = 1_700_000_000


class Storage:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def logs(self) -> list[Stored]:
        return [Stored(7, len(self.data))]

    def read(self, number: int, offset: int, count: int) -> bytes | None:
        return self.data[offset : offset + count]

    def erase(self) -> int:
        return 0


class Link:
    """Takes every frame (or refuses the next ``refuse`` calls) and keeps what each peer got:
    (LOG_DATA offset, count) in order."""

    def __init__(self) -> None:
        self.got: dict[Peer, list[tuple[int, int]]] = {}
        self.refuse = 0

    def send_packed_many(
        self, message_id: int, crc_extra: int, payloads: Sequence[bytes], peer: Peer
    ) -> int:
        assert message_id == mavlink.MAVLINK_MSG_ID_LOG_DATA and len(payloads) > 0
        if self.refuse:
            self.refuse -= 1
            return 0
        for payload in payloads:
            offset, _log_id, count = struct.unpack_from("<IHB", payload)
            self.got.setdefault(peer, []).append((offset, count))
        return len(payloads)


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Scene:
    def __init__(self, kind: str = "udpin") -> None:
        self.data = bytes(range(256)) * (SIZE // 256) + bytes(SIZE % 256)
        self.link = Link()
        self.clock = Clock()
        self.service = LogService(Storage(self.data), self.link, self._send, self._text, LIMITS,
                                  self.clock)  # type: ignore[arg-type]  # fmt: skip
        self.peer = Peer(parse_endpoint(f"{kind}:127.0.0.1:14550"), ("127.0.0.1", 5000), None,  # type: ignore[arg-type]
                         permanent=False)  # fmt: skip
        self.texts: list[str] = []

    def _send(self, message: Any, peer: Peer | None) -> None:
        pass

    def _text(self, severity: int, text: str, peer: Peer | None) -> None:
        self.texts.append(text)

    def request(self, offset: int, count: int) -> None:
        message = mavlink.MAVLink_log_request_data_message(1, 1, 1, offset, count)
        self.service.handle_log_request_data(self.peer, message)

    def drain(self, step_s: float = 0.05) -> None:
        """Pump, letting wall time pass, until nothing is queued."""
        for _ in range(100_000):
            if not self.service.pending:
                return
            self.clock.now += step_s
            self.service.pump(36)
        raise AssertionError("the queue never drained")

    def got(self) -> list[tuple[int, int]]:
        return self.link.got.get(self.peer, [])

    @property
    def pace(self) -> SendPace:
        pace = self.service.outputs[self.peer].pace
        assert pace is not None
        return pace


def packets(start: int, end: int) -> list[tuple[int, int]]:
    return [(offset, min(DATA_LENGTH, end - offset)) for offset in range(start, end, DATA_LENGTH)]


# --- the pace -------------------------------------------------------------------------------


def test_the_rate_doubles_until_a_loss_then_halves_and_steps_within_its_bounds() -> None:
    pace = SendPace(LIMITS, 0.0)
    assert pace.rate == 1000.0
    rates = []
    for _ in range(3):
        pace.delivered(0.0)
        rates.append(pace.rate)
    assert rates == [2000.0, 4000.0, 5000.0], "doubling in slow start, capped at the maximum"
    pace.lost(1.0)
    assert (pace.rate, pace.slow_start, pace.losses) == (2500.0, False, 1)
    pace.delivered(1.0)
    assert pace.rate == 2800.0, "after a loss, a delivery adds a step"
    for _ in range(10):
        pace.lost(2.0)
    assert pace.rate == 100.0, "losses stop at the minimum"


def test_tokens_accrue_at_the_rate_up_to_a_burst() -> None:
    pace = SendPace(PaceLimits(initial=10_000.0, burst_s=0.01), 0.0)
    assert pace.available(0.0) == FRAMES_PER_DATAGRAM, "a peer starts with one datagram"
    pace.spend(FRAMES_PER_DATAGRAM)
    assert pace.available(0.001) == 10, "1 ms at 10000 frames/s"
    assert pace.available(10.0) == 100, "idle time saves at most 10 ms of the rate"


# --- the overlap rule -----------------------------------------------------------------------


def test_an_overlapping_re_request_is_answered_once() -> None:
    scene = Scene()
    scene.request(0, 90 * 100)
    scene.request(90 * 50, 90 * 100)  # half queued already, half new
    scene.request(90 * 10, 90 * 20)  # all queued already
    scene.drain()
    assert scene.got() == packets(0, 90 * 150), "each byte once, in the order asked"


def test_bytes_already_sent_are_sent_again_when_asked_again() -> None:
    scene = Scene()
    scene.request(0, 90 * 20)
    scene.drain()
    scene.request(90 * 5, 90 * 2)  # sent already: lost on the way, so sent again
    scene.drain()
    assert scene.got() == packets(0, 90 * 20) + packets(90 * 5, 90 * 7)


# --- learning the rate from requests --------------------------------------------------------


def test_a_re_request_of_sent_bytes_cuts_the_rate_once_per_loss_event() -> None:
    scene = Scene()
    scene.request(0, SIZE)
    scene.drain()
    assert scene.pace.losses == 0 and scene.pace.rate == LIMITS.initial, "one request: no news"
    # The station reports two holes at once (as MAVProxy does after a silence): one cut.
    scene.request(90 * 10, 90 * 12)
    scene.request(90 * 50, 90 * 12)
    assert (scene.pace.losses, scene.pace.rate) == (1, 500.0)
    # A hole of the same pass asked for at once was sent before the cut: no second cut.
    scene.request(90 * 200, 90 * 12)
    assert (scene.pace.losses, scene.pace.rate) == (1, 500.0)
    scene.drain()
    # Bytes resent after the cut and asked for again: a new loss, a second cut.
    scene.request(90 * 10, 90 * 12)
    assert (scene.pace.losses, scene.pace.rate) == (2, 250.0)


def test_a_round_asking_only_for_holes_older_than_the_cut_raises_the_rate_once() -> None:
    """MAVProxy asks for its lowest holes first: a round of re-requests that skips what was
    resent at the cut rate shows it arrived."""
    scene = Scene()
    scene.request(0, SIZE)
    scene.drain()
    scene.request(90 * 10, 90 * 12)  # round 1: a loss, one cut to 500
    scene.drain()  # the hole resent at 500 frames/s
    scene.clock.now += RECOVERY_ROUND_S  # MAVProxy's silence before its next round
    scene.request(90 * 100, 90 * 12)  # round 2: holes of the first pass only
    scene.request(90 * 200, 90 * 12)
    assert (scene.pace.losses, scene.pace.rate) == (1, 800.0), "one step for the round"
    scene.drain()
    scene.clock.now += RECOVERY_ROUND_S
    scene.request(90 * 300, 90 * 12)  # round 3: more old holes, what round 2 got arrived
    assert scene.pace.rate == 1100.0
    scene.request(90 * 100, 90 * 12)  # but bytes resent in round 2 asked again: a cut
    assert (scene.pace.losses, scene.pace.rate) == (2, 550.0)


def test_old_holes_asked_before_anything_went_out_at_the_cut_rate_do_not_raise_it() -> None:
    scene = Scene()
    scene.request(0, SIZE)
    scene.drain()
    scene.request(90 * 10, 90 * 12)  # a cut, and nothing resent yet
    scene.clock.now += 2 * RECOVERY_ROUND_S
    scene.request(90 * 100, 90 * 12)
    assert scene.pace.rate == 500.0


def test_bytes_asked_again_right_after_they_were_sent_are_not_counted_lost() -> None:
    scene = Scene()
    scene.request(0, 90 * 24)
    scene.service.pump(36)
    scene.clock.now += LOSS_AGE_S / 2  # too soon for the station to have seen them missing
    scene.request(90 * 12, 90 * 12)
    assert scene.pace.losses == 0


def test_a_request_for_new_bytes_raises_the_rate() -> None:
    scene = Scene()
    scene.request(0, 90 * 100)  # a new download: no news yet
    scene.drain()
    assert scene.pace.rate == LIMITS.initial
    scene.request(90 * 100, 90 * 100)  # the next chunk: the first arrived
    assert scene.pace.rate == 2 * LIMITS.initial
    scene.drain()
    assert scene.got() == packets(0, 90 * 200)


def test_a_paced_peer_waits_for_its_tokens_and_the_pump_says_so() -> None:
    scene = Scene()
    scene.request(0, SIZE)
    assert not scene.service.pump(36), "after one datagram's worth, nothing more may go now"
    assert len(scene.got()) == FRAMES_PER_DATAGRAM
    assert not scene.service.pump(36), "no busy loop on the pace"
    assert len(scene.got()) == FRAMES_PER_DATAGRAM
    scene.clock.now += FRAMES_PER_DATAGRAM / LIMITS.initial
    scene.service.pump(36)
    assert len(scene.got()) == 2 * FRAMES_PER_DATAGRAM, "a datagram per 12 ms at 1000 frames/s"


# --- TCP --------------------------------------------------------------------------------------


def test_a_tcp_peer_is_not_paced_and_a_refused_write_loses_nothing() -> None:
    scene = Scene("tcpin")
    scene.request(0, SIZE)
    assert scene.service.outputs[scene.peer].pace is None
    scene.link.refuse = 1
    assert not scene.service.pump(36), "refused: tried again later, not in a loop"
    assert scene.got() == []
    scene.clock.now += logs.SOCKET_RETRY_S
    scene.service.pump(36 * 1000)
    assert scene.got() == packets(0, SIZE), "all of it, once, in order"


@pytest.mark.parametrize("kind", ["udpin", "tcpin"])
def test_request_end_drops_the_peers_queue(kind: str) -> None:
    scene = Scene(kind)
    scene.request(0, SIZE)
    scene.service.handle_log_request_end(scene.peer, None)
    assert not scene.service.pending
