"""A UDP flooder in a process of its own, for ``benchmarks.realtime_jitter --flood``: it sends
the fuzz campaign's frames (``benchmarks.fuzz_campaign``, 4096 of them replayed) at a fixed
rate to one loopback port, so that the benchmark measures a loop beside the flood without the
flooder's Python competing for the measuring process's interpreter lock.

    python -m benchmarks._udp_flooder PORT RATE

It prints ``ready`` once its frames are built and it starts sending, floods until SIGTERM (or
until its parent is gone), then prints ``sent N`` (frames a second achieved) and exits 0.
"""

import argparse
import contextlib
import os
import random
import signal
import socket
import sys
import time
from types import FrameType

from benchmarks.fuzz_campaign import FrameFactory, handled_types, supported_commands

POOL_SIZE = 4096
BATCH_S = 0.001
"""The flooder sends what is due every millisecond (a saturated radio's bursts are longer)."""


def flood(port: int, rate: float) -> int:
    """Send ``rate`` frames a second to 127.0.0.1:``port`` until SIGTERM, or until the
    benchmark that started it is gone (killed, it sends no SIGTERM: an orphaned flooder would
    load the machine for every later figure); the rate achieved."""
    stopped = False
    parent = os.getppid()

    def stop(_signal: int, _frame: FrameType | None) -> None:
        nonlocal stopped
        stopped = True

    signal.signal(signal.SIGTERM, stop)
    factory = FrameFactory(random.Random(7), handled_types(), handled_types(), supported_commands())
    pool = [factory.frame() for _ in range(POOL_SIZE)]
    target = ("127.0.0.1", port)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        print("ready", flush=True)
        began = time.perf_counter()
        count = 0
        while not stopped and os.getppid() == parent:
            due = int((time.perf_counter() - began) * rate)
            # Checked in the burst too: a flooder that cannot keep up never leaves it.
            while count < due and not stopped:
                # A full send buffer drops the frame, as a saturated radio would.
                with contextlib.suppress(OSError):
                    sock.sendto(pool[count % POOL_SIZE], target)
                count += 1
            time.sleep(BATCH_S)
        return round(count / (time.perf_counter() - began))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("port", type=int, help="loopback UDP port to flood")
    parser.add_argument("rate", type=float, help="frames a second")
    arguments = parser.parse_args()
    if not 0 < arguments.port < 65536 or not arguments.rate > 0:
        print(
            f"port {arguments.port} must be in 1..65535 and rate {arguments.rate} positive",
            file=sys.stderr,
        )
        return 2
    print(f"sent {flood(arguments.port, arguments.rate)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
