"""The physical truth of a world of N vehicles: their states, fault schedules and sub-step
counters, integrated together.

No I/O: ``server`` feeds it motor commands and fault schedules from zenoh and publishes what it
returns. Each advance is ONE call of the core's batch kernel ``plant_tick`` for all N vehicles,
the same code batch simulation runs; a vehicle's row depends on its own command, faults and
sub-step count only, so a world of N gives each vehicle the run a world of 1 gives it, bit for
bit. Each vehicle has its own sub-step count (``steps``), since vehicles join and reset at
different times. The single-vehicle plant is the world with N = 1.

Must not import: ``firmware_sim.autopilot``.
"""

import threading
from collections.abc import Sequence

import numpy as np

from firmware_sim.core.arrays import FloatArray, IntArray
from firmware_sim.core.dynamics import PLANT_OUTPUT_SIZE, PLANT_SCRATCH_SHAPE, plant_tick
from firmware_sim.core.faults import ACTIVE_SIZE, active_faults_one, no_faults
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.model import QuadrotorModel
from firmware_sim.core.state import VehicleState

Position = tuple[float, float, float]


class PlantWorld:
    """States (N, 12), faults (N, 18), sub-step counts (N,) and outputs (N, 9) of N vehicles.

    Fault schedules arrive on other threads (zenoh queries). The (N, 18) array in force is
    never written after it is set: a new schedule of one vehicle is a fresh copy with that row
    replaced, swapped in one step, so the integrator reads neither torn nor locked; it is read
    once per advance, so a schedule takes effect whole, at a sub-step boundary. Writers of
    schedules take a lock among themselves, so that two vehicles' schedules set at once both
    land. Everything else (advance, reset) is the caller's to serialise.
    """

    def __init__(
        self,
        model: QuadrotorModel,
        sim_rate_hz: int,
        initial_positions: Sequence[Position],
        initial_yaw: float = 0.0,
    ) -> None:
        if not initial_positions:
            raise ValueError("a plant world needs at least one vehicle")
        self.model = model
        self.model_vector = model.to_vector()
        self.sim_rate_hz = sim_rate_hz
        self._sim_rate = float(sim_rate_hz)
        self.count = len(initial_positions)
        self.initial = np.concatenate(
            [VehicleState.at_rest(position, initial_yaw).vector for position in initial_positions]
        )
        """(N, 12) each vehicle at rest at its initial pose."""
        self.states = self.initial.copy()
        self.steps: IntArray = np.zeros(self.count, dtype=np.int64)
        """(N,) sub-steps since each vehicle's t = 0."""
        self.outputs = np.zeros((self.count, PLANT_OUTPUT_SIZE))
        """(N, 9) each vehicle's plant output of its last sub-step (written in place)."""
        self._faults = no_faults(self.count)
        self._faults_lock = threading.Lock()
        self._active = np.zeros(ACTIVE_SIZE)
        self._scratch = np.empty(PLANT_SCRATCH_SHAPE)
        self._warm_up()

    def _warm_up(self) -> None:
        """Run every kernel once now: on a cold compile cache that takes seconds, which must
        happen before the plant answers anyone, not inside the first lockstep tick."""
        self.advance(np.zeros((self.count, MOTOR_COUNT)), 1)
        self.active_faults(0)
        for row in range(self.count):
            self.reset(row)

    def reset(self, row: int) -> None:
        """Vehicle ``row`` back to rest at its initial pose, time zero; its fault schedule is
        kept; the other vehicles are untouched."""
        self.states[row] = self.initial[row]
        self.steps[row] = 0
        self.outputs[row] = 0.0

    def set_faults(self, row: int, faults: FloatArray) -> None:
        """Replace vehicle ``row``'s fault schedule (18,) (start times in simulated seconds)."""
        with self._faults_lock:
            # A copy of its own, swapped in one step: the integrator sees the old or the new
            # whole. (Not flagged read-only: numba would compile the kernels again for
            # read-only arrays.)
            replaced = self._faults.copy()
            replaced[row] = faults
            self._faults = replaced

    def faults(self, row: int) -> FloatArray:
        """A copy of vehicle ``row``'s fault schedule in force (18,)."""
        copy: FloatArray = self._faults[row].copy()
        return copy

    def advance(self, motor_commands: FloatArray, substeps: int) -> None:
        """Integrate every vehicle ``substeps`` RK4 steps under its motor command, rows of
        ``motor_commands`` (N, 4) rad/s: one batch call of the core, which advances the
        states, sub-step counts and outputs in place."""
        plant_tick(
            self.states,
            motor_commands,
            self._faults,
            self.model_vector,
            self.steps,
            self._sim_rate,
            substeps,
            self.outputs,
            self._scratch,
        )

    def time_us(self, row: int) -> int:
        """Simulated time of vehicle ``row``'s current state, µs (rounded to the nearest µs)."""
        step = int(self.steps[row])
        return (step * 1_000_000 + self.sim_rate_hz // 2) // self.sim_rate_hz

    def active_faults(self, row: int) -> FloatArray:
        """(9,) magnitudes in force now on vehicle ``row``: speed loss (4), thrust loss (4),
        supply drop (a buffer reused by the next call)."""
        active_faults_one(self._faults[row], int(self.steps[row]) / self._sim_rate, self._active)
        return self._active
