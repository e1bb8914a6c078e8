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

from firmware_sim.core._jit import kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.model import (
    M_DRAG_FACTOR,
    M_SPEED_MAX,
    M_SPEED_MIN,
    M_THRUST_FACTOR,
    M_THRUST_MAX,
)

MOTOR_COUNT = 4


@kernel
def mix_speeds(
    u1: float,
    u2: float,
    u3: float,
    u4: float,
    b: float,
    d: float,
    speed_min: float,
    speed_max: float,
) -> tuple[float, float, float, float]:
    """Rotor speeds Ω1..Ω4 rad/s for controls U1 N, U2 N, U3 N, U4 N·m, clamped: the equation
    itself, on one vehicle's scalars (inlined into the lane loop of ``control``)."""
    total = u1 / b  # Σ Ω²
    roll = u2 / b  # Ω4² − Ω2²
    pitch = u3 / b  # Ω3² − Ω1²
    yaw = u4 / d  # (Ω1² + Ω3²) − (Ω2² + Ω4²)
    odd = 0.5 * (total + yaw)  # Ω1² + Ω3²
    even = 0.5 * (total - yaw)  # Ω2² + Ω4²
    low = speed_min * speed_min
    high = speed_max * speed_max
    return (
        math.sqrt(min(max(0.5 * (odd - pitch), low), high)),
        math.sqrt(min(max(0.5 * (even - roll), low), high)),
        math.sqrt(min(max(0.5 * (odd + pitch), low), high)),
        math.sqrt(min(max(0.5 * (even + roll), low), high)),
    )


@kernel
def delivered_controls(
    w1: float,
    w2: float,
    w3: float,
    w4: float,
    e1: float,
    e2: float,
    e3: float,
    e4: float,
    b: float,
    d: float,
    thrust_max: float,
) -> tuple[float, float, float, float, float]:
    """(U1, U2, U3, U4, γ) that rotors at speeds Ω1..Ω4 with effectiveness e1..e4 deliver;
    γ = Ω1 − Ω2 + Ω3 − Ω4, U1 bounded to ``thrust_max``."""
    t1 = e1 * w1 * w1
    t2 = e2 * w2 * w2
    t3 = e3 * w3 * w3
    t4 = e4 * w4 * w4
    return (
        min(b * (t1 + t2 + t3 + t4), thrust_max),
        b * (t4 - t2),
        b * (t3 - t1),
        d * (t1 - t2 + t3 - t4),
        w1 - w2 + w3 - w4,
    )


@kernel
def mix_one(controls: FloatArray, model: FloatArray, speed_out: FloatArray) -> None:
    """Rotor speeds (4,) rad/s for controls (4,) [U1 N, U2 N, U3 N, U4 N·m], clamped."""
    speeds = mix_speeds(
        controls[0],
        controls[1],
        controls[2],
        controls[3],
        model[M_THRUST_FACTOR],
        model[M_DRAG_FACTOR],
        model[M_SPEED_MIN],
        model[M_SPEED_MAX],
    )
    for i in range(MOTOR_COUNT):
        speed_out[i] = speeds[i]


@kernel
def rotor_controls_one(
    speed: FloatArray,
    effectiveness: FloatArray,
    model: FloatArray,
    thrust_max: float,
    controls_out: FloatArray,
) -> float:
    """Controls (4,) that rotors at ``speed`` (4,) rad/s deliver; returns γ = Ω1 − Ω2 + Ω3 − Ω4.

    ``effectiveness`` (4,) in [0, 1] scales each rotor's thrust and reaction torque (eq. 9).
    Collective thrust is bounded to ``thrust_max`` N (the plant passes the model's 15.7 N).
    """
    delivered = delivered_controls(
        speed[0],
        speed[1],
        speed[2],
        speed[3],
        effectiveness[0],
        effectiveness[1],
        effectiveness[2],
        effectiveness[3],
        model[M_THRUST_FACTOR],
        model[M_DRAG_FACTOR],
        thrust_max,
    )
    for i in range(MOTOR_COUNT):
        controls_out[i] = delivered[i]
    return delivered[4]


@kernel
def mix(controls: FloatArray, model: FloatArray) -> FloatArray:
    """Batch form of :func:`mix_one`: controls (B, 4) to rotor speeds (B, 4) rad/s."""
    speeds = np.empty_like(controls)
    for row in range(controls.shape[0]):
        mix_one(controls[row], model, speeds[row])
    return speeds


@kernel
def rotor_controls(speed: FloatArray, model: FloatArray) -> FloatArray:
    """Batch form of :func:`rotor_controls_one` for healthy rotors: (B, 4) speeds to controls."""
    controls = np.empty_like(speed)
    healthy = np.ones(MOTOR_COUNT)
    for row in range(speed.shape[0]):
        rotor_controls_one(speed[row], healthy, model, model[M_THRUST_MAX], controls[row])
    return controls
