"""Frame conversions of ``firmware_sim.mavlink.frames``: one test per conversion, each with a
sign a person can check by hand (world NWU / FLU of the paper against MAVLink NED / FRD and
latitude, longitude, altitude), round trips, and the stated flat-earth accuracy.
"""

import math

import numpy as np
import pytest

from firmware_sim.core import dynamics
from firmware_sim.core.errors import ConfigError, FcsimError
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import (
    S_PITCH,
    S_ROLL,
    S_VX,
    S_VY,
    S_VZ,
    S_YAW,
    STATE_SIZE,
    VehicleState,
)
from firmware_sim.mavlink import frames
from firmware_sim.mavlink.frames import (
    EARTH_RADIUS_M,
    FrameValueError,
    Home,
    InvalidHomeError,
    cm_s_from_m_s,
    deg_e7,
    deg_from_e7,
    frd_attitude,
    frd_rates,
    global_from_ned,
    heading_cdeg,
    m_from_mm,
    m_s_from_cm_s,
    mm_from_m,
    ned_from_global,
    ned_from_world,
    world_attitude_from_frd,
    world_from_ned,
    world_rates_from_frd,
)

pytestmark = pytest.mark.unit

MODEL = PELICAN.to_vector()
HOME = Home(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
"""The PX4/ArduPilot SITL default home (Zürich), 488 m AMSL."""
HOVER_THRUST = np.array([PELICAN.mass * PELICAN.gravity, 0.0, 0.0, 0.0])


def world_acceleration(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """(ẍ, ÿ, z̈) of eqs (1)-(3) at hover thrust and the given attitude, world NWU."""
    state = VehicleState.at_rest((0.0, 0.0, 5.0)).vector[0]
    state[S_ROLL], state[S_PITCH], state[S_YAW] = roll, pitch, yaw
    out = np.empty(STATE_SIZE)
    dynamics.derivative_one(state, HOVER_THRUST, 0.0, MODEL, out)
    return out[[S_VX, S_VY, S_VZ]]


def rotation_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body-to-world R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def euler_zyx(rotation: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of R = Rz·Ry·Rx, away from pitch ±π/2."""
    roll = math.atan2(rotation[2, 1], rotation[2, 2])
    pitch = -math.asin(rotation[2, 0])
    yaw = math.atan2(rotation[1, 0], rotation[0, 0])
    return roll, pitch, yaw


# --- positions and velocities ---------------------------------------------------------------


def test_10m_north_2m_up_is_ned_10_0_minus2_and_plus_8_98e_5_degrees_latitude() -> None:
    ned = ned_from_world([10.0, 0.0, 2.0])
    assert np.array_equal(ned, [10.0, 0.0, -2.0]), f"world (10 N, 0, 2 up) gave NED {ned}"
    lat, lon, alt = global_from_ned(HOME, ned)
    dlat = lat - HOME.lat_deg
    assert dlat == pytest.approx(8.983e-5, abs=1e-8), f"10 m north moved latitude by {dlat}°"
    assert lon == pytest.approx(HOME.lon_deg, abs=1e-15), f"due north changed longitude to {lon}"
    assert alt == pytest.approx(HOME.alt_m + 2.0, abs=1e-12), f"2 m up gave altitude {alt} m"


def test_5m_west_is_ned_east_minus5_and_a_smaller_longitude() -> None:
    ned = ned_from_world([0.0, 5.0, 0.0])  # world y is West
    assert np.array_equal(ned, [0.0, -5.0, 0.0]), f"world (0, 5 W, 0) gave NED {ned}"
    lat, lon, _ = global_from_ned(HOME, ned)
    assert lon < HOME.lon_deg, f"5 m west gave longitude {lon}, not below home {HOME.lon_deg}"
    want = -math.degrees(5.0 / (EARTH_RADIUS_M * math.cos(math.radians(HOME.lat_deg))))
    assert lon - HOME.lon_deg == pytest.approx(want, rel=1e-9), "west offset in degrees"
    assert lat == pytest.approx(HOME.lat_deg, abs=1e-15), f"due west changed latitude to {lat}"


def test_climbing_is_negative_ned_down_velocity_and_westward_is_negative_east() -> None:
    velocity = ned_from_world([1.0, 2.0, 3.0])  # 1 m/s N, 2 m/s W, 3 m/s up
    assert np.array_equal(velocity, [1.0, -2.0, -3.0]), f"NED velocity {velocity}"
    assert np.array_equal(world_from_ned([1.0, -2.0, -3.0]), [1.0, 2.0, 3.0])


def test_a_batch_of_vectors_converts_row_by_row() -> None:
    world = np.array([[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]])
    ned = ned_from_world(world)
    assert ned.shape == (2, 3)
    assert np.array_equal(ned, [[1.0, -2.0, -3.0], [-4.0, -5.0, 6.0]])
    assert np.array_equal(world_from_ned(ned), world)
    assert world[0, 1] == 2.0, "the input must not be modified"


@pytest.mark.parametrize("bad", [[1.0, 2.0], np.zeros((2, 2)), np.zeros((1, 1, 3)), 3.0])
def test_a_vector_of_the_wrong_shape_is_rejected_naming_the_shape(bad: object) -> None:
    with pytest.raises(FrameValueError, match="shape"):
        ned_from_world(bad)  # type: ignore[arg-type]


# --- attitude -------------------------------------------------------------------------------


def test_positive_paper_pitch_accelerates_forward_and_is_negative_mavlink_pitch() -> None:
    theta = 0.1
    accel = world_acceleration(pitch=theta)
    assert accel[0] > 0.5, f"θ = +0.1 at ψ = 0 should accelerate North (forward): {accel}"
    _, pitch, _ = frd_attitude(0.0, theta, 0.0)
    assert pitch == -theta, f"θ = +0.1 (nose down) gave MAVLink pitch {pitch}, expected -0.1"


def test_positive_paper_roll_accelerates_right_and_is_positive_mavlink_roll() -> None:
    phi = 0.1
    accel_ned = ned_from_world(world_acceleration(roll=phi))
    assert accel_ned[1] > 0.5, f"φ = +0.1 at ψ = 0 should accelerate East (right): {accel_ned}"
    roll, _, _ = frd_attitude(phi, 0.0, 0.0)
    assert roll == phi, f"φ = +0.1 (right wing down) gave MAVLink roll {roll}"


def test_yaw_plus_half_pi_faces_west_is_mavlink_yaw_minus_half_pi_heading_27000() -> None:
    psi = math.pi / 2
    accel = world_acceleration(pitch=0.1, yaw=psi)
    assert accel[1] > 0.5 and abs(accel[0]) < 1e-12, f"forward at ψ = π/2 is West (+y): {accel}"
    _, _, yaw = frd_attitude(0.0, 0.0, psi)
    assert yaw == pytest.approx(-math.pi / 2, abs=1e-15), f"ψ = π/2 gave MAVLink yaw {yaw}"
    assert heading_cdeg(yaw) == 27000, f"facing West is heading {heading_cdeg(yaw)} cdeg"


@pytest.mark.parametrize(
    ("psi", "cdeg"),
    [(0.0, 0), (-math.pi / 2, 9000), (math.pi, 18000), (-math.pi, 18000), (math.pi / 4, 31500)],
)
def test_heading_is_clockwise_from_north_in_centidegrees(psi: float, cdeg: int) -> None:
    _, _, yaw = frd_attitude(0.0, 0.0, psi)
    assert heading_cdeg(yaw) == cdeg, f"ψ = {psi} (yaw {yaw}) gave heading {heading_cdeg(yaw)}"


def test_heading_wraps_just_below_360_degrees_to_0_and_rejects_nan() -> None:
    assert heading_cdeg(math.radians(359.996)) == 0
    assert heading_cdeg(math.radians(-0.004)) == 0
    assert heading_cdeg(math.radians(359.99)) == 35999
    with pytest.raises(FrameValueError, match="yaw"):
        heading_cdeg(math.nan)


def test_mavlink_yaw_is_wrapped_to_minus_pi_exclusive_pi_inclusive() -> None:
    for psi in (math.pi, -math.pi, 3 * math.pi, 2 * math.pi + 0.25):
        _, _, yaw = frd_attitude(0.0, 0.0, psi)
        assert -math.pi < yaw <= math.pi, f"ψ = {psi} gave yaw {yaw} outside (-π, π]"
    assert frd_attitude(0.0, 0.0, math.pi)[2] == math.pi
    assert frd_attitude(0.0, 0.0, 2 * math.pi + 0.25)[2] == pytest.approx(-0.25, abs=1e-15)


def test_frd_angles_are_the_zyx_euler_angles_of_t_r_t() -> None:
    # The derivation of the module docstring, checked numerically: T·R_nwu·T is the NED/FRD
    # attitude, and its Z-Y-X Euler angles are what frd_attitude returns.
    flip = np.diag([1.0, -1.0, -1.0])
    rng = np.random.default_rng(7)
    for _ in range(200):
        roll, pitch, yaw = rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
        rotation = flip @ rotation_zyx(roll, pitch, yaw) @ flip
        want = euler_zyx(rotation)
        got = frd_attitude(roll, pitch, yaw)
        assert np.allclose(got, want, atol=1e-12), f"({roll}, {pitch}, {yaw}): {got} vs {want}"
        # and the same matrix rebuilt from the MAVLink angles, in NED/FRD
        assert np.allclose(rotation_zyx(*got), rotation, atol=1e-12)


def test_turning_counter_clockwise_is_negative_yawspeed_and_pitching_nose_down_negative() -> None:
    rollspeed, pitchspeed, yawspeed = frd_rates(0.1, 0.2, 0.3)
    assert (rollspeed, pitchspeed, yawspeed) == (0.1, -0.2, -0.3)
    assert world_rates_from_frd(rollspeed, pitchspeed, yawspeed) == (0.1, 0.2, 0.3)


def test_attitude_round_trips() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        phi, theta, psi = rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1)
        back = world_attitude_from_frd(*frd_attitude(phi, theta, psi))
        assert back == pytest.approx((phi, theta, psi), abs=1e-15)


# --- geodetic -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("home", "tolerance_m"),
    [
        (HOME, 1e-9),
        (Home(0.0, 0.0, 0.0), 1e-9),
        (Home(64.1, -21.9, 5.0), 1e-9),
        (Home(-80.0, 60.0, 0.0), 1e-9),
        # Beyond |lon| = 128° one float64 step of the longitude in degrees (2.8e-14°) is
        # 3.2e-9 m at the equator, so no conversion can round-trip to 1e-9 m there; each
        # direction rounds once or twice: allow three steps.
        (Home(-33.9, 151.2, 20.0), 1e-8),
        (Home(10.0, 180.0, 0.0), 1e-8),
    ],
)
def test_ned_to_global_and_back_round_trips_to_a_nanometre(home: Home, tolerance_m: float) -> None:
    rng = np.random.default_rng(11)
    for ned in rng.uniform(-800.0, 800.0, size=(300, 3)):
        lat, lon, alt = global_from_ned(home, ned)
        assert -180.0 < lon <= 180.0, f"longitude {lon} not wrapped"
        back = ned_from_global(home, lat, lon, alt)
        error = float(np.max(np.abs(back - ned)))
        assert error < tolerance_m, f"{home}: {ned} came back {error:.2e} m off (> {tolerance_m})"


def test_world_to_ned_round_trips_exactly() -> None:
    rng = np.random.default_rng(5)
    world = rng.uniform(-1e3, 1e3, size=(100, 3))
    assert np.max(np.abs(world_from_ned(ned_from_world(world)) - world)) < 1e-9


def test_east_across_the_antimeridian_wraps_longitude_and_comes_back_positive_east() -> None:
    home = Home(0.0, 179.9999, 0.0)
    lat, lon, _ = global_from_ned(home, [0.0, 100.0, 0.0])
    assert lon < -179.999, f"100 m east of 179.9999° should be just past -180°, got {lon}"
    assert ned_from_global(home, lat, lon, 0.0)[1] == pytest.approx(100.0, abs=1e-8)


def test_flat_earth_error_against_the_exact_tangent_plane_is_as_documented() -> None:
    # Exact: home + n·N̂ + e·Ê on the sphere, back to latitude/longitude. The module docstring
    # states d²·tan(lat₀)/(2R): 7 mm at 300 m at 45° latitude.
    lat0 = math.radians(45.0)
    north_hat = np.array([-math.sin(lat0), 0.0, math.cos(lat0)])
    east_hat = np.array([0.0, 1.0, 0.0])
    up_hat = np.array([math.cos(lat0), 0.0, math.sin(lat0)])
    home = Home(45.0, 0.0, 0.0)
    worst = 0.0
    for bearing in np.linspace(0.0, 2 * math.pi, 36, endpoint=False):
        n, e = 300.0 * math.cos(bearing), 300.0 * math.sin(bearing)
        point = EARTH_RADIUS_M * up_hat + n * north_hat + e * east_hat
        lat_true = math.asin(point[2] / np.linalg.norm(point))
        lon_true = math.atan2(point[1], point[0])
        lat, lon, _ = global_from_ned(home, [n, e, 0.0])
        dn = (math.radians(lat) - lat_true) * EARTH_RADIUS_M
        de = (math.radians(lon) - lon_true) * EARTH_RADIUS_M * math.cos(lat_true)
        worst = max(worst, math.hypot(dn, de))
    bound = 300.0**2 * math.tan(lat0) / (2 * EARTH_RADIUS_M)
    assert worst <= 1.01 * bound, f"error {worst * 1e3:.2f} mm above d²tanφ/2R {bound * 1e3:.2f}"
    assert worst < 0.01, f"error {worst * 1e3:.2f} mm at 300 m, 45°: not within a centimetre"


@pytest.mark.parametrize(
    ("lat", "lon", "alt", "word"),
    [
        (90.0, 0.0, 0.0, "latitude"),
        (-91.0, 0.0, 0.0, "latitude"),
        (0.0, 180.5, 0.0, "longitude"),
        (math.nan, 0.0, 0.0, "finite"),
        (0.0, 0.0, math.inf, "finite"),
    ],
)
def test_an_impossible_home_is_a_config_error_naming_it(
    lat: float, lon: float, alt: float, word: str
) -> None:
    with pytest.raises(InvalidHomeError, match=word) as info:
        Home(lat, lon, alt)
    assert isinstance(info.value, ConfigError) and isinstance(info.value, ValueError)
    assert isinstance(info.value, FcsimError)


# --- MAVLink integer encodings --------------------------------------------------------------


def test_integer_encodings_round_and_saturate() -> None:
    assert deg_e7(47.3977419) == 473977419
    assert deg_e7(-8.98315e-5) == -898
    assert deg_from_e7(473977419) == pytest.approx(47.3977419, abs=1e-12)
    assert mm_from_m(488.0004) == 488000
    assert mm_from_m(-0.0016) == -2
    assert m_from_mm(1500) == 1.5
    assert cm_s_from_m_s(-1.234) == -123
    assert cm_s_from_m_s(1e6) == 32767 and cm_s_from_m_s(-1e6) == -32767
    assert m_s_from_cm_s(-123) == pytest.approx(-1.23)
    with pytest.raises(FrameValueError, match="finite"):
        mm_from_m(math.nan)


def test_module_states_its_frame_and_import_rules() -> None:
    doc = frames.__doc__ or ""
    for needed in ("NWU", "FRD", "Must not import", "pitch = −θ", "6378137"):
        assert needed in doc, f"module docstring does not mention {needed!r}"
