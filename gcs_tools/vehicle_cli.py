"""The ``gcs`` commands that talk to a vehicle, one function per concern: ``params``,
``action``, ``mission``, ``fault``, ``logs``, ``telemetry`` and ``signing`` (``gcs_tools.cli``
parses them and dispatches them here).

:func:`run` checks what can be checked without a vehicle (a ``.parm`` or mission file parses,
parameter names fit a param_id, a position is one, a fault names real parameters, log ids),
connects with :class:`gcs_tools.client.Vehicle`, does one thing and prints the result on
stdout. With ``--json``, a listing prints one JSON document instead
(``gcs_tools.cli_common.print_json``; ``telemetry watch`` one object per line) and its human
lines go to stderr. Errors propagate to ``gcs_tools.cli.main``, which maps them onto exit
statuses.

Must not import: ``firmware_sim`` beyond ``core``, ``parameters`` and ``wire``.
"""

import argparse
import math
import sys
import threading
from dataclasses import asdict
from typing import Any, TextIO

from gcs_tools import logs_cli
from gcs_tools.cli_common import print_json
from gcs_tools.client import ActiveFaults, Change, StatusText, Telemetry, Vehicle
from gcs_tools.client.action import check_position
from gcs_tools.client.faults import FAULT_PARAMETERS, fault_parameter_names
from gcs_tools.client.mission import GLOBAL_FRAMES, command_name, frame_name
from gcs_tools.client.params import check_name, format_value, plain_value
from gcs_tools.errors import EXIT_OK
from gcs_tools.missions import Mission, read_mission, write_mission


def _values(values: dict[str, float]) -> dict[str, int | float]:
    """Parameter values as a person reads them (2, 16.56), for JSON."""
    return {name: plain_value(value) for name, value in values.items()}


# --- params ---------------------------------------------------------------------------------


def _print_changes(changes: list[Change], out: TextIO, verb: str) -> None:
    for change in changes:
        print(
            f"{change.name:<16} {format_value(change.old)} -> {format_value(change.new)}",
            file=out,
        )
    print(f"{len(changes)} parameter(s) {verb}", file=out)


