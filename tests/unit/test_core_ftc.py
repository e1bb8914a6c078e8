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
from firmware_sim.core.state import STATE_SIZE, VehicleState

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
    reference_scratch = np.empty((9, 4))
    plant_scratch = np.empty((8, STATE_SIZE))
    plant_out = np.zeros(dynamics.PLANT_OUTPUT_SIZE)
    dt = 1.0 / LOOP_HZ
    ticks = round(45.0 * LOOP_HZ)  # past both faults
    mismatches = 0
    for tick in range(ticks):
        time_s = tick * dt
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
def test_simulate_flies_the_paper_controller_bit_for_bit(kind: str) -> None:
    gain_vector = gains.preset("table2", kind).to_vector()
    fault_vector = _fault_vector(PAPER_FAULTS)
    start = VehicleState.at_rest((20.0, 10.0, 0.0)).vector
    ticks = round(42.0 * LOOP_HZ)
    final, _, _ = sim.simulate(
        start, gain_vector[None], MODEL, fault_vector[None], guidance.REF_HELIX,
        guidance.PAPER_HELIX[None], LOOP_HZ, SUBSTEPS, ticks, 10.0, 0, no_delays(1),
        no_delays(1),
    )  # fmt: skip
    state = start[0].copy()
    memory = np.zeros(8)
    setpoint = np.empty(guidance.SETPOINT_SIZE)
    output = np.empty(control.CONTROL_OUTPUT_SIZE)
    scratch = np.empty((9, 4))
    plant_scratch = np.empty((8, STATE_SIZE))
    plant_out = np.zeros(dynamics.PLANT_OUTPUT_SIZE)
    dt = 1.0 / LOOP_HZ
    for tick in range(ticks):
        guidance.reference_one(guidance.REF_HELIX, guidance.PAPER_HELIX, tick * dt, setpoint)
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
