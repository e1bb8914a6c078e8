"""Entry point of the ``gcs`` command: a ground station on the command line, over MAVLink.

    gcs [--connect URL] [--timeout S] params list [--filter GLOB]
    gcs params get NAME | params set NAME VALUE | params load FILE [--dry-run]
    gcs params save FILE | params diff FILE
    gcs arm [--force] | disarm [--force] | mode NAME | takeoff ALT | land | rtl
    gcs goto LAT LON ALT | goto-local N E D | watch [--count N]
    gcs mission upload FILE | download FILE | clear | show | start
    gcs mission helix FILE [--centre X Y] [--radius R] [--rate W] [--climb V] [--duration T]
        [--start-height H] [--home LAT LON ALT] [--max-chord-error M]
    gcs fault inject --motor N --type speed|thrust|supply --loss F [--at S]
    gcs fault clear | fault show
    gcs envelope [--controller C] [--gains SET] [--fault-model M] [--scenario S] ...
    gcs tune [--controller regular|cascaded] [--seed N] [--from-vehicle] [--apply] ...
        (ESA gain tuning; see gcs_tools.tune_cli)
    gcs logs list | logs pull [ID ...|--latest|--all] [--out DIR] | logs erase
    gcs plot LOG [--out DIR] [--figure NAME]      (gcs_tools.logs_cli)

Mission files are QGC WPL 110 (``.txt``, ``.waypoints``, any other extension) or
QGroundControl ``.plan`` JSON, chosen by extension. ``mission helix`` writes the paper's helix
(eqs 31-33) as a mission file and needs no vehicle.

Each run connects (``--connect``, default ``tcp:127.0.0.1:5760``), does one thing through
:class:`gcs_tools.client.Vehicle` and exits. Results go to stdout, errors to stderr. Exit
status: 0 success; 1 the vehicle refused or the command failed (the message says what was
refused and why); 2 a usage error; 3 a timeout (the message says what was waited for).

While it runs, the client sends the ground-station HEARTBEAT; once it exits, the vehicle may
count the ground station as lost (FS_GCS_ENABLE, FS_GCS_TIMEOUT) if it is flying and no other
ground station is connected, as ArduCopter does.

Every session with a vehicle is recorded as a MAVProxy-format ``.tlog`` (``--tlog``; default a
fresh timestamped file under ``logs/`` of the current directory, ``--tlog none`` for none).

Only ``main`` prints or chooses an exit status. Must not import: ``firmware_sim`` beyond
``core``, ``parameters`` and ``wire``.
"""

import argparse
import math
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from firmware_sim.core.errors import FcsimError
from gcs_tools import envelope_cli, logs_cli, tune_cli
from gcs_tools.client import (
    DEFAULT_TIMEOUT_S,
    FAULT_KINDS,
    FAULT_PARAMETERS,
    GLOBAL_FRAMES,
    MODES,
    MOTOR_COUNT,
    Change,
    Vehicle,
    check_url,
    fault_parameter_names,
    filter_params,
    float32,
    mission_command_name,
    mission_frame_name,
    shortest_float32,
)
from gcs_tools.errors import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_TIMEOUT,
    EXIT_USAGE,
    GcsTimeoutError,
    GcsUsageError,
)
from gcs_tools.missions import Helix, Mission, helix_mission, read_mission, write_mission
from gcs_tools.tlog import DEFAULT_TLOG_DIR

DEFAULT_URL = "tcp:127.0.0.1:5760"


def _url(text: str) -> str:
    try:
        return check_url(text)
    except GcsUsageError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _non_negative(text: str) -> float:
    value = _finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be 0 or more")
    return value


def _loss(text: str) -> float:
    value = _finite(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"loss {text} is not in [0, 1]")
    return value


def _motor(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"motor {text!r} is not a whole number") from None
    if not 0 <= value <= MOTOR_COUNT:
        raise argparse.ArgumentTypeError(f"motor {text} is not 0 (all) or 1-{MOTOR_COUNT}")
    return value


def _mode(text: str) -> str:
    if text.upper() not in MODES:
        raise argparse.ArgumentTypeError(f"{text!r} unknown; modes are {', '.join(MODES)}")
    return text.upper()


