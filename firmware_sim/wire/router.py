"""A zenoh router of our own, and the configurations of a fleet whose processes are its clients.

    python -m firmware_sim.wire.router configs FOLDER --vehicle 1 --vehicle 2
    python -m firmware_sim.wire.router run --zenoh-config FOLDER/router.json5 \\
        --listen tls/0.0.0.0:7447

Across hosts, every process (each vehicle's firmware and plant) can be a zenoh *client* of one
router instead of a peer of the others: each host opens one link, to the router, whatever the
number of vehicles, and the router is the one place where access control is enforced.

*Why a router of ours rather than zenohd.* The router is zenoh's own, the same code as
``zenohd`` (a zenoh session in router mode: routing, TLS, access control are the same Rust
code, configured by the same JSON5 reference), run in process by the eclipse-zenoh wheel the
project already installs. ``zenohd`` is a separate binary that a Python install does not bring
(no wheel ships it), so it would be one more thing to download, build or package per host;
this one runs wherever ``firmware-sim`` runs, with the same config checks (``security``) and
the same transport tuning (``transport.TransportTuning``) as the clients, which a router with
other tuning would silently lose (a mismatched link falls back to zenoh's defaults). A
``zenohd`` of the same zenoh version takes the same ``router.json5`` unchanged.

*Access control on the router.* zenoh applies a router's ``access_control`` to each of its
links (faces): ``ingress`` is what a client sends the router, ``egress`` what the router sends
a client, and subjects match the client's certificate common name (mutual TLS). A sample from
vehicle 1's firmware to its plant crosses the router as an ingress on the firmware's face and
an egress on the plant's face, so the router's rules for each face are exactly the rules the
plant and the firmware apply to each other when they are peers (``config/zenoh/*-1.json5``):
``vehicle_rules`` writes them once per vehicle. A plant process hosting every vehicle
(``plant-sim --vehicles N``) has one certificate, ``fcsim-plant-world``, given the plant rules
of every vehicle of the file. A client with another certificate of the CA
(another vehicle's firmware, a ground tool) is linked but matches no policy, and is denied by
default: it can neither send to a vehicle's keys nor hear them. The clients themselves carry
no access control: their only link is to the router, whose certificate they check.

Must not import: anything of the project but ``firmware_sim.wire``; numpy is not needed.
"""

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any, Final

from firmware_sim.wire import certs, keys, transport
from firmware_sim.wire.errors import WireConfigError

ROUTER_NAME: Final = "fcsim-router"
"""The common name of the router's certificate."""
WORLD_PLANT_NAME: Final = "fcsim-plant-world"
"""The common name of a plant process that hosts every vehicle (``plant-sim --vehicles N``):
one process, one certificate, the plant of each vehicle of the router's configuration."""
DEFAULT_LISTEN: Final = "tls/0.0.0.0:7447"
"""Where the router listens unless told: every interface, zenoh's port, TLS."""
CERTS_FOLDER: Final = "certs"
"""Where the written configurations look for their certificates, relative to themselves."""

FIRMWARE_SENDS: Final = ("put", "query", "declare_subscriber")
"""What a firmware sends toward its plant: motor commands, queries (info, fault schedule,
reset), its subscription to the state (as in ``config/zenoh/plant-1.json5``, rule from-fc)."""
PLANT_SENDS: Final = ("put", "reply", "declare_subscriber", "declare_queryable")
"""What a plant sends toward its firmware: its state, answers, and the declarations of its
motor subscriber and queryables (``config/zenoh/firmware-1.json5``, rule from-plant)."""


def vehicle_keys(vehicle: str) -> list[str]:
    """Every key of the firmware <-> plant contract of ``vehicle``."""
    return [
        build(vehicle)
        for build in (
            keys.motors_key, keys.fault_key, keys.reset_key, keys.info_key, keys.state_key
        )
    ]  # fmt: skip


