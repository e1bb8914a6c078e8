"""The firmware's one source of time, in integer microseconds, and the fixed-rate pacer.

In lockstep, time is simulated: it advances by exactly one tick period per tick and nothing
else moves it, so a run is deterministic. In realtime it is the monotonic wall clock. Flight
code asks the clock; it never calls ``time.time()``.

The pacer waits for absolute deadlines t0 + n·period, never ``sleep(period)`` after the work,
so the work's duration does not accumulate into drift. How it waits is a choice between CPU
and punctuality on this kind of machine, where a sleeping thread wakes up to ~1 ms late:
``sleep`` (no CPU, late wakes), ``spin`` (a busy core, ~µs punctual), or ``hybrid`` (sleep
until ``spin_margin`` before the deadline, then spin).

The pacer's wait is also where idle work runs (:class:`IdleWork`, the MAVLink endpoint): given
one, it waits for the work's input instead of sleeping (until the point where it would stop
sleeping anyway), and runs the work as input arrives and while it has output pending,
starting nothing within ``idle_margin`` of the deadline. So a ground station's requests are
answered within microseconds instead of at the next tick, and a tick starts as punctually as
before: the margin is more than the hybrid spin margin, and more than one piece of the work
takes.

The loop's thread may also run under the operating system's realtime scheduling
(:func:`use_realtime_priority`, ``firmware-sim --realtime-priority N``): on a machine whose
cores are busy (a ground station flooding the vehicle, other processes), the kernel's fair
scheduler may run another process for milliseconds when a tick is due; a SCHED_FIFO thread
runs as soon as it is runnable, ahead of every normal one (PX4's SITL gives its work queues
pthread priorities for the same reason).

Must not import: ``firmware_sim.plant``.
"""

import os
import time
from dataclasses import dataclass, field
from typing import Protocol

from firmware_sim.core.errors import ConfigError

WAIT_METHODS = ("sleep", "hybrid", "spin")
IDLE_MARGIN_US = 500
"""Idle work starts nothing this close to a deadline: above the hybrid spin margin (so the
late wake of a wait for input falls where a sleep's would) plus a message handler's time."""


