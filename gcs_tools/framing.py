"""MAVLink framing for the client's reader, with a fast path for LOG_DATA.

What it is for: the reader thread of :class:`gcs_tools.client.link.Link` turns received bytes
into messages with :class:`FrameReader`. Every frame but one kind goes to pymavlink's parser,
one frame at a time, exactly as before. LOG_DATA (MAVLink 2: unsigned when read without a
signing key; signed when read with one, its signature and timestamp checked by pymavlink's own
``check_signature``, as its decode would) is decoded here instead, with
one ``struct`` call and the same CRC check: a log download brings tens of thousands of them a
second, and pymavlink's generic decode (a Python int per data byte, a message object built
field by field) costs several times more than the rest of the download's work per packet, on
the same core as the vehicle on a small machine.

Framing: a MAVLink 2 frame is 0xFD, payload length, incompat and compat flags, seq, system,
component, a 24-bit message id, the payload (trailing zero bytes trimmed), a CRC-16/MCRF4XX of
everything after the magic plus the message's CRC_EXTRA, and a 13-byte signature if incompat
flag 0x01 is set; a MAVLink 1 frame is 0xFE, length, seq, system, component, id, payload, CRC.
Bytes that do not start a frame, or a frame whose CRC fails, are skipped one byte at a time
(the resynchronisation pymavlink's robust parsing does), so hostile input costs time, never a
message after it.

Must not import: anything of the project; only pymavlink among third-party packages.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
HEADER_V2 = 10
HEADER_V1 = 6
CRC_SIZE = 2
SIGNATURE_SIZE = 13
SIGNED = 0x01
LOG_DATA_ID: int = mavlink2.MAVLINK_MSG_ID_LOG_DATA
LOG_DATA_CRC_EXTRA = bytes([mavlink2.MAVLink_log_data_message.crc_extra])
LOG_DATA_PAYLOAD = struct.Struct("<IHB90s")
"""ofs, id, count, data: LOG_DATA's wire order (largest fields first)."""


class LogData:
    """A LOG_DATA decoded by the fast path: the attributes and methods of a pymavlink message
    that the client and the log download use; ``data`` is ``bytes`` (90 of them)."""

    __slots__ = ("_frame", "_signed", "component", "count", "data", "id", "ofs", "system")

    def __init__(
        self, frame: bytes, system: int, component: int, payload: bytes, signed: bool = False
    ) -> None:
        self._frame = frame
        self._signed = signed
        self.system = system
        self.component = component
        ofs, identifier, count, data = LOG_DATA_PAYLOAD.unpack(
            payload.ljust(LOG_DATA_PAYLOAD.size, b"\0")
        )
        self.ofs: int = ofs
        self.id: int = identifier
        self.count: int = count
        self.data: bytes = data

    def get_type(self) -> str:
        return "LOG_DATA"

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's name
        return LOG_DATA_ID

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self.system

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self.component

    def get_msgbuf(self) -> bytes:
        """The frame as received (what a tlog records)."""
        return self._frame

    def get_signed(self) -> bool:
        """Whether its signature was checked good (read with a signing key)."""
        return self._signed


class FrameReader:
    """Bytes in, messages out; a frame cut by a read boundary waits for the next bytes."""

    def __init__(self, codec: Any) -> None:
        """``codec``: the pymavlink ``MAVLink`` object that parses every other frame."""
        self.codec = codec
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[Any]:
        """The messages completed by ``data`` (BAD_DATA ones left out)."""
        buffer = self._buffer
        buffer += data
        # The fast path takes unsigned frames read without a key, signed ones read with one
        # (checked); an unsigned one read with a key is pymavlink's to refuse.
        fast_flags = 0 if self.codec.signing.secret_key is None else SIGNED
        messages: list[Any] = []
        position = 0
        end = len(buffer)
        while position < end:
            magic = buffer[position]
            if magic == MAGIC_V2:
                if end - position < HEADER_V2:
                    break
                length = buffer[position + 1]
                size = HEADER_V2 + length + CRC_SIZE
                if buffer[position + 2] & SIGNED:
                    size += SIGNATURE_SIZE
                if end - position < size:
                    break
                frame = bytes(buffer[position : position + size])
                message_id = frame[7] | frame[8] << 8 | frame[9] << 16
                if message_id == LOG_DATA_ID and frame[2] == fast_flags:
                    message = self._log_data(frame, length)
                else:
                    message = self._generic(frame)
            elif magic == MAGIC_V1:
                if end - position < 2:
                    break
                size = HEADER_V1 + buffer[position + 1] + CRC_SIZE
                if end - position < size:
                    break
                frame = bytes(buffer[position : position + size])
                message = self._generic(frame)
            else:
                position += 1  # not the start of a frame: resynchronise
                continue
            if message is None:
                position += 1  # a bad CRC or an unknown frame: resynchronise inside it
                continue
            messages.append(message)
            position += size
        del buffer[:position]
        return messages

    def _log_data(self, frame: bytes, length: int) -> LogData | None:
        body_end = HEADER_V2 + length
        crc = x25crc(frame[1:body_end])
        crc.accumulate(LOG_DATA_CRC_EXTRA)
        if crc.crc != frame[body_end] | frame[body_end + 1] << 8:
            return None
        signed = bool(frame[2] & SIGNED)
        if signed:
            signing = self.codec.signing
            if not self.codec.check_signature(bytearray(frame), frame[5], frame[6]):
                signing.badsig_count += 1
                signing.reject_count += 1
                return None
            signing.goodsig_count += 1
        return LogData(frame, frame[5], frame[6], frame[HEADER_V2:body_end], signed)

    def _generic(self, frame: bytes) -> Any:
        """pymavlink's parse of exactly one frame; None if it is not a good message."""
        codec = self.codec
        try:
            parsed = codec.parse_buffer(frame) or []
        except Exception:  # hostile bytes: pymavlink may raise anything
            parsed = []
        # Whatever pymavlink kept of a frame it did not take is dropped: this reader decides
        # where frames are.
        codec.buf = bytearray()
        codec.buf_index = 0
        codec.expected_length = mavlink2.HEADER_LEN_V1 + 2
        codec.have_prefix_error = False
        good = [m for m in parsed if m.get_type() != "BAD_DATA"]
        return good[0] if len(good) == 1 else None
