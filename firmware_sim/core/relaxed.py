r"""Relaxed hover: flight after the total loss of one motor, giving up yaw (FTC mode 3).

After the total loss of a rotor the vehicle cannot hold a heading; Mueller and D'Andrea
(M. W. Mueller, R. D'Andrea, "Stability and control of a quadrocopter despite the complete
loss of one, two, or three propellers", IEEE ICRA 2014, doi:10.1109/ICRA.2014.6907160) let
it spin about its thrust axis and tilt that axis for translation. This module is that law for
the paper's model (eqs 1-6, ``dynamics``), derived for the model as it stands.

**Which rotors fly.** Eq. (8) puts motors 1 and 3 on the pitch arm (U3 = b(Ω3² − Ω1²)) and 2
and 4 on the roll arm. With motor 1 dead (Ω1 = 0 after a total speed loss), motor 3 alone makes
a pitch force b·Ω3² > 0 that nothing can oppose: eq. (5) has no other pitch input. The model
rates φ̇, θ̇ are the Euler-angle rates, so a constant pitch torque cannot be balanced by a
constant gyroscopic term either (that needs a constant φ̇, and φ then grows without bound).
Motor 3 must therefore stop. Ω_min = 125 rad/s is the slowest a *running* rotor turns
(section 2.1): at Ω_min, motor 3 alone would be l·b·Ω_min² = 0.20 N·m of pitch torque, 25 rad/s²
of pitch acceleration. A real ESC stops its motor when the throttle it is sent is below its
start threshold (ArduPilot's outputs below MOT_SPIN_ARM, a zero DShot command), so the law
commands 0 to the motor opposite the dead one and to the dead one, and keeps the two others
in [Ω_min, Ω_max]; the plant takes a commanded 0 as a stopped rotor (only the paper's mixer
clamps to Ω_min). Motors 2 and 4 then carry the weight; by symmetry a dead motor 2 or 4
stops its opposite and flies on 1 and 3.

**The equilibrium (Table 1, motor 1 dead).** Two rotors carry m·g: 2·b·Ω² = m·g gives
Ω2 = Ω4 = √(9.8 / (2·54.2e-6)) = 300.7 rad/s, inside [125, 523]. Their reaction torques add,
U4 = −d(Ω2² + Ω4²) = −d·m·g/b = −0.199 N·m, and eq. (6)'s yaw drag balances it at
K_faz·ψ̇|ψ̇| = 0.199: ψ̇ = −√(d·m·g / (b·K_faz)) = −17.7 rad/s (2.8 turns a second). That is a
moderate spin, not the hundreds of rad/s a missing yaw damping would give: the paper's K_faz
makes the relaxed hover well posed (the rotors stay mid-range, and the gyroscopic coupling below
reaches pitch), so no rotor-drag yaw-damping term is added to the model. The rotor imbalance is
γ = Ω1 − Ω2 + Ω3 − Ω4 = −601 rad/s. Equilibrium: φ = θ = 0, φ̇ = θ̇ = 0, U2 = U3 = 0.

**Roll and pitch about the spinning equilibrium.** Linearised at ψ̇ = r, γ (Ix = Iy, drag
quadratic hence zero to first order), eqs (4)-(5) read

    φ̈ = k·θ̇ + (l/I_x)·u,     θ̈ = −k·φ̇,     k = (I_y − I_z)/I_x · r + I_r/I_x · γ

with u = U2 the roll force (motors 2 and 4). At the equilibrium k = −0.753·(−17.7) + 0.01284·(−601)
= 13.3 − 7.7 = 5.6 rad/s: the gyroscopic coupling turns roll rate into pitch acceleration, the
only way pitch is reached. θ̇ + k·φ is a conserved quantity of this linear system (its
derivative is −kφ̇ + kφ̇ = 0): with one input the four attitude states are controllable up to
that one invariant (rank 3 of 4), and the reachable equilibria form a line, φ = C/k with θ̇ = 0,
a constant body tilt that the spin turns into a thrust direction circling the vertical at
17.7 rad/s (a circle of radius g·φ/r², 3 mm per 0.1 rad). So the law does not try to zero φ:
with φ̃ = −θ̇/k (= φ − C/k) the attitude is φ̃' = φ̇, θ' = −k·φ̃, φ̈ = −k²·φ̃ + (l/I_x)·u,
controllable. k vanishes at r = −10.25 rad/s, a speed the vehicle passes while it spins up:
there pitch is out of reach for an instant; the gain schedule below interpolates across it.

**Translation.** For small tilt the horizontal thrust acceleration in the world is
g·e^{iψ}(θ − iφ) (as complex x + iy, from eqs 1-2). In the frame that turns with the heading,
p_b = e^{−iψ}(p − p_d) and v_b = e^{−iψ}(v − v_d), it is g(θ − iφ), and with ψ̇ = r

    ṗ_b = −i·r·p_b + v_b,     v̇_b = −i·r·v_b − (K_ft/m)·v_b + g(θ − iφ̃)

(the invariant's constant −g·C/k enters as a small constant disturbance, left to the feedback).
With the attitude above that is a 7-state linear time-invariant system in one input,
controllable for r ≠ 0 and k ≠ 0 (checked numerically at every point of the schedule).

**The law.** Continuous LQR on that 7-state system, weights on position, velocity and the two
angles, solved at start-up in numpy (stable invariant subspace of the Hamiltonian) on a grid of
spin speeds for each flying pair (r < 0 when 2 and 4 fly, r > 0 when 1 and 3 fly), mapped back
to the 8 measured quantities (p_b, v_b, φ, θ, φ̇, θ̇: φ̃ = −θ̇/k) and stored as one gain vector
(``RG_*`` slots). Each tick the controller rotates its position and velocity errors into the
heading frame with the current ψ, interpolates the gains at the measured ψ̇, and commands
u = −K·x (grid points where |k| is too small to invert are filled by interpolation of their
neighbours; outside the grid the nearest point is used). Height: a PID on z with the tilt
compensated, U1 = m(g + a_z)/(cos φ cos θ). The two flying rotors get
Ω² = (U1 ± u)/(2b), clamped to [Ω_min², Ω_max²]. Yaw is given up: the attitude target reported
is level at the current heading.

**Spin-up.** The LQR assumes a steady spin; at the take-over the vehicle does not spin yet,
and k runs from I_r·γ/I_x = −7.7 rad/s (ψ̇ = 0) through zero (ψ̇ = −10.25) to 5.6 in about
1.5 s. The invariant C = θ̇ + kφ then changes by ∫k̇·φ dt, and any C left becomes the constant
body tilt C/k that the LQR cannot remove (measured: 0.5 to 0.9 rad, the thrust bound then lets
the vehicle sink and fall, with the scheduled LQR alone from the take-over on the helix). So a
spin-up stage runs first, until the spin speed reaches ``RG_SPINUP_SPIN`` (latched): it steers
the actuated angle φ to (C + λθ)/k, which makes θ̇ = −λθ, through the regularised inverse
k/(k² + k_s²) and a PD on φ; where k passes zero the target is zero, which costs nothing
there (a roll rate no longer couples into pitch), so C and φ arrive near zero together. The
position is not controlled while it runs (about 1.2 s). The stage cannot undo a large pitch
rate built before the take-over: at ψ̇ = 0 a pitch rate q can only be traded for a roll of
q/7.7 rad. Motor 3 alone pitches the vehicle at 72 rad/s² in hover (25 rad/s² at Ω_min), so
the take-over has to come within about 30 ms of the loss (measured on the helix: 10, 20 and 30 ms
fly, 40 ms and more fall); the FTC kernel's total-loss test (``ftc.total_loss_one``) takes 10 ms.

The law uses only what the controller sees (the state and the setpoint) and which motor is
lost: the FTC kernel passes the motor its estimator isolated (tests may pass the known one).

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.control import O_ATTITUDE_TARGET, O_CONTROLS, O_DIAGNOSTICS, O_MOTOR
from firmware_sim.core.guidance import P_VX, P_VY, P_VZ, P_X, P_Y, P_Z
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.model import (
    M_ANG_DRAG_Z,
    M_ARM_LENGTH,
    M_DRAG_FACTOR,
    M_DRAG_X,
    M_DRAG_Y,
    M_GRAVITY,
    M_INERTIA_X,
    M_INERTIA_Y,
    M_INERTIA_Z,
    M_MASS,
    M_ROTOR_INERTIA,
    M_SPEED_MAX,
    M_SPEED_MIN,
    M_THRUST_FACTOR,
    M_THRUST_MAX,
)
from firmware_sim.core.smc import DIAGNOSTIC_SIZE
from firmware_sim.core.state import (
    S_PITCH,
    S_PITCH_RATE,
    S_ROLL,
    S_ROLL_RATE,
    S_VX,
    S_VY,
    S_VZ,
    S_X,
    S_Y,
    S_YAW,
    S_YAW_RATE,
    S_Z,
)

PAIR_ROLL = 0
"""Motor 1 or 3 lost: motors 2 and 4 fly, the law acts on roll (U2), the vehicle spins ψ̇ < 0."""
PAIR_PITCH = 1
"""Motor 2 or 4 lost: motors 1 and 3 fly, the law acts on pitch (U3), the vehicle spins ψ̇ > 0."""
PAIR_COUNT = 2

FEEDBACK_SIZE = 8
"""Feedback quantities: p_b (2), v_b (2) in the heading frame, φ, θ, φ̇, θ̇."""
SPIN_POINTS = 20
"""Points of the gain schedule over the spin speed."""
SPIN_STEP = 1.5
"""rad/s between points; the grid is SPIN_STEP·(1..SPIN_POINTS), 1.5 to 30 rad/s."""
MIN_COUPLING = 0.9
"""rad/s: grid points with |k| below this are filled by interpolation (k⁻¹ maps the gains)."""

# Gain vector slots.
RG_HEIGHT_KP = 0
"""1/s²: height error to vertical acceleration."""
RG_HEIGHT_KD = 1
"""1/s: vertical velocity error to vertical acceleration."""
RG_HEIGHT_KI = 2
"""1/s³: integrated height error to vertical acceleration."""
RG_HEIGHT_ERROR_LIMIT = 3
"""m: the height error the height loop acts on is clipped to this (bounds climb and descent)."""
RG_POSITION_ERROR_LIMIT = 4
"""m: the horizontal position error the LQR acts on is clipped to this length."""
RG_VELOCITY_ERROR_LIMIT = 5
"""m/s: the horizontal velocity error the LQR acts on is clipped to this length."""
RG_SPINUP_SPIN = 6
"""rad/s: the spin speed at which the spin-up stage hands over to the LQR (once, latched)."""
RG_SPINUP_REGULARISATION = 7
"""rad/s: k_s of the spin-up stage's regularised inverse k/(k² + k_s²)."""
RG_SPINUP_RATE = 8
"""1/s: λ, the spin-up stage asks the unactuated angle for a rate −λ·angle."""
RG_SPINUP_BANDWIDTH = 9
"""rad/s: ω of the spin-up stage's PD on the actuated angle (damping 0.8)."""
RG_SPINUP_ANGLE_LIMIT = 10
"""rad: the spin-up stage's actuated-angle target is clipped to this."""
RG_TABLE = 12
"""The schedules: pair, then spin point, then the 8 feedback gains (N per unit)."""
RELAXED_GAIN_SIZE = RG_TABLE + PAIR_COUNT * SPIN_POINTS * FEEDBACK_SIZE

