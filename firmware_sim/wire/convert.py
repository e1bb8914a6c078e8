"""Between wire records and the core's kernel vectors; the only place that knows both layouts.

Start times travel as int64 microseconds of simulated time; a fault that is not scheduled has
start ``NEVER_US`` (the largest int64), which converts to +inf seconds in the core.

Must not import: anything of the project outside ``firmware_sim.core`` and ``firmware_sim.wire``.
"""

import math

import numpy as np

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.dynamics import PLANT_OUTPUT_SIZE
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.faults import (
    F_SPEED_LOSS,
    F_SPEED_START,
    F_SUPPLY_DROP,
    F_SUPPLY_START,
    F_THRUST_LOSS,
    F_THRUST_START,
    FAULT_SIZE,
)
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.state import S_ROLL, S_ROLL_RATE, S_VX, S_X, STATE_SIZE
from firmware_sim.wire.records import FaultCommand, PlantState

NEVER_US = np.iinfo(np.int64).max
"""Start time of a fault that is not scheduled."""


def _to_us(seconds: float) -> int:
    return int(NEVER_US) if math.isinf(seconds) else round(seconds * 1e6)


def _to_s(microseconds: int) -> float:
    return math.inf if microseconds == NEVER_US else microseconds / 1e6


def fault_command_from_vector(faults: FloatArray, sequence: int) -> FaultCommand:
    """The wire form of a core fault schedule (18,)."""
    motors = range(MOTOR_COUNT)
    return FaultCommand(
        sequence=sequence,
        speed_loss=faults[F_SPEED_LOSS : F_SPEED_LOSS + MOTOR_COUNT].copy(),
        speed_loss_start_us=np.array([_to_us(faults[F_SPEED_START + i]) for i in motors]),
        thrust_loss=faults[F_THRUST_LOSS : F_THRUST_LOSS + MOTOR_COUNT].copy(),
        thrust_loss_start_us=np.array([_to_us(faults[F_THRUST_START + i]) for i in motors]),
        supply_drop=float(faults[F_SUPPLY_DROP]),
        supply_drop_start_us=_to_us(faults[F_SUPPLY_START]),
    )


def fault_vector_from_command(command: FaultCommand) -> FloatArray:
    """The core fault schedule (18,) of a wire fault command; ConfigError names a bad value."""
    vector = np.zeros(FAULT_SIZE)
    magnitudes = [
        *(("speed_loss", i, float(v)) for i, v in enumerate(command.speed_loss)),
        *(("thrust_loss", i, float(v)) for i, v in enumerate(command.thrust_loss)),
        ("supply_drop", 0, float(command.supply_drop)),
    ]
    for name, index, value in magnitudes:
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise ConfigError(f"fault {name}[{index}] = {value!r} is outside [0, 1]")
    for i in range(MOTOR_COUNT):
        vector[F_SPEED_LOSS + i] = command.speed_loss[i]
        vector[F_SPEED_START + i] = _to_s(int(command.speed_loss_start_us[i]))
        vector[F_THRUST_LOSS + i] = command.thrust_loss[i]
        vector[F_THRUST_START + i] = _to_s(int(command.thrust_loss_start_us[i]))
    vector[F_SUPPLY_DROP] = command.supply_drop
    vector[F_SUPPLY_START] = _to_s(int(command.supply_drop_start_us))
    return vector


def plant_state_record(
    state: FloatArray, plant_output: FloatArray, active_faults: FloatArray
) -> PlantState:
    """The wire form of the plant's state (12,), output (9,) and active faults (9,)."""
    return PlantState(
        position=state[S_X : S_X + 3].copy(),
        velocity=state[S_VX : S_VX + 3].copy(),
        attitude=state[S_ROLL : S_ROLL + 3].copy(),
        attitude_rate=state[S_ROLL_RATE : S_ROLL_RATE + 3].copy(),
        motor_speed=plant_output[0:MOTOR_COUNT].copy(),
        controls=plant_output[MOTOR_COUNT : 2 * MOTOR_COUNT].copy(),
        speed_loss=active_faults[0:MOTOR_COUNT].copy(),
        thrust_loss=active_faults[MOTOR_COUNT : 2 * MOTOR_COUNT].copy(),
        supply_drop=float(active_faults[2 * MOTOR_COUNT]),
        on_ground=bool(plant_output[2 * MOTOR_COUNT] != 0.0),
    )


def state_vector_from_record(record: PlantState) -> FloatArray:
    """The core state vector (12,) of a wire plant state."""
    vector = np.empty(STATE_SIZE)
    vector[S_X : S_X + 3] = record.position
    vector[S_VX : S_VX + 3] = record.velocity
    vector[S_ROLL : S_ROLL + 3] = record.attitude
    vector[S_ROLL_RATE : S_ROLL_RATE + 3] = record.attitude_rate
    return vector


def plant_output_from_state(record: PlantState) -> FloatArray:
    """The core plant output (9,) of a wire plant state."""
    output = np.empty(PLANT_OUTPUT_SIZE)
    output[0:MOTOR_COUNT] = record.motor_speed
    output[MOTOR_COUNT : 2 * MOTOR_COUNT] = record.controls
    output[2 * MOTOR_COUNT] = 1.0 if record.on_ground else 0.0
    return output


def active_faults_from_state(record: PlantState) -> FloatArray:
    """The (9,) active fault magnitudes a plant state reports."""
    return np.concatenate([record.speed_loss, record.thrust_loss, [record.supply_drop]])
