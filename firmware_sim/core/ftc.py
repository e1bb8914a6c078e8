r"""Active fault tolerance: estimate each rotor's effectiveness, detect, isolate, reconfigure.

The one FTC kernel, :func:`ftc_tick_one`, runs in place of ``control.controller_tick_one``
in the firmware's flight loop (B = 1) and in ``core.sim.simulate`` (batch). Every tick it
updates the estimator from the state the controller sees and the speeds it commanded, runs
the detection logic, and flies the controller in the configured mode:

- ``passive`` (0): the paper's controllers, bit for bit ``controller_tick_one``; the
  estimator still runs and reports, it never changes the command.
- ``reallocate`` (1): after a detection the mixer solves eq. (8) with the estimated
  effectiveness (``mixer.mix_one``) and the anti-windup compares against what rotors of that
  effectiveness deliver.
- ``bank`` (2): reallocate, and after a detection the controller switches from the flight
  gain set to the bank's set for after a fault (``fault_gains``), without a bump.
- ``relaxed`` (3): flight after the total loss of a motor (``core.relaxed``); until then it
  flies as ``reallocate``.

**The estimator, derived.** Eq. (9) and the fault models of ``faults`` make each rotor's
thrust η_i·b·Ω_i² and its reaction torque η_i·d·Ω_i², Ω_i the *commanded* speed: a speed loss
f gives η = (1 − f)², a thrust loss f gives η = 1 − f, a supply drop f gives η = (1 − f)² on
every rotor. With w_i = b·Ω_i² the commanded speeds of the previous tick (held by the plant
over the tick), eqs (3)-(6) are linear in η = (η_1..η_4):

    m (z̈ + g + K_ftz ż/m)                        = cos φ cos θ (w_1η_1 + w_2η_2 + w_3η_3 + w_4η_4)
    I_x/l (φ̈ − (I_y − I_z)/I_x θ̇ψ̇ − I_r/I_x θ̇γ + K_fax/I_x φ̇|φ̇|) = −w_2η_2 + w_4η_4
    I_y/l (θ̈ − (I_z − I_x)/I_y φ̇ψ̇ + I_r/I_y φ̇γ + K_fay/I_y θ̇|θ̇|) = −w_1η_1 + w_3η_3
    (b/d) I_z (ψ̈ − (I_x − I_y)/I_z φ̇θ̇ + K_faz/I_z ψ̇|ψ̇|)         = w_1η_1 − w_2η_2 + w_3η_3 − w_4η_4

(the yaw row scaled by b/d so that every row is in newtons of rotor thrust). Its matrix is
eq. (8)'s mixer matrix times diag(w), invertible whenever every rotor turns, so one tick
already determines η. The accelerations are measured by differencing the two last seen
states, (v_n − v_{n−1})/dt, and the known terms (tilt, drag, couplings) are evaluated at the
mid-tick state (x_{n−1} + x_n)/2: with the command held over the tick that is the midpoint
rule, second order in dt. The rows, y_n = Φ_n η, go into recursive least squares with
exponential forgetting λ in information form:

    R_n = λ R_{n−1} + Φ_nᵀ Φ_n,   r_n = λ r_{n−1} + Φ_nᵀ y_n,
    η̂_n = clamp((R_n + ε I)⁻¹ (r_n + ε·1), 0, 1)

with a prior ε toward healthy rotors that is never forgotten (it decides η̂ before the first
informative tick and keeps the solve well posed). λ sets the memory: 1/(1 − λ) ticks.

Rows that carry no information are skipped (no update, no forgetting): every row on the
first tick (no previous state), and on a tick that may have touched the ground (either state
within 1 cm plus one tick's travel of z = 0, in a model with a ground: the contact, not the
rotors, sets the accelerations there); the collective row while both the *measured*
collective thrust (its y over cos φ cos θ) and the *commanded* one (Σ b·w_i, an upper bound of
the delivered thrust, η ≤ 1) reach 98 % of the model's 15.7 N bound (``M_THRUST_MAX``, a model
constant: the plant caps the delivered thrust there, so the row would read a smaller η), or the
tilt is beyond 78° (cos φ cos θ < 0.2). The measured thrust, not the estimate's Σ η̂_i w_i,
decides: after a common drop (the supply) only the collective row sees the common scale of η
(the others see differences), and a test on the estimate would lock itself out: a stale
η̂ = 1 predicts a capped thrust, the row is skipped, and the estimate never learns otherwise
(measured: a 50 % supply drop under the regular SMC stayed at η̂ = 1). The commanded thrust
is there for sensor noise (``core.sensors``): on the measured thrust alone the test censors,
skipping the rows whose noise reads high and keeping those that read low, which biased η̂
down on every rotor (measured: −17 % in a fault-free helix with a velocity noise of
0.01 m/s); with both, none.

**What it assumes.** The model of eqs (1)-(6) with Table 1's constants, drag included (the
controllers leave drag out; the estimator may use it since it is a model constant). The state
is the true state up to zero-mean noise, without delay. Noise enters y through the
differenced velocities (σ_v·√2/dt: 0.57 m/s² per mm/s at 400 Hz) and biases the least squares
wherever the controller's next command reacts to it (errors in variables) or the command
saturates; ``gcs envelope --detection --noise`` measures how much (docs/active-ftc.md). A
link delay (``core.delay``) pairs a command with
the wrong states unless the config says how long it is (``FC_LOOP_DELAY_TICKS``: the
estimator then pairs each transition with the command that drove it, from a history of
commands; ``core.sim.simulate`` sets it from the delays it flies). Realtime, the plant's own
clock and the link add a lag that varies from tick to tick (a command that arrived after the
plant stepped drives the next step); the plant names the command each step integrated, and
the caller passes the lag in ``FM_LINK_LAG``. The gyroscopic term γ is not
measured: it is taken from the commanded speeds scaled by √η̂ of the previous tick (the speeds
the rotors turn at if their losses are speed losses). With the plain commanded γ_c = Ω_1 − Ω_2
+ Ω_3 − Ω_4 (the controller does not know the delivered speeds) a speed loss f on motor i puts
an error I_r·θ̇·f·Ω_i/l on the roll row (φ̇ on the pitch row): 8.7 mN against a rotor thrust
of 2.45 N at θ̇ = 0.1 rad/s, f = 0.5, Ω_i = 400 rad/s, under 0.4 % of η, but 0.12 N on the pitch
row of a vehicle rolling at 1.8 rad/s after the loss of motor 2 (measured), hence the
scaling. Under a thrust loss (speed unchanged) the scaling is the error instead, of the same
size. It never reads the plant's fault state.

**Detection and isolation.** A fault is detected when some η̂_i stays below 1 − threshold for
the persistence time; the detection is latched (until the memory is reset) with its time.
The isolated motor is argmin η̂ (updated while the estimate moves), or 5 ("all") when every η̂_i
is below 1 − threshold and they lie within the common tolerance of each other: the supply
drop. The reported speed loss is 1 − sqrt(η̂) of the isolated motor (of the mean for "all").

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import functools
import math

import numpy as np

from firmware_sim.core._jit import inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.control import (
    BUMPLESS_SCRATCH_SHAPE,
    CONTROLLER_SCRATCH_SHAPE,
    O_MOTOR,
    bumpless_memory_one,
    controller_tick_effective_one,
)
from firmware_sim.core.delay import MAX_DELAY_TICKS
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.model import (
    M_ANG_DRAG_X,
    M_ANG_DRAG_Y,
    M_ANG_DRAG_Z,
    M_ARM_LENGTH,
    M_DRAG_FACTOR,
    M_DRAG_Z,
    M_GRAVITY,
    M_GROUND,
    M_INERTIA_X,
    M_INERTIA_Y,
    M_INERTIA_Z,
    M_MASS,
    M_ROTOR_INERTIA,
    M_SPEED_MIN,
    M_THRUST_FACTOR,
    M_THRUST_MAX,
    PELICAN,
)
from firmware_sim.core.relaxed import (
    RELAXED_GAIN_SIZE,
    RELAXED_MEMORY_SIZE,
    relaxed_gains,
    relaxed_tick_one,
)
from firmware_sim.core.state import (
    S_PITCH,
    S_PITCH_RATE,
    S_ROLL,
    S_ROLL_RATE,
    S_VZ,
    S_YAW_RATE,
    S_Z,
    STATE_SIZE,
)

FTC_MODES = {"passive": 0, "reallocate": 1, "bank": 2, "relaxed": 3}
MODE_PASSIVE = 0
MODE_REALLOCATE = 1
MODE_BANK = 2
MODE_RELAXED = 3

# --- configuration ---------------------------------------------------------------------------

FC_MODE = 0
"""One of ``FTC_MODES``' values."""
FC_FORGETTING = 1
"""λ of the recursive least squares, per tick (memory 1/(1 − λ) ticks)."""
FC_THRESHOLD = 2
"""A rotor counts as faulty below η = 1 − threshold."""
FC_PERSISTENCE = 3
"""s an η̂ must stay below 1 − threshold before a detection."""
FC_COMMON_TOLERANCE = 4
"""η̂ spread under which a fault of all four rotors counts as one common drop ("all")."""
FC_TOTAL_LOSS = 5
"""η̂ under which an isolated rotor counts as lost (mode ``relaxed``)."""
FC_PRIOR = 6
"""ε, N²: weight of the prior toward healthy rotors in the least-squares solve."""
FC_EARLY_REALLOCATION = 7
"""1.0: modes ``reallocate``/``bank`` mix with the estimate before a detection too."""
FC_ATTITUDE_PRIORITY = 8
"""1.0: while reallocating, controls the rotors cannot deliver give way collective first, then
yaw, keeping roll and pitch (``mixer.prioritise_controls_one``)."""
FC_LOOP_DELAY_TICKS = 9
"""Ticks between a command and the state the controller sees it in, beyond the one tick of
the plant: the state delay plus the command delay (``core.delay``; ``simulate`` sets it)."""
FC_RELAXED_PERSISTENCE = 10
"""s the one-tick effectiveness of one rotor must stay below the total-loss threshold before
mode ``relaxed`` takes over (``total_loss_one``)."""
FC_ESTIMATE = 11
"""1.0: run the estimator (it reports, and the active modes need it); 0.0 (passive only):
the paper's tick alone, for batch runs that never read the estimate (tuning, the paper's
envelopes), where the estimator cost as much again as the controller and plant."""
FC_RELAXED = 12
"""The relaxed-hover gain vector (``relaxed.RELAXED_GAIN_SIZE``), filled for mode ``relaxed``."""
FTC_CONFIG_SIZE = FC_RELAXED + RELAXED_GAIN_SIZE

