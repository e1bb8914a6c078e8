"""The MAVLink transport of the vehicle: its UDP and TCP endpoints, peers and framing.

What it is for: the emulated flight controller is a MAVLink *server*. It opens the endpoints a
user names (``udpout:HOST:PORT``, ``udpin:HOST:PORT``, ``tcpin:HOST:PORT``), learns every remote
that talks to it as a :class:`Peer`, decodes what they send and sends telemetry and replies to
one peer or to all of them. pymavlink's ``mavutil`` is built for clients (one remote per
connection, blocking reads, a process-global dialect), so we use only the generated dialect
module (``pymavlink.dialects.v20.ardupilotmega``) to encode and parse, on our own non-blocking
sockets. Services above it (parameters, missions, commands, telemetry) see only
:meth:`MavlinkLinks.poll` and :meth:`MavlinkLinks.send`; bulk output (the log download) packs
its own payloads and sends them with :meth:`MavlinkLinks.send_packed_many`, several frames to
a UDP datagram.

Must not import: anything of the project but ``firmware_sim.core``; no zenoh, no
``firmware_sim.parameters``, ``.wire``, ``.autopilot`` or ``.plant``. Third-party: pymavlink only.

Rules it keeps (DESIGN.md section 4 points 5, 6 and 8):

- No bad packet and no socket error escapes the link or stops the loop. Garbage, truncated
  frames, bad CRCs and unknown message ids are dropped and counted per peer; a failed send to
  one peer (nothing listening on a UDP port, a broken TCP pipe) does not affect the others.
- Never block: sockets are non-blocking; a TCP client whose send buffer is full loses that
  message (counted), never the framing of the stream.
- Each peer has its own sequence number, as ArduPilot's channels do (DESIGN.md section 4
  point 6): the frames one ground station receives from us are numbered contiguously, so
  that its packet-loss count (pymavlink's ``mav_loss``, MAVProxy's ``link``) counts only
  what its link lost, never what we sent to another peer. A message is packed once per wire
  version and stamped per peer: its sequence byte set and its CRC redone
  (:func:`_stamped`). A number is taken by a frame the socket accepted, at least in part;
  a frame a full buffer refused whole takes none (ArduPilot does not make a message that
  does not fit), so a gap is a frame lost on the way.
- A peer that has only ever sent MAVLink 1 frames is answered in MAVLink 1 (payload cut to the
  MAVLink 1 length, without extension fields); messages with ids above 255 cannot be framed in
  MAVLink 1 and go out as MAVLink 2, as the version handshake expects (PROTOCOL_VERSION, 300).

Peers' liveness uses the wall clock (``time.monotonic``), not the simulated clock: whether a
ground station is still there is a real-world question even in lockstep. Not thread-safe: the
flight loop owns it.

Signing (MAVLink 2, :mod:`firmware_sim.mavlink.signing`): one :class:`Signing` state for all
links (:attr:`MavlinkLinks.signing`, off until a key is set). While it is on, every frame sent
is MAVLink 2 and signed for its peer where it is stamped for it (:func:`_stamped`,
:func:`pack_frame`): the signature covers the sequence byte and carries the peer's link id,
its endpoint's position in the specs (ArduPilot uses its channel number). A peer that has
only ever sent MAVLink 1 is sent nothing while signing is on (MAVLink 1 has no room for a
signature and ArduPilot sends nothing unsigned; counted in ``withheld``). Every frame received
with a good CRC passes :meth:`Signing.admit` before it is handled or says anything about its
peer: the link checks signatures itself rather than giving pymavlink's parser the key (see
``signing`` for why); a verified message's ``get_signed()`` is True. Endpoints are secure or
not (:attr:`EndpointSpec.secure`: the TCP ones unless ``,insecure``, others with ``,secure``).
"""

from __future__ import annotations

import contextlib
import enum
import ipaddress
import select
import selectors
import socket
import struct
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_sim.core.errors import ConfigError, FcsimError
from firmware_sim.mavlink.signing import SIGNED_FLAG, Admission, Signing

MAVLink_message = mavlink2.MAVLink_message
"""Base class of every decoded or encodable message (pymavlink's)."""

Address = tuple[Any, ...]
"""A socket address as the socket module gives it: (host, port) or the IPv6 4-tuple."""

MAX_UDP_PEERS_PER_ENDPOINT = 32
"""Distinct remotes one UDP endpoint keeps; datagrams from more are dropped (and counted)."""
UDP_PEER_TIMEOUT_S = 30.0
"""A UDP peer we learned (not a udpout target) is forgotten after this long silent (wall s)."""
MAX_READS_PER_SOCKET = 256
"""Datagrams or TCP reads taken from one socket per poll unless the caller asks for fewer (the
vehicle's server reads a few at a time, within its per-tick input budget)."""
READ_BUDGET_BYTES = 4096
"""Bytes parsed from one socket per poll; the rest waits in the kernel for the next poll (and
a UDP flood beyond what the polls take overflows the socket's buffer there: counted in
:attr:`LinkCounters.udp_kernel_drops`). Per socket, so that a flood on one link never leaves
another link unread. pymavlink parses hostile bytes at 1.4 to 5 MB/s (measured; worst: runs of
tiny frames of unknown ids), so a poll costs at most ~3 ms a socket, while a ground station
sends well under a kilobyte a tick."""
MAX_READ_BYTES = 2048
"""Bytes parsed of one UDP datagram, and taken by one TCP read: the longest piece of input
work between two looks at the caller's clock (~1.5 ms of the worst hostile bytes, ~40 µs of a
typical frame). A longer datagram is parsed up to it and the rest dropped (counted): MAVLink
datagrams carry a frame or a few, and MAVSDK itself reads no more than 2048 bytes of one."""
MAX_ACCEPTS_PER_POLL = 16
"""TCP connections accepted from one listener per poll."""
RESYNC_BUDGET_BYTES = 4096
"""Bytes of bad frames re-scanned for a frame start per read (see :meth:`MavlinkLinks._feed`)."""
RECEIVE_BUFFER_BYTES = 65536
"""One UDP datagram at most (so that a longer one is seen, and counted, as one)."""
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)
"""Linux's socket option that reports, with each datagram, how many the socket's full buffer
has dropped so far (Python names no constant for it); None where it does not exist."""
_DROPS_SPACE = socket.CMSG_SPACE(4) if hasattr(socket, "CMSG_SPACE") else 0
MAX_DATAGRAM_BYTES = 1400
"""Most bytes of frames :meth:`MavlinkLinks.send_packed_many` puts in one UDP datagram: under
the 1472 bytes an Ethernet MTU carries without IP fragmentation (1452 over IPv6), and under the
2048 bytes MAVSDK reads of a datagram. Twelve LOG_DATA frames (111 bytes each) fit."""
TCP_BACKLOG = 16
SELECT_FD_LIMIT = 1024
"""FD_SETSIZE: select() cannot watch a descriptor number at or above it."""

