"""Batch closed-loop simulation: controller and plant for B vehicles, all in compiled code.

This is the flight loop of the firmware and the plant with the network taken out: each tick
evaluates the reference at the tick's time, runs the controller's block kernel (what
:func:`control.controller_tick_one` runs for one vehicle), folds the tick into the metrics and
holds the motor command over ``substeps`` RK4 steps of the plant's block kernel (what
:func:`dynamics.plant_tick_one` runs). Vehicles fly in blocks of ``lanes.LANES``, vectorized
across the block (see ``lanes``); each kernel has its own block buffer and the tick copies
between them what the next one reads. One block runs on the calling thread, more are spread
over the machine's cores.

It returns per-vehicle metrics (``MT_*``) and, when asked, a per-tick record (``RECORD_LAYOUT``)
every ``record_every`` ticks.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import inline_kernel, kernel, parallel_kernel, prange
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.control import (
    CB_GAINS,
    CB_OUTPUT,
    CB_SETPOINT,
    CB_STATE,
    CONTROL_BLOCK_SIZE,
    CONTROL_OUTPUT_SIZE,
    O_ATTITUDE_TARGET,
    O_MOTOR,
    controller_tick_block,
)
from firmware_sim.core.dynamics import (
    PB_COMMAND,
    PB_FAULTS,
    PB_OUTPUT,
    PB_STATE,
    PLANT_BLOCK_SIZE,
    PLANT_OUTPUT_SIZE,
    plant_tick_block,
)
from firmware_sim.core.faults import ACTIVE_SIZE, active_faults_one
from firmware_sim.core.guidance import (
    P_X,
    P_Y,
    P_Z,
    RB_PARAMS,
    RB_SETPOINT,
    REFERENCE_BLOCK_SIZE,
    SETPOINT_SIZE,
    reference_block,
)
from firmware_sim.core.lanes import LANES, copy_between, gather, scatter
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.smc import wrap_angle
from firmware_sim.core.state import S_PITCH, S_ROLL, S_X, S_Y, S_YAW, S_Z, STATE_SIZE

MT_SQUARED_ERROR = 0
"""Σ e² over all ticks for z, φ, θ, ψ (4): eq. (25)'s sum, against the tick's targets."""
MT_MAX_POSITION_ERROR = 4
"""max |p − p_d| (m) over ticks at or after the settle time."""
MT_SQUARED_POSITION_ERROR = 5
"""Σ |p − p_d|² (m²) over ticks at or after the settle time."""
MT_SETTLED_TICKS = 6
"""How many ticks are at or after the settle time."""
MT_MAX_TILT = 7
"""max(|φ|, |θ|) (rad) over all ticks."""
MT_MIN_HEIGHT = 8
"""min z (m) over all ticks."""
MT_UPRIGHT = 9
"""1.0 if |φ|, |θ| < ``UPRIGHT_TILT`` and z > ``UPRIGHT_MIN_HEIGHT`` at every tick, else 0.0."""
METRIC_SIZE = 10

UPRIGHT_TILT = 1.2
"""rad: beyond this roll or pitch the vehicle counts as fallen."""
UPRIGHT_MIN_HEIGHT = -1.0
"""m: below this height (only possible without a ground) it counts as fallen."""

RECORD_LAYOUT: dict[str, tuple[int, int]] = {}
"""Field name → (first column, width) of a record row; see :func:`split_record`."""


def _declare(fields: list[tuple[str, int]]) -> int:
    column = 0
    for name, width in fields:
        RECORD_LAYOUT[name] = (column, width)
        column += width
    return column


RECORD_SIZE = _declare(
    [
        ("time", 1),  # s, the tick's time
        ("state", STATE_SIZE),  # at the tick's start (``state.S_*`` slots)
        ("setpoint", SETPOINT_SIZE),  # ``guidance.P_*`` slots
        ("control", CONTROL_OUTPUT_SIZE),  # ``control.O_*`` slots
        ("plant", PLANT_OUTPUT_SIZE),  # delivered speeds (4), delivered controls (4), on ground
        ("faults", ACTIVE_SIZE),  # active speed loss (4), thrust loss (4), supply drop
    ]
)


def split_record(record: FloatArray) -> dict[str, FloatArray]:
    """Named views of a record (..., RECORD_SIZE), one per ``RECORD_LAYOUT`` field."""
    return {name: record[..., a : a + w] for name, (a, w) in RECORD_LAYOUT.items()}


def new_metrics(batch: int = 1) -> FloatArray:
    """(B, 10) metrics before the first tick: sums zero, minimum height +inf, upright."""
    metrics = np.zeros((batch, METRIC_SIZE))
    metrics[:, MT_MIN_HEIGHT] = math.inf
    metrics[:, MT_UPRIGHT] = 1.0
    return metrics


# The metrics' block (``lanes`` layout): slots, in components of LANES lanes each.
MB_METRIC = 0
"""Metrics (10), ``MT_*`` slots."""
MB_STATE = MB_METRIC + METRIC_SIZE
"""State at the tick's start (12)."""
MB_SETPOINT = MB_STATE + STATE_SIZE
"""Setpoint (10)."""
MB_ATTITUDE_TARGET = MB_SETPOINT + SETPOINT_SIZE
"""φ_d, θ_d, ψ_d (3) of the controller output."""
METRIC_BLOCK_SIZE = (MB_ATTITUDE_TARGET + 3) * LANES


