"""Swarm homes on a line (``firmware_sim.core.formation``): bearings clockwise from North in
the NWU world frame, with signs a person can check on a map, and the text form's errors."""

import math

import numpy as np
import pytest

from firmware_sim.core.errors import ConfigError
from firmware_sim.core.formation import offset_line, parse_offset_line

pytestmark = pytest.mark.unit


def test_bearing_zero_lines_up_to_the_north_along_plus_x() -> None:
    offsets = offset_line(3, 0.0, 5.0)
    assert offsets.shape == (3, 3), f"shape {offsets.shape}, expected (3, 3)"
    assert np.allclose(offsets, [[0, 0, 0], [5, 0, 0], [10, 0, 0]], atol=1e-12), offsets


def test_bearing_ninety_lines_up_to_the_east_along_minus_y() -> None:
    # NWU: y points West, so East, a bearing of 90 degrees, is −y.
    offsets = offset_line(3, 90.0, 4.0)
    assert np.allclose(offsets, [[0, 0, 0], [0, -4, 0], [0, -8, 0]], atol=1e-12), offsets


def test_bearing_two_seventy_is_west_and_one_eighty_is_south() -> None:
    assert np.allclose(offset_line(2, 270.0, 3.0)[1], [0.0, 3.0, 0.0], atol=1e-12)
    assert np.allclose(offset_line(2, 180.0, 3.0)[1], [-3.0, 0.0, 0.0], atol=1e-12)


def test_north_east_is_half_north_half_east_at_the_spacing() -> None:
    second = offset_line(2, 45.0, 2.0)[1]
    half = 2.0 / math.sqrt(2.0)
    assert np.allclose(second, [half, -half, 0.0], atol=1e-12), second
    assert math.isclose(float(np.linalg.norm(second)), 2.0), "the spacing is the distance"


def test_zero_vehicles_and_zero_spacing() -> None:
    assert offset_line(0, 10.0, 5.0).shape == (0, 3)
    assert not offset_line(4, 33.0, 0.0).any(), "zero spacing puts every vehicle at the base"


def test_parse_offset_line_reads_bearing_and_metres() -> None:
    assert parse_offset_line("90,5") == (90.0, 5.0)
    assert parse_offset_line("-45.5,0") == (-45.5, 0.0)


@pytest.mark.parametrize("text", ["90", "90,5,1", "north,5", "90,-1", "nan,5", "90,inf", ""])
def test_parse_offset_line_refuses_naming_the_text(text: str) -> None:
    with pytest.raises(ValueError) as caught:
        parse_offset_line(text)
    assert isinstance(caught.value, ConfigError)
    assert repr(text) in str(caught.value), f"{text!r} not named in: {caught.value}"