RM_HEIGHT_INTEGRAL = 0
"""∫(z_d − z) dt, m·s."""
RM_SPUN_UP = 1
"""1.0 once the spin-up stage has handed over to the LQR."""
RELAXED_MEMORY_SIZE = 2

SPINUP_DAMPING = 0.8
"""ζ of the spin-up stage's PD on the actuated angle."""

HEIGHT_INTEGRAL_LIMIT = 2.0
"""m·s: the height integral is kept within ±this (the thrust bound could wind it up)."""

DEFAULT_WEIGHTS = (1.0, 1.0, 1.0, 1.0)
"""LQR weights: position (1/m²), velocity (s²/m²), angle (1/rad²), effort (1/N²)."""


@kernel
def coupling_one(model: FloatArray, pair: int, spin: float) -> float:
    """k of the analysis (rad/s) at spin speed ``spin`` and the equilibrium γ (kernel form)."""
    weight = model[M_MASS] * model[M_GRAVITY]
    gamma = 2.0 * math.sqrt(weight / (2.0 * model[M_THRUST_FACTOR]))
    sign = -1.0 if pair == PAIR_ROLL else 1.0
    ix = model[M_INERTIA_X]
    body: float = (model[M_INERTIA_Y] - model[M_INERTIA_Z]) / ix * sign * spin
    rotors: float = model[M_ROTOR_INERTIA] / ix * sign * gamma
    return body + rotors


