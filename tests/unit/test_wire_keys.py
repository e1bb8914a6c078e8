"""zenoh key builders, the QoS table and the session config (no socket is opened here)."""

import json
from pathlib import Path

import pytest
import zenoh

from firmware_sim.wire.errors import WireConfigError
from firmware_sim.wire.keys import (
    Producer,
    Topic,
    all_vehicles_key,
    fault_key,
    info_key,
    motors_key,
    parse_key,
    state_key,
    topic_key,
    validate_vehicle_id,
)
from firmware_sim.wire.qos import QOS_TABLE, publisher_options
from firmware_sim.wire.transport import DEFAULT_LISTEN, TransportTuning, build_config

pytestmark = pytest.mark.unit


def test_key_builders_spell_the_documented_keys():
    assert motors_key("v1") == "fcsim/v1/v1/fc/motors"
    assert fault_key("v1") == "fcsim/v1/v1/fc/fault"
    assert state_key("quad_07-b") == "fcsim/v1/quad_07-b/plant/state"
    assert info_key("A") == "fcsim/v1/A/plant/info"
    assert all_vehicles_key(Topic.INFO) == "fcsim/v1/*/plant/info"


def test_every_topic_has_one_producer_and_round_trips_through_parse_key():
    assert {topic.producer for topic in Topic} == {Producer.FIRMWARE, Producer.PLANT}
    for topic in Topic:
        assert parse_key(topic_key("v9", topic)) == ("v9", topic)


@pytest.mark.parametrize(
    "vehicle", ["", "a" * 33, "with space", "slash/inside", "star*", "dollar$", "é", "a\n"]
)
def test_a_bad_vehicle_id_raises_value_error_naming_it(vehicle: str):
    with pytest.raises(ValueError) as info:
        motors_key(vehicle)
    assert repr(vehicle) in str(info.value)


def test_a_valid_vehicle_id_of_the_longest_length_is_accepted():
    assert validate_vehicle_id("Z" * 32) == "Z" * 32


def test_a_non_string_vehicle_id_is_refused():
    with pytest.raises(ValueError, match="invalid vehicle id 7"):
        state_key(7)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "key", ["fcsim/v2/v1/fc/motors", "fcsim/v1/v1/plant/motors", "fcsim/v1/v1/fc", "x"]
)
def test_parse_key_refuses_keys_outside_the_contract(key: str):
    with pytest.raises(ValueError, match="is not a key of the contract"):
        parse_key(key)


def test_qos_table_has_a_row_per_topic_and_the_documented_policy():
    assert set(QOS_TABLE) == set(Topic)
    for topic in (Topic.MOTORS, Topic.STATE):
        lockstep = publisher_options(topic, lockstep=True)
        assert lockstep == {
            "reliability": zenoh.Reliability.RELIABLE,
            "priority": zenoh.Priority.REAL_TIME,
            "express": True,
            "congestion_control": zenoh.CongestionControl.BLOCK,
        }
        realtime = publisher_options(topic, lockstep=False)
        assert realtime["congestion_control"] == zenoh.CongestionControl.DROP
    for lockstep_mode in (True, False):
        fault = publisher_options(Topic.FAULT, lockstep=lockstep_mode)
        assert fault["congestion_control"] == zenoh.CongestionControl.BLOCK


def config_json(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


def test_default_config_is_peer_on_loopback_without_multicast():
    config = build_config()
    assert config_json(config, "mode") == "peer"
    assert config_json(config, "scouting/multicast/enabled") is False
    assert config_json(config, "scouting/gossip/enabled") is True
    assert config_json(config, "listen/endpoints") == list(DEFAULT_LISTEN)
    assert config_json(config, "connect/endpoints") == []
    assert config_json(config, "transport/unicast/lowlatency") is True
    assert config_json(config, "transport/unicast/qos/enabled") is False


def test_explicit_endpoints_are_used_and_tuning_can_restore_zenoh_transport():
    config = build_config(
        ["tcp/127.0.0.1:7001"],
        ["tcp/127.0.0.1:7002"],
        tuning=TransportTuning(lowlatency=False, qos=True, runtime=None),
    )
    assert config_json(config, "listen/endpoints") == ["tcp/127.0.0.1:7001"]
    assert config_json(config, "connect/endpoints") == ["tcp/127.0.0.1:7002"]
    assert config_json(config, "transport/unicast/lowlatency") is False
    assert config_json(config, "transport/unicast/qos/enabled") is True


def test_config_file_is_loaded_listen_overridden_connect_added(tmp_path: Path):
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "{ mode: 'client', scouting: { multicast: { enabled: true } },"
        "  listen: { endpoints: ['tcp/127.0.0.1:7100'] },"
        "  connect: { endpoints: ['tcp/127.0.0.1:7447'] } }"
    )
    from_file = build_config(config_file=str(path))
    assert config_json(from_file, "mode") == "client"  # the file's choice is kept
    assert config_json(from_file, "scouting/multicast/enabled") is True
    assert config_json(from_file, "listen/endpoints") == ["tcp/127.0.0.1:7100"]

    merged = build_config(
        ["tcp/127.0.0.1:7200"], ["tcp/127.0.0.1:7300", "tcp/127.0.0.1:7447"], str(path)
    )
    assert config_json(merged, "listen/endpoints") == ["tcp/127.0.0.1:7200"]
    assert config_json(merged, "connect/endpoints") == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7300"]


def test_a_missing_or_invalid_config_file_or_endpoint_raises_wire_config_error(tmp_path: Path):
    with pytest.raises(WireConfigError, match=r"nonexistent\.json5"):
        build_config(config_file=str(tmp_path / "nonexistent.json5"))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ no_such_setting: 1 }")
    with pytest.raises(WireConfigError, match="no_such_setting"):
        build_config(config_file=str(bad))
    with pytest.raises(WireConfigError, match="nonsense"):
        build_config(listen=["nonsense"])


def test_tuning_refuses_lowlatency_with_qos():
    with pytest.raises(WireConfigError, match="lowlatency with qos"):
        TransportTuning(lowlatency=True, qos=True)
