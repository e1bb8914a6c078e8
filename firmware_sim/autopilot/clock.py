"""The firmware's one source of time, in integer microseconds, and the fixed-rate pacer.

In lockstep, time is simulated: it advances by exactly one tick period per tick and nothing
else moves it, so a run is deterministic. In realtime it is the monotonic wall clock. Flight
code asks the clock; it never calls ``time.time()``.

The pacer waits for absolute deadlines t0 + n·period, never ``sleep(period)`` after the work,
so the work's duration does not accumulate into drift. How it waits is a choice between CPU
and punctuality on this kind of machine, where a sleeping thread wakes up to ~1 ms late:
``sleep`` (no CPU, late wakes), ``spin`` (a busy core, ~µs punctual), or ``hybrid`` (sleep
until ``spin_margin`` before the deadline, then spin).

Must not import: ``firmware_sim.plant``.
"""

import time
from dataclasses import dataclass, field

WAIT_METHODS = ("sleep", "hybrid", "spin")


class Clock:
    """Monotonic microseconds since the clock was made (realtime) or since tick 0 (lockstep)."""

    def __init__(self, simulated: bool) -> None:
        self.simulated = simulated
        self._origin_ns = time.monotonic_ns()
        self._simulated_us = 0

    def now_us(self) -> int:
        """Microseconds since start: simulated in lockstep, wall-clock in realtime."""
        if self.simulated:
            return self._simulated_us
        return (time.monotonic_ns() - self._origin_ns) // 1000

    def advance_to(self, time_us: int) -> None:
        """Lockstep only: move simulated time forward to ``time_us``."""
        if not self.simulated:
            raise RuntimeError("advance_to is for a simulated clock")
        if time_us < self._simulated_us:
            raise ValueError(
                f"simulated time cannot go back from {self._simulated_us} to {time_us}"
            )
        self._simulated_us = time_us


@dataclass
class PacerStats:
    """How punctual the loop was: tick-start errors in µs, overruns, skipped ticks."""

    start_errors_us: list[int] = field(default_factory=list)
    overruns: int = 0
    """Ticks whose work ended after the next tick's deadline."""
    skipped: int = 0
    """Deadlines dropped to catch up after an overrun longer than a whole period."""


class Pacer:
    """Waits for absolute deadlines of a fixed-rate loop and measures its punctuality."""

    def __init__(
        self,
        period_us: int,
        method: str = "hybrid",
        spin_margin_us: int = 300,
        keep_samples: int = 1_000_000,
    ) -> None:
        if method not in WAIT_METHODS:
            raise ValueError(f"wait method {method!r} is not one of {', '.join(WAIT_METHODS)}")
        if period_us <= 0:
            raise ValueError(f"tick period {period_us} µs must be positive")
        self.period_ns = period_us * 1000
        self.method = method
        self.spin_margin_ns = spin_margin_us * 1000
        self.keep_samples = keep_samples
        self.stats = PacerStats()
        self._next_ns = time.monotonic_ns() + self.period_ns

    def wait(self) -> int:
        """Block until the next deadline; returns how late the tick starts, in µs.

        Call it once per tick, after the tick's work. A tick whose work overran the next
        deadline counts as an overrun; if it overran by whole periods, those deadlines are
        skipped (counted) rather than run back to back.
        """
        now = time.monotonic_ns()
        if now > self._next_ns:
            self.stats.overruns += 1
            behind = (now - self._next_ns) // self.period_ns
            if behind > 0:
                self.stats.skipped += behind
                self._next_ns += behind * self.period_ns
        else:
            self._sleep_until(self._next_ns)
        started = time.monotonic_ns()
        error_us = (started - self._next_ns) // 1000
        if len(self.stats.start_errors_us) < self.keep_samples:
            self.stats.start_errors_us.append(error_us)
        self._next_ns += self.period_ns
        return error_us

    def _sleep_until(self, deadline_ns: int) -> None:
        if self.method != "spin":
            margin = self.spin_margin_ns if self.method == "hybrid" else 0
            remaining = deadline_ns - margin - time.monotonic_ns()
            if remaining > 0:
                time.sleep(remaining / 1e9)
        while time.monotonic_ns() < deadline_ns:
            pass
