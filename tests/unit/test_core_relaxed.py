"""Relaxed hover after the total loss of a motor (``core.relaxed``, FTC mode 3 of ``core.ftc``).

The analysis' numbers (the equilibrium with motor 1 dead, the coupling, controllability of the
reduced system, a stable LQR at every point of the schedule), the law alone with the dead
motor known (an oracle, on the plant kernel), and then the whole chain through
``sim.simulate_ftc`` with the estimator's total-loss test choosing the motor: 100 % loss of each
motor at 40 s on the paper's helix, hover and a landing after a loss, no false take-over on
the fault-free helix, and mode 3 flying as ``reallocate`` (bit for bit) on the paper's partial
faults. The fall test is the thrust axis' tilt (``MT_THRUST_UPRIGHT``), not roll and pitch.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from firmware_sim.core import faults, ftc, gains, relaxed, sim
from firmware_sim.core.control import CONTROL_OUTPUT_SIZE
from firmware_sim.core.delay import no_delays
from firmware_sim.core.dynamics import PLANT_OUTPUT_SIZE, PLANT_SCRATCH_SHAPE, plant_tick_one
from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX, REF_STEP, SETPOINT_SIZE
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import (
    S_PITCH,
    S_ROLL,
    S_VY,
    S_X,
    S_Y,
    S_Z,
    STATE_SIZE,
    VehicleState,
)

MODEL = PELICAN.to_vector()
LOOP_HZ = 400.0
SUBSTEPS = 3
FAULT_AT = 40.0
HOVER_POINT = (3.0, 4.0, 5.0)
HOVER_FAULT_AT = 20.0
LAND_AT = 30.0
LARGE_PARTIAL_LOSS = 0.6
"""A speed loss past the hover bound of one rotor (η = 0.16 < 0.165) but not total."""


def thrust_tilt(state: np.ndarray) -> np.ndarray:
    """acos(cos φ cos θ), rad, of states (..., 12)."""
    cosine = np.cos(state[..., S_ROLL]) * np.cos(state[..., S_PITCH])
    return np.arccos(np.clip(cosine, -1.0, 1.0))


def fly(
    kind: int,
    params: np.ndarray,
    start: tuple[float, float, float],
    seconds: float,
    fault_sets: list[list[str]],
    mode: str = "relaxed",
    record_every: int = 40,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """One batch, a row per fault set, cascaded Table 2: final, metrics, records, FTC outputs."""
    batch = len(fault_sets)
    gain_vector = np.tile(gains.preset("table2", "cascaded").to_vector(), (batch, 1))
    fault_vectors = np.array(
        [faults.fault_vector([faults.parse_fault(t) for t in texts]) for texts in fault_sets]
    )
    final, metrics, records, ftc_records = sim.simulate_ftc(
        VehicleState.at_rest(start, batch=batch).vector,
        gain_vector,
        MODEL,
        fault_vectors,
        kind,
        np.tile(params, (batch, 1)),
        LOOP_HZ,
        SUBSTEPS,
        round(seconds * LOOP_HZ),
        10.0,
        record_every,
        no_delays(batch),
        no_delays(batch),
        None,
        np.tile(ftc.ftc_config(mode), (batch, 1)),
    )
    return final, metrics, sim.split_record(records), ftc_records


def test_equilibrium_with_motor_1_dead_is_inside_the_speed_range() -> None:
    speed, spin, gamma = relaxed.equilibrium(MODEL)
    assert speed == pytest.approx(300.68, abs=0.01), f"rotors 2 and 4 at {speed:.2f} rad/s"
    assert PELICAN.motor_speed_min < speed < PELICAN.motor_speed_max
    assert spin == pytest.approx(17.69, abs=0.01), f"spin {spin:.3f} rad/s"
    assert gamma == pytest.approx(601.35, abs=0.01)
    k = relaxed.coupling(MODEL, relaxed.PAIR_ROLL, spin)
    assert k == pytest.approx(5.60, abs=0.01), f"coupling k = {k:.3f} rad/s"
    # The pitch pair is the mirror image: the same |k|, opposite sign.
    assert relaxed.coupling(MODEL, relaxed.PAIR_PITCH, spin) == pytest.approx(-k)


@pytest.mark.parametrize("pair", [relaxed.PAIR_ROLL, relaxed.PAIR_PITCH])
def test_reduced_system_is_controllable_and_the_lqr_stabilises_it(pair: int) -> None:
    weights = relaxed.DEFAULT_WEIGHTS
    for spin in relaxed.spin_grid():
        if abs(relaxed.coupling(MODEL, pair, float(spin))) < relaxed.MIN_COUPLING:
            continue
        a, b, _ = relaxed.reduced_system(MODEL, pair, float(spin))
        reach = np.hstack([np.linalg.matrix_power(a, i) @ b for i in range(7)])
        singular = np.linalg.svd(reach / np.abs(reach).max(axis=0), compute_uv=False)
        assert singular.min() > 1e-9, f"pair {pair} spin {spin}: rank-deficient {singular}"
        q = np.diag([weights[0]] * 2 + [weights[1]] * 2 + [weights[2]] * 2 + [0.0])
        k_gain = relaxed.lqr(a, b, q, np.array([[weights[3]]]))
        worst = np.linalg.eigvals(a - b @ k_gain).real.max()
        assert worst < -0.05, f"pair {pair} spin {spin}: closed-loop eigenvalue {worst:.4f}"


def test_relaxed_config_carries_the_gain_schedule() -> None:
    config = ftc.ftc_config("relaxed")
    carried = config[ftc.FC_RELAXED : ftc.FC_RELAXED + relaxed.RELAXED_GAIN_SIZE]
    np.testing.assert_array_equal(carried, relaxed.relaxed_gains(MODEL))
    assert np.isfinite(carried).all()
    passive = ftc.ftc_config("passive")
    assert not passive[ftc.FC_RELAXED :].any(), "a passive config carries no relaxed gains"
    with pytest.raises(ValueError, match="relaxed persistence"):
        ftc.ftc_config("relaxed", relaxed_persistence_s=-1.0)


def test_relaxed_gains_follow_the_model_they_are_built_for() -> None:
    """A heavier vehicle spins faster (ψ̇ ∝ √(m·g)) and gets its own schedule in its config."""
    heavy = replace(PELICAN, mass=1.3).to_vector()
    _, spin, _ = relaxed.equilibrium(heavy)
    assert spin == pytest.approx(17.69 * math.sqrt(1.3), abs=0.01), f"spin {spin:.3f} rad/s"
    config = ftc.ftc_config("relaxed", model=heavy)
    carried = config[ftc.FC_RELAXED : ftc.FC_RELAXED + relaxed.RELAXED_GAIN_SIZE]
    np.testing.assert_array_equal(carried, relaxed.relaxed_gains(heavy))
    default = ftc.ftc_config("relaxed")[ftc.FC_RELAXED :]
    assert np.abs(carried - default).max() > 1e-3, "the heavier vehicle's gains are its own"


def test_oracle_law_recovers_position_from_an_offset_with_motor_1_dead() -> None:
    """The law alone, told the dead motor, on the plant kernel: from 2.2 m off, moving and
    tilted, with no spin yet, it spins up and holds the point."""
    state = np.zeros(STATE_SIZE)
    state[S_X], state[S_Y], state[S_Z] = 2.0, -1.0, 5.0
    state[S_VY] = 0.5
    state[S_ROLL] = 0.1
    setpoint = np.zeros(SETPOINT_SIZE)
    setpoint[2] = 5.0
    fault_vector = faults.fault_vector([faults.parse_fault("motor1:speed:1.0")])
    law_gains = relaxed.relaxed_gains(MODEL)
    memory = relaxed.new_relaxed_memory()[0]
    control = np.zeros(CONTROL_OUTPUT_SIZE)
    scratch = np.empty(PLANT_SCRATCH_SHAPE)
    plant = np.zeros(PLANT_OUTPUT_SIZE)
    worst_tilt, lowest, late_error = 0.0, math.inf, 0.0
    for tick in range(round(15.0 * LOOP_HZ)):
        relaxed.relaxed_tick_one(state, setpoint, law_gains, MODEL, 1, 1 / LOOP_HZ, memory, control)
        assert control[0] == 0.0 and control[2] == 0.0, "motors 1 and 3 are commanded stopped"
        plant_tick_one(
            state,
            control[0:4].copy(),
            fault_vector,
            MODEL,
            tick * SUBSTEPS,
            1200.0,
            3,
            scratch,
            plant,
        )
        worst_tilt = max(worst_tilt, float(thrust_tilt(state)))
        lowest = min(lowest, state[S_Z])
        if tick >= 10.0 * LOOP_HZ:
            late_error = max(late_error, math.dist(state[0:3], setpoint[0:3]))
    assert worst_tilt < 0.5, f"thrust axis tilt reached {worst_tilt:.3f} rad (limit 0.5)"
    assert lowest > 4.5, f"height fell to {lowest:.3f} m (limit 4.5)"
    assert late_error < 0.1, f"position error {late_error:.3f} m after 10 s (limit 0.1)"
    assert memory[relaxed.RM_SPUN_UP] == 1.0


@pytest.fixture(scope="module")
def helix_flights() -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """The helix with 100 % speed loss of motor 1..4 at 40 s, without a fault, with motor
    1's speed 60 % lost at 40 s, and with both rotors of one arm lost (:data:`ARM_LOSSES`)."""
    sets = [[f"motor{m}:speed:1.0@{FAULT_AT:g}"] for m in range(1, 5)] + [[]]
    sets.append([f"motor1:speed:{LARGE_PARTIAL_LOSS}@{FAULT_AT:g}"])
    sets.extend([list(losses) for losses in ARM_LOSSES])
    _, metrics, records, ftc_records = fly(REF_HELIX, PAPER_HELIX, (20.0, 10.0, 0.0), 100.0, sets)
    return metrics, records, ftc_records


