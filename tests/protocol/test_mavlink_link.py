"""The MAVLink transport (``firmware_sim.mavlink.link``) on free loopback ports, driven by real
pymavlink clients (``mavutil``) and by raw sockets for bytes no client would send.

Synchronisation is never a sleep: each wait loops ``poll(timeout)`` or ``recv_match(timeout)``
until the expected thing happens, inside an overall bound.
"""

from __future__ import annotations

import itertools
import random
import socket
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_sim.core.errors import ConfigError, FcsimError
from firmware_sim.mavlink import link as link_module
from firmware_sim.mavlink.link import (
    EndpointKind,
    EndpointOpenError,
    EndpointSpecError,
    MavlinkLinks,
    MessageEncodeError,
    Peer,
    parse_endpoint,
)
from firmware_sim.testing import free_port

pytestmark = [pytest.mark.protocol, pytest.mark.usefixtures("mavlink2_clients")]

SYSTEM_ID = 7
BOUND_S = 5.0
"""Overall bound of every wait: generous, only reached when something is broken."""
GCS_SYSTEM, GCS_COMPONENT = 255, 190

Received = list[tuple[Peer, Any]]


# --- fixtures and helpers -------------------------------------------------------------------


@pytest.fixture
def links() -> Iterator[Callable[..., MavlinkLinks]]:
    made: list[MavlinkLinks] = []

    def make(*specs: str, **options: Any) -> MavlinkLinks:
        created = MavlinkLinks(list(specs), SYSTEM_ID, **options)
        made.append(created)
        return created

    yield make
    for created in made:
        created.close()


@pytest.fixture
def clients() -> Iterator[Callable[[str], Any]]:
    made: list[Any] = []

    def make(device: str) -> Any:
        client = mavutil.mavlink_connection(
            device,
            dialect="ardupilotmega",
            source_system=GCS_SYSTEM,
            source_component=GCS_COMPONENT,
        )
        made.append(client)
        return client

    yield make
    for client in made:
        client.close()


@pytest.fixture
def raw_udp() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(BOUND_S)
    yield sock
    sock.close()


def local_port(link: MavlinkLinks, index: int = 0) -> int:
    return int(link.endpoints[index].local_address[1])


def vehicle_heartbeat() -> Any:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3, 3
    )


def gcs_heartbeat_send(client: Any, force_mavlink1: bool = False) -> None:
    client.mav.heartbeat_send(
        mavlink2.MAV_TYPE_GCS,
        mavlink2.MAV_AUTOPILOT_INVALID,
        0,
        0,
        0,
        force_mavlink1=force_mavlink1,
    )


def sys_status() -> Any:
    # SYS_STATUS has MAVLink 2 extension fields (the *_extended bitmasks).
    return mavlink2.MAVLink_sys_status_message(
        1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16
    )


BULK = bytes(range(1, 254))


def bulky() -> Any:
    """A 265-byte frame (ENCAPSULATED_DATA), to fill socket buffers quickly."""
    return mavlink2.MAVLink_encapsulated_data_message(0, BULK)


def poll_until(
    link: MavlinkLinks, done: Callable[[Received], bool], what: str, bound_s: float = BOUND_S
) -> Received:
    """poll() until ``done(all received so far)``; fail naming ``what`` after ``bound_s``."""
    received: Received = []
    deadline = time.monotonic() + bound_s
    while not done(received):
        assert time.monotonic() < deadline, f"{what}: not seen within {bound_s} s ({received})"
        received.extend(link.poll(0.05))
    return received


def has_type(name: str) -> Callable[[Received], bool]:
    return lambda received: any(m.get_type() == name for _, m in received)


def first_of(received: Received, name: str) -> tuple[Peer, Any]:
    return next((p, m) for p, m in received if m.get_type() == name)


def client_receives(
    client: Any, name: str, resend: Callable[[], object] | None = None, bound_s: float = BOUND_S
) -> Any:
    """Wait for message ``name`` at a mavutil client, calling ``resend`` before each wait
    (loopback UDP can in principle lose a datagram)."""
    deadline = time.monotonic() + bound_s
    while time.monotonic() < deadline:
        if resend is not None:
            resend()
        message = client.recv_match(type=name, blocking=True, timeout=0.2)
        if message is not None:
            return message
    raise AssertionError(f"client did not receive {name} within {bound_s} s")


def pack_with(encoder: Any, message: Any, force_mavlink1: bool = False) -> bytes:
    frame = bytes(message.pack(encoder, force_mavlink1=force_mavlink1))
    encoder.seq = (encoder.seq + 1) % 256
    return frame


def gcs_encoder() -> Any:
    return mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)


def gcs_heartbeat_frame(encoder: Any) -> bytes:
    return pack_with(
        encoder,
        mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
        ),
    )


UNKNOWN_ID = 0xABCDE


def unknown_id_frame() -> bytes:
    """A well-formed MAVLink 2 frame of a message id no dialect defines (any CRC: nobody can
    check it without the message's CRC_EXTRA)."""
    assert UNKNOWN_ID not in mavlink2.mavlink_map
    payload = bytes(range(1, 9))
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 42, 1, UNKNOWN_ID & 0xFFFF, UNKNOWN_ID >> 16
    )
    return header + payload + b"\x12\x34"


