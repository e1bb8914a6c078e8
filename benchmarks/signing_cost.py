"""What MAVLink 2 signing costs the vehicle per message, in process: sending (stamping a packed
frame for a peer, and signing it) and receiving (decoding a frame, and checking its signature
and timestamp), each beside its floor, the same work without signing, measured in this run.

- send: ``link._stamped`` of a packed ATTITUDE (28-byte payload) for a peer, as every
  broadcast does for every peer but the first, without and with a signature (the per-peer
  SHA-256, link id and timestamp); and ``link.pack_frame`` of a LOG_DATA (the log download's
  bulk path), without and with.
- receive: pymavlink's ``decode`` of one PARAM_SET frame (what the link's fast path does), and
  the same decode of the signed frame plus :meth:`Signing.check` (what the link does with a
  signed one; the check alone printed beside).

Each figure is the best of ``--repeats`` rounds of ``--count`` calls, in µs per call, and the
ratio to its floor.

    .venv/bin/python -m benchmarks.signing_cost [--count 20000] [--repeats 7]
"""

import argparse
import os
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.link import _stamped, pack_frame
from firmware_sim.mavlink.signing import Signing, SigningRecord

KEY = bytes(range(1, 33))


def best_us(call: Callable[[int], object], count: int, repeats: int) -> float:
    """Best per-call µs of ``repeats`` rounds of ``count`` calls of ``call(i)``."""
    best = float("inf")
    for _ in range(repeats):
        began = time.perf_counter()
        for i in range(count):
            call(i)
        best = min(best, (time.perf_counter() - began) / count * 1e6)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=7)
    arguments = parser.parse_args()
    n, r = arguments.count, arguments.repeats
    load_before = os.getloadavg()[0]
    signing = Signing(SigningRecord(KEY, 0))

    attitude = mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03)
    encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packed = bytes(attitude.pack(encoder))
    crc = attitude.crc_extra
    stamp = best_us(lambda i: _stamped(packed, i & 0xFF, crc), n, r)
    stamp_signed = best_us(lambda i: _stamped(packed, i & 0xFF, crc, signing, 1), n, r)

    log_crc = mavlink.MAVLink_log_data_message.crc_extra
    payload = bytes(4) + bytes((1, 0, 90)) + bytes(range(90))
    log_id = mavlink.MAVLINK_MSG_ID_LOG_DATA
    pack = best_us(lambda i: pack_frame(log_id, log_crc, payload, i & 0xFF, 1, 1, 2), n, r)
    pack_signed = best_us(
        lambda i: pack_frame(log_id, log_crc, payload, i & 0xFF, 1, 1, 2, signing, 1), n, r
    )

    ground = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    request = mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 3.0, 9)
    plain_frame = bytearray(request.pack(ground))
    ground.signing.secret_key = KEY
    ground.signing.sign_outgoing = True
    ground.signing.timestamp = signing.timestamp
    signed_frames = [bytes(request.pack(ground)) for _ in range(n * r + 1)]
    parser_ = mavlink.MAVLink(None)
    decode = best_us(lambda i: parser_.decode(bytearray(plain_frame)), n, r)
    frames = iter(signed_frames)

    def decode_and_check(_: int) -> None:
        frame = next(frames)
        parser_.decode(bytearray(frame))
        if signing.check(frame) is not None:
            raise RuntimeError("a fresh signed frame was refused")

    checked = best_us(decode_and_check, n, 1)
    check_alone = checked - decode
    load_after = os.getloadavg()[0]
    print(f"MAVLink 2 signing cost per message, in process (best of {r} x {n}; 1-min load "
          f"{load_before:.2f} before, {load_after:.2f} after):")  # fmt: skip
    print(f"  send, stamp an ATTITUDE for a peer: {stamp:.2f} µs unsigned (floor), "
          f"{stamp_signed:.2f} µs signed: ratio {stamp_signed / stamp:.2f}, "
          f"+{stamp_signed - stamp:.2f} µs")  # fmt: skip
    print(f"  send, pack_frame a LOG_DATA: {pack:.2f} µs unsigned (floor), {pack_signed:.2f} µs "
          f"signed: ratio {pack_signed / pack:.2f}, +{pack_signed - pack:.2f} µs")  # fmt: skip
    print(f"  receive, decode a PARAM_SET: {decode:.2f} µs unsigned (floor), {checked:.2f} µs "
          f"signed and checked: ratio {checked / decode:.2f}, +{check_alone:.2f} µs "
          f"(one round of {n}: each frame is checked once)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