DEFAULT_FORGETTING = 0.9
DEFAULT_THRESHOLD = 0.1
DEFAULT_PERSISTENCE_S = 0.2
"""s below the threshold before a detection: 0.05 raised no false alarm on the noiseless
flights and detected in 53 ms, but took the regular SMC's dips under motion-capture noise
(2 mm, 2 mm/s) for faults in 100 of 100 helixes; 0.2 raised none for either controller
(docs/active-ftc.md, sensor noise), detects in 203 ms and leaves the envelopes as they were
but for one cell of 0.2 pt."""
DEFAULT_COMMON_TOLERANCE = 0.1
DEFAULT_TOTAL_LOSS = 0.19
"""Relaxed hover takes over below this one-tick η, a speed loss of 56.4 % and more. Below
η = m·g/(4·b·Ω_max²) = 0.165 (59.4 %) no mix holds the yaw torque at zero in hover (rotor 3
must match rotor i's pitch thrust and rotors 2, 4 their reaction torque: 4·η·b·Ω_i² = m·g with
Ω_i ≤ Ω_max); reallocation holds 59 % on the helix and falls at 60 % (measured, both
controllers, Tables 2 and 6). 0.19 takes over with a margin for the estimate's error, keeps the
paper's 55 % fault (η = 0.2025) on reallocation, and relaxed hover flies any loss it takes."""
DEFAULT_PRIOR = 1.0
DEFAULT_RELAXED_PERSISTENCE_S = 0.01

