"""The block layout (``firmware_sim.core.lanes``): its sine, cosine and arctangent against
libm's, and the plant's blocks: a vehicle integrates to the same bits whatever block it shares
and wherever in it, and a block of one lane is the batch's equation
(``dynamics.plant_tick_lanes``); a small batch is split over the threads (``sim.block_width``)
and flies the same bits."""

import numba
import numpy as np
import pytest

from firmware_sim.core import dynamics, faults, gains, guidance, sim
from firmware_sim.core.delay import no_delays
from firmware_sim.core.lanes import LANES, atan, from_lane, sincos, to_lane
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import STATE_SIZE, VehicleState

MODEL = PELICAN.to_vector()


@numba.njit(cache=False)
def sincos_of(angles: np.ndarray, sines: np.ndarray, cosines: np.ndarray) -> None:
    for i in range(angles.shape[0]):
        sines[i], cosines[i] = sincos(angles[i])


def ulps(value: np.ndarray, reference: np.ndarray) -> np.ndarray:
    return np.asarray(np.abs(value - reference) / np.spacing(np.abs(reference)))


def test_sincos_is_within_one_ulp_for_sine_and_two_for_cosine_of_libm() -> None:
    angles = np.random.default_rng(3).uniform(-30.0, 30.0, 400_000)
    special = [0.0, -0.0, np.pi / 4, np.pi / 2, np.pi, -np.pi, 1e-300, 2.0 * np.pi * 1e4]
    angles = np.concatenate([angles, special])
    sines, cosines = np.empty_like(angles), np.empty_like(angles)
    sincos_of(angles, sines, cosines)
    worst_sine = float(ulps(sines, np.sin(angles)).max())
    worst_cosine = float(ulps(cosines, np.cos(angles)).max())
    assert worst_sine <= 1.0, f"sin is {worst_sine} ulp from libm's"
    assert worst_cosine <= 2.0, f"cos is {worst_cosine} ulp from libm's"
    assert sines[len(angles) - len(special)] == 0.0 and cosines[len(angles) - len(special)] == 1.0


@numba.njit(cache=False)
def atan_of(values: np.ndarray, out: np.ndarray) -> None:
    for i in range(values.shape[0]):
        out[i] = atan(values[i])


def test_atan_is_within_one_ulp_of_libm_and_odd() -> None:
    values = np.random.default_rng(5).uniform(-20.0, 20.0, 400_000)
    # Each interval's edges (7/16, 11/16, 19/16, 39/16), tiny and huge values.
    edges = np.array([0.4375, 0.6875, 1.1875, 2.4375])
    special = np.concatenate([edges, np.nextafter(edges, 0.0), [1e-300, 1e300, np.inf, 0.5]])
    values = np.concatenate([values, special, -special])
    out = np.empty_like(values)
    atan_of(values, out)
    worst = float(ulps(out, np.arctan(values)).max())
    assert worst <= 1.0, f"atan is {worst} ulp from libm's"
    half = len(special)
    assert np.array_equal(out[-half:], -out[-2 * half : -half])
    assert out[-half - 2] == np.pi / 2  # atan(+inf)
    zero = np.zeros(2)
    atan_of(np.array([0.0, -0.0]), zero)
    assert zero[0] == 0.0 and np.signbit(zero[1])


def test_a_lane_round_trips_through_its_block() -> None:
    row = np.arange(5.0) + 1.0
    block = np.zeros(8 * LANES)
    to_lane(row, block, 2, 3)
    assert [block[(2 + c) * LANES + 3] for c in range(5)] == list(row)
    assert np.count_nonzero(block) == 5, "only the lane's five components are written"
    back = np.zeros(5)
    from_lane(block, 2, 3, back)
    assert np.array_equal(back, row)