def vehicle_rules(vehicle: str) -> dict[str, list[dict[str, Any]]]:
    """The access-control rules, subjects and policies of ``vehicle`` on a router between its
    firmware (CN ``fcsim-fc-<vehicle>``) and its plant (``fcsim-plant-<vehicle>``)."""
    contract = vehicle_keys(vehicle)
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role, name, sends, receives in (
        ("fc", certs.firmware_name(vehicle), FIRMWARE_SENDS, PLANT_SENDS),
        ("plant", certs.plant_name(vehicle), PLANT_SENDS, FIRMWARE_SENDS),
    ):
        subject = f"{role}-{vehicle}"
        for flow, messages in (("ingress", sends), ("egress", receives)):
            rules.append(
                {
                    "id": f"{flow}-{subject}",
                    "permission": "allow",
                    "flows": [flow],
                    "messages": list(messages),
                    "key_exprs": contract,
                }
            )
        subjects.append({"id": subject, "cert_common_names": [name]})
        policies.append(
            {"rules": [f"ingress-{subject}", f"egress-{subject}"], "subjects": [subject]}
        )
    return {"rules": rules, "subjects": subjects, "policies": policies}


def access_control(vehicles: Sequence[str]) -> dict[str, Any]:
    """The router's ``access_control``: deny by default, allow each vehicle's exchange."""
    if not vehicles:
        raise WireConfigError("the router's access control needs at least one --vehicle")
    # An instance asks which vehicles the plants host (``fcsim/v1/*/plant/info``) before it
    # flies; a query wider than its own keys needs a rule of its own. The answers stay
    # filtered: each plant answers on its own vehicle's key, which reaches only that
    # vehicle's firmware (egress-fc-<v>).
    discovery = [keys.all_vehicles_key(keys.Topic.INFO)]
    merged: dict[str, list[dict[str, Any]]] = {
        "rules": [
            {"id": f"{flow}-discovery", "permission": "allow", "flows": [flow],
             "messages": ["query"], "key_exprs": discovery}
            for flow in ("ingress", "egress")
        ],
        "subjects": [],
        "policies": [],
    }  # fmt: skip
    world_rules: list[str] = ["egress-discovery"]
    for vehicle in dict.fromkeys(vehicles):
        for part, entries in vehicle_rules(keys.validate_vehicle_id(vehicle)).items():
            merged[part].extend(entries)
        world_rules += [f"ingress-plant-{vehicle}", f"egress-plant-{vehicle}"]
    for policy in merged["policies"]:
        (subject,) = policy["subjects"]
        policy["rules"].append("ingress-discovery" if subject.startswith("fc-") else
                               "egress-discovery")  # fmt: skip
    # A world plant may be the plant of every vehicle: the same rules as each one's plant.
    merged["subjects"].append({"id": "plant-world", "cert_common_names": [WORLD_PLANT_NAME]})
    merged["policies"].append({"rules": world_rules, "subjects": ["plant-world"]})
    return {"enabled": True, "default_permission": "deny", **merged}


def tls(name: str, certificates: str = CERTS_FOLDER) -> dict[str, Any]:
    """Mutual TLS presenting certificate ``name`` of the CA in ``certificates``, TLS only."""
    return {
        "protocols": ["tls"],
        "tls": {
            "root_ca_certificate": f"{certificates}/{certs.CA_NAME}.pem",
            "listen_private_key": f"{certificates}/{name}.key",
            "listen_certificate": f"{certificates}/{name}.pem",
            "connect_private_key": f"{certificates}/{name}.key",
            "connect_certificate": f"{certificates}/{name}.pem",
            "enable_mtls": True,
            "verify_name_on_connect": True,
        },
    }


