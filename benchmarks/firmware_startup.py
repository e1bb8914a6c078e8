"""``firmware-sim`` start-up: wall time from starting the command to its first HEARTBEAT on a
ground station's UDP port, with its plant in process (``--plant inproc``) and with its
``plant-sim`` child (the default), realtime, compiled kernels in the cache; each a fresh process
as a user starts it (``python -m firmware_sim.autopilot``, what the console script runs).

The vehicle sends its first HEARTBEAT on its first tick, once its plant has answered; so the
figure is the whole start: the interpreter, the imports (numpy, numba, zenoh, pymavlink), the
kernels loaded from the cache, the parameters, the zenoh session, the plant (its own start too,
for a child) and the MAVLink links.

Floor, measured in the same run, alternating with the runs: the interpreter's own start-up
(``python -c pass``); the ratio over it is what the program's start adds.

    .venv/bin/python -m benchmarks.firmware_startup [--repeats 7]
"""

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks._firmware_run import firmware_command

BOUND_S = 60.0
"""Wall bound on one start: reached only when something is broken."""
PLACEMENTS = ("inproc", "process")


def first_heartbeat_s(plant: str, folder: Path) -> float:
    """Start firmware-sim with ``--plant plant``; wall seconds to its first HEARTBEAT."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station:
        station.bind(("127.0.0.1", 0))
        station.settimeout(BOUND_S)
        port = station.getsockname()[1]
        parser = mavlink.MAVLink(None)
        command = firmware_command(
            ["--plant", plant, "--mavlink", f"udpout:127.0.0.1:{port}", "--log-dir", "none",
             "--params-file", str(folder / f"{plant}.parm")]
        )  # fmt: skip
        began = time.perf_counter()
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while True:
                datagram = station.recv(65536)
                messages = parser.parse_buffer(datagram) or []
                if any(message.get_type() == "HEARTBEAT" for message in messages):
                    return time.perf_counter() - began
        finally:
            process.terminate()
            process.wait(BOUND_S)


def interpreter_s() -> float:
    began = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    return time.perf_counter() - began


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    arguments = parser.parse_args()
    load_before = os.getloadavg()[0]
    starts: dict[str, list[float]] = {plant: [] for plant in PLACEMENTS}
    floors: list[float] = []
    with tempfile.TemporaryDirectory() as scratch:
        for _ in range(arguments.repeats):
            for plant in PLACEMENTS:
                starts[plant].append(first_heartbeat_s(plant, Path(scratch)))
                floors.append(interpreter_s())
    floor = statistics.median(floors)
    print(
        f"firmware-sim to its first HEARTBEAT, realtime, median of {arguments.repeats}; load "
        f"average {load_before:.2f} before, {os.getloadavg()[0]:.2f} after; floor (python -c "
        f"pass) {floor:.3f} s"
    )
    for plant in PLACEMENTS:
        median = statistics.median(starts[plant])
        print(
            f"  --plant {plant:8s} {median:.3f} s (min {min(starts[plant]):.3f}, max "
            f"{max(starts[plant]):.3f}); ratio {median / floor:.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