# --- memory ----------------------------------------------------------------------------------

FM_PREVIOUS_STATE = 0
"""The state seen at the previous tick (12)."""
FM_TICKS = FM_PREVIOUS_STATE + STATE_SIZE
"""Ticks seen so far."""
FM_INFORMATION = FM_TICKS + 1
"""R, the forgotten sum of ΦᵀΦ (4 × 4, row-major)."""
FM_MOMENT = FM_INFORMATION + MOTOR_COUNT * MOTOR_COUNT
"""r, the forgotten sum of Φᵀy (4)."""
FM_BELOW_S = FM_MOMENT + MOTOR_COUNT
"""s for which some η̂_i has been below 1 − threshold without a break."""
FM_DETECTED = FM_BELOW_S + 1
"""1.0 once a fault has been detected (latched)."""
FM_DETECT_TIME = FM_DETECTED + 1
"""s, time of the detection tick."""
FM_SWITCHED = FM_DETECT_TIME + 1
"""1.0 once mode ``bank`` has switched to the fault gains."""
FM_ESTIMATE = FM_SWITCHED + 1
"""η̂ of the previous tick (4), for the thrust-bound test."""
FM_RELAXED_MOTOR = FM_ESTIMATE + MOTOR_COUNT
"""Mode ``relaxed``: the lost motor 1..4 once relaxed hover has taken over (latched), else 0."""
FM_RELAXED_CANDIDATE = FM_RELAXED_MOTOR + 1
"""The motor 1..4 whose one-tick effectiveness is below the total-loss threshold, else 0."""
FM_RELAXED_BELOW_S = FM_RELAXED_CANDIDATE + 1
"""s the candidate has stayed below it without a break."""
FM_RELAXED_LOSS = FM_RELAXED_BELOW_S + 1
"""Speed loss 1 − sqrt(η) of the lost motor from its one-tick estimate at the take-over."""
FM_RELAXED_MEMORY = FM_RELAXED_LOSS + 1
"""The relaxed-hover law's memory (``relaxed.RELAXED_MEMORY_SIZE``)."""
FM_COMMAND_HISTORY = FM_RELAXED_MEMORY + RELAXED_MEMORY_SIZE
"""The speeds commanded at the last ``COMMAND_HISTORY_ROWS`` ticks (rows of 4, rad/s), row
n mod ``COMMAND_HISTORY_ROWS`` for tick n: with a loop delay of D ticks the transition the
estimator sees at tick n was driven by the command of tick n − 1 − D."""
COMMAND_HISTORY_ROWS = 2 * MAX_DELAY_TICKS + 1
FM_GAP = FM_COMMAND_HISTORY + COMMAND_HISTORY_ROWS * MOTOR_COUNT
"""Written by the caller before each tick: 1.0 when this tick's state is not the plant's
state one loop period after the previous tick's (realtime: a repeated, skipped, late or
reordered sample), so that the transition between them is no row; 0.0 in lockstep."""
FM_LINK_LAG = FM_GAP + 1
"""Written by the caller before each tick: the ticks by which the command that drove this
tick's transition is older than ``FC_LOOP_DELAY_TICKS`` says (realtime: the plant names the
command its step integrated, and a late command or a late state lags it by a tick or more);
0.0 in lockstep, where the barrier fixes the pairing."""
FTC_MEMORY_SIZE = FM_LINK_LAG + 1

# --- output ----------------------------------------------------------------------------------

FO_EFFECTIVENESS = 0
"""η̂ of motors 1..4 (4): 1 = healthy; a speed loss f gives η = (1 − f)²."""
FO_DETECTED = 4
"""1.0 once a fault is detected (latched until reset), else 0.0."""
FO_MOTOR = 5
"""Isolated motor 1..4, 0.0 for none, ``MOTOR_ALL`` for a common drop."""
FO_DETECT_TIME = 6
"""s: time of the detection tick, NaN before."""
FO_SPEED_LOSS = 7
"""Estimated speed loss of the isolated motor, 1 − sqrt(η̂)."""
FO_ACTIVE_MODE = 8
"""The mode in force this tick (0 until a fault is detected)."""
FTC_OUTPUT_SIZE = 9

MOTOR_ALL = 5.0
"""``FO_MOTOR`` of a drop common to all four rotors (the supply)."""

# --- scratch ---------------------------------------------------------------------------------

_SR_REGRESSOR = 9
"""Rows 9..12: Φ, one row per equation."""
_SR_MEASUREMENT = 13
"""y (4), one entry per equation; also the mid-tick state's helpers."""
_SR_SOLVE = 14
"""Rows 14..17: R + εI, factored in place."""
_SR_RIGHT = 18
"""r + ε·1, then η̂."""
_SR_EFFECTIVENESS = 19
"""The effectiveness the mixer uses this tick."""
_SR_MEMORY = 20
"""Rows 20..21: a copy of the controller memory (8) for the bumpless switch."""
_SR_RELAXED_READ = 22
"""Each rotor's one-tick effectiveness, as the total-loss test reads it."""
_SR_CONTROL = 23
"""Then the controller's scratch (``control.CONTROLLER_SCRATCH_SHAPE``), whose first rows are
also the bumpless switch's (``control.BUMPLESS_SCRATCH_SHAPE``)."""
_SR_CONTROL_END = _SR_CONTROL + CONTROLLER_SCRATCH_SHAPE[0]
FTC_SCRATCH_SHAPE = (_SR_CONTROL_END, MOTOR_COUNT)