def corrupted_crc(frame: bytes) -> bytes:
    return frame[:-1] + bytes([frame[-1] ^ 0xFF])


def garbage_without_markers(size: int, seed: int) -> bytes:
    """Random bytes with no start-of-frame marker (0xFD, 0xFE), so all of it is garbage."""
    rng = random.Random(seed)
    return bytes(rng.choice([b for b in range(256) if b not in (0xFD, 0xFE)]) for _ in range(size))


def counts(peer: Peer) -> tuple[int, int, int, int]:
    c = peer.counters
    return c.received, c.bad_crc, c.unknown, c.dropped


def wait_counters(
    link: MavlinkLinks, peer_of: Callable[[], Peer | None], ok: Callable[[Peer], bool]
) -> Peer:
    deadline = time.monotonic() + BOUND_S
    while True:
        link.poll(0.05)
        peer = peer_of()
        if peer is not None and ok(peer):
            return peer
        assert time.monotonic() < deadline, f"counters never reached the expected state: {peer}"


# --- endpoint specs -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "kind", "host", "port"),
    [
        ("udpout:127.0.0.1:14550", EndpointKind.UDPOUT, "127.0.0.1", 14550),
        ("udpin:0.0.0.0:14540", EndpointKind.UDPIN, "0.0.0.0", 14540),
        ("tcpin:localhost:5760", EndpointKind.TCPIN, "localhost", 5760),
        ("udpin:[::1]:0", EndpointKind.UDPIN, "::1", 0),
    ],
)
def test_endpoint_specs_parse(text: str, kind: EndpointKind, host: str, port: int) -> None:
    spec = parse_endpoint(text)
    assert (spec.kind, spec.host, spec.port, spec.text) == (kind, host, port, text)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("udp:127.0.0.1:14550", "unknown kind 'udp'"),
        ("tcp:127.0.0.1:5760", "unknown kind 'tcp'"),
        ("udpin:127.0.0.1", "no port"),
        ("udpin", "no ':'"),
        ("udpin:14550", "no port"),
        ("udpin::14550", "empty host"),
        ("udpin:127.0.0.1:99999", "above 65535"),
        ("udpin:127.0.0.1:-1", "not a number"),
        ("udpin:127.0.0.1:14550x", "not a number"),
        ("udpout:127.0.0.1:0", "not 0"),
        ("udpin:::1:14550", "brackets"),
        ("udpin:[::1:14550", "brackets"),
        ("udpin: 127.0.0.1:14550", "white space"),
    ],
)
def test_a_bad_spec_is_a_config_error_naming_the_spec_and_the_fault(
    text: str, problem: str
) -> None:
    with pytest.raises(EndpointSpecError) as info:
        parse_endpoint(text)
    message = str(info.value)
    assert repr(text) in message and problem in message, message
    assert isinstance(info.value, ValueError) and isinstance(info.value, FcsimError)
    with pytest.raises(EndpointSpecError):
        MavlinkLinks([text], SYSTEM_ID)


def test_bad_ids_and_an_empty_spec_list_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="system id 0"):
        MavlinkLinks(["udpin:127.0.0.1:0"], 0)
    with pytest.raises(ConfigError, match="component id 256"):
        MavlinkLinks(["udpin:127.0.0.1:0"], 1, 256)
    with pytest.raises(EndpointSpecError, match="no MAVLink endpoint"):
        MavlinkLinks([], 1)


def test_a_port_in_use_is_an_open_error_naming_the_spec(raw_udp: socket.socket) -> None:
    port = raw_udp.getsockname()[1]
    spec = f"udpin:127.0.0.1:{port}"
    with pytest.raises(EndpointOpenError) as info:
        MavlinkLinks(["tcpin:127.0.0.1:0", spec], SYSTEM_ID)
    assert repr(spec) in str(info.value) and isinstance(info.value, OSError)


# --- the three endpoint kinds with real clients ---------------------------------------------


def test_udpout_heartbeat_reaches_a_listening_client_and_its_answer_comes_back(
    links: Callable[..., MavlinkLinks], clients: Callable[[str], Any]
) -> None:
    gcs = clients("udpin:127.0.0.1:0")
    port = gcs.port.getsockname()[1]
    link = links(f"udpout:127.0.0.1:{port}")
    heartbeat = client_receives(gcs, "HEARTBEAT", lambda: link.send(vehicle_heartbeat()))
    assert heartbeat.get_srcSystem() == SYSTEM_ID and heartbeat.get_srcComponent() == 1
    assert heartbeat.type == mavlink2.MAV_TYPE_QUADROTOR
    assert heartbeat.get_msgbuf()[0] == 0xFD, "an unknown peer is spoken to in MAVLink 2"

    gcs_heartbeat_send(gcs)  # mavutil udpin answers whoever sent last: our udpout socket
    peer, message = first_of(poll_until(link, has_type("HEARTBEAT"), "GCS heartbeat"), "HEARTBEAT")
    assert message.get_srcSystem() == GCS_SYSTEM and message.type == mavlink2.MAV_TYPE_GCS
    assert peer.kind is EndpointKind.UDPOUT and peer.permanent
    assert peer.address == ("127.0.0.1", port), f"answer attributed to {peer}"
    assert link.peers == (peer,), f"the answer from the target is the target peer: {link.peers}"
    assert peer.last_heard_s is not None and peer.counters.received == 1


