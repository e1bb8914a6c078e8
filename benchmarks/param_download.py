"""Full parameter download: PARAM_REQUEST_LIST to the last PARAM_VALUE, pymavlink on loopback.

A realtime vehicle (400 Hz) serves MAVLink on a free TCP port; a pymavlink client requests the
list ``--repeats`` times and times each download until every index has arrived (and counts
losses: indices that never arrived). Goal: ≤ 50 ms for the whole table, no loss.

Floor, measured in the same run on the same connection: one PARAM_REQUEST_READ answered by one
PARAM_VALUE, the round trip of a single parameter (the vehicle answers in the idle time between
control ticks, so it is a wait for the next tick only when the request lands in a tick or in
the margin before one).

With ``--signing`` the downloads are timed again, same run, same vehicle, after SETUP_SIGNING
over the (secure) TCP link, the client signing and checking every frame with pymavlink: the
figure with MAVLink 2 signing on beside the one with it off, and their ratio.

    .venv/bin/python -m benchmarks.param_download [--repeats 20] [--signing]
"""

import argparse
import hashlib
import shutil
import statistics
import subprocess
import tempfile
import time

from pymavlink import mavutil

from benchmarks._firmware_run import connect_retrying, firmware_command
from firmware_sim.testing import free_port


def download(connection: mavutil.mavfile) -> tuple[float, int, int]:
    """Seconds for one full list, indices received, param_count."""
    while connection.recv_match(type="PARAM_VALUE", blocking=False) is not None:
        pass  # drain what an earlier round left
    seen: set[int] = set()
    count = -1
    began = time.perf_counter()
    connection.mav.param_request_list_send(1, 1)
    while count < 0 or len(seen) < count:
        message = connection.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
        if message is None:
            break
        count = message.param_count
        seen.add(message.param_index)
    return time.perf_counter() - began, len(seen), count


def single_read(connection: mavutil.mavfile) -> float:
    began = time.perf_counter()
    connection.mav.param_request_read_send(1, 1, b"SMC_Z_K", -1)
    connection.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
    return time.perf_counter() - began


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--signing", action="store_true", help="again with signing on")
    arguments = parser.parse_args()
    port = free_port()
    state = tempfile.mkdtemp(prefix="fcsim-bench-")
    vehicle = subprocess.Popen(
        firmware_command(
            [
                "--mavlink",
                f"tcpin:127.0.0.1:{port}",
                "--params-file",
                f"{state}/params.parm",
            ]
        ),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        connection = connect_retrying(f"tcp:127.0.0.1:{port}")
        connection.wait_heartbeat(timeout=60)
        times, losses, floors = [], 0, []
        count = 0
        for _ in range(arguments.repeats):
            seconds, received, count = download(connection)
            times.append(seconds)
            losses += count - received
            floors.append(single_read(connection))
        figure = statistics.median(times) * 1e3
        floor = statistics.median(floors) * 1e3
        print(
            f"full parameter download ({count} parameters, TCP loopback, realtime 400 Hz), median "
            f"of {arguments.repeats}: {figure:.1f} ms (goal ≤ 50: "
            f"{'met' if figure <= 50 and losses == 0 else 'NOT met'}), lost {losses}"
        )
        print(
            f"floor: one PARAM_REQUEST_READ round trip {floor:.2f} ms; ratio {figure / floor:.1f}"
        )
        if arguments.signing:
            key = hashlib.sha256(b"benchmark").digest()
            connection.mav.setup_signing_send(1, 1, list(key), 0)
            connection.setup_signing(key, sign_outgoing=True)
            signed = connection.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            while signed is not None and not signed.get_signed():
                signed = connection.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            if signed is None:
                raise RuntimeError("no signed HEARTBEAT after SETUP_SIGNING")
            signed_times, signed_losses = [], 0
            for _ in range(arguments.repeats):
                seconds, received, count = download(connection)
                signed_times.append(seconds)
                signed_losses += count - received
            with_signing = statistics.median(signed_times) * 1e3
            print(
                f"with MAVLink 2 signing on (every frame signed and checked), median of "
                f"{arguments.repeats}: {with_signing:.1f} ms, lost {signed_losses}; ratio to "
                f"signing off {with_signing / figure:.2f}, to the floor {with_signing / floor:.1f}"
            )
        connection.close()
    finally:
        vehicle.terminate()
        vehicle.wait(10)
        shutil.rmtree(state, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
