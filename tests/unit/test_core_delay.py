"""The delay line of ``core.delay`` and the delays ``core.sim.simulate`` flies with it."""

import numpy as np
import pytest

from firmware_sim.core import delay, faults, gains, guidance, sim
from firmware_sim.core.control import O_MOTOR
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import VehicleState

LOOP_HZ = 400.0
SUBSTEPS = 3


def test_a_line_of_k_ticks_gives_the_sample_of_k_ticks_ago_and_its_fill_before() -> None:
    initial = np.array([[-1.0, -2.0]])
    for k in (0, 1, 3, 7):
        line = delay.new_delay_line(initial, k)[0]
        out = np.empty(2)
        seen = []
        for tick in range(20):
            delay.delay_one(line, k, tick, np.array([tick, 10.0 * tick]), out)
            seen.append(out.copy())
        expected = [
            initial[0] if tick < k else np.array([tick - k, 10.0 * (tick - k)])
            for tick in range(20)
        ]
        np.testing.assert_array_equal(np.array(seen), np.array(expected), err_msg=f"K = {k}")


def test_the_batch_line_equals_single_lines_and_leaves_its_input_alone() -> None:
    rng = np.random.default_rng(5)
    delays = np.array([0, 1, 2, 5], dtype=np.int64)
    buffers = rng.normal(size=(4, 5, 3))
    before = buffers.copy()
    singles = buffers.copy()
    for tick in range(12):
        samples = rng.normal(size=(4, 3))
        delayed, after = delay.delay(buffers, delays, tick, samples)
        np.testing.assert_array_equal(buffers, before, err_msg="the buffers passed in changed")
        for row in range(4):
            out = np.empty(3)
            delay.delay_one(singles[row], int(delays[row]), tick, samples[row], out)
            np.testing.assert_array_equal(delayed[row], out, err_msg=f"row {row} tick {tick}")
        buffers, before = after, after.copy()


@pytest.mark.parametrize("bad", [-1, 401, 1000])
def test_a_delay_outside_0_to_400_ticks_is_refused_with_its_value(bad: int) -> None:
    with pytest.raises(ConfigError, match=rf"--link-delay-ticks {bad} ticks is not in 0\.\.400"):
        delay.check_delay_ticks(bad, "--link-delay-ticks")


def test_a_delay_that_is_not_a_whole_number_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"2\.5 is not a whole number"):
        delay.check_delay_ticks(2.5)  # type: ignore[arg-type]


def fly(state_delays: list[int], command_delays: list[int], seconds: float = 3.0) -> tuple:
    count = len(state_delays)
    params = np.tile(guidance.PAPER_HELIX, (count, 1))
    start = np.tile(VehicleState.at_rest((20.0, 10.0, 0.0)).vector, (count, 1))
    return sim.simulate(
        start,
        np.tile(gains.preset("table2", "cascaded").to_vector(), (count, 1)),
        PELICAN.to_vector(),
        faults.no_faults(count),
        guidance.REF_HELIX,
        params,
        LOOP_HZ,
        SUBSTEPS,
        round(seconds * LOOP_HZ),
        0.0,
        1,
        np.asarray(state_delays, dtype=np.int64),
        np.asarray(command_delays, dtype=np.int64),
    )


def test_the_plant_gets_each_command_k_ticks_late_and_stopped_motors_before() -> None:
    for k in (0, 1, 4, 10):
        _, _, records = fly([0], [k])
        fields = sim.split_record(records[0])
        commanded = fields["control"][:, O_MOTOR : O_MOTOR + 4]
        delivered = fields["plant"][:, 0:4]  # row n: the speeds the plant ran in tick n − 1
        lag = k + 1
        np.testing.assert_array_equal(delivered[lag:], commanded[:-lag], err_msg=f"K = {k}")
        assert np.all(delivered[1:lag] == 0.0), f"K = {k}: motors ran before the first command"


def test_a_batch_of_mixed_delays_equals_one_flight_per_delay() -> None:
    state_delays = [0, 2, 0, 3, 1]
    command_delays = [0, 0, 2, 1, 3]
    finals, metrics, records = fly(state_delays, command_delays)
    for row, (ks, kc) in enumerate(zip(state_delays, command_delays, strict=True)):
        final, metric, record = fly([ks], [kc])
        for name, batched, single in (
            ("final state", finals[row], final[0]),
            ("metrics", metrics[row], metric[0]),
            ("records", records[row], record[0]),
        ):
            difference = float(np.max(np.abs(batched - single) / (1.0 + np.abs(single))))
            assert difference < 1e-9, f"{name} of row {row} differ by {difference:.2e}, limit 1e-9"


def test_a_state_delay_changes_the_flight() -> None:
    _, undelayed, _ = fly([0], [0])
    _, delayed, _ = fly([2], [0])
    difference = float(np.abs(delayed - undelayed).max())
    assert difference > 1e-6, f"a 2-tick state delay changed the metrics by only {difference}"