def test_udpin_heartbeat_from_a_client_is_returned_with_its_peer_and_replies_reach_it(
    links: Callable[..., MavlinkLinks], clients: Callable[[str], Any]
) -> None:
    link = links("udpin:127.0.0.1:0")
    assert link.peers == (), "udpin has no peer until someone sends"
    gcs = clients(f"udpout:127.0.0.1:{local_port(link)}")
    gcs_heartbeat_send(gcs)
    peer, message = first_of(poll_until(link, has_type("HEARTBEAT"), "GCS heartbeat"), "HEARTBEAT")
    assert message.get_srcSystem() == GCS_SYSTEM
    assert peer.kind is EndpointKind.UDPIN and not peer.permanent
    # mavutil's udpout socket is bound to 0.0.0.0: compare ports.
    assert peer.address[1] == gcs.port.getsockname()[1], f"{peer} is not the client's address"
    assert link.peers == (peer,)
    assert peer.mavlink_version == 2

    reply = client_receives(gcs, "HEARTBEAT", lambda: link.send(vehicle_heartbeat(), peer))
    assert reply.get_srcSystem() == SYSTEM_ID


def test_whoever_answers_a_udpout_socket_is_answered_too(
    links: Callable[..., MavlinkLinks], raw_udp: socket.socket
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as target:
        target.bind(("127.0.0.1", 0))
        link = links(f"udpout:127.0.0.1:{target.getsockname()[1]}")
        # Another remote writes to the udpout socket's own port (a GCS behind a router, say).
        raw_udp.sendto(gcs_heartbeat_frame(gcs_encoder()), ("127.0.0.1", local_port(link)))
        peer, _ = first_of(poll_until(link, has_type("HEARTBEAT"), "answer"), "HEARTBEAT")
        assert peer.address == raw_udp.getsockname() and not peer.permanent
        assert len(link.peers) == 2 and link.send(vehicle_heartbeat()) == 2
        target.settimeout(BOUND_S)
        for sock in (target, raw_udp):
            frame = sock.recv(1024)
            assert mavlink2.MAVLink(None).parse_buffer(frame)[0].get_srcSystem() == SYSTEM_ID


def test_ipv6_loopback_endpoints(links: Callable[..., MavlinkLinks]) -> None:
    try:
        probe = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        probe.bind(("::1", 0))
    except OSError:
        pytest.skip("no IPv6 loopback here")
    try:
        link = links("udpin:[::1]:0")
        probe.sendto(gcs_heartbeat_frame(gcs_encoder()), ("::1", local_port(link)))
        peer, _ = first_of(poll_until(link, has_type("HEARTBEAT"), "IPv6 heartbeat"), "HEARTBEAT")
        assert peer.address[:2] == probe.getsockname()[:2]
        assert link.send(vehicle_heartbeat(), peer) == 1
        probe.settimeout(BOUND_S)
        assert probe.recv(1024)[0] == 0xFD
    finally:
        probe.close()


def test_two_tcp_clients_both_receive_a_broadcast_and_each_is_its_own_peer(
    links: Callable[..., MavlinkLinks], clients: Callable[[str], Any]
) -> None:
    link = links("tcpin:127.0.0.1:0")
    port = local_port(link)
    first, second = clients(f"tcp:127.0.0.1:{port}"), clients(f"tcp:127.0.0.1:{port}")
    poll_until(link, lambda _: len(link.peers) == 2, "two TCP clients accepted")
    assert all(p.kind is EndpointKind.TCPIN for p in link.peers)
    assert len(link.sockets()) == 3 and len(set(link.filenos())) == 3

    assert link.send(vehicle_heartbeat()) == 2
    for client in (first, second):
        message = client_receives(client, "HEARTBEAT")
        assert message.get_srcSystem() == SYSTEM_ID

    gcs_heartbeat_send(second)
    peer, _ = first_of(poll_until(link, has_type("HEARTBEAT"), "heartbeat over TCP"), "HEARTBEAT")
    assert peer.address == second.port.getsockname(), f"{peer} is not the second client"


# --- sequence numbers: one per link -------------------------------------------------------

SEQUENCE_MESSAGES = 900
"""Messages sent in the per-link sequence test; each peer gets about 600 (past the wrap)."""
DRAIN_EVERY = 50
"""Sends between two drains of every station, well under a UDP socket buffer's datagrams."""


def station_peer(link: MavlinkLinks, station: Any) -> Peer:
    """The peer of a mavutil station (udpout stations are bound to 0.0.0.0: match the port)."""
    port = station.port.getsockname()[1]
    (peer,) = [p for p in link.peers if p.address[1] == port]
    return peer


def test_each_link_numbers_its_frames_contiguously_whatever_the_others_get(
    links: Callable[..., MavlinkLinks], clients: Callable[[str], Any]
) -> None:
    """Two UDP remotes and a TCP client (real mavutil stations) are sent broadcasts, messages
    of their own and messages to two of the three, interleaved at random: each sees its own
    sequence 0, 1, 2, ... through the wrap at 256 with no gap, and pymavlink's loss counter
    (what MAVProxy shows as a link's loss) stays 0."""
    link = links("udpin:127.0.0.1:0", "tcpin:127.0.0.1:0")
    stations = [
        clients(f"udpout:127.0.0.1:{local_port(link)}"),
        clients(f"udpout:127.0.0.1:{local_port(link)}"),
        clients(f"tcp:127.0.0.1:{local_port(link, 1)}"),
    ]
    for station in stations:
        gcs_heartbeat_send(station)
    poll_until(link, lambda _: sum(p.last_heard_s is not None for p in link.peers) == 3,
               "two UDP remotes and a TCP client heard")  # fmt: skip
    peers = [station_peer(link, station) for station in stations]
    rng = random.Random(12)
    sent: list[list[int]] = [[] for _ in stations]
    received: list[list[Any]] = [[] for _ in stations]

    def drain() -> None:
        deadline = time.monotonic() + BOUND_S
        for station, got, want in zip(stations, received, sent, strict=True):
            while len(got) < len(want):
                assert time.monotonic() < deadline, f"{len(got)} of {len(want)} arrived"
                message = station.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
                if message is not None and message.get_srcSystem() == SYSTEM_ID:
                    got.append(message)

    for index in range(SEQUENCE_MESSAGES):
        chosen = [i for i in range(3) if rng.random() < 2 / 3] or [rng.randrange(3)]
        message = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, index, 3, 3
        )
        assert link.send_to(message, [peers[i] for i in chosen]) == len(chosen)
        for i in chosen:
            sent[i].append(index)
        if index % DRAIN_EVERY == DRAIN_EVERY - 1:
            drain()
    drain()
    for name, station, peer, want, got in zip(
        ("UDP 1", "UDP 2", "TCP"), stations, peers, sent, received, strict=True
    ):
        assert len(want) >= 300, f"{name} was sent only {len(want)} messages"
        assert [m.custom_mode for m in got] == want, f"{name}: messages lost or reordered"
        seqs = [m.get_seq() for m in got]
        gaps = [(a, b) for a, b in itertools.pairwise(seqs) if (b - a) % 256 != 1]
        assert seqs[0] == 0 and not gaps, f"{name}: sequence starts at {seqs[0]}, gaps {gaps[:5]}"
        assert station.mav_loss == 0 and station.mav_count == len(want), (
            f"{name}: pymavlink counts {station.mav_loss} lost of {station.mav_count}"
        )
        assert peer.sequence == len(want) % 256


