"""The quadrotor of eqs (1)-(6), integrated with fixed-step RK4, with faults and a ground.

    ẍ = U1/m (sψ sφ + cψ sθ cφ) − K_ftx/m ẋ                                  (1)
    ÿ = U1/m (−cψ sφ + sψ sθ cφ) − K_fty/m ẏ                                 (2)
    z̈ = U1/m cθ cφ − K_ftz/m ż − g                                          (3)
    φ̈ = (I_y − I_z)/I_x θ̇ψ̇ + I_r/I_x θ̇γ − K_fax/I_x φ̇|φ̇| + l U2/I_x          (4)
    θ̈ = (I_z − I_x)/I_y φ̇ψ̇ − I_r/I_y φ̇γ − K_fay/I_y θ̇|θ̇| + l U3/I_y          (5)
    ψ̈ = (I_x − I_y)/I_z φ̇θ̇ − K_faz/I_z ψ̇|ψ̇| + U4/I_z                        (6)

Resolved ambiguities:
- The paper prints the aerodynamic friction as −K·φ̇², which always pushes one way whatever
  the direction of rotation; we use −K·φ̇|φ̇| so friction opposes motion.
- γ = Ω1 − Ω2 + Ω3 − Ω4 is taken from the speeds the rotors actually turn at (after faults).
- Controls are held over a control tick (zero-order hold); the plant splits the tick into
  ``SIM_RATE_HZ / LOOP_RATE_HZ`` RK4 sub-steps and evaluates faults at each sub-step's start.
- Ground: when the model has one, a vehicle that reaches z ≤ 0 rests on it: z = 0, no
  downward or horizontal velocity, level with no rotation. It lifts off as soon as the
  delivered thrust exceeds its weight.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import allocating_kernel, kernel
from firmware_sim.core.arrays import FloatArray, IntArray
from firmware_sim.core.faults import faulted_speeds_one
from firmware_sim.core.mixer import MOTOR_COUNT, rotor_controls_one
from firmware_sim.core.model import (
    M_ANG_DRAG_X,
    M_ANG_DRAG_Y,
    M_ANG_DRAG_Z,
    M_ARM_LENGTH,
    M_DRAG_X,
    M_DRAG_Y,
    M_DRAG_Z,
    M_GRAVITY,
    M_GROUND,
    M_INERTIA_X,
    M_INERTIA_Y,
    M_INERTIA_Z,
    M_MASS,
    M_ROTOR_INERTIA,
    M_THRUST_MAX,
)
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
    STATE_SIZE,
)

PLANT_OUTPUT_SIZE = 9
"""Per-vehicle plant output: delivered speeds (4), delivered controls (4), on-ground flag (1)."""
PLANT_SCRATCH_SHAPE = (8, STATE_SIZE)
"""The scratch :func:`plant_tick_one` and :func:`plant_tick` take: RK4's stages and probes."""


@kernel
def derivative_trig_one(
    state: FloatArray,
    trig: FloatArray,
    controls: FloatArray,
    gamma: float,
    model: FloatArray,
    out: FloatArray,
) -> None:
    """ẋ (12,) of eqs (1)-(6) given trig (6,) = sin φ, cos φ, sin θ, cos θ, sin ψ, cos ψ."""
    m = model[M_MASS]
    ix = model[M_INERTIA_X]
    iy = model[M_INERTIA_Y]
    iz = model[M_INERTIA_Z]
    ir = model[M_ROTOR_INERTIA]
    arm = model[M_ARM_LENGTH]
    p = state[S_ROLL_RATE]
    q = state[S_PITCH_RATE]
    r = state[S_YAW_RATE]
    sr, cr, sp, cp, sy, cy = trig[0], trig[1], trig[2], trig[3], trig[4], trig[5]
    thrust = controls[0] / m
    out[S_X] = state[S_VX]
    out[S_Y] = state[S_VY]
    out[S_Z] = state[S_VZ]
    out[S_VX] = thrust * (sy * sr + cy * sp * cr) - model[M_DRAG_X] / m * state[S_VX]
    out[S_VY] = thrust * (-cy * sr + sy * sp * cr) - model[M_DRAG_Y] / m * state[S_VY]
    out[S_VZ] = thrust * cp * cr - model[M_DRAG_Z] / m * state[S_VZ] - model[M_GRAVITY]
    out[S_ROLL] = p
    out[S_PITCH] = q
    out[S_YAW] = r
    out[S_ROLL_RATE] = (
        (iy - iz) / ix * q * r
        + ir / ix * q * gamma
        - model[M_ANG_DRAG_X] / ix * p * abs(p)
        + arm * controls[1] / ix
    )
    out[S_PITCH_RATE] = (
        (iz - ix) / iy * p * r
        - ir / iy * p * gamma
        - model[M_ANG_DRAG_Y] / iy * q * abs(q)
        + arm * controls[2] / iy
    )
    out[S_YAW_RATE] = (
        (ix - iy) / iz * p * q - model[M_ANG_DRAG_Z] / iz * r * abs(r) + (controls[3] / iz)
    )


