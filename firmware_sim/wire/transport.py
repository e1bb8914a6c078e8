"""zenoh sessions, publishers and a fast timed receive for the plant <-> firmware contract.

``open_session`` opens a peer-mode session on explicit endpoints (loopback by default) with
multicast scouting off, so that nothing leaves the host unless asked to; a zenoh config file
may be given for anything else (TLS, access control, other interfaces, or ``mode: "client"``:
every link through one router, ``router``); its security settings are checked first
(``security``).

``Inbox`` is the receiving end of one key. zenoh-python 1.x offers no receive with a timeout
(``Handler.recv()`` blocks until a sample arrives, ``try_recv()`` never blocks). Ways for a
Python thread to wait, measured with ``benchmarks/zenoh_roundtrip.py --waiters`` (median
round trip between two processes on a 2-vCPU VM, same run):

* ``Handler.recv()`` of a ``RingChannel``, no timeout possible: 137 µs (the floor);
* a ``Callback`` feeding ``queue.SimpleQueue.get(timeout)``: 177-183 µs, direct
  (``indirect=False``) or not: one more thread wake-up plus a GIL hand-over per sample;
* spinning on ``try_recv()``: 53 µs median but 2.8-3.4 ms p99 and two cores burnt: the
  spinning threads starve zenoh's own threads and the other process.

So ``Inbox.receive`` blocks in the Rust ``RingChannel`` (no GIL held, one wake-up per sample;
141 µs in the same run) and a per-inbox watchdog thread enforces the deadline: when it
expires, the watchdog publishes a session-local DELETE sample on the same key carrying a
wake-up token, which unblocks ``recv()``; ``receive`` recognises the token and raises
``WireTimeoutError``. The watchdog sleeps until the deadline of the receive in progress, so
in a steady loop it wakes about once per timeout, not once per sample. ``spin_s`` adds a
bounded ``try_recv()`` poll before blocking, for a host with cores to spare (200 µs of spin:
59 µs median, 410 µs p99 on the same VM); it is off by default.

A ``RingChannel`` (drop oldest when full) is used rather than a ``FifoChannel`` because a full
FIFO blocks the zenoh network thread, which would stall every other key on the link; lockstep
detects any loss from the frame counters.

Must not import: anything of the project but ``firmware_sim.wire``; numpy is not needed.
"""

import itertools
import math
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import zenoh

from firmware_sim.wire import security
from firmware_sim.wire.errors import WireClosedError, WireConfigError, WireTimeoutError
from firmware_sim.wire.keys import parse_key
from firmware_sim.wire.qos import publisher_options
from firmware_sim.wire.records import Record, encode

DEFAULT_LISTEN: Final = ("tcp/127.0.0.1:0",)
"""Where a session listens when neither the caller nor a config file says: loopback only, on
an ephemeral port (peers that connect to it learn it through gossip)."""

RUNTIME_ENV: Final = "ZENOH_RUNTIME"
"""Environment variable with which zenoh sizes its tokio runtimes, read once per process."""


@dataclass(frozen=True)
class TransportTuning:
    """Transport settings, chosen with ``benchmarks/zenoh_roundtrip.py --sweep``.

    Measured on a 2-vCPU VM (64 B ping / 264 B pong, paired runs): lowlatency with QoS off
    took 0.82 of the round trip of zenoh's defaults, and adding one RX runtime thread 0.72;
    ``express`` made no measurable difference. Both peers of a link should use the same
    values; mismatched peers still connect, on a transport without lowlatency and QoS.
    """

    lowlatency: bool = True
    """``transport/unicast/lowlatency``: no TX queue and batching task, no priorities. It does
    not fragment: a message must fit one batch (64 KiB), which every record does."""
    qos: bool = False
    """``transport/unicast/qos/enabled``: per-priority queues; zenoh refuses it together with
    ``lowlatency``."""
    runtime: str | None = "(rx: (worker_threads: 1))"
    """Default for ``ZENOH_RUNTIME`` (RON) if the environment does not set it; None: leave
    zenoh's default. It only takes effect if set before the process opens its first session
    (zenoh reads it once); an empty ``ZENOH_RUNTIME`` makes zenoh panic."""

    def __post_init__(self) -> None:
        if self.lowlatency and self.qos:
            raise WireConfigError("zenoh cannot combine lowlatency with qos: disable one")


