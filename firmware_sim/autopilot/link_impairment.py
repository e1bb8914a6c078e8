"""A seeded impairment stage for the realtime plant link: delay, jitter, loss and reordering.

This machine's kernel has no ``netem`` qdisc, so the link is impaired in user space, in the
firmware's side of the plant link (``autopilot.plant_link``), off by default:

    firmware-sim --link-impair delay=MS,jitter=MS,loss=P,reorder=P,seed=N[,commands=1]

Each sample (a received plant state; with ``commands=1`` also each motor command sent) enters a
small queue keyed by its wall-clock release time: its arrival plus ``delay`` plus a jitter
drawn uniformly from [−jitter, +jitter] (never before its arrival), after a loss draw that
drops it with probability ``loss``; with probability ``reorder`` it swaps release times with
the sample queued just before it (if one is still held), so the two come out in the other
order. Samples leave in release-time order when the loop next looks (once a tick: a release
is seen up to one tick late). Every sample takes the same three draws from one PCG64 stream
seeded with ``seed`` (the command stage its own stream), so a seed gives one sequence of
fates whatever the options. The clock is injected, so the stage is tested without sleeping.

Realtime only: in lockstep a tick waits for the plant's answer to it, and delays there are
``--link-delay-ticks`` and ``--command-delay-ticks`` in simulated time (``core.delay``).

Must not import: ``firmware_sim.plant``; zenoh (the stage holds any values).
"""

import heapq
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from firmware_sim.core.errors import ConfigError

T = TypeVar("T")

QUEUE_CAPACITY = 1024
"""Samples held at most; beyond it the one due first is dropped (a delay of 1 s at a 400 Hz
plant holds 400, so no accepted delay reaches it)."""

MAX_DELAY_MS = 1000.0
"""Largest delay plus jitter accepted, ms."""

KEYS = ("delay", "jitter", "loss", "reorder", "seed", "commands")
"""The keys ``--link-impair`` takes."""


@dataclass(frozen=True)
class Impairment:
    """What the stage does to each sample (the module docstring says how)."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    """Probability in [0, 1) that a sample is dropped."""
    reorder: float = 0.0
    """Probability in [0, 1] that a sample swaps places with the one held before it."""
    seed: int = 0
    commands: bool = False
    """Impair the motor commands too (their own stream of the same seed)."""

    def __post_init__(self) -> None:
        for name, value, low, high in (
            ("delay", self.delay_ms, 0.0, MAX_DELAY_MS),
            ("jitter", self.jitter_ms, 0.0, MAX_DELAY_MS),
            ("delay+jitter", self.delay_ms + self.jitter_ms, 0.0, MAX_DELAY_MS),
        ):
            if not (math.isfinite(value) and low <= value <= high):
                raise ConfigError(f"--link-impair {name}={value:g} ms is not in {low:g}..{high:g}")
        if not (0.0 <= self.loss < 1.0):
            raise ConfigError(f"--link-impair loss={self.loss:g} is not in [0, 1)")
        if not (0.0 <= self.reorder <= 1.0):
            raise ConfigError(f"--link-impair reorder={self.reorder:g} is not in [0, 1]")
        if self.seed < 0:
            raise ConfigError(f"--link-impair seed={self.seed} must be >= 0")

    def describe(self) -> str:
        """The option's text for this impairment, for logs and tables."""
        return (
            f"delay={self.delay_ms:g},jitter={self.jitter_ms:g},loss={self.loss:g},"
            f"reorder={self.reorder:g},seed={self.seed},commands={int(self.commands)}"
        )