_SEND_FLAGS = getattr(socket, "MSG_NOSIGNAL", 0)
"""No SIGPIPE on a TCP peer that went away (Python ignores it anyway; belt and braces)."""
_V1_MARKER = mavlink2.PROTOCOL_MARKER_V1
_V1_HEADER = struct.Struct("<BBBBBB")
_V1_SEQ_AT = 2
_V2_SEQ_AT = 4
"""Where the sequence byte is in a MAVLink 1 and a MAVLink 2 frame."""
_V1_HEADER_SIZE = 6
_V2_HEADER_SIZE = 10
_BYTE = tuple(bytes((value,)) for value in range(256))
_MCRF4XX: Callable[[bytes, int], int] | None = mavlink2.mcrf4xx
"""The CRC function pymavlink packs with (fastcrc's), None where fastcrc is not installed."""
_CRC = struct.Struct("<H")
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC_REASON = "invalid MAVLink CRC"
"""Start of the reason pymavlink gives a BAD_DATA frame whose checksum is wrong."""
_PREFIX_REASON = "Bad prefix"
"""Reason pymavlink gives bytes skipped while looking for a start-of-frame marker."""


def _v1_payload_lengths() -> dict[int, int]:
    """MAVLink 1 payload length of every message id that exists in MAVLink 1.

    pymavlink's MAVLink 2 ``pack(force_mavlink1=True)`` keeps the extension fields, which a
    MAVLink 1 frame must not carry; the MAVLink 1 dialect generated from the same XML knows
    the base length (its struct has no extensions).
    """
    return {
        message_id: int(message_class.unpacker.size)
        for message_id, message_class in mavlink1.mavlink_map.items()
    }


_V1_PAYLOAD_LENGTH = _v1_payload_lengths()


# --- errors ---------------------------------------------------------------------------------


class EndpointSpecError(ConfigError):
    """An endpoint spec string is malformed; the message names the spec and what is wrong."""


class EndpointOpenError(FcsimError, OSError):
    """An endpoint could not be opened (name not resolved, address in use); names the spec."""


class MessageEncodeError(FcsimError, ValueError):
    """A message we were asked to send cannot be packed (a field out of range or of the wrong
    type): a bug in the sender, named with the message and pymavlink's reason."""


# --- endpoint specs -------------------------------------------------------------------------


class EndpointKind(enum.StrEnum):
    """How an endpoint meets its peers."""

    UDPOUT = "udpout"
    """We send to HOST:PORT (a ground station listening there) and hear whoever answers."""
    UDPIN = "udpin"
    """We bind HOST:PORT and answer every remote that sends to us."""
    TCPIN = "tcpin"
    """We listen on HOST:PORT; every accepted connection is a peer."""


SPEC_FORMS = (
    "udpout:HOST:PORT, udpin:HOST:PORT or tcpin:HOST:PORT ([IPv6] in brackets), "
    "optionally followed by ,secure or ,insecure"
)
SPEC_OPTIONS = ("secure", "insecure")
"""What may follow an endpoint after a comma: whether it is a secure link (see
:attr:`EndpointSpec.secure`)."""


@dataclass(frozen=True)
class EndpointSpec:
    """A parsed endpoint string, such as ``udpout:127.0.0.1:14550``."""

    kind: EndpointKind
    host: str
    """Host name or address as written (IPv6 without its brackets)."""
    port: int
    """0 binds a free port (udpin, tcpin); udpout needs a real one."""
    text: str
    """The spec as the user wrote it, for messages."""
    secure: bool = False
    """A secure link: while signing is on, unsigned frames are still accepted on it, and so is
    SETUP_SIGNING (ArduPilot's USB port, its first serial port in SITL). By default the TCP
    endpoints are, as the one SITL's first serial port is; ``,secure`` / ``,insecure`` after
    the spec says otherwise."""

    def __str__(self) -> str:
        return self.text


def parse_endpoint(text: str) -> EndpointSpec:
    """Parse ``KIND:HOST:PORT[,secure|,insecure]``; raise :class:`EndpointSpecError` naming the
    spec and the fault."""

    def fail(problem: str) -> EndpointSpecError:
        return EndpointSpecError(f"MAVLink endpoint {text!r}: {problem}; expected {SPEC_FORMS}")

    if not isinstance(text, str):
        raise fail(f"is a {type(text).__name__}, not a string")
    if text != text.strip() or any(c.isspace() for c in text):
        raise fail("contains white space")
    address_text, *options = text.split(",")
    secure: bool | None = None
    for option in options:
        if option.lower() not in SPEC_OPTIONS:
            raise fail(f"unknown option {option!r} (allowed: {', '.join(SPEC_OPTIONS)})")
        if secure is not None:
            raise fail("names secure or insecure twice")
        secure = option.lower() == "secure"
    kind_text, sep, rest = address_text.partition(":")
    if not sep:
        raise fail("has no ':'")
    try:
        kind = EndpointKind(kind_text.lower())
    except ValueError:
        raise fail(f"unknown kind {kind_text!r}") from None
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        raise fail("has no port")
    if host.startswith("[") or host.endswith("]"):
        if not (host.startswith("[") and host.endswith("]")) or len(host) < 3:
            raise fail(f"unbalanced brackets in host {host!r}")
        host = host[1:-1]
    elif ":" in host:
        raise fail(f"host {host!r} has ':'; write an IPv6 address in brackets")
    if not host:
        raise fail("has an empty host")
    if not (port_text.isascii() and port_text.isdigit()):
        raise fail(f"port {port_text!r} is not a number")
    port = int(port_text)
    if port > 65535:
        raise fail(f"port {port} is above 65535")
    if port == 0 and kind is EndpointKind.UDPOUT:
        raise fail("udpout needs the port a ground station listens on, not 0")
    if secure is None:
        secure = kind is EndpointKind.TCPIN
    return EndpointSpec(kind, host, port, text, secure)


