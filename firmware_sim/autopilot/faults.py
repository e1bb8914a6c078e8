"""Motor faults from parameters: the schedule the plant applies, built from FLT_* and
ArduPilot SITL's SIM_ENGINE_MUL / SIM_ENGINE_FAIL.

- FLT_SPD_M<i>: speed loss of motor i; FLT_THR_M<i>: thrust-effectiveness loss of motor i;
  FLT_SUPPLY: all-motor supply drop; each a magnitude in [0, 1].
- FLT_START: seconds after arming at which they begin; -1 starts them when they are set (or
  at arming, if set while disarmed).
- FLT_START_M<i>: the same for motor i's faults alone (FLT_SPD_M<i>, FLT_THR_M<i>, and
  SIM_ENGINE_MUL when it names motor i), so that the paper's motor 2 at 20 s and motor 1 at
  40 s is one schedule; -2 (the default) follows FLT_START.
- SIM_ENGINE_MUL scales the thrust of engine SIM_ENGINE_FAIL (0-based), as in ArduPilot SITL,
  so existing SITL scripts work: it combines with FLT_THR_M<i> as a product of effectiveness.
- FAULT_ENABLE = 0 keeps every motor healthy whatever the rest says.

The firmware hands the plant the schedule; the controllers never see it (passive control).
Start times are computed in integer microseconds (arming tick + delay rounded to 1 µs) and
only then turned into seconds, so that a fault due on a sub-step boundary starts on that
sub-step whatever the arming time: the plant's sub-step time k / SIM_RATE_HZ and the start
µs / 1e6 are then the same correctly rounded double. That keeps a lockstep flight bit-identical
relative to arming.

Must not import: ``firmware_sim.plant``.
"""

from collections.abc import Mapping

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.faults import FaultSpec, fault_vector
from firmware_sim.core.mixer import MOTOR_COUNT

NOW = -1.0
AT_FLT_START = -2.0
"""FLT_START_M<i> value that defers to FLT_START."""


def _start_us(delay_s: float, armed_at_us: int | None, set_at_us: int) -> int | None:
    """When a fault with this FLT_START* value begins, µs of vehicle time; None: not yet
    scheduled (it counts from arming and the vehicle is not armed)."""
    if delay_s == NOW:
        return set_at_us if armed_at_us is None else max(set_at_us, armed_at_us)
    if armed_at_us is None:
        return None
    return armed_at_us + round(delay_s * 1e6)


def fault_specs(
    values: Mapping[str, float | int], armed_at_us: int | None, set_at_us: int
) -> list[FaultSpec]:
    """The fault schedule the parameters describe; ``armed_at_us`` is when the vehicle armed
    (None: not armed), ``set_at_us`` when the parameters were last changed (vehicle time)."""
    if not int(values["FAULT_ENABLE"]):
        return []
    shared = float(values["FLT_START"])
    specs = []
    for motor in range(1, MOTOR_COUNT + 1):
        own = float(values[f"FLT_START_M{motor}"])
        start_us = _start_us(shared if own == AT_FLT_START else own, armed_at_us, set_at_us)
        if start_us is None:
            continue
        speed = float(values[f"FLT_SPD_M{motor}"])
        effectiveness = 1.0 - float(values[f"FLT_THR_M{motor}"])
        if int(values["SIM_ENGINE_FAIL"]) == motor - 1:
            effectiveness *= float(values["SIM_ENGINE_MUL"])
        if speed > 0:
            specs.append(FaultSpec((motor,), "speed", speed, start_us / 1e6))
        if effectiveness < 1.0:
            specs.append(FaultSpec((motor,), "thrust", 1.0 - effectiveness, start_us / 1e6))
    supply = float(values["FLT_SUPPLY"])
    supply_us = _start_us(shared, armed_at_us, set_at_us)
    if supply > 0 and supply_us is not None:
        specs.append(FaultSpec(tuple(range(1, MOTOR_COUNT + 1)), "supply", supply, supply_us / 1e6))
    return specs


def describe(specs: list[FaultSpec]) -> str:
    """One line for STATUSTEXT: which motors, which model, how much, from when."""
    if not specs:
        return "Faults cleared: all motors healthy"
    parts = []
    for spec in specs:
        who = "all" if len(spec.motors) == MOTOR_COUNT else f"m{spec.motors[0]}"
        parts.append(f"{who} {spec.kind} {spec.magnitude:.3g}@{spec.start_s:.1f}s")
    return "Fault: " + ", ".join(parts)


FAULT_PARAMETERS = (
    "FAULT_ENABLE", "FLT_START", "FLT_SUPPLY", "SIM_ENGINE_MUL", "SIM_ENGINE_FAIL",
    *(f"FLT_SPD_M{m}" for m in range(1, MOTOR_COUNT + 1)),
    *(f"FLT_THR_M{m}" for m in range(1, MOTOR_COUNT + 1)),
    *(f"FLT_START_M{m}" for m in range(1, MOTOR_COUNT + 1)),
)  # fmt: skip


class FaultTracker:
    """Turns parameter changes and arming into schedules for the plant, once per change."""

    def __init__(self) -> None:
        self._signature: tuple[float | int, ...] | None = None
        self._armed_at_us: int | None = None
        self._set_at_us = 0
        self.sent: FloatArray = fault_vector([])

    def update(
        self, values: Mapping[str, float | int], armed_at_us: int | None, now_us: int
    ) -> tuple[FloatArray, list[FaultSpec]] | None:
        """The new schedule if it differs from the one last sent, else None (times in µs of
        vehicle time)."""
        signature = tuple(values[name] for name in FAULT_PARAMETERS)
        if signature == self._signature and armed_at_us == self._armed_at_us:
            return None
        if signature != self._signature:
            self._set_at_us = now_us
        self._signature, self._armed_at_us = signature, armed_at_us
        specs = fault_specs(values, armed_at_us, self._set_at_us)
        vector = fault_vector(specs)
        if (vector == self.sent).all():
            return None
        self.sent = vector
        return vector, specs
