"""Detection figures of the fault estimator (``core.ftc``): time to detect, isolation, error.

Every case is flown through ``core.sim.simulate_ftc`` (the firmware's kernels, batched) with
the FTC mode of the ``HelixFlight`` (``gcs envelope --ftc``) and the estimator's default
settings, and judged against the truth the plant logs (the record's ``faults`` field: the
fault magnitudes in force). Only this offline report and plots read that truth; the
estimator never does.

- **Fault cases** (:data:`DETECTION_CASES`): the paper's experiment (motor 2 at 54 % from
  20 s, motor 1 at 55 % from 40 s) and each envelope scenario at a fixed magnitude of 50 %
  (speed model; the thrust model for motor 1 alone), the total loss of motor 1, the ramp to
  50 % and the intermittent fault, on the helix.
- **Fault-free flights** (:data:`FAULT_FREE_FLIGHTS`): the helix (``HelixFlight``'s
  duration), a hover at 5 m, the paper's tuning step (section 3.2) and a take-off to 5 m
  with a landing at 20 s, the flights any false alarm would show in.

**Sensor noise** (``--noise``, ``core.sensors``): every case is flown once per seed, the
controller and the estimator seeing the state plus that seed's noise; the table then has one
line per gain set and case over all its seeds (false alarms counted per flight, the detection
delay's median and maximum, the isolations that named the true motor).

Per flight: the onset (first record with a true effectiveness below 1), whether and when the
estimator detected (``FO_DETECT_TIME``; a detection before the onset, or in a fault-free
flight, is a **false alarm**), the motor it isolated at the first record after detection
against the true one (argmin of the true effectiveness at the onset; ``all`` when the four
fall together), and the **magnitude error** max_i |η̂_i − η_i| over the records at which the
truth has been constant for at least ``STEADY_S`` (the estimator's settling excluded): its
mean and maximum.

Must not import: ``firmware_sim`` beyond ``core``; pymavlink. matplotlib only inside
:func:`write_estimate_plot` (Agg backend).
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.delay import no_delays
from firmware_sim.core.faults import fault_vector, parse_fault
from firmware_sim.core.ftc import (
    FO_DETECT_TIME,
    FO_DETECTED,
    FO_EFFECTIVENESS,
    FO_MOTOR,
    MOTOR_ALL,
)
from firmware_sim.core.guidance import (
    PAPER_HELIX,
    PAPER_TUNING_STEP,
    REF_ATTITUDE_STEP,
    REF_HELIX,
    REF_HOVER,
    REF_STEP,
)
from firmware_sim.core.mixer import MOTOR_COUNT
from firmware_sim.core.sensors import no_noise, sensor_noise
from firmware_sim.core.sim import MT_UPRIGHT, simulate_ftc, split_record
from firmware_sim.core.state import VehicleState
from gcs_tools.envelope import GainSet, HelixFlight, bank_gains


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the sensor noise (``core.sensors``), flown once per seed."""

    position_m: float = 0.0
    velocity_ms: float = 0.0
    attitude_rad: float = 0.0
    rate_rads: float = 0.0

    def configuration(self, seed: int) -> FloatArray:
        """``core.sensors.sensor_noise`` of this noise and ``seed``."""
        return sensor_noise(
            seed, self.position_m, self.velocity_ms, self.attitude_rad, self.rate_rads
        )

    def describe(self) -> str:
        """``σ position 0.02 m, velocity 0.02 m/s, attitude 0.002 rad, rates 0.005 rad/s``."""
        return (
            f"σ position {self.position_m:g} m, velocity {self.velocity_ms:g} m/s, attitude "
            f"{self.attitude_rad:g} rad, rates {self.rate_rads:g} rad/s"
        )


RECORD_EVERY = 4
"""Ticks between records (10 ms at 400 Hz): the resolution of isolation and errors; the
detection time itself is the estimator's own, to the tick."""
STEADY_S = 0.5
"""s the truth must have been constant for a record to count in the magnitude error."""


