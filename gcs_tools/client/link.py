"""The connection core of the client: the one place that touches the MAVLink link.

What it is for: :class:`Link` opens the link to one vehicle, runs the threads that read it
and beat the ground station's HEARTBEAT, and gives the concern modules (``params``,
``action``, ``mission``, ``faults``, ``logs``, ``telemetry``) what they need to speak their
protocols: send a message, subscribe to answers, re-send a request until it is answered,
send a COMMAND_LONG and judge its COMMAND_ACK, wait on state, and the vehicle's STATUSTEXT
(the reasons of its refusals).

How it works:

- ``mavutil`` opens the link (``tcp:H:P``, ``udpout:H:P``, ``udpin:H:P``, ``udp:H:P``); the
  link frames and parses with its own MAVLink 2 ``ardupilotmega`` codec, so it neither
  depends on nor changes ``mavutil``'s process-wide dialect (:mod:`gcs_tools.framing` splits
  the frames and decodes LOG_DATA itself, the one message that comes by the ten thousand).
- One reader thread receives everything. The first HEARTBEAT of an autopilot (not of a
  ground station, a camera or a gimbal: their HEARTBEAT says MAV_AUTOPILOT_INVALID) fixes the
  target system and component: of the system asked for (``system_id``), or the first heard
  without one; messages from any other system or component are dropped. Without
  ``system_id``, a second autopilot heard on the link (a swarm on one shared UDP port) is
  logged once as a warning, never mixed in.
  Each message goes, with :attr:`Link.lock` held, to the observers of its type (a
  concern keeps its state so: the telemetry snapshot, mission progress, active faults), to
  the chunked-STATUSTEXT reassembly, and to every subscription that asked for it (a waiter
  subscribes *before* it sends its request, so no answer can slip past). Nothing else reads
  the socket, so no call can swallow another's message.
- On a shared UDP port that we listen on (``udpin``, ``udp``) the vehicles send from their own
  addresses: what we send goes to the address our target's frames come from (mavutil would send
  it to every peer heard), and until that is known to every peer heard. Every autopilot heard
  is kept (:meth:`Link.heard_systems`, :func:`list_systems`): system and component, type,
  autopilot, mode, armed.
- ``tlog``: every packet of the session, both ways, recorded as a MAVProxy-format ``.tlog``
  (:mod:`gcs_tools.tlog`); off unless asked.
- A second thread sends the ground station's HEARTBEAT at 1 Hz of wall clock for as long as
  the link is open (the vehicle's ground-station-loss failsafe depends on it).
- MAVLink 2 signing (:meth:`Link.use_signing_key`, or ``signing_key`` when opened): mavutil's
  ``setup_signing`` makes the signing state pymavlink signs every frame we send with (its
  link id mavutil's, one per link of the process); the frames we receive are checked with a
  second state with the same key, so the reader and the senders never share a timestamp. The
  timestamp we send follows the wall clock (at least it, one more a frame; MAVProxy catches
  up with it every 10 s), so a link that mostly listens never falls a minute behind (a
  vehicle refuses a new stream that far behind, after its restart). It does not follow the
  vehicle's timestamps, which may run ahead of the wall clock (after a restart the vehicle
  continues past its stored one): every ``gcs`` run is one stream (link id 0, system 255,
  component 190), and a run that had followed a vehicle ahead would make the next run,
  starting from the wall clock, look like a replay of it until the clock caught up. With a
  key, frames from the vehicle that are unsigned or badly signed are dropped (counted in
  :attr:`Link.signing_rejected`), but RADIO_STATUS and RADIO (radios insert them), as
  MAVProxy does. A SETUP_SIGNING we send is never written to the tlog: it holds the key.
- Every wait has a deadline and raises a :mod:`gcs_tools.errors` exception that says what was
  asked and what came back; a lost link fails every waiter with GcsConnectionError.

Must not import: ``firmware_sim`` (a vehicle is reached over MAVLink only); no ``zenoh``; no
concern module of this package (they import this one).
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeAlias

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.errors import (
    CommandRefusedError,
    GcsConnectionError,
    GcsError,
    GcsTimeoutError,
    GcsUsageError,
)
from gcs_tools.framing import FrameReader
from gcs_tools.signing_keys import check_key
from gcs_tools.tlog import TlogWriter, open_tlog
from gcs_tools.vocabulary import check_url, mode_name

log = logging.getLogger(__name__)

Message: TypeAlias = Any
"""A pymavlink message object (pymavlink ships no type information)."""
CommandParams: TypeAlias = tuple[float, float, float, float, float, float, float]
"""param1-param7 of a COMMAND_LONG."""

HEARTBEAT_PERIOD_S = 1.0
"""The ground station's own HEARTBEAT period, wall clock."""
RESEND_S = 1.5
"""A request unanswered this long is sent again (a lost datagram), inside its timeout."""
REASON_WAIT_S = 0.5
"""After a refusal, how long to wait for the STATUSTEXT that says why."""
READ_POLL_S = 0.1
"""The reader thread wakes at least this often (to notice close() and stale text chunks)."""
TEXT_CHUNK_STALE_S = 0.3
"""A chunked STATUSTEXT whose next chunk has not come for this long is emitted as it is."""
STATUSTEXT_CHUNK = 50
"""Characters in one STATUSTEXT ``text``: a shorter chunk is the last of its text."""
TEXT_HISTORY = 256
UDP_RECEIVE_BUFFER = 4 << 20
"""Bytes of socket receive buffer asked for on a UDP link (see ``Link._open_connection``)."""
WARNING = mavlink2.MAV_SEVERITY_WARNING
SYSTEM_IDS = range(1, 256)
"""The MAVLink system ids a vehicle may have (0 is the broadcast address)."""
Address: TypeAlias = tuple[str, int]
"""An IPv4 (host, port) a datagram came from."""