GROUND_BAND = 0.01
"""m: a tick this close to the ground (plus a tick's travel) may have touched it."""
MIN_TILT_COSINE = 0.2
"""Under this cos φ cos θ (tilts beyond about 78°) the collective row is skipped: it sees
little of the thrust, and dividing by the tilt to test the thrust bound is ill-conditioned."""
THRUST_BOUND_MARGIN = 0.98
"""The collective row is skipped when the measured thrust reaches this fraction of 15.7 N."""


def ftc_config(
    mode: str | int = "passive",
    forgetting: float = DEFAULT_FORGETTING,
    threshold: float = DEFAULT_THRESHOLD,
    persistence_s: float = DEFAULT_PERSISTENCE_S,
    common_tolerance: float = DEFAULT_COMMON_TOLERANCE,
    total_loss: float = DEFAULT_TOTAL_LOSS,
    prior: float = DEFAULT_PRIOR,
    early_reallocation: bool = True,
    attitude_priority: bool = True,
    loop_delay_ticks: int = 0,
    relaxed_persistence_s: float = DEFAULT_RELAXED_PERSISTENCE_S,
    model: FloatArray | None = None,
    estimate: bool = True,
) -> FloatArray:
    """The (FTC_CONFIG_SIZE,) config vector; ConfigError names a bad value and the range.

    ``estimate`` False (mode ``passive`` only) skips the estimator: the FTC outputs then read
    healthy rotors and no detection.

    For mode ``relaxed`` it carries the relaxed-hover gains of ``model`` (a model vector,
    default the paper's vehicle), solved here (``relaxed.relaxed_gains``, cached per model).
    """
    if isinstance(mode, str):
        if mode not in FTC_MODES:
            raise ConfigError(f"FTC mode {mode!r} is not one of {', '.join(FTC_MODES)}")
        mode_value = FTC_MODES[mode]
    else:
        if mode not in FTC_MODES.values():
            allowed = ", ".join(f"{v} ({k})" for k, v in FTC_MODES.items())
            raise ConfigError(f"FTC mode {mode!r} is not one of {allowed}")
        mode_value = int(mode)
    checks = (
        ("forgetting factor", forgetting, 0.0, 1.0, "(0, 1]", forgetting > 0.0),
        ("detection threshold", threshold, 0.0, 1.0, "(0, 1)", 0.0 < threshold < 1.0),
        ("persistence", persistence_s, 0.0, math.inf, "[0, inf) s", True),
        ("common tolerance", common_tolerance, 0.0, 1.0, "[0, 1]", True),
        ("total-loss threshold", total_loss, 0.0, 1.0, "[0, 1]", True),
        ("prior weight", prior, 0.0, math.inf, "(0, inf)", prior > 0.0),
        ("relaxed persistence", relaxed_persistence_s, 0.0, math.inf, "[0, inf) s", True),
    )
    for name, value, low, high, shown, extra in checks:
        if not (math.isfinite(value) and low <= value <= high and extra):
            raise ConfigError(f"FTC {name} {value!r} is outside {shown}")
    config = np.zeros(FTC_CONFIG_SIZE)
    config[FC_MODE] = mode_value
    config[FC_FORGETTING] = forgetting
    config[FC_THRESHOLD] = threshold
    config[FC_PERSISTENCE] = persistence_s
    config[FC_COMMON_TOLERANCE] = common_tolerance
    config[FC_TOTAL_LOSS] = total_loss
    config[FC_PRIOR] = prior
    config[FC_EARLY_REALLOCATION] = 1.0 if early_reallocation else 0.0
    config[FC_ATTITUDE_PRIORITY] = 1.0 if attitude_priority else 0.0
    if not (isinstance(loop_delay_ticks, int) and 0 <= loop_delay_ticks < COMMAND_HISTORY_ROWS):
        raise ConfigError(
            f"FTC loop delay {loop_delay_ticks!r} ticks is not a whole number in "
            f"0..{COMMAND_HISTORY_ROWS - 1}"
        )
    config[FC_LOOP_DELAY_TICKS] = loop_delay_ticks
    config[FC_RELAXED_PERSISTENCE] = relaxed_persistence_s
    if not estimate and mode_value != MODE_PASSIVE:
        raise ConfigError(f"FTC mode {mode!r} needs the estimator: only passive flies without it")
    config[FC_ESTIMATE] = 1.0 if estimate else 0.0
    if mode_value == MODE_RELAXED:
        vector = PELICAN.to_vector() if model is None else np.asarray(model, dtype=np.float64)
        config[FC_RELAXED : FC_RELAXED + RELAXED_GAIN_SIZE] = _relaxed_gains_cached(
            tuple(float(v) for v in vector)
        )
    return config


@functools.lru_cache(maxsize=8)
def _relaxed_gains_cached(model: tuple[float, ...]) -> FloatArray:
    gains = relaxed_gains(np.array(model))
    gains.setflags(write=False)
    return gains


def new_ftc_memory(batch: int = 1) -> FloatArray:
    """(B, FTC_MEMORY_SIZE) memory of a vehicle that has not flown: zeros."""
    return np.zeros((batch, FTC_MEMORY_SIZE))


def new_ftc_scratch() -> FloatArray:
    """Scratch of :func:`ftc_tick_one`, ``FTC_SCRATCH_SHAPE``."""
    return np.zeros(FTC_SCRATCH_SHAPE)


