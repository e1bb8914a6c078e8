"""The fault-tolerance kernel ``core.ftc``: passive identity, configuration errors.

Mode ``passive`` must command exactly what ``control.controller_tick_one`` commands: a flight
of the paper's helix with its two motor faults, stepped in Python tick by tick through both
kernels on the same states, must agree bit for bit in every control output and memory, for
both controllers; and ``core.sim.simulate`` (which now flies ``ftc_tick_one``) must equal a
Python loop of ``controller_tick_one`` and ``plant_tick_one``.
"""

import numpy as np
import pytest

from firmware_sim.core import control, dynamics, faults, ftc, gains, guidance, sim
from firmware_sim.core.delay import no_delays
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.model import PELICAN
from firmware_sim.core.state import VehicleState

MODEL = PELICAN.to_vector()
LOOP_HZ = 400.0
SUBSTEPS = 3
PAPER_FAULTS = ("motor2:speed:0.54@20", "motor1:speed:0.55@40")
KINDS = ("regular", "cascaded")


def _fault_vector(texts: tuple[str, ...]) -> np.ndarray:
    return faults.fault_vector([faults.parse_fault(t) for t in texts])


@pytest.mark.unit
@pytest.mark.parametrize("kind", KINDS)
def test_passive_tick_is_the_paper_controller_bit_for_bit(kind: str) -> None:
    gain_vector = gains.preset("table2", kind).to_vector()
    fault_vector = _fault_vector(PAPER_FAULTS)
    state = VehicleState.at_rest((20.0, 10.0, 0.0)).vector[0].copy()
    setpoint = np.empty(guidance.SETPOINT_SIZE)
    memory = np.zeros(8)
    reference_memory = np.zeros(8)
    ftc_memory = ftc.new_ftc_memory()[0]
    config = ftc.ftc_config("passive")
    control_out = np.empty(control.CONTROL_OUTPUT_SIZE)
    reference_out = np.empty(control.CONTROL_OUTPUT_SIZE)
    ftc_out = np.empty(ftc.FTC_OUTPUT_SIZE)
    scratch = ftc.new_ftc_scratch()
    reference_scratch = np.empty(control.CONTROLLER_SCRATCH_SHAPE)
    plant_scratch = np.empty(dynamics.PLANT_SCRATCH_SHAPE)
    plant_out = np.zeros(dynamics.PLANT_OUTPUT_SIZE)
    dt = 1.0 / LOOP_HZ
    ticks = round(45.0 * LOOP_HZ)  # past both faults
    mismatches = 0
    for tick in range(ticks):
        time_s = tick / LOOP_HZ
        guidance.reference_one(guidance.REF_HELIX, guidance.PAPER_HELIX, time_s, setpoint)
        control.controller_tick_one(
            state, setpoint, gain_vector, MODEL, dt, reference_memory, reference_out,
            reference_scratch,
        )  # fmt: skip
        ftc.ftc_tick_one(
            state, setpoint, gain_vector, gain_vector, config, MODEL, dt, time_s, memory,
            ftc_memory, control_out, ftc_out, scratch,
        )  # fmt: skip
        if not (
            np.array_equal(control_out, reference_out) and np.array_equal(memory, reference_memory)
        ):
            mismatches += 1
        dynamics.plant_tick_one(
            state, control_out[: 4], fault_vector, MODEL, tick * SUBSTEPS, LOOP_HZ * SUBSTEPS,
            SUBSTEPS, plant_scratch, plant_out,
        )  # fmt: skip
    assert mismatches == 0, f"{mismatches} of {ticks} ticks differ from controller_tick_one"
    assert ftc_out[ftc.FO_ACTIVE_MODE] == 0.0


