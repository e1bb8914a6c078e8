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

Beyond the paper, each fault may have a **shape** (``gcs envelope``'s ramp and intermittent
scenarios): a *ramp* of R s makes the magnitude grow linearly from 0 at the start time to f at
start + R (an aging motor, a battery sagging); an *intermittent* fault of period P s and
on-time O s is in force for the first O s of every period from its start (a loose connector),
and healthy for the rest. Both may combine (the ramp's level, switched on and off). A zero
ramp is a step and a zero period a permanent fault: the paper's faults, and the zeros that a
schedule received from the plant link (which carries step faults only) leaves in these slots.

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
F_SPEED_RAMP = 18
"""s over which each speed loss grows from 0 to its magnitude (4); 0: a step."""
F_THRUST_RAMP = 22
F_SUPPLY_RAMP = 26
F_SPEED_PERIOD = 27
"""s: period of an intermittent speed loss (4); 0: permanent."""
F_THRUST_PERIOD = 31
F_SUPPLY_PERIOD = 35
F_SPEED_ON = 36
"""s the intermittent speed loss is in force at the start of each period (4)."""
F_THRUST_ON = 40
F_SUPPLY_ON = 44
FAULT_SIZE = 45
STEP_FAULT_SIZE = 18
"""The slots of step faults (magnitudes and starts), the part the plant link carries."""

ACTIVE_SIZE = 9
"""Active-fault record: speed loss (4), thrust loss (4), supply drop (1)."""

FAULT_KINDS = ("speed", "thrust", "supply")

NEVER = math.inf
"""Start time of a fault that is not scheduled."""


@kernel
def fault_level_one(
    magnitude: float, start_s: float, ramp_s: float, period_s: float, on_s: float, time_s: float
) -> float:
    """The magnitude of one fault slot in force at ``time_s`` (module docstring: shapes)."""
    if time_s < start_s:
        return 0.0
    elapsed = time_s - start_s
    if period_s > 0.0 and elapsed - period_s * math.floor(elapsed / period_s) >= on_s:
        return 0.0
    if ramp_s > 0.0 and elapsed < ramp_s:
        return magnitude * (elapsed / ramp_s)
    return magnitude


@kernel
def first_start_one(faults: FloatArray) -> float:
    """The earliest start (s) of any slot of a fault vector (45,): before it no fault is in
    force (:func:`fault_level_one` is 0 before its start), ``NEVER`` for none."""
    first: float = faults[F_SUPPLY_START]
    for i in range(MOTOR_COUNT):
        first = min(first, faults[F_SPEED_START + i], faults[F_THRUST_START + i])
    return first


@kernel
def _slot_level(faults: FloatArray, loss: int, start: int, ramp: int, period: int, on: int,
                index: int, time_s: float) -> float:  # fmt: skip
    return fault_level_one(
        faults[loss + index],
        faults[start + index],
        faults[ramp + index],
        faults[period + index],
        faults[on + index],
        time_s,
    )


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
        supply = 1.0 - _slot_level(
            faults, F_SUPPLY_DROP, F_SUPPLY_START, F_SUPPLY_RAMP, F_SUPPLY_PERIOD, F_SUPPLY_ON,
            0, time_s,
        )  # fmt: skip
    for i in range(MOTOR_COUNT):
        scale = supply
        if time_s >= faults[F_SPEED_START + i]:
            scale *= 1.0 - _slot_level(
                faults, F_SPEED_LOSS, F_SPEED_START, F_SPEED_RAMP, F_SPEED_PERIOD, F_SPEED_ON,
                i, time_s,
            )  # fmt: skip
        speed_out[i] = scale * command[i]
        effectiveness_out[i] = 1.0
        if time_s >= faults[F_THRUST_START + i]:
            effectiveness_out[i] = 1.0 - _slot_level(
                faults, F_THRUST_LOSS, F_THRUST_START, F_THRUST_RAMP, F_THRUST_PERIOD,
                F_THRUST_ON, i, time_s,
            )  # fmt: skip


@kernel
def active_faults_one(faults: FloatArray, time_s: float, active_out: FloatArray) -> None:
    """Magnitudes in force at ``time_s``: speed loss (4), thrust loss (4), supply drop (1)."""
    for i in range(MOTOR_COUNT):
        active_out[i] = _slot_level(
            faults, F_SPEED_LOSS, F_SPEED_START, F_SPEED_RAMP, F_SPEED_PERIOD, F_SPEED_ON, i,
            time_s,
        )  # fmt: skip
        active_out[MOTOR_COUNT + i] = _slot_level(
            faults, F_THRUST_LOSS, F_THRUST_START, F_THRUST_RAMP, F_THRUST_PERIOD, F_THRUST_ON,
            i, time_s,
        )  # fmt: skip
    active_out[2 * MOTOR_COUNT] = _slot_level(
        faults, F_SUPPLY_DROP, F_SUPPLY_START, F_SUPPLY_RAMP, F_SUPPLY_PERIOD, F_SUPPLY_ON, 0,
        time_s,
    )  # fmt: skip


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
    ramp_s: float = 0.0
    """Seconds over which the magnitude grows linearly from 0 to ``magnitude``; 0: a step."""
    period_s: float = 0.0
    """Period of an intermittent fault, s; 0: permanent."""
    on_s: float | None = None
    """Seconds in force at the start of each period (default: half the period)."""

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
        for name, value in (("ramp", self.ramp_s), ("period", self.period_s)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"fault {name} {value!r} s must be finite and >= 0")
        if self.on_s is not None:
            if self.period_s == 0.0:
                raise ConfigError(f"fault on-time {self.on_s!r} s needs a period (period=P)")
            if not (math.isfinite(self.on_s) and 0.0 < self.on_s <= self.period_s):
                raise ConfigError(
                    f"fault on-time {self.on_s!r} s is outside (0, period = {self.period_s!r} s]"
                )

    @property
    def on_time_s(self) -> float:
        """Seconds in force per period (half the period unless given; 0 when permanent)."""
        if self.on_s is not None:
            return self.on_s
        return 0.5 * self.period_s


FAULT_OPTIONS = ("ramp", "period", "on")
"""``,NAME=SECONDS`` options after a fault: its shape (module docstring)."""


def parse_fault(text: str) -> FaultSpec:
    """Parse ``motor2:speed:0.54@20``, ``all:thrust:0.3``, ``supply:0.55@40``, with shape
    options ``motor1:speed:0.5@40,ramp=10`` or ``motor1:speed:0.5@40,period=2,on=0.5``.

    The target is ``motor1``..``motor4`` or ``all`` (a supply drop takes none); the kind
    ``speed``, ``thrust`` or ``supply``; the magnitude in [0, 1]; ``@T`` the start in simulated
    seconds (default 0); ``ramp=R`` grows the magnitude over R s, ``period=P`` makes it
    intermittent, in force ``on=O`` s of every P (default P/2). ConfigError names the part
    that is wrong.
    """
    head, *option_texts = text.strip().split(",")
    body, _, start_text = head.partition("@")
    parts = body.split(":")
    if len(parts) == 2 and parts[0] == "supply":
        target, kind, magnitude_text = "all", "supply", parts[1]
    elif len(parts) == 3:
        target, kind, magnitude_text = parts
    else:
        raise ConfigError(
            f"fault {text!r} is not of the form motorN:KIND:MAGNITUDE[@SECONDS][,OPTION=S...] "
            "or supply:MAGNITUDE[@SECONDS][,OPTION=S...] (KIND speed|thrust, OPTION "
            f"{'|'.join(FAULT_OPTIONS)}, e.g. motor2:speed:0.54@20 or motor1:speed:0.5@40,ramp=10)"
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
    options: dict[str, float] = {}
    for option in option_texts:
        name, equals, value_text = option.strip().partition("=")
        if name not in FAULT_OPTIONS or not equals:
            raise ConfigError(
                f"fault {text!r}: option {option!r} is not NAME=SECONDS with NAME one of "
                f"{', '.join(FAULT_OPTIONS)}"
            )
        if name in options:
            raise ConfigError(f"fault {text!r}: option {name!r} is given twice")
        try:
            options[name] = float(value_text)
        except ValueError:
            raise ConfigError(f"fault {text!r}: {name} {value_text!r} is not a number") from None
    try:
        magnitude = float(magnitude_text)
        start = float(start_text) if start_text else 0.0
    except ValueError as error:
        raise ConfigError(f"fault {text!r}: {error}") from None
    try:
        return FaultSpec(
            motors=motors,
            kind=kind,
            magnitude=magnitude,
            start_s=start,
            ramp_s=options.get("ramp", 0.0),
            period_s=options.get("period", 0.0),
            on_s=options.get("on"),
        )
    except ConfigError as error:
        raise ConfigError(f"fault {text!r}: {error}") from None


def fault_vector(specs: list[FaultSpec] | tuple[FaultSpec, ...]) -> FloatArray:
    """The (45,) kernel vector of a fault schedule; a later spec for the same slot wins."""
    vector = np.zeros(FAULT_SIZE)
    vector[F_SPEED_START : F_SPEED_START + MOTOR_COUNT] = NEVER
    vector[F_THRUST_START : F_THRUST_START + MOTOR_COUNT] = NEVER
    vector[F_SUPPLY_START] = NEVER
    for spec in specs:
        loss, start, ramp, period, on = _SLOTS[spec.kind]
        indices = (0,) if spec.kind == "supply" else tuple(m - 1 for m in spec.motors)
        for index in indices:
            vector[loss + index] = spec.magnitude
            vector[start + index] = spec.start_s
            vector[ramp + index] = spec.ramp_s
            vector[period + index] = spec.period_s
            vector[on + index] = spec.on_time_s
    return vector


_SLOTS = {
    "speed": (F_SPEED_LOSS, F_SPEED_START, F_SPEED_RAMP, F_SPEED_PERIOD, F_SPEED_ON),
    "thrust": (F_THRUST_LOSS, F_THRUST_START, F_THRUST_RAMP, F_THRUST_PERIOD, F_THRUST_ON),
    "supply": (F_SUPPLY_DROP, F_SUPPLY_START, F_SUPPLY_RAMP, F_SUPPLY_PERIOD, F_SUPPLY_ON),
}
"""Per fault kind: its magnitude, start, ramp, period and on-time slots (first motor)."""


def no_faults(batch: int = 1) -> FloatArray:
    """(B, 45) fault vectors of healthy vehicles."""
    return np.tile(fault_vector([]), (batch, 1))