@kernel
def update_metrics_block(block: FloatArray, time_s: float, settle_s: float, lanes: int) -> None:
    """Fold one tick into the metrics of every lane (``lanes`` = LANES) or of lane 0 alone
    (``lanes`` = 1): the state at the tick's start against its targets."""
    if lanes == 1:  # a constant lane count for each inlined copy (see ``lanes``)
        metrics_lanes(block, time_s, settle_s, 1)
    else:
        metrics_lanes(block, time_s, settle_s, LANES)


@inline_kernel
def metrics_lanes(block: FloatArray, time_s: float, settle_s: float, lanes: int) -> None:
    """The body of :func:`update_metrics_block` for the first ``lanes`` lanes."""
    settled = time_s >= settle_s
    x = MB_STATE * LANES
    sp = MB_SETPOINT * LANES
    att = MB_ATTITUDE_TARGET * LANES
    mt = MB_METRIC * LANES
    for lane in range(lanes):
        z = block[x + S_Z * LANES + lane]
        roll = block[x + S_ROLL * LANES + lane]
        pitch = block[x + S_PITCH * LANES + lane]
        e0 = block[sp + P_Z * LANES + lane] - z
        e1 = block[att + 0 * LANES + lane] - roll
        e2 = block[att + 1 * LANES + lane] - pitch
        e3 = wrap_angle(block[att + 2 * LANES + lane] - block[x + S_YAW * LANES + lane])
        block[mt + (MT_SQUARED_ERROR + 0) * LANES + lane] += e0 * e0
        block[mt + (MT_SQUARED_ERROR + 1) * LANES + lane] += e1 * e1
        block[mt + (MT_SQUARED_ERROR + 2) * LANES + lane] += e2 * e2
        block[mt + (MT_SQUARED_ERROR + 3) * LANES + lane] += e3 * e3
        dx = block[sp + P_X * LANES + lane] - block[x + S_X * LANES + lane]
        dy = block[sp + P_Y * LANES + lane] - block[x + S_Y * LANES + lane]
        dz = block[sp + P_Z * LANES + lane] - z
        distance_sq = dx * dx + dy * dy + dz * dz
        at = mt + MT_SQUARED_POSITION_ERROR * LANES + lane
        block[at] = block[at] + distance_sq if settled else block[at]
        at = mt + MT_MAX_POSITION_ERROR * LANES + lane
        block[at] = max(block[at], math.sqrt(distance_sq)) if settled else block[at]
        at = mt + MT_SETTLED_TICKS * LANES + lane
        block[at] = block[at] + 1.0 if settled else block[at]
        tilt = max(abs(roll), abs(pitch))
        at = mt + MT_MAX_TILT * LANES + lane
        block[at] = max(block[at], tilt)
        at = mt + MT_MIN_HEIGHT * LANES + lane
        block[at] = min(block[at], z)
        fallen = tilt >= UPRIGHT_TILT or z <= UPRIGHT_MIN_HEIGHT
        at = mt + MT_UPRIGHT * LANES + lane
        block[at] = 0.0 if fallen else block[at]


