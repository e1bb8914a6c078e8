"""``plant-sim``: the simulated quadrotors as their own process, one batched world of
``--vehicles N`` (ids "1".."N"; one vehicle, id ``--vehicle``, by default) served over zenoh.

In lockstep the world steps when every vehicle's command for the tick is in (a barrier), so an
N-vehicle run in which all join at tick 0 is deterministic as a whole; a vehicle whose
firmware goes silent for ``--controller-timeout`` is a lost controller (named in the log, its
motors stopped) and the others go on. ``firmware_sim.plant.server`` and ``.barrier`` say how.

Must not import: ``firmware_sim.autopilot``.
"""

import argparse
import contextlib
import ctypes
import logging
import math
import os
import signal
import sys
import threading
import time
from types import FrameType

from firmware_sim import startup
from firmware_sim.core.errors import ConfigError, FcsimError
from firmware_sim.core.formation import offset_line, parse_offset_line
from firmware_sim.core.model import PELICAN
from firmware_sim.plant.server import (
    DEFAULT_CONTROLLER_TIMEOUT_S,
    DEFAULT_JOIN_TIMEOUT_S,
    WorldServer,
)
from firmware_sim.plant.simulator import PlantWorld, Position
from firmware_sim.wire import transport
from firmware_sim.wire.keys import validate_vehicle_id

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
"""Where ``firmware-sim`` listens by default."""

PR_SET_PDEATHSIG = 1
ORPHAN_EXIT_BOUND_S = 10.0
"""A plant whose parent (firmware) is gone and that has not stopped in this long exits
without closing its session (see ``_watch_parent``)."""
MAX_VEHICLES = 256
"""The most vehicles one world hosts (``--vehicles``)."""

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
    parser.add_argument(
        "--vehicles",
        type=int,
        default=1,
        metavar="N",
        help=f"vehicles in the world, ids 1..N in the zenoh keys (1..{MAX_VEHICLES}, default 1)",
    )
    parser.add_argument(
        "--vehicle",
        default=None,
        metavar="ID",
        help="the id of a single vehicle in the zenoh keys (default 1; not with --vehicles > 1)",
    )
    parser.add_argument("--lockstep", action="store_true", help="advance only on motor commands")
    parser.add_argument("--sim-rate-hz", type=int, default=1200, help="RK4 rate (default 1200)")
    parser.add_argument(
        "--loop-rate-hz", type=int, default=400, help="firmware loop rate (default 400)"
    )
    parser.add_argument(
        "--initial-position",
        type=_triple,
        action="append",
        default=None,
        metavar="X,Y,Z",
        help="initial position, m, world frame z up (default 0,0,0): once, the base of every "
        "vehicle; N times, each vehicle's own",
    )
    parser.add_argument(
        "--offset-line",
        default=None,
        metavar="BEARING,METRES",
        help="vehicle i starts at the base position + i*METRES along BEARING (degrees "
        "clockwise from North)",
    )
    parser.add_argument(
        "--controller-timeout",
        type=float,
        default=DEFAULT_CONTROLLER_TIMEOUT_S,
        metavar="S",
        help="wall seconds of silence after which a vehicle's firmware is a lost controller: "
        f"its motors stop, the others go on (default {DEFAULT_CONTROLLER_TIMEOUT_S:g}; keep it "
        "below the firmwares' --plant-timeout)",
    )
    parser.add_argument(
        "--join-timeout",
        type=float,
        default=DEFAULT_JOIN_TIMEOUT_S,
        metavar="S",
        help="lockstep: wall seconds the first step waits for every vehicle's tick 0, from the "
        f"first one's; then the world steps without the missing ones (default "
        f"{DEFAULT_JOIN_TIMEOUT_S:g})",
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
    """End when the parent process is gone (it may have died before prctl took effect)."""
    # SIGKILL, not SIGTERM: the kernel ends the orphan itself. A SIGTERM asked for the
    # orderly stop, whose zenoh close once hung for minutes after a SIGKILLed firmware, and
    # with it the watcher below (a full suite on two workers: the plant still ran 300 s
    # later). A plant keeps nothing worth a clean exit.
    # Not on Linux there is no prctl: the watcher thread alone notices the parent's death.
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)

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


