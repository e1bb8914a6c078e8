"""The per-link stream schedulers under a link that asks for everything (issue 12, point 4): a
tick sends a link at most ``STREAM_MESSAGES_PER_TICK`` streamed messages, the longest waiting
first, the rest a tick later (counted), never in a burst; the default streams lose nothing,
and other links keep their rates."""

import socket

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.link import EndpointKind, EndpointSpec, Peer
from firmware_sim.mavlink.telemetry import (
    BUILDERS,
    DEFAULT_RATES_HZ,
    STREAM_MESSAGES_PER_TICK,
    LinkStreams,
    StreamScheduler,
)

pytestmark = pytest.mark.unit

TICK_US = 2500


def _peer(port: int, sock: socket.socket) -> Peer:
    spec = EndpointSpec(EndpointKind.UDPIN, "127.0.0.1", 0, "udpin:127.0.0.1:0")
    return Peer(spec, ("127.0.0.1", port), sock, permanent=False)


def test_a_link_asking_for_every_stream_every_tick_gets_its_share_in_turn() -> None:
    scheduler = StreamScheduler()
    for message_id in BUILDERS:
        scheduler.set_interval(message_id, 1)  # every tick
    ticks = 10 * len(BUILDERS)
    sent: dict[int, int] = dict.fromkeys(BUILDERS, 0)
    for tick in range(ticks):
        due = scheduler.due(tick * TICK_US)
        assert len(due) == STREAM_MESSAGES_PER_TICK, f"tick {tick}: {len(due)} messages"
        for message_id in due:
            sent[message_id] += 1
    share = ticks * STREAM_MESSAGES_PER_TICK // len(BUILDERS)
    assert all(abs(count - share) <= 1 for count in sent.values()), f"turns not fair: {sent}"
    assert scheduler.deferred == ticks * (len(BUILDERS) - STREAM_MESSAGES_PER_TICK)


def test_the_default_streams_lose_nothing_though_they_meet_at_whole_seconds() -> None:
    scheduler = StreamScheduler()
    seconds = 10
    sent: dict[int, int] = {}
    for tick in range(400 * seconds):
        due = scheduler.due(tick * TICK_US)
        assert len(due) <= STREAM_MESSAGES_PER_TICK
        for message_id in due:
            sent[message_id] = sent.get(message_id, 0) + 1
    expected = {m: round(rate * seconds) for m, rate in DEFAULT_RATES_HZ.items() if rate > 0}
    assert sent == expected, "every period of every default stream sent"
    assert scheduler.deferred > 0, "some waited a tick where they meet"
    assert sum(r > 0 for r in DEFAULT_RATES_HZ.values()) > STREAM_MESSAGES_PER_TICK, (
        "the default streams are more than a tick holds: the cap is exercised"
    )


def test_a_greedy_link_leaves_another_links_rates_alone() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        greedy, quiet = _peer(40001, sock), _peer(40002, sock)
        streams = LinkStreams()
        for message_id in BUILDERS:
            streams.of(greedy).set_interval(message_id, 1)
        attitude = mavlink.MAVLINK_MSG_ID_ATTITUDE
        quiet_attitudes = 0
        for tick in range(400):  # one vehicle second
            due = streams.due([greedy, quiet], tick * TICK_US)
            quiet_attitudes += quiet in due.get(attitude, [])
        assert quiet_attitudes == round(DEFAULT_RATES_HZ[attitude])
        assert streams.of(greedy).deferred == 400 * (len(BUILDERS) - STREAM_MESSAGES_PER_TICK)
        assert streams.deferred >= streams.of(greedy).deferred, "the total counts every link"