@kernel
def update_metrics_one(
    metric: FloatArray,
    time_s: float,
    settle_s: float,
    state: FloatArray,
    setpoint: FloatArray,
    control: FloatArray,
) -> None:
    """Fold one tick into ``metric`` (10,): the state at the tick's start against its targets;
    :func:`update_metrics_block` on a batch of one."""
    block = np.empty(METRIC_BLOCK_SIZE)
    scatter(metric, block, MB_METRIC, 0)
    scatter(state, block, MB_STATE, 0)
    scatter(setpoint, block, MB_SETPOINT, 0)
    scatter(control[O_ATTITUDE_TARGET : O_ATTITUDE_TARGET + 3], block, MB_ATTITUDE_TARGET, 0)
    update_metrics_block(block, time_s, settle_s, 1)
    gather(block, MB_METRIC, 0, metric)


@kernel
def fill_record_one(
    row: FloatArray,
    time_s: float,
    state: FloatArray,
    setpoint: FloatArray,
    control: FloatArray,
    plant: FloatArray,
    active_faults: FloatArray,
) -> None:
    """Write one tick into a record row (72,) laid out as ``RECORD_LAYOUT``."""
    row[0] = time_s
    offset = 1
    for i in range(STATE_SIZE):
        row[offset + i] = state[i]
    offset += STATE_SIZE
    for i in range(SETPOINT_SIZE):
        row[offset + i] = setpoint[i]
    offset += SETPOINT_SIZE
    for i in range(CONTROL_OUTPUT_SIZE):
        row[offset + i] = control[i]
    offset += CONTROL_OUTPUT_SIZE
    for i in range(PLANT_OUTPUT_SIZE):
        row[offset + i] = plant[i]
    offset += PLANT_OUTPUT_SIZE
    for i in range(ACTIVE_SIZE):
        row[offset + i] = active_faults[i]