@pytest.mark.parametrize("crc", ["fastcrc", "pymavlink x25crc"])
def test_frames_stamped_for_each_link_are_what_pymavlink_packs_with_its_number(
    links: Callable[..., MavlinkLinks], monkeypatch: pytest.MonkeyPatch, crc: str
) -> None:
    """A message packed once and stamped for peers whose numbers differ: every frame is byte
    for byte pymavlink's with that peer's sequence number, in MAVLink 2 and in MAVLink 1
    (cut to the MAVLink 1 length), so its CRC is right; with fastcrc and without it."""
    if crc != "fastcrc":
        monkeypatch.setattr(link_module, "_MCRF4XX", None)
    link = links("udpin:127.0.0.1:0")
    address = ("127.0.0.1", local_port(link))
    remotes = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(4)]
    try:
        for number, remote in enumerate(remotes):
            remote.bind(("127.0.0.1", 0))
            remote.settimeout(BOUND_S)
            beat = mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
            )
            remote.sendto(pack_with(gcs_encoder(), beat, force_mavlink1=number >= 2), address)
        poll_until(link, lambda _: sum(p.last_heard_s is not None for p in link.peers) == 4,
                   "four remotes heard")  # fmt: skip
        by_port = {p.address[1]: p for p in link.peers}
        peers = [by_port[r.getsockname()[1]] for r in remotes]
        assert [p.mavlink_version for p in peers] == [2, 2, 1, 1]
        # Peers 0 and 2 are one message ahead of peers 1 and 3.
        for remote, peer in zip(remotes[::2], peers[::2], strict=True):
            assert link.send(vehicle_heartbeat(), peer) == 1
            remote.recv(1024)
        assert link.send(sys_status()) == 4
        for number, (remote, peer) in enumerate(zip(remotes, peers, strict=True)):
            module = mavlink2 if number < 2 else mavlink1
            encoder = module.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=1)
            encoder.seq = 1 if number % 2 == 0 else 0
            expected = module.MAVLink_sys_status_message(
                1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, *((14, 15, 16) if number < 2 else ())
            ).pack(encoder)
            assert remote.recv(1024) == bytes(expected), f"peer {number}: {peer}"
            assert peer.sequence == encoder.seq + 1
    finally:
        for remote in remotes:
            remote.close()


