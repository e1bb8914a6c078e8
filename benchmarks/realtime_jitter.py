"""Realtime jitter: tick-start error of the firmware loop at 400 Hz against a bare loop, and
the same loop while ground stations load it.

1. The bare loop: the same ``Pacer`` (same rate, same waiting method) with no work, in this
   process, for ``--seconds`` (default 60).
2. The firmware flying a hover in realtime with its plant, MAVLink off. Goal: p99 ≤ 1.5× the
   bare loop's, no overruns on an idle machine.
3. With ``--load``: the firmware again with MAVLink on (free loopback ports) while two
   pymavlink ground stations (TCP and UDP) take the default telemetry streams and one of them
   re-downloads every parameter each second. Goal: p99 ≤ 1.5× the same loop's idle p99 with
   MAVLink on and nobody connected (measured too), no overruns.

4. With ``--param-sets N``: an interactive vehicle (parameters persisted to a ``.parm`` file)
   idling on the ground in realtime while one pymavlink ground station sends N PARAM_SETs a
   second and waits for each echo; prints the loop's figures and the PARAM_SET round trip.
   Goal: no overruns caused by the parameter writes.

5. With ``--flood N``: the firmware with MAVLink on while one ground station floods its UDP
   link with N frames a second (the fuzz campaign's frames, ``benchmarks.fuzz_campaign``,
   4096 of them replayed, from a process of its own: ``benchmarks._udp_flooder``) and a
   second one on TCP takes the default streams. Its floor is the bare loop measured twice in
   the same run: alone, and beside the same flooder sending the same rate to a UDP socket
   nobody reads (what the flood costs the machine without any firmware: the flooder's CPU,
   the kernel's delivery and drops). Goal: no more overruns than the bare loop beside the
   flood, and the TCP station's ATTITUDE rate as without the flood (measured too). With
   ``--repeat R`` it measures R rounds and prints the medians; with ``--realtime-priority P``
   every loop of it, bare and firmware, runs under SCHED_FIFO at P (the firmware's option of
   that name). The firmware's own counters are printed beside: messages it read, datagrams
   the kernel dropped, ticks whose input budget ran out, refusal texts held back.

    .venv/bin/python -m benchmarks.realtime_jitter [--seconds 60] [--wait hybrid] [--load]
        [--param-sets 10] [--flood 50000 [--repeat 3] [--realtime-priority 50]]
"""

import argparse
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
from pymavlink import mavutil

from benchmarks._firmware_run import connect_retrying, figures_of, firmware_command, run_firmware
from firmware_sim.autopilot.clock import WAIT_METHODS, Pacer, use_realtime_priority
from firmware_sim.testing import free_port

RATE_HZ = 400


def bare_loop(seconds: float, method: str, priority: int | None = None) -> dict[str, float]:
    """The bare loop's figures; with ``priority``, run under SCHED_FIFO at it (as
    ``firmware-sim --realtime-priority``), this thread put back to the normal scheduler after."""
    pacer = Pacer(1_000_000 // RATE_HZ, method)
    if priority is not None:
        use_realtime_priority(priority)
    cpu = time.process_time()
    wall = time.perf_counter()
    try:
        for _ in range(round(seconds * RATE_HZ)):
            pacer.wait()
    finally:
        if priority is not None:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    errors = np.asarray(pacer.stats.start_errors_us)
    return {
        "p50": float(np.percentile(errors, 50)),
        "p99": float(np.percentile(errors, 99)),
        "max": float(errors.max()),
        "overruns": float(pacer.stats.overruns),
        "cpu": 100.0 * (time.process_time() - cpu) / (time.perf_counter() - wall),
    }


def _ground_station(
    url: str, stop: threading.Event, download_params: bool, counts: dict[str, int] | None = None
) -> None:
    """Take every message; beat at 1 Hz; optionally re-download all parameters each second;
    with ``counts``, count ATTITUDE and HEARTBEAT (and the wall ms of the first and last)."""
    try:
        connection = connect_retrying(url, give_up=stop.is_set)
    except OSError:
        return
    if connection is None:
        return
    # When the run ends the vehicle closes the TCP link; pymavlink would then print "EOF on
    # TCP socket" on every read until this thread is told to stop. End at the hang-up instead.
    hung_up = threading.Event()
    connection.handle_eof = hung_up.set
    connection.handle_disconnect = hung_up.set
    next_beat = 0.0
    while not stop.is_set() and not hung_up.is_set():
        now = time.monotonic()
        if now >= next_beat:
            next_beat = now + 1.0
            connection.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            if download_params:
                connection.mav.param_request_list_send(1, 1)
        try:
            message = connection.recv_match(blocking=True, timeout=0.1)
        except OSError:
            break  # the firmware ended the run and reset the link
        if counts is not None and message is not None:
            kind = message.get_type()
            if kind in ("ATTITUDE", "HEARTBEAT"):
                now_ms = int(time.monotonic() * 1000)
                counts.setdefault("first", now_ms)
                counts[kind] = counts.get(kind, 0) + 1
                counts["last"] = now_ms
    connection.close()


def _run_beside(
    command: list[str],
    state: str,
    threads: list[threading.Thread],
    stop: threading.Event,
    seconds: float,
) -> dict[str, float]:
    """Run the firmware ``command`` in ``state`` (removed after) with ``threads`` (ground
    stations, a flooder) beside it, stopped when it ends; its figures."""
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=state
    )
    for thread in threads:
        thread.start()
    stdout, _ = process.communicate(timeout=seconds + 120)
    stop.set()
    for thread in threads:
        thread.join()
    shutil.rmtree(state, ignore_errors=True)
    return figures_of(stdout)


