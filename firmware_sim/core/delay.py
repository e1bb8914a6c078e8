"""Delay lines in simulated time: what the controller sees, or the plant gets, K ticks late.

A control loop's latency (sensor and link delay before the controller, command delay before
the motors) is modelled as a whole number of control ticks, so that a lockstep run stays
bit-reproducible and a batch simulation flies exactly the delay a firmware flies.

A delay line of K ticks is a ring buffer of K rows, a value passed in and returned like the
controller memory (never hidden in an object). At tick n, row ``n mod K`` holds the sample
pushed at tick n − K: it is read out, then overwritten with tick n's sample. Before tick K
the rows still hold their initial fill: the state at rest for the state line (the vehicle
stood still before t = 0), zero speeds for the command line (the motors were stopped). K = 0
passes the sample through. The tick number is the loop's own counter, so a line needs no
head index of its own.

Used by the firmware's flight loop (``autopilot.flight``, B = 1) and by the batch simulation
(``core.sim.simulate``), through :func:`delay_one`.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import numpy as np
import numpy.typing as npt

from firmware_sim.core._jit import allocating_kernel, kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError

IntArray = npt.NDArray[np.int64]

MAX_DELAY_TICKS = 400
"""Largest delay a line takes: one second at the default 400 Hz loop."""


def check_delay_ticks(value: int, name: str = "delay") -> int:
    """``value`` if it is a whole number of ticks in 0..``MAX_DELAY_TICKS``; ConfigError
    naming ``name``, the value and the allowed range otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ConfigError(f"{name} {value!r} is not a whole number of ticks")
    if not 0 <= value <= MAX_DELAY_TICKS:
        raise ConfigError(f"{name} {value} ticks is not in 0..{MAX_DELAY_TICKS}")
    return int(value)


@kernel
def line_rows(delay_ticks: int) -> int:
    """Rows of the ring buffer of a ``delay_ticks`` line (one for K = 0, never read)."""
    return max(1, delay_ticks)


def new_delay_line(initial: FloatArray, delay_ticks: int) -> FloatArray:
    """(B, max(K, 1), W) ring buffers, every row holding ``initial`` (B, W)."""
    initial = np.atleast_2d(np.asarray(initial, dtype=np.float64))
    rows = max(1, check_delay_ticks(delay_ticks))
    return np.ascontiguousarray(np.repeat(initial[:, None, :], rows, axis=1))


def no_delays(batch: int) -> IntArray:
    """(B,) zero delays: ``simulate``'s delay arguments for flights without latency."""
    return np.zeros(batch, dtype=np.int64)


@kernel
def delay_one(
    buffer: FloatArray, delay_ticks: int, tick: int, sample: FloatArray, out: FloatArray
) -> None:
    """One vehicle's line at ``tick``: ``out`` (W,) gets the sample of tick − K, ``buffer``
    (≥ K, W) keeps ``sample`` (W,) in its place. ``out`` must not alias ``sample``."""
    width = sample.shape[0]
    if delay_ticks <= 0:
        for i in range(width):
            out[i] = sample[i]
        return
    row = buffer[tick % delay_ticks]
    for i in range(width):
        out[i] = row[i]
        row[i] = sample[i]


@allocating_kernel
def delay(
    buffers: FloatArray, delay_ticks: IntArray, tick: int, samples: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Batch form of :func:`delay_one`: buffers (B, L, W), delays (B,), samples (B, W) →
    (the samples of tick − K (B, W), buffers after the tick). The buffers passed in are not
    modified."""
    after = buffers.copy()
    delayed = np.empty_like(samples)
    for row in range(samples.shape[0]):
        delay_one(after[row], delay_ticks[row], tick, samples[row], delayed[row])
    return delayed, after
