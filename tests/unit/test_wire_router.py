"""The router's configurations (``firmware_sim.wire.router``) and client mode in
``transport.build_config``: the router's access control is, per vehicle, the rules the shipped
peer files apply to each other; a client listens nowhere and needs its router's endpoint.

No session is opened here: ``build_config`` only builds and checks.
"""

import json
from pathlib import Path
from typing import Any

import pytest
import zenoh

from firmware_sim.wire import certs, router, security
from firmware_sim.wire.errors import WireConfigError
from firmware_sim.wire.transport import CLIENT_CONNECT_TIMEOUT_MS, build_config, endpoints
from tests.support import transport_settings

SHIPPED = Path(__file__).resolve().parents[2] / "config" / "zenoh"
ROUTER = ["tls/127.0.0.1:7447"]


def shipped_rules(name: str) -> dict[str, dict[str, Any]]:
    config = zenoh.Config.from_file(str(SHIPPED / name))  # rules only: no certificates here
    rules = security.config_value(config, security.ACCESS_CONTROL)["rules"]
    return {rule["id"]: rule for rule in rules}


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fleet")
    certs.make_all(folder / "certs", ["1", "2"], [router.ROUTER_NAME])
    router.write_configs(folder, ["1", "2"])
    return folder


def test_the_routers_rules_for_each_face_are_the_shipped_peer_rules(fleet: Path) -> None:
    firmware, plant = shipped_rules("firmware-1.json5"), shipped_rules("plant-1.json5")
    ours = {rule["id"]: rule for rule in router.access_control(["1"])["rules"]}
    # The firmware's face: what the plant takes from the firmware and sends it; the plant's
    # face: what the firmware takes from the plant and sends it.
    for mine, theirs in (
        ("ingress-fc-1", plant["from-fc-1"]),
        ("egress-fc-1", plant["to-fc-1"]),
        ("ingress-plant-1", firmware["from-plant-1"]),
        ("egress-plant-1", firmware["to-plant-1"]),
        # An instance's query on every vehicle's plant info: from the firmware, to the plant.
        ("ingress-discovery", plant["asked-hosted"]),
        ("egress-discovery", firmware["ask-hosted"]),
    ):
        for field in ("flows", "messages"):
            assert ours[mine][field] == theirs[field], f"{mine} {field}"
        assert sorted(ours[mine]["key_exprs"]) == sorted(theirs["key_exprs"]), mine


def test_the_written_router_config_passes_and_names_every_vehicles_two_identities(
    fleet: Path,
) -> None:
    config = build_config(ROUTER, (), str(fleet / "router.json5"))
    assert security.config_value(config, "mode") == "router"
    acl = security.config_value(config, security.ACCESS_CONTROL)
    names = sorted(name for subject in acl["subjects"] for name in subject["cert_common_names"])
    assert names == [
        "fcsim-fc-1", "fcsim-fc-2", "fcsim-plant-1", "fcsim-plant-2", "fcsim-plant-world"
    ]  # fmt: skip
    (world,) = [p for p in acl["policies"] if p["subjects"] == ["plant-world"]]
    assert world["rules"] == ["egress-discovery", "ingress-plant-1", "egress-plant-1",
                              "ingress-plant-2", "egress-plant-2"]  # fmt: skip
    rules = {rule["id"]: rule for rule in acl["rules"]}
    assert rules["ingress-fc-2"]["key_exprs"][0] == "fcsim/v1/2/fc/motors"
    assert all("fcsim/v1/1/" in key for key in rules["egress-plant-1"]["key_exprs"])


def test_a_client_listens_nowhere_by_default_waits_for_its_router_and_needs_its_endpoint(
    fleet: Path,
) -> None:
    file = str(fleet / "firmware-1-client.json5")
    config = build_config((), ROUTER, file, default_listen=["tls/127.0.0.1:0"], vehicle="1")
    assert endpoints(config) == ([], ROUTER)
    assert security.config_value(config, "connect/timeout_ms") == CLIENT_CONNECT_TIMEOUT_MS
    with pytest.raises(WireConfigError, match="mode client: no connect endpoint"):
        build_config((), (), file)


def test_a_router_and_its_clients_take_the_queued_transport_whatever_they_ask(
    fleet: Path,
) -> None:
    # Both ends of a link must ask for the same: a lowlatency router's queued clients stayed
    # lost after a router restart (tests/e2e/test_across_hosts.py), and a router is joined by
    # every client, the case of QUEUED_TUNING.
    client = build_config((), ROUTER, str(fleet / "firmware-1-client.json5"), vehicle="1")
    routing = build_config(["tcp/127.0.0.1:0"], (), None, mode="router")
    peer = build_config(["tcp/127.0.0.1:0"], (), None)
    settings = [transport_settings(config) for config in (client, routing, peer)]
    assert settings == [[False, True], [False, True], [True, False]], settings


def test_a_mode_that_zenoh_has_not_is_refused_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "bad.json5"
    path.write_text(json.dumps({"mode": "clinet"}))
    with pytest.raises(WireConfigError, match="unknown variant `clinet`, expected one of"):
        build_config((), ["tcp/127.0.0.1:7447"], str(path))


def test_configs_need_a_vehicle_and_refuse_a_bad_id(tmp_path: Path) -> None:
    with pytest.raises(WireConfigError, match="at least one --vehicle"):
        router.access_control([])
    assert router.main(["configs", str(tmp_path), "--vehicle", "bad id"]) == 2


def test_a_plant_child_of_a_client_connects_to_its_router(fleet: Path) -> None:
    from firmware_sim.autopilot.main import _plant_connect

    file = str(fleet / "firmware-1-client.json5")
    assert _plant_connect(build_config((), ROUTER, file, vehicle="1")) == ROUTER