DEFAULT_TUNING: Final = TransportTuning()

QUEUED_TUNING: Final = TransportTuning(lowlatency=False, qos=True)
"""zenoh's own transport (a TX queue and task per link, priorities), for a session that many
peers join while it publishes: a plant world of several vehicles, and the instances that join
it. On the lowlatency transport, eclipse-zenoh 1.10.2 froze a realtime world of 32 in about
one start in five while its instances joined: the plant's put waited for the routing tables,
and the accepting thread, inside the lowlatency transport's ``block_in_place``, for the
gateway lock (DESIGN.md, the plant link, with the figures)."""


def _endpoint_list(value: Any, mode: str) -> list[str]:
    """An endpoints value of a config (a list, or a per-mode dict) as the list for ``mode``."""
    if isinstance(value, dict):
        value = value.get(mode) or []
    return [str(endpoint) for endpoint in value]


def _load(config_file: str | None) -> zenoh.Config:
    if not config_file:
        return zenoh.Config()
    try:
        config = zenoh.Config.from_file(config_file)
    except zenoh.ZError as err:
        text = str(err)
        if "Invalid configuration" in text or "correctly deserialized, but it is invalid" in text:
            # zenoh's check after parsing names no setting and prints the whole config, secrets
            # included: say instead what it checks there.
            text = (
                "zenoh refuses it after parsing, naming no setting; it checks there the "
                "settings that go in pairs, such as transport/auth/usrpwd user and password"
            )
        raise WireConfigError(f"zenoh config file {config_file}: {text}") from err
    security.resolve_relative_files(config, config_file)
    return config


CLIENT_CONNECT_TIMEOUT_MS: Final = 30_000
"""How long a client's session open waits for its router (zenoh's default for a client is
0: it fails at once when the router is not up yet). Bounded, because the open blocks in
zenoh, deaf to Ctrl-C; long enough for a router started at the same time."""


def _client_settings(config: zenoh.Config, listen: Sequence[str]) -> None:
    """A client listens nowhere unless told (it reaches everyone through its router: our
    loopback listen default does not apply) and waits for its router at start. Reconnecting
    to a router that restarts needs no setting: a client whose router link closes reconnects
    by itself, on ``connect/retry`` (measured with
    eclipse-zenoh 1.10: a router killed and started again on its endpoint is rejoined within
    the retry period, and the declarations of the client are declared again on it)."""
    value, insert = security.config_value, security.set_config_value
    if listen:
        insert(config, "listen/endpoints", list(listen))
    elif isinstance(value(config, "listen/endpoints"), dict):  # zenoh's per-mode default
        insert(config, "listen/endpoints", [])
    if value(config, "connect/timeout_ms") in (None, {}):  # unset: zenoh's per-mode default
        insert(config, "connect/timeout_ms", CLIENT_CONNECT_TIMEOUT_MS)