def loaded_runs(seconds: float, method: str) -> tuple[dict[str, float], dict[str, float]]:
    """(idle with MAVLink on, loaded by two ground stations) figures of the firmware."""
    results = []
    for load in (False, True):
        tcp, udp = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
        state = tempfile.mkdtemp(prefix="fcsim-bench-")
        command = firmware_command(
            [
                "--trajectory",
                "hover",
                "--duration",
                str(seconds),
                "--wait",
                method,
                "--mavlink",
                f"tcpin:127.0.0.1:{tcp}",
                "--mavlink",
                f"udpin:127.0.0.1:{udp}",
            ]
        )
        stop = threading.Event()
        stations = []
        if load:
            stations = [
                threading.Thread(target=_ground_station, args=(f"tcp:127.0.0.1:{tcp}", stop, True)),
                threading.Thread(
                    target=_ground_station, args=(f"udpout:127.0.0.1:{udp}", stop, False)
                ),
            ]
        results.append(_run_beside(command, state, stations, stop, seconds))
    return results[0], results[1]


def param_set_run(seconds: float, method: str, rate: float) -> tuple[dict[str, float], list[float]]:
    """(figures, PARAM_SET round trips in ms) of an interactive vehicle taking ``rate``
    PARAM_SETs a second, each waited for."""
    tcp = free_port(socket.SOCK_STREAM)
    state = tempfile.mkdtemp(prefix="fcsim-bench-")
    command = firmware_command(
        ["--duration", str(seconds), "--wait", method, "--mavlink", f"tcpin:127.0.0.1:{tcp}",
         "--params-file", f"{state}/vehicle.parm", "--log-dir", "none"]
    )  # fmt: skip
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=state
    )
    round_trips: list[float] = []
    connection = connect_retrying(f"tcp:127.0.0.1:{tcp}")
    connection.wait_heartbeat(timeout=60)
    end = time.monotonic() + seconds - 3
    value = 150.0
    while time.monotonic() < end:
        value = 150.0 if value != 150.0 else 151.0
        sent = time.perf_counter()
        connection.mav.param_set_send(
            1, 1, b"SMC_Z_K", value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        )
        while True:
            message = connection.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
            if message is None:
                raise RuntimeError("no PARAM_VALUE echo within 5 s")
            if message.param_id == "SMC_Z_K" and message.param_value == value:
                break
        round_trips.append((time.perf_counter() - sent) * 1e3)
        time.sleep(max(0.0, 1.0 / rate - (time.perf_counter() - sent)))
    stdout, _ = process.communicate(timeout=seconds + 120)
    connection.close()
    shutil.rmtree(state, ignore_errors=True)
    return figures_of(stdout), round_trips


class Flooder:
    """``benchmarks._udp_flooder`` sending ``rate`` fuzz frames a second to loopback UDP
    ``port``, in a process of its own (so that the measuring process's loop shares the machine
    with the flood, not its interpreter lock); started once it floods, stopped by
    :meth:`stop`."""

    def __init__(self, port: int, rate: float) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "benchmarks._udp_flooder", str(port), f"{rate:g}"],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.process.stdout is not None
        if self.process.stdout.readline().strip() != "ready":
            self.process.kill()
            raise RuntimeError(f"the flooder exited {self.process.wait()} before flooding")

    def stop(self) -> int:
        """Stop it; the frames a second it sent."""
        self.process.send_signal(signal.SIGTERM)
        stdout, _ = self.process.communicate(timeout=30)
        found = re.search(r"sent (\d+)", stdout)
        return int(found.group(1)) if found else 0


