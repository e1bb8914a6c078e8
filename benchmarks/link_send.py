"""Cost of the vehicle's MAVLink send path per message: ``MavlinkLinks.send`` of a telemetry
message to one and to three UDP peers, and ``send_packed`` of a LOG_DATA, against a floor.

Each link stamps its own sequence number into a message packed once (DESIGN.md section 4
point 6): a second and third peer cost the patch of one byte and the CRC redone, plus their
``sendto``. This prints what that costs, so a change to the send path can be measured before
and after on the same machine.

Setup: a ``MavlinkLinks`` with three ``udpout`` endpoints to loopback sockets that nobody
reads (the kernel drops what overflows them; the cost measured is the sender's), the
ATTITUDE message a stream sends every tick, built once and sent N times.

Floor: what any send costs without the link, pymavlink's ``message.pack(encoder)`` of the same
message plus one ``socket.sendto`` of the frame, per peer.

    .venv/bin/python -m benchmarks.link_send [--messages 10000] [--repeats 9]
"""

from __future__ import annotations

import argparse
import os
import socket
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.link import MavlinkLinks

PEERS = 3


def _attitude() -> mavlink.MAVLink_attitude_message:
    return mavlink.MAVLink_attitude_message(123456, 0.01, -0.02, 1.5, 0.001, 0.002, -0.003)


def _best_us(run: Callable[[int], None], messages: int, repeats: int) -> float:
    """The least, over ``repeats``, of the CPU µs (this thread's, user and system) per
    message of ``run(messages)``: on a shared machine the least is the run the others
    disturbed least, and CPU time leaves out the time spent waiting for a core."""
    samples = []
    for _ in range(repeats):
        started = time.thread_time()
        run(messages)
        samples.append((time.thread_time() - started) / messages * 1e6)
    return min(samples)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=9)
    arguments = parser.parse_args()
    sinks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(PEERS)]
    for sink in sinks:
        sink.bind(("127.0.0.1", 0))
    ports = [sink.getsockname()[1] for sink in sinks]
    links = MavlinkLinks([f"udpout:127.0.0.1:{port}" for port in ports], 1)
    message = _attitude()
    encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    targets = [("127.0.0.1", port) for port in ports]
    one = links.peers[:1]
    crc_extra = mavlink.MAVLink_log_data_message.crc_extra
    log_payload = bytes(7) + bytes(range(1, 91))
    try:

        def floor(peers: int) -> Callable[[int], None]:
            def run(count: int) -> None:
                for _ in range(count):
                    frame = bytes(message.pack(encoder))
                    for target in targets[:peers]:
                        sender.sendto(frame, target)

            return run

        def link_send(count: int) -> None:
            for _ in range(count):
                links.send_to(message, one)

        def link_broadcast(count: int) -> None:
            for _ in range(count):
                links.send(message)

        def packed(count: int) -> None:
            peer = one[0]
            for _ in range(count):
                links.send_packed(mavlink.MAVLINK_MSG_ID_LOG_DATA, crc_extra, log_payload, peer)

        n, r = arguments.messages, arguments.repeats
        floor_one = _best_us(floor(1), n, r)
        floor_all = _best_us(floor(PEERS), n, r)
        send_one = _best_us(link_send, n, r)
        send_all = _best_us(link_broadcast, n, r)
        send_packed = _best_us(packed, n, r)
    finally:
        links.close()
        sender.close()
        for sink in sinks:
            sink.close()
    load = os.getloadavg()
    print(f"MAVLink send path, CPU µs per message, least of {r} runs of {n} "
          f"(load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}):")  # fmt: skip
    print(f"  send ATTITUDE to 1 peer: {send_one:.2f} µs; floor (pack + sendto) "
          f"{floor_one:.2f} µs, ratio {send_one / floor_one:.2f}")  # fmt: skip
    print(f"  send ATTITUDE to {PEERS} peers: {send_all:.2f} µs; floor (pack once + {PEERS} "
          f"sendto) {floor_all:.2f} µs, ratio {send_all / floor_all:.2f}")  # fmt: skip
    print(f"  send_packed LOG_DATA to 1 peer: {send_packed:.2f} µs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
