"""``gcs envelope``: the fault-tolerance envelope of section 5.3 on the command line (offline).

    gcs envelope [--controller regular|cascaded ...] [--gains table2|table6|FILE.parm ...]
        [--fault-model speed|thrust|both] [--scenario NAME ...] [--max-error M] [--settle S]
        [--duration S] [--resolution F] [--grid N] [--candidates K]
        [--ftc passive|reallocate|bank|relaxed]
        [--markdown FILE] [--json FILE] [--heatmap FILE.png] [--heatmap-steps N]
    gcs envelope --detection [--controller ...] [--gains ...] [--ftc MODE] [--duration S]
        [--noise POS,VEL,ATT,RATE [--seeds N]] [--markdown FILE] [--estimate-plot FILE.png]
    gcs envelope --latency [--delay-on state|command|both] [--max-delay-ticks N]
        [--controller ...] [--gains ...] [--max-error M] [--settle S] [--duration S]
        [--markdown FILE] [--json FILE]

Every controller × gain set × scenario × fault model is searched at once, one batched
simulation per round (``gcs_tools.envelope``). No vehicle is involved: this is the flight core
run in process, the same kernels the firmware and the plant run. The markdown table goes to
stdout (and ``--markdown``), progress to stderr.

``--ftc MODE`` flies every flight with ``core.ftc``'s fault tolerance in that mode (default
passive, the paper's controllers); ``bank`` switches to Table 6's set of the same controller
on detection. ``--detection`` reports the estimator instead (``gcs_tools.detection``): time
to detect, isolation, magnitude error and false alarms as a markdown table, and with
``--estimate-plot`` the estimate against the truth (docs/active-ftc.md). ``--noise`` flies
each of its flights with sensor noise of those standard deviations (m, m/s, rad, rad/s;
``core.sensors``, the firmware's SIM_NOISE_*) once per seed 0..N − 1 (``--seeds``, default
100), and the table counts over the seeds.

``--latency`` searches the other axis: the largest control-loop delay in ticks (and ms) each
gain set tolerates on the helix, without faults and with the paper's two, on the state the
controller sees (``firmware-sim --link-delay-ticks``) or the command the plant gets
(``--command-delay-ticks``), with the same pass criterion (docs/latency.md).

A ``.parm`` file is read over the vehicle's parameter defaults (as the vehicle would load it),
so a file holding only one controller's gains (``params/table6-regular.parm``) is enough; its
SMC_TYPE selects the controller unless ``--controller`` is given, and its LOOP_RATE_HZ and
SIM_RATE_HZ set the flight's rates.

Must not import: ``firmware_sim`` beyond ``core`` and ``parameters``; pymavlink.
"""

import argparse
import functools
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs_tools.cli_common import finite_number
from gcs_tools.errors import EXIT_OK, GcsUsageError

if TYPE_CHECKING:  # the flight core pulls numba; ``gcs`` imports this module for every command
    from gcs_tools.detection import SensorNoise
    from gcs_tools.envelope import (
        EnvelopeTable,
        GainSet,
        HelixFlight,
        LatencyTable,
        TrackingCriterion,
    )

CONTROLLERS = ("regular", "cascaded")
PRESET_NAMES = ("table2", "table6")
"""``core.gains.PRESETS`` (a unit test pins the copy: importing it here would pull numba)."""
FAULT_MODEL_NAMES = ("speed", "thrust")
"""``envelope.FAULT_MODELS``."""
SCENARIO_HELP = {
    "pair": "motor 2 at 20 s + motor 1 at 40 s, equal",
    "pair-m2-40": "motor 2 40 %% at 20 s + motor 1 at 40 s",
    "motor1": "motor 1 at 40 s",
    "motor2": "motor 2 at 20 s",
    "all": "all motors at 40 s",
    "motor1-total": "motor 1 lost at 40 s (pass/fail)",
    "ramp": "motor 1 ramp over 10 s from 40 s",
    "intermittent": "motor 1 on/off every 2 s from 40 s",
}
"""``envelope.ALL_SCENARIOS`` by name (pinned by a unit test); the first five are the default
table's (``envelope.SCENARIOS``)."""
DEFAULT_SCENARIO_COUNT = 5
FTC_MODE_NAMES = ("passive", "reallocate", "bank", "relaxed")
"""``core.ftc.FTC_MODES`` (pinned by a unit test)."""


def _number(kind: type[float] | type[int], lower: float, text: str) -> float:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value >= lower):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite and >= {lower:g}")
    return value


DEFAULT_NOISE_SEEDS = 100
"""``--seeds`` by default: a false-alarm count over 100 noisy flights of each kind."""