def router_config(vehicles: Sequence[str], certificates: str = CERTS_FOLDER) -> dict[str, Any]:
    """The router's configuration: router mode, mutual TLS as ``fcsim-router``, access
    control for ``vehicles``. Endpoints come from the command line."""
    return {
        "mode": "router",
        "transport": {"link": tls(ROUTER_NAME, certificates)},
        "access_control": access_control(vehicles),
    }


def client_config(name: str, certificates: str = CERTS_FOLDER) -> dict[str, Any]:
    """A client of the router presenting certificate ``name``: client mode, mutual TLS."""
    return {"mode": "client", "transport": {"link": tls(name, certificates)}}


def _write(path: Path, what: str, config: dict[str, Any]) -> Path:
    header = (
        f"// zenoh configuration of {what}, written by python -m firmware_sim.wire.router "
        "configs\n// (docs/across-hosts.md). File names are relative to this file's folder; "
        "endpoints come\n// from the command line.\n"
    )
    path.write_text(header + json.dumps(config, indent=2) + "\n")
    return path


def write_configs(folder: Path, vehicles: Sequence[str]) -> list[Path]:
    """``router.json5``, each vehicle's ``firmware-<v>-client.json5`` and
    ``plant-<v>-client.json5``, and ``plant-world-client.json5`` (one plant process for all)
    in ``folder`` (certificates expected in ``folder/certs``)."""
    folder.mkdir(parents=True, exist_ok=True)
    written = [
        _write(folder / "router.json5", "the zenoh router", router_config(vehicles)),
        _write(folder / "plant-world-client.json5", "a plant of every vehicle (plant-sim "
               "--vehicles N), a client of the router", client_config(WORLD_PLANT_NAME)),
    ]  # fmt: skip
    for vehicle in dict.fromkeys(vehicles):
        for role, name in (
            ("firmware", certs.firmware_name(vehicle)),
            ("plant", certs.plant_name(vehicle)),
        ):
            path = folder / f"{role}-{vehicle}-client.json5"
            written.append(_write(path, f"vehicle {vehicle}'s {role}, a client of the router",
                                  client_config(name)))  # fmt: skip
    return written


def run(listen: Sequence[str], config_file: str | None, stop: threading.Event) -> None:
    """Serve as a router on ``listen`` until ``stop`` is set. Raises WireConfigError."""
    config = transport.build_config(listen, (), config_file, mode="router")
    session = transport.open_config(config, config_file)
    try:
        print(f"router listening on {', '.join(transport.endpoints(config)[0])}", flush=True)
        stop.wait()
    finally:
        transport.close_session(session)


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m firmware_sim.wire.router``."""
    parser = argparse.ArgumentParser(
        prog="python -m firmware_sim.wire.router",
        description="A zenoh router for firmware-sim and plant-sim clients, and their configs.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    serve = commands.add_parser("run", help="run the router until Ctrl-C or SIGTERM")
    serve.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN})",
    )
    serve.add_argument("--zenoh-config", default=None, help="the router's JSON5 config file")
    configs = commands.add_parser(
        "configs", help="write router.json5 and every vehicle's client configs into FOLDER"
    )
    configs.add_argument("folder", type=Path, help="where to write (certificates in FOLDER/certs)")
    configs.add_argument(
        "--vehicle", action="append", required=True, help="vehicle id (repeatable)"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Exit status 0, or 2 with the reason for a bad option or configuration."""
    arguments = build_parser().parse_args(argv)
    try:
        if arguments.command == "configs":
            for vehicle in arguments.vehicle:
                keys.validate_vehicle_id(vehicle)
            for path in write_configs(arguments.folder, arguments.vehicle):
                print(path)
            return 0
        stop = threading.Event()

        def handle(signum: int, frame: FrameType | None) -> None:
            stop.set()

        signal.signal(signal.SIGTERM, handle)
        signal.signal(signal.SIGINT, handle)
        run(arguments.listen or [DEFAULT_LISTEN], arguments.zenoh_config, stop)
    except (WireConfigError, ValueError) as error:
        print(f"router: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