@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_total_loss_on_the_helix_does_not_fall_and_stays_near_the_reference(
    helix_flights: tuple[np.ndarray, dict[str, np.ndarray], np.ndarray], motor: int
) -> None:
    metrics, records, ftc_records = helix_flights
    row = motor - 1
    state = records["state"][row]
    setpoint = records["setpoint"][row]
    time_s = records["time"][row, :, 0]
    after = time_s >= FAULT_AT
    error = np.linalg.norm(state[after, 0:3] - setpoint[after, 0:3], axis=1)
    tilt = thrust_tilt(state[after])
    assert metrics[row, sim.MT_THRUST_UPRIGHT] == 1.0, (
        f"motor {motor}: fell (max thrust tilt {metrics[row, sim.MT_MAX_THRUST_TILT]:.3f} rad)"
    )
    assert tilt.max() < 1.2, f"motor {motor}: thrust axis tilt {tilt.max():.3f} rad (limit 1.2)"
    assert state[after, S_Z].min() > 3.5, f"motor {motor}: height {state[after, S_Z].min():.3f} m"
    assert error.max() < 3.0, f"motor {motor}: {error.max():.3f} m from the reference (limit 3)"
    last = ftc_records[row, -1]
    assert last[ftc.FO_ACTIVE_MODE] == ftc.MODE_RELAXED
    assert last[ftc.FO_MOTOR] == motor, f"isolated motor {last[ftc.FO_MOTOR]}, lost {motor}"
    delay = last[ftc.FO_DETECT_TIME] - FAULT_AT
    assert 0.0 < delay <= 0.02, f"motor {motor}: taken over {delay * 1000:.1f} ms after the loss"
    assert last[ftc.FO_SPEED_LOSS] > 0.98, f"estimated loss {last[ftc.FO_SPEED_LOSS]:.4f}"