def build_config(
    listen: Sequence[str] | None = (),
    connect: Sequence[str] | None = (),
    config_file: str | None = None,
    *,
    default_listen: Sequence[str] = DEFAULT_LISTEN,
    default_connect: Sequence[str] = (),
    vehicle: str | None = None,
    tuning: TransportTuning = DEFAULT_TUNING,
    mode: str | None = None,
) -> zenoh.Config:
    """The zenoh config of ``open_session``; see there. Raises WireConfigError."""
    listen, connect = list(listen or ()), list(connect or ())
    source = f"file {config_file}" if config_file else "(built-in defaults)"
    config = _load(config_file)
    value, insert = security.config_value, security.set_config_value
    try:
        # Our defaults fill only what the file leaves unset (null), so a file can choose
        # client mode, multicast scouting or anything else.
        if mode is not None:
            insert(config, "mode", mode)
        elif value(config, "mode") is None:
            insert(config, "mode", "peer")
        mode = str(value(config, "mode"))  # zenoh refuses a mode it has not, naming it
        if mode != "peer":
            # Every client joins one router: the case of QUEUED_TUNING, on both ends of each
            # link (a lowlatency router's clients on the queued one stayed lost after a
            # router restart in 2 of 3 runs of tests/e2e/test_across_hosts.py).
            tuning = QUEUED_TUNING
        if value(config, "scouting/multicast/enabled") is None:
            insert(config, "scouting/multicast/enabled", False)
        if value(config, "scouting/gossip/enabled") is None:
            # Gossip lets a third peer (a ground tool, another vehicle) that connects to one
            # of two linked peers learn the other; it needs no multicast.
            insert(config, "scouting/gossip/enabled", True)
        if value(config, "connect/retry") is None:
            # Plant and firmware may start in either order: retry fast, then every second.
            insert(
                config,
                "connect/retry",
                {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2},
            )
        # A default endpoint takes the file's protocol (tls/ with protocols: ["tls"]).
        scheme = security.default_scheme(config)
        if mode == "client":
            _client_settings(config, listen)
        elif listen:
            insert(config, "listen/endpoints", list(listen))
        elif isinstance(value(config, "listen/endpoints"), dict):
            # Still zenoh's per-mode default (all interfaces): restrict it to loopback.
            defaults = [security.with_scheme(e, scheme) for e in default_listen]
            insert(config, "listen/endpoints", defaults)
        file_connect = _endpoint_list(value(config, "connect/endpoints"), mode)
        if not connect and not file_connect:
            connect = [security.with_scheme(e, scheme) for e in default_connect]
        if connect:
            merged = file_connect + [
                endpoint for endpoint in connect if endpoint not in file_connect
            ]
            insert(config, "connect/endpoints", merged)

        insert(config, "transport/unicast/lowlatency", tuning.lowlatency)
        insert(config, "transport/unicast/qos/enabled", tuning.qos)
    except zenoh.ZError as err:
        raise WireConfigError(
            f"zenoh config {source} (listen {listen}, connect {connect}) is not acceptable: {err}"
        ) from err
    listen_endpoints, connect_endpoints = endpoints(config)
    if mode == "client" and not connect_endpoints:
        raise WireConfigError(
            f"zenoh config {source}: mode client: no connect endpoint: give the router's "
            "(--zenoh-connect tls/ROUTER:7447)"
        )
    security.check_security(config, source, listen_endpoints, connect_endpoints, vehicle=vehicle)
    return config


_UNSPECIFIED_HOSTS: Final = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}

UNIX_SOCKET_SCHEME: Final = "unixsock-stream"
"""zenoh's Unix-domain stream sockets: between two processes of one host, a round trip costs
about three fifths of loopback TCP's (``benchmarks/zenoh_roundtrip.py --unix``), as the
kernel runs no TCP for it. zenoh blocks on a full one where over TCP it drops or waits (see
DESIGN.md, the plant link), so only a lockstep plant child uses one."""


def unix_socket_endpoint(path: Path) -> str:
    """The zenoh endpoint of a Unix-domain socket at ``path``."""
    return f"{UNIX_SOCKET_SCHEME}/{path}"


def is_unix_socket(endpoint: str) -> bool:
    """Whether ``endpoint`` is a Unix-domain socket's (reachable from this host only)."""
    return endpoint.startswith(UNIX_SOCKET_SCHEME + "/")


