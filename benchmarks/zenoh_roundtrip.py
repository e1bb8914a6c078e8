"""Floor of the plant <-> firmware link: a bare zenoh ping-pong between two processes.

A pinger process puts a MotorCommand-sized payload (64 bytes) and waits for a PlantState-sized
reply (264 bytes) from a ponger process, over TCP on 127.0.0.1 (free ports), with the session
settings of ``firmware_sim.wire.transport`` and the publisher QoS of ``firmware_sim.wire.qos``;
no codec runs, so this is the floor that the lockstep loop's round trip is compared to.

The in-process floor (``measure_inprocess_roundtrip_us``, ``--inprocess``) is the same
ping-pong inside one session of one process, the way ``firmware-sim --plant inproc`` runs: the
ponger is a direct callback (zenoh calls it inside the pinger's ``put``), and the pinger takes
the pong from its ring channel without waiting.

    python benchmarks/zenoh_roundtrip.py            # the floor with the project's settings
    python benchmarks/zenoh_roundtrip.py --sweep    # effect of express / lowlatency / qos / runtime
    python benchmarks/zenoh_roundtrip.py --waiters  # ways for a Python thread to wait for a sample
    python benchmarks/zenoh_roundtrip.py --codec    # encode / decode time of each record
    python benchmarks/zenoh_roundtrip.py --inprocess  # the floor inside one process
    python benchmarks/zenoh_roundtrip.py --unix     # loopback TCP beside a Unix-domain socket

Another benchmark measures the floor in its own run with
``from benchmarks.zenoh_roundtrip import measure_roundtrip_us`` (repository root on sys.path).
Both ends run in fresh child processes because zenoh reads its runtime settings
(``ZENOH_RUNTIME``) once per process.

Must not import: anything of the project but ``firmware_sim.wire``.
"""

import argparse
import multiprocessing as mp
import os
import queue
import statistics
import tempfile
import time
import timeit
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from firmware_sim.testing import free_port
from firmware_sim.wire.keys import Topic
from firmware_sim.wire.qos import publisher_options
from firmware_sim.wire.records import (
    FaultCommand,
    MotorCommand,
    PlantInfo,
    PlantState,
    Record,
    decode,
    encode,
)
from firmware_sim.wire.transport import (
    DEFAULT_TUNING,
    RUNTIME_ENV,
    Inbox,
    TransportTuning,
    build_config,
    undeclare,
    unix_socket_endpoint,
)

PING_KEY = "fcsim-bench/ping"
PONG_KEY = "fcsim-bench/pong"
QUIT = b"quit"
WAITERS = (
    "ring_recv",
    "inbox",
    "inbox_spin50",
    "inbox_spin200",
    "callback_queue",
    "callback_indirect_queue",
    "spin",
)
"""ring_recv: Handler.recv() (no timeout possible, the floor); inbox: Inbox.receive(timeout);
callback_queue: Callback(indirect=False) into queue.SimpleQueue.get(timeout);
callback_indirect_queue: the same with zenoh's own callback thread; spin: try_recv() loop;
inbox_spinN: Inbox with spin_s = N µs of try_recv() polling before it blocks."""


class _Waiter:
    """Receives payloads on one key in the way named by ``method`` (see WAITERS)."""

    def __init__(self, session: zenoh.Session, key: str, method: str) -> None:
        self.method = method
        self._inbox: Inbox | None = None
        self._queue: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._subscriber: Any = None
        if method.startswith("inbox"):
            spin_us = int(method.removeprefix("inbox_spin")) if "_spin" in method else 0
            self._inbox = Inbox(session, key, spin_s=spin_us * 1e-6)
        elif method in ("ring_recv", "spin"):
            self._subscriber = session.declare_subscriber(key, zenoh.handlers.RingChannel(16))
            self._handler = self._subscriber.handler
        elif method in ("callback_queue", "callback_indirect_queue"):
            put = self._queue.put

            def on_sample(sample: zenoh.Sample) -> None:
                put(sample.payload.to_bytes())

            callback = zenoh.handlers.Callback(
                on_sample, indirect=method == "callback_indirect_queue"
            )
            self._subscriber = session.declare_subscriber(key, callback)
        else:
            raise ValueError(f"unknown waiter {method!r}, expected one of {WAITERS}")

    def get(self, timeout_s: float) -> bytes:
        """The next payload; TimeoutError after ``timeout_s`` (except ring_recv, which blocks)."""
        if self._inbox is not None:
            return self._inbox.receive(timeout_s)
        if self.method == "ring_recv":
            payload: bytes = self._handler.recv().payload.to_bytes()
            return payload
        if self.method == "spin":
            try_recv = self._handler.try_recv
            deadline = time.perf_counter() + timeout_s
            while True:
                sample = try_recv()
                if sample is not None:
                    spun: bytes = sample.payload.to_bytes()
                    return spun
                if time.perf_counter() > deadline:
                    raise TimeoutError("spin: no sample")
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty as err:
            raise TimeoutError("callback: no sample") from err

    def close(self) -> None:
        if self._inbox is not None:
            self._inbox.close()
        elif self._subscriber is not None:
            self._subscriber.undeclare()


