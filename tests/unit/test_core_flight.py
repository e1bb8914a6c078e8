"""Closed-loop flight as direct calls: batch equals single, determinism, and the paper's flights.

Covers ``firmware_sim.core.sim.simulate`` (with ``control.controller_tick`` and
``dynamics.plant_tick`` batch forms): B = 8 mixed runs equal 8 runs at B = 1, the batch ticks
equal row-by-row ticks, two identical runs are bit-identical, the metrics agree with the
records, and flights at 400 Hz with 3 plant sub-steps and Table 2 gains: hover, a 1 m step,
the helix of eqs (31)-(33) with and without the paper's motor faults, and the visible response
of the faulty motor's command to a fault at t = 20 s.

The paper's controllers have no anti-windup: run free (``anti_windup=False``), the cascaded
SMC's integrators (∫e and ∫e_v) grow while the mixer clamps the rotor speeds, so any height
error large enough to saturate the motors (about 3 cm and up) becomes a sustained ±1 m limit
cycle. Two tests pin that, and that the core's conditional integration (the default) removes it.
"""

from dataclasses import replace

import numpy as np
import pytest

from firmware_sim.core import control, dynamics, faults, gains, guidance, sim
from firmware_sim.core.control import O_MOTOR
from firmware_sim.core.delay import no_delays
from firmware_sim.core.model import PELICAN
from firmware_sim.core.sim import (
    MT_MAX_POSITION_ERROR,
    MT_MAX_TILT,
    MT_SETTLED_TICKS,
    MT_SQUARED_POSITION_ERROR,
    MT_UPRIGHT,
    split_record,
)
from firmware_sim.core.state import STATE_SIZE, VehicleState

MODEL = PELICAN.to_vector()
LOOP_HZ = 400.0
SUBSTEPS = 3
HELIX_START = (20.0, 10.0, 0.0)
PAPER_FAULTS = ("motor2:speed:0.54@20", "motor1:speed:0.55@40")
KINDS = ("regular", "cascaded")
HOVER = PELICAN.hover_motor_speed()