def test_a_speed_loss_past_the_hover_bound_is_flown_in_relaxed_hover(
    helix_flights: tuple[np.ndarray, dict[str, np.ndarray], np.ndarray],
) -> None:
    """60 % speed loss: no mix holds yaw in hover (η = 0.16 < m·g/(4·b·Ω_max²) = 0.165);
    the take-over threshold (η 0.19) sends it to relaxed hover, which stops the rotor."""
    metrics, records, ftc_records = helix_flights
    state = records["state"][5]
    setpoint = records["setpoint"][5]
    after = records["time"][5, :, 0] >= FAULT_AT
    error = np.linalg.norm(state[after, 0:3] - setpoint[after, 0:3], axis=1)
    assert metrics[5, sim.MT_THRUST_UPRIGHT] == 1.0
    assert error.max() < 3.0, f"{error.max():.3f} m from the reference (limit 3)"
    last = ftc_records[5, -1]
    assert last[ftc.FO_ACTIVE_MODE] == ftc.MODE_RELAXED and last[ftc.FO_MOTOR] == 1
    assert last[ftc.FO_SPEED_LOSS] == pytest.approx(LARGE_PARTIAL_LOSS, abs=0.01)


ARM_LOSSES = (
    (f"motor1:speed:1.0@{FAULT_AT:g}", f"motor3:speed:1.0@{FAULT_AT:g}"),
    (f"motor4:speed:1.0@{FAULT_AT:g}", f"motor2:speed:1.0@{FAULT_AT + 5.0:g}"),
)
"""Both rotors of one arm lost: at once, and one 5 s after the other (rows 6 and 7)."""


