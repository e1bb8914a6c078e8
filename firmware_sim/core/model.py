"""Physical constants of the AscTec Pelican of the paper (Table 1) and the limits of section 2.1.

The model is a frozen dataclass for people and a flat float64 vector for the compiled kernels;
the ``M_*`` constants name the vector's slots, and :meth:`QuadrotorModel.to_vector` is the only
place that fills it.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

from dataclasses import asdict, dataclass

import numpy as np

from firmware_sim.core.arrays import FloatArray

M_MASS = 0
M_GRAVITY = 1
M_INERTIA_X = 2
M_INERTIA_Y = 3
M_INERTIA_Z = 4
M_ROTOR_INERTIA = 5
M_ARM_LENGTH = 6
M_THRUST_FACTOR = 7
M_DRAG_FACTOR = 8
M_DRAG_X = 9
M_DRAG_Y = 10
M_DRAG_Z = 11
M_ANG_DRAG_X = 12
M_ANG_DRAG_Y = 13
M_ANG_DRAG_Z = 14
M_SPEED_MIN = 15
M_SPEED_MAX = 16
M_THRUST_MAX = 17
M_GROUND = 18
MODEL_SIZE = 19


@dataclass(frozen=True)
class QuadrotorModel:
    """Table 1 of the paper plus the bounds of section 2.1. SI units throughout."""

    mass: float = 1.0
    """m, kg."""
    gravity: float = 9.8
    """g, m/s² (the paper's value, not 9.80665)."""
    inertia_x: float = 8.1e-3
    """I_x, kg·m²."""
    inertia_y: float = 8.1e-3
    """I_y, kg·m²."""
    inertia_z: float = 14.2e-3
    """I_z, kg·m²."""
    rotor_inertia: float = 104e-6
    """I_rotor, kg·m²; multiplies the rotor imbalance γ in eqs (4)-(5)."""
    arm_length: float = 0.24
    """l, m: centre to each propeller."""
    thrust_factor: float = 54.2e-6
    """b, N·s²: thrust of one rotor is b·Ω²."""
    drag_factor: float = 1.1e-6
    """d, N·m·s²: reaction torque of one rotor is d·Ω² (Table 1 prints the unit as m·s²)."""
    drag_x: float = 5.5670e-4
    """K_ftx, N·s/m: translational drag, eq. (1)."""
    drag_y: float = 5.5670e-4
    """K_fty, N·s/m, eq. (2)."""
    drag_z: float = 6.3540e-4
    """K_ftz, N·s/m, eq. (3)."""
    angular_drag_x: float = 5.5670e-4
    """K_fax, N·m·s²/rad², eq. (4)."""
    angular_drag_y: float = 5.5670e-4
    """K_fay, eq. (5)."""
    angular_drag_z: float = 6.3540e-4
    """K_faz, eq. (6)."""
    motor_speed_min: float = 125.0
    """Ω_min, rad/s: 1200 rpm, measured on the testbed."""
    motor_speed_max: float = 523.0
    """Ω_max, rad/s: 5000 rpm."""
    max_collective_thrust: float = 15.7
    """N: the manufacturer's bound, applied to the thrust the rotors deliver."""
    ground: bool = True
    """Whether the world has a ground plane at z = 0 that the vehicle rests on."""

    def to_vector(self) -> FloatArray:
        """The flat vector the kernels read, slots named by the ``M_*`` constants."""
        vector = np.empty(MODEL_SIZE)
        vector[M_MASS] = self.mass
        vector[M_GRAVITY] = self.gravity
        vector[M_INERTIA_X] = self.inertia_x
        vector[M_INERTIA_Y] = self.inertia_y
        vector[M_INERTIA_Z] = self.inertia_z
        vector[M_ROTOR_INERTIA] = self.rotor_inertia
        vector[M_ARM_LENGTH] = self.arm_length
        vector[M_THRUST_FACTOR] = self.thrust_factor
        vector[M_DRAG_FACTOR] = self.drag_factor
        vector[M_DRAG_X] = self.drag_x
        vector[M_DRAG_Y] = self.drag_y
        vector[M_DRAG_Z] = self.drag_z
        vector[M_ANG_DRAG_X] = self.angular_drag_x
        vector[M_ANG_DRAG_Y] = self.angular_drag_y
        vector[M_ANG_DRAG_Z] = self.angular_drag_z
        vector[M_SPEED_MIN] = self.motor_speed_min
        vector[M_SPEED_MAX] = self.motor_speed_max
        vector[M_THRUST_MAX] = self.max_collective_thrust
        vector[M_GROUND] = 1.0 if self.ground else 0.0
        return vector

    def hover_motor_speed(self) -> float:
        """Ω at which four healthy rotors carry m·g, rad/s (about 212.6 for Table 1)."""
        return float(np.sqrt(self.mass * self.gravity / (4.0 * self.thrust_factor)))

    def as_dict(self) -> dict[str, float | bool]:
        """Field name to value, for headers of run files and reports."""
        return asdict(self)


PELICAN = QuadrotorModel()
"""The paper's vehicle."""
