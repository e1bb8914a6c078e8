"""Parameter declarations: the naming and range rules, the registry, and the paper's defaults."""

import math
import re

import numpy as np
import pytest

from firmware_sim.core.gains import TABLE2_CASCADED, TABLE2_REGULAR, PositionGains
from firmware_sim.parameters.definitions import (
    CASCADED_NAMES,
    GROUP_TITLES,
    PARAMETERS,
    REGULAR_NAMES,
)
from firmware_sim.parameters.errors import (
    ParameterRangeError,
    ParamSpecError,
    UnknownParameterError,
)
from firmware_sim.parameters.spec import INTEGER_RANGES, ParamSpec, ParamType, Registry

pytestmark = pytest.mark.unit

NAME_RULE = re.compile(r"^[A-Z][A-Z0-9_]*$")
EXPECTED_COUNT = 86
"""2 selectors + 12 regular + 16 cascaded + 5 position + 2 rates + 1 sysid + 3 home + 6 nav
+ 3 failsafe + 17 fault + 1 seed + 4 sensor noise + 1 mission capacity + 3 log + 10 fault
tolerance (FTC_MODE and the estimator's and relaxed hover's 9)."""


def test_mav_param_type_numbers():
    assert (ParamType.INT8.value, ParamType.INT32.value, ParamType.REAL32.value) == (2, 6, 9)


def test_every_name_obeys_the_rules_and_is_unique():
    names = [spec.name for spec in PARAMETERS]
    for name in names:
        assert len(name) <= 16, f"{name}: {len(name)} characters, limit 16"
        assert NAME_RULE.fullmatch(name), f"{name} does not match {NAME_RULE.pattern}"
    duplicates = sorted({name for name in names if names.count(name) > 1})
    assert not duplicates, f"declared more than once: {duplicates}"


def test_parameter_count():
    assert len(PARAMETERS) == EXPECTED_COUNT, (
        f"{len(PARAMETERS)} parameters declared, expected {EXPECTED_COUNT}"
    )


def test_every_spec_has_a_known_group_a_sentence_and_a_default_within_its_limits():
    for spec in PARAMETERS:
        assert spec.group in GROUP_TITLES, f"{spec.name}: group {spec.group} has no title"
        assert spec.description.endswith("."), f"{spec.name}: description is not a sentence"
        assert spec.minimum <= spec.default <= spec.maximum, (
            f"{spec.name}: default {spec.default} outside [{spec.minimum}, {spec.maximum}]"
        )
        if spec.type.is_integer:
            low, high = INTEGER_RANGES[spec.type]
            assert all(isinstance(v, int) for v in (spec.default, spec.minimum, spec.maximum))
            assert low <= spec.minimum and spec.maximum <= high, f"{spec.name}: type range"
        else:
            assert all(
                math.isfinite(float(np.float32(v)))
                for v in (spec.default, spec.minimum, spec.maximum)
            ), f"{spec.name}: a REAL32 limit is not a finite float32"
    used = set(PARAMETERS.groups)
    assert used == set(GROUP_TITLES), f"groups without parameters: {set(GROUP_TITLES) - used}"


def test_defaults_equal_table2_and_the_position_loop_of_section_5_1():
    for field, names in REGULAR_NAMES.items():
        expected = getattr(TABLE2_REGULAR, field)
        measured = tuple(PARAMETERS.spec(name).default for name in names)
        assert measured == expected, f"regular {field}: declared {measured}, Table 2 {expected}"
    for field, names in CASCADED_NAMES.items():
        expected = getattr(TABLE2_CASCADED, field)
        measured = tuple(PARAMETERS.spec(name).default for name in names)
        assert measured == expected, f"cascaded {field}: declared {measured}, Table 2 {expected}"
    assert TABLE2_REGULAR.ki == (2.0, 2.0, 2.0, 2.0)
    position = PositionGains()
    assert PARAMETERS.spec("POS_XY_P").default == position.kp[0] == 2.0
    assert PARAMETERS.spec("POS_XY_D").default == position.kd[0] == 3.0
    assert PARAMETERS.spec("POS_Z_P").default == position.kp[2]
    assert PARAMETERS.spec("POS_Z_D").default == position.kd[2]
    assert PARAMETERS.spec("ATT_TILT_MAX").default == position.tilt_max == 0.31
    assert PARAMETERS.spec("SMC_TYPE").values == {0: "regular", 1: "cascaded"}
    assert PARAMETERS.spec("SMC_TYPE").default == 1