@pytest.mark.parametrize("case", range(len(ARM_LOSSES)))
def test_the_loss_of_both_rotors_of_an_arm_is_flown_on_the_other_arm(
    helix_flights: tuple[np.ndarray, dict[str, np.ndarray], np.ndarray], case: int
) -> None:
    """Relaxed hover stops the lost rotor's opposite anyway, so losing it too changes
    nothing (Mueller and D'Andrea's two opposing propellers): the limits above hold."""
    metrics, records, ftc_records = helix_flights
    row = 6 + case
    state = records["state"][row]
    setpoint = records["setpoint"][row]
    after = records["time"][row, :, 0] >= FAULT_AT
    error = np.linalg.norm(state[after, 0:3] - setpoint[after, 0:3], axis=1)
    assert metrics[row, sim.MT_THRUST_UPRIGHT] == 1.0, (
        f"{ARM_LOSSES[case]}: fell (max thrust tilt {metrics[row, sim.MT_MAX_THRUST_TILT]:.3f})"
    )
    assert state[after, S_Z].min() > -1.0
    assert error.max() < 3.0, f"{ARM_LOSSES[case]}: {error.max():.3f} m from the reference"
    last = ftc_records[row, -1]
    assert last[ftc.FO_ACTIVE_MODE] == ftc.MODE_RELAXED
    first_lost = int(ARM_LOSSES[case][0][5])
    assert last[ftc.FO_MOTOR] in (first_lost, (first_lost + 1) % 4 + 1), last[ftc.FO_MOTOR]


def test_fault_free_helix_in_relaxed_mode_has_no_false_take_over(
    helix_flights: tuple[np.ndarray, dict[str, np.ndarray], np.ndarray],
) -> None:
    metrics, _, ftc_records = helix_flights
    assert not ftc_records[4, :, ftc.FO_DETECTED].any(), "a detection in a fault-free flight"
    assert not (ftc_records[4, :, ftc.FO_ACTIVE_MODE] == ftc.MODE_RELAXED).any()
    assert metrics[4, sim.MT_UPRIGHT] == 1.0


