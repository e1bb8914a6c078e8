"""The plant half of the flight core: Table 1 model, eqs (1)-(6), mixer eq. (8), the ground.

Covers ``firmware_sim.core.model``, ``dynamics`` and ``mixer``: the hover speed and the hover
equilibrium of the derivative and of the controller tick, the derivative against an
independent numpy transcription of eqs (1)-(6) (including the direction of aerodynamic
friction), the mixer round trip and its speed clamp against a linear solve of eq. (8), the
15.7 N bound on delivered thrust, and the ground plane (rest, no falling through, lift-off).
"""

import math

import numpy as np
import pytest

from firmware_sim.core import control, dynamics, faults, gains, guidance, mixer
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import (
    S_PITCH_RATE,
    S_ROLL_RATE,
    S_VX,
    S_VY,
    S_VZ,
    S_YAW_RATE,
    S_Z,
    STATE_SIZE,
    VehicleState,
)

MODEL = PELICAN.to_vector()
B = PELICAN.thrust_factor
D = PELICAN.drag_factor
HOVER = PELICAN.hover_motor_speed()
OMEGA_MIN = PELICAN.motor_speed_min
OMEGA_MAX = PELICAN.motor_speed_max
LOOP_HZ = 400.0
SUBSTEPS = 3

EQ8 = np.array(
    [
        [B, B, B, B],
        [0.0, -B, 0.0, B],
        [-B, 0.0, B, 0.0],
        [D, -D, D, -D],
    ]
)
"""Eq. (8) written out in the test: controls = EQ8 @ Ω²."""

CHANNEL_SCALE = np.array([4 * B, B, B, 2 * D]) * OMEGA_MAX**2
"""Full-scale magnitude of U1..U4, the yardstick for 'relative' errors of signed controls."""


def reference_derivative(x: np.ndarray, u: np.ndarray, gamma: float) -> np.ndarray:
    """Eqs (1)-(6) transcribed independently, friction as −K·rate·|rate|."""
    m, g = PELICAN.mass, PELICAN.gravity
    ix, iy, iz, ir = PELICAN.inertia_x, PELICAN.inertia_y, PELICAN.inertia_z, PELICAN.rotor_inertia
    l = PELICAN.arm_length
    phi, theta, psi = x[6], x[7], x[8]
    p, q, r = x[9], x[10], x[11]
    out = np.zeros(12)
    out[0:3] = x[3:6]
    out[3] = (
        u[0] / m * (math.sin(psi) * math.sin(phi) + math.cos(psi) * math.sin(theta) * math.cos(phi))
    )
    out[3] -= PELICAN.drag_x / m * x[3]
    out[4] = (
        u[0]
        / m
        * (-math.cos(psi) * math.sin(phi) + math.sin(psi) * math.sin(theta) * math.cos(phi))
    )
    out[4] -= PELICAN.drag_y / m * x[4]
    out[5] = u[0] / m * math.cos(theta) * math.cos(phi) - PELICAN.drag_z / m * x[5] - g
    out[6:9] = x[9:12]
    out[9] = (
        (iy - iz) / ix * q * r
        + ir / ix * q * gamma
        - PELICAN.angular_drag_x / ix * p * abs(p)
        + l * u[1] / ix
    )
    out[10] = (
        (iz - ix) / iy * p * r
        - ir / iy * p * gamma
        - PELICAN.angular_drag_y / iy * q * abs(q)
        + l * u[2] / iy
    )
    out[11] = (ix - iy) / iz * p * q - PELICAN.angular_drag_z / iz * r * abs(r) + u[3] / iz
    return out


def derivative(x: np.ndarray, u: np.ndarray, gamma: float = 0.0) -> np.ndarray:
    out = np.zeros(STATE_SIZE)
    dynamics.derivative_one(
        np.ascontiguousarray(x, dtype=np.float64),
        np.ascontiguousarray(u, dtype=np.float64),
        float(gamma),
        MODEL,
        out,
    )
    return out


def test_hover_motor_speed_carries_the_weight() -> None:
    assert abs(HOVER - 212.6) < 0.05, f"hover speed {HOVER:.4f} rad/s, expected 212.6 ± 0.05"
    thrust = 4.0 * B * HOVER**2
    weight = PELICAN.mass * PELICAN.gravity
    assert abs(thrust - weight) < 1e-12 * weight, (
        f"4·b·Ω_hover² = {thrust:.15f} N against m·g = {weight:.15f} N, limit 1e-12 relative"
    )


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_hover_speeds_give_zero_acceleration(yaw: float) -> None:
    controls = mixer.rotor_controls(np.full((1, 4), HOVER), MODEL)[0]
    gamma = HOVER - HOVER + HOVER - HOVER
    state = VehicleState.at_rest((3.0, -2.0, 1.0), yaw=yaw).vector[0]
    xdot = derivative(state, controls, gamma)
    assert abs(xdot[S_VZ]) < 1e-12, f"vertical acceleration {xdot[S_VZ]:.3e} m/s², limit 1e-12"
    horizontal = np.abs(xdot[[S_VX, S_VY]]).max()
    assert horizontal < 1e-12, f"horizontal acceleration {horizontal:.3e} m/s², limit 1e-12"
    angular = np.abs(xdot[S_ROLL_RATE : S_YAW_RATE + 1]).max()
    assert angular < 1e-12, f"max angular acceleration {angular:.3e} rad/s², limit 1e-12"