def fly(
    kind: str,
    reference_kind: int,
    params: np.ndarray | list[float],
    start: tuple[float, float, float],
    seconds: float,
    fault_texts: tuple[str, ...] = (),
    settle_s: float = 10.0,
    record_every: int = 0,
    anti_windup: bool = True,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """One vehicle, Table 2 gains: final state (12,), metrics (10,), named record fields."""
    chosen = gains.preset("table2", kind)
    gain_vector = replace(chosen, anti_windup=anti_windup).to_vector()[None]
    fault_vector = faults.fault_vector([faults.parse_fault(t) for t in fault_texts])[None]
    final, metrics, records = sim.simulate(
        VehicleState.at_rest(start).vector,
        gain_vector,
        MODEL,
        fault_vector,
        reference_kind,
        np.asarray(params, dtype=np.float64)[None],
        LOOP_HZ,
        SUBSTEPS,
        round(seconds * LOOP_HZ),
        settle_s,
        record_every,
        no_delays(1),
        no_delays(1),
    )
    return final[0], metrics[0], split_record(records[0])


def hover_params(x: float, y: float, z: float) -> list[float]:
    return [x, y, z, 0.0, 0.0, 0.0, 0.0, 0.0]


# --- batch equals single ------------------------------------------------------------------


def perturbed_gains(rng: np.random.Generator, batch: int) -> np.ndarray:
    """Table 2 gain vectors, alternately regular and cascaded, every value but the kind ±20 %."""
    rows = []
    for row in range(batch):
        vector = gains.preset("table2", KINDS[row % 2]).to_vector()
        vector[control.CG_KIND + 1 :] *= rng.uniform(0.8, 1.2, vector.size - 1)
        rows.append(vector)
    return np.array(rows)


BATCH_FAULTS = [
    (),
    ("motor2:speed:0.3@5",),
    ("motor1:thrust:0.4@2.5",),
    ("supply:0.3@7",),
    ("motor3:speed:0.2@1", "motor4:thrust:0.2@3"),
    (),
    ("all:thrust:0.1@4",),
    ("motor1:speed:0.25@6",),
]


def test_simulate_batch_of_8_equals_8_single_runs() -> None:
    rng = np.random.default_rng(2024)
    batch = len(BATCH_FAULTS)
    gain_rows = perturbed_gains(rng, batch)
    fault_rows = np.array(
        [faults.fault_vector([faults.parse_fault(t) for t in f]) for f in BATCH_FAULTS]
    )
    params = np.tile(guidance.PAPER_HELIX, (batch, 1))
    params[:, 0:2] += rng.uniform(-1.0, 1.0, (batch, 2))  # different helix centres
    starts = np.zeros((batch, STATE_SIZE))
    starts[:, 0] = params[:, 0] + params[:, 2] + rng.uniform(-0.5, 0.5, batch)
    starts[:, 1] = params[:, 1] + rng.uniform(-0.5, 0.5, batch)
    starts[:, 2] = rng.uniform(0.0, 1.0, batch)

    def run(rows: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return sim.simulate(
            starts[rows], gain_rows[rows], MODEL, fault_rows[rows], guidance.REF_HELIX,
            params[rows], LOOP_HZ, SUBSTEPS, 6000, 5.0, 50,
            no_delays(rows.stop - rows.start), no_delays(rows.stop - rows.start),
        )  # fmt: skip

    finals, metrics, records = run(slice(0, batch))
    bad = int((~np.isfinite(finals)).sum() + (~np.isfinite(records)).sum())
    assert bad == 0, f"batch run produced {bad} non-finite values in states and records, limit 0"
    spread = np.ptp(finals[:, :3], axis=0).max()
    assert spread > 0.1, f"rows ended within {spread:.3e} m of each other: not independent cases"
    for row in range(batch):
        f1, m1, r1 = run(slice(row, row + 1))
        for name, batched, single in (
            ("final state", finals[row], f1[0]),
            ("metrics", metrics[row], m1[0]),
            ("records", records[row], r1[0]),
        ):
            diff = float(np.max(np.abs(batched - single) / (1.0 + np.abs(single))))
            assert diff <= 1e-12, (
                f"row {row} ({KINDS[row % 2]}, faults {BATCH_FAULTS[row]}): {name} differ by "
                f"{diff:.3e} relative between B = {batch} and B = 1, limit 1e-12"
            )


def test_controller_tick_batch_equals_one_row_at_a_time() -> None:
    rng = np.random.default_rng(7)
    batch = 8
    states = np.zeros((batch, STATE_SIZE))
    states[:, 0:3] = rng.uniform(0.0, 20.0, (batch, 3))
    states[:, 3:6] = rng.uniform(-1.0, 1.0, (batch, 3))
    states[:, 6:9] = rng.uniform(-0.3, 0.3, (batch, 3))
    states[:, 9:12] = rng.uniform(-1.0, 1.0, (batch, 3))
    times = rng.uniform(0.0, 60.0, batch)
    setpoints = np.array(
        [guidance.reference(guidance.REF_HELIX, guidance.PAPER_HELIX[None], t)[0] for t in times]
    )
    gain_rows = perturbed_gains(rng, batch)
    memory = rng.uniform(-0.5, 0.5, (batch, 8))
    memory_before = memory.copy()
    outputs, memory_after = control.controller_tick(
        states, setpoints, gain_rows, MODEL, 0.0025, memory
    )
    touched = float(np.abs(memory - memory_before).max())
    assert touched == 0.0, f"controller_tick changed the memory passed in by up to {touched:.3e}"
    advanced = float(np.abs(memory_after - memory).max())
    assert advanced > 0.0, f"controller_tick advanced the memory by {advanced}, expected > 0"
    for row in range(batch):
        one = slice(row, row + 1)
        out1, mem1 = control.controller_tick(
            states[one], setpoints[one], gain_rows[one], MODEL, 0.0025, memory[one]
        )
        diff = max(np.abs(out1[0] - outputs[row]).max(), np.abs(mem1[0] - memory_after[row]).max())
        assert diff <= 1e-12, f"row {row}: batch vs single controller tick differ by {diff:.3e}"


def test_plant_tick_batch_equals_one_row_at_a_time() -> None:
    rng = np.random.default_rng(8)
    batch = 8
    states = np.zeros((batch, STATE_SIZE))
    states[:, 0:3] = rng.uniform(1.0, 20.0, (batch, 3))
    states[:, 3:6] = rng.uniform(-1.0, 1.0, (batch, 3))
    states[:, 6:9] = rng.uniform(-0.3, 0.3, (batch, 3))
    states[:, 9:12] = rng.uniform(-1.0, 1.0, (batch, 3))
    commands = rng.uniform(125.0, 523.0, (batch, 4))
    fault_rows = np.array(
        [faults.fault_vector([faults.parse_fault(t) for t in f]) for f in BATCH_FAULTS]
    )
    # From 10.29 s at 1200 Hz, after every fault in BATCH_FAULTS has begun; each row at its
    # own sub-step count, as vehicles of one world that started at different times.
    start_steps = 12345 + 7 * np.arange(batch, dtype=np.int64)
    batched = states.copy()
    outputs = np.zeros((batch, dynamics.PLANT_OUTPUT_SIZE))
    batch_steps = start_steps.copy()
    scratch = np.empty(dynamics.PLANT_SCRATCH_SHAPE)
    dynamics.plant_tick(
        batched, commands, fault_rows, MODEL, batch_steps, 1200.0, 3, outputs, scratch
    )
    assert (batch_steps == start_steps + 3).all(), "each row's sub-step count advances by 3"
    moved = np.abs(batched - states).max()
    assert moved > 1e-3, f"plant tick moved the states by only {moved:.3e}"
    for row in range(batch):
        single = states[row : row + 1].copy()
        out1 = np.zeros((1, dynamics.PLANT_OUTPUT_SIZE))
        dynamics.plant_tick(
            single,
            commands[row : row + 1],
            fault_rows[row : row + 1],
            MODEL,
            start_steps[row : row + 1].copy(),
            1200.0,
            3,
            out1,
            scratch,
        )
        diff = max(np.abs(single[0] - batched[row]).max(), np.abs(out1[0] - outputs[row]).max())
        assert diff <= 1e-12, f"row {row}: batch vs single plant tick differ by {diff:.3e}"


def test_identical_simulations_are_bit_identical() -> None:
    runs = [
        fly(
            "cascaded",
            guidance.REF_HELIX,
            guidance.PAPER_HELIX,
            HELIX_START,
            45.0,
            PAPER_FAULTS,
            10.0,
            7,
        )
        for _ in range(2)
    ]
    (f1, m1, r1), (f2, m2, r2) = runs
    assert np.array_equal(f1, f2), f"final states differ: {f1 - f2}"
    assert np.array_equal(m1, m2), f"metrics differ: {m1 - m2}"
    for name in r1:
        assert np.array_equal(r1[name], r2[name]), f"record field {name!r} differs between runs"


def test_metrics_agree_with_the_per_tick_record() -> None:
    _, metrics, rec = fly(
        "cascaded", guidance.REF_HELIX, guidance.PAPER_HELIX, HELIX_START, 30.0, record_every=1
    )
    settled = rec["time"][:, 0] >= 10.0
    error = np.linalg.norm(rec["setpoint"][:, 0:3] - rec["state"][:, 0:3], axis=1)[settled]
    assert metrics[MT_SETTLED_TICKS] == settled.sum() == 8000, (
        f"settled ticks {metrics[MT_SETTLED_TICKS]} vs {settled.sum()} in the record, expected 8000"
    )
    assert abs(metrics[MT_MAX_POSITION_ERROR] - error.max()) < 1e-12, (
        f"MT_MAX_POSITION_ERROR {metrics[MT_MAX_POSITION_ERROR]} vs record max {error.max()}"
    )
    sq = float((error**2).sum())
    assert abs(metrics[MT_SQUARED_POSITION_ERROR] - sq) < 1e-9 * sq, (
        f"MT_SQUARED_POSITION_ERROR {metrics[MT_SQUARED_POSITION_ERROR]} vs record sum {sq}"
    )


# --- flights --------------------------------------------------------------------------------


def test_regular_hover_recovers_half_a_metre() -> None:
    final, _, _ = fly("regular", guidance.REF_HOVER, hover_params(0, 0, 5), (0.0, 0.0, 4.5), 20.0)
    error = float(np.linalg.norm(final[:3] - [0.0, 0.0, 5.0]))
    assert error < 0.01, f"regular: position error {error:.4f} m after 20 s of hover, limit 0.01 m"


def test_cascaded_hover_recovers_half_a_metre() -> None:
    final, _, _ = fly("cascaded", guidance.REF_HOVER, hover_params(0, 0, 5), (0.0, 0.0, 4.5), 20.0)
    error = float(np.linalg.norm(final[:3] - [0.0, 0.0, 5.0]))
    assert error < 0.01, f"cascaded: position error {error:.4f} m after 20 s of hover, limit 0.01 m"


def test_cascaded_without_anti_windup_limit_cycles_as_printed() -> None:
    # Measured with the paper's free-running integrators: final z 5.856 m, z swinging between
    # 3.77 and 6.22 m with the motors at 125 or 523 rad/s most of the time.
    _, _, rec = fly(
        "cascaded", guidance.REF_HOVER, hover_params(0, 0, 5), (0.0, 0.0, 4.5), 20.0,
        record_every=4, anti_windup=False,
    )  # fmt: skip
    late = rec["state"][rec["time"][:, 0] > 10.0, 2]
    swing = float(late.max() - late.min())
    assert swing > 1.0, f"cascaded without anti-windup: z swings {swing:.2f} m after 10 s, >1 m"


def test_cascaded_hover_recovers_a_centimetre() -> None:
    # Inside the unsaturated region (1 cm) the cascade settles; from 3 cm up it winds up (above).
    final, _, rec = fly(
        "cascaded",
        guidance.REF_HOVER,
        hover_params(0, 0, 5),
        (0.0, 0.0, 4.99),
        20.0,
        record_every=4,
    )
    error = float(np.linalg.norm(final[:3] - [0.0, 0.0, 5.0]))
    assert error < 1e-3, f"cascaded: position error {error:.2e} m after 20 s from 1 cm, limit 1 mm"
    peak = float(rec["control"][:, O_MOTOR : O_MOTOR + 4].max())
    assert peak < 523.0, f"cascaded: motors reached {peak:.1f} rad/s on a 1 cm step (saturated)"


@pytest.mark.parametrize("kind", KINDS)
def test_one_metre_step_in_x_settles_within_5_cm_by_10_s(kind: str) -> None:
    params = [0.0, 0.0, 5.0, 1.0, 0.0, 0.0, 0.0, 0.0]  # from (0, 0, 5) to (1, 0, 5) at t = 0
    _, _, rec = fly(kind, guidance.REF_STEP, params, (0.0, 0.0, 5.0), 12.0, record_every=4)
    t = rec["time"][:, 0]
    error = np.linalg.norm(rec["state"][:, 0:3] - [1.0, 0.0, 5.0], axis=1)
    late = float(error[t >= 10.0].max())
    assert late < 0.05, f"{kind}: max position error {late:.4f} m over 10-12 s, limit 0.05 m"
    early = float(error[(t >= 0.5) & (t < 1.0)].min())
    assert early > 0.5, f"{kind}: already within {early:.3f} m at 0.5-1 s: step not applied?"


def helix_lag() -> float:
    """Steady-state horizontal lag of the PD loop ẍ = k_p(x_d − x) − k_d ẋ on a circle of radius
    R at rate ω: R·|(−ω² + j k_d ω) / (−ω² + j k_d ω + k_p)|, 1.4916 m for the paper's helix."""
    w, kp, kd, radius = 0.1, 2.0, 3.0, 10.0
    s = 1j * w
    return float(radius * abs((s * s + kd * s) / (s * s + kd * s + kp)))


@pytest.mark.parametrize("kind", KINDS)
def test_fault_free_helix_tracks_with_the_pd_lag(kind: str) -> None:
    _, metrics, _ = fly(kind, guidance.REF_HELIX, guidance.PAPER_HELIX, HELIX_START, 60.0)
    error = metrics[MT_MAX_POSITION_ERROR]
    # Measured 1.4917 m (regular) and 1.4915 m (cascaded).
    assert error < 2.0, f"{kind}: max position error {error:.3f} m after 10 s, limit 2.0 m"
    assert error > 1.3, f"{kind}: max position error {error:.3f} m, expected the PD lag > 1.3 m"
    lag = helix_lag()
    assert abs(error - lag) < 0.02, (
        f"{kind}: max position error {error:.4f} m vs analytic PD lag {lag:.4f} m, limit 0.02 m"
    )
    assert metrics[MT_UPRIGHT] == 1.0, (
        f"{kind}: MT_UPRIGHT {metrics[MT_UPRIGHT]} on the fault-free helix "
        f"(max tilt {metrics[MT_MAX_TILT]:.3f} rad, limit {sim.UPRIGHT_TILT})"
    )


def test_cascaded_tolerates_the_papers_two_motor_faults() -> None:
    _, metrics, _ = fly(
        "cascaded", guidance.REF_HELIX, guidance.PAPER_HELIX, HELIX_START, 60.0, PAPER_FAULTS
    )
    error = metrics[MT_MAX_POSITION_ERROR]
    # Measured 1.497 m, max tilt 0.058 rad. The cascade holds up to 56 % on motor 2 with 55 % on
    # motor 1 (1.502 m) and falls at 60 %.
    assert metrics[MT_UPRIGHT] == 1.0, (
        f"cascaded: MT_UPRIGHT {metrics[MT_UPRIGHT]} (max tilt {metrics[MT_MAX_TILT]:.3f} rad, "
        f"limit {sim.UPRIGHT_TILT}) with 54 % on motor 2 and 55 % on motor 1"
    )
    assert error < 3.0, f"cascaded: max position error {error:.3f} m after 10 s, limit 3.0 m"


def test_regular_does_not_tolerate_the_papers_two_motor_faults() -> None:
    _, metrics, _ = fly(
        "regular", guidance.REF_HELIX, guidance.PAPER_HELIX, HELIX_START, 60.0, PAPER_FAULTS
    )
    error = metrics[MT_MAX_POSITION_ERROR]
    # Measured: 15.06 m, not upright. With Table 2 gains the regular SMC here tolerates a speed
    # loss of 10 % on motor 2 (1.492 m) but not 20 % (24.1 m, falls): the paper reports 40 %.
    # Motor 2 acts on roll, whose switching gain k_φ = 0.916 N barely exceeds the roll-force
    # deficit of a 20 % speed loss at hover, b·Ω²·(1 − 0.8²) = 0.88 N. On motor 1 (pitch,
    # k_θ = 7.86 N) it tolerates 50 % alone (1.492 m) but not 55 % (10.2 m, falls).
    assert error > 3.0, f"regular: max position error {error:.3f} m, expected above 3.0 m"


def test_regular_tolerates_a_55_percent_supply_drop() -> None:
    _, metrics, _ = fly(
        "regular", guidance.REF_HELIX, guidance.PAPER_HELIX, HELIX_START, 60.0, ("supply:0.55@40",)
    )
    error = metrics[MT_MAX_POSITION_ERROR]
    assert metrics[MT_UPRIGHT] == 1.0, (
        f"regular: MT_UPRIGHT {metrics[MT_UPRIGHT]} (max tilt {metrics[MT_MAX_TILT]:.3f} rad, "
        f"limit {sim.UPRIGHT_TILT}) after a 55 % supply drop at 40 s"
    )
    assert error < 2.0, f"regular: max position error {error:.3f} m after a 55 % supply drop"


def test_cascaded_tolerates_a_55_percent_supply_drop() -> None:
    # Paper section 5.3: both controllers handle a 55 % supply drop at 40 s. Without the
    # core's anti-windup the cascaded one falls here (max error 5.97 m, tilt 7.1 rad).
    _, metrics, _ = fly(
        "cascaded", guidance.REF_HELIX, guidance.PAPER_HELIX, HELIX_START, 60.0, ("supply:0.55@40",)
    )
    error = metrics[MT_MAX_POSITION_ERROR]
    assert metrics[MT_UPRIGHT] == 1.0, (
        f"cascaded: fell over after a 55 % supply drop ({error:.2f} m)"
    )
    assert error < 2.0, f"cascaded: max position error {error:.3f} m after a 55 % supply drop"


def test_fault_at_20_s_raises_the_faulty_motors_command() -> None:
    _, _, rec = fly(
        "cascaded", guidance.REF_HELIX, guidance.PAPER_HELIX, HELIX_START, 25.0,
        ("motor2:speed:0.54@20",), record_every=1,
    )  # fmt: skip
    t = rec["time"][:, 0]
    command2 = rec["control"][:, O_MOTOR + 1]
    before = float(command2[(t >= 18.0) & (t < 20.0)].mean())
    after = float(command2[(t >= 21.0) & (t < 25.0)].mean())
    assert abs(before - HOVER) < 1.0, (
        f"motor 2 command {before:.2f} rad/s before 20 s, expected hover {HOVER:.2f} ± 1.0"
    )
    assert after > 1.5 * before, (
        f"motor 2 command {after:.1f} rad/s after the fault vs {before:.1f} before, "
        "expected a rise above 1.5×"
    )
    # The cascade restores motor 2's thrust: command ≈ hover / (1 − 0.54) = 462.2 rad/s.
    assert abs(after - HOVER / 0.46) < 5.0, (
        f"motor 2 command {after:.1f} rad/s, expected ≈ {HOVER / 0.46:.1f} (full compensation)"
    )
    # The record's fault slot turns on at the tick of 20 s, and the plant slot, which holds
    # what the rotors delivered during the previous tick, shows Ω2 = 0.46 × command from then.
    index = int(np.searchsorted(t, 20.0))
    assert t[index] == 20.0, f"no record at 20 s (nearest {t[index]})"
    active = rec["faults"][:, 1]
    assert np.all(active[:index] == 0.0) and np.all(active[index:] == 0.54), (
        f"active speed loss of motor 2 around 20 s: {active[index - 2 : index + 2]}"
    )
    delivered = rec["plant"][index + 1 :, 1]
    expected = 0.46 * command2[index:-1]
    ratio_error = float(np.max(np.abs(delivered - expected) / expected))
    assert ratio_error < 1e-12, f"delivered Ω2 vs 0.46 × command: max relative error {ratio_error}"
    healthy = float(np.max(np.abs(rec["plant"][1:index, 1] - command2[: index - 1])))
    assert healthy < 1e-12, f"delivered Ω2 differs from command before 20 s by {healthy:.2e}"


def test_fault_free_run_keeps_the_motor_command_steady_through_20_s() -> None:
    # Control for the test above: without a fault nothing happens to motor 2 at 20 s.
    _, _, rec = fly(
        "cascaded", guidance.REF_HELIX, guidance.PAPER_HELIX, HELIX_START, 25.0, record_every=1
    )
    t = rec["time"][:, 0]
    command2 = rec["control"][:, O_MOTOR + 1]
    jump = float(np.ptp(command2[(t >= 18.0) & (t < 25.0)]))
    assert jump < 1.0, (
        f"fault-free motor 2 command varies by {jump:.3f} rad/s over 18-25 s, limit 1"
    )
