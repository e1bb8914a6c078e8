"""``plant-sim``: the simulated quadrotor as its own process, serving one vehicle over zenoh.

Must not import: ``firmware_sim.autopilot``.
"""

import argparse
import contextlib
import ctypes
import logging
import os
import signal
import sys
import threading
import time
from types import FrameType

from firmware_sim.core.errors import FcsimError
from firmware_sim.core.model import PELICAN
from firmware_sim.plant.server import PlantServer
from firmware_sim.plant.simulator import PlantSimulator
from firmware_sim.wire import transport

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
"""Where ``firmware-sim`` listens by default."""

PR_SET_PDEATHSIG = 1
ORPHAN_EXIT_BOUND_S = 10.0
"""A plant whose parent (firmware) is gone and that has not stopped in this long exits
without closing its session (see ``_watch_parent``)."""

log = logging.getLogger(__name__)


def _triple(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r} is not X,Y,Z")
    try:
        x, y, z = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not three numbers X,Y,Z") from None
    return x, y, z


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``plant-sim``."""
    parser = argparse.ArgumentParser(
        prog="plant-sim", description="Simulated quadrotor (the paper's model) served over zenoh."
    )
    parser.add_argument("--vehicle", default="1", help="vehicle id in the zenoh keys (default 1)")
    parser.add_argument("--lockstep", action="store_true", help="advance only on motor commands")
    parser.add_argument("--sim-rate-hz", type=int, default=1200, help="RK4 rate (default 1200)")
    parser.add_argument(
        "--loop-rate-hz", type=int, default=400, help="firmware loop rate (default 400)"
    )
    parser.add_argument(
        "--initial-position",
        type=_triple,
        default=(0.0, 0.0, 0.0),
        metavar="X,Y,Z",
        help="initial position, m, world frame z up (default 0,0,0)",
    )
    parser.add_argument("--initial-yaw", type=float, default=0.0, help="initial yaw, rad")
    parser.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument(
        "--zenoh-connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to (repeatable; default the --zenoh-config file's, "
        f"else {DEFAULT_CONNECT}, tls/ when the file allows only TLS)",
    )
    parser.add_argument(
        "--zenoh-config",
        default=None,
        help="zenoh JSON5 config file (TLS, access control: config/zenoh/, docs/security.md)",
    )
    parser.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--log-level", default="INFO")
    return parser


def _watch_parent(parent_pid: int, stop: threading.Event) -> None:
    """Stop when the parent process is gone (it may have died before prctl took effect)."""
    # Not on Linux there is no prctl: the watcher thread alone notices the parent's death.
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.2)
        stop.set()
        # The orderly stop closes the zenoh session; once (in one full-suite run of many)
        # that close hung for minutes after the firmware was SIGKILLed, its threads waiting
        # on a lock. A plant keeps nothing worth a clean exit, and an orphan must never
        # outlive its firmware, so past the bound the process ends anyway (a daemon thread:
        # an exit in time ends it first).
        time.sleep(ORPHAN_EXIT_BOUND_S)
        log.error("parent %d gone %.0f s ago and the plant still runs: exiting now",
                  parent_pid, ORPHAN_EXIT_BOUND_S)  # fmt: skip
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    """Run the plant until SIGTERM, Ctrl-C or the parent's death; exit status 0, or 2 on a
    bad option."""
    arguments = build_parser().parse_args(argv)
    logging.basicConfig(level=arguments.log_level, format="plant-sim: %(levelname)s %(message)s")
    stop = threading.Event()

    def handle(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, handle)
    signal.signal(signal.SIGINT, handle)
    if arguments.parent_pid is not None:
        _watch_parent(arguments.parent_pid, stop)
    try:
        simulator = PlantSimulator(
            PELICAN, arguments.sim_rate_hz, arguments.initial_position, arguments.initial_yaw
        )
        session = transport.open_session(
            arguments.zenoh_listen,
            arguments.zenoh_connect,
            arguments.zenoh_config,
            default_connect=[DEFAULT_CONNECT],
            vehicle=arguments.vehicle,
        )
    except FcsimError as error:
        print(f"plant-sim: {error}", file=sys.stderr)
        return 2
    try:
        server = PlantServer(
            session, arguments.vehicle, simulator, arguments.loop_rate_hz, arguments.lockstep
        )
        try:
            server.serve(stop.is_set)
        finally:
            server.close()
    except FcsimError as error:
        print(f"plant-sim: {error}", file=sys.stderr)
        return 2
    finally:
        transport.close_session(session)
    return 0


if __name__ == "__main__":
    sys.exit(main())