def _resolve(spec: EndpointSpec, kind: socket.SocketKind, passive: bool) -> tuple[int, Address]:
    """(address family, socket address) of ``spec``, preferring IPv4 (``localhost`` → 127.0.0.1,
    where most ground stations listen)."""
    flags = socket.AI_PASSIVE if passive else 0
    try:
        found = socket.getaddrinfo(spec.host, spec.port, socket.AF_UNSPEC, kind, 0, flags)
    except OSError as error:
        raise EndpointOpenError(
            f"MAVLink endpoint {spec.text!r}: cannot resolve: {error}"
        ) from None
    found.sort(key=lambda info: 0 if info[0] == socket.AF_INET else 1)
    family, _, _, _, address = found[0]
    return int(family), tuple(address)


def _local_for(family: int, target: Address) -> Address:
    """Where a udpout socket binds: loopback for a loopback target, else every interface."""
    try:
        loopback = ipaddress.ip_address(str(target[0]).split("%")[0]).is_loopback
    except ValueError:
        loopback = False
    if family == socket.AF_INET6:
        return ("::1" if loopback else "::", 0)
    return ("127.0.0.1" if loopback else "0.0.0.0", 0)


# --- peers ----------------------------------------------------------------------------------


@dataclass
class PeerCounters:
    """What happened on one peer. Counts are of frames or chunks, not bytes."""

    received: int = 0
    """Messages decoded and returned by poll()."""
    bad_crc: int = 0
    """Frames of a known message whose checksum was wrong."""
    unknown: int = 0
    """Well-formed frames of a message id the dialect does not know (no CRC can be checked)."""
    dropped: int = 0
    """Everything else thrown away: garbage between frames, truncated frames, bad lengths or
    flags, and bytes pymavlink failed on."""
    ignored: int = 0
    """Good frames of a message the caller does not use (:attr:`MavlinkLinks.accepted_ids`),
    left undecoded."""
    sent: int = 0
    """Messages handed to the socket for this peer."""
    send_dropped: int = 0
    """Messages not sent: socket buffer full, or the network refused them."""
    signing_dropped: int = 0
    """Good frames dropped by signing (unsigned, badly signed, replayed; the reasons are
    counted in :attr:`Signing.counters`)."""
    withheld: int = 0
    """Messages not sent because signing is on and this peer speaks only MAVLink 1."""


class Peer:
    """One remote: a UDP address on one of our UDP endpoints, or one accepted TCP connection.

    Identity is the object: services may use peers as dictionary keys. A peer removed from the
    link (TCP disconnect, UDP silence) has ``connected`` False and sends to it do nothing.
    """

    def __init__(
        self,
        endpoint: EndpointSpec,
        address: Address,
        sock: socket.socket,
        permanent: bool,
        link_id: int = 0,
    ) -> None:
        self.endpoint = endpoint
        """The endpoint this peer talks to us through."""
        self.link_id = link_id
        """The link id our signed frames to it carry: its endpoint's position among the
        link's endpoints, as ArduPilot uses its channel number."""
        self.address = address
        """Its socket address."""
        self.permanent = permanent
        """True for a udpout target: sent to whether or not it ever answers, never forgotten."""
        self.counters = PeerCounters()
        self.last_heard_s: float | None = None
        """Wall-clock (monotonic) time of its last good message; None if never."""
        self.connected = True
        self._socket = sock
        # One parser per peer, so that half a frame from one remote never joins another's.
        self._parser = _new_parser()
        self._seen_v1 = False
        self._seen_v2 = False
        self._tx_pending = bytearray()
        """TCP: the unsent tail of a partly written frame, sent before anything else."""
        self._sequence = 0
        """The sequence number of the next frame we send it (its own, per the module rules)."""

    @property
    def kind(self) -> EndpointKind:
        return self.endpoint.kind

    @property
    def sequence(self) -> int:
        """The sequence number the next frame sent to this peer will carry."""
        return self._sequence

    @property
    def mavlink_version(self) -> int:
        """1 if every good message it sent was MAVLink 1 (and it sent some), else 2."""
        return 1 if self._seen_v1 and not self._seen_v2 else 2

    def __repr__(self) -> str:
        state = "" if self.connected else ", gone"
        return f"Peer({self.endpoint.text} <-> {self.address!r}, v{self.mavlink_version}{state})"


def _new_parser() -> Any:
    parser = mavlink2.MAVLink(None)
    # Return BAD_DATA objects for garbage instead of raising MAVError.
    parser.robust_parsing = True
    return parser


def _reset_parser(parser: Any, pending: bytes | bytearray = b"") -> None:
    """Forget any partial frame and restart the parser on ``pending``."""
    parser.buf = bytearray(pending)
    parser.buf_index = 0
    parser.expected_length = mavlink2.HEADER_LEN_V1 + 2


class _UdpEndpoint:
    """A UDP socket and the peers heard on it (udpout: the target, plus any other answerer)."""

    def __init__(
        self, spec: EndpointSpec, sock: socket.socket, target: Address | None, link_id: int
    ) -> None:
        self.spec = spec
        self.socket = sock
        self.link_id = link_id
        self.peers: dict[Address, Peer] = {}
        self.target = target
        self.kernel_drops = 0
        """The socket's own count of datagrams dropped on a full buffer, as last reported."""
        if target is not None:
            self.peers[target] = Peer(spec, target, sock, permanent=True, link_id=link_id)


class _TcpListener:
    """A listening TCP socket; its peers live in :attr:`MavlinkLinks._tcp_peers`."""

    def __init__(self, spec: EndpointSpec, sock: socket.socket, link_id: int) -> None:
        self.spec = spec
        self.socket = sock
        self.link_id = link_id


@dataclass
class LinkCounters:
    """Link-wide events that belong to no peer."""

    udp_peers_refused: int = 0
    """Datagrams from a new remote while its endpoint already had its maximum of peers."""
    accept_errors: int = 0
    """TCP accepts that failed (out of file descriptors, connection aborted)."""
    peers_expired: int = 0
    """UDP peers forgotten after :data:`UDP_PEER_TIMEOUT_S` of silence."""
    tcp_disconnects: int = 0
    """TCP peers removed (closed by the client, reset, or a failed send)."""
    udp_kernel_drops: int = 0
    """Datagrams the kernel dropped because a UDP socket's receive buffer was full: input
    beyond what the polls take (a flood), lost where a saturated radio would lose it (Linux
    only: ``SO_RXQ_OVFL``; 0 elsewhere)."""


@dataclass(frozen=True)
class EndpointInfo:
    """An opened endpoint as the caller may see it."""

    spec: EndpointSpec
    local_address: Address
    """Where our socket is bound (the real port when the spec said 0)."""


# --- the link -------------------------------------------------------------------------------