def equilibrium(model: FloatArray) -> tuple[float, float, float]:
    """(Ω of each flying rotor rad/s, spin speed |ψ̇| rad/s, |γ| rad/s) of the relaxed hover."""
    weight = model[M_MASS] * model[M_GRAVITY]
    speed = math.sqrt(weight / (2.0 * model[M_THRUST_FACTOR]))
    yaw_torque = model[M_DRAG_FACTOR] * weight / model[M_THRUST_FACTOR]
    spin = math.sqrt(yaw_torque / model[M_ANG_DRAG_Z])
    return speed, spin, 2.0 * speed


def coupling(model: FloatArray, pair: int, spin: float) -> float:
    """k of the analysis (rad/s) at spin speed ``spin`` and the equilibrium γ, for ``pair``.

    For the roll pair ψ̇ = −spin and γ = −2Ω; for the pitch pair ψ̇ = +spin, γ = +2Ω.
    """
    return float(coupling_one(model, pair, spin))


def reduced_system(
    model: FloatArray, pair: int, spin: float
) -> tuple[FloatArray, FloatArray, float]:
    """(A (7, 7), B (7, 1), k) of the analysis' 7-state system at spin speed ``spin``.

    Roll pair: y = [p_bx, p_by, v_bx, v_by, φ̃, θ, φ̇], input U2. Pitch pair, by the same
    derivation with the roles of the axes exchanged (the invariant is φ̇ − kθ, θ̃ = φ̇/k):
    y = [p_bx, p_by, v_bx, v_by, φ, θ̃, θ̇], input U3.
    """
    k = coupling(model, pair, spin)
    r = -spin if pair == PAIR_ROLL else spin
    g = model[M_GRAVITY]
    a = np.zeros((7, 7))
    b = np.zeros((7, 1))
    a[0, 1] = r
    a[0, 2] = 1.0
    a[1, 0] = -r
    a[1, 3] = 1.0
    a[2, 2] = -model[M_DRAG_X] / model[M_MASS]
    a[2, 3] = r
    a[3, 2] = -r
    a[3, 3] = -model[M_DRAG_Y] / model[M_MASS]
    a[2, 5] = g  # a_bx = g·θ
    a[3, 4] = -g  # a_by = −g·φ
    if pair == PAIR_ROLL:
        a[4, 6] = 1.0  # φ̃' = φ̇
        a[5, 4] = -k  # θ' = −k·φ̃
        a[6, 4] = -k * k  # φ̈ = −k²·φ̃ + (l/I_x)·u
        b[6, 0] = model[M_ARM_LENGTH] / model[M_INERTIA_X]
    else:
        a[4, 5] = k  # φ' = φ̇ = k·θ̃
        a[5, 6] = 1.0  # θ̃' = θ̇
        a[6, 5] = -k * k  # θ̈ = −k²·θ̃ + (l/I_y)·u
        b[6, 0] = model[M_ARM_LENGTH] / model[M_INERTIA_Y]
    return a, b, k