def build_parser() -> argparse.ArgumentParser:
    """Return the ``gcs`` argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="gcs",
        description=(
            "Ground-station tools for the fcsim flight-controller emulator (or any "
            "ArduCopter-like vehicle), over MAVLink. Exit status: 0 success, 1 refused or "
            "failed, 2 usage error, 3 timeout."
        ),
    )
    parser.add_argument(
        "--connect",
        type=_url,
        default=DEFAULT_URL,
        metavar="URL",
        help=f"tcp:H:P, udpout:H:P, udpin:H:P or udp:H:P (default {DEFAULT_URL})",
    )
    parser.add_argument(
        "--timeout",
        type=_positive,
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help=f"seconds to wait for the vehicle and for each answer (default {DEFAULT_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--tlog",
        default=DEFAULT_TLOG_DIR,
        metavar="PATH|DIR|none",
        help="record the session's MAVLink as a .tlog: a .tlog file (appended), a directory "
        f"for a timestamped file, or none (default {DEFAULT_TLOG_DIR}/)",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    params = commands.add_parser("params", help="list, get, set, load, save, diff parameters")
    actions = params.add_subparsers(dest="action", metavar="ACTION")
    listing = actions.add_parser("list", help="every parameter, NAME VALUE per line")
    listing.add_argument("--filter", metavar="GLOB", help="only names matching GLOB (SMC_*)")
    get = actions.add_parser("get", help="one parameter's value")
    get.add_argument("name", metavar="NAME")
    put = actions.add_parser("set", help="set a parameter; prints the value the vehicle echoed")
    put.add_argument("name", metavar="NAME")
    put.add_argument("value", type=float, metavar="VALUE")
    load = actions.add_parser("load", help="set the values of a .parm file that differ")
    load.add_argument("file", metavar="FILE")
    load.add_argument("--dry-run", action="store_true", help="print the diff, set nothing")
    save = actions.add_parser("save", help="write every parameter to a .parm file")
    save.add_argument("file", metavar="FILE")
    diff = actions.add_parser("diff", help="the values of a .parm file that differ (read-only)")
    diff.add_argument("file", metavar="FILE")

    arm = commands.add_parser("arm", help="arm the motors")
    arm.add_argument("--force", action="store_true", help="skip the pre-arm checks (2989)")
    disarm = commands.add_parser("disarm", help="disarm the motors")
    disarm.add_argument("--force", action="store_true", help="even in flight (21196)")
    mode = commands.add_parser("mode", help="switch flight mode: " + ", ".join(MODES))
    mode.add_argument("name", type=_mode, metavar="NAME")
    takeoff = commands.add_parser("takeoff", help="GUIDED, armed: climb to ALT m above home")
    takeoff.add_argument("altitude", type=float, metavar="ALT")
    goto = commands.add_parser("goto", help="GUIDED, flying: fly to LAT LON at ALT m above home")
    goto.add_argument("lat", type=float, metavar="LAT")
    goto.add_argument("lon", type=float, metavar="LON")
    goto.add_argument("alt", type=float, metavar="ALT")
    local = commands.add_parser("goto-local", help="GUIDED, flying: fly to N E D m from home")
    local.add_argument("north", type=float, metavar="N")
    local.add_argument("east", type=float, metavar="E")
    local.add_argument("down", type=float, metavar="D")
    commands.add_parser("land", help="land where the vehicle is")
    commands.add_parser("rtl", help="return to launch and land")
    watch = commands.add_parser("watch", help="print a line of telemetry per second")
    watch.add_argument("--count", type=_count, default=None, metavar="N", help="stop after N")
    watch.add_argument(
        "--interval", type=_positive, default=1.0, metavar="S", help="seconds between lines"
    )
    mission = commands.add_parser("mission", help="upload, download, clear, show, start, helix")
    steps = mission.add_subparsers(dest="action", metavar="ACTION")
    upload = steps.add_parser("upload", help="replace the vehicle's mission with FILE")
    upload.add_argument("file", type=Path, metavar="FILE", help=".txt/.waypoints (QGC WPL), .plan")
    download = steps.add_parser("download", help="write the vehicle's mission to FILE")
    download.add_argument("file", type=Path, metavar="FILE", help=".txt/.waypoints, .plan")
    steps.add_parser("clear", help="delete the vehicle's mission")
    steps.add_parser("show", help="one line per item: seq, command, frame, params, lat, lon, alt")
    steps.add_parser("start", help="fly the mission (MAV_CMD_MISSION_START, mode AUTO)")
    helix = steps.add_parser("helix", help="write the paper's helix as a mission file (offline)")
    defaults = Helix()
    helix.add_argument("file", type=Path, metavar="FILE", help=".txt/.waypoints, .plan")
    helix.add_argument(
        "--centre",
        type=_finite,
        nargs=2,
        metavar=("X", "Y"),
        default=[defaults.centre_x, defaults.centre_y],
        help="centre in the world frame (x North, y West), m "
        f"(default {defaults.centre_x:g} {defaults.centre_y:g})",
    )
    helix.add_argument(
        "--radius",
        type=_positive,
        default=defaults.radius,
        metavar="R",
        help=f"m (default {defaults.radius:g})",
    )
    helix.add_argument(
        "--rate",
        type=_positive,
        default=defaults.rate,
        metavar="W",
        help=f"angular rate, rad/s (default {defaults.rate:g})",
    )
    helix.add_argument(
        "--climb",
        type=_finite,
        default=defaults.climb,
        metavar="V",
        help=f"climb rate, m/s (default {defaults.climb:g})",
    )
    helix.add_argument(
        "--duration",
        type=_positive,
        default=defaults.duration,
        metavar="T",
        help=f"s (default {defaults.duration:g})",
    )
    helix.add_argument(
        "--start-height",
        type=_non_negative,
        default=defaults.start_height,
        metavar="H",
        help=f"m above home (default {defaults.start_height:g})",
    )
    helix.add_argument(
        "--home",
        type=_finite,
        nargs=3,
        metavar=("LAT", "LON", "ALT"),
        default=None,
        help="home and start of the helix (default: the vehicle's default HOME_LAT, HOME_LON, "
        "HOME_ALT)",
    )
    helix.add_argument(
        "--max-chord-error",
        type=_positive,
        default=0.005,
        metavar="M",
        help="largest departure of a chord from the helix, m (default 0.005)",
    )
    helix.add_argument("--land", action="store_true", help="end with NAV_LAND where it ends")

    fault = commands.add_parser("fault", help="inject, clear, show motor faults")
    deeds = fault.add_subparsers(dest="action", metavar="ACTION")
    inject = deeds.add_parser("inject", help="inject a motor fault (FLT_* parameters)")
    inject.add_argument(
        "--motor",
        type=_motor,
        required=True,
        metavar="N",
        help=f"1-{MOTOR_COUNT}, 0 all (a supply drop is always all)",
    )
    inject.add_argument(
        "--type",
        dest="kind",
        choices=FAULT_KINDS,
        required=True,
        help="speed loss, thrust-effectiveness loss, or supply drop",
    )
    inject.add_argument(
        "--loss", type=_loss, required=True, metavar="F", help="magnitude in [0, 1]"
    )
    inject.add_argument(
        "--at",
        type=_non_negative,
        default=None,
        metavar="SECONDS",
        help="start this long after arming (FLT_START_M<N>, FLT_START for supply; default: now)",
    )
    deeds.add_parser("clear", help="heal every motor")
    deeds.add_parser("show", help="the FLT_* parameters and the faults the plant applies")
    envelope_cli.add_parser(commands)
    tune_cli.add_parser(commands)
    logs_cli.add_parser(commands)
    parser.set_defaults(params_parser=params, mission_parser=mission, fault_parser=fault)
    return parser


def _value(value: float) -> str:
    if math.isfinite(value) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(shortest_float32(value))


def _print_changes(changes: list[Change], out: TextIO, verb: str) -> None:
    for change in changes:
        print(f"{change.name:<16} {_value(change.old)} -> {_value(change.new)}", file=out)
    print(f"{len(changes)} parameter(s) {verb}", file=out)


def _watch(vehicle: Vehicle, count: int | None, interval: float, out: TextIO) -> None:
    vehicle.wait_for(
        lambda t: not math.isnan(t.relative_alt_m), vehicle.timeout_s, "GLOBAL_POSITION_INT"
    )
    pace = threading.Event()  # never set: wait() paces the output on the wall clock
    printed = 0
    texts = vehicle.statustexts()
    seen = texts[-1].number if texts else 0
    while count is None or printed < count:
        if printed:
            pace.wait(interval)
        for text in vehicle.statustexts(after=seen):
            print(f"STATUSTEXT {text.severity_name}: {text.text}", file=out)
            seen = text.number
        print(vehicle.telemetry().summary(), file=out, flush=True)
        printed += 1


def mission_lines(mission: Mission) -> list[str]:
    """One line per item, home first: seq, command name, frame name, param1-4, lat (x), lon
    (y), alt (z)."""
    lines = []
    for seq, item in enumerate(mission.all_items()):
        position = (
            f"{item.x:.7f} {item.y:.7f}"
            if item.frame in GLOBAL_FRAMES
            else f"{item.x:g} {item.y:g}"
        )
        lines.append(
            f"{seq:>4} {mission_command_name(item.command):<20} "
            f"{mission_frame_name(item.frame):<20} "
            + " ".join(_value(p) for p in item.params)
            + f" {position} {item.z:.3f}"
        )
    return lines


def _helix(args: argparse.Namespace, out: TextIO) -> None:
    """Write the helix mission of ``args``; no vehicle involved."""
    if args.home is None:
        # The vehicle's defaults, from the one declaration (imported here: it pulls numba).
        from firmware_sim.parameters import PARAMETERS

        # As the vehicle holds them: HOME_* are float32 parameters (0.4 m apart), and a
        # helix around the unrounded default would start that far from the vehicle's home.
        defaults = {spec.name: float32(float(spec.default)) for spec in PARAMETERS}
        home = (defaults["HOME_LAT"], defaults["HOME_LON"], defaults["HOME_ALT"])
    else:
        home = (args.home[0], args.home[1], args.home[2])
        if abs(home[0]) > 90 or abs(home[1]) > 180:
            raise GcsUsageError(f"home {home[0]:g} {home[1]:g} is not a latitude and longitude")
    helix = Helix(
        centre_x=args.centre[0], centre_y=args.centre[1], radius=args.radius, rate=args.rate,
        climb=args.climb, duration=args.duration, start_height=args.start_height,
    )  # fmt: skip
    mission = helix_mission(helix, *home, max_chord_error_m=args.max_chord_error, land=args.land)
    write_mission(args.file, mission)
    print(f"wrote {len(mission.all_items())} items (home, then the helix) to {args.file}", file=out)


def _mission(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    action = args.action
    if action == "upload":
        mission = read_mission(args.file)
        vehicle.upload_mission(mission)
        print(f"uploaded {len(mission.all_items())} items from {args.file}", file=out)
    elif action == "download":
        mission = vehicle.download_mission()
        write_mission(args.file, mission)
        print(f"downloaded {vehicle.mission_count} items to {args.file}", file=out)
    elif action == "clear":
        vehicle.clear_mission()
        print("mission cleared", file=out)
    elif action == "show":
        mission = vehicle.download_mission()
        if vehicle.mission_count:
            for line in mission_lines(mission):
                print(line, file=out)
    else:
        vehicle.start_mission()
        print(f"mission started (AUTO, item {vehicle.mission_progress().current})", file=out)


def _fault(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    action = args.action
    if action == "inject":
        applied = vehicle.inject_fault(args.motor, args.kind, args.loss, args.at)
        print(", ".join(f"{name} = {_value(v)}" for name, v in applied.items()), file=out)
    elif action == "clear":
        vehicle.clear_faults()
        print("faults cleared: every FLT_* magnitude 0, SIM_ENGINE_MUL 1", file=out)
    else:
        state = vehicle.faults()
        for name in FAULT_PARAMETERS:
            print(f"{name:<16} {_value(state[name])}", file=out)
        active = vehicle.active_faults()
        print("active: " + (active.summary() if active else "no FAULTS array received"), file=out)


def _run(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    """Do what ``args`` ask of ``vehicle``; print the result on ``out``."""
    command = args.command
    if command == "params":
        action = args.action
        if action == "list":
            for name, value in filter_params(vehicle.params(), args.filter).items():
                print(f"{name:<16} {_value(value)}", file=out)
        elif action == "get":
            print(_value(vehicle.param(args.name)), file=out)
        elif action == "set":
            echoed = vehicle.set_param(args.name, args.value)
            print(f"{args.name.upper()} = {_value(echoed)}", file=out)
        elif action == "load":
            changes = vehicle.load_params(args.file, dry_run=args.dry_run)
            _print_changes(changes, out, "would change (dry run)" if args.dry_run else "changed")
        elif action == "diff":
            _print_changes(vehicle.diff_params(args.file), out, "differ")
        elif action == "save":
            values = vehicle.save_params(args.file)
            print(f"saved {len(values)} parameters to {args.file}", file=out)
        return
    if command == "watch":
        _watch(vehicle, args.count, args.interval, out)
        return
    if command == "mission":
        _mission(args, vehicle, out)
        return
    if command == "fault":
        _fault(args, vehicle, out)
        return
    if command in logs_cli.COMMANDS:
        logs_cli.run(args, vehicle, out, sys.stderr)
        return
    if command == "arm":
        vehicle.arm(force=args.force)
        result = "armed"
    elif command == "disarm":
        vehicle.disarm(force=args.force)
        result = "disarmed"
    elif command == "mode":
        vehicle.set_mode(args.name)
        result = f"mode {args.name}"
    elif command == "takeoff":
        vehicle.takeoff(args.altitude)
        result = f"taking off to {args.altitude:g} m"
    elif command == "goto":
        vehicle.goto(args.lat, args.lon, args.alt)
        result = f"going to {args.lat:.7f}, {args.lon:.7f} at {args.alt:g} m"
    elif command == "goto-local":
        vehicle.goto_local(args.north, args.east, args.down)
        result = f"going to NED {args.north:g}, {args.east:g}, {args.down:g} m"
    elif command == "land":
        vehicle.land()
        result = "landing"
    else:
        vehicle.rtl()
        result = "returning to launch"
    print(result, file=out)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``gcs`` CLI; return the process exit status (0, 1 failed, 2 usage, 3 timeout)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse: --help (0) or a usage error (2)
        return exit_.code if isinstance(exit_.code, int) else EXIT_USAGE
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    if args.command == "tune":
        return tune_cli.run(args, list(argv) if argv is not None else sys.argv[1:])
    if args.command in ("params", "mission", "fault", "logs") and args.action is None:
        getattr(args, f"{args.command}_parser").print_help(sys.stderr)
        return EXIT_USAGE
    try:
        if args.command == "params" and args.action in ("load", "diff"):
            from firmware_sim.parameters import parm  # heavy import: only when needed

            parm.read_parm(args.file)  # a malformed file fails before connecting
        if args.command == "mission" and args.action == "upload":
            read_mission(args.file)  # a malformed file fails before connecting
        if args.command == "fault" and args.action == "inject":
            fault_parameter_names(args.motor, args.kind)  # a usage error needs no vehicle
        if args.command == "mission" and args.action == "helix":
            _helix(args, sys.stdout)
            return EXIT_OK
        if args.command == "envelope":  # offline: the flight core, no vehicle
            envelope_cli.run(args, sys.stdout)
            return EXIT_OK
        if args.command in logs_cli.COMMANDS:
            logs_cli.check(args)
            if not logs_cli.needs_vehicle(args):
                logs_cli.run(args, None, sys.stdout, sys.stderr)
                return EXIT_OK
        with Vehicle.connect(args.connect, timeout_s=args.timeout, tlog=args.tlog) as vehicle:
            _run(args, vehicle, sys.stdout)
    except GcsTimeoutError as error:
        print(f"gcs: {error}", file=sys.stderr)
        return EXIT_TIMEOUT
    except GcsUsageError as error:
        print(f"gcs: {error}", file=sys.stderr)
        return EXIT_USAGE
    except (FcsimError, OSError) as error:
        # FcsimError: refused, rejected, lost link, a bad .parm or mission file; OSError: a
        # file.
        print(f"gcs: {error}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
