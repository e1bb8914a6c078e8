"""Lockstep speed: simulated seconds per wall second of the paper's helix, both plant placements.

The firmware flies the paper's experiment (docs/paper.md: the 100 s helix, cascaded SMC,
Table 2 gains, the paper's two motor faults; 400 Hz loop, 1200 Hz RK4) in lockstep, for
``--seconds`` simulated seconds, in three set-ups, each beside its floor measured in the same
run:

- ``--plant inproc`` with MAVLink on (three links, as ``make run`` has them) and the onboard
  log, and bare
  (``--mavlink none --log-dir none``): the floor is a bare zenoh round trip inside one session
  of one process with the same payloads (``zenoh_roundtrip.measure_inprocess_roundtrip_us``).
  Goal ≥ 50x real time (moonshot 100x);
- ``--plant process`` (a ``plant-sim`` child), bare: the floor is the bare two-process zenoh
  round trip with the same payloads over the link's transport, a Unix-domain socket
  (``zenoh_roundtrip.measure_roundtrip_us(unix=True)``); loopback TCP's is printed beside it.
  Goal: a tick ≤ 1.5x that round trip. The firmware polls 100 µs for each state before it
  blocks (``plant_link.LOCKSTEP_SPIN_US``); with ``--wait sleep`` beside it, it blocks at once,
  as the floor's ends do.

With ``--secure``, also ``--plant process`` bare over the shipped secured link
(``config/zenoh``: mutual TLS and access control, fresh throwaway certificates), beside the
plain one in the same run: the ratio of the two ticks is the cost of the security. (With
``--plant inproc`` no message crosses a link, so TLS and the access control cost nothing.)

Speeds are the firmware's own steady-state figure (first tick to last, start-up excluded),
with the median and p99 of its ticks' wall times (its ``tick wall time`` line; medians over
the runs), so that a wait that lowers the average can be seen not to lengthen the tail.
Then that command with its three links and ``--plant inproc``, start-up included, as wall
time of the whole process (MAVLink on free loopback ports, logs in a temporary directory).
Goal < 3 s.
Medians of ``--repeats`` runs.

    .venv/bin/python -m benchmarks.lockstep_speed [--seconds 100] [--repeats 3] [--secure]
"""

import argparse
import socket
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from benchmarks._firmware_run import firmware_command, run_firmware, secured_link
from benchmarks.zenoh_roundtrip import measure_inprocess_roundtrip_us, measure_roundtrip_us
from firmware_sim.testing import free_port

PAPER_FLIGHT = [
    "--lockstep", "--trajectory", "helix", "--controller", "cascaded", "--gains", "table2",
    "--fault", "motor2:speed:0.54@20", "--fault", "motor1:speed:0.55@40",
]  # fmt: skip
BARE = ["--mavlink", "none", "--log-dir", "none"]
LOOP_RATE_HZ = 400
SPEED_GOAL = 50.0
TICK_RATIO_GOAL = 1.5
END_TO_END_GOAL_S = 3.0
PLAIN_PROCESS = "process, bare"
BLOCKING_PROCESS = "process, bare, --wait sleep (no poll)"
SECURED = "process, bare, secured link (mTLS, ACL)"


def default_links() -> list[str]:
    """The default MAVLink links (two UDP outputs, one TCP server) on free loopback ports."""
    udp = [free_port(socket.SOCK_DGRAM) for _ in range(2)]
    return [
        "--mavlink", f"udpout:127.0.0.1:{udp[0]}", "--mavlink", f"udpout:127.0.0.1:{udp[1]}",
        "--mavlink", f"tcpin:127.0.0.1:{free_port(socket.SOCK_STREAM)}",
    ]  # fmt: skip


