"""References and the position loop (``firmware_sim.core.guidance``).

Covers the paper's helix (eqs 31-33) at analytic points and its velocity against a numerical
derivative, the hover and step references, the attitude-step tuning reference that bypasses
the position loop (P_DIRECT, also through ``control.controller_tick``), and the position PD
loop of eqs (34)-(37): the sign of the desired pitch and roll for targets in +x and +y, the
±0.31 rad limit, the z̈ + g ≥ g/2 guard, feedback of the vehicle's velocity (not the velocity
error), and, with ``dynamics.derivative_one``, that those signs accelerate the vehicle the
right way.
"""

import math

import numpy as np
import pytest

from firmware_sim.core import control, dynamics, gains, guidance
from firmware_sim.core.guidance import (
    P_DIRECT,
    P_PITCH,
    P_ROLL,
    P_VX,
    P_VY,
    P_VZ,
    P_X,
    P_Y,
    P_YAW,
    P_Z,
    SETPOINT_SIZE,
)
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import S_PITCH, S_ROLL, S_VX, S_VY, S_VZ, STATE_SIZE, VehicleState

MODEL = PELICAN.to_vector()
G = PELICAN.gravity
POSITION_GAINS = np.ascontiguousarray(gains.ControllerGains().to_vector()[control.CG_POSITION :])
TILT = 0.31


def setpoint_at(kind: int, params: np.ndarray, time_s: float) -> np.ndarray:
    out = np.empty(SETPOINT_SIZE)
    guidance.reference_one(kind, np.ascontiguousarray(params, dtype=np.float64), float(time_s), out)
    return out


def helix(t: float) -> np.ndarray:
    """Eqs (31)-(33) written out in the test."""
    return np.array([10 * math.cos(0.1 * t) + 10, 10 * math.sin(0.1 * t) + 10, 0.1 * t])