@kernel
def regression_one(
    previous: FloatArray,
    state: FloatArray,
    command: FloatArray,
    gamma: float,
    model: FloatArray,
    dt: float,
    regressor_out: FloatArray,
    measurement_out: FloatArray,
) -> float:
    """Φ (4, 4) and y (4,) of one tick from two consecutive states, the held command (4,)
    rad/s and the rotor imbalance γ believed over the tick; returns cos φ cos θ there."""
    m = model[M_MASS]
    ix = model[M_INERTIA_X]
    iy = model[M_INERTIA_Y]
    iz = model[M_INERTIA_Z]
    ir = model[M_ROTOR_INERTIA]
    arm = model[M_ARM_LENGTH]
    b = model[M_THRUST_FACTOR]
    p = 0.5 * (previous[S_ROLL_RATE] + state[S_ROLL_RATE])
    q = 0.5 * (previous[S_PITCH_RATE] + state[S_PITCH_RATE])
    r = 0.5 * (previous[S_YAW_RATE] + state[S_YAW_RATE])
    vz = 0.5 * (previous[S_VZ] + state[S_VZ])
    roll = 0.5 * (previous[S_ROLL] + state[S_ROLL])
    pitch = 0.5 * (previous[S_PITCH] + state[S_PITCH])
    z_acc = (state[S_VZ] - previous[S_VZ]) / dt
    roll_acc = (state[S_ROLL_RATE] - previous[S_ROLL_RATE]) / dt
    pitch_acc = (state[S_PITCH_RATE] - previous[S_PITCH_RATE]) / dt
    yaw_acc = (state[S_YAW_RATE] - previous[S_YAW_RATE]) / dt
    tilt = math.cos(roll) * math.cos(pitch)
    measurement_out[0] = m * (z_acc + model[M_GRAVITY] + model[M_DRAG_Z] / m * vz)
    measurement_out[1] = (
        ix
        / arm
        * (
            roll_acc
            - (iy - iz) / ix * q * r
            - ir / ix * q * gamma
            + model[M_ANG_DRAG_X] / ix * p * abs(p)
        )
    )
    measurement_out[2] = (
        iy
        / arm
        * (
            pitch_acc
            - (iz - ix) / iy * p * r
            + ir / iy * p * gamma
            + model[M_ANG_DRAG_Y] / iy * q * abs(q)
        )
    )
    measurement_out[3] = (
        b
        / model[M_DRAG_FACTOR]
        * iz
        * (yaw_acc - (ix - iy) / iz * p * q + model[M_ANG_DRAG_Z] / iz * r * abs(r))
    )
    w1 = b * command[0] * command[0]
    w2 = b * command[1] * command[1]
    w3 = b * command[2] * command[2]
    w4 = b * command[3] * command[3]
    regressor_out[0, 0] = tilt * w1  # the tilt multiplies, so the row stays sound at any angle
    regressor_out[0, 1] = tilt * w2
    regressor_out[0, 2] = tilt * w3
    regressor_out[0, 3] = tilt * w4
    regressor_out[1, 0] = 0.0
    regressor_out[1, 1] = -w2
    regressor_out[1, 2] = 0.0
    regressor_out[1, 3] = w4
    regressor_out[2, 0] = -w1
    regressor_out[2, 1] = 0.0
    regressor_out[2, 2] = w3
    regressor_out[2, 3] = 0.0
    regressor_out[3, 0] = w1
    regressor_out[3, 1] = -w2
    regressor_out[3, 2] = w3
    regressor_out[3, 3] = -w4
    return tilt


@kernel
def solve_spd_one(matrix: FloatArray, right: FloatArray) -> None:
    """Solve matrix · x = right (4 × 4 symmetric positive definite) in place: x into right.

    Cholesky, the matrix overwritten by its factor."""
    n = right.shape[0]
    for j in range(n):
        total = matrix[j, j]
        for k in range(j):
            total -= matrix[j, k] * matrix[j, k]
        diagonal = math.sqrt(max(total, 1e-300))
        matrix[j, j] = diagonal
        for i in range(j + 1, n):
            value = matrix[i, j]
            for k in range(j):
                value -= matrix[i, k] * matrix[j, k]
            matrix[i, j] = value / diagonal
    for i in range(n):  # L z = right
        value = right[i]
        for k in range(i):
            value -= matrix[i, k] * right[k]
        right[i] = value / matrix[i, i]
    for i in range(n - 1, -1, -1):  # Lᵀ x = z
        value = right[i]
        for k in range(i + 1, n):
            value -= matrix[k, i] * right[k]
        right[i] = value / matrix[i, i]


@kernel
def pairing_delay_one(config: FloatArray, ftc_memory: FloatArray) -> int:
    """D, the ticks between the command that drove the transition seen now and the tick
    before this one: the loop's fixed delay (``FC_LOOP_DELAY_TICKS``) and this tick's link
    lag (``FM_LINK_LAG``)."""
    return int(config[FC_LOOP_DELAY_TICKS]) + int(ftc_memory[FM_LINK_LAG])


@kernel
def paired_command_slot_one(config: FloatArray, ftc_memory: FloatArray) -> int:
    """Where in ``ftc_memory`` the speeds (4,) commanded at the tick that drove the transition
    seen now begin: tick n − 1 − D (``pairing_delay_one``), a row of the history. (A slot,
    not the view: a kernel that returns an array needs numba's runtime, ``core._jit``.)"""
    delay = pairing_delay_one(config, ftc_memory)
    row = (int(ftc_memory[FM_TICKS]) - 1 - delay) % COMMAND_HISTORY_ROWS
    return FM_COMMAND_HISTORY + MOTOR_COUNT * row