def local_connect_endpoint(listen_endpoint: str) -> str:
    """Where a process on this host connects to reach ``listen_endpoint``: the loopback
    address for a listener on all interfaces (``tls/0.0.0.0:7447`` -> ``tls/127.0.0.1:7447``,
    the address a certificate names; ``0.0.0.0`` is no host to verify a name against)."""
    scheme, _, address = listen_endpoint.partition("/")
    host, separator, port = address.rpartition(":")
    if separator and host in _UNSPECIFIED_HOSTS:
        return f"{scheme}/{_UNSPECIFIED_HOSTS[host]}:{port}"
    return listen_endpoint


def endpoints(config: zenoh.Config) -> tuple[list[str], list[str]]:
    """The (listen, connect) endpoints of a config for its mode."""
    mode = str(security.config_value(config, "mode") or "peer")
    return (
        _endpoint_list(security.config_value(config, "listen/endpoints"), mode),
        _endpoint_list(security.config_value(config, "connect/endpoints"), mode),
    )


def open_session(
    listen: Sequence[str] | None = (),
    connect: Sequence[str] | None = (),
    config_file: str | None = None,
    *,
    default_listen: Sequence[str] = DEFAULT_LISTEN,
    default_connect: Sequence[str] = (),
    vehicle: str | None = None,
    tuning: TransportTuning = DEFAULT_TUNING,
) -> zenoh.Session:
    """Open a zenoh session for the contract.

    Peer mode, multicast scouting off, gossip on, listening on ``listen`` and connecting to
    ``connect`` (retried in the background until the other side is up). A ``config_file``
    (JSON5) is loaded first, its relative file names taken relative to its folder: explicit
    ``listen`` replaces its listen endpoints, explicit ``connect`` is added to its connect
    endpoints, and our defaults fill only what it leaves unset (mode, multicast, gossip,
    connect retry; ``default_listen``, ``tcp/127.0.0.1:0`` unless the caller says, and
    ``default_connect``, both with the protocol of the file's ``transport/link/protocols``).
    The security settings are checked first (``security.check_security``; ``vehicle``: the
    vehicle this process serves, whose keys an access control must allow).
    ``tuning`` always sets ``transport/unicast/lowlatency`` and ``qos/enabled`` (pass
    ``TransportTuning(lowlatency=False, qos=True, runtime=None)`` for zenoh's own defaults)
    and ``ZENOH_RUNTIME`` unless the environment already does; a client or router session
    takes ``QUEUED_TUNING`` whatever it asks for.
    Raises WireConfigError for an unreadable file, a setting that cannot work (naming the
    file and the setting), a bad endpoint or a port already in use.
    """
    config = build_config(
        listen,
        connect,
        config_file,
        default_listen=default_listen,
        default_connect=default_connect,
        vehicle=vehicle,
        tuning=tuning,
    )
    return open_config(config, config_file, tuning=tuning)


def open_config(
    config: zenoh.Config,
    config_file: str | None = None,
    *,
    tuning: TransportTuning = DEFAULT_TUNING,
) -> zenoh.Session:
    """Open a session on a config from ``build_config``; see ``open_session``."""
    if tuning.runtime is not None:
        # Measured: one RX worker thread instead of two saves a thread hand-over per sample.
        os.environ.setdefault(RUNTIME_ENV, tuning.runtime)
    listen, connect = endpoints(config)
    try:
        return zenoh.open(config)
    except zenoh.ZError as err:
        raise WireConfigError(
            f"cannot open a zenoh session (listen {listen}, connect {connect}, "
            f"file {config_file!r}): {err}"
        ) from err


class Outbox:
    """The publisher of one key, with the QoS of its topic from the table in ``qos``."""

    def __init__(self, session: zenoh.Session, key: str, *, lockstep: bool) -> None:
        _vehicle, topic = parse_key(key)
        self._key = key
        self._publisher = session.declare_publisher(
            key, **publisher_options(topic, lockstep=lockstep)
        )

    @property
    def key(self) -> str:
        """The key this outbox writes."""
        return self._key

    def publish(self, record: Record, frame: int, time_us: int) -> None:
        """Encode ``record`` with header ``frame`` and ``time_us`` and put it."""
        self._publisher.put(encode(record, frame, time_us))

    def put(self, payload: bytes) -> None:
        """Put already encoded bytes."""
        self._publisher.put(payload)

    def close(self) -> None:
        """Undeclare the publisher (a no-op once the session is closed)."""
        self._publisher.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub lacks -> None

    def __enter__(self) -> "Outbox":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


