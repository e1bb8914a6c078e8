"""The fault schedule the FLT_* parameters describe: per-motor start times, and start times
that fall on the same plant sub-step relative to arming whatever the arming tick; and the
failures injected by command (MAV_CMD_INJECT_FAILURE), which are run-time state of the tracker
and the commander: they override a motor's parameters while in force, never touch a parameter
(nor the parameter file), and ``clear_injected_faults`` (a reboot) or FAULT_ENABLE 0 forget
them."""

from pathlib import Path

import numpy as np
import pytest

from firmware_sim.autopilot.commander import Commander
from firmware_sim.autopilot.faults import FaultTracker, fault_specs
from firmware_sim.core.faults import FaultSpec, active_faults_one, fault_vector
from firmware_sim.mavlink import interface as mavlink
from firmware_sim.mavlink.frames import Home
from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.store import ParameterStore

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
    vector = change.vector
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


# --- failures injected by command -----------------------------------------------------------

OFF, OK, MOTOR = mavlink.FAILURE_OFF, mavlink.FAILURE_OK, mavlink.FAILURE_UNIT_MOTOR


def test_a_motor_off_by_command_loses_all_speed_over_its_parameters() -> None:
    tracker = FaultTracker()
    values = {**defaults(), "FLT_SPD_M2": 0.3, "FLT_START_M2": -1.0, "FLT_THR_M2": 0.5}
    first = tracker.update(values, None, 1_000_000)
    assert first is not None and first.injected == ()
    assert {(s.kind, s.magnitude) for s in first.specs} == {("speed", 0.3), ("thrust", 0.5)}
    tracker.switch_off([2, 3])
    assert tracker.update(values, None, 1_000_000) is not None, "a command is a change"
    tracker.switch_off([2])  # again: it keeps its time
    later = tracker.update(values, armed_at_us=None, now_us=1_500_000)
    assert later is None, "switching an off motor off again changes nothing"
    schedule = tracker.update(values, armed_at_us=2_000_000, now_us=2_000_000)
    assert schedule is not None and schedule.injected == (2, 3)
    assert set(schedule.specs) == {
        FaultSpec((2,), "thrust", 0.5, 2.0),  # the parameters' thrust loss stays (-1: from arming)
        FaultSpec((2,), "speed", 1.0, 2.0),  # off from arming: the speed loss gives way
        FaultSpec((3,), "speed", 1.0, 2.0),
    }, schedule.specs
    assert "m2 speed 1@2.0s (command)" in schedule.describe(), schedule.describe()
    assert "m2 thrust 0.5@2.0s," in schedule.describe(), "a parameter fault is not a command's"


def test_ok_and_clear_injected_faults_give_the_parameters_back() -> None:
    tracker = FaultTracker()
    values = {**defaults(), "FLT_SPD_M2": 0.3, "FLT_START_M2": -1.0}
    tracker.update(values, None, 0)
    tracker.switch_off([1, 2, 4])
    tracker.update(values, None, 10_000)
    tracker.restore([2])
    healed = tracker.update(values, None, 20_000)
    assert healed is not None and healed.injected == (1, 4)
    assert FaultSpec((2,), "speed", 0.3, 0.0) in healed.specs, healed.specs
    assert tracker.clear_injected_faults() == (1, 4)
    assert tracker.clear_injected_faults() == (), "nothing left to clear"
    cleared = tracker.update(values, None, 30_000)
    assert cleared is not None and cleared.injected == ()
    assert cleared.specs == [FaultSpec((2,), "speed", 0.3, 0.0)], cleared.specs
    assert np.array_equal(cleared.vector, fault_vector(fault_specs(values, None, 0)))


def test_fault_enable_0_heals_every_motor_and_forgets_the_commands() -> None:
    tracker = FaultTracker()
    tracker.switch_off([3])
    assert tracker.update(defaults(), None, 0) is not None
    disabled = tracker.update({**defaults(), "FAULT_ENABLE": 0}, None, 10_000)
    assert disabled is not None and disabled.specs == [] and disabled.injected == ()
    enabled_again = tracker.update(defaults(), None, 20_000)
    assert enabled_again is None, "re-enabling does not switch motor 3 off again"
    assert tracker.injected == ()


def test_the_commander_injects_run_time_state_and_writes_no_parameter(tmp_path: Path) -> None:
    path = tmp_path / "vehicle.parm"
    store = ParameterStore(PARAMETERS, path)
    commander = Commander(store, np.zeros(3), Home(47.0, 8.0, 400.0))
    before = dict(store.snapshot())
    off = commander.inject_failure(MOTOR, OFF, 3)
    assert off.result == mavlink.RESULT_ACCEPTED, off
    assert commander.faults.injected == (3,)
    assert dict(store.snapshot()) == before, "MAV_CMD_INJECT_FAILURE changed a parameter"
    assert not path.exists(), "MAV_CMD_INJECT_FAILURE wrote the parameter file"
    every = commander.inject_failure(MOTOR, OFF, 0)
    assert every.result == mavlink.RESULT_ACCEPTED and commander.faults.injected == (1, 2, 3, 4)
    healed = commander.inject_failure(MOTOR, OK, 2)
    assert healed.result == mavlink.RESULT_ACCEPTED and commander.faults.injected == (1, 3, 4)
    bad_motor = commander.inject_failure(MOTOR, OFF, 5)
    assert bad_motor.result == mavlink.RESULT_DENIED and "motor 5" in bad_motor.reason
    assert commander.inject_failure(MOTOR + 1, OFF, 1).result == mavlink.RESULT_UNSUPPORTED
    assert commander.faults.clear_injected_faults() == (1, 3, 4)

    store.set("FAULT_ENABLE", 0)
    refused = commander.inject_failure(MOTOR, OFF, 1)
    assert refused.result == mavlink.RESULT_DENIED and "FAULT_ENABLE" in refused.reason
    assert commander.inject_failure(MOTOR, OK, 0).result == mavlink.RESULT_ACCEPTED, (
        "healing is allowed whatever FAULT_ENABLE says"
    )
    assert commander.faults.injected == ()


def test_resend_hands_the_same_schedule_again_with_its_start_times() -> None:
    tracker = FaultTracker()
    values = {**defaults(), "FLT_SPD_M2": 0.3, "FLT_START_M2": -1.0}
    first = tracker.update(values, None, 1_000_000)  # -1: from this update, 1 s
    assert first is not None
    assert tracker.update(values, None, 3_000_000) is None, "nothing changed"
    tracker.resend()  # a plant that came back may be a new one, without a schedule
    again = tracker.update(values, None, 3_000_000)
    assert again is not None and np.array_equal(again.vector, first.vector), "same start time"
    assert tracker.update(values, None, 4_000_000) is None, "sent once"
