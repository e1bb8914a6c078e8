"""The vehicle state: position, velocity, attitude and attitude rates, batch-first.

The integrator needs one flat vector per vehicle, so :class:`VehicleState` stores a (B, 12)
array and hands out named views of it; the ``S_*`` constants name the slots for the kernels.
Frame: the paper's world frame, z up (eqs 1-6). Attitude is roll φ, pitch θ, yaw ψ, and the
rates are the Euler-angle derivatives the paper's model integrates (not body rates).

Must not import: anything of the project outside ``firmware_sim.core``.
"""

from dataclasses import dataclass

import numpy as np

from firmware_sim.core.arrays import FloatArray

S_X, S_Y, S_Z = 0, 1, 2
S_VX, S_VY, S_VZ = 3, 4, 5
S_ROLL, S_PITCH, S_YAW = 6, 7, 8
S_ROLL_RATE, S_PITCH_RATE, S_YAW_RATE = 9, 10, 11
STATE_SIZE = 12


@dataclass(frozen=True)
class VehicleState:
    """States of B vehicles; ``vector`` is (B, 12) float64 and the properties are views of it."""

    vector: FloatArray

    def __post_init__(self) -> None:
        if self.vector.ndim != 2 or self.vector.shape[1] != STATE_SIZE:
            raise ValueError(f"state vector must be (B, {STATE_SIZE}), got {self.vector.shape}")

    @classmethod
    def at_rest(
        cls,
        position: FloatArray | tuple[float, float, float],
        yaw: float = 0.0,
        batch: int = 1,
    ) -> "VehicleState":
        """B vehicles at rest, level, at ``position`` (m, world z up) with heading ``yaw``."""
        vector = np.zeros((batch, STATE_SIZE))
        vector[:, S_X : S_Z + 1] = np.asarray(position, dtype=np.float64)
        vector[:, S_YAW] = yaw
        return cls(vector)

    @property
    def batch(self) -> int:
        """B, the number of vehicles."""
        return int(self.vector.shape[0])

    @property
    def position(self) -> FloatArray:
        """(B, 3) m: x, y, z in the world frame, z up."""
        return self.vector[:, S_X : S_Z + 1]

    @property
    def velocity(self) -> FloatArray:
        """(B, 3) m/s: ẋ, ẏ, ż in the world frame, z up."""
        return self.vector[:, S_VX : S_VZ + 1]

    @property
    def attitude(self) -> FloatArray:
        """(B, 3) rad: roll φ, pitch θ, yaw ψ."""
        return self.vector[:, S_ROLL : S_YAW + 1]

    @property
    def attitude_rate(self) -> FloatArray:
        """(B, 3) rad/s: φ̇, θ̇, ψ̇ (Euler-angle rates, as the model of eqs 4-6 uses)."""
        return self.vector[:, S_ROLL_RATE : S_YAW_RATE + 1]
