"""``gcs tune``: tune a sliding-mode controller with the ESA; write a ``.parm`` the vehicle loads.

    gcs tune [--controller regular|cascaded] [--seed N] [--start table2|table6|FILE.parm]
        [--from-vehicle] [--apply] [--fault SPEC]... [--duration S]
        [--steps height-apart|simultaneous|separate] [--attitude-delay S]
        [--loop-rate-hz N] [--sim-rate-hz N] [--schedule joint|angles-then-height]
        [--pairing index|best] [--box stable|paper] [--generations N] [--patience N]
        [--population-cap N]
        [--final-top K] [--no-seed-start] [--without-integrator] [--angles-phase-height-step]
        [--eps-meaning improvement|threshold] [--esa NAME=VALUE]... [--out FILE.parm]
        [--report FILE.json] [--quiet]

The search (``gcs_tools.tuning.tuner``) starts from a gain set: a preset, a ``.parm`` file, or,
with ``--from-vehicle``, the gains the vehicle at ``--connect`` holds now (read with the
parameter protocol; its LOOP_RATE_HZ and SIM_RATE_HZ become the step test's rates unless
given). The SMC_TYPE of the vehicle or of the ``--start`` file is the controller unless
``--controller`` says otherwise (for a preset: regular). The result is written as a ``.parm``
holding SMC_TYPE, SMC_ANTIWINDUP and the tuned controller's gains (``gcs params load`` or
``firmware-sim --params-file`` take it), and a JSON report beside it (seed, options, start and
best gains, fitness per channel, generations, extinctions, wall time). ``--apply`` then sets the
values that differ on the vehicle with PARAM_SET (``vehicle.params.load``).

A flight that falls scores 0 on the channels scored on it (``core.fitness``), and the result
is the best candidate that flies; when no candidate of the whole run flies (not the start set,
not any set the search flew whole, not any final combination), the run says so on stderr,
writes the JSON report but no ``.parm``, and exits with status 4.

Progress goes to stderr (a line rewritten per generation: phase, generation, population per
space, best fitness per space); the summary to stdout. Exit status: 0 done, 1 failed (vehicle
refused, file unwritable), 2 a bad option (the message names the value), 3 a timeout, 4 no
gain set of the run flies the step test.

``gcs`` registers the parser with :func:`add_parser` and calls :func:`run` after parsing
(``gcs_tools.cli``'s handler pattern), so at module level this imports the standard library
only: the flight core (numpy, numba), the parameters and the tuner are imported by the
functions that use them, pymavlink only with ``--from-vehicle`` or ``--apply``.

Must not import: ``firmware_sim`` beyond ``core`` and ``parameters``; prints only from ``run``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from firmware_sim.core.errors import ConfigError, FcsimError
from gcs_tools.envelope_cli import PRESET_NAMES
from gcs_tools.errors import (
    EXIT_FAILED,
    EXIT_NO_FLYING_SET,
    EXIT_OK,
    EXIT_TIMEOUT,
    EXIT_USAGE,
    GcsTimeoutError,
)

if TYPE_CHECKING:
    import numpy as np

    from firmware_sim.core.gains import ControllerGains
    from gcs_tools.tuning.esa import GenerationReport
    from gcs_tools.tuning.tuner import TuneOptions, TuneResult

CONTROLLERS = ("regular", "cascaded")
BAR_WIDTH = 20


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``tune`` under the ``gcs`` subcommands."""
    tune_parser = commands.add_parser(
        "tune",
        help="tune an SMC with the ESA on the step test; write a .parm (offline or from a vehicle)",
        description="Tune the regular or cascaded SMC with the ecological systems algorithm "
        "on the step test of section 3.2 (fitness of eqs 24-25).",
    )
    add = tune_parser.add_argument
    add(
        "--controller",
        default=None,
        help="regular or cascaded (default regular, or the vehicle's SMC_TYPE with --from-vehicle)",
    )
    add("--seed", default="1", help="random seed (default 1); the same seed repeats a run")
    add(
        "--start",
        default=None,
        metavar="PRESET|FILE",
        help=f"start gains: {', '.join(PRESET_NAMES)} or a .parm file (default table2)",
    )
    add(
        "--from-vehicle",
        action="store_true",
        help="start from the gains the vehicle at --connect holds now",
    )
    add(
        "--apply",
        action="store_true",
        help="write the result to the vehicle at --connect with PARAM_SET",
    )
    add(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="tune under a motor fault, e.g. motor1:speed:0.3 (section 5.2)",
    )
    add("--duration", default=None, metavar="S", help="step test length (default 2 s)")
    add(
        "--steps",
        default="height-apart",
        help="height-apart (default: the height step on one flight, the attitude steps on "
        "another), simultaneous (all four on one flight, Fig. 6) or separate (one per channel)",
    )
    add(
        "--attitude-delay",
        default=None,
        metavar="S",
        help="with --steps simultaneous: the attitude steps S seconds after the height step",
    )
    add("--loop-rate-hz", default=None, help="controller rate (default 400, or the vehicle's)")
    add("--sim-rate-hz", default=None, help="plant rate (default 1200, or the vehicle's)")
    add("--schedule", default="", help="joint or angles-then-height (default: the paper's)")
    add("--pairing", default="index", help="index (default) or best")
    add("--box", default="stable", help="stable (default) or paper (Tables 3-5 as printed)")
    add("--generations", default="20", help="cap on generations per phase (default 20)")
    add(
        "--patience",
        default="10",
        help="end a phase after N generations without a better place (default 10)",
    )
    add(
        "--population-cap",
        default="12",
        help="at most N aphids per space at the start (default 12; 0: Tables 3-5's 80/20/100)",
    )
    add("--final-top", default="2", help="best places per space in the final joint flight")
    add(
        "--no-seed-start",
        action="store_true",
        help="do not put an aphid at the start gains (search from random places only)",
    )
    add(
        "--without-integrator",
        action="store_true",
        help="regular SMC: search with k_i = 0, as the paper did (result keeps k_i)",
    )
    add(
        "--angles-phase-height-step",
        action="store_true",
        help="angles-then-height: keep the height step while the angles are searched",
    )
    add("--eps-meaning", default="improvement", help="improvement (default) or threshold")
    add(
        "--esa",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override an ESA constant, e.g. prey_population=40 (repeatable)",
    )
    add("--out", type=Path, default=None, help="result .parm (default logs/tune-CTRL-SEED.parm)")
    add("--report", type=Path, default=None, help="JSON report (default beside --out)")
    add("--quiet", action="store_true", help="no progress bar")
    tune_parser.set_defaults(handler="gcs_tools.tune_cli:run")


