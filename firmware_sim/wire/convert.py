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
    ACTIVE_SIZE,
    F_SPEED_LOSS,
    F_SPEED_START,
    F_SUPPLY_DROP,
    F_SUPPLY_START,
    F_THRUST_LOSS,
    F_THRUST_START,
    FAULT_SIZE,
    STEP_FAULT_SIZE,
)
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.state import S_ROLL, S_ROLL_RATE, S_VX, S_X, STATE_SIZE
from firmware_sim.wire import records
from firmware_sim.wire.records import FaultCommand

NEVER_US = np.iinfo(np.int64).max
"""Start time of a fault that is not scheduled."""


def _to_us(seconds: float) -> int:
    return int(NEVER_US) if math.isinf(seconds) else round(seconds * 1e6)


def _to_s(microseconds: int) -> float:
    return math.inf if microseconds == NEVER_US else microseconds / 1e6


def fault_command_from_vector(faults: FloatArray, sequence: int) -> FaultCommand:
    """The wire form of a core fault schedule (45,): its step faults (the first 18 slots)
    and their shapes (the rest, in the same order: ``records.FAULT_SHAPE_FLOATS``)."""
    motors = range(MOTOR_COUNT)
    return FaultCommand(
        sequence=sequence,
        speed_loss=faults[F_SPEED_LOSS : F_SPEED_LOSS + MOTOR_COUNT].copy(),
        speed_loss_start_us=np.array([_to_us(faults[F_SPEED_START + i]) for i in motors]),
        thrust_loss=faults[F_THRUST_LOSS : F_THRUST_LOSS + MOTOR_COUNT].copy(),
        thrust_loss_start_us=np.array([_to_us(faults[F_THRUST_START + i]) for i in motors]),
        supply_drop=float(faults[F_SUPPLY_DROP]),
        supply_drop_start_us=_to_us(faults[F_SUPPLY_START]),
        shapes=faults[STEP_FAULT_SIZE:FAULT_SIZE].copy(),
    )


def fault_vector_from_command(command: FaultCommand) -> FloatArray:
    """The core fault schedule (45,) of a wire fault command; ConfigError names a bad value
    (a magnitude outside [0, 1], a shape that is negative or not finite)."""
    vector = np.zeros(FAULT_SIZE)
    magnitudes = [
        *(("speed_loss", i, float(v)) for i, v in enumerate(command.speed_loss)),
        *(("thrust_loss", i, float(v)) for i, v in enumerate(command.thrust_loss)),
        ("supply_drop", 0, float(command.supply_drop)),
    ]
    for name, index, value in magnitudes:
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise ConfigError(f"fault {name}[{index}] = {value!r} is outside [0, 1]")
    for index, value in enumerate(command.shapes.tolist()):
        if not (math.isfinite(value) and value >= 0.0):
            raise ConfigError(f"fault shapes[{index}] = {value!r} s is not a time >= 0")
    for i in range(MOTOR_COUNT):
        vector[F_SPEED_LOSS + i] = command.speed_loss[i]
        vector[F_SPEED_START + i] = _to_s(int(command.speed_loss_start_us[i]))
        vector[F_THRUST_LOSS + i] = command.thrust_loss[i]
        vector[F_THRUST_START + i] = _to_s(int(command.thrust_loss_start_us[i]))
    vector[F_SUPPLY_DROP] = command.supply_drop
    vector[F_SUPPLY_START] = _to_s(int(command.supply_drop_start_us))
    vector[STEP_FAULT_SIZE:FAULT_SIZE] = command.shapes
    return vector


# The plant's state travels as the PlantState body's 29 floats, which are the core vectors
# back to back: the state (12,) in S_* order, the plant output's delivered speeds and
# controls (its first 8), the active faults (9,). The flag word carries the output's last
# slot, on-ground. Checked here once, so that the two conversions below are one copy each.
assert (S_X, S_VX, S_ROLL, S_ROLL_RATE, STATE_SIZE) == (0, 3, 6, 9, 12), "state layout"
assert PLANT_OUTPUT_SIZE == 2 * MOTOR_COUNT + 1 and ACTIVE_SIZE == 2 * MOTOR_COUNT + 1
assert records.PLANT_STATE_FLOATS == STATE_SIZE + 2 * MOTOR_COUNT + ACTIVE_SIZE
assert records.FAULT_SHAPE_FLOATS == FAULT_SIZE - STEP_FAULT_SIZE, "fault shape layout"
_ON_GROUND = 2 * MOTOR_COUNT
"""The plant output's on-ground slot, which travels as a flag."""


def plant_state_payload(
    state: FloatArray,
    plant_output: FloatArray,
    active_faults: FloatArray,
    frame: int,
    time_us: int,
    command_frame: int | None = None,
) -> bytes:
    """The PlantState wire bytes of the plant's state (12,), output (9,) and active faults
    (9,), with header ``frame`` and ``time_us`` and the ``command_frame`` its step integrated."""
    return PlantStateWriter().payload(
        state, plant_output, active_faults, frame, time_us, command_frame
    )


class PlantStateWriter:
    """:func:`plant_state_payload` for a publisher of a state every tick: the vectors are
    copied straight into one reused wire buffer (``records.PlantStateEncoder``), three slice
    copies instead of a concatenated body and joined bytes. One per publisher; not
    thread-safe."""

    def __init__(self) -> None:
        self._encoder = records.PlantStateEncoder()
        body = self._encoder.values
        self._state = body[:STATE_SIZE]
        self._output = body[STATE_SIZE : STATE_SIZE + _ON_GROUND]
        self._active = body[STATE_SIZE + _ON_GROUND :]

    def payload(
        self,
        state: FloatArray,
        plant_output: FloatArray,
        active_faults: FloatArray,
        frame: int,
        time_us: int,
        command_frame: int | None = None,
    ) -> bytes:
        """The wire bytes, as :func:`plant_state_payload` gives them."""
        self._state[:] = state
        self._output[:] = plant_output[:_ON_GROUND]
        self._active[:] = active_faults
        on_ground = plant_output[_ON_GROUND] != 0.0
        return self._encoder.encode(on_ground, frame, time_us, command_frame)


def plant_vectors_from_payload(
    key: str, payload: bytes
) -> tuple[records.Header, FloatArray, FloatArray, FloatArray, int | None]:
    """A PlantState received on ``key`` as the header, fresh, writable core vectors (state
    (12,), plant output (9,), active faults (9,)) and the frame of the command its step
    integrated (``records.PlantState.command_frame``). WireFormatError as ``records.decode``."""
    header, values, on_ground, command_frame = records.decode_plant_state(key, payload)
    body = values.copy()
    output = np.empty(PLANT_OUTPUT_SIZE)
    output[:_ON_GROUND] = body[STATE_SIZE : STATE_SIZE + _ON_GROUND]
    output[_ON_GROUND] = 1.0 if on_ground else 0.0
    return header, body[:STATE_SIZE], output, body[STATE_SIZE + _ON_GROUND :], command_frame