@pytest.mark.parametrize(
    ("name", "kind", "default", "minimum", "maximum", "reboot"),
    [
        ("LOOP_RATE_HZ", ParamType.INT32, 400, 50, 2000, True),
        ("SIM_RATE_HZ", ParamType.INT32, 1200, 100, 10000, True),
        ("SYSID_THISMAV", ParamType.INT32, 1, 1, 255, True),
        ("FS_GCS_ENABLE", ParamType.INT8, 1, 0, 2, False),
        ("SIM_ENGINE_FAIL", ParamType.INT32, 0, 0, 3, False),
        ("SIM_ENGINE_MUL", ParamType.REAL32, 1.0, 0.0, 1.0, False),
        ("FLT_START", ParamType.REAL32, -1.0, -1.0, 100000.0, False),
        ("SIM_SEED", ParamType.INT32, 0, 0, 2**31 - 1, False),
        ("HOME_ALT", ParamType.REAL32, 488.0, -500.0, 9000.0, False),
    ],
)
def test_selected_declarations(name, kind, default, minimum, maximum, reboot):
    spec = PARAMETERS.spec(name)
    assert (spec.type, spec.default, spec.minimum, spec.maximum, spec.reboot_required) == (
        kind,
        default,
        minimum,
        maximum,
        reboot,
    )


def test_registry_lookup_by_name_and_index_agree():
    for index, spec in enumerate(PARAMETERS):
        assert PARAMETERS.at(index) is spec
        assert PARAMETERS.index_of(spec.name) == index
    with pytest.raises(UnknownParameterError, match="NOPE"):
        PARAMETERS.index_of("NOPE")
    with pytest.raises(UnknownParameterError, match=f"0 to {len(PARAMETERS) - 1}"):
        PARAMETERS.at(len(PARAMETERS))
    with pytest.raises(UnknownParameterError):
        PARAMETERS.at(-1)


def _spec(**changes: object) -> ParamSpec:
    fields: dict[str, object] = {
        "name": "TEST_P",
        "type": ParamType.REAL32,
        "default": 1.0,
        "minimum": 0.0,
        "maximum": 2.0,
        "units": "",
        "group": "TEST",
        "description": "A test parameter.",
    }
    fields.update(changes)
    return ParamSpec(**fields)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"name": "A" * 17}, "17 characters, more than 16"),
        ({"name": "lower"}, "does not match"),
        ({"name": "1ABC"}, "does not match"),
        ({"name": "A-B"}, "does not match"),
        ({"default": 3.0}, "outside"),
        ({"minimum": 3.0, "maximum": 2.0, "default": 2.5}, "above maximum"),
        ({"maximum": math.inf}, "not finite"),
        ({"default": math.nan}, "not finite"),
        ({"maximum": 1e39}, "not representable as REAL32"),
        ({"type": ParamType.INT8, "default": 1.5}, "not an integer"),
        ({"type": ParamType.INT8, "default": 1, "minimum": 0, "maximum": 200}, "INT8 range"),
        ({"type": ParamType.INT32, "default": 1, "minimum": 0, "maximum": 2**31}, "INT32"),
        ({"values": {0: "a"}}, "integer type"),
        ({"type": ParamType.INT8, "default": 1, "values": {0: "a", 5: "b"}}, "outside"),
        ({"type": ParamType.INT8, "default": 1, "values": {0: "a"}}, "default 1 has no label"),
        ({"description": " "}, "description is empty"),
        ({"default": True}, "not a number"),
    ],
)
def test_a_bad_declaration_is_refused_with_the_rule_it_breaks(changes, message):
    with pytest.raises(ParamSpecError, match=re.escape(message)):
        _spec(**changes)


def test_a_registry_refuses_a_duplicate_name():
    with pytest.raises(ParamSpecError, match="TEST_P declared twice"):
        Registry([_spec(), _spec()])


def test_integer_limits_are_normalised_to_int_and_real_ones_to_float():
    spec = _spec(type=ParamType.INT32, default=2.0, minimum=0.0, maximum=10.0)
    assert (type(spec.default), type(spec.minimum), type(spec.maximum)) == (int, int, int)
    real = _spec(default=1, minimum=0, maximum=2)
    assert (type(real.default), type(real.minimum), type(real.maximum)) == (float, float, float)


def test_coerce_accepts_the_declared_limits_of_a_real32_exactly():
    spec = PARAMETERS.spec("SMC_Z_C")  # minimum 0.01, which float32 rounds down
    assert spec.coerce(0.01) == float(np.float32(0.01))
    assert spec.coerce(100.0) == 100.0
    with pytest.raises(ParameterRangeError, match=re.escape("below minimum 0.01")):
        spec.coerce(0.0099)


def test_specs_are_hashable_even_with_value_labels():
    assert len(set(PARAMETERS)) == len(PARAMETERS)
