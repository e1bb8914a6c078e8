"""One vehicle's physical truth: its state, its fault schedule and its sub-step counter.

No I/O: ``server`` feeds it motor commands and fault schedules from zenoh and publishes what it
returns. Each advance is one call of the core's ``plant_tick_one`` kernel, the same code batch
simulation runs.

Must not import: ``firmware_sim.autopilot``.
"""

import numpy as np

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.dynamics import PLANT_OUTPUT_SIZE, plant_tick_one
from firmware_sim.core.faults import ACTIVE_SIZE, active_faults_one, fault_vector
from firmware_sim.core.model import QuadrotorModel
from firmware_sim.core.state import STATE_SIZE, VehicleState


class PlantSimulator:
    """State (12,), faults (18,) and time of one simulated quadrotor.

    Fault schedules arrive on another thread (a zenoh query). Each is a fresh array that is
    never written after it is set, and the attribute holding it is swapped in one step, so a
    reader needs neither lock nor copy; it is read once per advance: a schedule takes effect
    whole, at a sub-step boundary.
    """

    def __init__(
        self,
        model: QuadrotorModel,
        sim_rate_hz: int,
        initial_position: tuple[float, float, float],
        initial_yaw: float = 0.0,
    ) -> None:
        self.model = model
        self.model_vector = model.to_vector()
        self.sim_rate_hz = sim_rate_hz
        self.initial = VehicleState.at_rest(initial_position, initial_yaw).vector[0].copy()
        self.state = self.initial.copy()
        self.step = 0
        self.output = np.zeros(PLANT_OUTPUT_SIZE)
        self._faults = fault_vector([])
        self._scratch = np.empty((8, STATE_SIZE))
        self._active = np.zeros(ACTIVE_SIZE)
        self._warm_up()

    def _warm_up(self) -> None:
        """Run every kernel once now: on a cold compile cache that takes seconds, which must
        happen before the plant answers anyone, not inside the first lockstep tick."""
        self.advance(np.zeros(4), 1)
        self.active_faults()
        self.reset()

    def reset(self) -> None:
        """Back to rest at the initial pose, time zero; the fault schedule is kept."""
        self.state[:] = self.initial
        self.step = 0
        self.output[:] = 0.0

    def set_faults(self, faults: FloatArray) -> None:
        """Replace the fault schedule (18,) (start times in simulated seconds)."""
        # A copy of its own, swapped in one step: readers see the old or the new whole. (Not
        # flagged read-only: numba would compile the kernels again for read-only arrays.)
        self._faults = faults.copy()

    def faults(self) -> FloatArray:
        """A copy of the fault schedule in force."""
        return self._faults.copy()

    def advance(self, motor_command: FloatArray, substeps: int) -> None:
        """Integrate ``substeps`` RK4 steps under ``motor_command`` (4,) rad/s."""
        plant_tick_one(
            self.state,
            motor_command,
            self._faults,
            self.model_vector,
            self.step,
            float(self.sim_rate_hz),
            substeps,
            self._scratch,
            self.output,
        )
        self.step += substeps

    @property
    def time_us(self) -> int:
        """Simulated time of the current state, µs (rounded to the nearest µs)."""
        return (self.step * 1_000_000 + self.sim_rate_hz // 2) // self.sim_rate_hz

    def active_faults(self) -> FloatArray:
        """(9,) magnitudes in force now: speed loss (4), thrust loss (4), supply drop."""
        active_faults_one(self._faults, self.step / self.sim_rate_hz, self._active)
        return self._active
