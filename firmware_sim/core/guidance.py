"""References and the position loop: where the vehicle should be, and which attitude gets it there.

A *setpoint* (the ``P_*`` slots, ``SETPOINT_SIZE``) is what guidance hands the controller each
tick: position and velocity in the world frame (z up), a yaw, and optionally an attitude given
directly (the tuning step test of section 3.2 bypasses the position loop).

References (``REF_*``), each a function of time with a small parameter vector:
- hover at a point;
- step: hold a start point, then jump by an offset at a step time;
- helix of eqs (31)-(33): x = 10 cos(0.1 t) + 10, y = 10 sin(0.1 t) + 10, z = 0.1 t (centre,
  radius, angular rate, climb rate and start height are parameters);
- attitude step, the paper's tuning test: z steps by 1 m and φ, θ, ψ by 0.3 rad at once.

Position loop, eqs (34)-(37): ï = k_p (i_d − i) − k_d i̇ for i in x, y, z (the paper feeds back
the vehicle's velocity, not the velocity error, so the vehicle lags a moving reference by
k_d·v/k_p: 1.5 m on the helix at 1 m/s), then
    φ_d = atan(−ÿ / √(ẍ² + (z̈ + g)²)),  θ_d = atan(ẍ / (z̈ + g)),  ψ_d = 0,
each limited to ±0.31 rad. These follow from eqs (1)-(2) at ψ = 0. One guard the paper does
not need on its helix: z̈ + g is kept at or above g/2, so that a large downward command cannot
flip the sign of the tilt.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import allocating_kernel, inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.lanes import atan, sincos
from firmware_sim.core.state import S_VX, S_VY, S_VZ, S_X, S_Y, S_Z

P_X, P_Y, P_Z = 0, 1, 2
P_VX, P_VY, P_VZ = 3, 4, 5
P_YAW = 6
P_DIRECT = 7
"""1.0 when P_ROLL and P_PITCH give the attitude directly and the position loop is bypassed."""
P_ROLL = 8
P_PITCH = 9
SETPOINT_SIZE = 10

REF_HOVER = 0
"""Parameters: x, y, z (m), yaw (rad)."""
REF_STEP = 1
"""Parameters: start x, y, z (m), offset x, y, z (m), step time (s), yaw (rad)."""
REF_HELIX = 2
"""Parameters: centre x, centre y (m), radius (m), angular rate (rad/s), climb rate (m/s),
start height (m), yaw (rad)."""
REF_ATTITUDE_STEP = 3
"""Parameters: height (m), height step (m), roll, pitch, yaw steps (rad), step time (s), delay
(s) of the attitude steps after the height step (0: all four at once)."""
REFERENCE_KINDS = {
    "hover": REF_HOVER,
    "step": REF_STEP,
    "helix": REF_HELIX,
    "attitude-step": REF_ATTITUDE_STEP,
}
REFERENCE_PARAM_SIZE = 8

PAPER_HELIX = np.array([10.0, 10.0, 10.0, 0.1, 0.1, 0.0, 0.0, 0.0])
"""Eqs (31)-(33)."""
PAPER_TUNING_STEP = np.array([1.0, 1.0, 0.3, 0.3, 0.3, 0.0, 0.0, 0.0])
"""Section 3.2: from hover at 1 m, +1 m in z and +0.3 rad in φ, θ, ψ at t = 0."""

G_POSITION_KP = 0
G_POSITION_KD = 3
G_TILT_MAX = 6
POSITION_GAIN_SIZE = 7


@inline_kernel
def setpoint_at(
    kind: int,
    p0: float,
    p1: float,
    p2: float,
    p3: float,
    p4: float,
    p5: float,
    p6: float,
    p7: float,
    time_s: float,
) -> tuple[float, float, float, float, float, float, float, float, float, float]:
    """The setpoint (10, ``P_*`` order) of reference ``kind`` with parameters p0..p7 at
    ``time_s``.

    Every kind is computed and ``kind`` selects one, component by component: straight-line
    code, so that a loop over a block of vehicles vectorizes (``core.lanes``; the helix' sine
    and cosine are ``lanes.sincos``'); the others cost a few flops.
    """
    # hover: x, y, z, yaw
    # step: start x, y, z, offset x, y, z, step time, yaw
    stepped = 1.0 if time_s >= p6 else 0.0
    # helix: centre x, y, radius, angular rate, climb rate, start height, yaw
    sine, cosine = sincos(p3 * time_s)
    # attitude step: height, height step, roll, pitch, yaw steps, step time, delay
    climbed = 1.0 if time_s >= p5 else 0.0
    tilted = 1.0 if time_s >= p5 + p6 else 0.0
    hover = kind == REF_HOVER
    step = kind == REF_STEP
    helix = kind == REF_HELIX
    attitude = not (hover or step or helix)
    x = p0 if hover else (p0 + stepped * p3 if step else (p0 + p2 * cosine if helix else 0.0))
    y = p1 if hover else (p1 + stepped * p4 if step else (p1 + p2 * sine if helix else 0.0))
    z = p2 if hover else (p2 + stepped * p5 if step else (p5 + p4 * time_s if helix else 0.0))
    z = p0 + climbed * p1 if attitude else z
    yaw = p3 if hover else (p7 if step else (p6 if helix else tilted * p4))
    return (
        x,
        y,
        z,
        -p2 * p3 * sine if helix else 0.0,
        p2 * p3 * cosine if helix else 0.0,
        p4 if helix else 0.0,
        yaw,
        1.0 if attitude else 0.0,
        tilted * p2 if attitude else 0.0,
        tilted * p3 if attitude else 0.0,
    )


@kernel
def reference_one(kind: int, params: FloatArray, time_s: float, setpoint_out: FloatArray) -> None:
    """Fill ``setpoint_out`` (10,) with reference ``kind`` at ``time_s``
    (:func:`setpoint_at`)."""
    setpoint = setpoint_at(
        kind,
        params[0],
        params[1],
        params[2],
        params[3],
        params[4],
        params[5],
        params[6],
        params[7],
        time_s,
    )
    for i in range(SETPOINT_SIZE):
        setpoint_out[i] = setpoint[i]


@inline_kernel
def attitude_target(
    offset_x: float,
    offset_y: float,
    offset_z: float,
    vx: float,
    vy: float,
    vz: float,
    kp_x: float,
    kp_y: float,
    kp_z: float,
    kd_x: float,
    kd_y: float,
    kd_z: float,
    tilt: float,
    gravity: float,
    direct: bool,
    direct_roll: float,
    direct_pitch: float,
) -> tuple[float, float]:
    """Desired roll and pitch (rad) of the position PD loop of eqs (34)-(37), from the offset
    setpoint − position (m), the velocity (m/s), the gains and the tilt limit (rad); or, for
    a setpoint that gives the attitude directly (``direct``: its ``P_DIRECT``), its roll and
    pitch.

    The loop is computed either way and the attitude selected, so that a lane loop over it
    vectorizes (``control``); its arctangents are ``lanes.atan``'s for the same reason.
    """
    ax = kp_x * offset_x - kd_x * vx
    ay = kp_y * offset_y - kd_y * vy
    az = kp_z * offset_z - kd_z * vz
    lift = max(az + gravity, 0.5 * gravity)
    roll = min(max(atan(-ay / math.sqrt(ax * ax + lift * lift)), -tilt), tilt)
    pitch = min(max(atan(ax / lift), -tilt), tilt)
    return (direct_roll if direct else roll), (direct_pitch if direct else pitch)


@inline_kernel
def attitude_target_one(
    state: FloatArray,
    setpoint: FloatArray,
    position_gains: FloatArray,
    gravity: float,
    attitude_out: FloatArray,
) -> None:
    """Desired roll, pitch, yaw (3,) rad: :func:`attitude_target` and the setpoint's yaw."""
    attitude_out[2] = setpoint[P_YAW]
    attitude_out[0], attitude_out[1] = attitude_target(
        setpoint[P_X] - state[S_X],
        setpoint[P_Y] - state[S_Y],
        setpoint[P_Z] - state[S_Z],
        state[S_VX],
        state[S_VY],
        state[S_VZ],
        position_gains[G_POSITION_KP],
        position_gains[G_POSITION_KP + 1],
        position_gains[G_POSITION_KP + 2],
        position_gains[G_POSITION_KD],
        position_gains[G_POSITION_KD + 1],
        position_gains[G_POSITION_KD + 2],
        position_gains[G_TILT_MAX],
        gravity,
        setpoint[P_DIRECT] != 0.0,
        setpoint[P_ROLL],
        setpoint[P_PITCH],
    )


@allocating_kernel
def reference(kind: int, params: FloatArray, time_s: float) -> FloatArray:
    """Batch form of :func:`reference_one`: parameters (B, 8) to setpoints (B, 10)."""
    setpoints = np.empty((params.shape[0], SETPOINT_SIZE))
    for row in range(params.shape[0]):
        reference_one(kind, params[row], time_s, setpoints[row])
    return setpoints