def lqr(a: FloatArray, b: FloatArray, q: FloatArray, r: FloatArray) -> FloatArray:
    """Continuous-time LQR gain K (m, n) with u = −K·x, from the Hamiltonian's stable subspace.

    Raises ValueError when (A, B) has no stabilising solution (an uncontrollable unstable or
    marginal mode: the stable subspace is then not n-dimensional).
    """
    n = a.shape[0]
    r_inverse = np.linalg.inv(r)
    hamiltonian = np.block([[a, -b @ r_inverse @ b.T], [-q, -a.T]])
    values, vectors = np.linalg.eig(hamiltonian)
    stable = vectors[:, values.real < -1e-9]
    if stable.shape[1] != n:
        raise ValueError(f"no stabilising LQR solution: {stable.shape[1]} stable modes of {n}")
    riccati = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    gain: FloatArray = r_inverse @ b.T @ riccati
    return gain


def feedback_gains(
    model: FloatArray, pair: int, spin: float, weights: tuple[float, float, float, float]
) -> FloatArray:
    """The 8 gains on [p_bx, p_by, v_bx, v_by, φ, θ, φ̇, θ̇] at spin speed ``spin``."""
    position, velocity, angle, effort = weights
    a, b, k = reduced_system(model, pair, spin)
    q = np.diag([position, position, velocity, velocity, angle, angle, 0.0])
    reduced = lqr(a, b, q, np.array([[effort]]))[0]
    full = np.zeros(FEEDBACK_SIZE)
    full[0:4] = reduced[0:4]
    if pair == PAIR_ROLL:
        # y = [.., φ̃, θ, φ̇] with φ̃ = −θ̇/k: φ itself is not fed back (its part is the invariant).
        full[5] = reduced[5]
        full[6] = reduced[6]
        full[7] = -reduced[4] / k
    else:
        # y = [.., φ, θ̃, θ̇] with θ̃ = φ̇/k.
        full[4] = reduced[4]
        full[6] = reduced[5] / k
        full[7] = reduced[6]
    return full


