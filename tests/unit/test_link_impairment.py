"""The realtime link impairment stage (``autopilot.link_impairment``) on an injected clock
(no sleeps, no sockets), and ``firmware-sim``'s refusal of bad delay and impairment options."""

import itertools
import math

import numpy as np
import pytest

from firmware_sim.autopilot.link_impairment import (
    Impairment,
    ImpairmentStage,
    parse_impairment,
)
from firmware_sim.autopilot.main import main
from firmware_sim.core.errors import ConfigError

PERIOD_S = 0.0025
"""One plant state every 2.5 ms (400 Hz), and the loop looks as often."""


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def run(impairment: Impairment, samples: int) -> tuple[list[tuple[int, float]], ImpairmentStage]:
    """Push sample i at i·PERIOD_S, look once a period (on after the last, until none is
    held): (sample, time it came out) in the order they came out."""
    clock = FakeClock()
    stage: ImpairmentStage[tuple[int, float]] = ImpairmentStage(impairment, clock)
    out: list[tuple[int, float]] = []
    for i in range(samples):
        clock.now = i * PERIOD_S
        stage.push((i, clock.now))
        out.extend((n, clock.now) for n, _ in stage.pop_due())
    look = samples
    while len(stage) and look < samples + 1000:
        clock.now = look * PERIOD_S
        out.extend((n, clock.now) for n, _ in stage.pop_due())
        look += 1
    assert len(stage) == 0, f"{len(stage)} samples still held 2.5 s after the last push"
    return out, stage


def test_the_options_parse_any_subset() -> None:
    assert parse_impairment("delay=20,loss=0.1") == Impairment(delay_ms=20.0, loss=0.1)
    assert parse_impairment("delay=5,jitter=2,loss=0.3,reorder=0.05,seed=7,commands=1") == (
        Impairment(5.0, 2.0, 0.3, 0.05, 7, True)
    )


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("latency=5", "key 'latency' is not one of delay, jitter, loss, reorder, seed, commands"),
        ("delay=fast", "delay='fast' is not a number"),
        ("delay=-1", r"delay=-1 ms is not in 0\.\.1000"),
        ("delay=900,jitter=200", r"delay\+jitter=1100 ms is not in 0\.\.1000"),
        ("loss=1", r"loss=1 is not in \[0, 1\)"),
        ("reorder=1.5", r"reorder=1.5 is not in \[0, 1\]"),
        ("seed=1.5", "seed='1.5' is not a whole number"),
        ("commands=yes", "commands='yes' is not 0 or 1"),
        ("delay", "'delay' is not KEY=VALUE"),
        ("loss=0.1,loss=0.2", "key 'loss' is given twice"),
        ("delay=nan", "delay='nan' is not finite"),
    ],
)
def test_a_bad_key_or_value_is_refused_by_name(text: str, named: str) -> None:
    with pytest.raises(ConfigError, match=named):
        parse_impairment(text)


def test_no_impairment_passes_every_sample_through_at_once_in_order() -> None:
    out, stage = run(Impairment(), 500)
    assert [n for n, _ in out] == list(range(500)), "samples lost or reordered"
    assert all(t == n * PERIOD_S for n, t in out), "a sample was held"
    assert stage.dropped == 0 and len(stage) == 0


def test_the_same_seed_gives_the_same_sequence_and_another_seed_another() -> None:
    impairment = Impairment(delay_ms=10.0, jitter_ms=5.0, loss=0.2, reorder=0.1, seed=3)
    first, _ = run(impairment, 2000)
    again, _ = run(impairment, 2000)
    assert first == again, "one seed gave two sequences"
    other, _ = run(Impairment(10.0, 5.0, 0.2, 0.1, seed=4), 2000)
    assert other != first, "seeds 3 and 4 gave the same sequence"