@dataclass(frozen=True)
class DetectionCase:
    """One flight to judge: a name, its faults and the reference flown."""

    name: str
    faults: tuple[str, ...]
    """``core.faults.parse_fault`` texts."""
    reference: str = "helix"
    """``helix``, ``hover``, ``attitude-step`` or ``takeoff-land``."""


DETECTION_CASES: tuple[DetectionCase, ...] = (
    DetectionCase("paper: motor 2 54 % @20 s + motor 1 55 % @40 s",
                  ("motor2:speed:0.54@20", "motor1:speed:0.55@40")),
    DetectionCase("pair 50 %", ("motor2:speed:0.5@20", "motor1:speed:0.5@40")),
    DetectionCase("motor 1 50 % @40 s", ("motor1:speed:0.5@40",)),
    DetectionCase("motor 2 50 % @20 s", ("motor2:speed:0.5@20",)),
    DetectionCase("motor 1 thrust 50 % @40 s", ("motor1:thrust:0.5@40",)),
    DetectionCase("supply 50 % @40 s", ("supply:0.5@40",)),
    DetectionCase("motor 1 lost @40 s", ("motor1:speed:1.0@40",)),
    DetectionCase("motor 1 ramp to 50 % over 10 s @40 s", ("motor1:speed:0.5@40,ramp=10",)),
    DetectionCase("motor 1 50 % on/off every 2 s @40 s", ("motor1:speed:0.5@40,period=2",)),
)  # fmt: skip
"""The paper's faults and the envelope's scenarios at fixed magnitudes, on the helix."""

FAULT_FREE_FLIGHTS: tuple[DetectionCase, ...] = (
    DetectionCase("fault-free helix", ()),
    DetectionCase("fault-free hover 5 m", (), "hover"),
    DetectionCase("fault-free tuning step", (), "attitude-step"),
    DetectionCase("fault-free take-off, land at 20 s", (), "takeoff-land"),
)

_REFERENCES: dict[str, tuple[int, FloatArray, tuple[float, float, float], float | None]] = {
    "helix": (REF_HELIX, PAPER_HELIX, (20.0, 10.0, 0.0), None),
    "hover": (REF_HOVER, np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0]), (0.0, 0.0, 0.0), 30.0),
    "attitude-step": (REF_ATTITUDE_STEP, PAPER_TUNING_STEP, (0.0, 0.0, 1.0), 10.0),
    "takeoff-land": (
        REF_STEP, np.array([0.0, 0.0, 5.0, 0.0, 0.0, -5.0, 20.0, 0.0]), (0.0, 0.0, 0.0), 40.0,
    ),
}  # fmt: skip
"""Reference kind, parameters, start and duration (None: the HelixFlight's) per flight."""


@dataclass(frozen=True)
class DetectionRow:
    """What one flight showed."""

    gain_set: GainSet
    case: DetectionCase
    onset_s: float | None
    """First time a true effectiveness fell below 1; None fault-free."""
    detect_s: float | None
    """Time of the detection; None if none."""
    isolated: int
    """Motor the estimator isolated (1..4, 5 all), 0 none."""
    true_motor: int
    """Motor the fault hit first (1..4, 5 all), 0 fault-free."""
    error_mean: float
    """Mean over steady records after the onset of max_i |η̂_i − η_i| (NaN if none)."""
    error_max: float
    """Max of the same."""
    upright: bool
    seed: int = 0
    """SIM_SEED of the flight's sensor noise (0 without noise)."""

    @property
    def false_alarm(self) -> bool:
        """A detection without a fault, or before it began."""
        if self.detect_s is None:
            return False
        return self.onset_s is None or self.detect_s < self.onset_s

    @property
    def delay_s(self) -> float | None:
        """Time from the onset to the detection."""
        if self.detect_s is None or self.onset_s is None:
            return None
        return self.detect_s - self.onset_s


