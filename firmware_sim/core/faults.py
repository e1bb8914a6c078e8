"""Motor faults, applied by the plant and never seen by the controllers (they are passive).

Three fault models, each with a magnitude f in [0, 1] and a start time in simulated seconds:

- **speed loss** of motor i: Ω_i ← (1 − f)·Ω_i, so its thrust b·Ω² and reaction torque d·Ω²
  fall with (1 − f)². This is the paper's "partial loss of speed" (section 5.3): thrust is
  halved at f = 1 − 1/√2 ≈ 0.293.
- **thrust loss** of motor i: eq. (9)'s loss of effectiveness, thrust and reaction torque of
  that rotor scaled by (1 − f) at unchanged speed (a damaged propeller).
- **supply drop**: every motor's speed scaled by (1 − f), the paper's "partial loss in voltage
  supply affecting all the motors at once".

The rotor imbalance γ of eqs (4)-(5) is computed from the speeds the rotors actually turn at.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math
import re
from dataclasses import dataclass

import numpy as np

from firmware_sim.core._jit import kernel
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.mixer import MOTOR_COUNT

F_SPEED_LOSS = 0
F_SPEED_START = 4
F_THRUST_LOSS = 8
F_THRUST_START = 12
F_SUPPLY_DROP = 16
F_SUPPLY_START = 17
FAULT_SIZE = 18

ACTIVE_SIZE = 9
"""Active-fault record: speed loss (4), thrust loss (4), supply drop (1)."""

FAULT_KINDS = ("speed", "thrust", "supply")

NEVER = math.inf
"""Start time of a fault that is not scheduled."""


@kernel
def faulted_speeds_one(
    command: FloatArray,
    faults: FloatArray,
    time_s: float,
    speed_out: FloatArray,
    effectiveness_out: FloatArray,
) -> None:
    """Speeds (4,) the rotors turn at and their thrust effectiveness (4,) at ``time_s``."""
    supply = 1.0
    if time_s >= faults[F_SUPPLY_START]:
        supply = 1.0 - faults[F_SUPPLY_DROP]
    for i in range(MOTOR_COUNT):
        scale = supply
        if time_s >= faults[F_SPEED_START + i]:
            scale *= 1.0 - faults[F_SPEED_LOSS + i]
        speed_out[i] = scale * command[i]
        effectiveness_out[i] = 1.0
        if time_s >= faults[F_THRUST_START + i]:
            effectiveness_out[i] = 1.0 - faults[F_THRUST_LOSS + i]


@kernel
def active_faults_one(faults: FloatArray, time_s: float, active_out: FloatArray) -> None:
    """Magnitudes in force at ``time_s``: speed loss (4), thrust loss (4), supply drop (1)."""
    for i in range(MOTOR_COUNT):
        active_out[i] = faults[F_SPEED_LOSS + i] if time_s >= faults[F_SPEED_START + i] else 0.0
        active_out[MOTOR_COUNT + i] = (
            faults[F_THRUST_LOSS + i] if time_s >= faults[F_THRUST_START + i] else 0.0
        )
    active_out[2 * MOTOR_COUNT] = faults[F_SUPPLY_DROP] if time_s >= faults[F_SUPPLY_START] else 0.0


@dataclass(frozen=True)
class FaultSpec:
    """One scheduled fault: which motors (1-based), which model, magnitude, start time."""

    motors: tuple[int, ...]
    """Motors 1..4 it hits; the supply drop always hits all four."""
    kind: str
    """``speed``, ``thrust`` or ``supply``."""
    magnitude: float
    """f in [0, 1]: 0 is healthy, 1 is total loss."""
    start_s: float = 0.0
    """Simulated seconds at which it begins."""

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"fault kind {self.kind!r} is not one of {', '.join(FAULT_KINDS)}")
        if not (math.isfinite(self.magnitude) and 0.0 <= self.magnitude <= 1.0):
            raise ConfigError(f"fault magnitude {self.magnitude!r} is outside [0, 1]")
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise ConfigError(f"fault start time {self.start_s!r} s must be finite and >= 0")
        for motor in self.motors:
            if motor not in range(1, MOTOR_COUNT + 1):
                raise ConfigError(f"motor {motor} is not one of 1..{MOTOR_COUNT}")


def parse_fault(text: str) -> FaultSpec:
    """Parse ``motor2:speed:0.54@20``, ``all:thrust:0.3``, ``supply:0.55@40``.

    The target is ``motor1``..``motor4`` or ``all`` (a supply drop takes none); the kind
    ``speed``, ``thrust`` or ``supply``; the magnitude in [0, 1]; ``@T`` the start in simulated
    seconds (default 0). ConfigError names the part that is wrong.
    """
    body, _, start_text = text.strip().partition("@")
    parts = body.split(":")
    if len(parts) == 2 and parts[0] == "supply":
        target, kind, magnitude_text = "all", "supply", parts[1]
    elif len(parts) == 3:
        target, kind, magnitude_text = parts
    else:
        raise ConfigError(
            f"fault {text!r} is not of the form motorN:KIND:MAGNITUDE[@SECONDS] or "
            "supply:MAGNITUDE[@SECONDS] (KIND speed|thrust, e.g. motor2:speed:0.54@20)"
        )
    if kind not in FAULT_KINDS:
        raise ConfigError(f"fault {text!r}: kind {kind!r} is not one of {', '.join(FAULT_KINDS)}")
    if kind == "supply" and target != "all":
        raise ConfigError(f"fault {text!r}: a supply drop hits all motors, not {target!r}")
    if target == "all":
        motors = tuple(range(1, MOTOR_COUNT + 1))
    elif re.fullmatch(r"motor[0-9]+", target):
        motors = (int(target[5:]),)
    else:
        raise ConfigError(f"fault {text!r}: target {target!r} is not motor1..motor4 or all")
    try:
        magnitude = float(magnitude_text)
        start = float(start_text) if start_text else 0.0
    except ValueError as error:
        raise ConfigError(f"fault {text!r}: {error}") from None
    try:
        return FaultSpec(motors=motors, kind=kind, magnitude=magnitude, start_s=start)
    except ConfigError as error:
        raise ConfigError(f"fault {text!r}: {error}") from None


def fault_vector(specs: list[FaultSpec] | tuple[FaultSpec, ...]) -> FloatArray:
    """The (18,) kernel vector of a fault schedule; a later spec for the same slot wins."""
    vector = np.zeros(FAULT_SIZE)
    vector[F_SPEED_START : F_SPEED_START + MOTOR_COUNT] = NEVER
    vector[F_THRUST_START : F_THRUST_START + MOTOR_COUNT] = NEVER
    vector[F_SUPPLY_START] = NEVER
    for spec in specs:
        if spec.kind == "supply":
            vector[F_SUPPLY_DROP] = spec.magnitude
            vector[F_SUPPLY_START] = spec.start_s
            continue
        loss, start = (
            (F_SPEED_LOSS, F_SPEED_START)
            if spec.kind == "speed"
            else (F_THRUST_LOSS, F_THRUST_START)
        )
        for motor in spec.motors:
            vector[loss + motor - 1] = spec.magnitude
            vector[start + motor - 1] = spec.start_s
    return vector


def no_faults(batch: int = 1) -> FloatArray:
    """(B, 18) fault vectors of healthy vehicles."""
    return np.tile(fault_vector([]), (batch, 1))