class TuneUsageError(ConfigError):
    """A bad option: exit status 2."""


def _integer(text: str, option: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise TuneUsageError(f"{option} {text!r} is not a whole number") from None
    if value < minimum:
        raise TuneUsageError(f"{option} {value} must be at least {minimum}")
    return value


def _number(text: str, option: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise TuneUsageError(f"{option} {text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise TuneUsageError(f"{option} {text!r} must be a positive number")
    return value


def _choice(text: str, option: str, choices: tuple[str, ...]) -> str:
    if text not in choices:
        raise TuneUsageError(f"{option} {text!r} is not one of {', '.join(choices)}")
    return text


def _esa_overrides(items: list[str]) -> tuple[tuple[str, float], ...]:
    out = []
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise TuneUsageError(f"--esa {item!r} is not NAME=VALUE")
        try:
            number = float(value)
        except ValueError:
            raise TuneUsageError(f"--esa {item!r}: {value!r} is not a number") from None
        out.append((name.strip(), number))
    return tuple(out)


def _start_gains(spec: str | None) -> tuple[ControllerGains, str]:
    """Start gains from a preset name or a .parm file (on top of the parameter defaults)."""
    from firmware_sim.core.gains import PRESETS
    from firmware_sim.parameters.controller import controller_gains
    from firmware_sim.parameters.definitions import PARAMETERS
    from firmware_sim.parameters.parm import read_parm

    name = spec or "table2"
    if name in PRESETS:
        return PRESETS[name], name
    path = Path(name)
    if not path.exists():
        presets = ", ".join(PRESETS)
        raise TuneUsageError(f"--start {name!r} is neither a preset ({presets}) nor a file")
    values: dict[str, float | int] = {spec.name: spec.default for spec in PARAMETERS}
    for entry in read_parm(path):
        values[entry.name] = entry.value
    return controller_gains(values), str(path)


def _options(args: argparse.Namespace, controller: str, rates: tuple[int, int]) -> TuneOptions:
    from firmware_sim.core.faults import parse_fault
    from firmware_sim.core.fitness import STEP_MODES, StepTest
    from gcs_tools.tuning.esa import EPS_MEANINGS
    from gcs_tools.tuning.tuner import BOXES, PAIRINGS, SCHEDULES, TuneOptions

    steps = _choice(args.steps, "--steps", STEP_MODES)
    delay = 0.0
    if args.attitude_delay is not None:
        if steps != "simultaneous":
            raise TuneUsageError(
                f"--attitude-delay {args.attitude_delay} needs --steps simultaneous, not {steps!r}"
            )
        delay = _number(args.attitude_delay, "--attitude-delay")
    test = StepTest(
        duration_s=_number(args.duration, "--duration") if args.duration else 2.0,
        steps=steps,
        attitude_delay_s=delay,
        loop_rate_hz=rates[0],
        sim_rate_hz=rates[1],
    )
    return TuneOptions(
        controller=controller,
        test=test,
        schedule=_choice(args.schedule, "--schedule", ("", *SCHEDULES)),
        pairing=_choice(args.pairing, "--pairing", PAIRINGS),
        box=_choice(args.box, "--box", BOXES),
        generations=_integer(args.generations, "--generations", 0),
        patience=_integer(args.patience, "--patience", 0),
        faults=tuple(parse_fault(spec) for spec in args.fault),
        final_top=_integer(args.final_top, "--final-top", 1),
        seed_start=not args.no_seed_start,
        tune_without_integrator=args.without_integrator,
        angles_phase_height_step=args.angles_phase_height_step,
        eps_meaning=_choice(args.eps_meaning, "--eps-meaning", EPS_MEANINGS),
        esa_overrides=_esa_overrides(args.esa),
        population_cap=_integer(args.population_cap, "--population-cap", 0),
    )


class ProgressBar:
    """One stderr line per generation, rewritten in place on a terminal."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.terminal = stream.isatty()
        self.phase = ""

    def __call__(self, phase: str, report: GenerationReport) -> None:
        if self.phase and phase != self.phase and self.terminal:
            self.stream.write("\n")
        self.phase = phase
        done = report.generation / report.generations if report.generations else 1.0
        filled = round(BAR_WIDTH * done)
        populations = " ".join(
            "x" if extinct else str(n)
            for n, extinct in zip(report.populations, report.extinct, strict=True)
        )
        best = " ".join(f"{f:.3f}" for f in report.best_fitness)
        line = (
            f"tune {phase:<7} gen {report.generation:>3}/{report.generations} "
            f"[{'#' * filled}{'.' * (BAR_WIDTH - filled)}] pop {populations}  best {best}"
        )
        self.stream.write(("\r" + line) if self.terminal else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.phase and self.terminal:
            self.stream.write("\n")
            self.stream.flush()


def result_parameters(result: TuneResult, controller: str) -> dict[str, float | int]:
    """What the result ``.parm`` holds: SMC_TYPE, SMC_ANTIWINDUP, the tuned SMC's gains."""
    from firmware_sim.parameters.controller import parameter_values
    from firmware_sim.parameters.definitions import CASCADED_NAMES, REGULAR_NAMES

    values = parameter_values(result.gains)
    names = REGULAR_NAMES if controller == "regular" else CASCADED_NAMES
    wanted = {"SMC_TYPE", "SMC_ANTIWINDUP", *(n for group in names.values() for n in group)}
    return {name: value for name, value in values.items() if name in wanted}


def report_data(
    result: TuneResult,
    options: TuneOptions,
    seed: int,
    start: ControllerGains,
    start_source: str,
    parm_path: Path,
    argv: list[str],
) -> dict[str, object]:
    """The JSON report of a run."""
    import importlib.metadata

    from firmware_sim.core.smc import CHANNELS
    from gcs_tools.tuning.tuner import gains_summary

    controller = options.controller

    def channels(values: np.ndarray) -> dict[str, float]:
        return {name: float(v) for name, v in zip(CHANNELS, values, strict=True)}

    return {
        "version": importlib.metadata.version("fcsim"),
        "command": ["gcs", *argv],
        "seed": seed,
        "options": options.describe(),
        "start": {
            "source": start_source,
            "gains": gains_summary(start, controller),
            "fitness": channels(result.start_fitness.fitness[0]),
            "total_fitness": float(result.start_fitness.total[0]),
            "upright": bool(result.start_fitness.upright[0]),
        },
        "chosen": result.chosen,
        "best_gains": gains_summary(result.gains, controller),
        "fitness": channels(result.fitness.fitness[0]),
        "mse": channels(result.fitness.mse[0]),
        "total_fitness": float(result.fitness.total[0]),
        "upright": bool(result.fitness.upright[0]),
        "phases": [
            {
                "name": phase.name,
                "generations": phase.result.generations,
                "stopped": phase.result.stopped,
                "simulations": phase.result.evaluate_calls,
                "flights": phase.simulated_flights,
                "spaces": {
                    space.space.name: {
                        "best_fitness": space.best_fitness,
                        "best_position": dict(
                            zip(space.space.labels, map(float, space.best_position), strict=True)
                        ),
                        "extinct_generation": space.extinct_generation,
                        "evaluations": space.evaluations,
                        "population": space.population,
                    }
                    for space in phase.result.spaces
                },
            }
            for phase in result.phases
        ],
        "generations": sum(phase.result.generations for phase in result.phases),
        "simulations": result.simulations,
        "flights": result.simulated_flights,
        "wall_s": result.wall_s,
        "parm": str(parm_path) if result.flies else None,
    }


def run(args: argparse.Namespace, argv: list[str] | None = None) -> int:
    """The ``gcs tune`` handler: tune, write the ``.parm`` and the report; the exit status."""
    from firmware_sim.core.faults import parse_fault
    from firmware_sim.core.gains import PRESETS
    from firmware_sim.core.smc import CHANNELS
    from firmware_sim.parameters.controller import controller_gains
    from firmware_sim.parameters.parm import write_parm
    from gcs_tools.tuning.esa import EsaError
    from gcs_tools.tuning.tuner import tune

    try:
        seed = _integer(args.seed, "--seed", 0)
        if args.controller is not None:
            _choice(args.controller, "--controller", CONTROLLERS)
        for spec in args.fault:
            parse_fault(spec)
        rates = (
            _integer(args.loop_rate_hz, "--loop-rate-hz", 1) if args.loop_rate_hz else None,
            _integer(args.sim_rate_hz, "--sim-rate-hz", 1) if args.sim_rate_hz else None,
        )
        if args.from_vehicle and args.start is not None:
            raise TuneUsageError("--start and --from-vehicle both name the start gains; give one")
        vehicle_values: dict[str, float] | None = None
        if args.from_vehicle:
            from gcs_tools.vehicle_cli import connect  # pymavlink: only to talk to a vehicle

            with connect(args) as vehicle:
                vehicle_values = vehicle.params.all()
            start = controller_gains(vehicle_values)
            start_source = f"vehicle {args.connect}"
        else:
            start, start_source = _start_gains(args.start)
        from_preset = not args.from_vehicle and start_source in PRESETS
        controller = args.controller or ("regular" if from_preset else start.controller)
        known = vehicle_values or {}
        loop_rate = rates[0] or int(known.get("LOOP_RATE_HZ", 400))
        sim_rate = rates[1] or int(known.get("SIM_RATE_HZ", 1200))
        options = _options(args, controller, (loop_rate, sim_rate))
        out = args.out or Path("logs") / f"tune-{controller}-{seed}.parm"
        report_path = args.report or out.with_suffix(".json")
        for path in (out, report_path):
            if not path.parent.is_dir():
                raise TuneUsageError(f"cannot write {path}: directory {path.parent} does not exist")
    except (TuneUsageError, ConfigError, EsaError) as error:
        print(f"gcs tune: {error}", file=sys.stderr)
        return EXIT_USAGE
    except GcsTimeoutError as error:
        print(f"gcs tune: {error}", file=sys.stderr)
        return EXIT_TIMEOUT
    except (FcsimError, OSError) as error:
        print(f"gcs tune: {error}", file=sys.stderr)
        return EXIT_FAILED
    bar = None if args.quiet else ProgressBar(sys.stderr)
    started = time.perf_counter()
    try:
        result = tune(start, options, seed, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    values = result_parameters(result, controller)
    header = (
        f"gcs tune {controller} SMC, seed {seed}, start {start_source}; step-test fitness "
        + " ".join(f"{c} {f:.6f}" for c, f in zip(CHANNELS, result.fitness.fitness[0], strict=True))
        + f" (total {float(result.fitness.total[0]):.6f})"
    )
    try:
        if result.flies:  # a set that falls is never written where a vehicle would load it
            write_parm(out, values, header)
        data = report_data(result, options, seed, start, start_source, out, list(argv or []))
        data["wall_s_total"] = time.perf_counter() - started
        report_path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    except OSError as error:
        print(f"gcs tune: {error}", file=sys.stderr)
        return EXIT_FAILED
    if not result.flies:
        print(
            f"gcs tune: no gain set of the run flies the step test: the start set "
            f"({start_source}) and every candidate of {result.simulated_flights} step-test "
            f"flights fell (tilt past 1.2 rad); {out} not written, report in {report_path}",
            file=sys.stderr,
        )
        return EXIT_NO_FLYING_SET
    fitness = result.fitness
    print(
        f"tuned {controller} SMC in {result.wall_s:.2f} s: "
        f"{sum(p.result.generations for p in result.phases)} generations, "
        f"{result.simulated_flights} step-test flights; result {result.chosen}"
    )
    for label, scored in (("start", result.start_fitness), ("tuned", fitness)):
        per_channel = " ".join(
            f"{c} {f:.4f}" for c, f in zip(CHANNELS, scored.fitness[0], strict=True)
        )
        upright = "" if scored.upright[0] else " (falls)"
        print(f"{label} fitness: {per_channel}  total {float(scored.total[0]):.4f}{upright}")
    for phase in result.phases:
        for space in phase.result.spaces:
            if space.extinct_generation is not None:
                print(
                    f"{phase.name}: the {space.space.name} aphids went extinct at generation "
                    f"{space.extinct_generation} (its best so far is kept)"
                )
    print(f"wrote {out} and {report_path}")
    if args.apply:
        from gcs_tools.vehicle_cli import connect

        try:
            with connect(args) as vehicle:
                changes = vehicle.params.load(out)
        except GcsTimeoutError as error:
            print(f"gcs tune: {error}", file=sys.stderr)
            return EXIT_TIMEOUT
        except FcsimError as error:
            print(f"gcs tune: {error}", file=sys.stderr)
            return EXIT_FAILED
        print(f"applied to the vehicle: {len(changes)} parameter(s) changed")
    return EXIT_OK
