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

from firmware_sim.core._jit import inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.lanes import LANES, arctan, gather, scatter, sincos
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
"""Parameters: height (m), height step (m), roll, pitch, yaw steps (rad), step time (s)."""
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


RB_PARAMS = 0
"""Reference block (``lanes`` layout): parameters (8) per lane from this slot."""
RB_SETPOINT = RB_PARAMS + REFERENCE_PARAM_SIZE
"""Setpoint (10) per lane from this slot."""
REFERENCE_BLOCK_SIZE = (RB_SETPOINT + SETPOINT_SIZE) * LANES


@kernel
def reference_block(kind: int, block: FloatArray, time_s: float, lanes: int) -> None:
    """The setpoints of reference ``kind`` at ``time_s`` from the parameters, of every lane
    (``lanes`` = LANES) or of lane 0 alone (``lanes`` = 1)."""
    # The lane count stays a run-time value here, unlike in the other block kernels: with a
    # constant four these loops are small enough for LLVM to unroll them before the loop
    # vectorizer sees them, and numba leaves the straight-line vectorizer off (``lanes``).
    reference_lanes(kind, block, time_s, lanes)


@inline_kernel
def reference_lanes(kind: int, block: FloatArray, time_s: float, lanes: int) -> None:
    """The body of :func:`reference_block` for the first ``lanes`` lanes."""
    for i in range(SETPOINT_SIZE * LANES):
        block[RB_SETPOINT * LANES + i] = 0.0
    p = RB_PARAMS * LANES
    out = RB_SETPOINT * LANES
    if kind == REF_HOVER:
        for lane in range(lanes):
            block[out + P_X * LANES + lane] = block[p + 0 * LANES + lane]
            block[out + P_Y * LANES + lane] = block[p + 1 * LANES + lane]
            block[out + P_Z * LANES + lane] = block[p + 2 * LANES + lane]
            block[out + P_YAW * LANES + lane] = block[p + 3 * LANES + lane]
    elif kind == REF_STEP:
        for lane in range(lanes):
            stepped = 1.0 if time_s >= block[p + 6 * LANES + lane] else 0.0
            for axis in range(3):
                block[out + (P_X + axis) * LANES + lane] = (
                    block[p + axis * LANES + lane] + stepped * block[p + (3 + axis) * LANES + lane]
                )
            block[out + P_YAW * LANES + lane] = block[p + 7 * LANES + lane]
    elif kind == REF_HELIX:
        for lane in range(lanes):
            radius = block[p + 2 * LANES + lane]
            rate = block[p + 3 * LANES + lane]
            sine, cosine = sincos(rate * time_s)
            block[out + P_X * LANES + lane] = block[p + 0 * LANES + lane] + radius * cosine
            block[out + P_Y * LANES + lane] = block[p + 1 * LANES + lane] + radius * sine
            climb = block[p + 4 * LANES + lane]
            block[out + P_Z * LANES + lane] = block[p + 5 * LANES + lane] + climb * time_s
            block[out + P_VX * LANES + lane] = -radius * rate * sine
            block[out + P_VY * LANES + lane] = radius * rate * cosine
            block[out + P_VZ * LANES + lane] = climb
            block[out + P_YAW * LANES + lane] = block[p + 6 * LANES + lane]
    else:  # REF_ATTITUDE_STEP
        for lane in range(lanes):
            stepped = 1.0 if time_s >= block[p + 5 * LANES + lane] else 0.0
            block[out + P_Z * LANES + lane] = (
                block[p + 0 * LANES + lane] + stepped * block[p + 1 * LANES + lane]
            )
            block[out + P_DIRECT * LANES + lane] = 1.0
            block[out + P_ROLL * LANES + lane] = stepped * block[p + 2 * LANES + lane]
            block[out + P_PITCH * LANES + lane] = stepped * block[p + 3 * LANES + lane]
            block[out + P_YAW * LANES + lane] = stepped * block[p + 4 * LANES + lane]


@kernel
def reference_one(kind: int, params: FloatArray, time_s: float, setpoint_out: FloatArray) -> None:
    """Fill ``setpoint_out`` (10,) with reference ``kind`` at ``time_s``: a batch of one."""
    block = np.empty(REFERENCE_BLOCK_SIZE)
    scatter(params, block, RB_PARAMS, 0)
    reference_block(kind, block, time_s, 1)
    gather(block, RB_SETPOINT, 0, setpoint_out)


@inline_kernel
def attitude_target(
    position_error_x: float,
    position_error_y: float,
    position_error_z: float,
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
) -> tuple[float, float]:
    """Desired (roll, pitch) rad of eqs (34)-(37) from the position error (setpoint − position,
    m) and the velocity (m/s) of one vehicle (inlined into the lane loop of ``control``)."""
    ax = kp_x * position_error_x - kd_x * vx
    ay = kp_y * position_error_y - kd_y * vy
    az = kp_z * position_error_z - kd_z * vz
    lift = max(az + gravity, 0.5 * gravity)
    roll = arctan(-ay / math.sqrt(ax * ax + lift * lift))
    pitch = arctan(ax / lift)
    return min(max(roll, -tilt), tilt), min(max(pitch, -tilt), tilt)


@kernel
def attitude_target_one(
    state: FloatArray,
    setpoint: FloatArray,
    position_gains: FloatArray,
    gravity: float,
    attitude_out: FloatArray,
) -> None:
    """Desired roll, pitch, yaw (3,) rad from the position PD loop of eqs (34)-(37)."""
    attitude_out[2] = setpoint[P_YAW]
    if setpoint[P_DIRECT] != 0.0:
        attitude_out[0] = setpoint[P_ROLL]
        attitude_out[1] = setpoint[P_PITCH]
        return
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
    )


@kernel
def reference(kind: int, params: FloatArray, time_s: float) -> FloatArray:
    """Batch form of :func:`reference_one`: parameters (B, 8) to setpoints (B, 10)."""
    setpoints = np.empty((params.shape[0], SETPOINT_SIZE))
    for row in range(params.shape[0]):
        reference_one(kind, params[row], time_s, setpoints[row])
    return setpoints