@pytest.mark.parametrize("kind", ["regular", "cascaded"])
def test_controller_at_rest_on_setpoint_commands_hover(kind: str) -> None:
    state = VehicleState.at_rest((0.0, 0.0, 1.0)).vector
    setpoint = guidance.reference(
        guidance.REF_HOVER, np.array([[0.0, 0.0, 1.0, 0.0] + [0.0] * 4]), 0.0
    )
    gain_vector = gains.preset("table2", kind).to_vector()[None]
    output, _ = control.controller_tick(
        state, setpoint, gain_vector, MODEL, 1.0 / LOOP_HZ, control.new_memory(1)
    )
    speeds = output[0, control.O_MOTOR : control.O_MOTOR + 4]
    worst = np.abs(speeds - HOVER).max()
    assert worst < 0.1, (
        f"{kind}: speeds {speeds} rad/s, max |Ω − {HOVER:.3f}| = {worst:.2e}, limit 0.1"
    )
    spread = speeds.max() - speeds.min()
    assert spread < 1e-9, f"{kind}: speed spread {spread:.2e} rad/s between motors, limit 1e-9"


def test_derivative_matches_equations_1_to_6() -> None:
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(200):
        x = np.zeros(12)
        x[0:3] = rng.uniform(-20, 20, 3)
        x[3:6] = rng.uniform(-3, 3, 3)
        x[6:9] = rng.uniform(-1.0, 1.0, 3) * np.array([0.6, 0.6, math.pi])
        x[9:12] = rng.uniform(-3, 3, 3)
        u = np.array(
            [rng.uniform(0, 15.7), rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-0.3, 0.3)]
        )
        gamma = rng.uniform(-800, 800)
        got = derivative(x, u, gamma)
        want = reference_derivative(x, u, gamma)
        worst = max(worst, float(np.max(np.abs(got - want) / (1.0 + np.abs(want)))))
    assert worst < 1e-10, f"derivative vs eqs (1)-(6): max relative error {worst:.2e}, limit 1e-10"


@pytest.mark.parametrize("slot", [S_ROLL_RATE, S_PITCH_RATE, S_YAW_RATE])
def test_aerodynamic_friction_opposes_rotation(slot: int) -> None:
    # The paper prints −K·φ̇², which would speed up a negative rotation; friction must brake it.
    hover_controls = np.array([PELICAN.mass * PELICAN.gravity, 0.0, 0.0, 0.0])
    for rate in (-2.0, 2.0):
        x = VehicleState.at_rest((0.0, 0.0, 5.0)).vector[0]
        x[slot] = rate
        accel = derivative(x, hover_controls)[slot]
        assert accel * rate < 0.0, (
            f"slot {slot}: rate {rate} rad/s gives angular acceleration {accel:.4f} rad/s², "
            "which should have the opposite sign"
        )


def test_mixer_inverts_equation_8_over_the_speed_box() -> None:
    rng = np.random.default_rng(8)
    speeds = rng.uniform(OMEGA_MIN, OMEGA_MAX, (500, 4))
    controls = (speeds**2) @ EQ8.T
    back = mixer.mix(controls, MODEL)
    worst = float(np.max(np.abs(back - speeds) / speeds))
    assert worst < 1e-9, f"mix(eq8(Ω)) vs Ω: max relative error {worst:.2e}, limit 1e-9"


def test_mixer_round_trip_of_feasible_controls() -> None:
    rng = np.random.default_rng(9)
    candidates = rng.uniform(OMEGA_MIN, OMEGA_MAX, (40000, 4))
    # Feasible: every speed in [125, 523] and the delivered thrust under the 15.7 N bound.
    feasible = candidates[B * (candidates**2).sum(axis=1) <= PELICAN.max_collective_thrust]
    assert len(feasible) >= 200, f"only {len(feasible)} feasible samples, need at least 200"
    controls = mixer.rotor_controls(feasible, MODEL)
    back = mixer.rotor_controls(mixer.mix(controls, MODEL), MODEL)
    worst = float(np.max(np.abs(back - controls) / CHANNEL_SCALE))
    assert worst < 1e-9, (
        f"rotor_controls(mix(U)) vs U over {len(feasible)} samples: max error {worst:.2e} "
        "of channel full scale, limit 1e-9"
    )
    ratio = np.abs(back - controls) / np.maximum(np.abs(controls), 1e-3 * CHANNEL_SCALE)
    assert ratio.max() < 1e-9, f"max relative error {ratio.max():.2e}, limit 1e-9"