def true_effectiveness(active_faults: FloatArray) -> FloatArray:
    """η (..., 4) of the fault record (..., 9): (1 − speed)²·(1 − thrust)·(1 − supply)²."""
    speed = active_faults[..., 0:MOTOR_COUNT]
    thrust = active_faults[..., MOTOR_COUNT : 2 * MOTOR_COUNT]
    supply = active_faults[..., 2 * MOTOR_COUNT : 2 * MOTOR_COUNT + 1]
    result: FloatArray = (1.0 - speed) ** 2 * (1.0 - thrust) * (1.0 - supply) ** 2
    return result


Flown = tuple[GainSet, DetectionCase, int, FloatArray, dict[str, FloatArray], FloatArray]
"""(set, case, seed, metrics, record, ftc record) of one flight."""


def fly_cases(
    gain_sets: Sequence[GainSet],
    cases: Sequence[DetectionCase],
    flight: HelixFlight,
    noise: SensorNoise | None = None,
    seeds: Sequence[int] = (0,),
) -> list[Flown]:
    """Every gain set × case (× seed of ``noise``, if given), batched per reference."""
    flown: list[Flown] = []
    for reference in dict.fromkeys(case.reference for case in cases):
        kind, params, start, duration = _REFERENCES[reference]
        chosen = [case for case in cases if case.reference == reference]
        runs = [(g, c, seed) for g in gain_sets for c in chosen for seed in seeds]
        count = len(runs)
        seconds = flight.duration_s if duration is None else duration
        ticks = round(seconds * flight.loop_rate_hz)
        gains = np.stack([g.gains.to_vector() for g, _, _ in runs])
        fault_gains = np.stack([bank_gains(g).to_vector() for g, _, _ in runs])
        faults = np.stack([fault_vector([parse_fault(t) for t in c.faults]) for _, c, _ in runs])
        sensors = no_noise(count)
        if noise is not None:
            sensors = np.stack([noise.configuration(seed) for _, _, seed in runs])
        _, metrics, records, ftc_records = simulate_ftc(
            np.tile(VehicleState.at_rest(start).vector, (count, 1)),
            gains,
            flight.model.to_vector(),
            faults,
            kind,
            np.tile(params, (count, 1)),
            flight.loop_rate_hz,
            flight.substeps,
            ticks,
            0.0,
            RECORD_EVERY,
            no_delays(count),
            no_delays(count),
            fault_gains,
            np.tile(flight.ftc_configuration(), (count, 1)),
            sensors,
        )
        for index, (g, c, seed) in enumerate(runs):
            flown.append(
                (g, c, seed, metrics[index], split_record(records[index]), ftc_records[index])
            )
    return flown


def judge(
    gain_set: GainSet,
    case: DetectionCase,
    metrics: FloatArray,
    record: dict[str, FloatArray],
    ftc_record: FloatArray,
    loop_rate_hz: float,
    seed: int = 0,
) -> DetectionRow:
    """The :class:`DetectionRow` of one flown case."""
    times = record["time"][:, 0]
    truth = true_effectiveness(record["faults"])
    estimate = ftc_record[:, FO_EFFECTIVENESS : FO_EFFECTIVENESS + MOTOR_COUNT]
    faulty = np.flatnonzero((truth < 1.0).any(axis=1))
    onset = float(times[faulty[0]]) if faulty.size else None
    true_motor = 0
    if faulty.size:
        first = truth[faulty[0]]
        true_motor = 5 if np.all(first == first[0]) else int(np.argmin(first)) + 1
    detected = np.flatnonzero(ftc_record[:, FO_DETECTED] == 1.0)
    detect = float(ftc_record[detected[0], FO_DETECT_TIME]) if detected.size else None
    isolated = int(ftc_record[detected[0], FO_MOTOR]) if detected.size else 0
    error_mean = error_max = math.nan
    if onset is not None:
        steady_rows = round(STEADY_S * loop_rate_hz / RECORD_EVERY)
        changed = np.concatenate([[True], (np.diff(truth, axis=0) != 0.0).any(axis=1)])
        since_change = np.zeros(times.size, dtype=np.int64)
        for row in range(1, times.size):
            since_change[row] = 0 if changed[row] else since_change[row - 1] + 1
        steady = (since_change >= steady_rows) & (times >= onset)
        if steady.any():
            errors = np.abs(estimate[steady] - truth[steady]).max(axis=1)
            error_mean, error_max = float(errors.mean()), float(errors.max())
    return DetectionRow(
        gain_set=gain_set,
        case=case,
        onset_s=onset,
        detect_s=detect,
        isolated=isolated,
        true_motor=true_motor,
        error_mean=error_mean,
        error_max=error_max,
        upright=bool(metrics[MT_UPRIGHT] == 1.0),
        seed=seed,
    )


