"""LOG_DATA output cost: one packet packed and sent by the log service, against pymavlink.

1. **Floor**: pymavlink's own path, ``MAVLink_log_data_message(...).pack(encoder)`` (what
   ``MavlinkLinks.send`` costs per message, CRC by fastcrc when installed).
2. **Packing** the same frame with ``link.pack_frame`` (a ``struct`` header and the CRC),
   checked byte-identical to the floor's output.
3. **Service**: ``LogService.pump`` sending a 10 MB log over a real UDP link to a socket
   nobody reads (the kernel drops them; the send cost is the vehicle's), packets per second
   and MB/s, the rate the ground side can at most see (goal ≥ 1 MB/s, ~12k packets/s). The
   peer's pace is lifted (a rate no link reaches), so that what is measured is the cost of
   sending, twelve frames a datagram, not the pace a ground station would be given.

    .venv/bin/python -m benchmarks.log_data_encode [--packets 20000] [--megabytes 10]
"""

import argparse
import os
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.autopilot.ground import ScriptedControl
from firmware_sim.autopilot.logger import LogDirectory
from firmware_sim.mavlink.link import MavlinkLinks, pack_frame
from firmware_sim.mavlink.logs import DATA_LENGTH, TO_THE_END, PaceLimits
from firmware_sim.mavlink.server import LOG_BUDGET_PER_SERVICE, MavlinkServer
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.store import ParameterStore


def _pymavlink_us(packets: int, data: bytes) -> float:
    encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    started = time.perf_counter()
    for i in range(packets):
        mavlink.MAVLink_log_data_message(1, i * DATA_LENGTH, DATA_LENGTH, data).pack(encoder)
    return (time.perf_counter() - started) / packets * 1e6


def _packed_us(packets: int, data: bytes) -> float:
    crc_extra = mavlink.MAVLink_log_data_message.crc_extra
    started = time.perf_counter()
    for i in range(packets):
        payload = (i * DATA_LENGTH).to_bytes(4, "little") + b"\x01\x00" + bytes((DATA_LENGTH,))
        pack_frame(mavlink.MAVLINK_MSG_ID_LOG_DATA, crc_extra, payload + data, i % 256, 1, 1, 2)
    return (time.perf_counter() - started) / packets * 1e6


def _identical(data: bytes) -> bool:
    encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    expected = mavlink.MAVLink_log_data_message(1, 900, DATA_LENGTH, data).pack(encoder)
    payload = (900).to_bytes(4, "little") + b"\x01\x00" + bytes((DATA_LENGTH,)) + data
    crc_extra = mavlink.MAVLink_log_data_message.crc_extra
    return bool(pack_frame(120, crc_extra, payload, 0, 1, 1, 2) == bytes(expected))


def _service(megabytes: float, directory: Path) -> tuple[float, int]:
    logs = LogDirectory(directory, 10**12)
    _number, handle = logs.create()
    os.write(handle, os.urandom(int(megabytes * 1e6)))
    os.close(handle)
    logs.active = None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        port = sink.getsockname()[1]
        links = MavlinkLinks([f"udpout:127.0.0.1:{port}"], 1)
        try:
            server = MavlinkServer(links, ParameterStore(PARAMETERS, None), ScriptedControl(), 1,
                                   "bench", log_storage=logs)  # fmt: skip
            assert server.logs is not None
            server.logs.limits = PaceLimits(initial=1e9, maximum=1e9)
            request: Any = mavlink.MAVLink_log_request_data_message(1, 1, 1, 0, TO_THE_END)
            server.logs.handle_log_request_data(links.peers[0], request)
            started = time.perf_counter()
            while server.logs.pending:
                server.logs.pump(LOG_BUDGET_PER_SERVICE)
            elapsed = time.perf_counter() - started
        finally:
            links.close()
    return elapsed, server.logs.sent_packets


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--packets", type=int, default=20_000)
    parser.add_argument("--megabytes", type=float, default=10.0)
    arguments = parser.parse_args()
    data = bytes(range(DATA_LENGTH))
    floor = _pymavlink_us(arguments.packets, data)
    packed = _packed_us(arguments.packets, data)
    with tempfile.TemporaryDirectory(prefix="fcsim-log-data-") as directory:
        elapsed, sent = _service(arguments.megabytes, Path(directory))
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(f"pymavlink LOG_DATA construct + pack: {floor:.2f} µs per packet (floor)")
    print(
        f"pack_frame LOG_DATA: {packed:.2f} µs per packet: ratio {packed / floor:.3f} to the "
        f"floor; byte-identical: {_identical(data)}"
    )
    print(
        f"LogService.pump of a {arguments.megabytes:g} MB log over UDP ({LOG_BUDGET_PER_SERVICE} "
        f"per call): {sent} packets in {elapsed:.2f} s: {sent / elapsed:.0f} packets/s, "
        f"{sent * DATA_LENGTH / elapsed / 1e6:.2f} MB/s (goal ≥ 1 MB/s), "
        f"{elapsed / sent * 1e6:.2f} µs per packet sent"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