def wild_world(count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """States tumbling (rates up to 300 rad/s, so that some probes leave the series), some on
    the ground, commands and faults of their own, each at its own sub-step count."""
    rng = np.random.default_rng(11)
    states = np.zeros((count, STATE_SIZE))
    states[:, 0:3] = rng.uniform(-5.0, 20.0, (count, 3))
    states[: count // 4, 2] = 0.0  # on the ground
    states[:, 3:6] = rng.uniform(-3.0, 3.0, (count, 3))
    states[:, 6:9] = rng.uniform(-3.0, 3.0, (count, 3))
    states[:, 9:12] = rng.uniform(-300.0, 300.0, (count, 3))
    commands = rng.uniform(0.0, 600.0, (count, 4))
    schedules = [
        faults.fault_vector([faults.parse_fault(f"motor{1 + row % 4}:speed:0.5@0.01")])
        if row % 3
        else faults.no_faults(1)[0]
        for row in range(count)
    ]
    steps = rng.integers(0, 50_000, count).astype(np.int64)
    return states, commands, np.array(schedules), steps


def test_a_vehicle_integrates_to_the_same_bits_in_any_block_and_alone() -> None:
    count = 2 * LANES + 3  # two full blocks and a remainder of three
    states, commands, fault_rows, steps = wild_world(count)
    scratch = np.empty(dynamics.PLANT_SCRATCH_SHAPE)
    batched, batch_steps = states.copy(), steps.copy()
    outputs = np.zeros((count, dynamics.PLANT_OUTPUT_SIZE))
    for _ in range(5):
        dynamics.plant_tick(
            batched, commands, fault_rows, MODEL, batch_steps, 1200.0, 3, outputs, scratch
        )
    assert np.abs(batched - states).max() > 1e-2, "the world moved"
    assert (batch_steps == steps + 15).all()
    # The same vehicles in reverse order: each lands in another block and lane.
    order = np.arange(count)[::-1].copy()
    reversed_states, reversed_steps = states[order].copy(), steps[order].copy()
    reversed_outputs = np.zeros_like(outputs)
    for _ in range(5):
        dynamics.plant_tick(
            reversed_states, commands[order].copy(), fault_rows[order].copy(), MODEL,
            reversed_steps, 1200.0, 3, reversed_outputs, scratch,
        )  # fmt: skip
    assert np.array_equal(reversed_states[order], batched)
    assert np.array_equal(reversed_outputs[order], outputs)
    for row in (0, LANES - 1, LANES, count - 1):
        alone = states[row].copy()
        output = np.zeros(dynamics.PLANT_OUTPUT_SIZE)
        for tick in range(5):
            dynamics.plant_tick_one(
                alone, commands[row], fault_rows[row], MODEL, int(steps[row]) + 3 * tick,
                1200.0, 3, scratch, output,
            )  # fmt: skip
        assert np.array_equal(alone, batched[row]), f"vehicle {row} alone differs"
        assert np.array_equal(output, outputs[row])


def test_a_small_batch_is_split_over_the_threads_and_flies_the_same_bits() -> None:
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread on this machine: no split to compare")
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        assert [sim.block_width(b) for b in (1, 16, 17, 4096)] == [1, LANES, LANES, LANES]
        batch = 16
        flights = [helix_flight(batch)]
        numba.set_num_threads(2)
        assert [sim.block_width(b) for b in (1, 16, 17, 4096)] == [1, 8, 9, LANES]
        flights.append(helix_flight(batch))  # two blocks of 8 instead of one of 16
    finally:
        numba.set_num_threads(threads)
    for one, two in zip(*flights, strict=True):
        assert np.array_equal(one, two)


def helix_flight(batch: int) -> tuple[np.ndarray, ...]:
    """Final states, metrics and records of 2 s of the helix with a motor fault, the gains
    spread so that every vehicle flies its own flight."""
    spread = np.linspace(0.9, 1.1, batch)[:, None]
    schedule = faults.fault_vector([faults.parse_fault("motor2:speed:0.54@1")])
    return sim.simulate(
        np.tile(VehicleState.at_rest((20.0, 10.0, 0.0)).vector, (batch, 1)),
        np.tile(gains.preset("table2", "cascaded").to_vector(), (batch, 1)) * spread,
        MODEL, np.tile(schedule, (batch, 1)), guidance.REF_HELIX,
        np.tile(guidance.PAPER_HELIX, (batch, 1)), 400.0, 3, 800, 0.0, 10,
        no_delays(batch), no_delays(batch),
    )  # fmt: skip