def spin_grid() -> FloatArray:
    """The schedule's spin speeds, rad/s."""
    return SPIN_STEP * np.arange(1, SPIN_POINTS + 1, dtype=np.float64)


def relaxed_gains(
    model: FloatArray,
    weights: tuple[float, float, float, float] = DEFAULT_WEIGHTS,
    height_kp: float = 4.0,
    height_kd: float = 3.0,
    height_ki: float = 1.0,
    height_error_limit: float = 1.0,
    position_error_limit: float = 2.0,
    velocity_error_limit: float = 2.0,
    spinup_spin: float = 14.0,
    spinup_regularisation: float = 2.0,
    spinup_rate: float = 2.0,
    spinup_bandwidth: float = 25.0,
    spinup_angle_limit: float = 0.6,
) -> FloatArray:
    """The relaxed-hover gain vector (``RELAXED_GAIN_SIZE``) for ``model`` (its vector).

    Solves the LQR at every point of the spin grid for both flying pairs (a few ms).
    """
    gains = np.zeros(RELAXED_GAIN_SIZE)
    gains[RG_HEIGHT_KP] = height_kp
    gains[RG_HEIGHT_KD] = height_kd
    gains[RG_HEIGHT_KI] = height_ki
    gains[RG_HEIGHT_ERROR_LIMIT] = height_error_limit
    gains[RG_POSITION_ERROR_LIMIT] = position_error_limit
    gains[RG_VELOCITY_ERROR_LIMIT] = velocity_error_limit
    gains[RG_SPINUP_SPIN] = spinup_spin
    gains[RG_SPINUP_REGULARISATION] = spinup_regularisation
    gains[RG_SPINUP_RATE] = spinup_rate
    gains[RG_SPINUP_BANDWIDTH] = spinup_bandwidth
    gains[RG_SPINUP_ANGLE_LIMIT] = spinup_angle_limit
    grid = spin_grid()
    for pair in range(PAIR_COUNT):
        table = np.full((SPIN_POINTS, FEEDBACK_SIZE), np.nan)
        valid = np.array([abs(coupling(model, pair, s)) >= MIN_COUPLING for s in grid])
        for point in np.flatnonzero(valid):
            table[point] = feedback_gains(model, pair, float(grid[point]), weights)
        for column in range(FEEDBACK_SIZE):
            table[~valid, column] = np.interp(grid[~valid], grid[valid], table[valid, column])
        start = RG_TABLE + pair * SPIN_POINTS * FEEDBACK_SIZE
        gains[start : start + SPIN_POINTS * FEEDBACK_SIZE] = table.ravel()
    return gains


def new_relaxed_memory(batch: int = 1) -> FloatArray:
    """(B, RELAXED_MEMORY_SIZE) memory before the law first runs: integral zero, spinning up."""
    return np.zeros((batch, RELAXED_MEMORY_SIZE))


