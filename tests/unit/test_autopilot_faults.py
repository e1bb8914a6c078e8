"""The fault schedule the FLT_* parameters describe: per-motor start times, and start times
that fall on the same plant sub-step relative to arming whatever the arming tick."""

import numpy as np
import pytest

from firmware_sim.autopilot.faults import FaultTracker, fault_specs
from firmware_sim.core.faults import active_faults_one, fault_vector
from firmware_sim.parameters.definitions import PARAMETERS

SIM_RATE_HZ = 1200
TICK_US = 2500
SUBSTEPS = 3


def defaults() -> dict[str, float | int]:
    return {spec.name: spec.default for spec in PARAMETERS}


def papers_faults() -> dict[str, float | int]:
    """Motor 2 loses 54 % of its speed 20 s after arming, motor 1 55 % at 40 s."""
    values = defaults()
    values.update(FLT_SPD_M2=0.54, FLT_START_M2=20.0, FLT_SPD_M1=0.55, FLT_START_M1=40.0)
    return values


def test_each_motor_keeps_its_own_start_after_arming() -> None:
    specs = fault_specs(papers_faults(), armed_at_us=3_000_000, set_at_us=1_000_000)
    starts = {(spec.motors, spec.kind): (spec.magnitude, spec.start_s) for spec in specs}
    assert starts == {((1,), "speed"): (0.55, 43.0), ((2,), "speed"): (0.54, 23.0)}, starts
    assert fault_specs(papers_faults(), None, 1_000_000) == [], "scheduled before arming"


def test_a_motor_at_minus_two_follows_flt_start_and_minus_one_is_now() -> None:
    values = defaults()
    values.update(FLT_THR_M3=0.2, FLT_START=5.0, FLT_SPD_M4=0.3, FLT_START_M4=-1.0)
    specs = fault_specs(values, armed_at_us=2_000_000, set_at_us=9_000_000)
    starts = {spec.motors: spec.start_s for spec in specs}
    assert starts == {(3,): 7.0, (4,): 9.0}, f"FLT_START 5 s after arming at 2 s, -1 now: {specs}"


@pytest.mark.parametrize("arming_tick", [0, 1, 7, 1234, 9999, 33333, 123457])
def test_a_fault_starts_on_the_same_sub_step_relative_to_arming(arming_tick: int) -> None:
    # Seconds-then-add (armed_at_s + 20) lands a hair on either side of the sub-step boundary
    # for about 5 % of arming ticks, so the fault would start one sub-step late in some runs.
    tracker = FaultTracker()
    armed_at_us = arming_tick * TICK_US
    change = tracker.update(papers_faults(), armed_at_us, armed_at_us)
    assert change is not None
    vector, _ = change
    active = np.zeros(9)
    due = SUBSTEPS * arming_tick + 20 * SIM_RATE_HZ  # motor 2's first faulted sub-step
    active_faults_one(vector, (due - 1) / SIM_RATE_HZ, active)
    assert active[1] == 0.0, f"motor 2 faulted one sub-step early (armed at tick {arming_tick})"
    active_faults_one(vector, due / SIM_RATE_HZ, active)
    assert active[1] == pytest.approx(0.54), f"motor 2 not faulted at 20 s after tick {arming_tick}"


def test_every_arming_tick_of_a_long_ground_wait_gives_the_same_onset() -> None:
    late = []
    for arming_tick in range(0, 48000, 7):  # two minutes of ground time at 400 Hz
        armed_at_us = arming_tick * TICK_US
        (spec,) = fault_specs(
            {**defaults(), "FLT_SPD_M2": 0.54, "FLT_START_M2": 20.0}, armed_at_us, 0
        )
        vector = fault_vector([spec])
        due = SUBSTEPS * arming_tick + 20 * SIM_RATE_HZ
        active = np.zeros(9)
        active_faults_one(vector, due / SIM_RATE_HZ, active)
        early = np.zeros(9)
        active_faults_one(vector, (due - 1) / SIM_RATE_HZ, early)
        if active[1] == 0.0 or early[1] != 0.0:
            late.append(arming_tick)
    assert late == [], f"onset off its sub-step for arming ticks {late[:10]}"
