"""Motor faults: the schedule the plant applies, built from two sources, and the one place
that knows both.

**Set through parameters** (persist like any parameter; a restart boots with them): FLT_* and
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

**Injected by command** (MAV_CMD_INJECT_FAILURE, ``gcs fault off``; run-time state, as in
PX4: held by the :class:`FaultTracker` of the running vehicle, never written to the parameter
file, so a restart, or a reboot that calls :meth:`FaultTracker.clear_injected_faults`, clears
it): FAILURE_TYPE_OFF switches a motor off (speed loss 1) from the tick the command is applied
on (at arming if that is later), over whatever its parameters say; FAILURE_TYPE_OK undoes
that, and the motor's parameter faults, if any, are in force again. FAULT_ENABLE = 0 also
forgets every injected failure.

The firmware hands the plant the schedule; the controllers never see it (passive control).
What the vehicle reports stays true for both sources: the plant reports the faults it applies
(telemetry's "FAULTS" array, the log's FLT onsets), the STATUSTEXT of each new schedule and the
"FAULTS" array mark the motors switched off by command (:class:`Schedule`).
Start times are computed in integer microseconds (arming tick + delay rounded to 1 µs) and
only then turned into seconds, so that a fault due on a sub-step boundary starts on that
sub-step whatever the arming time: the plant's sub-step time k / SIM_RATE_HZ and the start
µs / 1e6 are then the same correctly rounded double. That keeps a lockstep flight bit-identical
relative to arming.

Must not import: ``firmware_sim.plant``.
"""

from collections.abc import Collection, Mapping
from dataclasses import dataclass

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
    values: Mapping[str, float | int],
    armed_at_us: int | None,
    set_at_us: int,
    injected: Mapping[int, int] | None = None,
) -> list[FaultSpec]:
    """The fault schedule the parameters describe; ``armed_at_us`` is when the vehicle armed
    (None: not armed), ``set_at_us`` when the parameters were last changed (vehicle time).
    ``injected``: motors switched off by command, each with the vehicle time of its command;
    such a motor's speed loss is 1 from then (a speed loss of its parameters gives way)."""
    if not int(values["FAULT_ENABLE"]):
        return []
    injected = injected or {}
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
        if speed > 0 and motor not in injected:
            specs.append(FaultSpec((motor,), "speed", speed, start_us / 1e6))
        if effectiveness < 1.0:
            specs.append(FaultSpec((motor,), "thrust", 1.0 - effectiveness, start_us / 1e6))
    for motor, at_us in sorted(injected.items()):
        off_us = _start_us(NOW, armed_at_us, at_us)
        assert off_us is not None  # NOW is always scheduled
        specs.append(FaultSpec((motor,), "speed", 1.0, off_us / 1e6))
    supply = float(values["FLT_SUPPLY"])
    supply_us = _start_us(shared, armed_at_us, set_at_us)
    if supply > 0 and supply_us is not None:
        specs.append(FaultSpec(tuple(range(1, MOTOR_COUNT + 1)), "supply", supply, supply_us / 1e6))
    return specs


def describe(specs: list[FaultSpec], injected: Collection[int] = ()) -> str:
    """One line for STATUSTEXT: which motors, which model, how much, from when; a motor
    switched off by command (``injected``) says so."""
    if not specs:
        return "Faults cleared: all motors healthy"
    parts = []
    for spec in specs:
        who = "all" if len(spec.motors) == MOTOR_COUNT else f"m{spec.motors[0]}"
        by_command = spec.kind == "speed" and len(spec.motors) == 1 and spec.motors[0] in injected
        parts.append(
            f"{who} {spec.kind} {spec.magnitude:.3g}@{spec.start_s:.1f}s"
            + (" (command)" if by_command else "")
        )
    return "Fault: " + ", ".join(parts)