def test_bulk_frames_go_a_dozen_to_a_udp_datagram_and_in_one_write_over_tcp(
    links: Callable[..., MavlinkLinks], raw_udp: socket.socket
) -> None:
    """``send_packed_many`` of 30 LOG_DATA: over UDP three datagrams (12, 12, 6 frames), none
    over MAX_DATAGRAM_BYTES; over TCP the same 30 frames in the stream; each peer's numbers
    run on without a gap from what it had."""
    link = links("udpin:127.0.0.1:0", "tcpin:127.0.0.1:0")
    raw_udp.sendto(gcs_heartbeat_frame(gcs_encoder()), ("127.0.0.1", local_port(link)))
    tcp = socket.create_connection(("127.0.0.1", local_port(link, 1)), timeout=BOUND_S)
    try:
        poll_until(link, lambda _: len(link.peers) == 2, "a UDP and a TCP peer")
        udp_peer, tcp_peer = sorted(link.peers, key=lambda p: p.kind is EndpointKind.TCPIN)
        assert link.send(vehicle_heartbeat()) == 2  # both at sequence 1 now
        payloads = [struct.pack("<IHB", 90 * i, 1, 90) + bytes([i + 1]) * 90 for i in range(30)]
        crc_extra = mavlink2.MAVLink_log_data_message.crc_extra
        for peer in (udp_peer, tcp_peer):
            assert link.send_packed_many(mavlink2.MAVLINK_MSG_ID_LOG_DATA, crc_extra, payloads,
                                         peer) == 30  # fmt: skip
            assert peer.sequence == 31
        parser = mavlink2.MAVLink(None)
        sizes: list[int] = []
        counts: list[int] = []
        udp_frames: list[Any] = []
        while len(udp_frames) < 31:
            datagram = raw_udp.recv(65536)
            decoded = parser.parse_buffer(datagram) or []
            sizes.append(len(datagram))
            counts.append(len(decoded))
            udp_frames += decoded
        tcp_frames: list[Any] = []
        tcp_parser = mavlink2.MAVLink(None)
        while len(tcp_frames) < 31:
            tcp_frames += tcp_parser.parse_buffer(tcp.recv(65536)) or []
    finally:
        tcp.close()
    assert counts == [1, 12, 12, 6] and max(sizes) <= link_module.MAX_DATAGRAM_BYTES, sizes
    for frames in (udp_frames, tcp_frames):
        assert [m.get_type() for m in frames] == ["HEARTBEAT"] + ["LOG_DATA"] * 30
        assert [m.get_seq() for m in frames] == list(range(31))
        assert [m.ofs for m in frames[1:]] == [90 * i for i in range(30)]
        assert all(bytes(m.data) == bytes([m.ofs // 90 + 1]) * 90 for m in frames[1:])


# --- MAVLink 1 ------------------------------------------------------------------------------


def test_a_mavlink1_client_gets_mavlink1_replies_without_extension_fields(
    links: Callable[..., MavlinkLinks], clients: Callable[[str], Any]
) -> None:
    link = links("udpin:127.0.0.1:0")
    gcs = clients(f"udpout:127.0.0.1:{local_port(link)}")
    gcs_heartbeat_send(gcs, force_mavlink1=True)
    peer, message = first_of(poll_until(link, has_type("HEARTBEAT"), "v1 heartbeat"), "HEARTBEAT")
    assert message.get_msgbuf()[0] == 0xFE and peer.mavlink_version == 1

    reply = client_receives(gcs, "SYS_STATUS", lambda: link.send(sys_status(), peer))
    frame = bytes(reply.get_msgbuf())
    assert frame[0] == 0xFE, f"reply to a MAVLink 1 peer starts with {frame[0]:#x}"
    assert frame[1] == 31, f"MAVLink 1 SYS_STATUS payload is 31 bytes, got {frame[1]}"
    assert reply.onboard_control_sensors_present == 1 and reply.battery_remaining == 7
    # A MAVLink 1-only parser accepts it too (its CRC and length are MAVLink 1's).
    only_v1 = mavlink1.MAVLink(None)
    decoded = only_v1.parse_buffer(frame)
    assert decoded and decoded[0].get_type() == "SYS_STATUS" and decoded[0].errors_count4 == 13

    # Ids above 255 cannot be framed in MAVLink 1: they go as MAVLink 2, as the version
    # handshake expects (its PROTOCOL_VERSION, 300, is in no dialect of pymavlink 2.4.50).
    button = mavlink2.MAVLink_button_change_message(1, 2, 3)
    assert button.id > 255
    answer = client_receives(gcs, "BUTTON_CHANGE", lambda: link.send(button, peer))
    assert answer.get_msgbuf()[0] == 0xFD and answer.state == 3

    gcs_heartbeat_send(gcs)  # now it speaks MAVLink 2 too
    poll_until(link, lambda _: peer.mavlink_version == 2, "peer upgraded to MAVLink 2")


def test_mavlink1_lengths_match_the_mavlink1_dialect() -> None:
    lengths = link_module._V1_PAYLOAD_LENGTH
    assert lengths[mavlink2.MAVLINK_MSG_ID_HEARTBEAT] == 9
    assert lengths[mavlink2.MAVLINK_MSG_ID_SYS_STATUS] == 31
    assert lengths[mavlink2.MAVLINK_MSG_ID_COMMAND_ACK] == 3
    assert all(m <= 255 for m in lengths)
    for message_id, length in lengths.items():
        v2 = mavlink2.mavlink_map[message_id]
        assert v2.crc_extra == mavlink1.mavlink_map[message_id].crc_extra
        assert length <= v2.unpacker.size


# --- hostile input --------------------------------------------------------------------------


def test_garbage_bad_crc_unknown_ids_and_truncated_datagrams_are_counted_and_dropped(
    links: Callable[..., MavlinkLinks], raw_udp: socket.socket
) -> None:
    link = links("udpin:127.0.0.1:0")
    address = ("127.0.0.1", local_port(link))
    encoder = gcs_encoder()

    def peer() -> Peer | None:
        return next(iter(link.all_peers), None)

    raw_udp.sendto(garbage_without_markers(200, seed=1), address)
    wait_counters(link, peer, lambda p: counts(p) == (0, 0, 0, 1))

    raw_udp.sendto(corrupted_crc(gcs_heartbeat_frame(encoder)), address)
    wait_counters(link, peer, lambda p: p.counters.bad_crc == 1)

    raw_udp.sendto(unknown_id_frame(), address)
    wait_counters(link, peer, lambda p: p.counters.unknown == 1)

    dropped = counts(peer() or pytest.fail("no peer"))[3]
    raw_udp.sendto(gcs_heartbeat_frame(encoder)[:8], address)  # truncated
    wait_counters(link, peer, lambda p: p.counters.dropped > dropped)

    rng = random.Random(2)  # hostile: random bytes, markers included
    for _ in range(20):
        raw_udp.sendto(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 600))), address)
    raw_udp.sendto(gcs_heartbeat_frame(encoder), address)
    received = poll_until(link, has_type("HEARTBEAT"), "good heartbeat after the bad input")
    good_peer, message = first_of(received, "HEARTBEAT")
    assert message.get_srcSystem() == GCS_SYSTEM
    assert good_peer.counters.received == 1, f"only the good heartbeat decodes: {received}"
    assert good_peer.counters.bad_crc >= 1 and good_peer.counters.unknown >= 1