def _open(listen: list[str], connect: list[str], tuning: TransportTuning) -> zenoh.Session:
    # Set (or clear) ZENOH_RUNTIME before this fresh process opens its first session.
    if tuning.runtime is None:
        os.environ.pop(RUNTIME_ENV, None)
    else:
        os.environ[RUNTIME_ENV] = tuning.runtime
    return zenoh.open(build_config(listen, connect, None, tuning=tuning))


def _publisher(session: zenoh.Session, key: str, topic: Topic, express: bool) -> zenoh.Publisher:
    kwargs = publisher_options(topic, lockstep=True)
    kwargs["express"] = express
    return session.declare_publisher(key, **kwargs)


def _ponger(endpoint: str, tuning: TransportTuning, express: bool, waiter: str, ready: Any) -> None:
    session = _open([endpoint], [], tuning)
    try:
        publisher = _publisher(session, PONG_KEY, Topic.STATE, express)
        inbox = _Waiter(session, PING_KEY, waiter)
        pong = bytes(PlantState.SIZE)
        ready.set()
        while True:
            try:
                ping = inbox.get(10.0)
            except TimeoutError:
                break  # the pinger died
            if ping == QUIT:
                break
            publisher.put(pong)
        inbox.close()
    finally:
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub lacks -> None


def _pinger(
    endpoint: str,
    tuning: TransportTuning,
    express: bool,
    waiter: str,
    n: int,
    warmup: int,
    result: Connection,
) -> None:
    session = _open([], [endpoint], tuning)
    try:
        publisher = _publisher(session, PING_KEY, Topic.MOTORS, express)
        inbox = _Waiter(session, PONG_KEY, waiter if waiter != "ring_recv" else "inbox")
        ping = bytes(MotorCommand.SIZE)
        # Until the link and both subscribers are up, pings are lost: repeat until one answers.
        give_up = time.monotonic() + 20.0
        while True:
            publisher.put(ping)
            try:
                inbox.get(0.05)
                break
            except TimeoutError:
                if time.monotonic() > give_up:
                    raise
        time.sleep(0.05)
        while True:  # drain the answers to the repeated pings
            try:
                inbox.get(0.05)
            except TimeoutError:
                break
        inbox.close()
        inbox = _Waiter(session, PONG_KEY, waiter)
        time.sleep(0.05)
        samples: list[int] = []
        clock = time.perf_counter_ns
        put, get = publisher.put, inbox.get
        for _ in range(warmup + n):
            start = clock()
            put(ping)
            get(1.0)
            samples.append(clock() - start)
        publisher.put(QUIT)
        inbox.close()
        result.send(samples[warmup:])
    finally:
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub lacks -> None


def measure_roundtrip_us(
    n: int = 5000,
    warmup: int = 500,
    *,
    tuning: TransportTuning = DEFAULT_TUNING,
    express: bool = True,
    waiter: str = "ring_recv",
    unix: bool = False,
) -> dict[str, float]:
    """Round-trip times in µs of ``n`` ping-pongs after ``warmup``: median, p90, p99, min, mean.

    Runs the pinger and the ponger in two fresh spawned processes on a free loopback port, or
    with ``unix`` on a Unix-domain socket (as a firmware and its plant child talk).
    """
    with tempfile.TemporaryDirectory(prefix="fcsim-roundtrip-") as folder:
        endpoint = (
            unix_socket_endpoint(Path(folder) / "pong.sock")
            if unix
            else f"tcp/127.0.0.1:{free_port()}"
        )
        return _measure_at(endpoint, n, warmup, tuning, express, waiter)