FAULT_PARAMETERS = (
    "FAULT_ENABLE", "FLT_START", "FLT_SUPPLY", "SIM_ENGINE_MUL", "SIM_ENGINE_FAIL",
    *(f"FLT_SPD_M{m}" for m in range(1, MOTOR_COUNT + 1)),
    *(f"FLT_THR_M{m}" for m in range(1, MOTOR_COUNT + 1)),
    *(f"FLT_START_M{m}" for m in range(1, MOTOR_COUNT + 1)),
)  # fmt: skip


@dataclass(frozen=True)
class Schedule:
    """A fault schedule for the plant: its kernel vector (18,), the faults in it and which
    motors are off by command."""

    vector: FloatArray
    specs: list[FaultSpec]
    injected: tuple[int, ...]
    """Motors switched off by MAV_CMD_INJECT_FAILURE (run-time state), ascending."""

    def describe(self) -> str:
        """The STATUSTEXT line of this schedule."""
        return describe(self.specs, self.injected)


class FaultTracker:
    """Turns fault parameter changes, failures injected by command and arming into schedules
    for the plant, once per change; holds the injected failures (run-time state: nothing here
    is persisted)."""

    def __init__(self) -> None:
        self._signature: tuple[float | int, ...] | None = None
        self._armed_at_us: int | None = None
        self._set_at_us = 0
        self._injected: dict[int, int | None] = {}
        """Motor switched off by command -> vehicle µs of the update that first saw it (None
        until then: a command lands between ticks, and counts from the next tick boundary, as
        a parameter change does)."""
        self._injected_seen: tuple[tuple[int, int | None], ...] = ()
        self.sent: FloatArray = fault_vector([])
        self._resend = False

    # -- failures injected by command ---------------------------------------------------------

    def switch_off(self, motors: Collection[int]) -> None:
        """MAV_CMD_INJECT_FAILURE FAILURE_TYPE_OFF: ``motors`` (1-4) off from the next update;
        a motor already off keeps its time."""
        for motor in motors:
            self._injected.setdefault(motor, None)

    def restore(self, motors: Collection[int]) -> None:
        """MAV_CMD_INJECT_FAILURE FAILURE_TYPE_OK: ``motors`` no longer off by command (their
        parameter faults, if any, apply again)."""
        for motor in motors:
            self._injected.pop(motor, None)

    def clear_injected_faults(self) -> tuple[int, ...]:
        """Forget every failure injected by command (what a restart does; a reboot in place
        calls this); the motors that were off, ascending. The next update hands the plant the
        parameters' schedule alone."""
        cleared = tuple(sorted(self._injected))
        self._injected.clear()
        return cleared

    def resend(self) -> None:
        """Forget which schedule the plant has, so that the next update returns the whole
        schedule again, with its start times unchanged (a plant that answers after being lost
        may be a new one, with none)."""
        self._resend = True

    @property
    def injected(self) -> tuple[int, ...]:
        """Motors off by command now, ascending."""
        return tuple(sorted(self._injected))

    # -- each tick ---------------------------------------------------------------------------

    def update(
        self, values: Mapping[str, float | int], armed_at_us: int | None, now_us: int
    ) -> Schedule | None:
        """The new schedule if it differs from the one last sent, else None (times in µs of
        vehicle time)."""
        if not int(values["FAULT_ENABLE"]):
            self._injected.clear()  # FAULT_ENABLE 0 heals every motor, and forgets these
        for motor, at_us in self._injected.items():
            if at_us is None:
                self._injected[motor] = now_us
        injected = tuple(sorted(self._injected.items()))
        signature = tuple(values[name] for name in FAULT_PARAMETERS)
        if (
            not self._resend
            and signature == self._signature
            and armed_at_us == self._armed_at_us
            and injected == self._injected_seen
        ):
            return None
        if signature != self._signature:
            self._set_at_us = now_us
        self._signature, self._armed_at_us = signature, armed_at_us
        self._injected_seen = injected
        stamped = {motor: at_us for motor, at_us in injected if at_us is not None}
        specs = fault_specs(values, armed_at_us, self._set_at_us, stamped)
        vector = fault_vector(specs)
        if (vector == self.sent).all() and not self._resend:
            return None
        self._resend = False
        self.sent = vector
        return Schedule(vector, specs, self.injected)