def world_layout(arguments: argparse.Namespace) -> tuple[list[str], list[Position]]:
    """The vehicle ids and initial positions the options ask for; ConfigError naming the bad
    value otherwise."""
    count = arguments.vehicles
    if not 1 <= count <= MAX_VEHICLES:
        raise ConfigError(f"--vehicles {count}: the world hosts 1 to {MAX_VEHICLES} vehicles")
    if arguments.vehicle is not None and count > 1:
        raise ConfigError(
            f"--vehicle {arguments.vehicle} names a single vehicle; with --vehicles {count} the "
            f"ids are 1..{count}"
        )
    if count == 1:
        try:
            vehicles = [validate_vehicle_id(arguments.vehicle or "1")]
        except ValueError as error:
            raise ConfigError(f"--vehicle: {error}") from None
    else:
        vehicles = [str(row + 1) for row in range(count)]
    given: list[Position] = arguments.initial_position or [(0.0, 0.0, 0.0)]
    if len(given) not in (1, count):
        raise ConfigError(
            f"--initial-position given {len(given)} times: give it once (the base of every "
            f"vehicle) or {count} times (one per vehicle)"
        )
    if len(given) == count and count > 1:
        if arguments.offset_line is not None:
            raise ConfigError(
                f"--offset-line {arguments.offset_line} with {count} --initial-position: each "
                "vehicle's position is given already"
            )
        return vehicles, given
    base = given[0]
    if arguments.offset_line is None:
        return vehicles, [base] * count
    try:
        bearing, spacing = parse_offset_line(arguments.offset_line)
    except ConfigError as error:
        raise ConfigError(f"--offset-line: {error}") from None
    offsets = offset_line(count, bearing, spacing)
    positions: list[Position] = [
        (base[0] + float(dx), base[1] + float(dy), base[2] + float(dz)) for dx, dy, dz in offsets
    ]
    return vehicles, positions


def _check_timeouts(arguments: argparse.Namespace) -> None:
    for option, value, least in [
        ("--controller-timeout", arguments.controller_timeout, "> 0"),
        ("--join-timeout", arguments.join_timeout, ">= 0"),
    ]:
        wrong = value <= 0.0 if least == "> 0" else value < 0.0
        if not math.isfinite(value) or wrong:
            raise ConfigError(f"{option} {value:g}: seconds must be finite and {least}")


def main(argv: list[str] | None = None) -> int:
    """Run the plant until SIGTERM, Ctrl-C or the parent's death; exit status 0, or 2 on a
    bad option."""
    parser = build_parser()
    arguments = parser.parse_args(argv)
    try:
        vehicles, positions = world_layout(arguments)
        _check_timeouts(arguments)
    except ConfigError as error:
        parser.error(str(error))
    logging.basicConfig(level=arguments.log_level, format="plant-sim: %(levelname)s %(message)s")
    stop = threading.Event()

    def handle(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, handle)
    signal.signal(signal.SIGINT, handle)
    if arguments.parent_pid is not None:
        _watch_parent(arguments.parent_pid, stop)
    try:
        world = PlantWorld(PELICAN, arguments.sim_rate_hz, positions, arguments.initial_yaw)
        session = transport.open_session(
            arguments.zenoh_listen,
            arguments.zenoh_connect,
            arguments.zenoh_config,
            default_connect=[DEFAULT_CONNECT],
            # The access-control check names one vehicle: a world of several is checked by
            # zenoh's own rules alone.
            vehicle=vehicles[0] if len(vehicles) == 1 else None,
            tuning=transport.DEFAULT_TUNING if len(vehicles) == 1 else transport.QUEUED_TUNING,
        )
    except FcsimError as error:
        print(f"plant-sim: {error}", file=sys.stderr)
        return 2
    try:
        server = WorldServer(
            session,
            vehicles,
            world,
            arguments.loop_rate_hz,
            arguments.lockstep,
            controller_timeout_s=arguments.controller_timeout,
            join_timeout_s=arguments.join_timeout,
        )
        log.info(
            "serving %d vehicle(s) %s, %s",
            len(vehicles),
            ",".join(vehicles),
            "lockstep" if arguments.lockstep else "realtime",
        )
        startup.ready()  # what the start built, frozen out of the collector, which is then on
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
