"""Batch closed-loop simulation: controller and plant for B vehicles, all in compiled code.

This is the flight loop of the firmware and the plant with the network taken out: each tick
reads the state, evaluates the reference at the tick's time, runs the controller through the
fault-tolerance kernel ``ftc.ftc_tick_one`` (mode ``passive`` by default: the paper's
controller bit for bit, with the estimator reporting; a vehicle whose estimator is off,
:func:`simulate`'s default, flies its passive tick ``ftc.passive_tick_one`` directly), holds
its motor command over ``substeps`` RK4 steps of the plant. A control-loop
delay per vehicle (``core.delay``: the controller sees the state K ticks late, the plant gets
the command K' ticks late) goes through the same delay line the firmware's loop uses, and
sensor noise per vehicle (``core.sensors``, seeded, none by default) is added to the state the
controller sees before that line. The firmware and the plant processes call the same
kernels in the same order, on the same tick times (tick / rate: the firmware's whole µs /
10⁶, the same number), so a batch run and a flight agree bit for bit (``core._jit``: IEEE
arithmetic). Vehicles fly in blocks of up to ``lanes.LANES`` (:func:`block_width`): each
tick, when none of the block's vehicles runs the estimator, the block's references side by
side, each noisy or delayed vehicle's sensors and delay line in turn, the block's controllers
side by side (``control.controller_tick_lanes``), its metrics side by side, and its plant in
one call that integrates the vehicles side by side (``dynamics.plant_tick_lanes``); a block
with the estimator flies each vehicle's reference, sensors, line and FTC tick in turn.
Blocks are independent and simulated in parallel over the machine's cores.

It returns per-vehicle metrics (``MT_*``) and, when asked, a per-tick record (``RECORD_LAYOUT``)
every ``record_every`` ticks.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import inline_kernel, kernel, parallel_kernel, prange, thread_count
from firmware_sim.core.arrays import BoolArray, FloatArray
from firmware_sim.core.control import (
    CB_EFFECTIVENESS,
    CB_GAINS,
    CB_MEMORY,
    CB_OUTPUT,
    CB_SETPOINT,
    CB_STATE,
    CONTROL_OUTPUT_SIZE,
    CONTROLLER_BLOCK_SIZE,
    CONTROLLER_SLOTS,
    O_ATTITUDE_TARGET,
    O_MOTOR,
    controller_tick_lanes,
)
from firmware_sim.core.delay import IntArray, delay_one, line_rows
from firmware_sim.core.dynamics import (
    PLANT_BLOCK_SIZE,
    PLANT_OUTPUT_SIZE,
    PLANT_SCRATCH_SHAPE,
    PLANT_STATE_SLOT,
    plant_steps_lanes,
    plant_tick_lanes,
)
from firmware_sim.core.faults import ACTIVE_SIZE, active_faults_one
from firmware_sim.core.ftc import (
    FC_ESTIMATE,
    FC_LOOP_DELAY_TICKS,
    FTC_MEMORY_SIZE,
    FTC_OUTPUT_SIZE,
    FTC_SCRATCH_SHAPE,
    ftc_config,
    ftc_tick_one,
    no_estimate_one,
    passive_tick_one,
)
from firmware_sim.core.guidance import (
    P_X,
    P_Y,
    P_Z,
    REFERENCE_PARAM_SIZE,
    SETPOINT_SIZE,
    reference_one,
    setpoint_at,
)
from firmware_sim.core.lanes import LANES, from_lane, sincos, to_lane
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.sensors import is_noisy, no_noise, sense_one
from firmware_sim.core.smc import MEMORY_SIZE, wrap_angle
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
"""1.0 if |φ|, |θ| < ``UPRIGHT_TILT`` and z > ``UPRIGHT_MIN_HEIGHT`` at every tick, else 0.0.

Derived from the extremes once the ticks are folded (:func:`finish_metrics_one`): a tick
beyond a limit is one that takes ``MT_MAX_TILT`` or ``MT_MIN_HEIGHT`` beyond it."""
MT_MAX_THRUST_TILT = 10
"""max acos(cos φ cos θ) (rad) over all ticks: the thrust axis' angle from the vertical, the
acos of ``MT_MIN_THRUST_COSINE`` (:func:`finish_metrics_one`).

