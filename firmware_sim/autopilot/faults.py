"""Motor faults from parameters: the schedule the plant applies, built from FLT_* and
ArduPilot SITL's SIM_ENGINE_MUL / SIM_ENGINE_FAIL.

- FLT_SPD_M<i>: speed loss of motor i; FLT_THR_M<i>: thrust-effectiveness loss of motor i;
  FLT_SUPPLY: all-motor supply drop; each a magnitude in [0, 1].
- FLT_START: seconds after arming at which they begin; -1 starts them when they are set (or
  at arming, if set while disarmed).
- SIM_ENGINE_MUL scales the thrust of engine SIM_ENGINE_FAIL (0-based), as in ArduPilot SITL,
  so existing SITL scripts work: it combines with FLT_THR_M<i> as a product of effectiveness.
- FAULT_ENABLE = 0 keeps every motor healthy whatever the rest says.

The firmware hands the plant the schedule; the controllers never see it (passive control).

Must not import: ``firmware_sim.plant``.
"""

from collections.abc import Mapping

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.faults import FaultSpec, fault_vector
from firmware_sim.core.mixer import MOTOR_COUNT

NOW = -1.0


def fault_specs(
    values: Mapping[str, float | int], armed_at_s: float | None, set_at_s: float
) -> list[FaultSpec]:
    """The fault schedule the parameters describe; ``armed_at_s`` is when the vehicle armed
    (None: not armed), ``set_at_s`` when the parameters were last changed (vehicle time)."""
    if not int(values["FAULT_ENABLE"]):
        return []
    delay = float(values["FLT_START"])
    if delay == NOW:
        start = set_at_s if armed_at_s is None else max(set_at_s, armed_at_s)
    elif armed_at_s is None:
        return []  # scheduled after arming, and not armed yet
    else:
        start = armed_at_s + delay
    specs = []
    for motor in range(1, MOTOR_COUNT + 1):
        speed = float(values[f"FLT_SPD_M{motor}"])
        effectiveness = 1.0 - float(values[f"FLT_THR_M{motor}"])
        if int(values["SIM_ENGINE_FAIL"]) == motor - 1:
            effectiveness *= float(values["SIM_ENGINE_MUL"])
        if speed > 0:
            specs.append(FaultSpec((motor,), "speed", speed, start))
        if effectiveness < 1.0:
            specs.append(FaultSpec((motor,), "thrust", 1.0 - effectiveness, start))
    supply = float(values["FLT_SUPPLY"])
    if supply > 0:
        specs.append(FaultSpec(tuple(range(1, MOTOR_COUNT + 1)), "supply", supply, start))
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
)  # fmt: skip


class FaultTracker:
    """Turns parameter changes and arming into schedules for the plant, once per change."""

    def __init__(self) -> None:
        self._signature: tuple[float | int, ...] | None = None
        self._armed_at_s: float | None = None
        self._set_at_s = 0.0
        self.sent: FloatArray = fault_vector([])

    def update(
        self, values: Mapping[str, float | int], armed_at_s: float | None, now_s: float
    ) -> tuple[FloatArray, list[FaultSpec]] | None:
        """The new schedule if it differs from the one last sent, else None."""
        signature = tuple(values[name] for name in FAULT_PARAMETERS)
        if signature == self._signature and armed_at_s == self._armed_at_s:
            return None
        if signature != self._signature:
            self._set_at_s = now_s
        self._signature, self._armed_at_s = signature, armed_at_s
        specs = fault_specs(values, armed_at_s, self._set_at_s)
        vector = fault_vector(specs)
        if (vector == self.sent).all():
            return None
        self.sent = vector
        return vector, specs