_WAKE_PREFIX: Final = b"fcsim-inbox-wake:"
_inbox_ids = itertools.count(1)


class Inbox:
    """The receiving end of one key: a timed blocking ``receive`` and a non-blocking ``latest``.

    Samples queue in a ring of ``capacity`` (the oldest is dropped when it is full). One
    thread at a time may receive; ``close`` may be called from any thread and wakes a
    receiver with WireClosedError.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        capacity: int = 16,
        *,
        spin_s: float = 0.0,
        allowed_origin: zenoh.Locality = zenoh.Locality.ANY,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"Inbox capacity must be at least 1, got {capacity}")
        self._spin_s = 0.0
        self.spin_s = spin_s
        self._session = session
        self._key = key
        self._subscriber = session.declare_subscriber(
            key, zenoh.handlers.RingChannel(capacity), allowed_origin=allowed_origin
        )
        # Receive on the handler, not on the Subscriber: Subscriber.recv() keeps the subscriber
        # borrowed while it blocks, so another thread could not undeclare it ("Already
        # borrowed"); a blocked Handler.recv() is woken by the undeclare instead.
        self._handler = self._subscriber.handler
        self._prefix = _WAKE_PREFIX + b"%d:" % next(_inbox_ids)
        self._closed = False
        # Watchdog state, shared under the GIL; see the module docstring.
        self._generation = 0
        self._armed = 0  # generation of the receive in progress, 0 when none
        self._fired = 0  # generation the watchdog last woke
        self._deadline = 0.0
        self._sleep_until = math.inf  # deadline the watchdog sleeps to, inf when idle
        self._cond = threading.Condition()
        self._watchdog: threading.Thread | None = None

    @property
    def key(self) -> str:
        """The key this inbox receives."""
        return self._key

    @property
    def spin_s(self) -> float:
        """How long :meth:`receive` polls before it blocks, s (0: it blocks at once)."""
        return self._spin_s

    @spin_s.setter
    def spin_s(self, spin_s: float) -> None:
        if not 0.0 <= spin_s < 1.0:
            raise ValueError(f"Inbox spin_s must be in [0, 1) s, got {spin_s}")
        self._spin_s = spin_s

    def receive(self, timeout_s: float) -> bytes:
        """The payload of the next sample, waiting at most ``timeout_s`` of wall-clock time.

        Raises WireTimeoutError naming the key and the timeout, or WireClosedError.
        """
        if self._closed:
            raise WireClosedError(f"{self._key}: inbox is closed")
        # A sample may be queued already (always so for a publisher of the same session,
        # which zenoh delivers inside its put): then no watchdog, no wait.
        payload = self.next_nowait()
        if payload is not None:
            return payload
        if timeout_s <= 0:
            raise WireTimeoutError(f"{self._key}: no sample within {timeout_s} s")
        deadline = time.monotonic() + timeout_s
        if self._spin_s > 0:
            payload = self._spin(min(self._spin_s, timeout_s))
            if payload is not None:
                return payload
        self._generation = generation = self._generation + 1
        self._deadline = deadline
        self._armed = generation  # after the deadline: the watchdog reads them the other way
        if self._watchdog is None:
            self._start_watchdog()
        elif deadline < self._sleep_until:
            # The watchdog sleeps past our deadline (idle, or a longer earlier timeout). In a
            # steady loop every deadline is later than the last, so this lock is rarely taken.
            with self._cond:
                self._cond.notify()
        handler = self._handler
        try:
            while True:
                sample = handler.recv()
                attachment = sample.attachment
                if attachment is None:
                    return sample.payload.to_bytes()
                token = attachment.to_bytes()
                if not token.startswith(_WAKE_PREFIX):
                    return sample.payload.to_bytes()  # someone else's attachment
                if token == self._prefix + b"%d" % generation:
                    raise WireTimeoutError(
                        f"{self._key}: no sample within {timeout_s} s (wall clock)"
                    )
                # A stale wake-up of an earlier receive, or another inbox's: keep waiting.
        except zenoh.ZError as err:
            raise WireClosedError(
                f"{self._key}: inbox closed while waiting ({'by close()' if self._closed else err})"
            ) from err
        finally:
            self._armed = 0

    def _spin(self, spin_s: float) -> bytes | None:
        """Poll for up to ``spin_s``; try_recv() releases the GIL on every call."""
        clock = time.perf_counter
        end = clock() + spin_s
        while clock() < end:
            payload = self.next_nowait()
            if payload is not None:
                return payload
        return None

    def next_nowait(self) -> bytes | None:
        """The payload of the next queued sample, or None at once if there is none."""
        handler = self._handler
        try:
            while True:
                sample = handler.try_recv()
                if sample is None:
                    return None
                payload = self._payload_of(sample)
                if payload is not None:
                    return payload
        except zenoh.ZError as err:
            raise WireClosedError(f"{self._key}: inbox is closed") from err

    def latest(self) -> bytes | None:
        """The newest queued payload, discarding older ones; None if none arrived since the
        last receive/latest call. Never blocks (for the realtime loop)."""
        if self._closed:
            raise WireClosedError(f"{self._key}: inbox is closed")
        newest: bytes | None = None
        while True:
            payload = self.next_nowait()
            if payload is None:
                return newest
            newest = payload

    def _payload_of(self, sample: zenoh.Sample) -> bytes | None:
        attachment = sample.attachment
        if attachment is not None and attachment.to_bytes().startswith(_WAKE_PREFIX):
            return None  # a wake-up token, not data
        return sample.payload.to_bytes()

    def close(self) -> None:
        """Stop the watchdog and undeclare the subscriber; a blocked receive raises
        WireClosedError. Idempotent."""
        if self._closed:
            return
        self._closed = True
        with self._cond:
            self._cond.notify_all()
        watchdog = self._watchdog
        if watchdog is not None and watchdog is not threading.current_thread():
            watchdog.join()
        self._subscriber.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub lacks -> None

    def __enter__(self) -> "Inbox":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _start_watchdog(self) -> None:
        self._watchdog = threading.Thread(
            target=self._watch, name=f"inbox-watchdog {self._key}", daemon=True
        )
        self._watchdog.start()

    def _watch(self) -> None:
        """Watchdog thread: wake the receive in progress when its deadline passes."""
        cond = self._cond
        with cond:
            while not self._closed:
                generation = self._armed
                waiting = generation not in (0, self._fired)
                deadline = self._deadline if waiting else math.inf
                # Announce the sleep target, then look again: a receiver that arms after the
                # second look reads this target and notifies if its deadline is earlier.
                self._sleep_until = deadline
                if generation != self._armed or (waiting and deadline != self._deadline):
                    continue
                if not waiting:
                    cond.wait()
                    continue
                remaining = deadline - time.monotonic()
                if remaining > 0:
                    cond.wait(remaining)
                    continue
                self._fired = generation
                try:
                    self._session.delete(
                        self._key,
                        attachment=self._prefix + b"%d" % generation,
                        allowed_destination=zenoh.Locality.SESSION_LOCAL,
                    )
                except zenoh.ZError:
                    return  # the session is closed: the receiver's recv() fails on its own


def close_session(session: zenoh.Session) -> None:
    """Close ``session`` and everything declared on it."""
    session.close()  # type: ignore[no-untyped-call]  # zenoh stub lacks -> None


def undeclare(entity: zenoh.Queryable[Any] | zenoh.Subscriber[Any]) -> None:
    """Undeclare a queryable or subscriber (a no-op once its session is closed)."""
    entity.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub lacks -> None