def _noise(text: str) -> "SensorNoise":
    """``--noise POS,VEL,ATT,RATE``: four standard deviations, each finite and >= 0."""
    from gcs_tools.detection import SensorNoise

    parts = text.split(",")
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not four standard deviations POS,VEL,ATT,RATE (m, m/s, rad, rad/s)"
        )
    values = [_number(float, 0.0, part.strip()) for part in parts]
    return SensorNoise(*values)


def _ftc_param(text: str) -> tuple[str, float]:
    """``--ftc-param NAME=VALUE``: a parameter name and a finite number; the name and the
    range are checked with the flight (:func:`_flight`, ``core.ftc.ftc_config``)."""
    name, equals, value = text.partition("=")
    name = name.strip().upper()
    if not equals or not name:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    try:
        return name, finite_number(value)
    except argparse.ArgumentTypeError as error:
        raise argparse.ArgumentTypeError(f"{name} value {error}") from None


def add_parser(commands: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Register ``envelope`` under the ``gcs`` subcommands; unset options mean the library's
    defaults (``TrackingCriterion``, ``HelixFlight``, ``SearchOptions``), which the help quotes."""
    parser = commands.add_parser(
        "envelope",
        help="largest motor fault each controller survives on the helix (offline, section 5.3)",
        description=(
            "Batched bisection of the largest fault magnitude at which the vehicle still "
            "tracks the paper's helix, per controller, gain set, scenario and fault model."
        ),
    )
    parser.add_argument(
        "--controller",
        action="append",
        choices=CONTROLLERS,
        default=None,
        help="SMC to search (repeatable; default cascaded, or a .parm file's SMC_TYPE)",
    )
    parser.add_argument(
        "--gains",
        action="append",
        default=None,
        metavar="SET",
        help=f"{' or '.join(PRESET_NAMES)} or a .parm file (repeatable; default table2)",
    )
    parser.add_argument(
        "--fault-model",
        choices=(*FAULT_MODEL_NAMES, "both"),
        default="speed",
        help="speed: loss of motor speed (the paper's); thrust: loss of thrust effectiveness",
    )
    parser.add_argument(
        "--scenario",
        action="append",
        choices=tuple(SCENARIO_HELP),
        default=None,
        help="; ".join(f"{k}: {v}" for k, v in SCENARIO_HELP.items())
        + " (repeatable; default the paper's five: "
        + ", ".join(list(SCENARIO_HELP)[:DEFAULT_SCENARIO_COUNT])
        + ")",
    )
    parser.add_argument(
        "--ftc",
        choices=FTC_MODE_NAMES,
        default="passive",
        help="fault tolerance every flight flies (core.ftc): passive (the paper's, default), "
        "reallocate (mix with the estimated effectiveness), bank (also switch to Table 6's "
        "gains on detection), relaxed",
    )
    parser.add_argument(
        "--ftc-param",
        action="append",
        type=_ftc_param,
        default=[],
        metavar="NAME=VALUE",
        help="an estimator parameter every flight flies with, as the vehicle would "
        "(FTC_FORGET, FTC_THRESH, FTC_PERSIST, ...: params/PARAMETERS.md; repeatable; "
        "default the vehicle's defaults)",
    )
    parser.add_argument(
        "--detection",
        action="store_true",
        help="instead of the envelope: the estimator's detection figures (time to detect, "
        "isolation, magnitude error, false alarms) on the paper's faults, the envelope "
        "scenarios at fixed magnitudes and fault-free flights, as a markdown table",
    )
    numbers = (
        (
            "--max-error",
            float,
            1e-9,
            "M",
            "pass: within M m of the helix after the settle time (default 3)",
        ),
        ("--settle", float, 0.0, "S", "end of the take-off transient, s (default 10)"),
        ("--duration", float, 1e-3, "S", "seconds of helix per flight (default 100)"),
        ("--resolution", float, 1e-6, "F", "final bracket width as a fraction (default 0.002)"),
        (
            "--grid",
            int,
            2,
            "N",
            "first-round grid points over [0, 1], the monotonicity check (default 17)",
        ),
        (
            "--candidates",
            int,
            0,
            "K",
            "magnitudes per bracket in later rounds, 1 is bisection (default 0: enough to "
            "give every core a flight)",
        ),
        ("--heatmap-steps", int, 2, "N", "heat-map grid points per axis over [0, 1] (default 21)"),
    )
    for flag, kind, lower, metavar, text in numbers:
        parser.add_argument(
            flag,
            type=functools.partial(_number, kind, lower),
            default=None,
            metavar=metavar,
            help=text,
        )
    latency = parser.add_argument_group("latency axis")
    latency.add_argument(
        "--latency",
        action="store_true",
        help="search the largest control-loop delay (ticks, ms) each gain set tolerates, "
        "without faults and with the paper's two, instead of fault magnitudes",
    )
    latency.add_argument(
        "--delay-on",
        choices=("state", "command", "both"),
        default="state",
        help="with --latency: delay the state the controller sees (default), the command the "
        "plant gets, or search both",
    )
    latency.add_argument(
        "--max-delay-ticks",
        type=functools.partial(_number, int, 1),
        default=None,
        metavar="N",
        help="with --latency: the longest delay searched, ticks (default and at most 400)",
    )
    parser.add_argument(
        "--noise",
        type=_noise,
        default=None,
        metavar="POS,VEL,ATT,RATE",
        help="with --detection: fly with sensor noise of these standard deviations (m, m/s, "
        "rad, rad/s), once per seed",
    )
    parser.add_argument(
        "--seeds",
        type=functools.partial(_number, int, 1),
        default=None,
        metavar="N",
        help="with --noise: seeds 0..N-1 of the noise (default 100)",
    )
    parser.add_argument(
        "--estimate-plot",
        type=Path,
        default=None,
        metavar="PNG",
        help="with --detection: also plot the estimated against the true effectiveness "
        "(first gain set; the paper's faults, the ramp, the intermittent fault)",
    )
    parser.add_argument("--markdown", type=Path, default=None, help="also write the table here")
    parser.add_argument("--json", type=Path, default=None, help="write every result as JSON")
    parser.add_argument(
        "--heatmap",
        type=Path,
        default=None,
        metavar="PNG",
        help="write a heat map of tracking error over (motor 1, motor 2) magnitudes",
    )
    parser.set_defaults(handler="gcs_tools.envelope_cli:run")


def load_gain_sets(
    gains: Sequence[str], controllers: Sequence[str] | None
) -> tuple[list["GainSet"], dict[str, float]]:
    """Gain sets for every (gain source, controller), and the loop and sim rates of the files.

    A preset without ``controllers`` gives the cascaded SMC; a ``.parm`` file is read over the
    parameter defaults and gives its SMC_TYPE's. Raises GcsUsageError for a source that is
    neither, or for files whose rates disagree; ConfigError (ParameterFileError,
    ParameterRangeError) names a bad line or value; OSError a file that cannot be read.
    """
    from firmware_sim.core.gains import PRESETS, preset
    from firmware_sim.parameters import PARAMETERS, controller_gains, read_parm
    from gcs_tools.envelope import GainSet

    sets: list[GainSet] = []
    rates: dict[str, float] = {}
    defaults: dict[str, float] = {spec.name: float(spec.default) for spec in PARAMETERS}
    for source in gains:
        if source in PRESETS:
            for controller in controllers or ("cascaded",):
                sets.append(GainSet(source, preset(source, controller)))
            continue
        path = Path(source)
        if path.suffix != ".parm":
            raise GcsUsageError(
                f"gain set {source!r} is neither {' nor '.join(PRESETS)} nor a .parm file"
            )
        values = dict(defaults)
        values.update({entry.name: entry.value for entry in read_parm(path)})
        for name in ("LOOP_RATE_HZ", "SIM_RATE_HZ"):
            if rates.setdefault(name, values[name]) != values[name]:
                raise GcsUsageError(
                    f"{source}: {name} {values[name]:g} differs from {rates[name]:g} of another set"
                )
        from_file = controller_gains(values)
        for controller in controllers or (from_file.controller,):
            sets.append(GainSet(path.name, from_file.with_controller(controller)))
    return sets, rates


def _flight_and_criterion_json(
    flight: "HelixFlight", criterion: "TrackingCriterion"
) -> dict[str, object]:
    """The flight flown and the pass criterion, as both tables' ``--json`` give them."""
    return {
        "criterion": {"max_error_m": criterion.max_error_m, "settle_s": criterion.settle_s},
        "flight": {
            "duration_s": flight.duration_s,
            "loop_rate_hz": flight.loop_rate_hz,
            "substeps": flight.substeps,
            "ftc_mode": flight.ftc_mode,
        },
    }


def table_json(table: "EnvelopeTable") -> dict[str, object]:
    """Every row of ``table`` and the options that produced it, for ``--json``."""
    return {
        **_flight_and_criterion_json(table.flight, table.criterion),
        "search": {
            "resolution": table.options.resolution,
            "grid_points": table.options.grid_points,
            "candidates": table.options.candidates,
        },
        "rounds": table.rounds,
        "flights": table.flights,
        "rows": [
            {
                "controller": row.case.gain_set.controller,
                "gains": row.case.gain_set.label,
                "scenario": row.case.scenario.name,
                "fault_model": row.case.fault_model,
                "tolerated": row.result.tolerated,
                "first_failure": row.result.first_failure,
                "non_monotone": list(row.result.non_monotone),
                "error_at_tolerated_m": (
                    None if math.isnan(row.error_at_tolerated_m) else row.error_at_tolerated_m
                ),
                "flights": row.result.evaluations,
            }
            for row in table.rows
        ],
    }


def _given(args: argparse.Namespace, **names: str) -> dict[str, Any]:
    """The options the user set, under the dataclass field names given as ``field="arg"``."""
    return {
        field: getattr(args, arg) for field, arg in names.items() if getattr(args, arg) is not None
    }


def _flight(args: argparse.Namespace, rates: dict[str, float]) -> "HelixFlight":
    from gcs_tools.envelope import HelixFlight

    loop = rates.get("LOOP_RATE_HZ")
    sim = rates.get("SIM_RATE_HZ")
    options = _given(args, duration_s="duration", ftc_mode="ftc")
    if args.ftc_param:
        from firmware_sim.parameters.definitions import FTC_CONFIG_NAMES

        for name, _ in args.ftc_param:
            if name not in FTC_CONFIG_NAMES:
                raise GcsUsageError(
                    f"--ftc-param {name} is not an estimator parameter: one of "
                    + ", ".join(FTC_CONFIG_NAMES)
                )
        options["ftc_settings"] = {FTC_CONFIG_NAMES[name]: value for name, value in args.ftc_param}
    if loop is not None and sim is not None:
        if sim % loop != 0:
            raise GcsUsageError(f"SIM_RATE_HZ {sim:g} is not a multiple of LOOP_RATE_HZ {loop:g}")
        options.update(loop_rate_hz=loop, substeps=int(sim // loop))
    from firmware_sim.core.errors import ConfigError

    try:
        return HelixFlight(**options)
    except ConfigError as error:  # a bad --ftc-param value, named with its range
        raise GcsUsageError(str(error)) from None


def run(args: argparse.Namespace, argv: list[str]) -> int:
    """The ``gcs envelope`` handler: compute and print the envelope table of ``args`` (stdout;
    progress on stderr); write the files it names; exit status 0.

    Raises GcsUsageError for a bad combination of options, ConfigError for a bad gain file.
    """
    out, err = sys.stdout, sys.stderr
    from firmware_sim.core.errors import ConfigError
    from gcs_tools.envelope import (
        FAULT_MODELS,
        SCENARIOS,
        SearchOptions,
        TrackingCriterion,
        compute_envelope,
        envelope_cases,
        markdown_table,
        scenario,
        tracking_grid,
        write_heatmap,
    )

    try:
        criterion = TrackingCriterion(**_given(args, max_error_m="max_error", settle_s="settle"))
        options = SearchOptions(
            **_given(args, resolution="resolution", grid_points="grid", candidates="candidates")
        )
    except ConfigError as error:
        raise GcsUsageError(str(error)) from None
    gain_sets, rates = load_gain_sets(args.gains or ["table2"], args.controller)
    flight = _flight(args, rates)
    if args.latency:
        return _run_latency(args, gain_sets, flight, criterion)
    if args.detection:
        return _run_detection(args, gain_sets, flight)
    if args.estimate_plot is not None:
        raise GcsUsageError("--estimate-plot goes with --detection")
    if args.noise is not None or args.seeds is not None:
        raise GcsUsageError("--noise and --seeds go with --detection")
    if args.max_delay_ticks is not None or args.delay_on != "state":
        raise GcsUsageError("--delay-on and --max-delay-ticks go with --latency")
    models = FAULT_MODELS if args.fault_model == "both" else (args.fault_model,)
    scenarios = [scenario(name) for name in args.scenario] if args.scenario else list(SCENARIOS)
    cases = envelope_cases(gain_sets, scenarios, models)
    began = time.perf_counter()

    def progress(round_: int, flights: int) -> None:
        elapsed = time.perf_counter() - began
        print(f"round {round_}: {flights} flights, {elapsed:.1f} s", file=err, flush=True)

    table = compute_envelope(cases, flight, criterion, options, progress)
    text = markdown_table(table)
    print(text, end="", file=out)
    if args.markdown is not None:
        args.markdown.write_text(text, encoding="utf-8")
    if args.json is not None:
        args.json.write_text(json.dumps(table_json(table), indent=2) + "\n", encoding="utf-8")
    if args.heatmap is not None:
        steps = _given(args, steps="heatmap_steps")
        grids = [
            tracking_grid(g, model, flight=flight, criterion=criterion, **steps)
            for model in models
            for g in gain_sets
        ]
        write_heatmap(grids, args.heatmap, criterion)
        print(f"wrote the heat map to {args.heatmap}", file=err)
    print(f"{table.flights} flights in {time.perf_counter() - began:.1f} s", file=err)
    return EXIT_OK


def _run_detection(
    args: argparse.Namespace, gain_sets: list["GainSet"], flight: "HelixFlight"
) -> int:
    """``gcs envelope --detection``: the detection table on stdout (and ``--markdown``)."""
    from gcs_tools.detection import detection_markdown, detection_rows, write_estimate_plot

    if args.seeds is not None and args.noise is None:
        raise GcsUsageError("--seeds goes with --noise")
    seeds = range(DEFAULT_NOISE_SEEDS if args.seeds is None else int(args.seeds))
    began = time.perf_counter()
    rows = detection_rows(gain_sets, flight, noise=args.noise, seeds=seeds if args.noise else (0,))
    text = detection_markdown(rows, flight, args.noise)
    print(text, end="", file=sys.stdout)
    if args.markdown is not None:
        args.markdown.write_text(text, encoding="utf-8")
    if args.estimate_plot is not None:
        write_estimate_plot(args.estimate_plot, gain_sets[0], flight)
        print(f"wrote the estimate plot to {args.estimate_plot}", file=sys.stderr)
    print(f"{len(rows)} flights in {time.perf_counter() - began:.1f} s", file=sys.stderr)
    return EXIT_OK


def latency_json(table: "LatencyTable") -> dict[str, object]:
    """Every row of a latency table and the options that produced it, for ``--json``."""
    return {
        **_flight_and_criterion_json(table.flight, table.criterion),
        "max_delay_ticks": table.max_ticks,
        "rounds": table.rounds,
        "flights": table.flights,
        "rows": [
            {
                "controller": row.case.gain_set.controller,
                "gains": row.case.gain_set.label,
                "faults": row.case.faults,
                "delay_on": row.case.path,
                "tolerated_ticks": row.tolerated,
                "tolerated_ms": None
                if row.tolerated is None
                else table.milliseconds(row.tolerated),
                "first_failure_ticks": row.first_failure,
                "non_monotone_ticks": list(row.non_monotone),
                "error_at_tolerated_m": (
                    None if math.isnan(row.error_at_tolerated_m) else row.error_at_tolerated_m
                ),
                "flights": row.flights,
            }
            for row in table.rows
        ],
    }


def _run_latency(
    args: argparse.Namespace,
    gain_sets: list["GainSet"],
    flight: "HelixFlight",
    criterion: "TrackingCriterion",
) -> int:
    """``gcs envelope --latency``: the latency table on stdout (and the files asked for)."""
    from firmware_sim.core.delay import MAX_DELAY_TICKS
    from gcs_tools.envelope import DELAY_PATHS, compute_latency, latency_cases, latency_markdown

    for flag, given in (
        ("--scenario", args.scenario),
        ("--heatmap", args.heatmap),
        ("--fault-model", args.fault_model != "speed"),
        ("--resolution", args.resolution),
        ("--grid", args.grid),
        ("--candidates", args.candidates),
    ):
        if given:
            raise GcsUsageError(
                f"{flag} searches fault magnitudes; --latency flies no fault and the paper's two"
            )
    max_ticks = MAX_DELAY_TICKS if args.max_delay_ticks is None else int(args.max_delay_ticks)
    if max_ticks > MAX_DELAY_TICKS:
        raise GcsUsageError(f"--max-delay-ticks {max_ticks} is not in 1..{MAX_DELAY_TICKS}")
    paths = DELAY_PATHS if args.delay_on == "both" else (args.delay_on,)
    err = sys.stderr
    began = time.perf_counter()

    def progress(round_: int, flights: int) -> None:
        elapsed = time.perf_counter() - began
        print(f"round {round_}: {flights} flights, {elapsed:.1f} s", file=err, flush=True)

    table = compute_latency(
        latency_cases(gain_sets, paths=paths), flight, criterion, max_ticks, progress=progress
    )
    text = latency_markdown(table)
    print(text, end="")
    if args.markdown is not None:
        args.markdown.write_text(text, encoding="utf-8")
    if args.json is not None:
        args.json.write_text(json.dumps(latency_json(table), indent=2) + "\n", encoding="utf-8")
    print(f"{table.flights} flights in {time.perf_counter() - began:.1f} s", file=err)
    return EXIT_OK
