"""``python -m gcs_tools.reproduction``: the paper's section 5.3 claims against measured figures.

Writes ``docs/paper-reproduction.md`` (and the heat map beside it) from scratch, every figure
measured in this run with the flight core (``firmware_sim.core.sim.simulate``, the kernels the
firmware and plant run; ``tests/e2e/test_envelope_firmware.py`` shows a lockstep flight gives
the same metrics): the paper's fault-tolerance claims flown directly, the envelope of
``gcs envelope`` in both fault models, the analytic bounds of ``gcs_tools.authority``, the
sensitivity to the pass criterion and to the anti-windup, the step-test fitness of eqs
(24)-(25) (``firmware_sim.core.fitness``) of the Table 2 and Table 6 gains, and the envelope of
gains the project's own ESA finds (``gcs tune``, seeded, fault-free and under the paper's 30 %
motor-1 fault). Each figure names the command that reproduces it alone. It takes about 2
minutes of CPU (wall time follows the machine's load).

    python -m gcs_tools.reproduction [--out docs/paper-reproduction.md] [--heatmap-steps 17]

Must not import: ``firmware_sim`` beyond ``core`` and ``parameters``; pymavlink.
"""

import argparse
import datetime
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from firmware_sim.core.faults import fault_vector, parse_fault
from firmware_sim.core.fitness import StepTest, fitness_from_mse, step_test_fitness
from firmware_sim.core.gains import preset
from firmware_sim.core.sim import MT_MAX_POSITION_ERROR, MT_UPRIGHT
from firmware_sim.core.smc import CHANNELS
from gcs_tools.authority import channel_demand, scenario_bound, steady_authority
from gcs_tools.envelope import (
    SCENARIOS,
    EnvelopeTable,
    GainSet,
    HelixFlight,
    SearchResult,
    TrackingCriterion,
    cell_text,
    compute_envelope,
    envelope_cases,
    markdown_table,
    percent,
    preset_gain_sets,
    scenario,
    tracking_grid,
    write_heatmap,
)
from gcs_tools.tuning.tuner import TuneOptions, tune

DEFAULT_OUT = Path("docs/paper-reproduction.md")
COMMAND = "python -m gcs_tools.reproduction"


@dataclass(frozen=True)
class Claim:
    """One fault-tolerance statement of section 5.3, as a flight that should pass."""

    controller: str
    table: str
    faults: tuple[str, ...]
    """``core.faults.parse_fault`` texts."""
    paper: str
    """What the paper says, briefly."""


CLAIMS = (
    Claim("regular", "table2", ("motor2:speed:0.40@20", "motor1:speed:0.55@40"),
          "handles 40 % on motor 2 at 20 s with 55 % on motor 1 at 40 s (its maximum)"),
    Claim("regular", "table6", ("motor2:speed:0.56@20", "motor1:speed:0.57@40"),
          "tuned under a fault: 56 % on motor 2 and 57 % on motor 1"),
    Claim("cascaded", "table2", ("motor2:speed:0.54@20", "motor1:speed:0.55@40"),
          "up to 54 % on motor 2 and 55 % on motor 1"),
    Claim("cascaded", "table6", ("motor2:speed:0.56@20", "motor1:speed:0.56@40"),
          "tuned under a fault: up to 56 % on both"),
    Claim("regular", "table6", ("motor1:speed:0.57@40",),
          "tuned under a fault: up to 57 % on one motor (motor 1)"),
    Claim("regular", "table2", ("motor3:speed:0.40@20", "motor1:speed:0.55@40"),
          "(not the paper's: its first claim with motor 3, motor 1's partner on the pitch axis, "
          "in place of motor 2)"),
    Claim("regular", "table6", ("motor3:speed:0.56@20", "motor1:speed:0.57@40"),
          "(not the paper's: its second claim with motor 3 in place of motor 2)"),
    *(
        Claim(c, t, ("supply:0.55@40",), "55 % drop of all motor speeds at 40 s")
        for c in ("regular", "cascaded")
        for t in ("table2", "table6")
    ),
)  # fmt: skip
"""Section 5.3's claims, in the paper's order."""