def _probability_or_ms(key: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"--link-impair {key}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"--link-impair {key}={text!r} is not finite")
    return value


def parse_impairment(text: str) -> Impairment:
    """``delay=MS,jitter=MS,loss=P,reorder=P,seed=N,commands=0|1`` (any subset, each at
    most once) → :class:`Impairment`; ConfigError naming the bad key or value and the allowed
    ones."""
    values: dict[str, str] = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--link-impair {item!r} is not KEY=VALUE (keys: {', '.join(KEYS)})")
        if key not in KEYS:
            raise ConfigError(f"--link-impair key {key!r} is not one of {', '.join(KEYS)}")
        if key in values:
            raise ConfigError(f"--link-impair key {key!r} is given twice")
        values[key] = value.strip()
    options: dict[str, float | int | bool] = {}
    for key, field_name in (
        ("delay", "delay_ms"),
        ("jitter", "jitter_ms"),
        ("loss", "loss"),
        ("reorder", "reorder"),
    ):
        if key in values:
            options[field_name] = _probability_or_ms(key, values[key])
    if "seed" in values:
        try:
            options["seed"] = int(values["seed"])
        except ValueError:
            raise ConfigError(
                f"--link-impair seed={values['seed']!r} is not a whole number"
            ) from None
    if "commands" in values:
        if values["commands"] not in ("0", "1"):
            raise ConfigError(f"--link-impair commands={values['commands']!r} is not 0 or 1")
        options["commands"] = values["commands"] == "1"
    return Impairment(**options)  # type: ignore[arg-type]


class ImpairmentStage(Generic[T]):
    """One direction of an impaired link: ``push`` what arrives, ``pop_due`` what is released.

    ``clock`` gives seconds (``time.monotonic`` in flight, a fake clock in tests); ``stream``
    picks an independent random stream of the seed (0 states, 1 commands).
    """

    def __init__(self, impairment: Impairment, clock: Callable[[], float], stream: int = 0) -> None:
        self.impairment = impairment
        self._clock = clock
        self._random = np.random.Generator(np.random.PCG64([impairment.seed, stream]))
        self._held: list[tuple[float, int, T]] = []
        """Heap of (release time s, arrival number, sample)."""
        self._arrivals = itertools.count()
        self._last: tuple[float, int] | None = None
        """Release key of the sample pushed last, while it is held (a reorder partner)."""
        self.pushed = 0
        self.dropped = 0
        self.reordered = 0

    def __len__(self) -> int:
        return len(self._held)

    def push(self, sample: T) -> None:
        """A sample arrives now: drop it, or hold it until its release time."""
        now = self._clock()
        lose, spread, swap = self._random.random(3)
        self.pushed += 1
        if lose < self.impairment.loss:
            self.dropped += 1
            return
        seconds = (
            self.impairment.delay_ms + (2.0 * spread - 1.0) * self.impairment.jitter_ms
        ) / 1e3
        release = now + max(0.0, seconds)
        number = next(self._arrivals)
        if swap < self.impairment.reorder and self._swap_with_last(release, number, sample):
            return
        heapq.heappush(self._held, (release, number, sample))
        self._last = (release, number)
        if len(self._held) > QUEUE_CAPACITY:
            heapq.heappop(self._held)

    def _swap_with_last(self, release: float, number: int, sample: T) -> bool:
        """Give this sample the release time of the one pushed before it, still held, and
        that one the later of the two times: the two leave in the other order."""
        held = [i for i, entry in enumerate(self._held) if entry[:2] == self._last]
        if not held:
            return False
        index = held[0]
        held_release, held_number, held_sample = self._held[index]
        later = max(release, held_release)
        self._held[index] = (later, number, held_sample)
        heapq.heapify(self._held)
        heapq.heappush(self._held, (held_release, held_number, sample))
        self._last = None
        self.reordered += 1
        return True

    def clear(self) -> None:
        """Forget every held sample (a new flight after a reboot in place)."""
        self._held.clear()
        self._last = None

    def pop_due(self) -> list[T]:
        """Every held sample whose release time has come, in release order."""
        now = self._clock()
        due: list[T] = []
        while self._held and self._held[0][0] <= now:
            release, number, sample = heapq.heappop(self._held)
            if self._last == (release, number):
                self._last = None
            due.append(sample)
        return due
