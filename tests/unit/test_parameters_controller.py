"""Parameter values ↔ controller gains, and the shipped gain sets of Tables 2 and 6."""

from dataclasses import replace
from pathlib import Path

import pytest

from firmware_sim.core.errors import ConfigError
from firmware_sim.core.gains import (
    TABLE2_CASCADED,
    TABLE2_REGULAR,
    TABLE6_REGULAR,
    PositionGains,
    preset,
)
from firmware_sim.parameters.controller import controller_gains, parameter_values
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.errors import ParameterRangeError
from firmware_sim.parameters.parm import read_parm, validate_parm
from firmware_sim.parameters.reference import PARAMS_DIR, PRESET_FILES
from firmware_sim.parameters.store import ParameterStore

pytestmark = pytest.mark.unit


def _load(path: Path) -> ParameterStore:
    store = ParameterStore(PARAMETERS, None)
    for entry in read_parm(path):
        store.set(entry.name, entry.value)
    return store


def test_gains_of_the_default_snapshot_equal_the_table2_cascaded_preset():
    gains = controller_gains(ParameterStore(PARAMETERS, None).snapshot())
    assert gains == preset("table2", "cascaded"), f"{gains} != table2 cascaded"
    assert gains.to_vector().tolist() == preset("table2", "cascaded").to_vector().tolist()


def test_smc_type_and_antiwindup_select_the_controller_and_the_switch():
    store = ParameterStore(PARAMETERS, None)
    store.set("SMC_TYPE", 0)
    store.set("SMC_ANTIWINDUP", 0)
    gains = controller_gains(store.snapshot())
    assert gains.controller == "regular" and gains.anti_windup is False
    assert gains.regular == TABLE2_REGULAR and gains.cascaded == TABLE2_CASCADED


def test_position_parameters_map_onto_x_y_and_z():
    store = ParameterStore(PARAMETERS, None)
    for name, value in (("POS_XY_P", 1.5), ("POS_XY_D", 2.5), ("POS_Z_P", 4.0)):
        store.set(name, value)
    store.set("POS_Z_D", 5.0)
    store.set("ATT_TILT_MAX", 0.2)
    position = controller_gains(store.snapshot()).position
    assert position == PositionGains(kp=(1.5, 1.5, 4.0), kd=(2.5, 2.5, 5.0), tilt_max=0.2)


def test_a_missing_or_bad_value_is_refused():
    values = dict(ParameterStore(PARAMETERS, None).snapshot())
    del values["SMC_Z_C"]
    with pytest.raises(ConfigError, match="SMC_Z_C, which is missing"):
        controller_gains(values)
    values["SMC_Z_C"] = 1000.0
    with pytest.raises(ParameterRangeError, match="above maximum 100"):
        controller_gains(values)


@pytest.mark.parametrize("table", ["table2", "table6"])
@pytest.mark.parametrize("controller", ["regular", "cascaded"])
def test_parameter_values_round_trip_through_a_store(table: str, controller: str):
    gains = preset(table, controller)
    store = ParameterStore(PARAMETERS, None)
    for name, value in parameter_values(gains).items():
        store.set(name, value)
    assert controller_gains(store.snapshot()) == gains


def test_parameter_values_refuses_what_the_parameters_cannot_hold():
    uneven = replace(preset("table2"), position=PositionGains(kp=(2.0, 1.0, 2.0)))
    with pytest.raises(ConfigError, match="differs between x"):
        parameter_values(uneven)
    too_large = replace(TABLE2_REGULAR, k=(600.0, 1.0, 1.0, 1.0))
    with pytest.raises(ParameterRangeError, match="SMC_Z_K = 600 rejected"):
        parameter_values(replace(preset("table2"), regular=too_large))


def test_loading_table6_regular_parm_gives_the_table6_regular_preset():
    store = _load(PARAMS_DIR / "table6-regular.parm")
    gains = controller_gains(store.snapshot())
    assert gains.controller == "regular" and gains.regular == TABLE6_REGULAR
    # The file sets only the regular SMC: the cascaded gains keep their (Table 2) defaults.
    assert gains == replace(preset("table6", "regular"), cascaded=TABLE2_CASCADED)


@pytest.mark.parametrize("item", PRESET_FILES, ids=lambda item: item.file_name)
def test_every_shipped_set_is_valid_and_gives_its_preset(item):
    path = PARAMS_DIR / item.file_name
    assert validate_parm(path, PARAMETERS) == []
    gains = controller_gains(_load(path).snapshot())
    expected = preset(item.preset, item.controller)
    assert gains.controller == item.controller
    assert getattr(gains, item.controller) == getattr(expected, item.controller)
    assert read_parm(path)[0].name == "SMC_TYPE"