PAPER_ENVELOPE: dict[tuple[str, str, str], str] = {
    ("regular", "table2", "pair-m2-40"): "55 %",
    ("regular", "table2", "motor2"): "≥ 40 %",
    ("regular", "table6", "pair"): "56-57 %",
    ("regular", "table6", "motor1"): "57 %",
    ("regular", "table6", "motor2"): "≥ 56 %",
    ("cascaded", "table2", "pair"): "54-55 %",
    ("cascaded", "table2", "pair-m2-40"): "≥ 55 %",
    ("cascaded", "table6", "pair"): "56 %",
    ("cascaded", "table6", "pair-m2-40"): "≥ 56 %",
    **{(c, t, "all"): "≥ 55 %" for c in ("regular", "cascaded") for t in ("table2", "table6")},
}
"""What the paper states or implies per envelope cell (speed loss); absent: not stated."""


def firmware_command(claim: Claim) -> str:
    """The ``firmware-sim`` line that flies ``claim`` as two processes in lockstep."""
    faults = " ".join(f"--fault {f}" for f in claim.faults)
    return (
        f"firmware-sim --lockstep --mavlink none --trajectory helix --duration 100 "
        f"--controller {claim.controller} --gains {claim.table} {faults}"
    )


def fly_claims(flight: HelixFlight, criterion: TrackingCriterion) -> list[tuple[Claim, np.ndarray]]:
    """Every claim flown in one batched call: (claim, metrics (10,))."""
    gains = np.stack([preset(c.table, c.controller).to_vector() for c in CLAIMS])
    faults = np.stack([fault_vector([parse_fault(t) for t in c.faults]) for c in CLAIMS])
    metrics = flight.fly(gains, faults, criterion.settle_s)
    return list(zip(CLAIMS, metrics, strict=True))


def _verdict(metrics: np.ndarray, criterion: TrackingCriterion) -> str:
    if bool(criterion.passes(metrics[None])[0]):
        return f"**passes** (max error {metrics[MT_MAX_POSITION_ERROR]:.2f} m)"
    if metrics[MT_UPRIGHT] != 1.0:
        return "**falls** (tilts past 1.2 rad and tumbles)"
    return f"**off the path** (max error {metrics[MT_MAX_POSITION_ERROR]:.1f} m)"


def _bound_text(value: float | None) -> str:
    return "none" if value is None else percent(value)


def _row_lookup(table: EnvelopeTable) -> dict[tuple[str, str, str, str], SearchResult]:
    return {
        (
            r.case.gain_set.controller,
            r.case.gain_set.label,
            r.case.scenario.name,
            r.case.fault_model,
        ): r.result
        for r in table.rows
    }


def envelope_command(fault_model: str, extra: str = "") -> str:
    """The ``gcs envelope`` line of the whole table."""
    return (
        "gcs envelope --controller regular --controller cascaded --gains table2 --gains table6 "
        f"--fault-model {fault_model}{extra}"
    )


@dataclass(frozen=True)
class TunedSet:
    """Gains the project's own ESA found (``gcs tune``), and how they score."""

    gain_set: GainSet
    fault: str
    """The fault tuned under (``parse_fault`` text), empty for none."""
    seed: int
    fitness: float
    """Total step-test fitness the tuner reported for the result."""
    start_fitness: float
    """Total step-test fitness of its start set (Table 2)."""
    wall_s: float
    flies: bool
    """The result stays upright on the step test (False: no set of the run did)."""


STEP_READINGS = (
    ("height-apart (default)", StepTest()),
    ("simultaneous (Fig. 6)", StepTest(steps="simultaneous")),
    ("simultaneous, 3 s", StepTest(steps="simultaneous", duration_s=3.0)),
    ("attitude 1 s after height, 3 s", StepTest(steps="simultaneous", attitude_delay_s=1.0,
                                                 duration_s=3.0)),
    ("attitude 2 s after height, 4 s", StepTest(steps="simultaneous", attitude_delay_s=2.0,
                                                 duration_s=4.0)),
    ("simultaneous, 0.5 m height step", StepTest(steps="simultaneous", height_step_m=0.5)),
    ("simultaneous, 0.1 rad attitude steps", StepTest(steps="simultaneous", angle_step_rad=0.1)),
    ("separate", StepTest(steps="separate")),
)  # fmt: skip
"""The readings of section 3.2 measured for Tables 2 and 6 (the first is ``gcs tune``'s)."""

