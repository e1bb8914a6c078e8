"""The one table of zenoh quality of service for every topic of the contract.

Lockstep needs every motor command, state and fault command delivered, in order, so those
publishers block rather than drop when a queue is full. In realtime a stale motor command or
state is worthless and blocking the loop would be worse than losing it, so those two drop; a
fault command or the plant info must never be lost, so they always block. Motors and state are
latency critical: REAL_TIME priority and ``express`` (zenoh sends them at once instead of
batching them with others for up to ``transport/link/tx/queue/batching/time_limit``).

Priorities travel only on a transport with QoS enabled; on a ``lowlatency`` transport (QoS
off) there is a single queue and only ``congestion_control`` and ``express`` matter.

Must not import: anything of the project but ``firmware_sim.wire``; no numpy.
"""

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

import zenoh

from firmware_sim.wire.keys import Topic


@dataclass(frozen=True)
class TopicQos:
    """How the one publisher of a topic sends it."""

    reliability: zenoh.Reliability
    """RELIABLE: retransmitted by the transport, in order."""
    priority: zenoh.Priority
    """Queue priority on a QoS transport."""
    express: bool
    """True: send immediately, never batched with other messages."""
    congestion_lockstep: zenoh.CongestionControl
    """What a full queue does to a put in lockstep."""
    congestion_realtime: zenoh.CongestionControl
    """What a full queue does to a put in realtime."""

    def congestion_control(self, *, lockstep: bool) -> zenoh.CongestionControl:
        """The congestion control for the clock mode."""
        return self.congestion_lockstep if lockstep else self.congestion_realtime


_RELIABLE = zenoh.Reliability.RELIABLE
_BLOCK = zenoh.CongestionControl.BLOCK
_DROP = zenoh.CongestionControl.DROP

QOS_TABLE: Final[Mapping[Topic, TopicQos]] = {
    Topic.MOTORS: TopicQos(_RELIABLE, zenoh.Priority.REAL_TIME, True, _BLOCK, _DROP),
    Topic.STATE: TopicQos(_RELIABLE, zenoh.Priority.REAL_TIME, True, _BLOCK, _DROP),
    Topic.FAULT: TopicQos(_RELIABLE, zenoh.Priority.INTERACTIVE_HIGH, True, _BLOCK, _BLOCK),
    Topic.RESET: TopicQos(_RELIABLE, zenoh.Priority.INTERACTIVE_HIGH, True, _BLOCK, _BLOCK),
    Topic.INFO: TopicQos(_RELIABLE, zenoh.Priority.DATA, False, _BLOCK, _BLOCK),
}
"""QoS of every topic; a test checks that each Topic has a row."""


def publisher_options(topic: Topic, *, lockstep: bool = True) -> dict[str, Any]:
    """Keyword arguments of ``zenoh.Session.declare_publisher`` for ``topic``.

    Use as ``session.declare_publisher(key, **publisher_options(Topic.STATE))``; a realtime
    process passes ``lockstep=False`` so that a stalled reader cannot block its loop.
    """
    qos = QOS_TABLE[topic]
    return {
        "reliability": qos.reliability,
        "priority": qos.priority,
        "express": qos.express,
        "congestion_control": qos.congestion_control(lockstep=lockstep),
    }