@kernel
def clip_length(x: float, y: float, limit: float) -> tuple[float, float]:
    """(x, y) scaled down to length ``limit`` when longer."""
    length = math.sqrt(x * x + y * y)
    if length <= limit:
        return x, y
    scale = limit / length
    return x * scale, y * scale


@kernel
def spinup_one(
    state: FloatArray, gains: FloatArray, model: FloatArray, pair: int, spin: float
) -> float:
    """The spin-up stage's differential force (N): keep the invariant from growing.

    Roll pair: θ̇ = C − kφ with C = θ̇ + kφ conserved while k holds still, so the actuated
    angle φ is steered to (C + λθ)/k, which asks θ̇ = −λθ, through the regularised inverse
    k/(k² + k_s²) (k passes zero as the vehicle spins up: there φ is steered to zero, which
    then costs nothing, since a roll rate then no longer couples into pitch), by a PD on φ.
    Pitch pair, the axes exchanged: φ̇ = C' + kθ with C' = φ̇ − kθ, θ steered to −(C' + λφ)/k.
    """
    k = coupling_one(model, pair, max(spin, 0.0))
    inverse = k / (k * k + gains[RG_SPINUP_REGULARISATION] * gains[RG_SPINUP_REGULARISATION])
    rate = gains[RG_SPINUP_RATE]
    if pair == PAIR_ROLL:
        invariant = state[S_PITCH_RATE] + k * state[S_ROLL]
        target = (invariant + rate * state[S_PITCH]) * inverse
        angle = state[S_ROLL]
        angle_rate = state[S_ROLL_RATE]
        inertia = model[M_INERTIA_X]
    else:
        invariant = state[S_ROLL_RATE] - k * state[S_PITCH]
        target = -(invariant + rate * state[S_ROLL]) * inverse
        angle = state[S_PITCH]
        angle_rate = state[S_PITCH_RATE]
        inertia = model[M_INERTIA_Y]
    limit = gains[RG_SPINUP_ANGLE_LIMIT]
    target = min(max(target, -limit), limit)
    bandwidth = gains[RG_SPINUP_BANDWIDTH]
    acceleration = bandwidth * bandwidth * (target - angle) - (
        2.0 * SPINUP_DAMPING * bandwidth * angle_rate
    )
    force: float = inertia / model[M_ARM_LENGTH] * acceleration
    return force