SIGNING_EPOCH_UNIX_S = 1420070400
"""2015-01-01 00:00:00 UTC: signing timestamps count 10 µs units from it."""
UNSIGNED_ACCEPTED = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS, mavlink2.MAVLINK_MSG_ID_RADIO})
"""Accepted unsigned while signing: a telemetry radio inserts them (MAVProxy does the same)."""


def signing_timestamp_now() -> int:
    """The signing timestamp of the wall clock now (10 µs units since 2015)."""
    return max(0, int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000))


def _allow_unsigned(mav: Any, message_id: int) -> bool:
    """pymavlink's ``allow_unsigned_callback``: which unsigned frames pass while signing."""
    return message_id in UNSIGNED_ACCEPTED


def enum_name(enum: str, value: int, strip: bool = True) -> str:
    """The name of ``value`` in MAVLink enum ``enum``, without the ``enum_`` prefix if
    ``strip`` (``MAV_RESULT``, 4 -> ``FAILED``); ``ENUM(value)`` for a value it lacks."""
    entry = mavlink2.enums.get(enum, {}).get(value)
    if entry is None:
        return f"{enum}({value})"
    name = str(entry.name)
    return name[len(enum) + 1 :] if strip and name.startswith(enum + "_") else name


def message_text(raw: str | bytes) -> str:
    """A fixed-size MAVLink char array (``param_id``, ``name``) as text, up to its first NUL."""
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\0", 1)[0]


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT, its chunks joined: MAV_SEVERITY number and text."""

    severity: int
    text: str
    number: int = 0
    """1 for the first text the client received, then counting up."""

    @property
    def severity_name(self) -> str:
        """MAV_SEVERITY name without its prefix (``WARNING``)."""
        return enum_name("MAV_SEVERITY", self.severity)


def check_system_id(system_id: int) -> int:
    """``system_id`` if it is a vehicle's MAVLink system id (1-255); GcsUsageError naming it
    otherwise."""
    if isinstance(system_id, bool) or not isinstance(system_id, int) or system_id not in SYSTEM_IDS:
        raise GcsUsageError(f"system id {system_id!r} is not 1-255")
    return system_id


def is_autopilot(message: Message) -> bool:
    """Whether a HEARTBEAT is an autopilot's (not a ground station's, camera's or gimbal's)."""
    return bool(
        int(message.type) != mavlink2.MAV_TYPE_GCS
        and int(message.autopilot) != mavlink2.MAV_AUTOPILOT_INVALID
    )


@dataclass(frozen=True)
class HeardSystem:
    """An autopilot heard on a link, from its newest HEARTBEAT."""

    system_id: int
    component_id: int
    vehicle_type: str
    """HEARTBEAT type as the MAV_TYPE name without its prefix (``QUADROTOR``)."""
    autopilot: str
    """HEARTBEAT autopilot as the MAV_AUTOPILOT name without its prefix (``ARDUPILOTMEGA``)."""
    custom_mode: int
    mode: str
    """Name of ``custom_mode`` (``GUIDED``), or ``MODE<n>`` for a number this client lacks."""
    armed: bool
    heartbeats: int
    """HEARTBEATs of it received so far."""

    @classmethod
    def of(cls, message: Message, heartbeats: int) -> HeardSystem:
        """The system a HEARTBEAT describes, its ``heartbeats``-th."""
        mode = int(message.custom_mode)
        return cls(
            system_id=message.get_srcSystem(),
            component_id=message.get_srcComponent(),
            vehicle_type=enum_name("MAV_TYPE", int(message.type)),
            autopilot=enum_name("MAV_AUTOPILOT", int(message.autopilot)),
            custom_mode=mode,
            mode=mode_name(mode),
            armed=bool(int(message.base_mode) & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
            heartbeats=heartbeats,
        )


def list_systems(
    url: str,
    listen_s: float,
    source_system: int = 255,
    source_component: int = mavlink2.MAV_COMP_ID_MISSIONPLANNER,
    signing_key: bytes | None = None,
) -> list[HeardSystem]:
    """The autopilots heard on ``url`` within ``listen_s`` seconds (wall clock), by system id
    then component: on a swarm's shared UDP port (``udpin:127.0.0.1:14550``) one per vehicle.
    Listens only (no ground-station HEARTBEAT is sent). GcsUsageError for a malformed url or a
    non-positive ``listen_s``; GcsTimeoutError for a TCP port that refuses for ``listen_s``."""
    if not listen_s > 0:
        raise GcsUsageError(f"listen time {listen_s!r} s must be positive")
    deadline = time.monotonic() + listen_s
    link = Link.open(url, listen_s, source_system, source_component, None, deadline, signing_key)
    try:
        link.listen(deadline)
        return link.heard_systems()
    finally:
        link.close()


class Subscription:
    """Messages of some types (and matching a test) that arrived since it was made; made by
    :meth:`Link.subscribe`, read with :meth:`Link.next_message` or :meth:`Link.take`."""

    def __init__(self, types: frozenset[str], match: Callable[[Message], bool] | None) -> None:
        self.types = types
        self.match = match
        self.items: deque[Message] = deque()


class _StatusTexts:
    """Reassembles chunked STATUSTEXT and keeps the recent texts, numbered."""

    def __init__(self) -> None:
        self.count = 0
        """Texts completed so far; a mark for :meth:`since`."""
        self._done: deque[StatusText] = deque(maxlen=TEXT_HISTORY)
        self._partial: dict[int, tuple[float, int, dict[int, str]]] = {}

    def add(self, message: Message, now: float) -> None:
        text = str(message.text)
        identifier = int(getattr(message, "id", 0))
        last = len(text.encode("utf-8", "replace")) < STATUSTEXT_CHUNK
        if identifier == 0:
            self._emit(int(message.severity), text)
            return
        _, severity, chunks = self._partial.get(identifier, (now, int(message.severity), {}))
        chunks[int(getattr(message, "chunk_seq", 0))] = text
        if last:
            self._partial.pop(identifier, None)
            self._emit(severity, "".join(chunks[i] for i in sorted(chunks)))
        else:
            self._partial[identifier] = (now, severity, chunks)

    def flush_stale(self, now: float) -> bool:
        """Emit chunked texts whose next chunk is overdue; True if any was emitted."""
        stale = [i for i, (t, _, _) in self._partial.items() if now - t > TEXT_CHUNK_STALE_S]
        for identifier in stale:
            _, severity, chunks = self._partial.pop(identifier)
            self._emit(severity, "".join(chunks[i] for i in sorted(chunks)))
        return bool(stale)

    def _emit(self, severity: int, text: str) -> None:
        self.count += 1
        self._done.append(StatusText(severity, text, self.count))

    def since(self, mark: int) -> list[StatusText]:
        """Texts completed after :attr:`count` was ``mark``."""
        return [text for text in self._done if text.number > mark]


class Link:
    """The MAVLink link to one vehicle, seen from a ground station; made by :meth:`open`.

    Thread-safe: calls from several threads are fine (each waits for its own answers). Every
    wait takes ``timeout_s`` (None: :attr:`timeout_s`) and raises GcsTimeoutError naming what
    it waited for.
    """

    def __init__(
        self,
        connection: Any,
        url: str,
        source_system: int,
        source_component: int,
        timeout_s: float,
        tlog: TlogWriter | None = None,
        signing_key: bytes | None = None,
        system_id: int | None = None,
    ) -> None:
        """Use :meth:`open`; this takes an opened ``mavutil`` connection (no thread runs
        until :meth:`start`). ``system_id``: the vehicle to talk to (None: the first autopilot
        heard)."""
        self.url = url
        """The link's URL (``tcp:127.0.0.1:5760``)."""
        self.tlog = tlog
        """Where the session's packets are recorded (None: not recorded)."""
        self.timeout_s = timeout_s
        """Default seconds of every wait that is given no ``timeout_s``."""
        self.source_system = source_system
        self.source_component = source_component
        self.system_id = None if system_id is None else check_system_id(system_id)
        """The system id asked for; None: the first autopilot heard."""
        self.target_system = 0
        """The vehicle's MAVLink system id, from its first HEARTBEAT."""
        self.target_component = 0
        self.heartbeats_sent = 0
        """Ground-station HEARTBEATs sent so far."""
        self.lock = threading.Condition()
        """Held by the reader while it dispatches a message; notified after. Hold it to
        read-modify-write state that an observer (:meth:`observe`) also writes."""
        self._connection = connection
        self._tcp = isinstance(connection, mavutil.mavtcp)
        self._udp_server = isinstance(connection, mavutil.mavudp) and bool(connection.udp_server)
        """We listen on a UDP port (``udpin``, ``udp``) that several vehicles may send to."""
        self._target_address: Address | None = None
        """On a UDP port we listen on: where the target's frames come from."""
        self._peer_addresses: dict[Address, None] = {}
        """On a UDP port we listen on: every address heard, in order (until the target's is
        known, what we send goes to each)."""
        self._heard: dict[tuple[int, int], HeardSystem] = {}
        self._warned_systems: set[int] = set()
        self._listening_only = False
        """Set by :meth:`listen`: hear every autopilot, take none as the target."""
        self._socket: socket.socket = connection.port
        self._codec = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        """Packs what we send (and signs it, with a key)."""
        self._parser = mavlink2.MAVLink(
            None, srcSystem=source_system, srcComponent=source_component
        )
        """Parses what we receive (and checks signatures, with a key)."""
        self._parser.robust_parsing = True
        self._frames = FrameReader(self._parser)
        self.signing_key: bytes | None = None
        """The key frames are signed and checked with; None: no signing."""
        self._accept_unsigned_texts = False
        self._send_lock = threading.Lock()
        self._subscriptions: list[Subscription] = []
        self._observers: dict[str, list[Callable[[Message], None]]] = {}
        self._texts = _StatusTexts()
        self._failure: str | None = None
        self._closing = threading.Event()
        self._closed = False
        self._started = time.monotonic()
        self._reader = threading.Thread(target=self._read_loop, name="gcs-reader", daemon=True)
        self._beater = threading.Thread(
            target=self._heartbeat_loop, name="gcs-heartbeat", daemon=True
        )
        if signing_key is not None:
            self.use_signing_key(signing_key)

    # -- opening and closing ----------------------------------------------------------------

    @classmethod
    def open(
        cls,
        url: str,
        timeout_s: float,
        source_system: int,
        source_component: int,
        tlog: str | Path | None,
        deadline: float,
        signing_key: bytes | None = None,
        system_id: int | None = None,
    ) -> Link:
        """Open ``url`` (a refused TCP port is retried until the monotonic ``deadline``) and
        the ``tlog`` (see :func:`gcs_tools.tlog.open_tlog`); no thread runs yet. Raises
        GcsUsageError for a malformed url, an unwritable tlog or a ``system_id`` not 1-255,
        GcsTimeoutError for a TCP port that refuses until the deadline, GcsConnectionError for
        a UDP link that cannot be opened. With ``signing_key``, every frame is signed and
        checked from the start. ``system_id``: talk to that vehicle only (None: the first
        autopilot heard)."""
        check_url(url)
        if system_id is not None:
            check_system_id(system_id)
        if not timeout_s > 0:
            raise GcsUsageError(f"timeout {timeout_s!r} s must be positive")
        recorder = open_tlog(tlog)
        try:
            connection = cls._open_connection(
                url, timeout_s, deadline, source_system, source_component
            )
        except BaseException:
            if recorder is not None:
                recorder.close()
            raise
        return cls(
            connection, url, source_system, source_component, timeout_s, recorder, signing_key,
            system_id,
        )  # fmt: skip

    @staticmethod
    def _open_connection(
        url: str, timeout_s: float, deadline: float, source_system: int, source_component: int
    ) -> Any:
        retry = threading.Event()  # never set: its wait() is an interruptible bounded pause
        while True:
            try:
                # retries=0: one attempt per call (mavutil would print and sleep between its
                # own); this loop retries a refused TCP port until the deadline instead.
                connection = mavutil.mavlink_connection(
                    url,
                    source_system=source_system,
                    source_component=source_component,
                    retries=0,
                    autoreconnect=False,
                )
                if not url.startswith("tcp:"):
                    # A log download streams thousands of datagrams a second: a receive
                    # buffer of the default 208 KB overflows whenever the reader thread is
                    # descheduled for a few ms. The kernel caps this at net.core.rmem_max.
                    with suppress(OSError):
                        connection.port.setsockopt(
                            socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER
                        )
                return connection
            except OSError as error:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not url.startswith("tcp:"):
                    if url.startswith("tcp:"):
                        raise GcsTimeoutError(
                            f"a vehicle HEARTBEAT on {url}", timeout_s, f"connect: {error}"
                        ) from None
                    raise GcsConnectionError(f"cannot open {url}: {error}") from None
                retry.wait(min(0.2, remaining))

    def start(self, deadline: float) -> None:
        """Start the reader and heartbeat threads; wait until the monotonic ``deadline`` for
        a vehicle's HEARTBEAT (GcsTimeoutError naming the url and the timeout)."""
        self._reader.start()
        self._beater.start()
        wanted = "" if self.system_id is None else f" of system {self.system_id}"
        self.wait_until(
            lambda: self.target_system != 0,
            f"a vehicle HEARTBEAT{wanted} on {self.url}",
            deadline=deadline,
            timeout_s=self.timeout_s,
            detail=self._start_detail,
        )

    def listen(self, deadline: float) -> None:
        """Run the reader only (no ground-station HEARTBEAT) until the monotonic
        ``deadline``: what :func:`list_systems` does to hear who is there (no system becomes
        the target, none is warned of)."""
        self._listening_only = True
        self._reader.start()
        self._closing.wait(max(0.0, deadline - time.monotonic()))

    def heard_systems(self) -> list[HeardSystem]:
        """Every autopilot heard so far, from its newest HEARTBEAT, by system then
        component."""
        with self.lock:
            return [self._heard[key] for key in sorted(self._heard)]

    def _start_detail(self) -> str:
        """Why no HEARTBEAT was taken, for a timeout's message (with the lock held)."""
        details = [self._signing_detail()]
        if self.system_id is not None and self._heard:
            heard = ", ".join(str(s) for s in sorted({key[0] for key in self._heard}))
            details.append(f"heard autopilots of system {heard} only")
        return "; ".join(detail for detail in details if detail)

    def _signing_detail(self) -> str:
        """What signing dropped, for a timeout's message (with the lock held)."""
        rejected = self.signing_rejected
        if not rejected:
            return ""
        return (
            f"{rejected} frames dropped as unsigned or not signed with our key: is the "
            "vehicle's signing key this one?"
        )

    # -- signing ----------------------------------------------------------------------------

    def use_signing_key(self, key: bytes | None) -> None:
        """Sign every frame sent from now on with ``key`` and drop frames received that are
        not signed with it (but RADIO_STATUS and RADIO); None: no signing, accept anything.
        Raises GcsUsageError for a key that is not 32 bytes or is all zero."""
        with self._send_lock:
            if key is None:
                self._connection.disable_signing()
                self._codec.signing = self._connection.mav.signing
                self._parser.signing = mavlink2.MAVLinkSigning()
                self.signing_key = None
                return
            key = check_key(key)
            self._connection.setup_signing(
                key, sign_outgoing=True, allow_unsigned_callback=_allow_unsigned
            )
            # mavutil's connection object neither packs nor parses here: its signing state
            # (link id, initial timestamp) is the one our packer uses.
            self._codec.signing = self._connection.mav.signing
            checking = mavlink2.MAVLinkSigning()
            checking.secret_key = key
            checking.timestamp = self._codec.signing.timestamp
            checking.allow_unsigned_callback = self._allow_unsigned_frame
            self._parser.signing = checking
            self.signing_key = key

    @property
    def signing_rejected(self) -> int:
        """Frames from the vehicle dropped since the key was set: unsigned, or not signed with
        our key (or replayed)."""
        return int(self._parser.signing.reject_count)

    @contextmanager
    def reading_unsigned_texts(self) -> Iterator[None]:
        """Within this block, STATUSTEXT is read whether it is signed with our key or not: a
        vehicle's refusal of SETUP_SIGNING comes signed with its old key, or unsigned."""
        self._accept_unsigned_texts = True
        try:
            yield
        finally:
            self._accept_unsigned_texts = False

    def _allow_unsigned_frame(self, mav: Any, message_id: int) -> bool:
        if self._accept_unsigned_texts and message_id == mavlink2.MAVLINK_MSG_ID_STATUSTEXT:
            return True
        return _allow_unsigned(mav, message_id)

    def close(self) -> None:
        """Stop the heartbeat and the reader, close the link and the tlog. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._closing.set()
        current = threading.current_thread()
        for thread in (self._beater, self._reader):
            if thread is not current and thread.is_alive():
                thread.join(timeout=2.0)
        with suppress(OSError):
            self._connection.close()
        with self.lock:
            if self._failure is None:
                self._failure = "closed by the client"
            self.lock.notify_all()
        if self.tlog is not None:
            self.tlog.close()

    # -- sending and receiving --------------------------------------------------------------

    def send(self, message: Message) -> None:
        """Send a pymavlink message of the ``ardupilotmega`` dialect (MAVLink 2 framing, the
        client's system and component ids), recorded in the tlog; GcsConnectionError once the
        link is lost."""
        with self._send_lock:
            self._check_link()
            signing = self._codec.signing
            if signing.sign_outgoing:
                # Never behind the wall clock (pymavlink adds one a frame). Not pushed to the
                # vehicle's timestamps: see the module docstring.
                signing.timestamp = max(signing.timestamp, signing_timestamp_now())
            frame = bytes(message.pack(self._codec))
            self._codec.seq = (self._codec.seq + 1) % 256
            if self.tlog is not None and message.id != mavlink2.MAVLINK_MSG_ID_SETUP_SIGNING:
                self.tlog.record(frame)
            try:
                if self._tcp:
                    self._socket.sendall(frame)
                elif self._udp_server:
                    targets = (
                        [self._target_address]
                        if self._target_address is not None
                        else list(self._peer_addresses)
                    )
                    for address in targets:
                        self._socket.sendto(frame, address)
                else:
                    self._connection.write(frame)
            except OSError as error:
                self._lose(f"send failed: {error}")
                raise GcsConnectionError(f"link to {self.url} lost: {error}") from None

    @contextmanager
    def subscribe(
        self, types: set[str], match: Callable[[Message], bool] | None = None
    ) -> Iterator[Subscription]:
        """Within this block, collect every message from the vehicle of ``types`` (names such
        as ``LOG_DATA``) for which ``match`` holds. Subscribe before sending the request, so
        no answer slips past."""
        subscription = Subscription(frozenset(types), match)
        with self.lock:
            self._subscriptions.append(subscription)
        try:
            yield subscription
        finally:
            with self.lock:
                self._subscriptions.remove(subscription)

    def next_message(self, subscription: Subscription, deadline: float) -> Message | None:
        """The oldest message ``subscription`` collected, waiting until the monotonic
        ``deadline`` for one; None then. GcsConnectionError once the link is lost."""
        with self.lock:
            while not subscription.items:
                self._check_link()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self.lock.wait(remaining)
            return subscription.items.popleft()

    def take(self, subscription: Subscription, deadline: float) -> list[Message]:
        """Every message ``subscription`` collected, oldest first, waiting until the
        monotonic ``deadline`` for at least one; [] then. GcsConnectionError once the link is
        lost."""
        with self.lock:
            while not subscription.items:
                self._check_link()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return []
                self.lock.wait(remaining)
            items = list(subscription.items)
            subscription.items.clear()
            return items

    def request(
        self,
        subscription: Subscription,
        request: Message,
        deadline: float,
        timeout_s: float,
        what: str,
    ) -> Message:
        """Send ``request`` (again every RESEND_S) until ``subscription`` gets an answer and
        return it; GcsTimeoutError naming ``what`` at the monotonic ``deadline``."""
        sends = 0
        while True:
            self.send(request)
            sends += 1
            answer = self.next_message(subscription, min(deadline, time.monotonic() + RESEND_S))
            if answer is not None:
                return answer
            if time.monotonic() >= deadline:
                raise GcsTimeoutError(f"{what} from {self.url}", timeout_s, f"sent {sends} times")

    def command(
        self, command: int, params: CommandParams, what: str, timeout_s: float | None = None
    ) -> None:
        """Send COMMAND_LONG ``command`` and wait for its COMMAND_ACK.

        Raises CommandRefusedError (``what`` says what was asked) for any result but
        MAV_RESULT_ACCEPTED, with the STATUSTEXT the vehicle sent about it; resends with an
        incremented ``confirmation`` if no ACK comes (a lost datagram); MAV_RESULT_IN_PROGRESS
        waits without resending. GcsTimeoutError once ``timeout_s`` has passed.
        """
        timeout = self.timeout(timeout_s)
        deadline = time.monotonic() + timeout
        mark = self.text_mark()
        name = enum_name("MAV_CMD", command, strip=False)

        def ours(message: Message) -> bool:
            target = int(getattr(message, "target_system", 0))
            return int(message.command) == command and target in (0, self.source_system)

        with self.subscribe({"COMMAND_ACK"}, ours) as subscription:
            attempt = 0
            while True:
                self.send(
                    mavlink2.MAVLink_command_long_message(
                        self.target_system, self.target_component, command, attempt % 256,
                        *params,
                    )
                )  # fmt: skip
                resend_at = min(deadline, time.monotonic() + RESEND_S)
                ack = self.next_message(subscription, resend_at)
                while ack is not None and int(ack.result) == mavlink2.MAV_RESULT_IN_PROGRESS:
                    resend_at = deadline  # the vehicle is working on it: do not resend
                    ack = self.next_message(subscription, resend_at)
                if ack is not None:
                    break
                if time.monotonic() >= deadline:
                    raise GcsTimeoutError(
                        f"the COMMAND_ACK of {name} ({what})", timeout, f"sent {attempt + 1} times"
                    )
                attempt += 1
        result = int(ack.result)
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            raise CommandRefusedError(
                what, name, enum_name("MAV_RESULT", result, strip=False), self.reason(mark)
            )

    # -- state and waits --------------------------------------------------------------------

    def observe(self, types: set[str], update: Callable[[Message], None]) -> None:
        """Call ``update(message)`` for every message of ``types`` from the vehicle, in the
        reader thread with :attr:`lock` held (keep it short; waiters are notified after).
        Register before :meth:`start` to see the first messages."""
        for kind in types:
            self._observers.setdefault(kind, []).append(update)

    def wait_until(
        self,
        condition: Callable[[], bool],
        what: str,
        timeout_s: float | None = None,
        detail: Callable[[], str] | None = None,
        deadline: float | None = None,
    ) -> None:
        """Wait until ``condition()`` holds (it is evaluated with :attr:`lock` held, after
        each message); GcsTimeoutError naming ``what`` and ``detail()`` after ``timeout_s``
        (or at the monotonic ``deadline``), GcsConnectionError once the link is lost."""
        timeout = self.timeout(timeout_s)
        end = time.monotonic() + timeout if deadline is None else deadline
        with self.lock:
            while not condition():
                self._check_link()
                remaining = end - time.monotonic()
                if remaining <= 0:
                    raise GcsTimeoutError(what, timeout, detail() if detail is not None else "")
                self.lock.wait(remaining)

    def timeout(self, timeout_s: float | None) -> float:
        """``timeout_s`` in seconds, or the link's default :attr:`timeout_s` for None."""
        return self.timeout_s if timeout_s is None else timeout_s

    def boot_ms(self) -> int:
        """Milliseconds since the link was made, as a uint32 ``time_boot_ms`` of ours."""
        return int((time.monotonic() - self._started) * 1000) & 0xFFFFFFFF

    # -- STATUSTEXT -------------------------------------------------------------------------

    def texts_since(self, mark: int) -> list[StatusText]:
        """The STATUSTEXT kept (the last few hundred) numbered above ``mark``, oldest first:
        the store behind ``vehicle.telemetry.statustexts``, which is what a script reads."""
        with self.lock:
            return self._texts.since(mark)

    def text_mark(self) -> int:
        """The number of the newest STATUSTEXT: what arrives later is numbered above it."""
        with self.lock:
            return self._texts.count

    def reason(self, mark: int) -> str:
        """The warning (or worse) STATUSTEXT sent since ``mark``, joined by ``; ``, waiting
        REASON_WAIT_S for one to arrive; "" if none did."""
        deadline = time.monotonic() + REASON_WAIT_S
        with self.lock:
            while not self._warnings(mark) and self._failure is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self.lock.wait(remaining)
            return "; ".join(t.text for t in self._warnings(mark))

    def refuse_on_warning(self, mark: int, what: str, request: str) -> None:
        """Raise CommandRefusedError (``what`` was asked with ``request``) if a warning (or
        worse) STATUSTEXT arrived since ``mark``: how a vehicle refuses a message that has no
        acknowledgement of its own."""
        with self.lock:
            warnings = self._warnings(mark)
        if warnings:
            raise CommandRefusedError(
                what, request, "STATUSTEXT " + warnings[0].severity_name,
                "; ".join(t.text for t in warnings),
            )  # fmt: skip

    # -- internals --------------------------------------------------------------------------

    def _warnings(self, mark: int) -> list[StatusText]:
        """With the lock held: the warning (or worse) STATUSTEXT numbered above ``mark``."""
        return [t for t in self._texts.since(mark) if t.severity <= WARNING]

    def _check_link(self) -> None:
        if self._failure is not None:
            raise GcsConnectionError(f"link to {self.url} lost: {self._failure}")

    def _lose(self, reason: str) -> None:
        with self.lock:
            if self._failure is None:
                self._failure = reason
            self.lock.notify_all()

    def _heartbeat_loop(self) -> None:
        beat = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
        )
        next_at = time.monotonic()
        while not self._closing.is_set():
            try:
                self.send(beat)
                self.heartbeats_sent += 1
            except GcsError:
                return  # the link is gone; waiters have been told
            next_at += HEARTBEAT_PERIOD_S
            now = time.monotonic()
            if next_at < now:  # after a stall, beat now and keep the period from here
                next_at = now
            if self._closing.wait(next_at - now):
                return

    def _read_loop(self) -> None:
        while not self._closing.is_set():
            try:
                readable, _, _ = select.select([self._socket], [], [], READ_POLL_S)
                data, address = self._receive() if readable else (b"", None)
            except ConnectionResetError as error:
                self._lose(f"the vehicle closed the connection ({error})")
                return
            except (OSError, ValueError) as error:
                if not self._closing.is_set():
                    self._lose(f"receive failed: {error}")
                return
            if data is None:
                self._lose("the vehicle closed the connection")
                return
            messages: list[Message] = self._frames.feed(data) if data else []
            if self.tlog is not None:
                for message in messages:
                    if message.get_type() != "BAD_DATA":
                        self.tlog.record(bytes(message.get_msgbuf()))
            now = time.monotonic()
            with self.lock:
                if address is not None:
                    self._peer_addresses.setdefault(address)
                changed = self._texts.flush_stale(now)
                for message in messages:
                    ours = self._dispatch(message, now)
                    if ours and address is not None:
                        # A datagram comes from one sender: the target's address.
                        self._target_address = address
                    changed = ours or changed
                if changed:
                    self.lock.notify_all()

    def _receive(self) -> tuple[bytes | None, Address | None]:
        """What the socket holds (b"" if nothing; None at the end of a TCP stream) and, on a
        UDP port we listen on, the address it came from."""
        if self._tcp:
            try:
                data = self._socket.recv(65536)
            except (BlockingIOError, InterruptedError):
                return b"", None
            return (data if data else None), None
        if self._udp_server:
            try:
                datagram, address = self._socket.recvfrom(65536)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return b"", None
            return datagram, (str(address[0]), int(address[1]))
        received = self._connection.recv()  # udpout: mavutil reads from its destination
        return (bytes(received) if received else b""), None

    def _note_heartbeat(self, message: Message) -> None:
        """With the lock held: keep an autopilot's HEARTBEAT in :meth:`heard_systems`; warn
        once of a second autopilot on a link that took the first one heard."""
        key = (message.get_srcSystem(), message.get_srcComponent())
        seen = self._heard.get(key)
        self._heard[key] = HeardSystem.of(message, 1 if seen is None else seen.heartbeats + 1)
        system = key[0]
        if (
            self.system_id is None
            and self.target_system not in (0, system)
            and system not in self._warned_systems
        ):
            self._warned_systems.add(system)
            log.warning(
                "%s: a second autopilot, system %d, is heard beside system %d; its messages "
                "are ignored (connect with system_id=%d, gcs --sysid %d, to talk to it)",
                self.url, system, self.target_system, system, system,
            )  # fmt: skip

    def _dispatch(self, message: Message, now: float) -> bool:
        """With the lock held: one received message into observers, texts and waiters."""
        kind = message.get_type()
        if kind in ("BAD_DATA", "UNKNOWN"):
            return False
        if kind == "HEARTBEAT" and is_autopilot(message):
            self._note_heartbeat(message)
            if (
                self.target_system == 0
                and not self._listening_only
                and self.system_id in (None, message.get_srcSystem())
            ):
                self.target_system = message.get_srcSystem()
                self.target_component = message.get_srcComponent()
        if self.target_system == 0:
            return False
        if (
            message.get_srcSystem() != self.target_system
            or message.get_srcComponent() != self.target_component
        ):
            return False  # another vehicle, a ground station, a camera on a shared link
        for update in self._observers.get(kind, ()):
            update(message)
        if kind == "STATUSTEXT":
            self._texts.add(message, now)
        for subscription in self._subscriptions:
            if kind in subscription.types and (
                subscription.match is None or subscription.match(message)
            ):
                subscription.items.append(message)
        return True