@kernel
def informative_tick_one(
    previous: FloatArray,
    state: FloatArray,
    model: FloatArray,
    config: FloatArray,
    dt: float,
    ftc_memory: FloatArray,
) -> bool:
    """Whether this tick's rows may be used: the previous state exists and so does the command
    that drove it to this one (``paired_command_slot_one``) is still in the history, the caller
    saw no gap between the two (``FM_GAP``), and, where the world has a ground, neither end
    may have touched it (within one tick's travel and a band of z = 0)."""
    delay = pairing_delay_one(config, ftc_memory)
    informative: bool = (
        ftc_memory[FM_TICKS] >= 1 + delay
        and delay < COMMAND_HISTORY_ROWS
        and ftc_memory[FM_GAP] == 0.0
    )
    if model[M_GROUND] != 0.0:
        reach = GROUND_BAND + dt * max(abs(previous[S_VZ]), abs(state[S_VZ]))
        informative = informative and min(previous[S_Z], state[S_Z]) > reach
    return informative


@kernel
def believed_gamma_one(command: FloatArray, ftc_memory: FloatArray) -> float:
    """γ of the speeds the rotors turn at if their losses are speed losses (√η̂·Ω)."""
    gamma = 0.0
    for i in range(MOTOR_COUNT):
        sign = 1.0 if i % 2 == 0 else -1.0
        gamma += sign * command[i] * math.sqrt(ftc_memory[FM_ESTIMATE + i])
    return gamma


@kernel
def estimate_one(
    state: FloatArray,
    model: FloatArray,
    config: FloatArray,
    dt: float,
    ftc_memory: FloatArray,
    scratch: FloatArray,
    estimate_out: FloatArray,
) -> None:
    """Fold this tick's rows into the least squares and write η̂ (4,) into ``estimate_out``."""
    regressor = scratch[_SR_REGRESSOR : _SR_REGRESSOR + MOTOR_COUNT]
    measurement = scratch[_SR_MEASUREMENT]
    information = ftc_memory[FM_INFORMATION : FM_INFORMATION + MOTOR_COUNT * MOTOR_COUNT]
    moment = ftc_memory[FM_MOMENT : FM_MOMENT + MOTOR_COUNT]
    previous = ftc_memory[FM_PREVIOUS_STATE : FM_PREVIOUS_STATE + STATE_SIZE]
    command_slot = paired_command_slot_one(config, ftc_memory)
    command = ftc_memory[command_slot : command_slot + MOTOR_COUNT]
    if informative_tick_one(previous, state, model, config, dt, ftc_memory):
        gamma = believed_gamma_one(command, ftc_memory)
        tilt = regression_one(previous, state, command, gamma, model, dt, regressor, measurement)
        # The plant caps the delivered collective thrust at 15.7 N: a row measuring the cap
        # would read a smaller η. The measured thrust is row 0's y / (cos φ cos θ); the
        # commanded one bounds the delivered one from above (η ≤ 1).
        bound = THRUST_BOUND_MARGIN * model[M_THRUST_MAX]
        commanded = 0.0
        for i in range(MOTOR_COUNT):
            commanded += model[M_THRUST_FACTOR] * command[i] * command[i]
        if abs(tilt) < MIN_TILT_COSINE or (commanded >= bound and measurement[0] / tilt >= bound):
            for i in range(MOTOR_COUNT):
                regressor[0, i] = 0.0
            measurement[0] = 0.0
        forgetting = config[FC_FORGETTING]
        for i in range(MOTOR_COUNT):
            moment[i] *= forgetting
            for j in range(MOTOR_COUNT):
                information[i * MOTOR_COUNT + j] *= forgetting
        for row in range(MOTOR_COUNT):
            for i in range(MOTOR_COUNT):
                moment[i] += regressor[row, i] * measurement[row]
                for j in range(MOTOR_COUNT):
                    information[i * MOTOR_COUNT + j] += regressor[row, i] * regressor[row, j]
    solve = scratch[_SR_SOLVE : _SR_SOLVE + MOTOR_COUNT]
    right = scratch[_SR_RIGHT]
    prior = config[FC_PRIOR]
    for i in range(MOTOR_COUNT):
        right[i] = moment[i] + prior
        for j in range(MOTOR_COUNT):
            solve[i, j] = information[i * MOTOR_COUNT + j]
        solve[i, i] += prior
    solve_spd_one(solve, right)
    for i in range(MOTOR_COUNT):
        estimate_out[i] = min(max(right[i], 0.0), 1.0)