@kernel
def relaxed_tick_one(
    state: FloatArray,
    setpoint: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    dead_motor: int,
    dt: float,
    memory: FloatArray,
    control: FloatArray,
) -> None:
    """One tick of relaxed hover with motor ``dead_motor`` (1..4) lost.

    Reads the state (12,) and setpoint (10,) the controller sees and the gain vector
    (``RELAXED_GAIN_SIZE``); advances ``memory`` (``RELAXED_MEMORY_SIZE``) and fills
    ``control`` (``control.CONTROL_OUTPUT_SIZE``) as ``controller_tick_one`` does: the rotor
    speeds (the dead motor and its opposite 0: stopped), the controls they give healthy, the
    attitude target (level at the current heading) and zero SMC diagnostics.
    """
    pair = PAIR_ROLL if dead_motor == 1 or dead_motor == 3 else PAIR_PITCH
    # Height: PID with the tilt compensated.
    height_error = setpoint[P_Z] - state[S_Z]
    limit = gains[RG_HEIGHT_ERROR_LIMIT]
    clipped = min(max(height_error, -limit), limit)
    if abs(height_error) <= limit:
        # Integrating only near the reference keeps a long climb or descent at the pace the
        # clipped error sets (k_p·limit/k_d), instead of winding the integral up on the way.
        integral = memory[RM_HEIGHT_INTEGRAL] + height_error * dt
        memory[RM_HEIGHT_INTEGRAL] = min(
            max(integral, -HEIGHT_INTEGRAL_LIMIT), HEIGHT_INTEGRAL_LIMIT
        )
    vertical = (
        gains[RG_HEIGHT_KP] * clipped
        + gains[RG_HEIGHT_KD] * (setpoint[P_VZ] - state[S_VZ])
        + gains[RG_HEIGHT_KI] * memory[RM_HEIGHT_INTEGRAL]
    )
    tilt_cos = max(math.cos(state[S_ROLL]) * math.cos(state[S_PITCH]), 0.5)
    mass = model[M_MASS]
    collective = mass * max(model[M_GRAVITY] + vertical, 0.0) / tilt_cos
    collective = min(collective, model[M_THRUST_MAX])
    # Horizontal errors in the heading frame.
    cos_yaw = math.cos(state[S_YAW])
    sin_yaw = math.sin(state[S_YAW])
    ex, ey = clip_length(
        state[S_X] - setpoint[P_X], state[S_Y] - setpoint[P_Y], gains[RG_POSITION_ERROR_LIMIT]
    )
    evx, evy = clip_length(
        state[S_VX] - setpoint[P_VX],
        state[S_VY] - setpoint[P_VY],
        gains[RG_VELOCITY_ERROR_LIMIT],
    )
    feedback = (
        cos_yaw * ex + sin_yaw * ey,
        -sin_yaw * ex + cos_yaw * ey,
        cos_yaw * evx + sin_yaw * evy,
        -sin_yaw * evx + cos_yaw * evy,
        state[S_ROLL],
        state[S_PITCH],
        state[S_ROLL_RATE],
        state[S_PITCH_RATE],
    )
    spin = -state[S_YAW_RATE] if pair == PAIR_ROLL else state[S_YAW_RATE]
    if memory[RM_SPUN_UP] == 0.0 and spin >= gains[RG_SPINUP_SPIN]:
        memory[RM_SPUN_UP] = 1.0
    if memory[RM_SPUN_UP] == 0.0:
        differential = spinup_one(state, gains, model, pair, spin)
    else:
        differential = 0.0
        # Gains interpolated at the measured spin speed (the pair's sense of rotation > 0).
        position = min(max(spin / SPIN_STEP - 1.0, 0.0), SPIN_POINTS - 1.0)
        low = min(int(position), SPIN_POINTS - 2)
        fraction = position - low
        base = RG_TABLE + pair * SPIN_POINTS * FEEDBACK_SIZE + low * FEEDBACK_SIZE
        for i in range(FEEDBACK_SIZE):
            gain = (1.0 - fraction) * gains[base + i] + fraction * gains[base + FEEDBACK_SIZE + i]
            differential -= gain * feedback[i]
    # Two rotors: Ω² = (U1 ± u)/(2b) on the pair's + and − rotor.
    b = model[M_THRUST_FACTOR]
    low_square = model[M_SPEED_MIN] * model[M_SPEED_MIN]
    high_square = model[M_SPEED_MAX] * model[M_SPEED_MAX]
    plus_square = min(max(0.5 * (collective + differential) / b, low_square), high_square)
    minus_square = min(max(0.5 * (collective - differential) / b, low_square), high_square)
    speeds = control[O_MOTOR : O_MOTOR + MOTOR_COUNT]
    for i in range(MOTOR_COUNT):
        speeds[i] = 0.0
    if pair == PAIR_ROLL:
        speeds[3] = math.sqrt(plus_square)  # U2 = b(Ω4² − Ω2²)
        speeds[1] = math.sqrt(minus_square)
    else:
        speeds[2] = math.sqrt(plus_square)  # U3 = b(Ω3² − Ω1²)
        speeds[0] = math.sqrt(minus_square)
    s1 = speeds[0] * speeds[0]
    s2 = speeds[1] * speeds[1]
    s3 = speeds[2] * speeds[2]
    s4 = speeds[3] * speeds[3]
    control[O_CONTROLS] = collective
    control[O_CONTROLS + 1] = differential if pair == PAIR_ROLL else b * (s4 - s2)
    control[O_CONTROLS + 2] = differential if pair == PAIR_PITCH else b * (s3 - s1)
    control[O_CONTROLS + 3] = model[M_DRAG_FACTOR] * (s1 - s2 + s3 - s4)
    control[O_ATTITUDE_TARGET] = 0.0
    control[O_ATTITUDE_TARGET + 1] = 0.0
    control[O_ATTITUDE_TARGET + 2] = state[S_YAW]
    for i in range(DIAGNOSTIC_SIZE):
        control[O_DIAGNOSTICS + i] = 0.0