def test_the_delay_stays_within_delay_plus_minus_jitter_and_averages_the_delay() -> None:
    delay_ms, jitter_ms = 20.0, 5.0
    out, _ = run(Impairment(delay_ms=delay_ms, jitter_ms=jitter_ms, seed=1), 10000)
    assert len(out) == 10000, f"{10000 - len(out)} samples lost without loss"
    waited_ms = np.array([(t - n * PERIOD_S) * 1e3 for n, t in out])
    # A release is seen at the next look: up to one period late.
    low, high = delay_ms - jitter_ms, delay_ms + jitter_ms + PERIOD_S * 1e3
    assert waited_ms.min() >= low - 1e-9, f"a sample waited {waited_ms.min():.3f} ms < {low} ms"
    assert waited_ms.max() <= high + 1e-9, f"a sample waited {waited_ms.max():.3f} ms > {high}"
    # Uniform jitter, plus the look's lag of about half a period on average.
    mean, expected = waited_ms.mean(), delay_ms + PERIOD_S * 1e3 / 2
    assert abs(mean - expected) < 0.2, f"mean wait {mean:.3f} ms, expected {expected:.3f} ± 0.2"
    spread = waited_ms.std()
    uniform = math.sqrt((2 * jitter_ms) ** 2 / 12 + (PERIOD_S * 1e3) ** 2 / 12)
    assert abs(spread - uniform) < 0.2, f"wait spread {spread:.3f} ms, expected {uniform:.3f}"


@pytest.mark.parametrize("loss", [0.1, 0.3])
def test_the_loss_fraction_over_10000_samples_is_within_3_sigma(loss: float) -> None:
    count = 10000
    out, stage = run(Impairment(loss=loss, seed=11), count)
    fraction = 1.0 - len(out) / count
    sigma = math.sqrt(loss * (1.0 - loss) / count)
    assert stage.dropped == count - len(out), "the drop counter disagrees with what came out"
    assert abs(fraction - loss) <= 3 * sigma, (
        f"lost {fraction:.4f} of {count}, expected {loss} ± {3 * sigma:.4f} (3 sigma)"
    )


def test_reordering_swaps_neighbours_at_its_rate() -> None:
    count, reorder = 10000, 0.2
    out, stage = run(Impairment(delay_ms=5.0, reorder=reorder, seed=2), count)
    order = [n for n, _ in out]
    assert sorted(order) == list(range(count)), "reordering lost or duplicated samples"
    inversions = sum(1 for a, b in itertools.pairwise(order) if b < a)
    assert inversions == stage.reordered, (
        f"{inversions} neighbours out of order, the stage counted {stage.reordered} swaps"
    )
    assert all(abs(n - position) <= 1 for position, n in enumerate(order)), "moved beyond a place"
    # A swap needs the previous sample still held and not itself swapped: at most the rate.
    sigma = math.sqrt(reorder * (1 - reorder) / count)
    rate = stage.reordered / count
    assert reorder * 0.6 < rate <= reorder + 3 * sigma, f"swap rate {rate:.4f} for {reorder}"


def test_the_command_stream_is_independent_of_the_state_stream() -> None:
    impairment = Impairment(loss=0.5, seed=9)
    clock = FakeClock()
    states: ImpairmentStage[int] = ImpairmentStage(impairment, clock, stream=0)
    commands: ImpairmentStage[int] = ImpairmentStage(impairment, clock, stream=1)
    for i in range(200):
        states.push(i)
        commands.push(i)
    assert states.pop_due() != commands.pop_due(), "both streams dropped the same samples"


@pytest.mark.parametrize(
    ("arguments", "named"),
    [
        (["--link-delay-ticks", "401"], "--link-delay-ticks 401 ticks is not in 0..400"),
        (["--command-delay-ticks", "-1"], "--command-delay-ticks -1 ticks is not in 0..400"),
        (["--link-delay-ticks", "two"], "--link-delay-ticks 'two' is not a whole number"),
        (["--link-impair", "lag=3"], "key 'lag' is not one of delay, jitter, loss"),
        (["--link-impair", "loss=2"], "loss=2 is not in [0, 1)"),
        (["--lockstep", "--link-impair", "delay=5"], "--link-impair works on the wall clock"),
    ],
)
def test_a_bad_delay_or_impairment_exits_2_naming_it(
    arguments: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exited:
        main([*arguments, "--duration", "1"])
    assert exited.value.code == 2, f"{arguments}: exit {exited.value.code}, expected 2"
    error = capsys.readouterr().err
    assert named in error, f"{arguments}: the error does not say {named!r}:\n{error}"