@kernel
def total_loss_one(
    state: FloatArray,
    model: FloatArray,
    config: FloatArray,
    dt: float,
    time_s: float,
    ftc_memory: FloatArray,
    scratch: FloatArray,
) -> None:
    """Mode ``relaxed``: latch relaxed hover once one rotor's one-tick effectiveness stays
    below the total-loss threshold for ``FC_RELAXED_PERSISTENCE``.

    Uses this tick's rows of the estimator alone (Φ = M·diag(w) with M eq. 8's matrix, so
    η_i = (M⁻¹y)_i / w_i in closed form), not the forgetting least squares, whose memory
    delays the estimate by tens of ticks; skipped where the estimator skips rows (no previous
    state, ground, the thrust bound) and for rotors commanded below Ω_min (no information).
    A tick counts only when the two rotors of the other arm read healthy (within the
    detection threshold of η = 1): relaxed hover flies on them, and stops the lost rotor's
    opposite, which may therefore be lost too (the loss of one arm's two rotors).
    """
    if ftc_memory[FM_RELAXED_MOTOR] != 0.0:
        return
    previous = ftc_memory[FM_PREVIOUS_STATE : FM_PREVIOUS_STATE + STATE_SIZE]
    command_slot = paired_command_slot_one(config, ftc_memory)
    command = ftc_memory[command_slot : command_slot + MOTOR_COUNT]
    if not informative_tick_one(previous, state, model, config, dt, ftc_memory):
        return
    regressor = scratch[_SR_SOLVE : _SR_SOLVE + MOTOR_COUNT]
    measurement = scratch[_SR_RIGHT]
    gamma = believed_gamma_one(command, ftc_memory)
    tilt = regression_one(previous, state, command, gamma, model, dt, regressor, measurement)
    if abs(tilt) < MIN_TILT_COSINE:
        return
    collective = measurement[0] / tilt  # row 0 carries the tilt on its regressor side
    if collective >= THRUST_BOUND_MARGIN * model[M_THRUST_MAX]:
        return
    odd = 0.5 * (collective + measurement[3])  # rotors 1 and 3
    even = 0.5 * (collective - measurement[3])  # rotors 2 and 4
    thrusts = (
        0.5 * (odd - measurement[2]),
        0.5 * (even - measurement[1]),
        0.5 * (odd + measurement[2]),
        0.5 * (even + measurement[1]),
    )
    informative = model[M_THRUST_FACTOR] * model[M_SPEED_MIN] * model[M_SPEED_MIN]
    read = scratch[_SR_RELAXED_READ]  # each rotor's one-tick η, NaN where uninformative
    candidate = 0
    lowest = math.inf
    for i in range(MOTOR_COUNT):
        thrust_command = abs(regressor[3, i])  # b·Ω_i², the yaw row's entry without its sign
        read[i] = math.nan
        if thrust_command >= 0.5 * informative:
            read[i] = thrusts[i] / thrust_command
            if read[i] < lowest:
                lowest = read[i]
                candidate = i + 1
    # One rotor lost and the two of the other arm healthy, or the rows are not a rotor loss
    # (a link delay pairs commands with the wrong states; a tumble): only the first makes
    # relaxed hover fly. The lost rotor's opposite may read anything: relaxed hover stops it
    # (module ``relaxed``), so the loss of both rotors of one arm flies the same way.
    others_healthy = True
    if candidate != 0:
        opposite = (candidate + 1) % MOTOR_COUNT + 1  # 1 <-> 3, 2 <-> 4
        for i in range(MOTOR_COUNT):
            if i + 1 != candidate and i + 1 != opposite and not math.isnan(read[i]):
                others_healthy = others_healthy and abs(read[i] - 1.0) <= config[FC_THRESHOLD]
    if candidate == 0 or lowest >= config[FC_TOTAL_LOSS] or not others_healthy:
        ftc_memory[FM_RELAXED_CANDIDATE] = 0.0
        ftc_memory[FM_RELAXED_BELOW_S] = 0.0
        return
    if ftc_memory[FM_RELAXED_CANDIDATE] == candidate:
        ftc_memory[FM_RELAXED_BELOW_S] += dt
    else:
        ftc_memory[FM_RELAXED_CANDIDATE] = candidate
        ftc_memory[FM_RELAXED_BELOW_S] = dt
    if ftc_memory[FM_RELAXED_BELOW_S] >= config[FC_RELAXED_PERSISTENCE] - 0.5 * dt:
        ftc_memory[FM_RELAXED_MOTOR] = candidate
        ftc_memory[FM_RELAXED_LOSS] = 1.0 - math.sqrt(max(lowest, 0.0))
        if ftc_memory[FM_DETECTED] == 0.0:
            ftc_memory[FM_DETECTED] = 1.0
            ftc_memory[FM_DETECT_TIME] = time_s


@kernel
def no_estimate_one(ftc_output: FloatArray) -> None:
    """Fill ``ftc_output`` (FTC_OUTPUT_SIZE,) with what the estimator says before any flight,
    or when it does not run: every motor healthy, nothing detected, no detection time."""
    for i in range(FTC_OUTPUT_SIZE):
        ftc_output[i] = 0.0
    for i in range(MOTOR_COUNT):
        ftc_output[FO_EFFECTIVENESS + i] = 1.0
    ftc_output[FO_DETECT_TIME] = math.nan


@inline_kernel
def passive_tick_one(
    state: FloatArray,
    setpoint: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    dt: float,
    memory: FloatArray,
    control: FloatArray,
    healthy: FloatArray,
    scratch: FloatArray,
) -> None:
    """:func:`ftc_tick_one` of a vehicle whose estimator does not run (``FC_ESTIMATE`` 0):
    the paper's passive tick, mixed with ``healthy`` (4,) effectiveness, ones. Its FTC
    output is :func:`no_estimate_one`'s fill, which this tick does not touch.

    ``core.sim`` calls it directly for such vehicles, with the fill made once and ones of its
    own: the choice is the same on every tick, and going through :func:`ftc_tick_one` (a call
    between compiled functions, thirteen arrays to pass) cost 84 ns of a 530 ns batch tick
    (B = 1, ``benchmarks.batch_throughput``). Inlined, so that this wrapper costs no call of
    its own (it did: 11 % of the tick).
    """
    controller_tick_effective_one(
        state,
        setpoint,
        gains,
        model,
        dt,
        memory,
        control,
        scratch[_SR_CONTROL:_SR_CONTROL_END],
        healthy,
        False,
    )