def detection_rows(
    gain_sets: Sequence[GainSet],
    flight: HelixFlight | None = None,
    cases: Sequence[DetectionCase] = DETECTION_CASES + FAULT_FREE_FLIGHTS,
    noise: SensorNoise | None = None,
    seeds: Sequence[int] = (0,),
) -> list[DetectionRow]:
    """Fly and judge every gain set × case (× seed of ``noise``)."""
    flight = flight or HelixFlight()
    return [
        judge(g, c, metrics, record, ftc_record, flight.loop_rate_hz, seed)
        for g, c, seed, metrics, record, ftc_record in fly_cases(
            gain_sets, cases, flight, noise, seeds
        )
    ]


def _motor(value: int) -> str:
    return {0: "none", int(MOTOR_ALL): "all"}.get(value, str(value))


def detection_markdown(
    rows: Sequence[DetectionRow], flight: HelixFlight, noise: SensorNoise | None = None
) -> str:
    """A markdown table, one line per flight (per gain set and case over its seeds, with
    ``noise``), and the false-alarm count."""
    if noise is not None:
        return _noisy_detection_markdown(rows, flight, noise)
    lines = [
        "| controller | gains | flight | onset (s) | detected after | isolated (true) | "
        "η error mean / max | false alarm | upright |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        onset = "—" if row.onset_s is None else f"{row.onset_s:g}"
        if row.delay_s is not None:
            after = f"{1000.0 * row.delay_s:.0f} ms"
        else:
            after = "not detected" if row.detect_s is None else f"at {row.detect_s:g} s"
        isolated = f"{_motor(row.isolated)} ({_motor(row.true_motor)})"
        error = "—" if math.isnan(row.error_mean) else f"{row.error_mean:.4f} / {row.error_max:.4f}"
        lines.append(
            f"| {row.gain_set.controller} | {row.gain_set.label} | {row.case.name} | {onset} | "
            f"{after} | {isolated} | {error} | {'**yes**' if row.false_alarm else 'no'} | "
            f"{'yes' if row.upright else 'fell'} |"
        )
    return _with_summary(lines, rows, flight, "")


def _with_summary(
    lines: list[str], rows: Sequence[DetectionRow], flight: HelixFlight, conditions: str
) -> str:
    """The table ``lines`` and, after a blank line, the false-alarm count over ``rows``, the
    ``conditions`` they were flown in, and the settings."""
    alarms = sum(row.false_alarm for row in rows)
    free = sum(not row.case.faults for row in rows)
    summary = f"False alarms: {alarms} in {len(rows)} flights ({free} of them fault-free)"
    return "\n".join([*lines, "", f"{summary}{conditions}. {_settings(flight)}"]) + "\n"


def _settings(flight: HelixFlight) -> str:
    return (
        f"FTC mode `{flight.ftc_mode}`, estimator {flight.ftc_settings_text()}; "
        f"{flight.loop_rate_hz:g} Hz with {flight.substeps} RK4 sub-steps; records every "
        f"{RECORD_EVERY} ticks; η error over records with the truth constant for "
        f"{STEADY_S:g} s."
    )


def _noisy_detection_markdown(
    rows: Sequence[DetectionRow], flight: HelixFlight, noise: SensorNoise
) -> str:
    groups: dict[tuple[str, str, str], list[DetectionRow]] = {}
    for row in rows:
        key = (row.gain_set.controller, row.gain_set.label, row.case.name)
        groups.setdefault(key, []).append(row)
    lines = [
        "| controller | gains | flight | seeds | false alarms | detected | "
        "detected after, median / max | isolated the true motor | η error mean / max | fell |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (controller, label, name), group in groups.items():
        delays = [row.delay_s for row in group if row.delay_s is not None and not row.false_alarm]
        faulty = group[0].onset_s is not None
        after = "—"
        if delays:
            after = f"{1000.0 * float(np.median(delays)):.0f} / {1000.0 * max(delays):.0f} ms"
        isolated = "—"
        if faulty:
            isolated = str(
                sum(row.isolated == row.true_motor for row in group if row.detect_s is not None)
            )
        errors = [row.error_mean for row in group if not math.isnan(row.error_mean)]
        worst = [row.error_max for row in group if not math.isnan(row.error_max)]
        error = "—" if not errors else f"{float(np.mean(errors)):.4f} / {max(worst):.4f}"
        detected = sum(row.detect_s is not None and not row.false_alarm for row in group)
        alarms = sum(row.false_alarm for row in group)
        lines.append(
            f"| {controller} | {label} | {name} | {len(group)} | "
            f"{f'**{alarms}**' if alarms else '0'} | {detected if faulty else '—'} | {after} | "
            f"{isolated} | {error} | {sum(not row.upright for row in group)} |"
        )
    seeds = f"{min(row.seed for row in rows)}-{max(row.seed for row in rows)}"
    return _with_summary(lines, rows, flight, f", sensor noise {noise.describe()}, seeds {seeds}")


def write_estimate_plot(
    path: Path | str,
    gain_set: GainSet,
    flight: HelixFlight | None = None,
    cases: Sequence[DetectionCase] = (
        DETECTION_CASES[0],
        DETECTION_CASES[7],
        DETECTION_CASES[8],
    ),
) -> None:
    """A PNG of η̂_i against the true η_i over time, one panel per case (default: the
    paper's faults, the ramp, the intermittent fault)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    flight = flight or HelixFlight()
    flown = fly_cases([gain_set], cases, flight)
    figure, axes = plt.subplots(
        len(flown), 2, figsize=(11.0, 2.6 * len(flown)), squeeze=False, layout="constrained",
        width_ratios=(2.2, 1.0),
    )  # fmt: skip
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    for row, (_, case, _, _, record, ftc_record) in enumerate(flown):
        times = record["time"][:, 0]
        truth = true_effectiveness(record["faults"])
        faulty = np.flatnonzero((truth < 1.0).any(axis=1))
        onset = float(times[faulty[0]]) if faulty.size else 0.0
        detected = np.flatnonzero(ftc_record[:, FO_DETECTED] == 1.0)
        for column, axis in enumerate(axes[row]):
            for motor in range(MOTOR_COUNT):
                axis.plot(times, truth[:, motor], color=colours[motor], linewidth=2.6, alpha=0.3)
                axis.plot(
                    times, ftc_record[:, FO_EFFECTIVENESS + motor], color=colours[motor],
                    linewidth=0.9, label=f"motor {motor + 1}",
                    marker="." if column == 1 else None, markersize=3,
                )  # fmt: skip
            if detected.size:
                axis.axvline(ftc_record[detected[0], FO_DETECT_TIME], color="k", linestyle=":")
            axis.set_ylim(-0.05, 1.08)
            if column == 1:  # the first onset, to the record (10 ms)
                axis.set_xlim(onset - 0.03, onset + 0.12)
                axis.set_title(f"zoom on the onset at {onset:g} s", fontsize=9)
            else:
                axis.set_ylabel("effectiveness η")
                axis.set_title(case.name, fontsize=9)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    axes[0, 0].legend(loc="lower left", fontsize=8, ncol=4)
    figure.suptitle(
        f"{gain_set.controller} {gain_set.label}, FTC {flight.ftc_mode}: estimate (thin) "
        "against truth (thick); dotted: detection",
        fontsize=10,
    )
    figure.savefig(path, dpi=100)
    plt.close(figure)
