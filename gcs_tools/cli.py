"""Entry point of the ``gcs`` command: a ground station on the command line, over MAVLink.

The subcommands follow the client library's concerns (``gcs_tools.client``)::

    gcs [--connect URL] [--sysid K] [--timeout S] [--tlog PATH|DIR|none]
        [--passphrase P | --key-file F] COMMAND ...
    gcs params list [PATTERN] [--json] | get NAME... [--json] | set NAME VALUE
    gcs params load FILE [--dry-run] | save FILE | diff FILE [--json]
    gcs action arm [--force] | disarm [--force] | mode NAME | takeoff ALT
    gcs action goto LAT LON ALT | goto-local N E D | land | rtl | reboot [--force]
    gcs mission upload FILE | download FILE | clear | show [--json] | start
    gcs mission helix FILE [--centre X Y] [--radius R] [--rate W] [--climb V] [--duration T]
        [--start-height H] [--home LAT LON ALT] [--max-chord-error M] [--land]
    gcs fault inject --motor N --type speed|thrust|supply --loss F [--at S]   (FLT_* parameters)
    gcs fault off --motor N | fault ok --motor N          (MAV_CMD_INJECT_FAILURE, run-time)
    gcs fault clear | fault show [--json]
    gcs logs list [--json] | logs pull [ID ...|--latest|--all] [--out DIR] | logs erase
    gcs telemetry watch [--count N] [--interval S] [--json] | telemetry show [--json]
    gcs signing setup --passphrase P | --key-file F | signing off      (MAVLink 2 signing)
    gcs envelope [--controller C] [--gains SET] [--fault-model M] [--scenario S]
        [--ftc MODE] [--detection] ...
    gcs tune [--controller regular|cascaded] [--seed N] [--from-vehicle] [--apply] ...
        (ESA gain tuning; see gcs_tools.tune_cli)
    gcs plot LOG [--out DIR] [--figure NAME] [--json]      (gcs_tools.logs_cli)
    gcs swarm status [--listen S] [--json]     (every vehicle heard; gcs_tools.swarm_cli)

Mission files are QGC WPL 110 (``.txt``, ``.waypoints``, any other extension) or
QGroundControl ``.plan`` JSON, chosen by extension. ``mission helix`` writes the paper's helix
(eqs 31-33) as a mission file and needs no vehicle; ``envelope``, ``tune`` (without
``--from-vehicle`` or ``--apply``) and ``plot`` need none either.

Each run connects (``--connect``, default ``tcp:127.0.0.1:5760``), does one thing through
:class:`gcs_tools.client.Vehicle` and exits. Where several vehicles share the link (a swarm's
UDP port, ``--connect udpin:127.0.0.1:14550``), ``--sysid K`` talks to system K only (without
it, to the first autopilot heard); ``gcs swarm status`` lists them all. Results go to
stdout, errors to stderr. A listing given ``--json`` prints one JSON document on stdout (a list
or an object; for ``telemetry watch`` one JSON object per line) and its human lines on
stderr. The exit statuses are one table, :data:`EXIT_STATUSES`, printed by ``gcs --help``: 0
success; 1 the vehicle refused or the operation failed (the message says what was refused and
why); 2 a usage error (the message names the bad value and the allowed ones); 3 a timeout (the
message says what was waited for); 4 (``gcs tune``) no gain set of the run flies the step test.

While it runs, the client sends the ground-station HEARTBEAT; once it exits, the vehicle may
count the ground station as lost (FS_GCS_ENABLE, FS_GCS_TIMEOUT) if it is flying and no other
ground station is connected, as ArduCopter does.

Every session with a vehicle is recorded as a MAVProxy-format ``.tlog`` (``--tlog``; default a
fresh timestamped file under ``logs/`` of the current directory, ``--tlog none`` for none).

A vehicle whose MAVLink 2 signing is on takes commands only signed with its key (or over a link
it counts as secure): ``--passphrase P`` (the key is SHA-256 of P, as MAVProxy's) or
``--key-file F`` (32 raw bytes or 64 hex digits) signs every frame of the session with that key
(:mod:`gcs_tools.signing_keys`). ``gcs signing setup`` gives a vehicle a key, ``gcs signing
off`` removes it.

How a subcommand is run (one pattern for all of them): its parser is registered with
``set_defaults(handler="module:function")``; after parsing, :func:`main` imports that module
and calls ``function(args, argv) -> exit status``, mapping the errors it raises onto the exit
statuses above. So the parser (``gcs --help``, every ``--help``, usage errors) is built from
light modules only (this one, ``envelope_cli``, ``tune_cli``, ``logs_cli``, ``vocabulary``,
``missions``, ``tlog``, ``errors``: standard library at module level), and a command imports
what it uses, no more: the vehicle commands pymavlink (``gcs_tools.vehicle_cli``), ``tune`` and
``envelope`` numpy, numba and the flight kernels, ``plot`` matplotlib. A unit test checks that
importing this module and building the parser import none of numpy, numba, matplotlib or
pymavlink.

Only ``main`` and the handlers print; only ``main`` chooses an exit status. Must not import:
``firmware_sim`` beyond ``core``, ``parameters`` and ``wire``; at module level nothing heavier
than the standard library.
"""

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from typing import TextIO, cast

