"""The ``gcs`` commands that talk to a vehicle: parameters, arming, modes, flight, watch,
missions, faults and onboard logs (``gcs_tools.cli`` dispatches them here after parsing).

:func:`run` checks what can be checked without a vehicle (a ``.parm`` or mission file parses,
a fault names real parameters, log ids), connects with :class:`gcs_tools.client.Vehicle`,
does one thing and prints the result on stdout. Errors propagate to ``gcs_tools.cli.main``,
which maps them onto exit statuses.

Must not import: ``firmware_sim`` beyond ``core``, ``parameters`` and ``wire``.
"""

import argparse
import math
import sys
import threading
from typing import TextIO

from gcs_tools import logs_cli
from gcs_tools.client import Change, Vehicle
from gcs_tools.client.faults import FAULT_PARAMETERS, fault_parameter_names
from gcs_tools.client.mission import GLOBAL_FRAMES, command_name, frame_name
from gcs_tools.client.params import format_value as _value
from gcs_tools.errors import EXIT_OK
from gcs_tools.missions import Mission, read_mission, write_mission


def _print_changes(changes: list[Change], out: TextIO, verb: str) -> None:
    for change in changes:
        print(f"{change.name:<16} {_value(change.old)} -> {_value(change.new)}", file=out)
    print(f"{len(changes)} parameter(s) {verb}", file=out)


def _watch(vehicle: Vehicle, count: int | None, interval: float, out: TextIO) -> None:
    vehicle.telemetry.wait_for(lambda t: not math.isnan(t.relative_alt_m), "GLOBAL_POSITION_INT")
    pace = threading.Event()  # never set: wait() paces the output on the wall clock
    printed = 0
    texts = vehicle.telemetry.statustexts()
    seen = texts[-1].number if texts else 0
    while count is None or printed < count:
        if printed:
            pace.wait(interval)
        for text in vehicle.telemetry.statustexts(after=seen):
            print(f"STATUSTEXT {text.severity_name}: {text.text}", file=out)
            seen = text.number
        print(vehicle.telemetry.latest().summary(), file=out, flush=True)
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
            f"{seq:>4} {command_name(item.command):<20} "
            f"{frame_name(item.frame):<20} "
            + " ".join(_value(p) for p in item.params)
            + f" {position} {item.z:.3f}"
        )
    return lines


def _mission(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    action = args.action
    if action == "upload":
        mission = read_mission(args.file)
        vehicle.mission.upload(mission)
        print(f"uploaded {len(mission.all_items())} items from {args.file}", file=out)
    elif action == "download":
        mission = vehicle.mission.download()
        write_mission(args.file, mission)
        print(f"downloaded {vehicle.mission.count} items to {args.file}", file=out)
    elif action == "clear":
        vehicle.mission.clear()
        print("mission cleared", file=out)
    elif action == "show":
        mission = vehicle.mission.download()
        if vehicle.mission.count:
            for line in mission_lines(mission):
                print(line, file=out)
    else:
        vehicle.mission.start()
        print(f"mission started (AUTO, item {vehicle.mission.progress().current})", file=out)


def _fault(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    action = args.action
    if action == "inject":
        applied = vehicle.faults.inject(args.motor, args.kind, args.loss, args.at)
        print(", ".join(f"{name} = {_value(v)}" for name, v in applied.items()), file=out)
    elif action == "off":
        vehicle.faults.switch_off(args.motor)
        who = "every motor" if args.motor == 0 else f"motor {args.motor}"
        print(f"{who} off (MAV_CMD_INJECT_FAILURE; run-time: a restart clears it)", file=out)
    elif action == "ok":
        vehicle.faults.switch_on(args.motor)
        who = "every motor" if args.motor == 0 else f"motor {args.motor}"
        print(f"{who} no longer off by command (FLT_* faults, if any, stay)", file=out)
    elif action == "clear":
        vehicle.faults.clear()
        print(
            "faults cleared: every FLT_* magnitude 0, SIM_ENGINE_MUL 1, no motor off by command",
            file=out,
        )
    else:
        state = vehicle.faults.state()
        for name in FAULT_PARAMETERS:
            print(f"{name:<16} {_value(state[name])}", file=out)
        active = vehicle.faults.active()
        print("active: " + (active.summary() if active else "no FAULTS array received"), file=out)
        if active is not None:
            off = ", ".join(str(motor) for motor in active.off_by_command) or "none"
            print(f"off by command: {off} (MAV_CMD_INJECT_FAILURE; a restart clears it)", file=out)


def _run(args: argparse.Namespace, vehicle: Vehicle, out: TextIO) -> None:
    """Do what ``args`` ask of ``vehicle``; print the result on ``out``."""
    command = args.command
    if command == "params":
        action = args.action
        if action == "list":
            for name, value in vehicle.params.all(args.filter).items():
                print(f"{name:<16} {_value(value)}", file=out)
        elif action == "get":
            print(_value(vehicle.params.get(args.name)), file=out)
        elif action == "set":
            echoed = vehicle.params.set(args.name, args.value)
            print(f"{args.name.upper()} = {_value(echoed)}", file=out)
        elif action == "load":
            changes = vehicle.params.load(args.file, dry_run=args.dry_run)
            _print_changes(changes, out, "would change (dry run)" if args.dry_run else "changed")
        elif action == "diff":
            _print_changes(vehicle.params.diff(args.file), out, "differ")
        elif action == "save":
            values = vehicle.params.save(args.file)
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
        vehicle.action.arm(force=args.force)
        result = "armed"
    elif command == "disarm":
        vehicle.action.disarm(force=args.force)
        result = "disarmed"
    elif command == "reboot":
        vehicle.action.reboot(force=args.force)
        result = "rebooted"
    elif command == "mode":
        vehicle.action.set_mode(args.name)
        result = f"mode {args.name}"
    elif command == "takeoff":
        vehicle.action.takeoff(args.altitude)
        result = f"taking off to {args.altitude:g} m"
    elif command == "goto":
        vehicle.action.goto(args.lat, args.lon, args.alt)
        result = f"going to {args.lat:.7f}, {args.lon:.7f} at {args.alt:g} m"
    elif command == "goto-local":
        vehicle.action.goto_local(args.north, args.east, args.down)
        result = f"going to NED {args.north:g}, {args.east:g}, {args.down:g} m"
    elif command == "land":
        vehicle.action.land()
        result = "landing"
    else:
        vehicle.action.rtl()
        result = "returning to launch"
    print(result, file=out)


def run(args: argparse.Namespace, argv: list[str]) -> int:
    """Check ``args``, connect to the vehicle at ``--connect``, do the command; exit status 0
    (failures raise: ``gcs_tools.cli.main`` maps them)."""
    if args.command == "params" and args.action in ("load", "diff"):
        from firmware_sim.parameters import parm  # only when needed (no numba: parm alone)

        parm.read_parm(args.file)  # a malformed file fails before connecting
    if args.command == "mission" and args.action == "upload":
        read_mission(args.file)  # a malformed file fails before connecting
    if args.command == "fault" and args.action == "inject":
        fault_parameter_names(args.motor, args.kind)  # a usage error needs no vehicle
    if args.command in logs_cli.COMMANDS:
        logs_cli.check(args)
    with Vehicle.connect(args.connect, timeout_s=args.timeout, tlog=args.tlog) as vehicle:
        _run(args, vehicle, sys.stdout)
    return EXIT_OK