@kernel
def ftc_tick_one(
    state: FloatArray,
    setpoint: FloatArray,
    gains: FloatArray,
    fault_gains: FloatArray,
    config: FloatArray,
    model: FloatArray,
    dt: float,
    time_s: float,
    memory: FloatArray,
    ftc_memory: FloatArray,
    control: FloatArray,
    ftc_output: FloatArray,
    scratch: FloatArray,
) -> None:
    """One control tick with fault tolerance for one vehicle.

    Fills ``control`` (CONTROL_OUTPUT_SIZE,) as ``controller_tick_one`` does and
    ``ftc_output`` (FTC_OUTPUT_SIZE,), and advances ``memory`` (MEMORY_SIZE,) and
    ``ftc_memory`` (FTC_MEMORY_SIZE,, zeros before the first tick) in place. ``scratch`` is
    ``FTC_SCRATCH_SHAPE``. ``fault_gains`` is the set mode ``bank`` switches to.
    """
    estimate = ftc_output[FO_EFFECTIVENESS : FO_EFFECTIVENESS + MOTOR_COUNT]
    if config[FC_ESTIMATE] == 0.0:
        # Passive without the estimator: the paper's tick, healthy rotors, nothing detected.
        no_estimate_one(ftc_output)
        passive_tick_one(state, setpoint, gains, model, dt, memory, control, estimate, scratch)
        return
    estimate_one(state, model, config, dt, ftc_memory, scratch, estimate)
    mode = config[FC_MODE]
    if mode == MODE_RELAXED:
        total_loss_one(state, model, config, dt, time_s, ftc_memory, scratch)
    # Detection: the worst rotor below 1 − threshold for the persistence time.
    threshold = 1.0 - config[FC_THRESHOLD]
    worst = 0
    for i in range(1, MOTOR_COUNT):
        if estimate[i] < estimate[worst]:
            worst = i
    if estimate[worst] < threshold:
        ftc_memory[FM_BELOW_S] += dt
    else:
        ftc_memory[FM_BELOW_S] = 0.0
    if ftc_memory[FM_DETECTED] == 0.0 and (
        estimate[worst] < threshold and ftc_memory[FM_BELOW_S] >= config[FC_PERSISTENCE] - 0.5 * dt
    ):
        ftc_memory[FM_DETECTED] = 1.0
        ftc_memory[FM_DETECT_TIME] = time_s
    detected = ftc_memory[FM_DETECTED] != 0.0
    ftc_output[FO_DETECTED] = 1.0 if detected else 0.0
    ftc_output[FO_DETECT_TIME] = ftc_memory[FM_DETECT_TIME] if detected else math.nan
    if detected:
        highest = estimate[0]
        total = 0.0
        for i in range(MOTOR_COUNT):
            highest = max(highest, estimate[i])
            total += estimate[i]
        if highest < threshold and highest - estimate[worst] <= config[FC_COMMON_TOLERANCE]:
            ftc_output[FO_MOTOR] = MOTOR_ALL
            ftc_output[FO_SPEED_LOSS] = 1.0 - math.sqrt(total / MOTOR_COUNT)
        else:
            ftc_output[FO_MOTOR] = worst + 1.0
            ftc_output[FO_SPEED_LOSS] = 1.0 - math.sqrt(estimate[worst])
    else:
        ftc_output[FO_MOTOR] = 0.0
        ftc_output[FO_SPEED_LOSS] = 0.0
    relaxed_motor = int(ftc_memory[FM_RELAXED_MOTOR])
    if relaxed_motor != 0:
        # The motor relaxed hover flies without, whatever the least squares says since (it
        # learns nothing more of a stopped rotor, and its prior pulls it back to healthy).
        ftc_output[FO_MOTOR] = relaxed_motor
        ftc_output[FO_SPEED_LOSS] = ftc_memory[FM_RELAXED_LOSS]
        kept = 1.0 - ftc_memory[FM_RELAXED_LOSS]
        estimate[relaxed_motor - 1] = kept * kept
    ftc_output[FO_ACTIVE_MODE] = mode if detected else 0.0
    if mode == MODE_RELAXED and detected and relaxed_motor == 0:
        ftc_output[FO_ACTIVE_MODE] = MODE_REALLOCATE  # relaxed flies as reallocate until then
    # The effectiveness the controller mixes with: healthy but in the active modes.
    effectiveness = scratch[_SR_EFFECTIVENESS]
    reallocating = mode != MODE_PASSIVE and (detected or config[FC_EARLY_REALLOCATION] != 0.0)
    for i in range(MOTOR_COUNT):
        effectiveness[i] = estimate[i] if reallocating else 1.0
    flight_gains = gains
    if mode == MODE_BANK and detected:
        flight_gains = fault_gains
        if ftc_memory[FM_SWITCHED] == 0.0:
            # The switch tick: integrals re-initialised so that the bank's set commands what
            # the flight set would have commanded now (``control.bumpless_memory_one``).
            bumpless_memory_one(
                state,
                setpoint,
                gains,
                fault_gains,
                model,
                memory,
                scratch[_SR_CONTROL : _SR_CONTROL + BUMPLESS_SCRATCH_SHAPE[0]],
            )
            ftc_memory[FM_SWITCHED] = 1.0
    control_scratch = scratch[_SR_CONTROL:_SR_CONTROL_END]
    prioritise = reallocating and config[FC_ATTITUDE_PRIORITY] != 0.0
    if relaxed_motor != 0:
        relaxed_tick_one(
            state,
            setpoint,
            config[FC_RELAXED : FC_RELAXED + RELAXED_GAIN_SIZE],
            model,
            relaxed_motor,
            dt,
            ftc_memory[FM_RELAXED_MEMORY : FM_RELAXED_MEMORY + RELAXED_MEMORY_SIZE],
            control,
        )
    else:
        controller_tick_effective_one(
            state,
            setpoint,
            flight_gains,
            model,
            dt,
            memory,
            control,
            control_scratch,
            effectiveness,
            prioritise,
        )
    # What the next tick's estimator needs.
    for i in range(STATE_SIZE):
        ftc_memory[FM_PREVIOUS_STATE + i] = state[i]
    ticks = int(ftc_memory[FM_TICKS])
    history = FM_COMMAND_HISTORY + MOTOR_COUNT * (ticks % COMMAND_HISTORY_ROWS)
    for i in range(MOTOR_COUNT):
        ftc_memory[history + i] = control[O_MOTOR + i]
        ftc_memory[FM_ESTIMATE + i] = estimate[i]
    ftc_memory[FM_TICKS] = ticks + 1.0