def attitude_target(state: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    guidance.attitude_target_one(state, setpoint, POSITION_GAINS, G, out)
    return out


def hover_setpoint(x: float, y: float, z: float) -> np.ndarray:
    return setpoint_at(guidance.REF_HOVER, np.array([x, y, z, 0, 0, 0, 0, 0]), 0.0)


def test_helix_starts_at_20_10_0() -> None:
    sp = setpoint_at(guidance.REF_HELIX, guidance.PAPER_HELIX, 0.0)
    start = sp[[P_X, P_Y, P_Z]]
    assert np.abs(start - [20.0, 10.0, 0.0]).max() < 1e-12, f"helix at t = 0 is {start}"
    velocity = sp[[P_VX, P_VY, P_VZ]]
    assert np.abs(velocity - [0.0, 1.0, 0.1]).max() < 1e-12, f"helix velocity at 0 is {velocity}"


@pytest.mark.parametrize(
    ("time_s", "point"),
    [
        (5 * math.pi, (10.0, 20.0, 0.5 * math.pi)),  # quarter turn
        (10 * math.pi, (0.0, 10.0, math.pi)),  # half turn
        (15 * math.pi, (10.0, 0.0, 1.5 * math.pi)),
        (20 * math.pi, (20.0, 10.0, 2 * math.pi)),  # one turn, 2π m higher
        (50 * math.pi, (0.0, 10.0, 5 * math.pi)),  # 5π/0.1 s: two and a half turns
        (37.0, None),
    ],
)
def test_helix_follows_equations_31_to_33(
    time_s: float, point: tuple[float, float, float] | None
) -> None:
    sp = setpoint_at(guidance.REF_HELIX, guidance.PAPER_HELIX, time_s)
    got = sp[[P_X, P_Y, P_Z]]
    want = helix(time_s) if point is None else np.array(point)
    assert np.abs(got - want).max() < 1e-9, f"helix at t = {time_s:.4f} s is {got}, expected {want}"
    assert sp[P_YAW] == 0.0 and sp[P_DIRECT] == 0.0, f"yaw {sp[P_YAW]}, direct {sp[P_DIRECT]}"


def test_helix_velocity_is_the_derivative_of_its_position() -> None:
    h = 1e-4
    worst = 0.0
    for time_s in np.linspace(0.0, 120.0, 41):
        sp = setpoint_at(guidance.REF_HELIX, guidance.PAPER_HELIX, time_s)
        ahead = setpoint_at(guidance.REF_HELIX, guidance.PAPER_HELIX, time_s + h)
        behind = setpoint_at(guidance.REF_HELIX, guidance.PAPER_HELIX, time_s - h)
        numeric = (ahead[[P_X, P_Y, P_Z]] - behind[[P_X, P_Y, P_Z]]) / (2 * h)
        worst = max(worst, float(np.abs(sp[[P_VX, P_VY, P_VZ]] - numeric).max()))
    assert worst < 1e-7, f"helix velocity vs central difference: max error {worst:.2e} m/s"


def test_step_reference_jumps_at_its_time() -> None:
    params = np.array([1.0, 2.0, 3.0, 0.5, -1.0, 2.0, 4.0, 0.25])
    before = setpoint_at(guidance.REF_STEP, params, math.nextafter(4.0, 0.0))
    at = setpoint_at(guidance.REF_STEP, params, 4.0)
    assert np.array_equal(before[[P_X, P_Y, P_Z]], [1.0, 2.0, 3.0]), f"before step {before[:3]}"
    assert np.array_equal(at[[P_X, P_Y, P_Z]], [1.5, 1.0, 5.0]), f"at step time {at[:3]}"
    assert before[P_YAW] == 0.25 and at[P_YAW] == 0.25, f"yaw {before[P_YAW]}, {at[P_YAW]}"
    assert np.all(at[[P_VX, P_VY, P_VZ]] == 0.0), f"step velocity {at[[P_VX, P_VY, P_VZ]]}"


def test_attitude_step_bypasses_the_position_loop() -> None:
    params = guidance.PAPER_TUNING_STEP.copy()
    params[5] = 1.0  # step at 1 s
    before = setpoint_at(guidance.REF_ATTITUDE_STEP, params, 0.5)
    after = setpoint_at(guidance.REF_ATTITUDE_STEP, params, 1.0)
    assert before[P_DIRECT] == 1.0 and after[P_DIRECT] == 1.0, (
        f"P_DIRECT {before[P_DIRECT]} before and {after[P_DIRECT]} after the step, expected 1.0"
    )
    assert (before[P_Z], after[P_Z]) == (1.0, 2.0), f"heights {before[P_Z]}, {after[P_Z]}"
    want = [0.3, 0.3, 0.3]
    got = [after[P_ROLL], after[P_PITCH], after[P_YAW]]
    assert got == want, f"roll/pitch/yaw after the step {got}, expected {want}"
    # A vehicle 30 m off in x and y still gets exactly the commanded attitude.
    far = VehicleState.at_rest((30.0, -30.0, 1.0)).vector
    far[0, S_VX] = 3.0
    for sp, expected in ((before, [0.0, 0.0, 0.0]), (after, want)):
        direct = attitude_target(far[0], sp)
        assert np.array_equal(direct, expected), f"attitude target {direct}, expected {expected}"
        out, _ = control.controller_tick(
            far, sp[None], gains.ControllerGains().to_vector()[None], MODEL, 0.0025,
            control.new_memory(1),
        )  # fmt: skip
        tick = out[0, control.O_ATTITUDE_TARGET : control.O_ATTITUDE_TARGET + 3]
        assert np.array_equal(tick, expected), f"controller_tick attitude {tick}, want {expected}"


def test_attitude_steps_can_follow_the_height_step_after_a_delay() -> None:
    params = guidance.PAPER_TUNING_STEP.copy()
    params[5], params[6] = 0.5, 1.0  # height step at 0.5 s, attitude steps 1 s after it
    climbing = setpoint_at(guidance.REF_ATTITUDE_STEP, params, 1.0)
    tilted = setpoint_at(guidance.REF_ATTITUDE_STEP, params, 1.5)
    assert climbing[P_Z] == 2.0 and tilted[P_Z] == 2.0, f"heights {climbing[P_Z]}, {tilted[P_Z]}"
    before = [climbing[P_ROLL], climbing[P_PITCH], climbing[P_YAW]]
    after = [tilted[P_ROLL], tilted[P_PITCH], tilted[P_YAW]]
    assert before == [0.0, 0.0, 0.0], f"attitude during the climb {before}, expected level"
    assert after == [0.3, 0.3, 0.3], f"attitude after the delay {after}, expected 0.3 rad each"


def test_target_in_plus_x_pitches_forward_target_in_plus_y_rolls_negative() -> None:
    state = VehicleState.at_rest((0.0, 0.0, 5.0)).vector[0]
    phi, theta, psi = attitude_target(state, hover_setpoint(1.0, 0.0, 5.0))
    assert abs(theta - math.atan(2.0 / G)) < 1e-12 and theta > 0.0, (
        f"θ_d {theta:.6f} for +1 m in x, expected atan(k_p·1/g) = {math.atan(2.0 / G):.6f} > 0"
    )
    assert abs(phi) < 1e-15 and psi == 0.0, f"φ_d {phi}, ψ_d {psi} for a pure x offset"
    phi, theta, _ = attitude_target(state, hover_setpoint(0.0, 1.0, 5.0))
    assert abs(phi + math.atan(2.0 / G)) < 1e-12 and phi < 0.0, (
        f"φ_d {phi:.6f} for +1 m in y, expected −atan(k_p·1/g) = {-math.atan(2.0 / G):.6f} < 0"
    )
    assert abs(theta) < 1e-15, f"θ_d {theta} for a pure y offset"


@pytest.mark.parametrize(("dx", "dy"), [(100.0, 0.0), (-100.0, 0.0), (0.0, 100.0), (0.0, -100.0)])
def test_desired_tilt_is_limited(dx: float, dy: float) -> None:
    state = VehicleState.at_rest((0.0, 0.0, 5.0)).vector[0]
    phi, theta, _ = attitude_target(state, hover_setpoint(dx, dy, 5.0))
    want_theta = math.copysign(TILT, dx) if dx else 0.0
    want_phi = -math.copysign(TILT, dy) if dy else 0.0
    assert abs(theta - want_theta) < 1e-15 and abs(phi - want_phi) < 1e-15, (
        f"offset ({dx}, {dy}) m: φ_d {phi}, θ_d {theta}; expected {want_phi}, {want_theta}"
    )


def test_large_descent_command_does_not_flip_the_tilt() -> None:
    # z̈_cmd = 2·(−100) = −200 m/s² would make z̈ + g negative; the guard keeps it at g/2.
    state = VehicleState.at_rest((0.0, 0.0, 105.0)).vector[0]
    _, theta, _ = attitude_target(state, hover_setpoint(0.5, 0.0, 5.0))
    want = math.atan(2.0 * 0.5 / (0.5 * G))  # without the guard: atan(1 / −190.2) < 0
    assert abs(theta - want) < 1e-12, f"θ_d {theta:.6f} under a 100 m descent, expected {want:.6f}"


def test_position_loop_feeds_back_vehicle_velocity_not_velocity_error() -> None:
    # Eq. (37): ẍ = k_p(x_d − x) − k_d ẋ. Flying exactly on a moving setpoint still brakes; this
    # is what makes the vehicle lag the helix by k_d·v/k_p.
    state = VehicleState.at_rest((0.0, 0.0, 5.0)).vector[0]
    state[S_VX] = 1.0
    sp = hover_setpoint(0.0, 0.0, 5.0)
    sp[P_VX] = 1.0
    _, theta, _ = attitude_target(state, sp)
    want = math.atan(-3.0 / G)
    assert abs(theta - want) < 1e-12, f"θ_d {theta:.6f} on a moving setpoint, expected {want:.6f}"


@pytest.mark.parametrize("angle", [0.1, -0.2])
def test_positive_pitch_accelerates_plus_x_positive_roll_accelerates_minus_y(angle: float) -> None:
    thrust = np.array([PELICAN.mass * G, 0.0, 0.0, 0.0])
    out = np.empty(STATE_SIZE)
    state = VehicleState.at_rest((0.0, 0.0, 5.0)).vector[0]
    state[S_PITCH] = angle
    dynamics.derivative_one(state, thrust, 0.0, MODEL, out)
    want = G * math.sin(angle)
    assert abs(out[S_VX] - want) < 1e-12, f"θ = {angle}: ẍ = {out[S_VX]:.6f}, expected {want:.6f}"
    assert abs(out[S_VY]) < 1e-15, f"θ = {angle}: ÿ = {out[S_VY]}, expected 0"
    state[S_PITCH] = 0.0
    state[S_ROLL] = angle
    dynamics.derivative_one(state, thrust, 0.0, MODEL, out)
    want = -G * math.sin(angle)
    assert abs(out[S_VY] - want) < 1e-12, f"φ = {angle}: ÿ = {out[S_VY]:.6f}, expected {want:.6f}"
    assert abs(out[S_VX]) < 1e-15, f"φ = {angle}: ẍ = {out[S_VX]}, expected 0"


def test_position_loop_and_dynamics_agree_on_direction() -> None:
    # Tilt the vehicle to the attitude the loop asks for and check it accelerates toward the
    # target, for targets all around it.
    thrust = np.array([PELICAN.mass * G, 0.0, 0.0, 0.0])
    out = np.empty(STATE_SIZE)
    for bearing in np.linspace(0.0, 2 * math.pi, 12, endpoint=False):
        direction = np.array([math.cos(bearing), math.sin(bearing)])
        state = VehicleState.at_rest((0.0, 0.0, 5.0)).vector[0]
        target = hover_setpoint(2.0 * direction[0], 2.0 * direction[1], 5.0)
        phi, theta, _ = attitude_target(state, target)
        state[S_ROLL], state[S_PITCH] = phi, theta
        dynamics.derivative_one(state, thrust, 0.0, MODEL, out)
        along = float(out[[S_VX, S_VY]] @ direction)
        assert along > 0.0, (
            f"bearing {math.degrees(bearing):.0f}°: acceleration toward the target {along:.4f} "
            "m/s², expected > 0"
        )
        assert out[S_VZ] < 1e-12, f"tilted at hover thrust, z̈ {out[S_VZ]:.4f} should be ≤ 0"
