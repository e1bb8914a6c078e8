"""The ``gcs swarm`` commands: the vehicles heard on a port several of them share.

``gcs --connect udpin:127.0.0.1:14550 swarm status [--json] [--listen S]`` listens on the
link for ``--listen`` seconds (:func:`gcs_tools.client.list_systems`), then connects to each
autopilot heard by its system id (``Vehicle.connect(..., system_id=K)``, one after the other:
one process binds the shared port at a time) and prints one line per vehicle: system id,
mode, armed, position (latitude, longitude, altitude above home) and the motor faults the
plant applies, read as ``gcs fault show`` reads them (the vehicle's "FAULTS" array). With the
global ``--sysid K``, only vehicle K. No vehicle heard: exit status 1, naming the URL.

:func:`add_parser` is imported by ``gcs_tools.cli`` to build the parser, so this module
imports nothing heavier than the standard library at module level; :func:`run` imports the
client when it runs.

Must not import: ``firmware_sim`` beyond ``core``, ``parameters`` and ``wire``.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any, TextIO

from gcs_tools.cli_common import Commands, add_group, add_json_flag, positive_number
from gcs_tools.errors import EXIT_OK, GcsConnectionError, GcsUsageError

if TYPE_CHECKING:
    from gcs_tools.client import ActiveFaults, Telemetry

DEFAULT_LISTEN_S = 3.0
"""Seconds ``swarm status`` listens for HEARTBEATs: three of a vehicle beating at 1 Hz."""


def add_parser(commands: Commands) -> None:
    """Register ``gcs swarm``."""
    verbs = add_group(
        commands,
        "swarm",
        "the vehicles heard on a shared port: status",
        description="A swarm's vehicles all send to one ground-station UDP port (firmware-sim "
        "--count N: 14550), each with its own system id; listen there with "
        "--connect udpin:127.0.0.1:14550. Every other command talks to one of them with the "
        "global --sysid K.",
    )
    status = verbs.add_parser(
        "status",
        help="one line per vehicle heard: sysid, mode, armed, position, active faults",
    )
    status.add_argument(
        "--listen",
        type=positive_number,
        default=DEFAULT_LISTEN_S,
        metavar="S",
        help=f"seconds to listen for vehicles' HEARTBEATs (default {DEFAULT_LISTEN_S:g})",
    )
    add_json_flag(status)
    status.set_defaults(handler="gcs_tools.swarm_cli:run")


def fault_names(active: ActiveFaults | None) -> list[str]:
    """The faults of a "FAULTS" array a person reads (``m2 speed 0.3``, ``m1 off``,
    ``supply 0.2``); [] for a healthy vehicle, ``["unknown"]`` if no array came."""
    if active is None:
        return ["unknown"]
    names = [f"m{i + 1} speed {v:.3g}" for i, v in enumerate(active.speed_loss) if v > 0]
    names += [f"m{i + 1} thrust {v:.3g}" for i, v in enumerate(active.thrust_loss) if v > 0]
    if active.supply_drop > 0:
        names.append(f"supply {active.supply_drop:.3g}")
    names += [f"m{motor} off" for motor in active.off_by_command]
    return names


def status_line(system_id: int, telemetry: Telemetry, active: ActiveFaults | None) -> str:
    """One vehicle of ``swarm status`` for a person."""
    faults = ", ".join(fault_names(active)) or "none"
    return (
        f"sysid {system_id:<3} {telemetry.mode or '?':<7} "
        f"{'ARMED' if telemetry.armed else 'disarmed':<8} "
        f"lat {telemetry.lat_deg:.7f} lon {telemetry.lon_deg:.7f} "
        f"alt {telemetry.relative_alt_m:.2f} m  faults: {faults}"
    )


def status_json(
    system_id: int, telemetry: Telemetry, active: ActiveFaults | None
) -> dict[str, Any]:
    """One vehicle of ``swarm status --json``."""
    from gcs_tools.vehicle_cli import active_json

    return {
        "sysid": system_id,
        "mode": telemetry.mode,
        "armed": telemetry.armed,
        "lat_deg": telemetry.lat_deg,
        "lon_deg": telemetry.lon_deg,
        "relative_alt_m": telemetry.relative_alt_m,
        "faults": [] if active is None else fault_names(active),
        "active": active_json(active),
    }


def run(args: argparse.Namespace, argv: list[str]) -> int:
    """``gcs swarm status``: exit status 0; raises (``gcs_tools.cli.main`` maps it) with
    GcsConnectionError (1) when no vehicle is heard."""
    _status(args, sys.stdout, sys.stderr)
    return EXIT_OK


def _status(args: argparse.Namespace, out: TextIO, err: TextIO) -> None:
    from gcs_tools.cli_common import print_json
    from gcs_tools.client import list_systems
    from gcs_tools.client.faults import FAULTS_WAIT_S
    from gcs_tools.errors import GcsTimeoutError
    from gcs_tools.vehicle_cli import connect, first_position

    if args.verb != "status":
        raise GcsUsageError(f"swarm {args.verb!r} unknown; verbs are status")
    heard = list_systems(args.connect, args.listen, signing_key=args.link_key)
    system_ids = sorted({system.system_id for system in heard})
    if args.sysid is not None:
        system_ids = [k for k in system_ids if k == args.sysid]
    if not system_ids:
        which = "no vehicle" if args.sysid is None else f"no vehicle of system {args.sysid}"
        raise GcsConnectionError(f"{which} heard on {args.connect} in {args.listen:g} s")
    rows = []
    for system_id in system_ids:
        with connect(args, system_id) as vehicle:
            telemetry = first_position(vehicle)
            try:
                active: ActiveFaults | None = vehicle.faults.wait_active(
                    lambda _: True, timeout_s=min(args.timeout, FAULTS_WAIT_S)
                )
            except GcsTimeoutError:
                active = None  # an autopilot that sends no "FAULTS" array
            telemetry = vehicle.telemetry.latest()
        if args.json:
            rows.append(status_json(system_id, telemetry, active))
            print(status_line(system_id, telemetry, active), file=err)
        else:
            print(status_line(system_id, telemetry, active), file=out, flush=True)
    if args.json:
        print_json(rows, out)