def bare_loop_beside_flood(
    seconds: float, method: str, rate: float, priority: int | None = None
) -> tuple[dict[str, float], int]:
    """(figures, frames sent a second) of the bare loop while the flooder sends ``rate``
    frames a second to a UDP socket nobody reads: the machine's share of the flood (the
    flooder's CPU, the kernel's loopback delivery and drops), without any firmware."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        flooder = Flooder(int(sink.getsockname()[1]), rate)
        try:
            figures = bare_loop(seconds, method, priority)
        finally:
            sent = flooder.stop()
    return figures, sent


def flood_runs(
    seconds: float, method: str, rate: float, priority: int | None = None
) -> list[tuple[dict[str, float], dict[str, int], int]]:
    """(figures, stream counts, flood frames sent a second) of the firmware without and with
    the flood (``--realtime-priority priority`` if given)."""
    options = [] if priority is None else ["--realtime-priority", str(priority)]
    results = []
    for flood in (0.0, rate):
        tcp, udp = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
        state = tempfile.mkdtemp(prefix="fcsim-bench-")
        command = firmware_command(
            ["--trajectory", "hover", "--duration", str(seconds), "--wait", method,
             "--mavlink", f"tcpin:127.0.0.1:{tcp}", "--mavlink", f"udpin:127.0.0.1:{udp}",
             "--log-dir", "none", *options]
        )  # fmt: skip
        stop = threading.Event()
        counts: dict[str, int] = {}
        station = f"tcp:127.0.0.1:{tcp}"
        threads = [threading.Thread(target=_ground_station, args=(station, stop, False, counts))]
        flooder = Flooder(udp, flood) if flood else None
        try:
            figures = _run_beside(command, state, threads, stop, seconds)
        finally:
            sent = flooder.stop() if flooder is not None else 0
        results.append((figures, counts, sent))
    return results


def _median(runs: list[dict[str, float]]) -> dict[str, float]:
    """Each figure's median over ``runs``."""
    return {name: float(np.median([run[name] for run in runs])) for name in runs[0]}


def flood_report(
    seconds: float, method: str, rate: float, repeat: int, priority: int | None = None
) -> None:
    """Print the four flood figures of each of ``repeat`` rounds, then their medians and the
    verdict against the bare loop beside the flood; every loop under SCHED_FIFO at
    ``priority`` if given."""
    names = (
        "bare loop", "bare loop, flood beside", "firmware, MAVLink, no flood",
        f"firmware, {rate:g} frames/s",
    )  # fmt: skip
    rounds: list[list[dict[str, float]]] = []
    for round_number in range(1, repeat + 1):
        print(f"round {round_number} of {repeat}:")
        figures = [bare_loop(seconds, method, priority)]
        beside, sent_beside = bare_loop_beside_flood(seconds, method, rate, priority)
        figures.append(beside)
        notes = ["", f"; flood frames sent {sent_beside}/s"]
        for run, counts, sent in flood_runs(seconds, method, rate, priority):
            span_s = max(1e-3, (counts.get("last", 0) - counts.get("first", 0)) / 1e3)
            attitude = counts.get("ATTITUDE", 0) / span_s
            heartbeat = counts.get("HEARTBEAT", 0) / span_s
            figures.append({**run, "attitude": attitude, "heartbeat": heartbeat})
            served = ""
            if "messages" in run:  # a firmware that prints its MAVLink input summary
                served = (
                    f"; the vehicle read {run['messages'] / seconds:.0f} messages/s, ignored "
                    f"{run['ignored'] / seconds:.0f}/s, {run['bad'] / seconds:.0f}/s bad; the "
                    f"kernel dropped {run['kernel_drops']:.0f} datagrams in all (start-up "
                    f"included); input budget spent on {run['budget_spent']:.0f} ticks; "
                    f"{run['texts_held']:.0f} refusal texts held; "
                    f"{run['streams_deferred']:.0f} stream messages deferred a tick"
                )
            notes.append(
                f"; TCP station: ATTITUDE {attitude:.1f}/s, HEARTBEAT {heartbeat:.2f}/s; "
                f"flood frames sent {sent}/s{served}"
            )
        for name, run, note in zip(names, figures, notes, strict=True):
            print("  " + _line(name, run, method, seconds) + note)
        rounds.append(figures)
    medians = [_median([figures[index] for figures in rounds]) for index in range(len(names))]
    print(f"medians of {repeat}:")
    for index, (name, run) in enumerate(zip(names, medians, strict=True)):
        rates = ""
        if index >= 2:
            rates = f"; ATTITUDE {run['attitude']:.1f}/s, HEARTBEAT {run['heartbeat']:.2f}/s"
        print("  " + _line(name, run, method, seconds) + rates)
    floor, flooded = medians[1]["overruns"], medians[3]["overruns"]
    verdict = "met" if flooded <= floor else "NOT met"
    print(
        f"overruns with the flood {flooded:.0f} against the bare loop's beside the flood "
        f"{floor:.0f} (bare loop alone {medians[0]['overruns']:.0f}): goal ≤ ({verdict})"
    )