TUNING_RUNS = (("regular", ""), ("cascaded", ""), ("regular", "motor1:speed:0.3"),
               ("cascaded", "motor1:speed:0.3"))  # fmt: skip
"""Section 5.2: each controller tuned fault-free and with 30 % speed loss on motor 1."""
TUNING_SEED = 1


def tune_sets() -> list[TunedSet]:
    """Run ``gcs tune``'s search for each of ``TUNING_RUNS`` from Table 2, seeded."""
    found = []
    for controller, fault in TUNING_RUNS:
        options = TuneOptions(controller=controller, faults=(parse_fault(fault),) if fault else ())
        result = tune(preset("table2", controller), options, TUNING_SEED)
        label = "esa" + ("-m1-30" if fault else "")
        found.append(
            TunedSet(
                GainSet(label, result.gains),
                fault,
                TUNING_SEED,
                float(result.fitness.total[0]),
                float(result.start_fitness.total[0]),
                result.wall_s,
                result.flies,
            )
        )
    return found


def fitness_columns(
    fitness: dict[str, dict[tuple[str, str], tuple[np.ndarray, bool]]],
) -> list[tuple[str, str]]:
    """(controller, gains) of the step-test table's columns, as measured."""
    return list(next(iter(fitness.values())))


def render(
    claims: list[tuple[Claim, np.ndarray]],
    table: EnvelopeTable,
    sensitivity: dict[float, EnvelopeTable],
    free_running: EnvelopeTable,
    fitness: dict[str, dict[tuple[str, str], tuple[np.ndarray, bool]]],
    tuned: list[TunedSet],
    tuned_table: EnvelopeTable,
    heatmap_name: str,
    steps: int,
    wall_s: float,
    load: tuple[float, float],
) -> str:
    """The markdown report."""
    criterion = table.criterion
    found = _row_lookup(table)
    out: list[str] = []
    add = out.append
    add("# The paper's fault-tolerance results, reproduced")
    add("")
    add(
        f"Generated by `{COMMAND}` (from the repository root, with the project installed) on "
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC in {wall_s:.0f} s on 2 "
        f"shared cores (load average {load[0]:.2f} before, {load[1]:.2f} after). Do not edit: "
        "regenerate."
    )
    add("")
    add(
        "Every figure is measured with the flight core (`firmware_sim.core.sim.simulate`), the "
        "kernels the firmware and the plant run, at their default rates (control 400 Hz, RK4 "
        "1200 Hz), on the paper's helix (eqs 31-33) for 100 s from rest on the ground below its "
        "start. A flight **passes** when the vehicle stays upright (tilt under 1.2 rad) and "
        f"within {criterion.max_error_m:g} m of the reference after t = {criterion.settle_s:g} s "
        "(`gcs envelope --max-error`, `--settle`). Fault-free, both controllers fly 1.49 m "
        "behind the reference: the lag k_d·v/k_p of the position PD of eq. (37), which feeds "
        "back velocity rather than velocity error. `tests/e2e/test_envelope_firmware.py` checks "
        "that the same flight run as two processes in lockstep (`firmware-sim --lockstep`) "
        "gives the same metrics, bit for bit. Anti-windup (`SMC_ANTIWINDUP`, not in the paper) "
        "is on unless said otherwise; speed loss means Ω ← (1 − f)·Ω (thrust falls with "
        "(1 − f)²)."
    )
    add("")
    add("## 1. The claims of section 5.3, flown as stated")
    add("")
    add("| controller | gains | faults | paper | measured | command |")
    add("|---|---|---|---|---|---|")
    for claim, metrics in claims:
        add(
            f"| {claim.controller} | {claim.table} | {', '.join(claim.faults)} | {claim.paper} "
            f"| {_verdict(metrics, criterion)} | `{firmware_command(claim)}` |"
        )
    add("")
    add("## 2. Envelope: the largest tolerated fault, against the paper and the analytic bounds")
    add("")
    add(
        "Measured by batched bisection to 0.2 % (`gcs_tools.envelope`); the bounds are those of "
        "`gcs_tools.authority` (section 3). Speed-loss model, the paper's."
    )
    add("")
    add(
        "| controller | gains | scenario | paper | measured | headroom bound | authority "
        "bound | runs out first |"
    )
    add("|---|---|---|---|---|---|---|---|")
    for gain_set in preset_gain_sets():
        for s in SCENARIOS:
            result = found[(gain_set.controller, gain_set.label, s.name, "speed")]
            bound = scenario_bound(s, "speed", gain_set.gains)
            paper = PAPER_ENVELOPE.get((gain_set.controller, gain_set.label, s.name), "—")
            add(
                f"| {gain_set.controller} | {gain_set.label} | {s.title} | {paper} | "
                f"{cell_text(result)} | {_bound_text(bound.headroom)} | "
                f"{_bound_text(bound.authority)} | {bound.binding} |"
            )
    add("")
    add(f"Command: `{envelope_command('speed')}`. The whole table, both fault models:")
    add("")
    add(markdown_table(table))
    add(f"Command: `{envelope_command('both')}`.")
    add("")
    add(f"![tracking error over motor 1 and motor 2 faults]({heatmap_name})")
    add("")
    add(
        "Heat map: max distance from the helix after 10 s over motor 2 (at 20 s) × motor 1 (at "
        "40 s) speed losses; red line: the pass boundary; x: the vehicle fell. Command: "
        f"`{envelope_command('speed', f' --heatmap {heatmap_name} --heatmap-steps {steps}')}`."
    )
    add("")
    add("## 3. Why the figures differ: what each controller can command after a fault")
    add("")
    add(
        "After the faults have struck, holding yaw and a level attitude needs zero torque on "
        "all three axes, so every rotor must deliver the same thrust T_h = m·g/4 = 2.45 N: the "
        "faulty rotor must be *commanded* faster, Ω_cmd = Ω_h/(1 − f) with Ω_h = 212.6 rad/s "
        "(speed loss). **Headroom**: Ω_cmd ≤ Ω_max = 523 rad/s gives f ≤ 1 − Ω_h/Ω_max = "
        "59.35 % for one motor, two, or all (83.5 % for a thrust-effectiveness loss). Ω_min = "
        "125 rad/s never binds (no rotor is commanded below Ω_h), nor does the 15.7 N "
        "collective bound (the rotors deliver 9.8 N; the bound only caps the climb "
        "acceleration at 5.9 m/s²). **Authority**: the controllers cannot see the fault, so the "
        "extra command (through eq. 8: ΔU2 = T_h·((1 − f)⁻² − 1) of roll force for a motor-2 "
        "fault, the same in pitch for motor 1, Q_h·(…) of yaw torque, T_h·ΣD_i of collective) "
        "must come from their robust parts. The regular SMC's switching term gives at most k "
        "per channel (its integrator, k_i = 2 N per rad·s, is far too slow to catch a tilt "
        "that diverges at ~30 rad/s² per newton of shortfall); the cascaded SMC's inner loop "
        "gives k_inner plus its proportional part g⁻¹·c_inner·k_outer."
    )
    add("")
    add("| controller | gains | authority z (N) | roll (N) | pitch (N) | yaw (N·m) |")
    add("|---|---|---|---|---|---|")
    for gain_set in preset_gain_sets():
        values = steady_authority(gain_set.gains)
        add(
            f"| {gain_set.controller} | {gain_set.label} | "
            + " | ".join(f"{v:.3g}" for v in values)
            + " |"
        )
    add("")
    regular2 = found[("regular", "table2", "motor2", "speed")]
    regular6 = found[("regular", "table6", "motor2", "speed")]
    cascaded2 = found[("cascaded", "table2", "pair", "speed")]
    cascaded6 = found[("cascaded", "table6", "pair", "speed")]

    def cover(controller: str, label: str, name: str, model: str = "speed") -> str:
        return _bound_text(
            scenario_bound(scenario(name), model, preset(label, controller)).authority
        )

    def roll_demand(loss: float) -> float:
        losses = np.array([[0.0, loss, 0.0, 0.0]])
        return float(channel_demand(losses, "speed")[0][0, 1])

    r2 = preset("table2", "regular").regular.k
    r6 = preset("table6", "regular").regular.k
    add("What the bounds explain:")
    add("")
    add(
        f"- **Regular SMC, motor 2 (roll axis)**: k_φ = {r2[1]:g} N (Table 2) covers a motor-2 "
        f"speed loss up to {cover('regular', 'table2', 'motor2')}; measured {cell_text(regular2)}. "
        f"Table 6's k_φ = {r6[1]:g} N covers {cover('regular', 'table6', 'motor2')}; measured "
        f"{cell_text(regular6)}. The integrator adds a little. The paper's 40 % (Table 2) and "
        f"56 % (Table 6) on motor 2 need {roll_demand(0.40):.1f} N and {roll_demand(0.56):.1f} N "
        f"of roll command, {roll_demand(0.40) / r2[1]:.1f}× and {roll_demand(0.56) / r6[1]:.1f}× "
        "what these switching gains give; with motor 2 at 40 % the regular SMC falls before "
        "motor 1 is touched (the `pair-m2-40` scenario: 'fails at 0 %')."
    )
    add(
        f"- **Regular SMC, motor 1 (pitch axis)**: k_θ = {r2[2]:g} N (Table 2) and {r6[2]:g} N "
        f"(Table 6) cover {cover('regular', 'table2', 'motor1')} and "
        f"{cover('regular', 'table6', 'motor1')}; measured "
        f"{cell_text(found[('regular', 'table2', 'motor1', 'speed')])} and "
        f"{cell_text(found[('regular', 'table6', 'motor1', 'speed')])}, near the paper's 55 % "
        "and 57 % on motor 1. So the paper's motor-1 figures are consistent with its gains in "
        "this model and its motor-2 figures are not. The paper does not say enough to settle "
        "why (its fault injection, rotor numbering or the units of k in its Simulink model). "
        "One reading fits its Table 2 claim: with the 40 % fault on motor 3 (motor 1's partner "
        "on the pitch axis, where k_θ is large and the two faults' pitch demands partly cancel) "
        "the regular SMC flies 40 % + 55 % (section 1, 'not the paper's' rows); its Table 6 "
        "claim (56 % + 57 %) fails under that reading too."
    )
    tuned_verdict = (
        "raises it"
        if (cascaded6.tolerated or 0.0) > (cascaded2.tolerated or 0.0)
        else "does not raise it"
    )
    add(
        f"- **Cascaded SMC**: measured {cell_text(cascaded2)} (Table 2) and "
        f"{cell_text(cascaded6)} (Table 6) for the paired faults, against the paper's 54-55 % "
        "and 56 %, just under the rotors' headroom bound: its authority (table above) covers "
        "the demand up to or near the headroom, so the rotors' speed limit is what ends it, "
        "which fits the paper's remark that its results are 'the maximum fault value a passive "
        "fault tolerant control SMC can handle'. Tuning under a fault (Table 6) "
        f"{tuned_verdict} here."
    )
    beyond = [
        f"{g.controller} {g.label}, {s.title}"
        for g in preset_gain_sets()
        for s in SCENARIOS
        if (b := scenario_bound(s, "speed", g.gains).authority) is not None
        and (found[(g.controller, g.label, s.name, "speed")].tolerated or 0.0) > b + 0.002
    ]
    if beyond:
        add(
            "- **Above the authority bound**: "
            + "; ".join(beyond)
            + ". The regular SMC's integrator, or the cascaded SMC's outer loop asking for more "
            "velocity while a position or angle error stands, adds command the bound does not "
            "count (section 3's assumptions); none exceeds the headroom bound."
        )
    add(
        "- **All motors (supply drop)**: every set flies the paper's 55 % (section 1); the "
        "envelope is the headroom bound whatever the controller, since the collective channel "
        "has authority to spare."
    )
    add(
        "- **Thrust-effectiveness loss** (eq. 9; second table of section 2): thrust falls with "
        "(1 − f) rather than (1 − f)², so every figure is larger (headroom 83.5 %). Were the "
        "paper's faults thrust losses, the regular SMC's motor-2 bound with Table 2 gains "
        f"would be {cover('regular', 'table2', 'motor2', 'thrust')}, still short of its 40 %."
    )
    add("")
    add("## 4. How much the figures depend on the choices made here")
    add("")
    add("Pass threshold (`gcs envelope --max-error M`), speed loss:")
    add("")
    thresholds = sorted(sensitivity)
    add("| controller | gains | scenario | " + " | ".join(f"{m:g} m" for m in thresholds) + " |")
    add("|---|---|---|" + "---|" * len(thresholds))
    sample = sensitivity[thresholds[0]]
    for index, row in enumerate(sample.rows):
        cells = [cell_text(sensitivity[m].rows[index].result) for m in thresholds]
        add(
            f"| {row.case.gain_set.controller} | {row.case.gain_set.label} | "
            f"{row.case.scenario.title} | " + " | ".join(cells) + " |"
        )
    add("")
    for controller in ("regular", "cascaded"):
        spread = max(
            (sensitivity[thresholds[-1]].rows[i].result.tolerated or 0.0)
            - (sensitivity[thresholds[0]].rows[i].result.tolerated or 0.0)
            for i, row in enumerate(sample.rows)
            if row.case.gain_set.controller == controller
        )
        add(
            f"- {controller}: the tolerated fault moves by at most {percent(spread)} between "
            f"{thresholds[0]:g} and {thresholds[-1]:g} m."
        )
    add("")
    add("Anti-windup off (`SMC_ANTIWINDUP 0`, the paper's free-running integrators), speed loss:")
    add("")
    lookup_free = _row_lookup(free_running)
    add("| controller | gains | scenario | anti-windup on | off |")
    add("|---|---|---|---|---|")
    for row in free_running.rows:
        key = (row.case.gain_set.controller, row.case.gain_set.label, row.case.scenario.name)
        add(
            f"| {key[0]} | {key[1]} | {row.case.scenario.title} | "
            f"{cell_text(found[(*key, 'speed')])} | {cell_text(lookup_free[(*key, 'speed')])} |"
        )
    add("")
    add(
        "Command (for one set): `(cat params/table2-cascaded.parm; echo 'SMC_ANTIWINDUP 0') > "
        "aw0.parm && gcs envelope --gains aw0.parm --scenario pair --scenario all`."
    )
    add("")
    add("## 5. Step-test fitness of Tables 2 and 6 (eqs 24-25)")
    add("")
    add(
        "The paper prints no fitness values, only the gains it found (Tables 2 and 6) on its "
        "step test of section 3.2: from hover at 1 m, +1 m in z and +0.3 rad in φ, θ, ψ. It "
        "does not say whether the four steps were flown together, for how long, or whether the "
        "paper's gains flew it; Fig. 6 shows them together. Fitness_i = 1/(MSE_i + 0.1), at "
        "most 10 per channel, 40 in total, measured with `firmware_sim.core.fitness` at 400 Hz "
        "(RK4 1200 Hz) for each reading below; 'falls' is a tilt past 1.2 rad in a flight of "
        "the test. A fallen flight's figure here is computed from its errors; the tuner scores "
        "the channels scored on a fallen flight 0."
    )
    add("")
    add("| reading | " + " | ".join(f"{c} {t}" for c, t in fitness_columns(fitness)) + " |")
    add("|---|" + "---|" * len(fitness_columns(fitness)))
    for reading, rows in fitness.items():
        cells = [
            f"{values.sum():.2f}" + ("" if upright else " falls")
            for values, upright in rows.values()
        ]
        add(f"| {reading} | " + " | ".join(cells) + " |")
    add("")
    add(
        "Only three readings keep the paper's step sizes and are flown by all four presets: "
        "'separate' (each step on a flight of its own, four flights per gain set), the "
        "default 'height-apart' (the height step on one flight, the three attitude steps "
        "together on another: two flights), and the simultaneous test with 0.1 rad attitude "
        "steps, which changes the paper's step size. With all four steps together the 1 m "
        "height step saturates the collective thrust and leaves no rotor-speed difference for "
        "the 0.3 rad tilt steps; flying the attitude steps 1 s or 2 s after the height step "
        "on the same flight still fails the cascaded SMC with Table 2 gains (its climb is the "
        "slowest: the lowest z fitness), and a longer flight only gives a fall more time. "
        "`gcs tune` flies 'height-apart' by default: the paper's step sizes, the coupling "
        "between the three attitude steps of Fig. 6 kept, the height step from hover as in "
        "Fig. 6, half the cost of 'separate', and Table 2's and Table 6's gains fly it. "
        "Per channel on the default test:"
    )
    add("")
    add("| controller | gains | " + " | ".join(f"fitness {c}" for c in CHANNELS) + " | total |")
    add("|---|---|" + "---|" * (len(CHANNELS) + 1))
    default_rows = next(iter(fitness.values()))
    for (controller, label), (values, _) in default_rows.items():
        add(
            f"| {controller} | {label} | "
            + " | ".join(f"{v:.3f}" for v in values)
            + f" | {values.sum():.3f} |"
        )
    add("")
    add(
        'Command: `python -c "from firmware_sim.core import fitness, gains; '
        "print(fitness.step_test_fitness(gains.preset('table2', 'regular').to_vector()))\"` "
        "(`fitness.StepTest(steps='simultaneous', attitude_delay_s=1.0, duration_s=3.0)` and so "
        "on for the other readings; `gcs tune --steps ... --attitude-delay ... --duration ...`). "
        "See the docstring of `firmware_sim.core.fitness`."
    )
    add("")
    add("## 6. Gains found by this project's ESA (`gcs tune`)")
    add("")
    add(
        "Section 5.2 asks whether tuning under a fault raises the tolerance. Here each controller "
        f"is tuned from Table 2 with `gcs tune` (seed {TUNING_SEED}, default options: the step "
        f"test above, {StepTest().duration_s:g} s, {StepTest().steps}) fault-free and with 30 % "
        "speed loss on motor 1 from the start (the paper's Table 6 condition), and the result "
        "flown through the envelope. Fitness: the tuner's total on its step test (Table 2's in "
        "brackets; a channel scored on a fallen flight scores 0)."
    )
    add("")
    tuned_found = _row_lookup(tuned_table)
    add(
        "| controller | tuned under | fitness | "
        + " | ".join(s.title for s in SCENARIOS)
        + " | command |"
    )
    add("|---|---|---|" + "---|" * len(SCENARIOS) + "---|")
    for entry in tuned:
        g = entry.gain_set
        if entry.flies:
            cells = [
                cell_text(tuned_found[(g.controller, g.label, s.name, "speed")]) for s in SCENARIOS
            ]
        else:
            cells = ["no set of the run flies the step test (`gcs tune` exits 4)"]
            cells += ["—"] * (len(SCENARIOS) - 1)
        fault_option = f" --fault {entry.fault}" if entry.fault else ""
        add(
            f"| {g.controller} | {entry.fault or 'no fault'} | "
            + (f"{entry.fitness:.2f}" if entry.flies else "falls")
            + f" ({entry.start_fitness:.2f}) | "
            + " | ".join(cells)
            + f" | `gcs tune --controller "
            f"{g.controller} --seed {entry.seed}{fault_option} --out {g.label}.parm && gcs "
            f"envelope --gains {g.label}.parm` |"
        )
    add("")
    strays = [
        f"{r.case.gain_set.controller} {r.case.gain_set.label}, {r.case.scenario.title}: fails "
        f"at {percent(r.result.first_failure or 0.0)} but passes at "
        + ", ".join(percent(m) for m in r.result.non_monotone)
        for r in tuned_table.rows
        if r.result.non_monotone
    ]
    if strays:
        add("Non-monotone (reported, not bisected over): " + "; ".join(strays) + ".")
        add("")
    regular_tuned = [t for t in tuned if t.gain_set.controller == "regular" and t.flies]
    if regular_tuned:
        first = regular_tuned[0]
        k = first.gain_set.gains.regular.k
        result = tuned_found[("regular", first.gain_set.label, "motor2", "speed")]
        add(
            f"The ESA's regular set ({first.fault or 'fault-free'}) has k_φ = {k[1]:.3g} N and "
            f"k_θ = {k[2]:.3g} N instead of Table 2's 0.916 and 7.86, and tolerates "
            f"{cell_text(result)} on motor 2 (Table 2's gains: {cell_text(regular2)}; the "
            "paper claims 40 %): the roll switching gain the tuner picks, not the printed "
            "one, bounds the regular SMC's motor-2 tolerance (section 3). Step-test fitness "
            "and envelope need not move together (the step test scores tracking, the envelope "
            "is bounded by switching authority and headroom): the search keeps any k_φ that "
            "tracks the 0.3 rad step well, and a seed or budget may return a small one."
        )
        add("")
    add("## 7. What is not reproduced")
    add("")
    add(
        "- The regular SMC's motor-2 tolerance (paper 40 % and 56 %; here "
        f"{cell_text(regular2)} and {cell_text(regular6)}), and with it the paper's conclusion "
        "that the regular SMC tuned under a fault matches the cascaded one tuned without: "
        "bounded by its roll switching gain (section 3)."
    )
    add(
        "- The paper's Simulink details (solver, rates, how the fault enters, the integrators' "
        "behaviour at the speed limits) are not given; here: RK4 at 1200 Hz, control at 400 Hz, "
        "speed scaled after the mixer's clamp, conditional-integration anti-windup."
    )
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Measure everything and write the report; return the exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m gcs_tools.reproduction", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"default {DEFAULT_OUT}")
    parser.add_argument("--heatmap-steps", type=int, default=17, help="per axis (default 17)")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    began = time.perf_counter()
    flight = HelixFlight()
    criterion = TrackingCriterion()

    def say(text: str) -> None:
        print(f"[{time.perf_counter() - began:5.1f} s] {text}", file=sys.stderr, flush=True)

    say("flying the paper's claims")
    claims = fly_claims(flight, criterion)
    gain_sets = preset_gain_sets()
    say("envelope, both fault models")
    table = compute_envelope(
        envelope_cases(gain_sets, SCENARIOS, ("speed", "thrust")), flight, criterion
    )
    say("threshold sensitivity")
    sample_cases = [
        case
        for case in envelope_cases(gain_sets, [scenario("motor2"), scenario("pair")])
        if (case.gain_set.controller == "regular") == (case.scenario.name == "motor2")
    ]
    sensitivity = {
        m: compute_envelope(sample_cases, flight, TrackingCriterion(max_error_m=m))
        for m in (2.0, 3.0, 5.0, 10.0)
    }
    say("anti-windup off")
    free_sets = [GainSet(g.label, replace(g.gains, anti_windup=False)) for g in gain_sets]
    free_running = compute_envelope(
        envelope_cases(free_sets, [scenario("pair"), scenario("all")]), flight, criterion
    )
    say("step-test fitness")
    fitness: dict[str, dict[tuple[str, str], tuple[np.ndarray, bool]]] = {}
    for reading, test in STEP_READINGS:
        measured = step_test_fitness(np.stack([g.gains.to_vector() for g in gain_sets]), test)
        fitness[reading] = {  # from the errors, fallen or not: the table says which fell
            (g.controller, g.label): (fitness_from_mse(measured.mse[i]), bool(measured.upright[i]))
            for i, g in enumerate(gain_sets)
        }
    say("ESA tuning (gcs tune) and the tuned sets' envelope")
    tuned = tune_sets()
    tuned_table = compute_envelope(
        envelope_cases([t.gain_set for t in tuned if t.flies], SCENARIOS), flight, criterion
    )
    say("heat maps")
    heatmap = args.out.with_name(args.out.stem + "-heatmap.png")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    grids = [tracking_grid(g, "speed", args.heatmap_steps, flight, criterion) for g in gain_sets]
    write_heatmap(grids, heatmap, criterion)
    wall = time.perf_counter() - began
    text = render(
        claims, table, sensitivity, free_running, fitness, tuned, tuned_table, heatmap.name,
        args.heatmap_steps, wall,
        (load_before, os.getloadavg()[0]),
    )  # fmt: skip
    args.out.write_text(text, encoding="utf-8")
    say(f"wrote {args.out} and {heatmap}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