@kernel
def fly_block(
    first: int,
    initial_states: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    faults: FloatArray,
    reference_kind: int,
    reference_params: FloatArray,
    loop_rate_hz: float,
    substeps: int,
    ticks: int,
    settle_s: float,
    record_every: int,
    states: FloatArray,
    metrics: FloatArray,
    records: FloatArray,
) -> None:
    """Fly vehicles ``first`` … ``first + LANES − 1`` as one block (arguments as
    :func:`simulate`); writes their rows of ``states``, ``metrics`` and ``records``.

    Lanes past the end of the batch fly a copy of its last vehicle and are not written back.
    Each kernel's block is its own buffer; between them the tick copies what the next reads.
    """
    batch = initial_states.shape[0]
    lanes = min(LANES, batch - first)
    dt = 1.0 / loop_rate_hz
    sim_rate_hz = loop_rate_hz * substeps
    plant = np.zeros(PLANT_BLOCK_SIZE)
    controller = np.zeros(CONTROL_BLOCK_SIZE)
    guidance = np.zeros(REFERENCE_BLOCK_SIZE)
    tally = np.zeros(METRIC_BLOCK_SIZE)
    for lane in range(LANES):
        vehicle = first + min(lane, lanes - 1)
        scatter(initial_states[vehicle], plant, PB_STATE, lane)
        scatter(faults[vehicle], plant, PB_FAULTS, lane)
        scatter(gains[vehicle], controller, CB_GAINS, lane)
        scatter(reference_params[vehicle], guidance, RB_PARAMS, lane)
        tally[(MB_METRIC + MT_MIN_HEIGHT) * LANES + lane] = math.inf
        tally[(MB_METRIC + MT_UPRIGHT) * LANES + lane] = 1.0
    state = np.empty(STATE_SIZE)
    setpoint = np.empty(SETPOINT_SIZE)
    control = np.empty(CONTROL_OUTPUT_SIZE)
    output = np.empty(PLANT_OUTPUT_SIZE)
    active = np.zeros(ACTIVE_SIZE)
    for tick in range(ticks):
        time_s = tick * dt
        reference_block(reference_kind, guidance, time_s, LANES)
        copy_between(guidance, RB_SETPOINT, controller, CB_SETPOINT, SETPOINT_SIZE)
        copy_between(plant, PB_STATE, controller, CB_STATE, STATE_SIZE)
        controller_tick_block(controller, model, dt, LANES)
        # Metrics and record describe the tick's start: state, targets, fresh command.
        copy_between(controller, CB_STATE, tally, MB_STATE, STATE_SIZE)
        copy_between(controller, CB_SETPOINT, tally, MB_SETPOINT, SETPOINT_SIZE)
        copy_between(controller, CB_OUTPUT + O_ATTITUDE_TARGET, tally, MB_ATTITUDE_TARGET, 3)
        update_metrics_block(tally, time_s, settle_s, LANES)
        if record_every > 0 and tick % record_every == 0:
            for lane in range(lanes):
                vehicle = first + lane
                gather(controller, CB_STATE, lane, state)
                gather(controller, CB_SETPOINT, lane, setpoint)
                gather(controller, CB_OUTPUT, lane, control)
                gather(plant, PB_OUTPUT, lane, output)
                active_faults_one(faults[vehicle], time_s, active)
                fill_record_one(
                    records[vehicle, tick // record_every],
                    time_s,
                    state,
                    setpoint,
                    control,
                    output,
                    active,
                )
        copy_between(controller, CB_OUTPUT + O_MOTOR, plant, PB_COMMAND, MOTOR_COUNT)
        plant_tick_block(plant, model, tick * substeps, sim_rate_hz, substeps, LANES)
    for lane in range(lanes):
        gather(plant, PB_STATE, lane, states[first + lane])
        gather(tally, MB_METRIC, lane, metrics[first + lane])


@parallel_kernel
def _simulate_parallel(
    initial_states: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    faults: FloatArray,
    reference_kind: int,
    reference_params: FloatArray,
    loop_rate_hz: float,
    substeps: int,
    ticks: int,
    settle_s: float,
    record_every: int,
    states: FloatArray,
    metrics: FloatArray,
    records: FloatArray,
) -> None:
    """:func:`fly_block` over every block, the blocks spread over the machine's cores."""
    blocks = (initial_states.shape[0] + LANES - 1) // LANES
    for block in prange(blocks):
        fly_block(
            block * LANES, initial_states, gains, model, faults, reference_kind,
            reference_params, loop_rate_hz, substeps, ticks, settle_s, record_every,
            states, metrics, records,
        )  # fmt: skip


def simulate(
    initial_states: FloatArray,
    gains: FloatArray,
    model: FloatArray,
    faults: FloatArray,
    reference_kind: int,
    reference_params: FloatArray,
    loop_rate_hz: float,
    substeps: int,
    ticks: int,
    settle_s: float,
    record_every: int,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Fly B vehicles for ``ticks`` control ticks at ``loop_rate_hz``.

    initial_states (B, 12), gains (B, 36), faults (B, 18), reference_params (B, 8); the plant
    takes ``substeps`` RK4 steps per tick (its rate is loop_rate_hz·substeps). Returns the
    final states (B, 12), metrics (B, 10) and records (B, ceil(ticks/record_every), 72), the
    last empty when ``record_every`` is 0.

    Vehicles fly in blocks of ``LANES`` (:func:`fly_block`). A single block runs on the
    calling thread: waking the worker threads for one block costs more than it saves, and on
    a busy machine a wake-up can wait for a scheduler slice (milliseconds).
    """
    batch = initial_states.shape[0]
    rows = (ticks + record_every - 1) // record_every if record_every > 0 else 0
    states = np.empty((batch, STATE_SIZE))
    metrics = np.empty((batch, METRIC_SIZE))
    records = np.zeros((batch, rows, RECORD_SIZE))
    arguments = (
        np.ascontiguousarray(initial_states, dtype=np.float64),
        np.ascontiguousarray(gains, dtype=np.float64),
        np.ascontiguousarray(model, dtype=np.float64),
        np.ascontiguousarray(faults, dtype=np.float64),
        int(reference_kind),
        np.ascontiguousarray(reference_params, dtype=np.float64),
        float(loop_rate_hz),
        int(substeps),
        int(ticks),
        float(settle_s),
        int(record_every),
    )
    if batch <= LANES:
        if batch > 0:
            fly_block(0, *arguments, states, metrics, records)
    else:
        _simulate_parallel(*arguments, states, metrics, records)
    return states, metrics, records