class IdleWork(Protocol):
    """Work done between ticks: queued output, and input as it arrives (the MAVLink
    endpoint)."""

    def wait_input(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` (0: not at all) for input; True if there is some."""
        ...

    def serve_idle(self, deadline_ns: int) -> bool:
        """Do what input and queued output ask, starting nothing once ``time.monotonic_ns()``
        reaches ``deadline_ns``; True while work is left that needs no new input."""
        ...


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


KEEP_SAMPLES = 1_000_000
"""Per-tick timings a flight keeps for its summary's percentiles (about 40 minutes at 400 Hz):
the first ones, so that a long flight's memory stays bounded."""


class Pacer:
    """Waits for absolute deadlines of a fixed-rate loop and measures its punctuality."""

    def __init__(
        self,
        period_us: int,
        method: str = "hybrid",
        spin_margin_us: int = 300,
        keep_samples: int = KEEP_SAMPLES,
        idle_margin_us: int = IDLE_MARGIN_US,
        burst_us: int = 0,
    ) -> None:
        if method not in WAIT_METHODS:
            raise ValueError(f"wait method {method!r} is not one of {', '.join(WAIT_METHODS)}")
        if period_us <= 0:
            raise ValueError(f"tick period {period_us} µs must be positive")
        self.period_ns = period_us * 1000
        self.method = method
        self.spin_margin_ns = spin_margin_us * 1000
        self.idle_margin_ns = idle_margin_us * 1000
        self.keep_samples = keep_samples
        self.burst_ns = burst_us * 1000
        """Ahead of the deadline by at most this, the loop runs on instead of waiting."""
        self.stats = PacerStats()
        self._next_ns = time.monotonic_ns() + self.period_ns

    def wait(self, idle: IdleWork | None = None) -> int:
        """Block until the next deadline, doing ``idle`` work meanwhile; returns how late the
        tick starts, in µs.

        Call it once per tick, after the tick's work. A tick whose work overran the next
        deadline counts as an overrun (and gets no idle work); if it overran by whole periods,
        those deadlines are skipped (counted) rather than run back to back. With a burst, a
        loop ahead of its deadline by at most ``burst_us`` runs on (it returns at once, with
        the tick's start error negative): the ticks of a burst run back to back and the wait
        comes once the lead exceeds it, one wake-up a burst instead of one a tick, and the
        same pace on average (for a lockstep cap, whose ticks need no start on time).
        """
        now = time.monotonic_ns()
        if now > self._next_ns:
            self.stats.overruns += 1
            behind = (now - self._next_ns) // self.period_ns
            if behind > 0:
                self.stats.skipped += behind
                self._next_ns += behind * self.period_ns
        elif self._next_ns - now > self.burst_ns:
            if idle is not None:
                self._serve_until(idle, self._next_ns)
            self._sleep_until(self._next_ns)
        started = time.monotonic_ns()
        error_us = (started - self._next_ns) // 1000
        if len(self.stats.start_errors_us) < self.keep_samples:
            self.stats.start_errors_us.append(error_us)
        self._next_ns += self.period_ns
        return error_us

    def _serve_until(self, idle: IdleWork, deadline_ns: int) -> None:
        """Run ``idle`` once at once (output the tick queued, such as a log download, needs no
        input), then as its input comes and while it has work left, starting nothing after
        ``idle_margin`` before ``deadline_ns``. The wait for input ends where this method's
        own sleep would (``spin_margin`` before the deadline for ``hybrid``), so it adds no
        second, late-waking sleep; input that comes inside the margin waits for the tick."""
        clock = time.monotonic_ns
        serve_end = deadline_ns - self.idle_margin_ns
        if self.method == "hybrid":
            wait_end = deadline_ns - self.spin_margin_ns
        else:
            wait_end = deadline_ns if self.method == "sleep" else serve_end
        # Output queued without new input (a log download) goes out now, not only once some
        # input wakes the wait below.
        pending = idle.serve_idle(serve_end)
        while (now := clock()) < wait_end:
            if not pending:
                # A busy-waiting pacer only looks; the others block until input or the end.
                timeout_s = 0.0 if self.method == "spin" else (wait_end - now) / 1e9
                if not idle.wait_input(timeout_s):
                    continue
                if clock() >= serve_end:
                    return
            pending = idle.serve_idle(serve_end)
            if pending and clock() >= serve_end:
                return

    def _sleep_until(self, deadline_ns: int) -> None:
        if self.method != "spin":
            margin = self.spin_margin_ns if self.method == "hybrid" else 0
            remaining = deadline_ns - margin - time.monotonic_ns()
            if remaining > 0:
                time.sleep(remaining / 1e9)
        while time.monotonic_ns() < deadline_ns:
            pass


def realtime_priorities() -> range | None:
    """The SCHED_FIFO priorities this system has (1..99 on Linux), None where there is none."""
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return None
    fifo = os.SCHED_FIFO
    return range(os.sched_get_priority_min(fifo), os.sched_get_priority_max(fifo) + 1)


def check_realtime_priority(priority: int) -> None:
    """Raise :class:`ConfigError` naming ``priority`` if this system has no such SCHED_FIFO
    priority (outside its range, or no realtime scheduling at all)."""
    allowed = realtime_priorities()
    if allowed is None:
        raise ConfigError(
            f"realtime priority {priority}: this system has no SCHED_FIFO scheduling (Linux has)"
        )
    if priority not in allowed:
        raise ConfigError(
            f"realtime priority {priority} is outside {allowed.start}..{allowed.stop - 1}"
        )


def use_realtime_priority(priority: int) -> None:
    """Run the calling thread (the flight loop's), and the threads it starts from now on, under
    SCHED_FIFO at ``priority``. Raises :class:`ConfigError` naming the value and why it cannot
    be had: as :func:`check_realtime_priority`, or the permission refused (saying what
    grants it)."""
    check_realtime_priority(priority)
    try:
        # pid 0: the calling thread (Linux schedules threads, not processes).
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise ConfigError(
            f"realtime priority {priority} refused: SCHED_FIFO needs root, CAP_SYS_NICE "
            f"(setcap cap_sys_nice+ep on the interpreter) or an RLIMIT_RTPRIO of at least "
            f"{priority} (ulimit -r; limits.conf rtprio); without the option the loop runs "
            "under the normal scheduler"
        ) from None
    except OSError as error:
        raise ConfigError(f"realtime priority {priority} refused: {error}") from None