def test_a_good_frame_right_behind_bad_ones_in_one_datagram_still_decodes(
    links: Callable[..., MavlinkLinks], raw_udp: socket.socket
) -> None:
    link = links("udpin:127.0.0.1:0")
    encoder = gcs_encoder()
    truncated = gcs_heartbeat_frame(encoder)[:7]
    datagram = (
        garbage_without_markers(30, seed=3)
        + corrupted_crc(gcs_heartbeat_frame(encoder))
        + truncated
        + unknown_id_frame()
        + gcs_heartbeat_frame(encoder)
    )
    raw_udp.sendto(datagram, ("127.0.0.1", local_port(link)))
    received = poll_until(link, has_type("HEARTBEAT"), "heartbeat behind bad frames")
    peer, _ = first_of(received, "HEARTBEAT")
    assert peer.counters.received == 1
    assert peer.counters.bad_crc >= 1, peer.counters
    assert peer.counters.dropped >= 1, peer.counters


def test_over_tcp_a_truncated_frame_does_not_swallow_the_next_good_one(
    links: Callable[..., MavlinkLinks],
) -> None:
    link = links("tcpin:127.0.0.1:0")
    encoder = gcs_encoder()
    stream = (
        garbage_without_markers(50, seed=4)
        + corrupted_crc(gcs_heartbeat_frame(encoder))
        + unknown_id_frame()
        + gcs_heartbeat_frame(encoder)[:9]  # claims 9 payload bytes, stops after 0
        + gcs_heartbeat_frame(encoder)
        + gcs_heartbeat_frame(encoder)
    )
    with socket.create_connection(("127.0.0.1", local_port(link)), timeout=BOUND_S) as tcp:
        tcp.sendall(stream)
        received = poll_until(
            link,
            lambda r: sum(m.get_type() == "HEARTBEAT" for _, m in r) == 2,
            "both good heartbeats over TCP",
        )
    peer = received[0][0]
    assert [m.get_seq() for _, m in received] == [2, 3], "the two good frames, in order"
    assert peer.counters.received == 2
    # The truncated frame's header ends inside the next frame's, so pymavlink reads it as a
    # frame of an unknown id (0xFD0000) or of bad CRC: either way three bad frames were seen.
    bad = peer.counters.bad_crc + peer.counters.unknown
    assert peer.counters.bad_crc >= 1 and peer.counters.unknown >= 1 and bad >= 3, peer.counters


def test_a_frame_with_a_good_crc_but_a_payload_longer_than_its_message_is_dropped(
    links: Callable[..., MavlinkLinks], raw_udp: socket.socket
) -> None:
    link = links("udpin:127.0.0.1:0")
    heartbeat = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    payload = heartbeat.unpacker.pack(0, 6, 8, 0, 0, 3) + bytes(range(1, 12))  # 9 + 11 bytes
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, GCS_SYSTEM, 1, 0, 0)
    crc = mavlink2.x25crc(header[1:] + payload)
    crc.accumulate(bytes([heartbeat.crc_extra]))
    oversized = header + payload + struct.pack("<H", crc.crc)
    assert mavlink2.MAVLink(None).parse_buffer(oversized)[0].get_type() == "HEARTBEAT", (
        "pymavlink itself accepts the oversized frame"
    )
    address = ("127.0.0.1", local_port(link))
    raw_udp.sendto(oversized, address)
    raw_udp.sendto(gcs_heartbeat_frame(gcs_encoder()), address)
    received = poll_until(link, has_type("HEARTBEAT"), "the good heartbeat")
    assert len(received) == 1 and received[0][1].get_seq() == 0
    assert received[0][0].counters.dropped >= 1


