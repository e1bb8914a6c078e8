"""Eq. (8): between the four controls U1..U4 and the four rotor speeds Ω1..Ω4.

    U1 = b(Ω1² + Ω2² + Ω3² + Ω4²)      collective thrust, N
    U2 = b(Ω4² − Ω2²)                  roll force, N (acts with lever arm l in eq. 4)
    U3 = b(Ω3² − Ω1²)                  pitch force, N (lever arm l in eq. 5)
    U4 = d(Ω1² − Ω2² + Ω3² − Ω4²)      yaw torque, N·m

The mixer solves this for Ω² in closed form and clamps each Ω to [Ω_min, Ω_max]: the paper
clips the speeds, never the controls, so the 15.7 N thrust bound is applied by the plant to the
thrust the rotors deliver (see ``dynamics``). The forward map takes a per-rotor effectiveness,
which is where eq. (9)'s loss of thrust effectiveness enters.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import allocating_kernel, inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.model import (
    M_DRAG_FACTOR,
    M_SPEED_MAX,
    M_SPEED_MIN,
    M_THRUST_FACTOR,
    M_THRUST_MAX,
)

MOTOR_COUNT = 4

EFFECTIVENESS_FLOOR = 1e-3
"""Smallest effectiveness the mixer divides by (see :func:`mix_one`)."""


@inline_kernel
def rotor_speeds(
    u1: float,
    u2: float,
    u3: float,
    u4: float,
    eta1: float,
    eta2: float,
    eta3: float,
    eta4: float,
    model: FloatArray,
) -> tuple[float, float, float, float]:
    """Rotor speeds Ω1..Ω4 rad/s for controls [U1 N, U2 N, U3 N, U4 N·m], clamped.

    η1..η4 are the rotors' thrust effectiveness as the caller believes it (ones: healthy, the
    paper's mixer). Eq. (8) with η is linear in η_i·Ω_i², so the same closed form solves for
    η_i·Ω_i² and each square is divided by its η_i before the clamp (an active controller's
    reallocation, ``core.ftc``); dividing by 1.0 is exact, so ones give the healthy mixer bit
    for bit. η_i is floored at ``EFFECTIVENESS_FLOOR``: a dead rotor is commanded to Ω_max
    rather than to infinity.
    """
    b = model[M_THRUST_FACTOR]
    d = model[M_DRAG_FACTOR]
    inverse_b = 1.0 / b  # one division for three (a division costs several multiplications)
    total = u1 * inverse_b  # Σ Ω²
    roll = u2 * inverse_b  # Ω4² − Ω2²
    pitch = u3 * inverse_b  # Ω3² − Ω1²
    yaw = u4 / d  # (Ω1² + Ω3²) − (Ω2² + Ω4²)
    odd = 0.5 * (total + yaw)  # Ω1² + Ω3²
    even = 0.5 * (total - yaw)  # Ω2² + Ω4²
    return (
        _clamped_speed(0.5 * (odd - pitch), eta1, model),
        _clamped_speed(0.5 * (even - roll), eta2, model),
        _clamped_speed(0.5 * (odd + pitch), eta3, model),
        _clamped_speed(0.5 * (even + roll), eta4, model),
    )


@inline_kernel
def _clamped_speed(weighted_square: float, eta: float, model: FloatArray) -> float:
    """Ω from η·Ω², clamped to [Ω_min, Ω_max]."""
    low = model[M_SPEED_MIN] * model[M_SPEED_MIN]
    high = model[M_SPEED_MAX] * model[M_SPEED_MAX]
    square = min(max(weighted_square / max(eta, EFFECTIVENESS_FLOOR), low), high)
    # The clamp is at least Ω_min² ≥ 0 already; abs tells LLVM so, and it then computes the
    # root with the vector instruction instead of calling libm's sqrt, which it must keep
    # for a negative argument (errno) and which keeps the controller's lane loop scalar.
    return math.sqrt(abs(square))


@inline_kernel
def mix_one(
    controls: FloatArray, effectiveness: FloatArray, model: FloatArray, speed_out: FloatArray
) -> None:
    """:func:`rotor_speeds` (4,) rad/s for controls (4,) and ``effectiveness`` (4,)."""
    speeds = rotor_speeds(
        controls[0],
        controls[1],
        controls[2],
        controls[3],
        effectiveness[0],
        effectiveness[1],
        effectiveness[2],
        effectiveness[3],
        model,
    )
    for i in range(MOTOR_COUNT):
        speed_out[i] = speeds[i]


@kernel
def prioritise_controls_one(
    controls: FloatArray, effectiveness: FloatArray, model: FloatArray, controls_out: FloatArray
) -> None:
    """Controls (4,) that the rotors can deliver, giving way collective first, then yaw.

    With T = U1/b, R = U2/b, P = U3/b, Y = U4/d, eq. (8) solved for s_i = η_i·Ω_i² reads
    s_i = T/4 + e_i·Y/4 + a_i (e = +1, −1, +1, −1; a = −P/2, −R/2, P/2, R/2), and a rotor
    can deliver s_i in [η_i·Ω_min², η_i·Ω_max²]. When the commanded controls fit, they are
    returned unchanged. Otherwise roll and pitch are kept (they keep the vehicle upright),
    T is lowered to the largest that fits with Y = 0 (never raised: lifting the collective to
    keep a rotor above Ω_min would make the vehicle climb), and Y is clamped into the range
    that fits with that T: an attitude-first allocation where rotors saturate high, the case
    of a faulty rotor near Ω_max. When not even roll and pitch fit, the controls are returned
    unchanged (the clamp decides, as in the paper's mixer).
    """
    b = model[M_THRUST_FACTOR]
    d = model[M_DRAG_FACTOR]
    inverse_b = 1.0 / b  # as in rotor_speeds
    total = controls[0] * inverse_b
    roll = controls[1] * inverse_b
    pitch = controls[2] * inverse_b
    yaw = controls[3] / d
    low = model[M_SPEED_MIN] * model[M_SPEED_MIN]
    high = model[M_SPEED_MAX] * model[M_SPEED_MAX]
    offsets = (-0.5 * pitch, -0.5 * roll, 0.5 * pitch, 0.5 * roll)
    for i in range(MOTOR_COUNT):
        controls_out[i] = controls[i]
    fits = True
    total_low = -math.inf  # the range of T with Y = 0
    total_high = math.inf
    for i in range(MOTOR_COUNT):
        eta = max(effectiveness[i], EFFECTIVENESS_FLOOR)
        sign = 1.0 if i % 2 == 0 else -1.0
        square = 0.25 * total + 0.25 * sign * yaw + offsets[i]
        if square < eta * low or square > eta * high:
            fits = False
        total_low = max(total_low, 4.0 * (eta * low - offsets[i]))
        total_high = min(total_high, 4.0 * (eta * high - offsets[i]))
    if fits or total_low > total_high:
        return
    # Collective gives way downward only: raising it to keep a rotor above Ω_min would climb
    # (measured: a roll limit cycle under a one-tick link delay took the vehicle to 17 km).
    total = min(total, total_high)
    yaw_low = -math.inf
    yaw_high = math.inf
    for i in range(MOTOR_COUNT):
        eta = max(effectiveness[i], EFFECTIVENESS_FLOOR)
        lowest = 4.0 * (eta * low - offsets[i]) - total
        highest = 4.0 * (eta * high - offsets[i]) - total
        if i % 2 == 0:
            yaw_low = max(yaw_low, lowest)
            yaw_high = min(yaw_high, highest)
        else:
            yaw_low = max(yaw_low, -highest)
            yaw_high = min(yaw_high, -lowest)
    if yaw_low <= yaw_high:
        yaw = min(max(yaw, yaw_low), yaw_high)
    controls_out[0] = b * total
    controls_out[3] = d * yaw


@inline_kernel
def delivered_controls(
    speed1: float,
    speed2: float,
    speed3: float,
    speed4: float,
    eta1: float,
    eta2: float,
    eta3: float,
    eta4: float,
    model: FloatArray,
    thrust_max: float,
) -> tuple[float, float, float, float, float]:
    """Controls U1..U4 that rotors at these speeds (rad/s) deliver, then γ = Ω1 − Ω2 + Ω3 − Ω4.

    η1..η4 in [0, 1] scale each rotor's thrust and reaction torque (eq. 9). Collective thrust
    is bounded to ``thrust_max`` N (the plant passes the model's 15.7 N).
    """
    b = model[M_THRUST_FACTOR]
    d = model[M_DRAG_FACTOR]
    t1 = eta1 * speed1 * speed1
    t2 = eta2 * speed2 * speed2
    t3 = eta3 * speed3 * speed3
    t4 = eta4 * speed4 * speed4
    return (
        min(b * (t1 + t2 + t3 + t4), thrust_max),
        b * (t4 - t2),
        b * (t3 - t1),
        d * (t1 - t2 + t3 - t4),
        speed1 - speed2 + speed3 - speed4,
    )


@inline_kernel
def rotor_controls_one(
    speed: FloatArray,
    effectiveness: FloatArray,
    model: FloatArray,
    thrust_max: float,
    controls_out: FloatArray,
) -> float:
    """:func:`delivered_controls` of rotors at ``speed`` (4,) rad/s and ``effectiveness`` (4,)
    into ``controls_out`` (4,); returns γ."""
    delivered = delivered_controls(
        speed[0],
        speed[1],
        speed[2],
        speed[3],
        effectiveness[0],
        effectiveness[1],
        effectiveness[2],
        effectiveness[3],
        model,
        thrust_max,
    )
    for i in range(MOTOR_COUNT):
        controls_out[i] = delivered[i]
    gamma: float = delivered[MOTOR_COUNT]
    return gamma


@allocating_kernel
def mix(controls: FloatArray, model: FloatArray) -> FloatArray:
    """Batch form of :func:`mix_one`: controls (B, 4) to rotor speeds (B, 4) rad/s."""
    speeds = np.empty_like(controls)
    healthy = np.ones(MOTOR_COUNT)
    for row in range(controls.shape[0]):
        mix_one(controls[row], healthy, model, speeds[row])
    return speeds


@allocating_kernel
def rotor_controls(speed: FloatArray, model: FloatArray) -> FloatArray:
    """Batch form of :func:`rotor_controls_one` for healthy rotors: (B, 4) speeds to controls."""
    controls = np.empty_like(speed)
    healthy = np.ones(MOTOR_COUNT)
    for row in range(speed.shape[0]):
        rotor_controls_one(speed[row], healthy, model, model[M_THRUST_MAX], controls[row])
    return controls