def end_to_end_s(seconds: float, log_dir: Path) -> float:
    """Wall seconds of the whole command, three MAVLink links, the plant in process."""
    command = firmware_command(
        [*PAPER_FLIGHT, "--duration", f"{seconds:g}", "--plant", "inproc", *default_links(),
         "--log-dir", str(log_dir), "--out", str(log_dir / "run.npz")]
    )  # fmt: skip
    began = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True, timeout=900)
    return time.perf_counter() - began


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=100.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--secure",
        action="store_true",
        help="also the plant process over the secured link (config/zenoh), beside the plain one",
    )
    arguments = parser.parse_args()
    duration = ["--duration", f"{arguments.seconds:g}"]
    setups = {
        "inproc, 3 MAVLink links, onboard log": ["--plant", "inproc", *default_links()],
        "inproc, bare": ["--plant", "inproc", *BARE],
        PLAIN_PROCESS: ["--plant", "process", *BARE],
        BLOCKING_PROCESS: ["--plant", "process", *BARE, "--wait", "sleep"],
    }
    speeds: dict[str, list[float]] = {name: [] for name in setups}
    spreads: dict[str, list[tuple[float, float]]] = {name: [] for name in setups}
    floors: dict[str, list[float]] = {"inproc": [], "process": [], "tcp": []}
    walls: list[float] = []
    with tempfile.TemporaryDirectory(prefix="lockstep-speed-") as temporary:
        logs = Path(temporary)
        if arguments.secure:
            secured = secured_link(logs / "zenoh")
            setups[SECURED] = ["--plant", "process", *BARE, *secured.firmware_arguments()]
            speeds[SECURED] = []
            spreads[SECURED] = []
        for _ in range(arguments.repeats):  # interleaved: slow drifts of the host hit them all
            floors["inproc"].append(measure_inprocess_roundtrip_us()["median"])
            floors["process"].append(measure_roundtrip_us(5000, unix=True)["median"])
            floors["tcp"].append(measure_roundtrip_us(5000)["median"])
            for name, options in setups.items():
                log_dir = ["--log-dir", str(logs)] if "MAVLink" in name else []
                scheme = "tls" if name == SECURED else "tcp"
                run = run_firmware([*PAPER_FLIGHT, *duration, *options, *log_dir], scheme=scheme)
                speeds[name].append(run["speed"])
                spreads[name].append((run["tick_p50"], run["tick_p99"]))
            walls.append(end_to_end_s(arguments.seconds, logs))
    print(
        f"lockstep, the paper's helix with two faults, 400 Hz loop / 1200 Hz RK4, "
        f"{arguments.seconds:g} s simulated, median of {arguments.repeats}:"
    )
    for name, runs in speeds.items():
        speed = statistics.median(runs)
        tick_us = 1e6 / (speed * LOOP_RATE_HZ)
        placement = name.split(",")[0]
        # The secured link is TLS over TCP, whose round trip is its floor.
        floor = statistics.median(floors["tcp" if name == SECURED else placement])
        if placement == "inproc":
            verdict = f"goal ≥ {SPEED_GOAL:g}x: {'met' if speed >= SPEED_GOAL else 'NOT met'}"
        else:
            ratio_met = tick_us / floor <= TICK_RATIO_GOAL
            verdict = f"goal tick ≤ {TICK_RATIO_GOAL}x floor: {'met' if ratio_met else 'NOT met'}"
        if placement == "inproc":
            link = "in-process zenoh round trip"
        elif name == SECURED:
            link = "two-process zenoh round trip, loopback TCP"
        else:
            link = (
                "two-process zenoh round trip, Unix-domain socket; loopback TCP "
                f"{statistics.median(floors['tcp']):.1f} µs"
            )
        p50 = statistics.median(spread[0] for spread in spreads[name])
        p99 = statistics.median(spread[1] for spread in spreads[name])
        print(
            f"  {name:49s} {speed:6.1f}x real time, {tick_us:6.1f} µs per tick (p50 {p50:.0f}, "
            f"p99 {p99:.0f}); floor {floor:6.1f} µs ({link}), ratio {tick_us / floor:5.2f}; "
            f"{verdict}"
        )
    if arguments.secure:
        plain_tick = 1e6 / (statistics.median(speeds[PLAIN_PROCESS]) * LOOP_RATE_HZ)
        secured_tick = 1e6 / (statistics.median(speeds[SECURED]) * LOOP_RATE_HZ)
        print(
            f"  secured link / plain link, plant process, bare: {secured_tick:.1f} / "
            f"{plain_tick:.1f} µs per tick = {secured_tick / plain_tick:.2f}; runs secured "
            + " ".join(f"{v:.1f}x" for v in speeds[SECURED])
            + ", plain "
            + " ".join(f"{v:.1f}x" for v in speeds[PLAIN_PROCESS])
        )
    wall = statistics.median(walls)
    print(
        f"  the command with 3 links and --plant inproc, start-up included: {wall:.2f} s wall for "
        f"{arguments.seconds:g} s (goal < {END_TO_END_GOAL_S:g} s: "
        f"{'met' if wall < END_TO_END_GOAL_S else 'NOT met'}); runs "
        + " ".join(f"{w:.2f}" for w in walls)
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