def test_mixer_clamps_speeds_to_the_motor_limits() -> None:
    rng = np.random.default_rng(10)
    n = 2000
    controls = np.column_stack(
        [
            rng.uniform(0.0, 80.0, n),
            rng.uniform(-20.0, 20.0, n),
            rng.uniform(-20.0, 20.0, n),
            rng.uniform(-0.6, 0.6, n),
        ]
    )
    squares = np.linalg.solve(EQ8, controls.T).T  # unclamped Ω² from eq. (8)
    expected = np.sqrt(np.clip(squares, OMEGA_MIN**2, OMEGA_MAX**2))
    speeds = mixer.mix(controls, MODEL)
    assert speeds.min() >= OMEGA_MIN, f"min speed {speeds.min():.6f} rad/s below {OMEGA_MIN}"
    assert speeds.max() <= OMEGA_MAX, f"max speed {speeds.max():.6f} rad/s above {OMEGA_MAX}"
    worst = float(np.max(np.abs(speeds - expected) / expected))
    assert worst < 1e-9, f"mix vs clipped eq. (8) solve: max relative error {worst:.2e}, limit 1e-9"
    low = int((squares < OMEGA_MIN**2).sum())
    high = int((squares > OMEGA_MAX**2).sum())
    assert low > 100 and high > 100, (
        f"sample exercised {low} low and {high} high clamps, need more than 100 of each"
    )


def test_collective_thrust_bound_applies_to_delivered_thrust() -> None:
    full = mixer.rotor_controls(np.full((1, 4), OMEGA_MAX), MODEL)[0]
    assert abs(full[0] - 15.7) < 1e-12, f"U1 at 4×523 rad/s is {full[0]!r} N, expected 15.7"
    assert np.abs(full[1:]).max() < 1e-12, f"U2..U4 at equal speeds {full[1:]}, expected 0"
    hover = mixer.rotor_controls(np.full((1, 4), HOVER), MODEL)[0]
    weight = PELICAN.mass * PELICAN.gravity
    assert abs(hover[0] - weight) < 1e-12, f"U1 at hover {hover[0]!r} N, expected {weight} N"
    # The mixer clips speeds, never controls: 40 N asks for the speed of 40 N, not of 15.7 N.
    speeds = mixer.mix(np.array([[40.0, 0.0, 0.0, 0.0]]), MODEL)[0]
    expected = math.sqrt(40.0 / (4 * B))
    assert np.abs(speeds - expected).max() < 1e-9 * expected, (
        f"speeds for U1 = 40 N are {speeds} rad/s, expected {expected:.6f} (eq. 8, unclipped U1)"
    )


def fly_plant(command: np.ndarray, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop plant from rest on the ground; returns z and on-ground flag per tick."""
    state = VehicleState.at_rest((1.0, 2.0, 0.0)).vector
    healthy = faults.no_faults(1)
    ticks = int(seconds * LOOP_HZ)
    heights = np.empty(ticks)
    grounded = np.empty(ticks)
    cmd = np.ascontiguousarray(command, dtype=np.float64)[None]
    steps = np.zeros(1, dtype=np.int64)
    out = np.zeros((1, dynamics.PLANT_OUTPUT_SIZE))
    scratch = np.empty(dynamics.PLANT_SCRATCH_SHAPE)
    for tick in range(ticks):
        dynamics.plant_tick(
            state, cmd, healthy, MODEL, steps, LOOP_HZ * SUBSTEPS, SUBSTEPS, out, scratch
        )
        heights[tick] = state[0, S_Z]
        grounded[tick] = out[0, 8]
    return heights, grounded


def test_idle_vehicle_rests_on_the_ground() -> None:
    heights, grounded = fly_plant(np.full(4, OMEGA_MIN), 2.0)
    assert heights.min() == 0.0 and heights.max() == 0.0, (
        f"height at idle over 2 s in [{heights.min():.3e}, {heights.max():.3e}] m, expected 0"
    )
    assert grounded.min() == 1.0, f"on-ground flag dropped to {grounded.min()} at idle"
    # Just under the weight (211.5 < 212.6 rad/s) it still does not leave the ground.
    heights, _ = fly_plant(np.full(4, 211.5), 2.0)
    assert heights.max() == 0.0, f"below-weight thrust lifted the vehicle to {heights.max()} m"


def test_vehicle_lifts_off_when_thrust_exceeds_weight() -> None:
    speed = 250.0
    heights, grounded = fly_plant(np.full(4, speed), 0.5)
    assert grounded[0] == 0.0 and heights[0] > 0.0, (
        f"after one tick at {speed} rad/s: height {heights[0]:.3e} m, on-ground {grounded[0]}"
    )
    accel = 4 * B * speed**2 / PELICAN.mass - PELICAN.gravity
    expected = 0.5 * accel * 0.5**2
    assert abs(heights[-1] - expected) < 0.01 * expected, (
        f"height after 0.5 s {heights[-1]:.4f} m, expected ½at² = {expected:.4f} m ± 1 %"
    )