def _measure_at(
    endpoint: str, n: int, warmup: int, tuning: TransportTuning, express: bool, waiter: str
) -> dict[str, float]:
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    ponger = ctx.Process(target=_ponger, args=(endpoint, tuning, express, waiter, ready))
    ponger.start()
    receiver, sender = ctx.Pipe(duplex=False)
    pinger = None
    try:
        if not ready.wait(30.0):
            raise RuntimeError("the ponger process did not start within 30 s")
        pinger = ctx.Process(
            target=_pinger, args=(endpoint, tuning, express, waiter, n, warmup, sender)
        )
        pinger.start()
        if not receiver.poll(60.0 + n * 0.01):
            raise RuntimeError("the pinger process sent no result")
        samples_ns: list[int] = receiver.recv()
    finally:
        for process in (pinger, ponger):
            if process is not None:
                process.join(10.0)
                if process.is_alive():
                    process.kill()
    return _summary(samples_ns)


def _inprocess_pinger(n: int, warmup: int, result: Connection) -> None:
    session = _open([f"tcp/127.0.0.1:{free_port()}"], [], DEFAULT_TUNING)
    try:
        pong_publisher = _publisher(session, PONG_KEY, Topic.STATE, True)
        pong = bytes(PlantState.SIZE)

        def answer(sample: zenoh.Sample) -> None:
            sample.payload.to_bytes()  # the plant reads its command
            pong_publisher.put(pong)

        ponger = session.declare_subscriber(
            PING_KEY, zenoh.handlers.Callback(answer, indirect=False)
        )
        pongs = session.declare_subscriber(PONG_KEY, zenoh.handlers.RingChannel(16))
        publisher = _publisher(session, PING_KEY, Topic.MOTORS, True)
        ping = bytes(MotorCommand.SIZE)
        put, try_recv, clock = publisher.put, pongs.handler.try_recv, time.perf_counter_ns
        samples: list[int] = []
        for _ in range(warmup + n):
            start = clock()
            put(ping)
            sample = try_recv()
            if sample is None:
                raise RuntimeError("no pong queued when the ping's put returned")
            sample.payload.to_bytes()
            samples.append(clock() - start)
        undeclare(ponger)
        undeclare(pongs)
        result.send(samples[warmup:])
    finally:
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub lacks -> None


def _summary(samples_ns: list[int]) -> dict[str, float]:
    samples = sorted(ns / 1000.0 for ns in samples_ns)
    return {
        "median": statistics.median(samples),
        "p90": samples[int(0.90 * (len(samples) - 1))],
        "p99": samples[int(0.99 * (len(samples) - 1))],
        "min": samples[0],
        "mean": statistics.fmean(samples),
    }


def measure_inprocess_roundtrip_us(n: int = 20000, warmup: int = 2000) -> dict[str, float]:
    """Round-trip times in µs of ``n`` ping-pongs inside one session of one fresh process."""
    ctx = mp.get_context("spawn")
    receiver, sender = ctx.Pipe(duplex=False)
    pinger = ctx.Process(target=_inprocess_pinger, args=(n, warmup, sender))
    pinger.start()
    try:
        if not receiver.poll(60.0 + n * 0.001):
            raise RuntimeError("the in-process pinger sent no result")
        samples_ns: list[int] = receiver.recv()
    finally:
        pinger.join(10.0)
        if pinger.is_alive():
            pinger.kill()
    return _summary(samples_ns)


_RX1 = "(rx: (worker_threads: 1))"
_ALL1 = "(rx: (worker_threads: 1), tx: (worker_threads: 1), app: (worker_threads: 1))"
_ZENOH_DEFAULT = TransportTuning(lowlatency=False, qos=True, runtime=None)
SWEEP: dict[str, tuple[TransportTuning, bool]] = {
    "zenoh defaults, express": (_ZENOH_DEFAULT, True),
    "zenoh defaults, no express": (_ZENOH_DEFAULT, False),
    "qos off": (replace(_ZENOH_DEFAULT, qos=False), True),
    "lowlatency (qos off)": (replace(_ZENOH_DEFAULT, lowlatency=True, qos=False), True),
    "rx 1 thread": (replace(_ZENOH_DEFAULT, runtime=_RX1), True),
    "rx 1 thread, qos off": (replace(_ZENOH_DEFAULT, qos=False, runtime=_RX1), True),
    "rx 1 thread, lowlatency": (TransportTuning(True, False, _RX1), True),
    "rx 1 thread, lowlatency, no express": (TransportTuning(True, False, _RX1), False),
    "rx/tx/app 1 thread, lowlatency": (TransportTuning(True, False, _ALL1), True),
}
"""Settings compared by --sweep: (tuning, express)."""


