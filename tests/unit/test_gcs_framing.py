"""The client's frame reader (``gcs_tools.framing``): LOG_DATA decoded on its fast path exactly
as pymavlink decodes it (trailing-zero trimmed payloads included), every other message left
to pymavlink, frames cut at any byte boundary, garbage and bad CRCs skipped without losing the
frame after them."""

from __future__ import annotations

import random

from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_tools.framing import FrameReader, LogData


def codec() -> mavlink2.MAVLink:
    parser = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    parser.robust_parsing = True
    return parser


def frames() -> tuple[list[bytes], list[tuple[str, object]]]:
    """A mixed stream from system 7 and what each frame carries."""
    vehicle = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    rng = random.Random(3)
    out: list[bytes] = []
    want: list[tuple[str, object]] = []
    for index in range(40):
        if index % 5 == 0:
            message = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 3, 3)
            want.append(("HEARTBEAT", 4))
        else:
            count = rng.choice([90, 90, 17, 0])
            data = [rng.randrange(1, 256) for _ in range(count)] + [0] * (90 - count)
            if index % 7 == 0:
                data = [0] * 90  # all-zero data: the payload is trimmed to its header
            message = mavlink2.MAVLink_log_data_message(3, index * 90, count, data)
            want.append(("LOG_DATA", (3, index * 90, count, bytes(data))))
        out.append(bytes(message.pack(vehicle)))
    return out, want


def carried(message: object) -> tuple[str, object]:
    kind = message.get_type()  # type: ignore[attr-defined]
    if kind == "HEARTBEAT":
        return kind, message.custom_mode  # type: ignore[attr-defined]
    data = message.data  # type: ignore[attr-defined]
    return kind, (message.id, message.ofs, message.count, bytes(data))  # type: ignore[attr-defined]


def test_log_data_takes_the_fast_path_and_matches_pymavlink() -> None:
    stream, want = frames()
    reader = FrameReader(codec())
    got = reader.feed(b"".join(stream))
    assert [carried(m) for m in got] == want
    fast = [m for m in got if m.get_type() == "LOG_DATA"]
    assert all(isinstance(m, LogData) for m in fast)
    assert all(m.get_srcSystem() == 7 and m.get_srcComponent() == 1 for m in fast)
    assert [m.get_msgbuf() for m in got] == stream, "a tlog records the frames as received"


def test_frames_cut_anywhere_come_out_whole() -> None:
    stream, want = frames()
    data = b"".join(stream)
    rng = random.Random(11)
    reader = FrameReader(codec())
    got = []
    position = 0
    while position < len(data):
        step = rng.randrange(1, 60)
        got += reader.feed(data[position : position + step])
        position += step
    assert [carried(m) for m in got] == want


def test_garbage_and_bad_crcs_are_skipped_without_losing_the_next_frame() -> None:
    stream, want = frames()
    corrupted = bytearray(stream[1])  # a LOG_DATA with one data byte flipped: CRC fails
    corrupted[20] ^= 0xFF
    broken_heartbeat = bytearray(stream[5])
    broken_heartbeat[-1] ^= 0xFF
    noise = bytes([0x00, 0xFD, 0x03, 0x55, 0xFE])  # stray magic bytes among junk
    data = noise + bytes(corrupted) + stream[2] + bytes(broken_heartbeat) + stream[6] + stream[0]
    got = FrameReader(codec()).feed(data)
    assert [carried(m) for m in got] == [want[2], want[6], want[0]]


def test_signed_log_data_and_mavlink1_go_to_pymavlink() -> None:
    v1 = mavlink1.MAVLink(None, srcSystem=7, srcComponent=1)
    heartbeat_v1 = bytes(mavlink1.MAVLink_heartbeat_message(2, 3, 0, 5, 3, 3).pack(v1))
    signed = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    signed.signing.secret_key = bytes(32)
    signed.signing.link_id = 1
    signed.signing.sign_outgoing = True
    log_signed = bytes(
        mavlink2.MAVLink_log_data_message(2, 900, 90, list(range(1, 91))).pack(signed)
    )
    got = FrameReader(codec()).feed(heartbeat_v1 + log_signed)
    assert [m.get_type() for m in got] == ["HEARTBEAT", "LOG_DATA"]
    assert got[0].custom_mode == 5
    assert not isinstance(got[1], LogData) and list(got[1].data) == list(range(1, 91))