class MavlinkLinks:
    """All MAVLink endpoints of one vehicle (one system id, one component id).

    ``specs`` are endpoint strings (see :func:`parse_endpoint`); they are all opened at once,
    non-blocking, and closed by :meth:`close` (or on leaving a ``with`` block). Opening stops at
    the first failure, closes what it had opened and raises
    :class:`EndpointSpecError` / :class:`EndpointOpenError`.
    """

    def __init__(
        self,
        specs: Sequence[str] | str,
        system_id: int,
        component_id: int = 1,
        *,
        udp_peer_timeout_s: float | None = UDP_PEER_TIMEOUT_S,
        clock: Callable[[], float] = time.monotonic,
        signing: Signing | None = None,
    ) -> None:
        if isinstance(specs, str):
            specs = [specs]
        for name, value in (("system id", system_id), ("component id", component_id)):
            if not isinstance(value, int) or not 1 <= value <= 255:
                raise ConfigError(f"MAVLink {name} {value!r} must be an integer in 1..255")
        parsed = [parse_endpoint(text) for text in specs]
        if not parsed:
            raise EndpointSpecError(f"no MAVLink endpoint given; expected {SPEC_FORMS}")
        if len(parsed) > 256:
            raise EndpointSpecError(f"{len(parsed)} MAVLink endpoints; a signing link id names 256")
        self.signing = signing if signing is not None else Signing()
        """The vehicle's signing state (off unless a key was set): every frame sent is signed
        with it while it is on, and every frame received checked (see the module docstring)."""
        self.system_id = system_id
        self.component_id = component_id
        self.counters = LinkCounters()
        self._clock = clock
        self._udp_peer_timeout_s = udp_peer_timeout_s
        self._next_expiry_s = 0.0
        # The encoder only packs; each peer's sequence is stamped into what it packs.
        self._encoder = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._selector = selectors.DefaultSelector()
        self._udp: list[_UdpEndpoint] = []
        self._listeners: list[_TcpListener] = []
        self._tcp_peers: dict[int, Peer] = {}
        self._endpoints: list[EndpointInfo] = []
        self._broadcast: tuple[Peer, ...] = ()
        self._buffer = bytearray(RECEIVE_BUFFER_BYTES)
        self._read_budget = READ_BUDGET_BYTES
        self._view = memoryview(self._buffer)
        self.accepted_ids: frozenset[int] | None = None
        """The message ids the caller uses, None for all. A UDP datagram that is one good
        frame of another id is counted (``ignored``) and not decoded: pymavlink's decode is
        most of a frame's cost, and a flood (or a router forwarding other vehicles' traffic)
        is mostly messages a vehicle does not handle."""
        self.more_input = False
        """Whether the last :meth:`poll` left a socket at one of its limits (reads, bytes)
        rather than empty: more is waiting (or may be)."""
        self.stopped = False
        """Whether the last :meth:`poll` ended at its ``stop``, not knowing whether more was
        waiting in the sockets it had not read then."""
        self._stop: Callable[[], bool] | None = None
        self._closed = False
        try:
            for link_id, spec in enumerate(parsed):
                self._open(spec, link_id)
        except BaseException:
            self.close()
            raise
        self._peers_changed()

    # --- opening and closing -------------------------------------------------------------

    def _open(self, spec: EndpointSpec, link_id: int) -> None:
        if spec.kind is EndpointKind.TCPIN:
            family, address = _resolve(spec, socket.SOCK_STREAM, passive=True)
            sock = socket.socket(family, socket.SOCK_STREAM)
            try:
                # Restarting the firmware must not wait for TIME_WAIT of the last run.
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind(address)
                sock.listen(TCP_BACKLOG)
                sock.setblocking(False)
            except OSError as error:
                sock.close()
                raise EndpointOpenError(f"MAVLink endpoint {spec.text!r}: {error}") from None
            listener = _TcpListener(spec, sock, link_id)
            self._listeners.append(listener)
            self._selector.register(sock, selectors.EVENT_READ, listener)
        else:
            passive = spec.kind is EndpointKind.UDPIN
            family, address = _resolve(spec, socket.SOCK_DGRAM, passive=passive)
            sock = socket.socket(family, socket.SOCK_DGRAM)
            try:
                sock.setblocking(False)
                if _SO_RXQ_OVFL is not None:
                    # The kernel then counts the datagrams a full buffer drops (see
                    # LinkCounters.udp_kernel_drops); a kernel without it just does not.
                    with contextlib.suppress(OSError):
                        sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
                if passive:
                    # No SO_REUSEADDR: two firmwares on one port would silently split traffic.
                    sock.bind(address)
                    target = None
                else:
                    # A broadcast target (x.x.x.255) is allowed; bind now so that answers
                    # arrive and the socket's number is stable for the caller's select, and
                    # to loopback only when the target is there (nobody else may answer).
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
                    sock.bind(_local_for(family, address))
                    target = address
            except OSError as error:
                sock.close()
                raise EndpointOpenError(f"MAVLink endpoint {spec.text!r}: {error}") from None
            endpoint = _UdpEndpoint(spec, sock, target, link_id)
            self._udp.append(endpoint)
            self._selector.register(sock, selectors.EVENT_READ, endpoint)
        self._endpoints.append(EndpointInfo(spec, tuple(sock.getsockname())))

    def close(self) -> None:
        """Close every socket and forget every peer. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        for peer in list(self._tcp_peers.values()):
            self._remove_tcp(peer, counted=False)
        for endpoint in self._udp:
            for peer in endpoint.peers.values():
                peer.connected = False
            endpoint.peers.clear()
        sockets = [e.socket for e in self._udp] + [listener.socket for listener in self._listeners]
        for sock in sockets:
            with contextlib.suppress(KeyError, ValueError):
                self._selector.unregister(sock)
            sock.close()
        self._udp.clear()
        self._listeners.clear()
        self._selector.close()
        self._broadcast = ()

    def __enter__(self) -> MavlinkLinks:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --- what the caller may look at -----------------------------------------------------

    @property
    def endpoints(self) -> tuple[EndpointInfo, ...]:
        """The opened endpoints, in the order of the specs, with their bound addresses."""
        return tuple(self._endpoints)

    @property
    def peers(self) -> tuple[Peer, ...]:
        """The peers a broadcast reaches: udpout targets, UDP remotes that have sent at least one
        well-formed MAVLink frame, and every connected TCP client."""
        return self._broadcast

    @property
    def all_peers(self) -> tuple[Peer, ...]:
        """Every peer the link knows, with UDP remotes that sent nothing decodable yet."""
        found: list[Peer] = []
        for endpoint in self._udp:
            found.extend(endpoint.peers.values())
        found.extend(self._tcp_peers.values())
        return tuple(found)

    def sockets(self) -> list[socket.socket]:
        """Every socket to watch for reading (changes as TCP clients come and go)."""
        found = [e.socket for e in self._udp] + [listener.socket for listener in self._listeners]
        found.extend(peer._socket for peer in self._tcp_peers.values())
        return found

    def filenos(self) -> list[int]:
        """File numbers of :meth:`sockets`, for a caller's own ``select``."""
        return [sock.fileno() for sock in self.sockets()]

    # --- receiving -----------------------------------------------------------------------

    def wait_readable(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` (0: not at all) for any socket to be readable (a datagram,
        TCP bytes or a connection to accept); True if one is. Reads nothing: :meth:`poll`
        does. For a caller that waits for MAVLink input and something else in turn."""
        if self._closed:
            return False
        timeout_s = max(0.0, timeout_s)
        descriptors = self.filenos()
        if max(descriptors, default=0) < SELECT_FD_LIMIT:
            # select() waits to the microsecond; epoll_wait() in whole milliseconds, which
            # Python rounds up, so a wait that must end before the next tick would end up to
            # 1 ms late (measured: ticks starting ~0.4 ms late at the median).
            readable, _, _ = select.select(descriptors, [], [], timeout_s)
            return bool(readable)
        return bool(self._selector.select(timeout_s))

    def poll(
        self,
        timeout_s: float = 0.0,
        reads_per_socket: int = MAX_READS_PER_SOCKET,
        stop: Callable[[], bool] | None = None,
    ) -> list[tuple[Peer, mavlink2.MAVLink_message]]:
        """Wait up to ``timeout_s`` (0: not at all) for any socket to be readable, read what is
        there (at most ``reads_per_socket`` datagrams or TCP reads and
        :data:`READ_BUDGET_BYTES` from each socket, and none once ``stop()`` says so, asked
        before each read: the caller's time budget), accept new TCP clients, and return the
        messages decoded, in arrival order. :attr:`more_input` then says whether a socket was
        left with more to read, :attr:`stopped` whether ``stop`` ended the poll.

        Returns as soon as something was read, which may decode to no message. Idle, this is
        one ``epoll``/``select`` call and a clock read.
        """
        self.more_input = self.stopped = False
        if self._closed:
            return []
        events = self._selector.select(max(0.0, timeout_s))
        if self._udp_peer_timeout_s is not None:
            self._expire_silent_peers()
        if not events:
            return []
        received: list[tuple[Peer, mavlink2.MAVLink_message]] = []
        self._stop = stop
        for key, _mask in events:
            source = key.data
            self._read_budget = READ_BUDGET_BYTES
            if isinstance(source, _UdpEndpoint):
                self._read_udp(source, received, reads_per_socket)
            elif isinstance(source, Peer):
                if source.connected:
                    self._read_tcp(source, received, reads_per_socket)
            else:
                self._accept(source)
        self._stop = None
        return received

    def _may_read(self) -> bool:
        """Whether the poll in progress may read once more (its byte budget, its stop)."""
        if self._read_budget <= 0:
            self.more_input = True
            return False
        if self._stop is not None and self._stop():
            self.stopped = True
            return False
        return True

    def _read_udp(
        self, endpoint: _UdpEndpoint, received: list[tuple[Peer, Any]], reads: int
    ) -> None:
        sock = endpoint.socket
        for _ in range(reads):
            if not self._may_read():
                return
            try:
                if _DROPS_SPACE:
                    size, ancillary, _flags, address = sock.recvmsg_into([self._buffer],
                                                                         _DROPS_SPACE)  # fmt: skip
                    if ancillary:
                        self._count_kernel_drops(endpoint, ancillary)
                else:
                    size, address = sock.recvfrom_into(self._buffer)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                # An ICMP error reported on this socket (some systems do for unconnected UDP);
                # reading it clears it, and the next datagram is still there.
                continue
            peer = endpoint.peers.get(address)
            if peer is None:
                if len(endpoint.peers) >= MAX_UDP_PEERS_PER_ENDPOINT:
                    self.counters.udp_peers_refused += 1
                    continue
                peer = Peer(endpoint.spec, address, sock, permanent=False,
                            link_id=endpoint.link_id)  # fmt: skip
                endpoint.peers[address] = peer
                self._peers_changed()
            if size > MAX_READ_BYTES:
                peer.counters.dropped += 1
                size = MAX_READ_BYTES
            self._read_budget -= size
            data = self._view[:size]
            if not self._take_single_frame(peer, data, received):
                self._feed(peer, data, datagram=True, received=received)
        self.more_input = True

    def _count_kernel_drops(self, endpoint: _UdpEndpoint, ancillary: list[Any]) -> None:
        """Take the socket's drop count from a datagram's ancillary data (SO_RXQ_OVFL)."""
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(data) >= 4:
                total = int.from_bytes(data[:4], sys.byteorder)
                # The count is the socket's, cumulative (and 32 bits: it may wrap).
                self.counters.udp_kernel_drops += (total - endpoint.kernel_drops) & 0xFFFFFFFF
                endpoint.kernel_drops = total

    def _take_single_frame(
        self, peer: Peer, data: memoryview, received: list[tuple[Peer, Any]]
    ) -> bool:
        """The fast path of a datagram that is exactly one unsigned frame of a known message
        with a good checksum (what ground stations send): decoded without pymavlink's
        byte-stream parser, or, if its id is not in :attr:`accepted_ids`, counted and not
        decoded at all. False for anything else, which :meth:`_feed` parses (and counts)."""
        size = len(data)
        if size < 8:
            return False
        marker = data[0]
        if marker == mavlink2.PROTOCOL_MARKER_V2:
            if size != _V2_HEADER_SIZE + 2 + data[1] or data[2] != 0:
                return False  # several frames, a truncated one, signed or unknown flags
            message_id = data[7] | data[8] << 8 | data[9] << 16
        elif marker == _V1_MARKER:
            if size != _V1_HEADER_SIZE + 2 + data[1]:
                return False
            message_id = data[5]
        else:
            return False
        message_class = mavlink2.mavlink_map.get(message_id)
        if message_class is None or data[1] > message_class.unpacker.size:
            return False  # unknown or oversized: counted and re-scanned by _feed
        accepted = self.accepted_ids
        if accepted is not None and message_id not in accepted:
            if _MCRF4XX is None:
                return False
            checked = bytes(data[1 : size - 2]) + _BYTE[message_class.crc_extra]
            if _MCRF4XX(checked, 0xFFFF) != data[size - 2] | data[size - 1] << 8:
                return False
            if self._admission(peer, data, message_id) is Admission.DROPPED:
                return True
            self._heard(peer, marker == _V1_MARKER)
            peer.counters.ignored += 1
            return True
        try:
            message = peer._parser.decode(bytearray(data))
        except Exception:
            return False  # a bad checksum or payload: _feed says which, and counts it
        if self._admission(peer, data, message_id) is Admission.DROPPED:
            return True
        self._heard(peer, marker == _V1_MARKER)
        peer.counters.received += 1
        received.append((peer, message))
        return True

    def _read_tcp(self, peer: Peer, received: list[tuple[Peer, Any]], reads: int) -> None:
        for _ in range(reads):
            if not peer.connected or not self._may_read():
                return
            try:
                size = peer._socket.recv_into(self._buffer, min(self._read_budget, MAX_READ_BYTES))
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._remove_tcp(peer)
                return
            if size == 0:
                self._remove_tcp(peer)
                return
            self._read_budget -= size
            self._feed(peer, self._view[:size], datagram=False, received=received)
        self.more_input = True

    def _accept(self, listener: _TcpListener) -> None:
        for _ in range(MAX_ACCEPTS_PER_POLL):
            try:
                sock, address = listener.socket.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.counters.accept_errors += 1
                return
            try:
                sock.setblocking(False)
                # Telemetry is many small frames: send each now rather than coalescing.
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                self.counters.accept_errors += 1
                sock.close()
                continue
            peer = Peer(listener.spec, tuple(address), sock, permanent=False,
                        link_id=listener.link_id)  # fmt: skip
            self._tcp_peers[sock.fileno()] = peer
            self._selector.register(sock, selectors.EVENT_READ, peer)
            self._peers_changed()

    def _feed(
        self,
        peer: Peer,
        data: memoryview,
        *,
        datagram: bool,
        received: list[tuple[Peer, Any]],
    ) -> None:
        """Parse ``data`` from ``peer`` and append its messages to ``received``.

        Resynchronisation: pymavlink drops a frame with a bad checksum or length whole, by the
        length its header claims, which can swallow the start of a good frame behind it (a
        truncated frame followed by a whole one). Frames of unknown ids are no safer: without
        the message's CRC_EXTRA their checksum cannot be checked, so garbage that starts with a
        marker byte is one. So the bytes of such a frame from its next marker byte on are
        parsed again, up to :data:`RESYNC_BUDGET_BYTES` per read; past the budget, frames are
        dropped whole, as the C library does. (A genuine frame of an unknown message with a
        marker byte inside may so add a few bad_crc/unknown/dropped counts.) A UDP datagram
        holds whole frames, so bytes left over at its end are a truncated frame: they are
        dropped, after the same re-scan, and never wait to swallow the next datagram.
        """
        parser = peer._parser
        budget = RESYNC_BUDGET_BYTES
        chunk: memoryview | bytes = data
        while True:
            try:
                message = parser.parse_char(chunk)
                while message is not None:
                    frame = self._account(peer, message, received)
                    start = _next_marker(frame) if frame is not None and budget > 0 else -1
                    if frame is not None and start > 0:
                        budget -= len(frame) - start
                        rest = parser.buf[parser.buf_index :]
                        _reset_parser(parser, bytes(frame[start:]) + rest)
                    message = parser.parse_char(b"")
            except Exception:
                # Whatever pymavlink raises on hostile bytes must not stop the flight loop.
                peer.counters.dropped += 1
                _reset_parser(parser)
            if not datagram or parser.buf_len() == 0:
                return
            leftover = bytes(parser.buf[parser.buf_index :])
            peer.counters.dropped += 1
            _reset_parser(parser)
            start = _next_marker(leftover) if budget > 0 else -1
            if start < 0:
                return
            budget -= len(leftover) - start
            chunk = leftover[start:]

    def _account(
        self, peer: Peer, message: Any, received: list[tuple[Peer, Any]]
    ) -> bytes | bytearray | None:
        """Count ``message`` for ``peer``; keep it if good. Returns the bytes of a frame worth
        re-scanning (bad CRC, bad length or flags, unknown id), else None."""
        if isinstance(message, mavlink2.MAVLink_bad_data):
            reason = str(message.reason)
            if reason.startswith(_PREFIX_REASON):
                peer.counters.dropped += 1
                return None
            if reason.startswith(_CRC_REASON):
                peer.counters.bad_crc += 1
            else:
                peer.counters.dropped += 1
            data: bytes | bytearray = message.data
            return data
        if isinstance(message, mavlink2.MAVLink_unknown):
            peer.counters.unknown += 1
            unknown: bytes | bytearray = message.get_msgbuf()
            return unknown
        if message.get_header().mlen > message.unpacker.size:
            # pymavlink accepts a payload longer than the message and ignores the excess; no
            # sender makes one, and refusing it removes most CRC collisions of garbage.
            peer.counters.dropped += 1
            oversized: bytes | bytearray = message.get_msgbuf()
            return oversized
        frame = message.get_msgbuf()
        admission = self._admission(peer, frame, message.id)
        if admission is Admission.DROPPED:
            return None
        # pymavlink's own flag of a verified signature (get_signed()); its parser has no key.
        message._signed = admission is Admission.VERIFIED
        self._heard(peer, frame[0] == _V1_MARKER)
        peer.counters.received += 1
        received.append((peer, message))
        return None

    def _admission(
        self, peer: Peer, frame: bytes | bytearray | memoryview, message_id: int
    ) -> Admission:
        """What signing makes of a frame with a good CRC (ALLOWED while it is off). A frame
        it drops is counted, and says nothing about its peer (not even that it is there)."""
        signing = self.signing
        if not signing.enabled:
            return Admission.ALLOWED
        admission = signing.admit(frame, message_id, peer.endpoint.secure)
        if admission is Admission.DROPPED:
            peer.counters.signing_dropped += 1
        return admission

    def _heard(self, peer: Peer, mavlink1: bool) -> None:
        """``peer`` sent a frame whose checksum held: only such a frame says anything about
        it (its wire version; that it is there)."""
        if mavlink1:
            peer._seen_v1 = True
        else:
            peer._seen_v2 = True
        first_frame = peer.last_heard_s is None
        peer.last_heard_s = self._clock()
        if first_frame and not peer.permanent:
            # A UDP remote joins broadcasts only once it has sent a good MAVLink frame, so
            # that a forged source address cannot make us stream telemetry at someone.
            self._peers_changed()

    # --- peers coming and going ----------------------------------------------------------

    def _remove_tcp(self, peer: Peer, *, counted: bool = True) -> None:
        if not peer.connected:
            return
        peer.connected = False
        sock = peer._socket
        self._tcp_peers.pop(sock.fileno(), None)
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(sock)
        sock.close()
        if counted:
            self.counters.tcp_disconnects += 1
        self._peers_changed()

    def _expire_silent_peers(self) -> None:
        """Forget UDP remotes silent for the timeout; checked at most once a second."""
        now = self._clock()
        if now < self._next_expiry_s or self._udp_peer_timeout_s is None:
            return
        self._next_expiry_s = now + 1.0
        limit = now - self._udp_peer_timeout_s
        changed = False
        for endpoint in self._udp:
            silent = [
                address
                for address, peer in endpoint.peers.items()
                if not peer.permanent and (peer.last_heard_s is None or peer.last_heard_s < limit)
            ]
            for address in silent:
                endpoint.peers.pop(address).connected = False
                self.counters.peers_expired += 1
                changed = True
        if changed:
            self._peers_changed()

    def _peers_changed(self) -> None:
        peers: list[Peer] = []
        for endpoint in self._udp:
            peers.extend(
                peer
                for peer in endpoint.peers.values()
                if peer.permanent or peer.last_heard_s is not None
            )
        peers.extend(self._tcp_peers.values())
        self._broadcast = tuple(peers)

    # --- sending -------------------------------------------------------------------------

    def send(self, message: mavlink2.MAVLink_message, peer: Peer | None = None) -> int:
        """Send ``message`` to ``peer``, or to every peer when None; return how many took it.

        Packed at most once per wire version and stamped with each peer's own sequence number.
        Never raises for a peer's trouble (counted in its ``counters``); raises
        :class:`MessageEncodeError` if the message itself cannot be packed.
        """
        return self.send_to(message, self._broadcast if peer is None else (peer,))

    def send_to(self, message: mavlink2.MAVLink_message, peers: Iterable[Peer]) -> int:
        """Send ``message`` to each of ``peers``; as :meth:`send`, packed once per version."""
        if self._closed:
            return 0
        frames: dict[int, bytes] = {}
        delivered = 0
        signing = self.signing.enabled
        for target in peers:
            if not target.connected:
                continue
            if signing and target.mavlink_version == 1:
                self._withhold(target)
                continue
            frame = self._frames_for(message, target, frames, signing)
            if self._write(target, frame):
                target._sequence = (target._sequence + 1) & 0xFF
                target.counters.sent += 1
                delivered += 1
        return delivered

    def send_packed(self, message_id: int, crc_extra: int, payload: bytes, peer: Peer) -> bool:
        """Send a payload packed by the caller (fields in wire order) to ``peer``: the fast
        path of bulk output (LOG_DATA), byte for byte what pymavlink would send (tested), at a
        tenth of the cost of building a pymavlink message. True if the peer took it."""
        if self._closed or not peer.connected:
            return False
        signing = self.signing if self.signing.enabled else None
        if signing is not None and peer.mavlink_version == 1:
            self._withhold(peer)
            return False
        version = 1 if peer.mavlink_version == 1 and message_id <= 255 else 2
        frame = pack_frame(message_id, crc_extra, payload, peer._sequence, self.system_id,
                           self.component_id, version, signing, peer.link_id)  # fmt: skip
        if self._write(peer, frame):
            peer._sequence = (peer._sequence + 1) & 0xFF
            peer.counters.sent += 1
            return True
        return False

    def send_packed_many(
        self, message_id: int, crc_extra: int, payloads: Sequence[bytes], peer: Peer
    ) -> int:
        """Send payloads packed by the caller (as :meth:`send_packed`), in order, to ``peer``,
        numbered consecutively: on UDP several frames a datagram (at most
        :data:`MAX_DATAGRAM_BYTES`), on TCP one write. Returns how many the peer took, which
        are the first ones: on UDP those before the first datagram the socket refused, on TCP
        all or none (an unsent tail waits, as a frame's does, and goes first next time).

        Bulk output (LOG_DATA) so costs one system call per datagram instead of per frame,
        and a ground station that reads one datagram per pass of its loop (MAVProxy) reads
        a dozen frames in that pass. Every ground station we test parses every frame of a
        datagram (pymavlink, MAVProxy, MAVSDK, ``gcs_tools``)."""
        if self._closed or not peer.connected or not payloads:
            return 0
        signing = self.signing if self.signing.enabled else None
        if signing is not None and peer.mavlink_version == 1:
            self._withhold(peer, len(payloads))
            return 0
        version = 1 if peer.mavlink_version == 1 and message_id <= 255 else 2
        first = peer._sequence
        source = (self.system_id, self.component_id)
        link_id = peer.link_id
        frames = [
            pack_frame(
                message_id,
                crc_extra,
                payload,
                (first + i) & 0xFF,
                *source,
                version,
                signing,
                link_id,
            )
            for i, payload in enumerate(payloads)
        ]
        if peer.kind is EndpointKind.TCPIN:
            taken = len(frames) if self._write_tcp(peer, b"".join(frames)) else 0
        else:
            taken = 0
            start = 0
            size = 0
            for index, frame in enumerate(frames):
                if size + len(frame) > MAX_DATAGRAM_BYTES and index > start:
                    if not self._write(peer, b"".join(frames[start:index])):
                        break
                    taken = index
                    start, size = index, 0
                size += len(frame)
            else:
                if self._write(peer, b"".join(frames[start:])):
                    taken = len(frames)
        peer._sequence = (first + taken) & 0xFF
        peer.counters.sent += taken
        return taken

    def _frames_for(
        self, message: Any, peer: Peer, frames: dict[int, bytes], signing: bool
    ) -> bytes:
        """The frame of ``message`` for ``peer``'s wire version and sequence number: packed
        on first need (with this peer's number), stamped for each further peer; while
        signing is on, MAVLink 2 and signed for each peer (the signature covers the sequence
        number and names the peer's link)."""
        version = 1 if peer.mavlink_version == 1 and message.id <= 255 and not signing else 2
        frame = frames.get(version)
        if frame is None:
            self._encoder.seq = peer._sequence
            frame = self._pack(message, version)
            frames[version] = frame
            if not signing:
                return frame
        elif not signing and frame[_V1_SEQ_AT if version == 1 else _V2_SEQ_AT] == peer._sequence:
            return frame
        if signing:
            return _stamped(frame, peer._sequence, message.crc_extra, self.signing, peer.link_id)
        return _stamped(frame, peer._sequence, message.crc_extra)

    def _withhold(self, peer: Peer, count: int = 1) -> None:
        """Signing is on and ``peer`` speaks only MAVLink 1, which has no room for a
        signature: nothing unsigned goes out, so it is sent nothing (counted)."""
        peer.counters.withheld += count
        self.signing.counters.withheld_mavlink1 += count

    def _pack(self, message: Any, version: int) -> bytes:
        try:
            frame = bytes(message.pack(self._encoder, force_mavlink1=version == 1))
        except (struct.error, TypeError, ValueError, AttributeError, OverflowError) as error:
            name = getattr(message, "msgname", type(message).__name__)
            raise MessageEncodeError(f"cannot pack {name} as MAVLink {version}: {error}") from None
        if version == 1:
            frame = _without_extensions(frame, message)
        return frame

    def _write(self, peer: Peer, frame: bytes) -> bool:
        if peer.kind is EndpointKind.TCPIN:
            return self._write_tcp(peer, frame)
        try:
            peer._socket.sendto(frame, peer.address)
        except OSError:
            # Buffer full, nobody listening (ECONNREFUSED where reported), no route: this
            # peer misses this message and nothing else happens.
            peer.counters.send_dropped += 1
            return False
        return True

    def _write_tcp(self, peer: Peer, frame: bytes) -> bool:
        sock = peer._socket
        pending = peer._tx_pending
        try:
            if pending:
                sent = sock.send(pending, _SEND_FLAGS)
                del pending[:sent]
                if pending:
                    peer.counters.send_dropped += 1
                    return False
            sent = sock.send(frame, _SEND_FLAGS)
        except (BlockingIOError, InterruptedError):
            peer.counters.send_dropped += 1
            return False
        except OSError:
            self._remove_tcp(peer)
            return False
        if sent < len(frame):
            # Keep the stream framed: the rest of this frame goes first next time.
            pending.extend(frame[sent:])
        return True


def pack_frame(
    message_id: int,
    crc_extra: int,
    payload: bytes,
    seq: int,
    system_id: int,
    component_id: int,
    version: int,
    signing: Signing | None = None,
    link_id: int = 0,
) -> bytes:
    """One MAVLink frame of ``payload``; MAVLink 2 drops trailing zero bytes of the payload
    (keeping one), as the spec and pymavlink do. With ``signing`` (MAVLink 2 only), signed
    with its key and next timestamp, naming link ``link_id``."""
    if version == 1:
        header = _V1_HEADER.pack(_V1_MARKER, len(payload), seq, system_id, component_id,
                                 message_id)  # fmt: skip
    else:
        payload = payload.rstrip(b"\0") or payload[:1]
        flags = 0 if signing is None else SIGNED_FLAG
        header = _V2_HEADER.pack(mavlink2.PROTOCOL_MARKER_V2, len(payload), flags, 0, seq,
                                 system_id, component_id, message_id & 0xFFFF,
                                 message_id >> 16)  # fmt: skip
    checked = header[1:] + payload + _BYTE[crc_extra]
    crc = _MCRF4XX(checked, 0xFFFF) if _MCRF4XX is not None else mavlink2.x25crc(checked).crc
    frame = header + payload + _CRC.pack(crc)
    if signing is not None and version == 2:
        frame += signing.signature(frame, link_id)
    return frame


def _stamped(
    frame: bytes,
    sequence: int,
    crc_extra: int,
    signing: Signing | None = None,
    link_id: int = 0,
) -> bytes:
    """``frame`` (unsigned, MAVLink 1 or 2) with sequence number ``sequence``: the byte set and
    the CRC redone over the header after the magic byte, the payload and ``crc_extra``, with
    the CRC pymavlink packs with (fastcrc's MCRF4XX when installed, else its own x25crc).
    About 2.3 µs of CPU a frame, against ~14 µs to pack it again (``benchmarks/link_send.py``:
    a broadcast to three UDP peers costs the same 38 µs as before, within the noise).

    With ``signing`` (a MAVLink 2 frame): the signed flag set before the CRC, which covers it,
    and the peer's signature appended (link ``link_id``, the next timestamp): made per peer,
    since it covers the sequence byte and names the link."""
    if frame[0] == _V1_MARKER:
        sequence_at, body_end = _V1_SEQ_AT, _V1_HEADER_SIZE + frame[1]
        body = frame[:sequence_at] + _BYTE[sequence] + frame[sequence_at + 1 : body_end]
    elif signing is None:
        sequence_at, body_end = _V2_SEQ_AT, _V2_HEADER_SIZE + frame[1]
        body = frame[:sequence_at] + _BYTE[sequence] + frame[sequence_at + 1 : body_end]
    else:
        body_end = _V2_HEADER_SIZE + frame[1]
        body = (frame[:2] + _BYTE[frame[2] | SIGNED_FLAG] + frame[3:4] + _BYTE[sequence]
                + frame[5:body_end])  # fmt: skip
    checked = body[1:] + _BYTE[crc_extra]
    crc = _MCRF4XX(checked, 0xFFFF) if _MCRF4XX is not None else mavlink2.x25crc(checked).crc
    stamped = body + _CRC.pack(crc)
    if signing is not None and frame[0] != _V1_MARKER:
        stamped += signing.signature(stamped, link_id)
    return stamped


def _next_marker(frame: bytes | bytearray) -> int:
    """Index of the first start-of-frame marker after the first byte of ``frame``, or -1."""
    found = [i for i in (frame.find(b"\xfd", 1), frame.find(b"\xfe", 1)) if i > 0]
    return min(found) if found else -1


def _without_extensions(frame: bytes, message: Any) -> bytes:
    """A MAVLink 1 frame from pymavlink cut to the MAVLink 1 payload length, CRC redone."""
    base = _V1_PAYLOAD_LENGTH.get(int(message.id))
    length = frame[1]
    if base is None or length <= base:
        return frame
    header = _V1_HEADER.pack(_V1_MARKER, base, frame[2], frame[3], frame[4], frame[5])
    payload = frame[6 : 6 + base]
    crc = mavlink2.x25crc(header[1:] + payload)
    crc.accumulate(bytes([int(message.crc_extra)]))
    return header + payload + _CRC.pack(crc.crc)


__all__ = [
    "SPEC_FORMS",
    "EndpointInfo",
    "EndpointKind",
    "EndpointOpenError",
    "EndpointSpec",
    "EndpointSpecError",
    "LinkCounters",
    "MAVLink_message",
    "MavlinkLinks",
    "MessageEncodeError",
    "Peer",
    "PeerCounters",
    "pack_frame",
    "parse_endpoint",
]