@pytest.mark.unit
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("estimate", [False, True], ids=["without-estimator", "with-estimator"])
def test_simulate_flies_the_paper_controller_bit_for_bit(kind: str, estimate: bool) -> None:
    """Passive, with the estimator running (it reports) or skipped (``simulate``'s default for
    batch runs that never read it), flies the paper's controller."""
    gain_vector = gains.preset("table2", kind).to_vector()
    fault_vector = _fault_vector(PAPER_FAULTS)
    start = VehicleState.at_rest((20.0, 10.0, 0.0)).vector
    ticks = round(42.0 * LOOP_HZ)
    final, _, _, ftc_outputs = sim.simulate_ftc(
        start, gain_vector[None], MODEL, fault_vector[None], guidance.REF_HELIX,
        guidance.PAPER_HELIX[None], LOOP_HZ, SUBSTEPS, ticks, 10.0, ticks - 1, no_delays(1),
        no_delays(1), None, ftc.ftc_config(estimate=estimate)[None],
    )  # fmt: skip
    # The last recorded tick is after motor 2's fault: only the estimator sees it.
    last_estimate = ftc_outputs[0, -1, ftc.FO_EFFECTIVENESS : ftc.FO_EFFECTIVENESS + 4]
    if estimate:
        assert last_estimate[1] < 0.9, f"estimator running: η̂ {last_estimate} after motor 2's"
    else:
        assert np.array_equal(last_estimate, np.ones(4)), f"no estimator, η̂ {last_estimate}"
    state = start[0].copy()
    memory = np.zeros(8)
    setpoint = np.empty(guidance.SETPOINT_SIZE)
    output = np.empty(control.CONTROL_OUTPUT_SIZE)
    scratch = np.empty(control.CONTROLLER_SCRATCH_SHAPE)
    plant_scratch = np.empty(dynamics.PLANT_SCRATCH_SHAPE)
    plant_out = np.zeros(dynamics.PLANT_OUTPUT_SIZE)
    dt = 1.0 / LOOP_HZ
    for tick in range(ticks):
        guidance.reference_one(guidance.REF_HELIX, guidance.PAPER_HELIX, tick / LOOP_HZ, setpoint)
        control.controller_tick_one(
            state, setpoint, gain_vector, MODEL, dt, memory, output, scratch
        )
        dynamics.plant_tick_one(
            state, output[:4], fault_vector, MODEL, tick * SUBSTEPS, LOOP_HZ * SUBSTEPS,
            SUBSTEPS, plant_scratch, plant_out,
        )  # fmt: skip
    assert np.array_equal(final[0], state), f"simulate ended at {final[0]}, the loop at {state}"


@pytest.mark.unit
@pytest.mark.parametrize(
    ("arguments", "named"),
    [
        ({"mode": "active"}, "passive, reallocate, bank, relaxed"),
        ({"mode": 7}, "0 (passive)"),
        ({"forgetting": 0.0}, "forgetting factor 0.0"),
        ({"threshold": 1.5}, "detection threshold 1.5"),
        ({"persistence_s": -1.0}, "persistence -1.0"),
        ({"prior": float("nan")}, "prior weight nan"),
        ({"mode": "reallocate", "estimate": False}, "'reallocate' needs the estimator"),
    ],
)
def test_ftc_config_names_the_bad_value(arguments: dict[str, object], named: str) -> None:
    with pytest.raises(ConfigError, match=named.replace("(", r"\(").replace(")", r"\)")):
        ftc.ftc_config(**arguments)  # type: ignore[arg-type]


@pytest.mark.unit
def test_ftc_config_defaults_are_passive() -> None:
    config = ftc.ftc_config()
    assert config.shape == (ftc.FTC_CONFIG_SIZE,)
    assert config[ftc.FC_MODE] == ftc.FTC_MODES["passive"]
    assert ftc.ftc_config("bank")[ftc.FC_MODE] == 2
    assert ftc.new_ftc_memory(3).shape == (3, ftc.FTC_MEMORY_SIZE)