def test_thrust_tilt_metric_is_the_thrust_axis_angle_from_vertical() -> None:
    params = np.array([*HOVER_POINT, 0.0, 0.0, 0.0, math.inf, 0.0])
    sets = [[f"motor1:speed:1.0@{HOVER_FAULT_AT:g}"]]
    _, metrics, records, _ = fly(REF_STEP, params, HOVER_POINT, 25.0, sets, record_every=1)
    state = records["state"][0]
    assert metrics[0, sim.MT_MAX_THRUST_TILT] == pytest.approx(thrust_tilt(state).max(), abs=1e-12)
    roll_pitch = np.maximum(np.abs(state[:, S_ROLL]), np.abs(state[:, S_PITCH])).max()
    assert metrics[0, sim.MT_MAX_TILT] == pytest.approx(roll_pitch, abs=1e-12)
    assert metrics[0, sim.MT_MAX_THRUST_TILT] > 0.1, "the spinning vehicle is tilted"


def test_hover_holds_position_and_lands_where_told_after_a_total_loss() -> None:
    """Hover at (3, 4, 5), motor 1 lost at 20 s; the second vehicle is told at 30 s to go
    to 0.5 m below the ground (a landing: it descends at the height loop's pace, ≤ 1.3 m/s)."""
    hover = [*HOVER_POINT, 0.0, 0.0, 0.0, math.inf, 0.0]
    land = [*HOVER_POINT, 0.0, 0.0, -HOVER_POINT[2] - 0.5, LAND_AT, 0.0]
    sets = [[f"motor1:speed:1.0@{HOVER_FAULT_AT:g}"]]
    runs = [fly(REF_STEP, np.array(p), HOVER_POINT, 45.0, sets) for p in (hover, land)]
    _, hover_metrics, hover_records, _ = runs[0]
    final, _, land_records, _ = runs[1]
    state = hover_records["state"][0]
    time_s = hover_records["time"][0, :, 0]
    after = time_s >= HOVER_FAULT_AT
    error = np.linalg.norm(state[after, 0:3] - np.array(HOVER_POINT), axis=1)
    assert hover_metrics[0, sim.MT_THRUST_UPRIGHT] == 1.0
    assert error.max() < 1.0, f"hover: {error.max():.3f} m from the point (limit 1)"
    land_state = land_records["state"][0]
    land_time = land_records["time"][0, :, 0]
    before = land_time < LAND_AT
    assert land_state[before, S_Z].min() > 4.0, "still hovering before the landing command"
    grounded = np.flatnonzero((land_state[:, S_Z] <= 0.0) & (land_time >= LAND_AT))
    assert grounded.size, f"never touched down (lowest {land_state[:, S_Z].min():.3f} m)"
    touchdown = land_state[grounded[0]]
    miss = math.dist(touchdown[0:2], HOVER_POINT[0:2])
    assert miss < 2.0, f"touched down {miss:.3f} m from the point (limit 2)"
    assert final[0, S_Z] == 0.0, f"did not stay down: z = {final[0, S_Z]:.3f} m at the end"


def test_relaxed_mode_flies_as_reallocate_on_partial_faults() -> None:
    """The paper's faults (54 % and 55 % speed loss) are not total: mode 3 never takes over
    and its flight is bit for bit that of mode 1."""
    sets = [["motor2:speed:0.54@20", "motor1:speed:0.55@40"]]
    runs = [
        fly(REF_HELIX, PAPER_HELIX, (20.0, 10.0, 0.0), 60.0, sets, mode)
        for mode in (
            "reallocate",
            "relaxed",
        )
    ]
    np.testing.assert_array_equal(runs[1][0], runs[0][0])
    np.testing.assert_array_equal(runs[1][1], runs[0][1])
    modes = runs[1][3][0, :, ftc.FO_ACTIVE_MODE]
    assert not (modes == ftc.MODE_RELAXED).any(), "relaxed hover took over on a partial fault"