def _single_frames(encoder: Any) -> list[tuple[str, bytes]]:
    """Datagrams of one frame each, as ground stations send them."""
    mission_item = mavlink2.MAVLink_mission_item_int_message(
        SYSTEM_ID, 1, 3, 3, 16, 0, 1, 0.0, 2.5, 0.0, -1.5, 473977418, 85455940, 10.0, 0
    )
    param_set = mavlink2.MAVLink_param_set_message(SYSTEM_ID, 1, b"SMC_Z_K", 7.5, 9)
    statustext = mavlink2.MAVLink_statustext_message(4, b"x" * 50, 0, 0)  # no NUL at the end
    return [
        ("heartbeat", gcs_heartbeat_frame(encoder)),
        ("mission item, trailing zeros cut", pack_with(encoder, mission_item)),
        ("param set", pack_with(encoder, param_set)),
        ("statustext without NUL", pack_with(encoder, statustext)),
        ("MAVLink 1 param set", pack_with(encoder, param_set, force_mavlink1=True)),
    ]


def test_a_datagram_of_one_frame_decodes_as_pymavlink_parses_it(
    links: Callable[..., MavlinkLinks], raw_udp: socket.socket
) -> None:
    link = links("udpin:127.0.0.1:0")
    address = ("127.0.0.1", local_port(link))
    for what, frame in _single_frames(gcs_encoder()):
        expected = mavlink2.MAVLink(None).parse_buffer(frame)
        assert expected is not None and len(expected) == 1, what
        raw_udp.sendto(frame, address)
        received = poll_until(link, lambda r: bool(r), what)
        assert len(received) == 1, f"{what}: {received}"
        message = received[0][1]
        assert message.to_dict() == expected[0].to_dict(), what
        assert message.get_header().__dict__ == expected[0].get_header().__dict__, what
        assert bytes(message.get_msgbuf()) == frame, what


def test_good_frames_of_messages_the_caller_does_not_use_are_counted_not_decoded(
    links: Callable[..., MavlinkLinks], raw_udp: socket.socket
) -> None:
    link = links("udpin:127.0.0.1:0")
    link.accepted_ids = frozenset({mavlink2.MAVLINK_MSG_ID_PARAM_SET})
    address = ("127.0.0.1", local_port(link))
    encoder = gcs_encoder()
    raw_udp.sendto(gcs_heartbeat_frame(encoder), address)  # not accepted: ignored
    raw_udp.sendto(corrupted_crc(gcs_heartbeat_frame(encoder)), address)  # bad: counted so
    param_set = mavlink2.MAVLink_param_set_message(SYSTEM_ID, 1, b"SMC_Z_K", 7.5, 9)
    raw_udp.sendto(pack_with(encoder, param_set), address)
    received = poll_until(link, has_type("PARAM_SET"), "the accepted PARAM_SET")
    assert [m.get_type() for _, m in received] == ["PARAM_SET"]
    peer = received[0][0]
    assert (peer.counters.ignored, peer.counters.bad_crc, peer.counters.received) == (1, 1, 1)
    assert peer in link.peers, "a peer heard through ignored frames is a peer all the same"


def test_a_tcp_client_that_does_not_read_loses_messages_never_the_framing(
    links: Callable[..., MavlinkLinks],
) -> None:
    link = links("tcpin:127.0.0.1:0")
    client = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        client.connect(("127.0.0.1", local_port(link)))
        poll_until(link, lambda _: len(link.peers) == 1, "TCP client")
        peer = link.peers[0]
        deadline = time.monotonic() + BOUND_S
        while peer.counters.send_dropped < 10:  # fill both socket buffers, never blocking
            assert time.monotonic() < deadline, f"send never found the buffer full: {peer}"
            link.send(bulky())
        assert peer.connected, "a slow reader is not a broken peer"
        # Drain, sending one more message each round so a half-sent frame is completed.
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        decoded: list[Any] = []
        client.settimeout(0.2)
        deadline = time.monotonic() + BOUND_S
        while peer.counters.sent - len(decoded) > 1:
            assert time.monotonic() < deadline, f"{len(decoded)} of {peer.counters.sent} arrived"
            link.send(bulky())
            try:
                chunk = client.recv(65536)
            except TimeoutError:
                continue
            decoded += parser.parse_buffer(chunk) or []
    finally:
        client.close()
    bad = [m for m in decoded if m.get_type() != "ENCAPSULATED_DATA" or bytes(m.data) != BULK]
    assert not bad, f"the stream broke: {bad[:3]}"
    # A frame the full buffer refused whole took no sequence number (as ArduPilot makes no
    # message that does not fit): what the client reads is numbered without a gap.
    seqs = [m.get_seq() for m in decoded]
    gaps = sum((b - a) % 256 != 1 for a, b in itertools.pairwise(seqs))
    assert peer.counters.send_dropped >= 10 and gaps == 0, (
        f"{peer.counters.send_dropped} frames refused, {gaps} gaps in the sequence read"
    )


# --- peers going away -----------------------------------------------------------------------