def _fly_ftc(
    kind: str, table: str, texts: tuple[str, ...], mode: str, seconds: float
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """One helix flight through ``simulate_ftc``, recorded every tick."""
    gain_vector = gains.preset(table, kind).to_vector()[None]
    _, metrics, records, ftc_records = sim.simulate_ftc(
        VehicleState.at_rest((20.0, 10.0, 0.0)).vector, gain_vector, MODEL,
        _fault_vector(texts)[None], guidance.REF_HELIX, guidance.PAPER_HELIX[None], LOOP_HZ,
        SUBSTEPS, round(seconds * LOOP_HZ), 10.0, 1, no_delays(1), no_delays(1), gain_vector,
        ftc.ftc_config(mode)[None],
    )  # fmt: skip
    return metrics[0], sim.split_record(records[0]), ftc_records[0]


@pytest.mark.unit
@pytest.mark.parametrize("kind", KINDS)
def test_estimator_converges_to_the_true_effectiveness(kind: str) -> None:
    # Passive: the estimate must not depend on reconfiguration to be right.
    _, _, out = _fly_ftc(kind, "table2", PAPER_FAULTS, "passive", 50.0)
    eta_2 = out[round(30.0 * LOOP_HZ), ftc.FO_EFFECTIVENESS + 1]
    assert abs(eta_2 - 0.46**2) < 0.005, f"{kind}: η̂2 = {eta_2:.4f} at 30 s, true {0.46**2:.4f}"
    if kind == "cascaded":  # the regular SMC falls after motor 2's fault in passive
        eta_1 = out[-1, ftc.FO_EFFECTIVENESS]
        assert abs(eta_1 - 0.45**2) < 0.005, f"η̂1 = {eta_1:.4f} at 50 s, true {0.45**2:.4f}"
    detected = out[-1, ftc.FO_DETECT_TIME]
    persistence = ftc.DEFAULT_PERSISTENCE_S
    assert 20.0 + persistence < detected <= 20.05 + persistence, (
        f"{kind}: detected at {detected} s, fault at 20 s, persistence {persistence} s"
    )
    first = np.flatnonzero(out[:, ftc.FO_DETECTED] == 1.0)[0]
    assert out[first, ftc.FO_MOTOR] == 2.0, f"{kind}: isolated {out[first, ftc.FO_MOTOR]}, not 2"
    loss = out[round(30.0 * LOOP_HZ), ftc.FO_SPEED_LOSS]
    assert abs(loss - 0.54) < 0.005, f"{kind}: speed loss estimate {loss:.4f}, true 0.54"


@pytest.mark.unit
@pytest.mark.parametrize("mode", ["passive", "reallocate"])
def test_no_false_alarm_on_fault_free_flights(mode: str) -> None:
    from gcs_tools.detection import FAULT_FREE_FLIGHTS, detection_rows
    from gcs_tools.envelope import HelixFlight, preset_gain_sets

    rows = detection_rows(preset_gain_sets(), HelixFlight(ftc_mode=mode), FAULT_FREE_FLIGHTS)
    alarms = [f"{r.gain_set.controller} {r.gain_set.label} {r.case.name}" for r in rows
              if r.detect_s is not None]  # fmt: skip
    assert len(rows) == 16 and not alarms, f"{mode}: false alarms in {alarms}"


@pytest.mark.unit
def test_reallocation_raises_the_paired_fault_envelope() -> None:
    from gcs_tools.envelope import HelixFlight, TrackingCriterion, bank_gains, preset_gain_sets
    from gcs_tools.envelope import scenario as named_scenario

    pair = named_scenario("pair").vector("speed", 0.59)  # hover bound 59.35 %, goal ≥ 58.85 %
    sets = preset_gain_sets()
    flight_gains = np.stack([g.gains.to_vector() for g in sets])
    bank = np.stack([bank_gains(g).to_vector() for g in sets])
    faults_rows = np.tile(pair, (len(sets), 1))
    verdicts = {}
    for mode in ("passive", "reallocate", "bank"):
        metrics = HelixFlight(ftc_mode=mode).fly(flight_gains, faults_rows, 10.0, fault_gains=bank)
        verdicts[mode] = TrackingCriterion().passes(metrics).tolist()
    assert verdicts["passive"] == [False] * 4, f"passive at 59 %: {verdicts['passive']}"
    assert verdicts["reallocate"] == [True] * 4, f"reallocate at 59 %: {verdicts['reallocate']}"
    assert verdicts["bank"] == [True] * 4, f"bank at 59 %: {verdicts['bank']}"


@pytest.mark.unit
@pytest.mark.parametrize("kind", KINDS)
def test_bank_switch_is_bumpless(kind: str) -> None:
    flight_set = gains.preset("table2", kind).to_vector()
    bank_set = gains.preset("table6", kind).to_vector()
    fault_vector = _fault_vector(("motor2:speed:0.3@20",))
    state = VehicleState.at_rest((20.0, 10.0, 0.0)).vector[0].copy()
    setpoint = np.empty(guidance.SETPOINT_SIZE)
    memory = np.zeros(8)
    ftc_memory = ftc.new_ftc_memory()[0]
    # A short persistence switches while the fault still shakes the vehicle, where the two
    # sets' controls differ the most: a jump would show (at the default, later, less so).
    config = ftc.ftc_config("bank", persistence_s=0.05)
    out = np.empty(control.CONTROL_OUTPUT_SIZE)
    ftc_out = np.empty(ftc.FTC_OUTPUT_SIZE)
    scratch = ftc.new_ftc_scratch()
    plant_scratch = np.empty(dynamics.PLANT_SCRATCH_SHAPE)
    plant_out = np.zeros(dynamics.PLANT_OUTPUT_SIZE)
    dt = 1.0 / LOOP_HZ
    jumps = None
    for tick in range(round(21.0 * LOOP_HZ)):
        time_s = tick / LOOP_HZ
        guidance.reference_one(guidance.REF_HELIX, guidance.PAPER_HELIX, time_s, setpoint)
        before = memory.copy()
        switched = ftc_memory[ftc.FM_SWITCHED]
        ftc.ftc_tick_one(
            state, setpoint, flight_set, bank_set, config, MODEL, dt, time_s, memory,
            ftc_memory, out, ftc_out, scratch,
        )  # fmt: skip
        if ftc_memory[ftc.FM_SWITCHED] == 1.0 and switched == 0.0:
            effectiveness = scratch[ftc._SR_EFFECTIVENESS].copy()
            old = np.empty_like(out)
            raw = np.empty_like(out)
            for gain_vector, target in ((flight_set, old), (bank_set, raw)):
                control.controller_tick_effective_one(
                    state, setpoint, gain_vector, MODEL, dt, before.copy(), target,
                    np.empty(control.CONTROLLER_SCRATCH_SHAPE), effectiveness, True,
                )  # fmt: skip
            controls = slice(control.O_CONTROLS, control.O_CONTROLS + 4)
            jumps = (
                np.abs(out[controls] - old[controls]).max(),
                np.abs(raw[controls] - old[controls]).max(),
            )
        dynamics.plant_tick_one(
            state, out[:4], fault_vector, MODEL, tick * SUBSTEPS, LOOP_HZ * SUBSTEPS, SUBSTEPS,
            plant_scratch, plant_out,
        )  # fmt: skip
    assert jumps is not None, f"{kind}: the bank never switched"
    assert jumps[0] < 1e-9, f"{kind}: control jumps {jumps[0]:.3g} at the switch"
    assert jumps[1] > 0.05, f"{kind}: without re-initialisation only {jumps[1]:.3g} (test too weak)"


@pytest.mark.unit
def test_mixer_effectiveness_and_attitude_priority() -> None:
    from firmware_sim.core import mixer

    effectiveness = np.array([1.0, 0.25, 1.0, 0.8])
    controls = np.array([10.0, 0.3, -0.2, 0.01])
    speeds = np.empty(4)
    mixer.mix_one(controls, effectiveness, MODEL, speeds)
    delivered = np.empty(4)
    mixer.rotor_controls_one(speeds, effectiveness, MODEL, np.inf, delivered)
    assert np.allclose(delivered, controls, rtol=1e-12), f"{delivered} delivered for {controls}"
    same = np.empty(4)
    mixer.prioritise_controls_one(controls, effectiveness, MODEL, same)
    assert np.array_equal(same, controls), f"a deliverable command changed to {same}"
    # Motor 2 at a quarter cannot give its share of 20 N: collective gives way, roll stays.
    greedy = np.array([20.0, 0.5, -0.2, 0.05])
    fitted = np.empty(4)
    mixer.prioritise_controls_one(greedy, effectiveness, MODEL, fitted)
    assert fitted[0] < 20.0 and fitted[1:3].tolist() == [0.5, -0.2], f"fitted {fitted}"
    mixer.mix_one(fitted, effectiveness, MODEL, speeds)
    mixer.rotor_controls_one(speeds, effectiveness, MODEL, np.inf, delivered)
    assert np.allclose(delivered[1:3], [0.5, -0.2], atol=1e-9), f"delivered {delivered}"


@pytest.mark.unit
def test_estimator_pairs_commands_across_the_loop_delay() -> None:
    gain_vector = np.tile(gains.preset("table2", "cascaded").to_vector(), (2, 1))
    fault_rows = np.stack([_fault_vector(()), _fault_vector(("motor2:speed:0.54@20",))])
    _, metrics, _, out = sim.simulate_ftc(
        np.tile(VehicleState.at_rest((20.0, 10.0, 0.0)).vector, (2, 1)), gain_vector, MODEL,
        fault_rows, guidance.REF_HELIX, np.tile(guidance.PAPER_HELIX, (2, 1)), LOOP_HZ,
        SUBSTEPS, round(30.0 * LOOP_HZ), 10.0, 4, np.array([2, 1]), np.array([1, 0]),
        gain_vector, np.tile(ftc.ftc_config("reallocate"), (2, 1)),
    )  # fmt: skip
    lowest = out[0, :, : ftc.MOTOR_COUNT].min()
    assert out[0, -1, ftc.FO_DETECTED] == 0.0, f"false alarm with a 3-tick loop delay: {lowest}"
    eta_2 = out[1, -1, ftc.FO_EFFECTIVENESS + 1]
    assert abs(eta_2 - 0.46**2) < 0.005, f"η̂2 = {eta_2:.4f} with a 1-tick delay, true 0.2116"
    # (a 3-tick delay is near what the cascaded SMC takes fault-free; the faulted flight, at
    # one tick, must fly for its estimate to mean anything)
    assert metrics[1, sim.MT_UPRIGHT] == 1.0, "the faulted flight with a 1-tick delay fell"