@kernel
def attitude_trig_one(state: FloatArray, trig_out: FloatArray) -> None:
    """sin and cos of roll, pitch and yaw of ``state`` into ``trig_out`` (6,)."""
    for axis in range(3):
        angle = state[S_ROLL + axis]
        trig_out[2 * axis] = math.sin(angle)
        trig_out[2 * axis + 1] = math.cos(angle)


SERIES_LIMIT = 0.1
"""rad: below this angle increment the sine and cosine series below are exact to 1e-16."""


@kernel
def rotate_trig_one(
    base: FloatArray, state: FloatArray, increment: FloatArray, scale: float, trig_out: FloatArray
) -> None:
    """Trig of the angles ``base angles + scale·increment[angles]`` from the base trig (6,).

    RK4 evaluates the model at three probe states a fraction of a step from the start; their
    angles differ from the start's by δ = scale·(angle rate), which is small, so sin(a + δ) =
    sin a cos δ + cos a sin δ with δ's sine and cosine from their Taylor series (truncation
    δ⁹/9! < 1e-16 for |δ| < 0.1) costs far less than six calls to libm. Larger increments
    fall back to libm on the probe state.
    """
    for axis in range(3):
        delta = scale * increment[S_ROLL + axis]
        if abs(delta) >= SERIES_LIMIT:
            angle = state[S_ROLL + axis]
            trig_out[2 * axis] = math.sin(angle)
            trig_out[2 * axis + 1] = math.cos(angle)
            continue
        d2 = delta * delta
        sin_d = delta * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)))
        cos_d = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)))
        sin_a = base[2 * axis]
        cos_a = base[2 * axis + 1]
        trig_out[2 * axis] = sin_a * cos_d + cos_a * sin_d
        trig_out[2 * axis + 1] = cos_a * cos_d - sin_a * sin_d


@allocating_kernel
def derivative_one(
    state: FloatArray, controls: FloatArray, gamma: float, model: FloatArray, out: FloatArray
) -> None:
    """ẋ (12,) of eqs (1)-(6) for one vehicle under delivered controls (4,) and imbalance γ."""
    trig = np.empty(6)
    attitude_trig_one(state, trig)
    derivative_trig_one(state, trig, controls, gamma, model, out)