def _params(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    params = vehicle.params
    verb = args.verb
    if verb == "list":
        values = params.all(args.pattern)
        if args.json:
            print_json(_values(values), out)
            return
        for name, value in values.items():
            print(f"{name:<16} {format_value(value)}", file=out)
    elif verb == "get":
        got = {name.upper(): params.get(name) for name in args.names}
        if args.json:
            print_json(_values(got), out)
            return
        for value in got.values():
            print(format_value(value), file=out)
    elif verb == "set":
        echoed = params.set(args.name, args.value)
        print(f"{args.name.upper()} = {format_value(echoed)}", file=out)
    elif verb == "load":
        changes = params.load(args.file, dry_run=args.dry_run)
        _print_changes(changes, out, "would change (dry run)" if args.dry_run else "changed")
    elif verb == "diff":
        changes = params.diff(args.file)
        if args.json:
            rows = [
                {"name": c.name, "old": plain_value(c.old), "new": plain_value(c.new),
                 "line": c.line}
                for c in changes
            ]  # fmt: skip
            print_json(rows, out)
            print(f"{len(changes)} parameter(s) differ", file=sys.stderr)
            return
        _print_changes(changes, out, "differ")
    else:
        values = params.save(args.file)
        print(f"saved {len(values)} parameters to {args.file}", file=out)


# --- action ---------------------------------------------------------------------------------


def _action(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    action = vehicle.action
    verb = args.verb
    if verb == "arm":
        action.arm(force=args.force)
        result = "armed"
    elif verb == "disarm":
        action.disarm(force=args.force)
        result = "disarmed"
    elif verb == "mode":
        action.set_mode(args.name)
        result = f"mode {args.name}"
    elif verb == "takeoff":
        action.takeoff(args.altitude)
        result = f"taking off to {args.altitude:g} m"
    elif verb == "goto":
        action.goto(args.lat, args.lon, args.alt)
        result = f"going to {args.lat:.7f}, {args.lon:.7f} at {args.alt:g} m"
    elif verb == "goto-local":
        action.goto_local(args.north, args.east, args.down)
        result = f"going to NED {args.north:g}, {args.east:g}, {args.down:g} m"
    elif verb == "land":
        action.land()
        result = "landing"
    elif verb == "rtl":
        action.rtl()
        result = "returning to launch"
    else:
        action.reboot(force=args.force)
        result = "rebooted"
    print(result, file=out)


# --- mission --------------------------------------------------------------------------------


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
            f"{seq:>4} {command_name(item.command):<20} "
            f"{frame_name(item.frame):<20} "
            + " ".join(format_value(p) for p in item.params)
            + f" {position} {item.z:.3f}"
        )
    return lines


def mission_json(mission: Mission) -> list[dict[str, Any]]:
    """One object per item, home first: seq, command and frame (names and numbers), param1-4,
    x (latitude, or metres north), y (longitude, or metres east), z (m), autocontinue."""
    return [
        {
            "seq": seq,
            "command": command_name(item.command),
            "command_id": item.command,
            "frame": frame_name(item.frame),
            "frame_id": item.frame,
            "params": list(item.params),
            "x": item.x,
            "y": item.y,
            "z": item.z,
            "autocontinue": item.autocontinue,
        }
        for seq, item in enumerate(mission.all_items())
    ]


def _mission(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    mission = vehicle.mission
    verb = args.verb
    if verb == "upload":
        plan = read_mission(args.file)
        mission.upload(plan)
        print(f"uploaded {len(plan.all_items())} items from {args.file}", file=out)
    elif verb == "download":
        plan = mission.download()
        write_mission(args.file, plan)
        print(f"downloaded {mission.count} items to {args.file}", file=out)
    elif verb == "clear":
        mission.clear()
        print("mission cleared", file=out)
    elif verb == "show":
        plan = mission.download()
        if args.json:
            print_json(mission_json(plan) if mission.count else [], out)
            return
        if mission.count:
            for line in mission_lines(plan):
                print(line, file=out)
    else:
        mission.start()
        print(f"mission started (AUTO, item {mission.progress().current})", file=out)


# --- fault ----------------------------------------------------------------------------------


def active_json(active: ActiveFaults | None) -> dict[str, Any] | None:
    """What the plant applies, for JSON (None: no FAULTS array received)."""
    if active is None:
        return None
    return {
        "speed_loss": list(active.speed_loss),
        "thrust_loss": list(active.thrust_loss),
        "supply_drop": active.supply_drop,
        "off_by_command": list(active.off_by_command),
        "time_s": active.time_us / 1e6,
    }


def _motors(motor: int) -> str:
    return "every motor" if motor == 0 else f"motor {motor}"


def _fault(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    faults = vehicle.faults
    verb = args.verb
    if verb == "inject":
        applied = faults.inject(args.motor, args.kind, args.loss, args.at)
        print(", ".join(f"{name} = {format_value(v)}" for name, v in applied.items()), file=out)
    elif verb == "off":
        faults.switch_off(args.motor)
        print(
            f"{_motors(args.motor)} off (MAV_CMD_INJECT_FAILURE; run-time: a restart clears it)",
            file=out,
        )
    elif verb == "ok":
        faults.switch_on(args.motor)
        print(
            f"{_motors(args.motor)} no longer off by command (FLT_* faults, if any, stay)", file=out
        )
    elif verb == "clear":
        faults.clear()
        print(
            "faults cleared: every FLT_* magnitude 0, SIM_ENGINE_MUL 1, no motor off by command",
            file=out,
        )
    else:
        state = faults.state()
        active = faults.active()
        if args.json:
            parameters = {name: state[name] for name in FAULT_PARAMETERS}
            print_json({"parameters": _values(parameters), "active": active_json(active)}, out)
            return
        for name in FAULT_PARAMETERS:
            print(f"{name:<16} {format_value(state[name])}", file=out)
        print("active: " + (active.summary() if active else "no FAULTS array received"), file=out)
        if active is not None:
            off = ", ".join(str(motor) for motor in active.off_by_command) or "none"
            print(f"off by command: {off} (MAV_CMD_INJECT_FAILURE; a restart clears it)", file=out)


# --- telemetry ------------------------------------------------------------------------------


def telemetry_json(telemetry: Telemetry, texts: list[StatusText] | None = None) -> dict[str, Any]:
    """A snapshot for JSON (NaN fields null), with ``texts`` as ``statustexts`` if given."""
    data: dict[str, Any] = asdict(telemetry)
    if texts is not None:
        data["statustexts"] = [
            {"severity": text.severity_name, "text": text.text} for text in texts
        ]
    return data


def first_position(vehicle: Vehicle) -> Telemetry:
    """The first snapshot with a position (GLOBAL_POSITION_INT) in it."""
    return vehicle.telemetry.wait_for(
        lambda t: not math.isnan(t.relative_alt_m), "GLOBAL_POSITION_INT"
    )


def _telemetry(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    if args.verb == "show":
        snapshot = first_position(vehicle)
        if args.json:
            print_json(telemetry_json(snapshot), out)
        else:
            print(snapshot.summary(), file=out)
        return
    telemetry = vehicle.telemetry
    first_position(vehicle)
    pace = threading.Event()  # never set: wait() paces the output on the wall clock
    printed = 0
    texts = telemetry.statustexts()
    seen = texts[-1].number if texts else 0
    while args.count is None or printed < args.count:
        if printed:
            pace.wait(args.interval)
        news = telemetry.statustexts(after=seen)
        if news:
            seen = news[-1].number
        if args.json:
            print_json(telemetry_json(telemetry.latest(), news), out, lines=True)
        else:
            for text in news:
                print(f"STATUSTEXT {text.severity_name}: {text.text}", file=out)
            print(telemetry.latest().summary(), file=out, flush=True)
        printed += 1


def _signing(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    if args.verb == "setup":
        vehicle.signing.setup(args.new_key)
        print("signing on: the vehicle signs with the new key", file=out)
    else:
        vehicle.signing.off()
        print("signing off", file=out)


CONCERNS = {
    "params": _params,
    "action": _action,
    "mission": _mission,
    "fault": _fault,
    "telemetry": _telemetry,
    "signing": _signing,
}
"""The handler of each command group that talks to a vehicle (``logs``: ``logs_cli.run``)."""


def connect(args: argparse.Namespace, system_id: int | None = None) -> Vehicle:
    """The vehicle the global options name (``--connect``, ``--timeout``, ``--tlog``, the
    signing key, ``--sysid``), or system ``system_id`` on that link when given."""
    return Vehicle.connect(
        args.connect,
        timeout_s=args.timeout,
        tlog=args.tlog,
        signing_key=args.link_key,
        system_id=args.sysid if system_id is None else system_id,
    )


def run(args: argparse.Namespace, argv: list[str]) -> int:
    """Check ``args``, connect to the vehicle at ``--connect``, do the command; exit status 0
    (failures raise: ``gcs_tools.cli.main`` maps them)."""
    if args.command == "params" and args.verb in ("load", "diff"):
        from firmware_sim.parameters import parm  # only when needed (no numba: parm alone)

        parm.read_parm(args.file)  # a malformed file fails before connecting
    if args.command == "params" and args.verb in ("get", "set"):
        for name in args.names if args.verb == "get" else [args.name]:
            check_name(name)  # a usage error needs no vehicle
    if args.command == "action" and args.verb == "goto":
        check_position(args.lat, args.lon, args.alt)
    if args.command == "mission" and args.verb == "upload":
        read_mission(args.file)  # a malformed file fails before connecting
    if args.command == "fault" and args.verb == "inject":
        fault_parameter_names(args.motor, args.kind)  # a usage error needs no vehicle
    if args.command == "logs":
        logs_cli.check(args)
    with connect(args) as vehicle:
        if args.command == "logs":
            logs_cli.run(args, vehicle, sys.stdout, sys.stderr)
        else:
            CONCERNS[args.command](args, vehicle, sys.stdout)
    return EXIT_OK