Unlike ``MT_MAX_TILT`` it does not depend on the heading: a vehicle spinning about a tilted
thrust axis (relaxed hover, ``core.relaxed``) sweeps φ and θ through ±tilt at the spin rate."""
MT_THRUST_UPRIGHT = 11
"""1.0 if the thrust axis' tilt < ``UPRIGHT_TILT`` and z > ``UPRIGHT_MIN_HEIGHT`` at every
tick, else 0.0: the fall test of a flight that gives up yaw (derived as ``MT_UPRIGHT``)."""
MT_MIN_THRUST_COSINE = 12
"""min cos φ cos θ over all ticks (``lanes.sincos``' cosines): the cosine of
``MT_MAX_THRUST_TILT``. acos decreases, so the largest tilt is the acos of the smallest
cosine, taken once at the end instead of on every tick (libm's acos was about 5 % of a batch
tick, 2026-12-25)."""
METRIC_SIZE = 13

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
    """(B, METRIC_SIZE) metrics before the first tick: sums zero, minimum height +inf, upright
    (a thrust tilt of 0, whose cosine is 1)."""
    metrics = np.zeros((batch, METRIC_SIZE))
    metrics[:, MT_MIN_HEIGHT] = math.inf
    metrics[:, MT_MIN_THRUST_COSINE] = 1.0
    metrics[:, MT_UPRIGHT] = 1.0
    metrics[:, MT_THRUST_UPRIGHT] = 1.0
    return metrics


@inline_kernel
def _fold_metrics(
    metric: FloatArray,
    m: int,
    m_step: int,
    state: FloatArray,
    s: int,
    s_step: int,
    setpoint: FloatArray,
    p: int,
    p_step: int,
    target: FloatArray,
    a: int,
    a_step: int,
    settled: bool,
) -> None:
    """Fold one tick into one vehicle's metrics: the state at the tick's start against its
    targets (the setpoint, and the attitude targets of the tick's control).

    Each vector is a buffer, the index of its first component and the step between two: a row
    (step 1) or a lane of a block (step ``LANES``), so that the row form and the block's lane
    loop are this one body; the block's loop vectorizes (``core.lanes``), so every update is
    a select, and the settle time's test (``settled``) is the same for the whole block. The
    limits' flags are :func:`finish_metrics_one`'s.
    """
    z = state[s + S_Z * s_step]
    roll = state[s + S_ROLL * s_step]
    pitch = state[s + S_PITCH * s_step]
    target_z = setpoint[p + P_Z * p_step]
    e0 = target_z - z
    e1 = target[a] - roll
    e2 = target[a + a_step] - pitch
    e3 = wrap_angle(target[a + 2 * a_step] - state[s + S_YAW * s_step])
    metric[m + MT_SQUARED_ERROR * m_step] += e0 * e0
    metric[m + (MT_SQUARED_ERROR + 1) * m_step] += e1 * e1
    metric[m + (MT_SQUARED_ERROR + 2) * m_step] += e2 * e2
    metric[m + (MT_SQUARED_ERROR + 3) * m_step] += e3 * e3
    dx = setpoint[p + P_X * p_step] - state[s + S_X * s_step]
    dy = setpoint[p + P_Y * p_step] - state[s + S_Y * s_step]
    distance_sq = dx * dx + dy * dy + e0 * e0  # e0: the height's offset, dz
    squared = metric[m + MT_SQUARED_POSITION_ERROR * m_step]
    metric[m + MT_SQUARED_POSITION_ERROR * m_step] = squared + distance_sq if settled else squared
    largest = metric[m + MT_MAX_POSITION_ERROR * m_step]
    farther = max(largest, math.sqrt(distance_sq))
    metric[m + MT_MAX_POSITION_ERROR * m_step] = farther if settled else largest
    count = metric[m + MT_SETTLED_TICKS * m_step]
    metric[m + MT_SETTLED_TICKS * m_step] = count + 1.0 if settled else count
    tilt = max(abs(roll), abs(pitch))
    metric[m + MT_MAX_TILT * m_step] = max(metric[m + MT_MAX_TILT * m_step], tilt)
    metric[m + MT_MIN_HEIGHT * m_step] = min(metric[m + MT_MIN_HEIGHT * m_step], z)
    cosine = min(max(sincos(roll)[1] * sincos(pitch)[1], -1.0), 1.0)
    smallest = metric[m + MT_MIN_THRUST_COSINE * m_step]
    metric[m + MT_MIN_THRUST_COSINE * m_step] = cosine if cosine < smallest else smallest


@kernel
def update_metrics_one(
    metric: FloatArray,
    time_s: float,
    settle_s: float,
    state: FloatArray,
    setpoint: FloatArray,
    control: FloatArray,
) -> None:
    """Fold one tick into ``metric`` (METRIC_SIZE,): the state at the tick's start against its
    targets. Its flags and thrust tilt are :func:`finish_metrics_one`'s."""
    _fold_metrics(metric, 0, 1, state, 0, 1, setpoint, 0, 1, control, O_ATTITUDE_TARGET, 1,
                  time_s >= settle_s)  # fmt: skip


@kernel
def finish_metrics_one(metric: FloatArray) -> None:
    """Derive from the folded extremes of ``metric`` (METRIC_SIZE,) the largest thrust tilt
    and the two upright flags, as if each tick had set them. Exact: the smallest cosine is
    the largest tilt's, and a tick beyond a limit is one that takes an extreme beyond it.
    Idempotent."""
    metric[MT_MAX_THRUST_TILT] = math.acos(metric[MT_MIN_THRUST_COSINE])
    fell_through = metric[MT_MIN_HEIGHT] <= UPRIGHT_MIN_HEIGHT
    tilted = metric[MT_MAX_TILT] >= UPRIGHT_TILT
    thrust_tilted = metric[MT_MAX_THRUST_TILT] >= UPRIGHT_TILT
    metric[MT_UPRIGHT] = 0.0 if tilted or fell_through else 1.0
    metric[MT_THRUST_UPRIGHT] = 0.0 if thrust_tilted or fell_through else 1.0


@kernel
def _fold_metrics_lanes(block: FloatArray, lanes: int, settled: bool) -> None:
    """:func:`_fold_metrics` of every lane of a flight block (``_FB_*`` slots): the true
    state, the controller's setpoint and attitude targets, the metrics."""
    for lane in range(lanes):
        _fold_metrics(
            block,
            _FB_METRICS * LANES + lane,
            LANES,
            block,
            _FB_TRUTH * LANES + lane,
            LANES,
            block,
            CB_SETPOINT * LANES + lane,
            LANES,
            block,
            (CB_OUTPUT + O_ATTITUDE_TARGET) * LANES + lane,
            LANES,
            settled,
        )


_FB_METRICS = CONTROLLER_SLOTS
"""A flight block is a controller block (``control.CB_*``), then the metrics (METRIC_SIZE),
the reference's parameters (8) and the plant's scratch (``dynamics.PLANT_SCRATCH_SHAPE``),
whose block holds the vehicles' true states across the ticks."""
_FB_REFERENCE = _FB_METRICS + METRIC_SIZE
_FB_PLANT = _FB_REFERENCE + REFERENCE_PARAM_SIZE
_FB_TRUTH = _FB_PLANT + PLANT_STATE_SLOT
"""The true state at the tick's start (12): the plant block's."""
FLIGHT_BLOCK_SIZE = _FB_PLANT * LANES + PLANT_SCRATCH_SHAPE[0]


@kernel
def _copy_lanes(block: FloatArray, source: int, target: int, count: int, lanes: int) -> None:
    """``count`` slots of every lane from slot ``source`` on to slot ``target`` on."""
    for component in range(count):
        for lane in range(lanes):
            block[(target + component) * LANES + lane] = block[(source + component) * LANES + lane]


@kernel
def _reference_lanes(block: FloatArray, lanes: int, kind: int, time_s: float) -> None:
    """Every lane's setpoint of reference ``kind`` at ``time_s`` (``guidance.setpoint_at``)
    from its parameters into the controller's setpoint slots of a flight block."""
    for lane in range(lanes):
        setpoint = setpoint_at(
            kind,
            block[_FB_REFERENCE * LANES + lane],
            block[(_FB_REFERENCE + 1) * LANES + lane],
            block[(_FB_REFERENCE + 2) * LANES + lane],
            block[(_FB_REFERENCE + 3) * LANES + lane],
            block[(_FB_REFERENCE + 4) * LANES + lane],
            block[(_FB_REFERENCE + 5) * LANES + lane],
            block[(_FB_REFERENCE + 6) * LANES + lane],
            block[(_FB_REFERENCE + 7) * LANES + lane],
            time_s,
        )
        # Written out: a tuple indexed by a loop's counter keeps the loop scalar.
        block[(CB_SETPOINT + 0) * LANES + lane] = setpoint[0]
        block[(CB_SETPOINT + 1) * LANES + lane] = setpoint[1]
        block[(CB_SETPOINT + 2) * LANES + lane] = setpoint[2]
        block[(CB_SETPOINT + 3) * LANES + lane] = setpoint[3]
        block[(CB_SETPOINT + 4) * LANES + lane] = setpoint[4]
        block[(CB_SETPOINT + 5) * LANES + lane] = setpoint[5]
        block[(CB_SETPOINT + 6) * LANES + lane] = setpoint[6]
        block[(CB_SETPOINT + 7) * LANES + lane] = setpoint[7]
        block[(CB_SETPOINT + 8) * LANES + lane] = setpoint[8]
        block[(CB_SETPOINT + 9) * LANES + lane] = setpoint[9]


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
    state_delay_ticks: IntArray,
    command_delay_ticks: IntArray,
    fault_gains: FloatArray | None = None,
    ftc_configs: FloatArray | None = None,
    sensor_noise: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Fly B vehicles for ``ticks`` control ticks at ``loop_rate_hz``.

    initial_states (B, 12), gains (B, 36), faults (B, 45), reference_params (B, 8); the plant
    takes ``substeps`` RK4 steps per tick (its rate is loop_rate_hz·substeps). Vehicle b's
    controller sees the state ``state_delay_ticks[b]`` ticks late and its plant gets each
    command ``command_delay_ticks[b]`` ticks late (both (B,), 0 for none; ``core.delay``).
    ``fault_gains`` (B, 36) is the set mode ``bank`` switches to after a detection (default:
    ``gains``), ``ftc_configs`` (B, FTC_CONFIG_SIZE) each vehicle's ``ftc.ftc_config``
    (default: passive without the estimator, whose outputs this does not return; its loop
    delay is set here to the vehicle's two delays), ``sensor_noise`` (B, SENSOR_NOISE_SIZE)
    each vehicle's ``sensors.sensor_noise`` (default: none). Metrics and records describe the
    plant's true state. Returns the final states (B, 12), metrics (B, METRIC_SIZE) and records
    (B, ceil(ticks/record_every), 72), the last empty when ``record_every`` is 0.
    :func:`simulate_ftc` also returns the FTC outputs.
    """
    if ftc_configs is None:
        ftc_configs = np.tile(ftc_config(estimate=False), (initial_states.shape[0], 1))
    states, metrics, records, _ = simulate_ftc(
        initial_states,
        gains,
        model,
        faults,
        reference_kind,
        reference_params,
        loop_rate_hz,
        substeps,
        ticks,
        settle_s,
        record_every,
        state_delay_ticks,
        command_delay_ticks,
        fault_gains,
        ftc_configs,
        sensor_noise,
    )
    return states, metrics, records


def simulate_ftc(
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
    state_delay_ticks: IntArray,
    command_delay_ticks: IntArray,
    fault_gains: FloatArray | None = None,
    ftc_configs: FloatArray | None = None,
    sensor_noise: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`simulate`, also returning each recorded tick's FTC output
    (B, ceil(ticks/record_every), FTC_OUTPUT_SIZE) (``ftc.FO_*`` slots)."""
    batch = initial_states.shape[0]
    if fault_gains is None:
        fault_gains = gains
    if ftc_configs is None:
        ftc_configs = np.tile(ftc_config(), (batch, 1))
    if sensor_noise is None:
        sensor_noise = no_noise(batch)
    return _simulate_kernel(
        initial_states,
        np.ascontiguousarray(gains, dtype=np.float64),
        model,
        faults,
        reference_kind,
        reference_params,
        float(loop_rate_hz),
        substeps,
        ticks,
        settle_s,
        record_every,
        state_delay_ticks,
        command_delay_ticks,
        np.ascontiguousarray(fault_gains, dtype=np.float64),
        np.ascontiguousarray(ftc_configs, dtype=np.float64),
        np.ascontiguousarray(sensor_noise, dtype=np.float64),
        new_metrics(batch),
        block_width(batch),
    )


def block_width(batch: int) -> int:
    """Vehicles a block of a batch of ``batch`` flies: ``LANES``, but no more than makes as many
    blocks as the cores' threads, so that a small batch still uses them all (a batch of 16 in
    one block left a core idle: 354-398 ns a vehicle-tick against 180-196 in two blocks of
    eight, 2026-12-25). A vehicle's result is the same in a block of any width."""
    threads = thread_count()
    return min(LANES, max(1, (batch + threads - 1) // threads))


@parallel_kernel
def _simulate_kernel(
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
    state_delay_ticks: IntArray,
    command_delay_ticks: IntArray,
    fault_gains: FloatArray,
    ftc_configs: FloatArray,
    sensor_noise: FloatArray,
    metrics: FloatArray,
    width: int,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The compiled body of :func:`simulate_ftc`: each block's memories and scratch, then
    :func:`_fly_block`, blocks of ``width`` vehicles spread over the cores; ``metrics``
    (B, METRIC_SIZE), from :func:`new_metrics`, is folded into in place and returned."""
    batch = initial_states.shape[0]
    rows = (ticks + record_every - 1) // record_every if record_every > 0 else 0
    states = initial_states.copy()
    records = np.zeros((batch, rows, RECORD_SIZE))
    ftc_records = np.zeros((batch, rows, FTC_OUTPUT_SIZE))
    for block in prange((batch + width - 1) // width):
        first = block * width
        last = min(first + width, batch)
        lanes = last - first
        block_ftc_configs = ftc_configs[first:last].copy()
        state_rows = 1
        command_rows = 1
        noisy = np.empty(lanes, dtype=np.bool_)
        for lane in range(lanes):
            vehicle = first + lane
            noisy[lane] = is_noisy(sensor_noise[vehicle])
            # The estimator pairs states with the commands that drove them across the delays.
            block_ftc_configs[lane, FC_LOOP_DELAY_TICKS] = (
                state_delay_ticks[vehicle] + command_delay_ticks[vehicle]
            )
            state_rows = max(state_rows, line_rows(state_delay_ticks[vehicle]))
            command_rows = max(command_rows, line_rows(command_delay_ticks[vehicle]))
        _fly_block(
            states[first:last],
            gains[first:last],
            model,
            faults[first:last],
            reference_kind,
            reference_params[first:last],
            loop_rate_hz,
            substeps,
            ticks,
            settle_s,
            record_every,
            state_delay_ticks[first:last],
            command_delay_ticks[first:last],
            fault_gains[first:last],
            block_ftc_configs,
            sensor_noise[first:last],
            noisy,
            metrics[first:last],
            records[first:last],
            ftc_records[first:last],
            np.zeros((lanes, MEMORY_SIZE)),
            np.zeros((lanes, FTC_MEMORY_SIZE)),
            np.zeros((lanes, FTC_SCRATCH_SHAPE[0], FTC_SCRATCH_SHAPE[1])),
            np.empty((lanes, state_rows, STATE_SIZE)),
            np.zeros((lanes, command_rows, MOTOR_COUNT)),
            np.empty((lanes, _FLY_VECTORS, _FLY_VECTOR_WIDTH)),
            np.zeros((lanes, PLANT_OUTPUT_SIZE)),
            np.zeros((lanes, MOTOR_COUNT)),
            np.zeros(lanes, dtype=np.int64),
            np.zeros(FLIGHT_BLOCK_SIZE),
        )
    for vehicle in range(batch):
        finish_metrics_one(metrics[vehicle])
    return states, metrics, records, ftc_records


_FLY_VECTORS = 7
"""Rows of :func:`_fly_block`'s vector scratch per lane, one per vector it keeps between ticks."""
_FLY_VECTOR_WIDTH = max(
    FTC_OUTPUT_SIZE, SETPOINT_SIZE, CONTROL_OUTPUT_SIZE, ACTIVE_SIZE, STATE_SIZE
)


@kernel
def _fly_block(
    states: FloatArray,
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
    state_delays: IntArray,
    command_delays: IntArray,
    fault_gains: FloatArray,
    ftc_configs: FloatArray,
    sensor_noise: FloatArray,
    noisy: BoolArray,
    metrics: FloatArray,
    records: FloatArray,
    ftc_records: FloatArray,
    memories: FloatArray,
    ftc_memories: FloatArray,
    ftc_scratches: FloatArray,
    state_lines: FloatArray,
    command_lines: FloatArray,
    vectors: FloatArray,
    plant_outputs: FloatArray,
    commands: FloatArray,
    steps: IntArray,
    block: FloatArray,
) -> None:
    """The whole flight of one block of up to ``LANES`` vehicles (``core.lanes``), in place:
    ``states`` (n, 12), whether each vehicle's sensors are ``noisy`` (n,), each vehicle's
    ``metrics`` row (of :func:`new_metrics`), its
    ``records`` and ``ftc_records`` rows, from zeroed memories and the scratch the driver made
    (one row per vehicle; the delay lines as long as the block's longest).

    Each tick flies the block's controllers and folds its metrics side by side in ``block``
    (``FLIGHT_BLOCK_SIZE``, zeros; ``_FB_*`` slots) when no vehicle runs the estimator, else
    each vehicle's tick in turn; then the block's plant in one call
    (``dynamics.plant_tick_lanes``), which integrates the vehicles side by side. A kernel of
    its own, without numba's runtime (``core._jit``), so that the array variables its ticks
    rebind and the rows it records into cost no reference counts: in the parallel driver,
    which needs the runtime to allocate, they did (B = 4096 gained about 10 %, 2026-12-25).
    """
    lanes = states.shape[0]
    dt = 1.0 / loop_rate_hz
    sim_rate_hz = loop_rate_hz * substeps
    for lane in range(lanes):
        for i in range(MOTOR_COUNT):
            vectors[lane, 6, i] = 1.0  # healthy: the passive controller's rotors
        # The lines' initial fill: at rest before t = 0, motors stopped (``core.delay``).
        for row in range(state_lines.shape[1]):
            for i in range(STATE_SIZE):
                state_lines[lane, row, i] = states[lane, i]
        # A vehicle without the estimator flies passive_tick_one on every tick, and the "no
        # estimate" fill of its FTC output, made once, serves throughout (ftc_tick_one would
        # make it on every tick: the same values).
        no_estimate_one(vectors[lane, 0, 0:FTC_OUTPUT_SIZE])
    # A block of vehicles that all fly without the estimator flies their controllers side by
    # side (``control.controller_tick_lanes``), each its gains, healthy rotors and memory in
    # the controller's block; a block with any other flies each vehicle's tick in turn.
    in_lanes = True
    for lane in range(lanes):
        in_lanes = in_lanes and ftc_configs[lane, FC_ESTIMATE] == 0.0
    if in_lanes:
        for lane in range(lanes):
            to_lane(gains[lane], block, CB_GAINS, lane)
            to_lane(vectors[lane, 6, 0:MOTOR_COUNT], block, CB_EFFECTIVENESS, lane)
            to_lane(memories[lane], block, CB_MEMORY, lane)
            to_lane(metrics[lane], block, _FB_METRICS, lane)
            to_lane(reference_params[lane], block, _FB_REFERENCE, lane)
            to_lane(states[lane], block, _FB_TRUTH, lane)
    # The plant's scratch (``dynamics.PLANT_SCRATCH_SHAPE``), for either path.
    plant_scratch = block[_FB_PLANT * LANES :]
    plant_block = plant_scratch[0:PLANT_BLOCK_SIZE]
    plant_effectiveness = plant_scratch[PLANT_BLOCK_SIZE:]
    for tick in range(ticks):
        time_s = tick / loop_rate_hz  # as the firmware: tick · whole µs / 10⁶, rounded once
        if in_lanes:
            _reference_lanes(block, lanes, reference_kind, time_s)
            # The true state, which the controller sees but where a vehicle has sensors or a
            # delay (their rows below).
            _copy_lanes(block, _FB_TRUTH, CB_STATE, STATE_SIZE, lanes)
        for lane in range(lanes):
            if in_lanes and not (noisy[lane] or state_delays[lane] > 0):
                continue
            state = states[lane]
            if in_lanes:  # the row the sensors and the line read
                from_lane(block, _FB_TRUTH, lane, state)
            ftc_output = vectors[lane, 0, 0:FTC_OUTPUT_SIZE]
            setpoint = vectors[lane, 1, 0:SETPOINT_SIZE]
            control = vectors[lane, 2, 0:CONTROL_OUTPUT_SIZE]
            measured_state = vectors[lane, 4, 0:STATE_SIZE]
            seen_state = vectors[lane, 5, 0:STATE_SIZE]
            healthy = vectors[lane, 6, 0:MOTOR_COUNT]
            if not in_lanes:
                reference_one(reference_kind, reference_params[lane], time_s, setpoint)
            # Without noise the measurement is the state itself.
            if noisy[lane]:
                sense_one(sensor_noise[lane], tick, state, measured_state)
            else:
                measured_state = state
            # No delay is the identity: the lines' copies are skipped (51 ns of a 581 ns tick).
            seen = measured_state
            if state_delays[lane] > 0:
                delay_one(state_lines[lane], state_delays[lane], tick, measured_state, seen_state)
                seen = seen_state
            if in_lanes:
                to_lane(seen, block, CB_STATE, lane)
            elif ftc_configs[lane, FC_ESTIMATE] == 0.0:
                passive_tick_one(seen, setpoint, gains[lane], model, dt, memories[lane], control,
                                 healthy, ftc_scratches[lane])  # fmt: skip
            else:
                ftc_tick_one(
                    seen,
                    setpoint,
                    gains[lane],
                    fault_gains[lane],
                    ftc_configs[lane],
                    model,
                    dt,
                    time_s,
                    memories[lane],
                    ftc_memories[lane],
                    control,
                    ftc_output,
                    ftc_scratches[lane],
                )
        if in_lanes:
            controller_tick_lanes(block[0:CONTROLLER_BLOCK_SIZE], lanes, model, dt)
            _fold_metrics_lanes(block, lanes, time_s >= settle_s)
        for lane in range(lanes):
            state = states[lane]
            ftc_output = vectors[lane, 0, 0:FTC_OUTPUT_SIZE]
            setpoint = vectors[lane, 1, 0:SETPOINT_SIZE]
            control = vectors[lane, 2, 0:CONTROL_OUTPUT_SIZE]
            active = vectors[lane, 3, 0:ACTIVE_SIZE]
            recording = record_every > 0 and tick % record_every == 0
            if in_lanes and recording:
                from_lane(block, CB_OUTPUT, lane, control)
                from_lane(block, CB_SETPOINT, lane, setpoint)
                from_lane(block, _FB_TRUTH, lane, state)
            elif in_lanes:  # what the command reads
                from_lane(block, CB_OUTPUT + O_MOTOR, lane, control[O_MOTOR:MOTOR_COUNT])
            applied = control[0:MOTOR_COUNT]
            if command_delays[lane] > 0:
                delay_one(command_lines[lane], command_delays[lane], tick, applied, commands[lane])
            else:
                for i in range(MOTOR_COUNT):
                    commands[lane, i] = applied[i]
            # Metrics and record describe the tick's start: state, targets, fresh command.
            if not in_lanes:
                update_metrics_one(metrics[lane], time_s, settle_s, state, setpoint, control)
            if recording:
                active_faults_one(faults[lane], time_s, active)
                row = tick // record_every
                fill_record_one(records[lane, row], time_s, state, setpoint, control,
                                plant_outputs[lane], active)  # fmt: skip
                for i in range(FTC_OUTPUT_SIZE):
                    ftc_records[lane, row, i] = ftc_output[i]
        if in_lanes:
            plant_steps_lanes(plant_block, lanes, commands, faults, model, steps, sim_rate_hz,
                              substeps, plant_outputs, plant_effectiveness)  # fmt: skip
        else:
            plant_tick_lanes(
                states, commands, faults, model, steps, sim_rate_hz, substeps, plant_outputs,
                plant_scratch,
            )  # fmt: skip
    if in_lanes:
        for lane in range(lanes):
            from_lane(block, _FB_METRICS, lane, metrics[lane])
            from_lane(block, _FB_TRUTH, lane, states[lane])