from firmware_sim.core.errors import FcsimError
from gcs_tools import envelope_cli, logs_cli, swarm_cli, tune_cli
from gcs_tools.cli_common import (
    Commands,
    add_group,
    add_json_flag,
    finite_number,
    input_file,
    output_file,
    positive_number,
)
from gcs_tools.errors import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_NO_FLYING_SET,
    EXIT_OK,
    EXIT_TIMEOUT,
    EXIT_USAGE,
    GcsTimeoutError,
    GcsUsageError,
)
from gcs_tools.missions import Helix, helix_mission, write_mission
from gcs_tools.signing_keys import key_from_passphrase, read_key_file
from gcs_tools.tlog import DEFAULT_TLOG_DIR
from gcs_tools.vocabulary import DEFAULT_TIMEOUT_S, FAULT_KINDS, MODES, MOTOR_COUNT, check_url

DEFAULT_URL = "tcp:127.0.0.1:5760"
VEHICLE_HANDLER = "gcs_tools.vehicle_cli:run"
EXIT_STATUSES = (
    (EXIT_OK, "success"),
    (EXIT_FAILED, "refused or failed: the vehicle said no, or the operation failed"),
    (EXIT_USAGE, "usage error: a bad argument (the message names it and the allowed values)"),
    (EXIT_TIMEOUT, "timeout: no vehicle, or no answer within --timeout"),
    (EXIT_NO_FLYING_SET, "gcs tune: no gain set of the run flies the step test (none written)"),
)
"""The exit statuses of every ``gcs`` command, as ``gcs --help`` prints them."""


def exit_status_table() -> str:
    """The ``gcs --help`` epilog: one line per exit status."""
    return "exit status:\n" + "\n".join(f"  {code}  {text}" for code, text in EXIT_STATUSES)


def _url(text: str) -> str:
    try:
        return check_url(text)
    except GcsUsageError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _sysid(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"system id {text!r} is not a whole number 1-255"
        ) from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"system id {text} is not 1-255")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


def _non_negative(text: str) -> float:
    value = finite_number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be 0 or more")
    return value


def _passphrase_key(text: str) -> bytes:
    """An argparse type: the signing key of a passphrase (never echoed in a message)."""
    try:
        return key_from_passphrase(text)
    except GcsUsageError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _key_file(text: str) -> bytes:
    """An argparse type: the signing key in a key file (the message names the file)."""
    try:
        return read_key_file(text)
    except GcsUsageError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _loss(text: str) -> float:
    value = finite_number(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"loss {text} is not in [0, 1]")
    return value


