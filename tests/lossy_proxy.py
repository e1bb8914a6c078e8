"""A seeded, lossy UDP proxy for the protocol tests: it sits between a ground station and the
vehicle's ``udpin`` endpoint and drops, duplicates and reorders datagrams in both directions.

The ground station connects to ``udpout:127.0.0.1:<proxy.port>``; the proxy forwards its
datagrams to the vehicle from a socket of its own, and the vehicle's answers back to the
ground station. Each direction draws its fate from its own ``random.Random(seed)``, per
datagram: dropped with probability ``drop``, else sent twice with probability ``duplicate``,
else held back with probability ``reorder`` and sent after the next datagram of its direction
(or after ``hold_s`` if none comes, so a held datagram is late, never lost). The telemetry the
vehicle streams shares the downlink, so which datagram a fate falls on varies from run to run;
the rates do not.

:meth:`LossyProxy.blackhole_after` cuts the link completely once the ground station has sent a
given number of frames of one message (an upload abandoned halfway).

Counters say what the proxy did, so that a test can assert the loss it meant to test happened.
Must not import: anything of the project (a test helper that knows only UDP and MAVLink framing).
"""

from __future__ import annotations

import random
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field

HOLD_S = 0.02
"""How long a datagram held back for reordering waits for a successor before it goes alone."""
MAVLINK2_MARKER = 0xFD
MAVLINK1_MARKER = 0xFE


@dataclass
class DirectionCounters:
    """What happened to the datagrams of one direction."""

    received: int = 0
    forwarded: int = 0
    """Datagrams sent on, duplicates included."""
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0


@dataclass
class Rates:
    """Probabilities per datagram, each in [0, 1]."""

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} rate {value} is not in [0, 1]")


@dataclass
class _Direction:
    rates: Rates
    random: random.Random
    counters: DirectionCounters = field(default_factory=DirectionCounters)
    held: bytes | None = None
    held_since: float = 0.0


def message_id(datagram: bytes) -> int | None:
    """The message id of the first MAVLink frame of ``datagram``, None if it is not one."""
    if len(datagram) >= 10 and datagram[0] == MAVLINK2_MARKER:
        return datagram[7] | datagram[8] << 8 | datagram[9] << 16
    if len(datagram) >= 6 and datagram[0] == MAVLINK1_MARKER:
        return datagram[5]
    return None


class LossyProxy:
    """A UDP proxy on 127.0.0.1 to the vehicle's ``udpin`` port ``vehicle_port``.

    ``uplink`` rates apply to datagrams from the ground station, ``downlink`` ones to the
    vehicle's; both are seeded from ``seed``. Runs a thread until :meth:`close`.
    """

    def __init__(self, vehicle_port: int, seed: int, uplink: Rates, downlink: Rates) -> None:
        self._vehicle = ("127.0.0.1", vehicle_port)
        self._client_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._client_side.bind(("127.0.0.1", 0))
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind(("127.0.0.1", 0))
        self._vehicle_side.connect(self._vehicle)
        self.port: int = self._client_side.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        """Where a ground station connects."""
        self.up = _Direction(uplink, random.Random(f"{seed}-up"))
        self.down = _Direction(downlink, random.Random(f"{seed}-down"))
        self._client: tuple[str, int] | None = None
        self._cut_after: tuple[int, int] | None = None
        self._cut = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._client_side, selectors.EVENT_READ, "up")
        self._selector.register(self._vehicle_side, selectors.EVENT_READ, "down")
        self._thread = threading.Thread(target=self._run, name="lossy-proxy", daemon=True)
        self._thread.start()

    @property
    def uplink(self) -> DirectionCounters:
        return self.up.counters

    @property
    def downlink(self) -> DirectionCounters:
        return self.down.counters

    def blackhole_after(self, message: int, frames: int) -> None:
        """Drop everything, both ways, once the ground station has sent ``frames`` more
        datagrams of message id ``message`` (those still pass)."""
        with self._lock:
            self._cut_after = (message, frames)
            self._cut = frames <= 0

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._selector.close()
        self._client_side.close()
        self._vehicle_side.close()

    def __enter__(self) -> LossyProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the proxy thread ---------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._selector.select(HOLD_S / 2):
                try:
                    if key.data == "up":
                        data, address = self._client_side.recvfrom(65536)
                        self._client = address
                        self._pass(self.up, data)
                    else:
                        data = self._vehicle_side.recv(65536)
                        self._pass(self.down, data)
                except OSError:
                    continue  # an ICMP error from a port nobody listens on yet
            now = time.monotonic()
            for direction in (self.up, self.down):
                if direction.held is not None and now - direction.held_since >= HOLD_S:
                    self._send(direction, direction.held)
                    direction.held = None

    def _pass(self, direction: _Direction, data: bytes) -> None:
        counters = direction.counters
        counters.received += 1
        with self._lock:
            if self._cut:
                counters.dropped += 1
                return
            if direction is self.up and self._cut_after is not None:
                wanted, left = self._cut_after
                if message_id(data) == wanted:
                    self._cut_after = (wanted, left - 1)
                    self._cut = left - 1 <= 0  # this one still passes
        rates, draw = direction.rates, direction.random.random()
        if draw < rates.drop:
            counters.dropped += 1
        elif draw < rates.drop + rates.duplicate:
            counters.duplicated += 1
            self._send(direction, data)
            self._send(direction, data)
        elif draw < rates.drop + rates.duplicate + rates.reorder and direction.held is None:
            counters.reordered += 1
            direction.held = data
            direction.held_since = time.monotonic()
            return  # the next datagram overtakes it
        else:
            self._send(direction, data)
        if direction.held is not None:
            self._send(direction, direction.held)
            direction.held = None

    def _send(self, direction: _Direction, data: bytes) -> None:
        try:
            if direction is self.up:
                self._vehicle_side.send(data)
            elif self._client is not None:
                self._client_side.sendto(data, self._client)
            else:
                return
        except OSError:
            return
        direction.counters.forwarded += 1