def test_a_tcp_client_disconnecting_is_removed(
    links: Callable[..., MavlinkLinks], clients: Callable[[str], Any]
) -> None:
    link = links("tcpin:127.0.0.1:0")
    staying = clients(f"tcp:127.0.0.1:{local_port(link)}")
    leaving = clients(f"tcp:127.0.0.1:{local_port(link)}")
    poll_until(link, lambda _: len(link.peers) == 2, "two TCP clients")
    gcs_heartbeat_send(leaving)
    gone, _ = first_of(poll_until(link, has_type("HEARTBEAT"), "heartbeat"), "HEARTBEAT")
    leaving.close()
    poll_until(link, lambda _: len(link.peers) == 1, "disconnect noticed")
    assert not gone.connected and gone not in link.peers
    assert link.counters.tcp_disconnects == 1
    assert link.send(vehicle_heartbeat(), gone) == 0, "sending to a gone peer is a no-op"
    assert link.send(vehicle_heartbeat()) == 1
    assert client_receives(staying, "HEARTBEAT").get_srcSystem() == SYSTEM_ID


def test_a_tcp_client_vanishing_while_we_send_is_dropped_without_raising(
    links: Callable[..., MavlinkLinks], clients: Callable[[str], Any]
) -> None:
    link = links("tcpin:127.0.0.1:0")
    client = clients(f"tcp:127.0.0.1:{local_port(link)}")
    poll_until(link, lambda _: len(link.peers) == 1, "TCP client")
    peer = link.peers[0]
    # Reset the connection (SO_LINGER 0), then only send, never poll: the send path alone
    # must notice the broken pipe.
    client.port.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    client.close()
    deadline = time.monotonic() + BOUND_S
    while peer.connected:
        assert time.monotonic() < deadline, "a reset TCP peer was never dropped by send()"
        link.send(vehicle_heartbeat())
    assert link.peers == () and link.counters.tcp_disconnects == 1


def test_sending_to_an_unreachable_udpout_target_does_not_raise(
    links: Callable[..., MavlinkLinks],
) -> None:
    # Nothing listens on either (tests send only to loopback addresses).
    link = links(
        f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}",
        f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}",
    )
    for _ in range(20):
        link.send(vehicle_heartbeat())
        assert link.poll(0.01) == []
    for peer in link.peers:
        assert peer.counters.sent + peer.counters.send_dropped == 20, f"{peer}: {peer.counters}"


def test_silent_udp_peers_are_forgotten_and_targets_are_not(
    links: Callable[..., MavlinkLinks], raw_udp: socket.socket
) -> None:
    now = [1000.0]
    link = links(
        f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}",
        "udpin:127.0.0.1:0",
        udp_peer_timeout_s=30.0,
        clock=lambda: now[0],
    )
    raw_udp.sendto(gcs_heartbeat_frame(gcs_encoder()), ("127.0.0.1", local_port(link, 1)))
    poll_until(link, has_type("HEARTBEAT"), "heartbeat on udpin")
    assert len(link.peers) == 2
    now[0] += 29.0
    link.poll(0.0)
    assert len(link.peers) == 2, "forgotten before the timeout"
    now[0] += 2.0
    link.poll(0.0)
    assert [p.kind for p in link.peers] == [EndpointKind.UDPOUT], f"left: {link.peers}"
    assert link.counters.peers_expired == 1


def test_a_remote_that_sent_only_garbage_gets_no_broadcast(
    links: Callable[..., MavlinkLinks], raw_udp: socket.socket
) -> None:
    link = links("udpin:127.0.0.1:0")
    raw_udp.sendto(garbage_without_markers(64, seed=5), ("127.0.0.1", local_port(link)))
    poll_until(link, lambda _: bool(link.all_peers), "garbage read")
    assert link.peers == (), "a remote must send a real frame before it gets telemetry"
    assert link.send(vehicle_heartbeat()) == 0


# --- the caller's side ----------------------------------------------------------------------


def test_idle_poll_returns_nothing_and_close_is_idempotent(
    links: Callable[..., MavlinkLinks],
) -> None:
    link = links("udpin:127.0.0.1:0", "tcpin:127.0.0.1:0")
    assert link.poll(0.0) == [] and link.poll(0.01) == []
    link.close()
    link.close()
    assert link.poll(0.0) == [] and link.send(vehicle_heartbeat()) == 0


def test_a_message_that_cannot_be_packed_raises_and_keeps_the_sequence(
    links: Callable[..., MavlinkLinks],
) -> None:
    link = links(f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}")
    bad = mavlink2.MAVLink_heartbeat_message(300, 0, 0, 0, 0, 3)  # type is a uint8
    with pytest.raises(MessageEncodeError, match="HEARTBEAT"):
        link.send(bad)
    assert link.peers[0].sequence == 0


def test_with_block_closes_every_socket() -> None:
    with MavlinkLinks(["udpin:127.0.0.1:0", "tcpin:127.0.0.1:0"], SYSTEM_ID) as link:
        sockets = link.sockets()
        assert all(s.fileno() >= 0 for s in sockets)
    assert all(s.fileno() == -1 for s in sockets)


def test_module_states_its_purpose_and_import_rules() -> None:
    doc = link_module.__doc__ or ""
    assert "Must not import" in doc and "server" in doc and "Signing" in doc