def _motor(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"motor {text!r} is not a whole number: 0 (all) or 1-{MOTOR_COUNT}"
        ) from None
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
            "ArduCopter-like vehicle), over MAVLink."
        ),
        epilog=exit_status_table(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--connect",
        type=_url,
        default=DEFAULT_URL,
        metavar="URL",
        help=f"tcp:H:P, udpout:H:P, udpin:H:P or udp:H:P (default {DEFAULT_URL})",
    )
    parser.add_argument(
        "--sysid",
        type=_sysid,
        default=None,
        metavar="K",
        help="talk to the vehicle of MAVLink system id K (1-255) where several share the link "
        "(a swarm's UDP port); default: the first autopilot heard",
    )
    parser.add_argument(
        "--timeout",
        type=positive_number,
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
    key = parser.add_mutually_exclusive_group()
    key.add_argument(
        "--passphrase",
        dest="link_key",
        type=_passphrase_key,
        metavar="P",
        help="sign the session with MAVLink 2 key SHA-256(P), as MAVProxy's signing setup P: "
        "for a vehicle whose signing is on",
    )
    key.add_argument(
        "--key-file",
        dest="link_key",
        type=_key_file,
        metavar="F",
        help="sign the session with the key in file F (32 raw bytes or 64 hex digits)",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    # Every command that talks to a vehicle; the others set their own handler.
    parser.set_defaults(handler=VEHICLE_HANDLER)
    _add_params(commands)
    _add_action(commands)
    _add_mission(commands)
    _add_fault(commands)
    _add_telemetry(commands)
    _add_signing(commands)
    logs_cli.add_parser(commands)
    swarm_cli.add_parser(commands)
    envelope_cli.add_parser(commands)
    tune_cli.add_parser(commands)
    return parser


def _add_params(commands: Commands) -> None:
    verbs = add_group(commands, "params", "list, get, set, load, save, diff parameters")
    listing = verbs.add_parser("list", help="every parameter, NAME VALUE per line")
    listing.add_argument(
        "pattern", nargs="?", metavar="PATTERN", help="only names matching this glob (SMC_*)"
    )
    add_json_flag(listing)
    get = verbs.add_parser("get", help="the value of each NAME, one per line")
    get.add_argument("names", nargs="+", metavar="NAME")
    add_json_flag(get)
    put = verbs.add_parser("set", help="set a parameter; prints the value the vehicle echoed")
    put.add_argument("name", metavar="NAME")
    put.add_argument("value", type=finite_number, metavar="VALUE")
    load = verbs.add_parser("load", help="set the values of a .parm file that differ")
    load.add_argument("file", type=input_file, metavar="FILE")
    load.add_argument("--dry-run", action="store_true", help="print the diff, set nothing")
    save = verbs.add_parser("save", help="write every parameter to a .parm file")
    save.add_argument("file", type=output_file, metavar="FILE")
    diff = verbs.add_parser("diff", help="the values of a .parm file that differ (read-only)")
    diff.add_argument("file", type=input_file, metavar="FILE")
    add_json_flag(diff)


def _add_action(commands: Commands) -> None:
    verbs = add_group(commands, "action", "arm, disarm, mode, takeoff, goto, land, rtl, reboot")
    arm = verbs.add_parser("arm", help="arm the motors")
    arm.add_argument("--force", action="store_true", help="skip the pre-arm checks (2989)")
    disarm = verbs.add_parser("disarm", help="disarm the motors")
    disarm.add_argument("--force", action="store_true", help="even in flight (21196)")
    mode = verbs.add_parser("mode", help="switch flight mode: " + ", ".join(MODES))
    mode.add_argument("name", type=_mode, metavar="NAME")
    takeoff = verbs.add_parser("takeoff", help="GUIDED, armed: climb to ALT m above home")
    takeoff.add_argument("altitude", type=finite_number, metavar="ALT")
    goto = verbs.add_parser("goto", help="GUIDED, flying: fly to LAT LON at ALT m above home")
    goto.add_argument("lat", type=finite_number, metavar="LAT")
    goto.add_argument("lon", type=finite_number, metavar="LON")
    goto.add_argument("alt", type=finite_number, metavar="ALT")
    local = verbs.add_parser("goto-local", help="GUIDED, flying: fly to N E D m from home")
    local.add_argument("north", type=finite_number, metavar="N")
    local.add_argument("east", type=finite_number, metavar="E")
    local.add_argument("down", type=finite_number, metavar="D")
    verbs.add_parser("land", help="land where the vehicle is")
    verbs.add_parser("rtl", help="return to launch and land")
    reboot = verbs.add_parser(
        "reboot", help="reboot the autopilot in place (disarmed; the processes keep running)"
    )
    reboot.add_argument("--force", action="store_true", help="even armed (20190226)")


def _add_mission(commands: Commands) -> None:
    verbs = add_group(commands, "mission", "upload, download, clear, show, start, helix")
    upload = verbs.add_parser("upload", help="replace the vehicle's mission with FILE")
    upload.add_argument(
        "file", type=input_file, metavar="FILE", help=".txt/.waypoints (QGC WPL), .plan"
    )
    download = verbs.add_parser("download", help="write the vehicle's mission to FILE")
    download.add_argument("file", type=output_file, metavar="FILE", help=".txt/.waypoints, .plan")
    verbs.add_parser("clear", help="delete the vehicle's mission")
    show = verbs.add_parser(
        "show", help="one line per item: seq, command, frame, params, lat, lon, alt"
    )
    add_json_flag(show)
    verbs.add_parser("start", help="fly the mission (MAV_CMD_MISSION_START, mode AUTO)")
    helix = verbs.add_parser("helix", help="write the paper's helix as a mission file (offline)")
    helix.set_defaults(handler="gcs_tools.cli:mission_helix")
    defaults = Helix()
    helix.add_argument("file", type=output_file, metavar="FILE", help=".txt/.waypoints, .plan")
    helix.add_argument(
        "--centre",
        type=finite_number,
        nargs=2,
        metavar=("X", "Y"),
        default=[defaults.centre_x, defaults.centre_y],
        help="centre in the world frame (x North, y West), m "
        f"(default {defaults.centre_x:g} {defaults.centre_y:g})",
    )
    helix.add_argument(
        "--radius",
        type=positive_number,
        default=defaults.radius,
        metavar="R",
        help=f"m (default {defaults.radius:g})",
    )
    helix.add_argument(
        "--rate",
        type=positive_number,
        default=defaults.rate,
        metavar="W",
        help=f"angular rate, rad/s (default {defaults.rate:g})",
    )
    helix.add_argument(
        "--climb",
        type=finite_number,
        default=defaults.climb,
        metavar="V",
        help=f"climb rate, m/s (default {defaults.climb:g})",
    )
    helix.add_argument(
        "--duration",
        type=positive_number,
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
        type=finite_number,
        nargs=3,
        metavar=("LAT", "LON", "ALT"),
        default=None,
        help="home and start of the helix (default: the vehicle's default HOME_LAT, HOME_LON, "
        "HOME_ALT)",
    )
    helix.add_argument(
        "--max-chord-error",
        type=positive_number,
        default=0.005,
        metavar="M",
        help="largest departure of a chord from the helix, m (default 0.005)",
    )
    helix.add_argument("--land", action="store_true", help="end with NAV_LAND where it ends")


def _add_fault(commands: Commands) -> None:
    verbs = add_group(
        commands,
        "fault",
        "inject, clear, show motor faults",
        description="Motor faults come two ways. 'inject' sets the vehicle's FLT_* "
        "parameters (any loss, any start): they persist like every parameter, so a restarted "
        "vehicle boots with the fault. 'off' sends MAV_CMD_INJECT_FAILURE (a motor off now, "
        "as MAVSDK's Failure plugin and PX4's 'failure motor off' do): run-time state of the "
        "running vehicle, which a restart clears; 'ok' undoes it. 'clear' heals both kinds; "
        "'show' lists the parameters, what the plant applies and which motors are off by "
        "command.",
    )
    inject = verbs.add_parser(
        "inject", help="inject a motor fault by FLT_* parameters (persists across restarts)"
    )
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
    off = verbs.add_parser(
        "off",
        help="switch a motor off by MAV_CMD_INJECT_FAILURE (run-time: a restart clears it)",
    )
    off.add_argument("--motor", type=_motor, required=True, metavar="N", help="1-4, 0 all")
    back = verbs.add_parser("ok", help="undo 'off' (MAV_CMD_INJECT_FAILURE OK)")
    back.add_argument("--motor", type=_motor, required=True, metavar="N", help="1-4, 0 all")
    verbs.add_parser(
        "clear", help="heal every motor: FLT_* magnitudes 0, and every motor off by command on"
    )
    show = verbs.add_parser(
        "show",
        help="the FLT_* parameters, the faults the plant applies, the motors off by command",
    )
    add_json_flag(show)


def _add_telemetry(commands: Commands) -> None:
    verbs = add_group(commands, "telemetry", "watch or show the vehicle's telemetry")
    watch = verbs.add_parser("watch", help="a line of telemetry per interval, and STATUSTEXT")
    watch.add_argument("--count", type=_count, default=None, metavar="N", help="stop after N")
    watch.add_argument(
        "--interval", type=positive_number, default=1.0, metavar="S", help="seconds between lines"
    )
    add_json_flag(
        watch, "one JSON object per line: the snapshot and the STATUSTEXT since the last line"
    )
    show = verbs.add_parser("show", help="one telemetry snapshot")
    add_json_flag(show)


def _add_signing(commands: Commands) -> None:
    verbs = add_group(
        commands,
        "signing",
        "MAVLink 2 signing: give the vehicle a key, or turn signing off",
        description="While a vehicle's signing is on it signs every frame and takes only "
        "frames signed with its key, but on a link it counts as secure (its TCP link by "
        "default), where 'setup' works without the old key. Elsewhere give the old key with "
        "the global --passphrase or --key-file.",
    )
    setup = verbs.add_parser(
        "setup", help="give the vehicle a signing key (SETUP_SIGNING) and check it signs with it"
    )
    new_key = setup.add_mutually_exclusive_group(required=True)
    new_key.add_argument(
        "--passphrase",
        dest="new_key",
        type=_passphrase_key,
        metavar="P",
        help="the key is SHA-256(P), as MAVProxy's 'signing setup P' makes it",
    )
    new_key.add_argument(
        "--key-file",
        dest="new_key",
        type=_key_file,
        metavar="F",
        help="the key in file F: 32 raw bytes or 64 hex digits",
    )
    verbs.add_parser("off", help="turn the vehicle's signing off (the all-zero key)")


def mission_helix(args: argparse.Namespace, argv: list[str]) -> int:
    """The ``gcs mission helix`` handler: write the helix mission of ``args`` (no vehicle)."""
    _helix(args, sys.stdout)
    return EXIT_OK


def _helix(args: argparse.Namespace, out: TextIO) -> None:
    if args.home is None:
        # The vehicle's defaults, from the one declaration (imported here: it pulls numba).
        from firmware_sim.parameters import PARAMETERS
        from gcs_tools.client.params import float32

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


Handler = Callable[[argparse.Namespace, list[str]], int]
"""What a subcommand's ``handler="module:function"`` names: (parsed args, argv) -> exit status."""


def resolve_handler(name: str) -> Handler:
    """The function ``module:function`` names, its module imported now (not at parse time)."""
    module_name, _, function = name.partition(":")
    return cast(Handler, getattr(importlib.import_module(module_name), function))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``gcs`` CLI; return the process exit status (:data:`EXIT_STATUSES`)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse: --help (0) or a usage error (2)
        return exit_.code if isinstance(exit_.code, int) else EXIT_USAGE
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    if hasattr(args, "group_parser") and args.verb is None:
        args.group_parser.print_help(sys.stderr)
        return EXIT_USAGE
    arguments = list(argv) if argv is not None else sys.argv[1:]
    try:
        return resolve_handler(args.handler)(args, arguments)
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


if __name__ == "__main__":
    raise SystemExit(main())