def _report(label: str, runs: list[dict[str, float]], out: Callable[[str], None] = print) -> None:
    medians = [run["median"] for run in runs]
    out(
        f"{label:40s} median {statistics.median(medians):7.1f} µs "
        f"(runs {' '.join(f'{m:.0f}' for m in medians)})  "
        f"p90 {statistics.median(run['p90'] for run in runs):7.1f}  "
        f"p99 {statistics.median(run['p99'] for run in runs):7.1f}"
    )


def sample_records() -> list[Record]:
    """One record of each kind, with the arrays a producer would hand over."""
    v3, v4 = np.array([1.0, 2.0, 3.0]), np.array([400.0, 401.0, 402.0, 403.0])
    return [
        MotorCommand(v4, armed=True),
        PlantState(v3, v3, v3, v3, v4, v4, np.zeros(4), np.zeros(4), 0.0, False),
        FaultCommand(
            1, np.zeros(4), np.zeros(4, np.int64), np.zeros(4), np.zeros(4, np.int64), 0, 0
        ),
        PlantInfo(1000, 400, True, "0.1.0", v3, v3),
    ]


def measure_codec_us(number: int = 100_000, repeat: int = 7) -> dict[str, dict[str, float]]:
    """Best-of-``repeat`` µs per call of construct, encode and decode for each record kind."""
    key = "fcsim/v1/bench/plant/state"
    results: dict[str, dict[str, float]] = {}

    def best(call: Callable[[], object]) -> float:
        return min(timeit.repeat(call, number=number, repeat=repeat)) / number * 1e6

    for record in sample_records():
        cls = type(record)
        payload = encode(record, 1, 2)
        fields = tuple(vars(record).values())
        results[cls.__name__] = {
            "construct": best(partial(cls, *fields)),
            "encode": best(partial(encode, record, 123456, 7_890_000)),
            "decode": best(partial(decode, key, payload, cls)),
        }
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-n", type=int, default=5000, help="measured round trips per run")
    parser.add_argument("--warmup", type=int, default=500, help="round trips not measured")
    parser.add_argument("--repeat", type=int, default=1, help="runs per setting, interleaved")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--sweep", action="store_true", help="compare transport settings")
    group.add_argument("--waiters", action="store_true", help="compare ways to wait")
    group.add_argument("--codec", action="store_true", help="time encode / decode")
    group.add_argument("--inprocess", action="store_true", help="the one-session floor")
    group.add_argument(
        "--unix", action="store_true", help="loopback TCP beside a Unix-domain socket"
    )
    args = parser.parse_args()

    if args.inprocess:
        runs = [measure_inprocess_roundtrip_us(args.n, args.warmup) for _ in range(args.repeat)]
        _report("in process, one session, direct callback", runs)
        return

    if args.codec:
        for name, timings in measure_codec_us().items():
            print(f"{name:13s} " + "  ".join(f"{op} {us:5.2f} µs" for op, us in timings.items()))
        return

    cases: dict[str, tuple[TransportTuning, bool, str, bool]]
    if args.sweep:
        cases = {
            label: (tuning, express, "ring_recv", False)
            for label, (tuning, express) in SWEEP.items()
        }
    elif args.waiters:
        cases = {waiter: (DEFAULT_TUNING, True, waiter, False) for waiter in WAITERS}
    elif args.unix:
        cases = {
            "project settings, loopback TCP": (DEFAULT_TUNING, True, "ring_recv", False),
            "project settings, Unix-domain socket": (DEFAULT_TUNING, True, "ring_recv", True),
        }
    else:
        cases = {"project settings (DEFAULT_TUNING)": (DEFAULT_TUNING, True, "ring_recv", False)}
    print(
        f"zenoh ping-pong on loopback, {MotorCommand.SIZE} B ping / {PlantState.SIZE} B pong, "
        f"n={args.n} after {args.warmup} warm-up, {os.cpu_count()} CPUs"
    )
    results: dict[str, list[dict[str, float]]] = {label: [] for label in cases}
    for _ in range(args.repeat):  # interleaved, so slow drifts of the host hit every case
        for label, (tuning, express, waiter, unix) in cases.items():
            results[label].append(
                measure_roundtrip_us(
                    args.n, args.warmup, tuning=tuning, express=express, waiter=waiter, unix=unix
                )
            )
    for label, runs in results.items():
        _report(label, runs)


if __name__ == "__main__":
    main()
