"""The pacer's idle work (``firmware_sim.autopilot.clock``): what it is handed and when.

A fake :class:`IdleWork` records every call. Checked: idle work is served once at the start
of the idle window whatever the input (output queued by the tick, a log download, goes out
without waiting for input), input that is there is served with the deadline
``IDLE_MARGIN_US`` before the tick's, pending output is served again without waiting for
input, a wait for input never reaches past the point where the pacer would stop sleeping, a
tick that overran gets no idle work at all, and a pacer with a burst (a lockstep cap) runs on
until it is that far ahead, then waits the lead out once (on a fake clock). No assertion is
on how long anything took.
"""

from __future__ import annotations

import time

import pytest

from firmware_sim.autopilot.clock import IDLE_MARGIN_US, Pacer

pytestmark = pytest.mark.unit

PERIOD_US = 20_000
"""Long enough that the idle window (period minus margin) is not over before the first call."""


class FakeIdle:
    """Input ready ``inputs`` times; each serve leaves output pending ``pending_rounds`` more
    times."""

    def __init__(self, inputs: int, pending_rounds: int = 0) -> None:
        self.inputs = inputs
        self.pending_rounds = pending_rounds
        self.waits: list[tuple[int, float]] = []
        """(monotonic ns at the call, timeout s) of every wait_input."""
        self.serves: list[int] = []
        """deadline_ns of every serve_idle."""
        self._left = 0

    def wait_input(self, timeout_s: float) -> bool:
        self.waits.append((time.monotonic_ns(), timeout_s))
        if self.inputs > 0:
            self.inputs -= 1
            self._left = self.pending_rounds
            return True
        time.sleep(timeout_s)  # as a real wait for input would, none coming
        return False

    def serve_idle(self, deadline_ns: int) -> bool:
        self.serves.append(deadline_ns)
        if self._left > 0:
            self._left -= 1
            return True
        return False


def test_input_is_served_with_the_deadline_a_margin_before_the_tick() -> None:
    start_ns = time.monotonic_ns()
    pacer = Pacer(PERIOD_US, "hybrid")
    deadline_ns = pacer._next_ns
    idle = FakeIdle(inputs=3)
    pacer.wait(idle)
    end_ns = deadline_ns - IDLE_MARGIN_US * 1000
    assert idle.serves == [end_ns] * 4, (
        f"serve_idle deadlines {idle.serves}, expected four (one at once, one per input) at "
        f"the tick's deadline minus {IDLE_MARGIN_US} µs ({end_ns})"
    )
    # Waiting for input ends where the hybrid pacer would have stopped sleeping.
    window_s = (deadline_ns - pacer.spin_margin_ns - start_ns) / 1e9
    longest = max(timeout for _, timeout in idle.waits)
    assert longest <= window_s, (
        f"a wait for input of {longest:.6f} s, past the hybrid sleep window {window_s:.6f} s"
    )


def test_pending_output_is_served_again_without_waiting_for_input() -> None:
    pacer = Pacer(PERIOD_US, "sleep")
    idle = FakeIdle(inputs=1, pending_rounds=4)
    pacer.wait(idle)
    assert len(idle.serves) == 6, (
        f"{len(idle.serves)} serve_idle calls for one input with 4 rounds of pending output, "
        "expected 6 (one at once, then the input and its 4 rounds)"
    )
    # One wait that found the input, then only the final waits that found nothing.
    assert idle.waits[0][1] > 0
    assert all(timeout > 0 for _, timeout in idle.waits), "a blocking pacer polled busily"


def test_a_spinning_pacer_only_looks_for_input() -> None:
    pacer = Pacer(PERIOD_US, "spin")
    idle = FakeIdle(inputs=2)
    pacer.wait(idle)
    assert idle.serves and all(timeout == 0.0 for _, timeout in idle.waits), (
        f"spin pacer waited for input with timeouts {sorted({t for _, t in idle.waits})}"
    )


def test_output_queued_by_the_tick_goes_out_without_input() -> None:
    pacer = Pacer(PERIOD_US, "sleep")
    idle = FakeIdle(inputs=0, pending_rounds=0)
    idle._left = 3  # a log download queued by the tick: no input will come
    pacer.wait(idle)
    assert len(idle.serves) == 4, (
        f"{len(idle.serves)} serve_idle calls for 3 rounds of queued output and no input, "
        "expected 4 (until nothing was left)"
    )


def test_a_tick_that_overran_gets_no_idle_work() -> None:
    pacer = Pacer(1000, "hybrid")
    time.sleep(0.005)  # the "work" of this tick ran past the next deadline
    idle = FakeIdle(inputs=5)
    pacer.wait(idle)
    assert pacer.stats.overruns == 1
    assert idle.serves == [] and idle.waits == [], (
        f"an overrun tick still did idle work: {len(idle.waits)} waits, {len(idle.serves)} serves"
    )


class FakeTime:
    """The clock module's ``time``: a monotonic clock that only sleeps move."""

    def __init__(self) -> None:
        self.now_ns = 1_000_000_000
        self.sleeps: list[float] = []

    def monotonic_ns(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now_ns += round(seconds * 1e9)


def test_a_pacer_with_a_burst_runs_on_until_it_is_that_far_ahead_then_waits_it_out(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A lockstep cap (--speedup) paces the average: ticks run back to back while the loop is
    # at most a burst ahead, and one wait then takes the lead, not one wait a tick.
    fake = FakeTime()
    monkeypatch.setattr("firmware_sim.autopilot.clock.time", fake)
    pacer = Pacer(1000, "sleep", burst_us=2500)
    leads = [pacer.wait() for _ in range(6)]
    # Instant ticks: 1 and 2 ms ahead run on, 3 ms ahead waits to its deadline; and again.
    assert fake.sleeps == [0.003, 0.003], fake.sleeps
    assert leads == [-1000, -2000, 0, -1000, -2000, 0], leads
    assert pacer.stats.overruns == 0
