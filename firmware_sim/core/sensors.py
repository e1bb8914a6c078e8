r"""Sensor noise: the controller sees the plant's state plus seeded Gaussian noise.

The paper's model is noiseless, and so is the default (every standard deviation 0: the state
passes through untouched, bit for bit, and no kernel runs). With noise, each of the 12 state
slots gets an independent zero-mean Gaussian error of its group's standard deviation:
position (m), velocity (m/s), attitude (rad) and attitude rates (rad/s; the Euler-angle rates
of ``core.state``), which is what a state estimator's output looks like to the controller
above it (ArduPilot's and PX4's controllers fly on the EKF's estimate, not on raw sensors).
The plant, the metrics, the run file and the onboard log keep the true state; only the
controller, the setpoint source and the fault estimator see the measurement.

**Counter-based, so runs repeat.** The error of slot j at tick n of a flight seeded s is a pure
function N(s, n, j); no generator state is carried, so a batch run, a single flight, a replay
from any tick and a flight after a reboot draw the same numbers, in any order, on any number
of threads. n counts from the flight's first tick (the firmware counts from arming, so a
MAVLink flight is reproducible relative to its arming tick, as the test plugin promises). The
noise is applied where the plant's state enters the loop, before the state delay line
(``core.delay``): a delayed measurement carries the error drawn when it was taken.

The generator: h = mix(s·φ + n), with mix the SplitMix64 finaliser (Steele, Lea and Flood,
"Fast splittable pseudorandom number generators", OOPSLA 2014) and φ = 0x9E3779B97F4A7C15;
pair p (slots 2p, 2p + 1) takes the two 53-bit uniforms u = (mix(h + (2p + k)·φ) >> 11 + 1)·2⁻⁵³,
k = 1, 2, in (0, 1], and the Box-Muller transform gives two independent standard normals,
√(−2 ln u₁)·cos 2πu₂ and √(−2 ln u₁)·sin 2πu₂.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.state import STATE_SIZE

SN_SEED = 0
"""The flight's seed, a whole number in 0..2³¹ − 1 (SIM_SEED), held exactly as a float."""
SN_POSITION = 1
"""Standard deviation of the position error, m (SIM_NOISE_POS)."""
SN_VELOCITY = 2
"""Standard deviation of the velocity error, m/s (SIM_NOISE_VEL)."""
SN_ATTITUDE = 3
"""Standard deviation of the roll, pitch and yaw error, rad (SIM_NOISE_ATT)."""
SN_RATE = 4
"""Standard deviation of the attitude-rate (Euler-angle rate) error, rad/s (SIM_NOISE_RATE)."""
SENSOR_NOISE_SIZE = 5

MAX_SEED = 2**31 - 1

_GROUP_OF_SLOT = np.array([SN_POSITION] * 3 + [SN_VELOCITY] * 3 + [SN_ATTITUDE] * 3 + [SN_RATE] * 3)
"""The standard deviation (``SN_*``) each ``core.state`` slot takes."""

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
_UNIT = 2.0**-53


def sensor_noise(
    seed: int = 0,
    position_m: float = 0.0,
    velocity_ms: float = 0.0,
    attitude_rad: float = 0.0,
    rate_rads: float = 0.0,
) -> FloatArray:
    """The (SENSOR_NOISE_SIZE,) noise configuration; ConfigError naming a bad value (a seed
    outside 0..2³¹ − 1, a standard deviation that is negative or not finite)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ConfigError(f"sensor noise seed {seed!r} is not a whole number")
    if not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"sensor noise seed {seed} is not in 0..{MAX_SEED}")
    config = np.zeros(SENSOR_NOISE_SIZE)
    config[SN_SEED] = float(seed)
    for slot, name, value in (
        (SN_POSITION, "position", position_m),
        (SN_VELOCITY, "velocity", velocity_ms),
        (SN_ATTITUDE, "attitude", attitude_rad),
        (SN_RATE, "rate", rate_rads),
    ):
        if not (math.isfinite(value) and value >= 0.0):
            raise ConfigError(f"sensor noise {name} standard deviation {value!r} is not >= 0")
        config[slot] = float(value)
    return config


def no_noise(batch: int) -> FloatArray:
    """(B, SENSOR_NOISE_SIZE): ``simulate``'s noise argument for noiseless flights."""
    return np.zeros((batch, SENSOR_NOISE_SIZE))


@kernel
def is_noisy(config: FloatArray) -> bool:
    """True if any standard deviation of ``config`` is above zero."""
    return bool(
        config[SN_POSITION] > 0.0
        or config[SN_VELOCITY] > 0.0
        or config[SN_ATTITUDE] > 0.0
        or config[SN_RATE] > 0.0
    )


@kernel
def _mix(value: np.uint64) -> np.uint64:
    value = (value ^ (value >> np.uint64(30))) * _MIX_1
    value = (value ^ (value >> np.uint64(27))) * _MIX_2
    return value ^ (value >> np.uint64(31))


@kernel
def _uniform(value: np.uint64) -> float:
    """(0, 1]: never 0, so that its logarithm is finite."""
    return float((value >> np.uint64(11)) + np.uint64(1)) * _UNIT


@kernel
def sense_one(config: FloatArray, tick: int, state: FloatArray, measured: FloatArray) -> None:
    """``measured`` (12,) = ``state`` (12,) plus tick ``tick``'s noise of ``config``; a plain
    copy when ``config`` has no noise. ``tick`` counts from the flight's first tick."""
    if not is_noisy(config):
        for slot in range(STATE_SIZE):
            measured[slot] = state[slot]
        return
    key = _mix(np.uint64(config[SN_SEED]) * _GOLDEN + np.uint64(tick))
    for pair in range(STATE_SIZE // 2):
        first = _uniform(_mix(key + np.uint64(2 * pair + 1) * _GOLDEN))
        second = _uniform(_mix(key + np.uint64(2 * pair + 2) * _GOLDEN))
        radius = math.sqrt(-2.0 * math.log(first))
        angle = 2.0 * math.pi * second
        slot = 2 * pair
        measured[slot] = state[slot] + config[_GROUP_OF_SLOT[slot]] * radius * math.cos(angle)
        measured[slot + 1] = state[slot + 1] + (
            config[_GROUP_OF_SLOT[slot + 1]] * radius * math.sin(angle)
        )