@kernel
def rk4_step_one(
    state: FloatArray,
    controls: FloatArray,
    gamma: float,
    model: FloatArray,
    dt: float,
    scratch: FloatArray,
) -> None:
    """Advance one vehicle's ``state`` (12,) in place by ``dt`` s; ``scratch`` is (7, 12)."""
    k1, k2, k3, k4, probe = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
    base, trig = scratch[5, 0:6], scratch[6, 0:6]
    attitude_trig_one(state, base)
    derivative_trig_one(state, base, controls, gamma, model, k1)
    for i in range(STATE_SIZE):
        probe[i] = state[i] + 0.5 * dt * k1[i]
    rotate_trig_one(base, probe, k1, 0.5 * dt, trig)
    derivative_trig_one(probe, trig, controls, gamma, model, k2)
    for i in range(STATE_SIZE):
        probe[i] = state[i] + 0.5 * dt * k2[i]
    rotate_trig_one(base, probe, k2, 0.5 * dt, trig)
    derivative_trig_one(probe, trig, controls, gamma, model, k3)
    for i in range(STATE_SIZE):
        probe[i] = state[i] + dt * k3[i]
    rotate_trig_one(base, probe, k3, dt, trig)
    derivative_trig_one(probe, trig, controls, gamma, model, k4)
    for i in range(STATE_SIZE):
        state[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@kernel
def ground_contact_one(state: FloatArray, model: FloatArray) -> bool:
    """Rest the vehicle on the ground if it has reached it; True when it is resting there."""
    if model[M_GROUND] == 0.0 or state[S_Z] > 0.0:
        return False
    state[S_Z] = 0.0
    if state[S_VZ] < 0.0:
        state[S_VZ] = 0.0
    state[S_VX] = 0.0
    state[S_VY] = 0.0
    state[S_ROLL] = 0.0
    state[S_PITCH] = 0.0
    state[S_ROLL_RATE] = 0.0
    state[S_PITCH_RATE] = 0.0
    state[S_YAW_RATE] = 0.0
    return True


@kernel
def plant_tick_one(
    state: FloatArray,
    motor_command: FloatArray,
    faults: FloatArray,
    model: FloatArray,
    start_step: int,
    sim_rate_hz: float,
    substeps: int,
    scratch: FloatArray,
    output: FloatArray,
) -> None:
    """Advance one vehicle by ``substeps`` RK4 steps of 1/``sim_rate_hz`` s under a held
    motor command (4,) rad/s; ``start_step`` counts sub-steps since t = 0 (faults use it).

    ``output`` (9,) receives the speeds and controls delivered in the last sub-step and the
    on-ground flag. ``scratch`` is ``PLANT_SCRATCH_SHAPE``.
    """
    dt = 1.0 / sim_rate_hz
    speed = output[0:MOTOR_COUNT]
    controls = output[MOTOR_COUNT : 2 * MOTOR_COUNT]
    effectiveness = scratch[7, 0:MOTOR_COUNT]
    on_ground = False
    for step in range(substeps):
        time_s = (start_step + step) / sim_rate_hz
        faulted_speeds_one(motor_command, faults, time_s, speed, effectiveness)
        gamma = rotor_controls_one(speed, effectiveness, model, model[M_THRUST_MAX], controls)
        rk4_step_one(state, controls, gamma, model, dt, scratch)
        on_ground = ground_contact_one(state, model)
    output[2 * MOTOR_COUNT] = 1.0 if on_ground else 0.0


@kernel
def plant_tick(
    states: FloatArray,
    motor_command: FloatArray,
    faults: FloatArray,
    model: FloatArray,
    steps: IntArray,
    sim_rate_hz: float,
    substeps: int,
    outputs: FloatArray,
    scratch: FloatArray,
) -> None:
    """Batch form of :func:`plant_tick_one`, all in place: advances states (B, 12) under motor
    commands (B, 4) and faults (B, 18), each row from its own sub-step count ``steps`` (B,)
    (vehicles of one world start and reset at different times), which it then advances by
    ``substeps``; fills the plant outputs (B, 9). ``scratch`` is ``PLANT_SCRATCH_SHAPE``.

    Nothing is returned and nothing allocated: a plant world calls this once per lockstep
    tick, and boxing a fresh (B, 9) array for Python cost more than the N = 1 integration
    itself. Without an allocation it runs without numba's runtime (``core._jit``): a step of
    64 vehicles took 58 µs with the runtime in every kernel, 27 µs with it off in
    :func:`plant_tick_one`, 24 µs with it off here too (2026-12-25).
    """
    for row in range(states.shape[0]):
        plant_tick_one(
            states[row],
            motor_command[row],
            faults[row],
            model,
            steps[row],
            sim_rate_hz,
            substeps,
            scratch,
            outputs[row],
        )
        steps[row] += substeps