def _line(name: str, figures: dict[str, float], method: str, seconds: float) -> str:
    return (
        f"{name:26s} ({method}, {RATE_HZ} Hz, {seconds:g} s): p50 {figures['p50']:.0f} µs, "
        f"p99 {figures['p99']:.0f} µs, max {figures['max']:.0f} µs, overruns "
        f"{figures['overruns']:.0f}, CPU {figures['cpu']:.0f} % of a core"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--wait", choices=WAIT_METHODS, default="hybrid")
    parser.add_argument("--load", action="store_true", help="also measure under MAVLink load")
    parser.add_argument(
        "--param-sets", type=float, default=None, metavar="N",
        help="only measure an interactive vehicle taking N PARAM_SETs a second",
    )  # fmt: skip
    parser.add_argument(
        "--flood", type=float, default=None, metavar="N",
        help="only measure the firmware while a ground station floods UDP with N frames/s",
    )  # fmt: skip
    parser.add_argument(
        "--repeat", type=int, default=1, metavar="R",
        help="with --flood: measure R rounds and print each figure's median too",
    )  # fmt: skip
    parser.add_argument(
        "--realtime-priority", type=int, default=None, metavar="P",
        help="with --flood: every loop (bare and firmware) under SCHED_FIFO at priority P",
    )  # fmt: skip
    arguments = parser.parse_args()
    if arguments.flood is None and (arguments.repeat != 1 or arguments.realtime_priority):
        parser.error("--repeat and --realtime-priority go with --flood")
    if arguments.repeat < 1:
        parser.error(f"--repeat {arguments.repeat}: must be 1 or more")
    if arguments.flood is not None:
        flood_report(
            arguments.seconds, arguments.wait, arguments.flood, arguments.repeat,
            arguments.realtime_priority,
        )  # fmt: skip
        return 0
    if arguments.param_sets is not None:
        figures, trips = param_set_run(arguments.seconds, arguments.wait, arguments.param_sets)
        name = f"firmware, {arguments.param_sets:g} PARAM_SET/s"
        print(_line(name, figures, arguments.wait, arguments.seconds))
        times = np.asarray(trips)
        print(
            f"PARAM_SET round trip ({len(times)} sets): p50 {np.percentile(times, 50):.2f} ms, "
            f"p99 {np.percentile(times, 99):.2f} ms, max {times.max():.2f} ms"
        )
        return 0
    floor = bare_loop(arguments.seconds, arguments.wait)
    loop = run_firmware(
        [
            "--trajectory",
            "hover",
            "--duration",
            str(arguments.seconds),
            "--wait",
            arguments.wait,
            "--mavlink",
            "none",
        ]
    )
    print(_line("bare loop", floor, arguments.wait, arguments.seconds))
    print(_line("firmware, MAVLink off", loop, arguments.wait, arguments.seconds))
    ratio = loop["p99"] / max(floor["p99"], 1.0)
    verdict = "met" if ratio <= 1.5 and loop["overruns"] == 0 else "NOT met"
    print(f"p99 ratio firmware / bare loop: {ratio:.2f} (goal ≤ 1.5 and no overruns: {verdict})")
    if arguments.load:
        idle, loaded = loaded_runs(arguments.seconds, arguments.wait)
        print(_line("firmware, MAVLink idle", idle, arguments.wait, arguments.seconds))
        print(_line("firmware, 2 GCS + params/s", loaded, arguments.wait, arguments.seconds))
        ratio = loaded["p99"] / max(idle["p99"], 1.0)
        verdict = "met" if ratio <= 1.5 and loaded["overruns"] == 0 else "NOT met"
        print(f"p99 ratio loaded / idle: {ratio:.2f} (goal ≤ 1.5 and no overruns: {verdict})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
