"""``firmware-sim``: the emulated flight controller, by default with its plant as a child.

Until missions arrive over MAVLink, the paper's experiment runs from the command line:

    firmware-sim --lockstep --trajectory helix --duration 100 --controller cascaded \\
        --gains table2 --fault motor2:speed:0.54@20 --fault motor1:speed:0.55@40 \\
        --out logs/run.npz

``--plant process`` (the default) starts ``plant-sim`` as a child process; ``--plant inproc``
hosts the same plant in this process, on this process's zenoh session
(``firmware_sim.plant.hosted``): the same keys and records, no second process, and in
lockstep no thread hand-over per tick.

Must not import: ``gcs_tools``; of ``firmware_sim.plant`` only ``hosted`` (this module is the
one place in the firmware that hosts a plant in process; the rest of the autopilot talks to
the plant over zenoh only).
"""

import argparse
import functools
import logging
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import zenoh

from firmware_sim import __version__, startup
from firmware_sim.autopilot.clock import (
    WAIT_METHODS,
    check_realtime_priority,
    use_realtime_priority,
)
from firmware_sim.autopilot.commander import Commander
from firmware_sim.autopilot.flight import (
    FTC_MODE_NAMES,
    FlightConfig,
    FlightLoop,
    FlightSummary,
    ScriptedReference,
    SetpointSource,
)
from firmware_sim.autopilot.ground import GroundStations, MissionEvents, ScriptedControl
from firmware_sim.autopilot.link_impairment import Impairment, parse_impairment
from firmware_sim.autopilot.logger import LogDirectory, LogHeader, OnboardLogger
from firmware_sim.autopilot.mission import load_mission, save_mission
from firmware_sim.autopilot.plant_link import PlantLink, hosted_vehicles, state_spin_s
from firmware_sim.autopilot.processes import StopFlag, start_plant, stop_process
from firmware_sim.autopilot.recorder import RunRecorder
from firmware_sim.autopilot.signing_file import SigningFile, close_signing, open_signing
from firmware_sim.autopilot.swarm import (
    DEFAULT_API_BASE,
    DEFAULT_GCS_PORT,
    DEFAULT_TCP_BASE,
    FIRMWARE_KERNELS,
    MAX_COUNT,
    MAX_INSTANCE,
    Numbering,
    Placement,
    SwarmPlan,
    format_position,
    parameter_registry,
    placement,
    run_supervisor,
    vehicle_id,
    without_options,
)
from firmware_sim.core._jit import mark_warm
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.delay import MAX_DELAY_TICKS, check_delay_ticks
from firmware_sim.core.errors import ConfigError, FcsimError, StorageError, storage_reason
from firmware_sim.core.faults import parse_fault
from firmware_sim.core.ftc import FTC_MODES
from firmware_sim.core.gains import PRESETS, preset
from firmware_sim.core.guidance import (
    PAPER_HELIX,
    PAPER_TUNING_STEP,
    REF_ATTITUDE_STEP,
    REF_HELIX,
    REF_HOVER,
    REF_STEP,
    REFERENCE_PARAM_SIZE,
    reference,
)
from firmware_sim.core.model import PELICAN
from firmware_sim.core.sim import (
    MT_MAX_POSITION_ERROR,
    MT_MAX_TILT,
    MT_MIN_HEIGHT,
    MT_SETTLED_TICKS,
    MT_SQUARED_POSITION_ERROR,
    MT_UPRIGHT,
)
from firmware_sim.mavlink.frames import Home
from firmware_sim.mavlink.interface import MODE_NAMES, SEVERITY_WARNING
from firmware_sim.mavlink.link import MavlinkLinks
from firmware_sim.mavlink.missions import MAV_FRAME_GLOBAL, NAV_WAYPOINT, MissionItem
from firmware_sim.mavlink.server import MavlinkServer
from firmware_sim.mavlink.signing import Signing
from firmware_sim.parameters.controller import BANK_DEFAULT, bank_parameters, parameter_values
from firmware_sim.parameters.definitions import PARAMETERS, SMC_TYPE_VALUES
from firmware_sim.parameters.parm import read_parm, remove_orphaned_temporaries
from firmware_sim.parameters.spec import Registry
from firmware_sim.parameters.store import ParameterStore
from firmware_sim.plant.hosted import HostedPlant
from firmware_sim.wire import security, transport
from firmware_sim.wire.records import PlantInfo

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
PLANT_SOCKET_NAME = "plant.sock"
"""The Unix-domain socket a plant-sim child connects to, in a folder of its own."""
PLANT_SOCKET_PREFIX = "fcsim-plant-"
"""That folder's name in the temporary directory: this, the firmware's pid, ``-``, random."""
SOCKET_PATH_BYTES = 107
"""The longest Unix-domain socket path Linux takes: ``sun_path`` is 108 bytes with its NUL."""
DEFAULT_PLANT_ENDPOINT = "tcp/127.0.0.1:7448"
"""Where a plant started on its own (``plant-sim --zenoh-listen``) is looked for with
``--no-plant``, besides this firmware's own listening endpoint."""

TRAJECTORIES = ("none", "hover", "step", "helix", "attitude-step")
PLANT_PLACEMENTS = ("process", "inproc")
"""``--plant``: a ``plant-sim`` child process, or the plant hosted in this process."""
DEFAULT_MAVLINK = tuple(Numbering().mavlink_specs(0))
"""A single vehicle's links: instance 0's (14550, 14540, 5760)."""

log = logging.getLogger("firmware")


def _triple(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        x, y, z = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not three numbers X,Y,Z") from None
    return x, y, z


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``firmware-sim``."""
    parser = argparse.ArgumentParser(
        prog="firmware-sim",
        description="Emulated quadrotor flight controller (sliding-mode control) with its plant.",
    )
    mode = parser.add_argument_group("clock")
    mode.add_argument(
        "--lockstep",
        action="store_true",
        help="simulated time only: the plant advances one tick per motor command (deterministic)",
    )
    mode.add_argument("--duration", type=float, default=None, help="seconds to fly, then exit")
    mode.add_argument(
        "--loop-rate-hz", type=int, default=None, help="overrides parameter LOOP_RATE_HZ (400)"
    )
    mode.add_argument(
        "--sim-rate-hz", type=int, default=None, help="overrides parameter SIM_RATE_HZ (1200)"
    )
    mode.add_argument(
        "--speedup",
        type=float,
        default=None,
        metavar="N",
        help="lockstep: at most N simulated seconds per wall second (1 flies along in QGC)",
    )
    mode.add_argument(
        "--wait",
        choices=WAIT_METHODS,
        default=None,
        help="waiting method (default hybrid: in realtime sleep, then spin the last 300 µs of "
        "a tick; in lockstep poll 100 µs for the plant's state, then block, as spin does "
        "there, unless the plant steps a world of several vehicles; sleep never spins, the "
        "default for an instance of a swarm, whose spins would take the cores its neighbours "
        "need)",
    )
    mode.add_argument(
        "--realtime-priority",
        type=int,
        default=None,
        metavar="N",
        help="run the flight loop's thread under SCHED_FIFO at priority N (1-99, Linux; needs "
        "root, CAP_SYS_NICE or RLIMIT_RTPRIO >= N): ticks start on time on a busy machine",
    )
    flight = parser.add_argument_group("flight")
    flight.add_argument(
        "--trajectory",
        choices=TRAJECTORIES,
        default="none",
        help="reference to fly (default none: stay disarmed on the ground); attitude-step is "
        "the tuning step test of section 3.2, from rest at 1 m (core.fitness)",
    )
    flight.add_argument(
        "--target",
        type=_triple,
        default=(0.0, 0.0, 1.0),
        metavar="X,Y,Z",
        help="hover point, and start of the step (m, world frame z up; default 0,0,1)",
    )
    flight.add_argument(
        "--controller",
        choices=("regular", "cascaded"),
        default=None,
        help="with --trajectory: the SMC to fly (default cascaded); otherwise SMC_TYPE decides",
    )
    flight.add_argument(
        "--gains",
        choices=tuple(PRESETS),
        default=None,
        help="with --trajectory: the paper's gain table, over --params-file's values when both "
        "are given (default table2, or the gains of --params-file); otherwise parameters",
    )
    flight.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="motorN:speed|thrust:F[@T] or supply:F[@T], F in [0, 1], T in s, with "
        "optional shapes ,ramp=R or ,period=P[,on=O] in s (repeatable)",
    )
    flight.add_argument(
        "--ftc",
        choices=tuple(FTC_MODES),
        default=None,
        help="with --trajectory: the fault-tolerance mode, FTC_MODE (default passive, the "
        "paper's controllers; reallocate, bank, relaxed react to a detected fault); "
        "otherwise FTC_MODE decides",
    )
    flight.add_argument(
        "--ftc-bank-gains",
        default=BANK_DEFAULT,
        metavar="table6|FILE.parm",
        help="FTC_MODE bank: the gain set flown after a detected fault, read at start "
        f"(default {BANK_DEFAULT}: Table 6 of the flown SMC; or a .parm of SMC_* / CSMC_* "
        "gains, e.g. a gcs tune --fault result)",
    )
    flight.add_argument("--settle", type=float, default=10.0, help="errors count from (s)")
    flight.add_argument(
        "--out",
        type=Path,
        default=None,
        help="write the run file (.npz); an --instance writes FILE with -<vehicle> before "
        "the suffix (run.npz: run-2.npz)",
    )
    flight.add_argument(
        "--log-dir",
        default="logs",
        metavar="DIR",
        help="where the onboard logs go (NNNNNNNN.BIN, LASTLOG.TXT; default logs/), or none; "
        "LOG_BACKEND_TYPE 0 also writes none",
    )
    ground = parser.add_argument_group("MAVLink")
    ground.add_argument(
        "--mavlink",
        action="append",
        default=None,
        metavar="SPEC",
        help="udpout:H:P, udpin:H:P or tcpin:H:P (repeatable), or none; default "
        + ", ".join(DEFAULT_MAVLINK)
        + ". Append ,secure or ,insecure to mark a link secure for MAVLink 2 signing "
        "(unsigned input and SETUP_SIGNING accepted on it; default: tcpin links are)",
    )
    ground.add_argument(
        "--params-file",
        type=Path,
        default=None,
        help="where accepted parameters persist (default logs/params-<vehicle>.parm)",
    )
    ground.add_argument(
        "--wipe-params",
        action="store_true",
        help="start from default parameters and no mission (the signing key stays: "
        "SETUP_SIGNING with the zero key removes it)",
    )
    network = parser.add_argument_group("plant and zenoh")
    network.add_argument("--vehicle", default=None, help="vehicle id in the zenoh keys (default 1)")
    network.add_argument(
        "--plant",
        choices=PLANT_PLACEMENTS,
        default="process",
        help="where the plant runs: a plant-sim child process (default), or inproc: in this "
        "process on the same zenoh session and keys (fastest; no plant-loss failsafe to test)",
    )
    network.add_argument(
        "--no-plant", action="store_true", help="do not start a plant; use one started elsewhere"
    )
    network.add_argument(
        "--zenoh-listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"zenoh endpoint to listen on (repeatable; default the --zenoh-config file's, "
        f"else {DEFAULT_LISTEN} (--instance: none), tls/ when the file allows only TLS; with "
        f"--count the plant's, default {DEFAULT_PLANT_ENDPOINT})",
    )
    network.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"zenoh endpoint to connect to (with --no-plant default {DEFAULT_PLANT_ENDPOINT})",
    )
    network.add_argument(
        "--zenoh-config",
        default=None,
        help="zenoh JSON5 config file (TLS, access control: config/zenoh/, docs/security.md)",
    )
    network.add_argument(
        "--plant-zenoh-config",
        default=None,
        metavar="FILE",
        help="zenoh JSON5 config file of the plant-sim child (default: --zenoh-config, unless "
        "that has access control: the plant needs its own identity then)",
    )
    network.add_argument(
        "--plant-timeout",
        type=float,
        default=2.0,
        help="seconds without a plant answer before the plant counts as lost (default 2)",
    )
    network.add_argument(
        "--startup-timeout",
        type=float,
        default=60.0,
        help="seconds to wait for the plant to come up and answer the first tick (default 60)",
    )
    swarm = parser.add_argument_group(
        "many vehicles", "a swarm of instances: docs/many-vehicles.md for the numbering"
    )
    swarm.add_argument(
        "--count",
        type=int,
        default=None,
        metavar="N",
        help=f"run N vehicles (1..{MAX_COUNT}): one plant-sim --vehicles N listening on "
        f"--zenoh-listen (default {DEFAULT_PLANT_ENDPOINT}) and N firmware-sim --instance i, "
        "every other option forwarded to each instance",
    )
    swarm.add_argument(
        "--instance",
        type=int,
        default=None,
        metavar="I",
        help=f"run instance I (0..{MAX_INSTANCE}) of a swarm against a plant started elsewhere "
        "(implies --no-plant): vehicle id I+1, SYSID_THISMAV I+1 by default (a value stored "
        "in its parameter file wins, as for any parameter), TCP port --tcp-port-base + 10*I, "
        "UDP out to --gcs-udp-port and to --api-udp-port-base + I (an explicit --mavlink "
        "replaces these), zenoh connecting to "
        f"{DEFAULT_PLANT_ENDPOINT} and listening on nothing by default, logs in "
        "<log-dir>/<vehicle>/",
    )
    swarm.add_argument(
        "--tcp-port-base",
        type=int,
        default=DEFAULT_TCP_BASE,
        metavar="P",
        help=f"instance i serves tcpin on P + 10*i (default {DEFAULT_TCP_BASE}; 0: no TCP)",
    )
    swarm.add_argument(
        "--gcs-udp-port",
        type=int,
        default=DEFAULT_GCS_PORT,
        metavar="P",
        help=f"every instance sends UDP to P, told apart by system id (default "
        f"{DEFAULT_GCS_PORT}; 0: none)",
    )
    swarm.add_argument(
        "--api-udp-port-base",
        type=int,
        default=DEFAULT_API_BASE,
        metavar="P",
        help=f"instance i also sends UDP to P + i (default {DEFAULT_API_BASE}; 0: none)",
    )
    swarm.add_argument(
        "--offset-line",
        default=None,
        metavar="BEARING,METRES",
        help="instance i starts i*METRES from the first along BEARING (degrees clockwise from "
        "North), its home HOME_LAT/LON/ALT moved as far (default: all at one point)",
    )
    swarm.add_argument(
        "--home-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="one LAT,LON,ALT line per instance (# comments): instance i's home is line i "
        "(HOME_* are not used), its start line i's offset from line 0",
    )
    _add_impairment_arguments(parser)
    parser.add_argument("--log-level", default="WARNING")
    parser.add_argument("--version", action="version", version=__version__)
    return parser


def _delay_ticks(flag: str, text: str) -> int:
    try:
        ticks = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{flag} {text!r} is not a whole number of ticks in 0..{MAX_DELAY_TICKS}"
        ) from None
    try:
        return check_delay_ticks(ticks, flag)
    except ConfigError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _impairment(text: str) -> Impairment:
    try:
        return parse_impairment(text)
    except ConfigError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _add_impairment_arguments(parser: argparse.ArgumentParser) -> None:
    """The control-link impairments (docs/latency.md): deterministic delays in ticks, and the
    realtime stage of ``autopilot.link_impairment``."""
    impair = parser.add_argument_group("control-link impairments (off by default)")
    impair.add_argument(
        "--link-delay-ticks",
        type=functools.partial(_delay_ticks, "--link-delay-ticks"),
        default=0,
        metavar="K",
        help=f"the controller sees the plant's state K ticks late (0..{MAX_DELAY_TICKS}; "
        "simulated time, so lockstep stays bit-reproducible)",
    )
    impair.add_argument(
        "--command-delay-ticks",
        type=functools.partial(_delay_ticks, "--command-delay-ticks"),
        default=0,
        metavar="K",
        help=f"the plant gets each motor command K ticks late (0..{MAX_DELAY_TICKS})",
    )
    impair.add_argument(
        "--link-impair",
        type=_impairment,
        default=None,
        metavar="SPEC",
        help="realtime only: delay=MS,jitter=MS,loss=P,reorder=P,seed=N[,commands=1] (any "
        "subset) on the received plant states (and the motor commands with commands=1)",
    )


def _reference(
    arguments: argparse.Namespace,
) -> tuple[int | None, FloatArray, tuple[float, float, float]]:
    """Reference kind, its parameters and the start point on the ground below it."""
    params = np.zeros(REFERENCE_PARAM_SIZE)
    kind: int | None
    if arguments.trajectory == "helix":
        kind = REF_HELIX
        params[:] = PAPER_HELIX
    elif arguments.trajectory == "hover":
        kind = REF_HOVER
        params[0:3] = arguments.target
    elif arguments.trajectory == "step":
        kind = REF_STEP
        params[0:3] = arguments.target
        params[3] = 1.0  # +1 m in x
        params[6] = 5.0  # at t = 5 s
    elif arguments.trajectory == "attitude-step":
        # The tuner's step test (core.fitness.StepTest): it starts at rest in the air.
        kind = REF_ATTITUDE_STEP
        params[:] = PAPER_TUNING_STEP
        return kind, params, (0.0, 0.0, float(params[0]))
    else:
        kind = None
        params[0:3] = arguments.target
    start = reference(kind if kind is not None else REF_HOVER, params[None], 0.0)[0]
    return kind, params, (float(start[0]), float(start[1]), 0.0)


def _print_summary(summary: FlightSummary, config: FlightConfig, scripted: bool) -> None:
    metrics = summary.metrics
    simulated = summary.ticks / config.loop_rate_hz
    speed = simulated / summary.wall_s if summary.wall_s > 0 else math.inf
    cpu = 100.0 * summary.cpu_s / summary.wall_s if summary.wall_s > 0 else 0.0
    print(
        f"flew {simulated:.1f} s ({summary.ticks} ticks at {config.loop_rate_hz} Hz) in "
        f"{summary.wall_s:.2f} s wall: {speed:.1f}x real time; firmware CPU {cpu:.0f} % of a core"
    )
    if scripted and metrics[MT_SETTLED_TICKS] > 0:
        rms = math.sqrt(metrics[MT_SQUARED_POSITION_ERROR] / metrics[MT_SETTLED_TICKS])
        worst = metrics[MT_MAX_POSITION_ERROR]
        print(f"position error after t = {config.settle_s:g} s: max {worst:.3f} m, RMS {rms:.3f} m")
    if math.isfinite(metrics[MT_MIN_HEIGHT]):  # the metrics count flying ticks only
        upright = "yes" if metrics[MT_UPRIGHT] == 1.0 else "NO"
        print(
            f"upright: {upright} (max tilt {metrics[MT_MAX_TILT]:.3f} rad, limit 1.2; "
            f"min height {metrics[MT_MIN_HEIGHT]:.3f} m, limit -1)"
        )
    if summary.ftc_mode != FTC_MODES["passive"] or summary.detections:
        # Only then: a passive flight without a detection prints what it printed before.
        mode = FTC_MODE_NAMES.get(summary.ftc_mode, str(summary.ftc_mode))
        told = "; ".join(
            f"{'all motors' if d.motor == 5 else f'motor {d.motor}'} at {d.time_s:.2f} s, "
            f"speed loss {d.speed_loss:.0%} ({d.mode})"
            for d in summary.detections
        )
        print(f"fault detection (FTC_MODE {mode}): {told or 'none'}")
    if config.lockstep and summary.tick_wall_us:
        print(f"tick wall time: {_spread_us(summary.tick_wall_us)}")
    if not config.lockstep and summary.start_errors_us:
        print(
            f"tick start error: {_spread_us(summary.start_errors_us)}; overruns "
            f"{summary.overruns}, skipped {summary.skipped}, stale {summary.stale_ticks}"
        )


def _spread_us(samples_us: list[int]) -> str:
    """``p50 … µs, p99 … µs, max … µs`` of per-tick timings, as the summary prints them."""
    values = np.asarray(samples_us)
    return (
        f"p50 {np.percentile(values, 50):.0f} µs, p99 {np.percentile(values, 99):.0f} µs, "
        f"max {values.max()} µs"
    )


def _print_impairment_summary(link: PlantLink) -> None:
    """What the realtime impairment stage did, when there is one."""
    for name, stage in (("states", link.state_stage), ("commands", link.command_stage)):
        if stage is not None:
            print(
                f"link impairment ({stage.impairment.describe()}): {stage.pushed} {name}, "
                f"{stage.dropped} dropped, {stage.reordered} reordered"
            )


def _print_link_summary(links: MavlinkLinks, server: MavlinkServer | None) -> None:
    """What the MAVLink endpoint read, and what its limits left unread or unsaid."""
    peers = links.all_peers
    received = sum(peer.counters.received for peer in peers)
    ignored = sum(peer.counters.ignored for peer in peers)
    bad = sum(p.counters.bad_crc + p.counters.unknown + p.counters.dropped for p in peers)
    line = (
        f"MAVLink input: {received} messages, {ignored} ignored, {bad} bad; "
        f"{links.counters.udp_kernel_drops} datagrams dropped by full socket buffers"
    )
    if server is not None:
        line += (
            f"; input budget spent on {server.counters.input_budget_spent} ticks; "
            f"{server.counters.texts_held} refusal texts held; "
            f"{server.streams.deferred} stream messages deferred"
        )
    print(line)


def _instance(arguments: argparse.Namespace) -> int:
    """The instance this process is: ``--instance``, or 0 for a single vehicle."""
    return int(arguments.instance) if arguments.instance is not None else 0


def _placement(arguments: argparse.Namespace) -> Placement:
    """Where the instances start and their homes (``--offset-line``, ``--home-file``)."""
    return placement(arguments.offset_line, arguments.home_file)


def _registry(arguments: argparse.Namespace) -> Registry:
    """The parameter declarations: an instance's SYSID_THISMAV defaults to its number."""
    if arguments.instance is None:
        return PARAMETERS
    return parameter_registry(PARAMETERS, arguments.instance)


def _place(
    arguments: argparse.Namespace,
    kind: int | None,
    params: FloatArray,
    start: tuple[float, float, float],
    instance: int,
) -> tuple[FloatArray, tuple[float, float, float]]:
    """Instance ``instance``'s reference parameters and start: the base ones moved by its offset
    (horizontally; the attitude step test is flown where it is)."""
    offset = _placement(arguments).offset(instance)
    if not np.any(offset) or kind == REF_ATTITUDE_STEP:
        return params, start
    moved = params.copy()
    moved[0:2] += offset[0:2]  # hover point, step start, helix centre
    position = np.asarray(start, dtype=np.float64) + offset
    return moved, (float(position[0]), float(position[1]), float(position[2]))


def _parameters_file(arguments: argparse.Namespace) -> Path:
    """Where an interactive vehicle's parameters persist."""
    path: Path = arguments.params_file or Path("logs") / f"params-{arguments.vehicle}.parm"
    return path


def _store(arguments: argparse.Namespace) -> ParameterStore:
    """The parameter store: persisted for an interactive vehicle (read from its file at every
    boot); for a scripted flight the defaults, then the values of ``--params-file`` (e.g. a
    ``gcs tune`` result, or noise and seed settings) when given, then the gain table of
    ``--gains`` over them when named (Table 2 when neither names gains), not persisted (a run
    must not change the next one, nor the file)."""
    if arguments.trajectory != "none":
        store = ParameterStore(_registry(arguments), None)
        if arguments.params_file is not None:
            try:
                entries = read_parm(arguments.params_file)
            except OSError as error:
                raise ConfigError(f"--params-file {arguments.params_file}: {error}") from None
            for entry in entries:
                store.set(entry.name, entry.value)
        # The controller flown: --controller's, else the file's (the default: cascaded).
        controller = arguments.controller or SMC_TYPE_VALUES[int(store.get("SMC_TYPE"))]
        if arguments.gains is not None or arguments.params_file is None:
            gains = preset(arguments.gains or "table2", controller)
            for name, value in parameter_values(gains).items():
                store.set(name, value)
        else:
            numbers = {label: number for number, label in SMC_TYPE_VALUES.items()}
            store.set("SMC_TYPE", numbers[controller])
        _set_ftc_mode(store, arguments)
        return store
    store = ParameterStore(_registry(arguments), _parameters_file(arguments))
    for warning in store.load_warnings:
        log.warning("%s", warning)
    return store


def _set_ftc_mode(store: ParameterStore, arguments: argparse.Namespace) -> None:
    """``--ftc`` of a scripted flight, over what ``--params-file`` may have said."""
    if arguments.ftc is not None:
        store.set("FTC_MODE", FTC_MODES[arguments.ftc])


def _signing(arguments: argparse.Namespace) -> tuple[Signing, SigningFile | None]:
    """The signing state: an interactive vehicle's continues from its key file beside the
    parameters (``<params stem>.signing``); a scripted flight's lives in memory."""
    persisted = _parameters_file(arguments) if arguments.trajectory == "none" else None
    return open_signing(persisted)


def _mission_file(arguments: argparse.Namespace) -> Path | None:
    """Where the mission persists: beside the parameters; a scripted flight keeps none."""
    if arguments.trajectory != "none":
        return None
    return _parameters_file(arguments).with_name(f"mission-{arguments.vehicle}.json")


def _wipe(arguments: argparse.Namespace) -> None:
    """``--wipe-params``: the parameter and mission files go, once, before the first boot."""
    if arguments.wipe_params and arguments.trajectory == "none":
        _parameters_file(arguments).unlink(missing_ok=True)
        mission = _mission_file(arguments)
        if mission is not None:
            mission.unlink(missing_ok=True)


def _mission_keeper(
    vehicle: Commander | ScriptedControl, path: Path | None
) -> Callable[[list[MissionItem]], None]:
    """What happens to an accepted mission: the file keeps it, then the commander flies it.
    A mission that cannot be written raises StorageError (naming the file and why) and
    changes nothing: the mission protocol then refuses it."""

    def keep(items: list[MissionItem]) -> None:
        if path is not None:
            try:
                save_mission(path, items)
            except OSError as error:
                raise StorageError(
                    f"cannot write mission file {path}: {storage_reason(error)}"
                ) from error
        if isinstance(vehicle, Commander):
            vehicle.mission = list(items)
            vehicle.mission_current = 1

    return keep


def default_wait_method(instance: int | None) -> str:
    """The waiting method when ``--wait`` is not given: ``hybrid`` for a vehicle of its own,
    ``sleep`` for an instance of a swarm, whose spins would take the time its neighbours need
    (in lockstep too: ``plant_link.state_spin_s``). Measured with ``benchmarks.swarm_realtime``
    (2026-12-24 16:13, one instance at 400 Hz): 24 % of a core hybrid, 18 % asleep. A
    saturated swarm spins little (its ticks start late anyway): 32 instances flew at 0.50x
    real time either way that hour."""
    return "hybrid" if instance is None else "sleep"


def _flight_config(arguments: argparse.Namespace, store: ParameterStore) -> FlightConfig:
    return FlightConfig(
        model=PELICAN,
        faults=tuple(parse_fault(spec) for spec in arguments.fault),
        loop_rate_hz=arguments.loop_rate_hz or int(store.get("LOOP_RATE_HZ")),
        sim_rate_hz=arguments.sim_rate_hz or int(store.get("SIM_RATE_HZ")),
        lockstep=arguments.lockstep,
        duration_s=arguments.duration,
        speedup=arguments.speedup,
        settle_s=arguments.settle,
        wait_method=arguments.wait or default_wait_method(arguments.instance),
        plant_timeout_s=arguments.plant_timeout,
        first_answer_timeout_s=arguments.startup_timeout,
        plant_stale_s=float(store.get("FS_PLANT_TIMEOUT")),
        state_delay_ticks=arguments.link_delay_ticks,
        command_delay_ticks=arguments.command_delay_ticks,
        bank_gains=bank_parameters(arguments.ftc_bank_gains),
    )


def _onboard_logger(
    arguments: argparse.Namespace,
    store: ParameterStore,
    config: FlightConfig,
    home: tuple[tuple[float, float, float], FloatArray],
) -> OnboardLogger | None:
    """The onboard logger the parameters ask for (LOG_*), subscribed to parameter changes."""
    if int(store.get("LOG_BACKEND_TYPE")) == 0 or arguments.log_dir == "none":
        return None
    try:
        directory = LogDirectory(Path(arguments.log_dir), int(store.get("LOG_MAX_MB")) * 10**6)
    except OSError as error:
        raise ConfigError(f"--log-dir {arguments.log_dir}: {error}") from None
    logger = OnboardLogger(
        directory,
        store.snapshot,
        PARAMETERS.defaults(),
        LogHeader(__version__, config.lockstep, config.loop_rate_hz, config.sim_rate_hz),
        int(store.get("LOG_FILE_BUFSIZE")) * 1_000_000,
        home=home,
    )
    store.subscribe(lambda name, value: logger.parameter(name, float(value)))
    return logger


def _home(store: ParameterStore, arguments: argparse.Namespace) -> tuple[float, float, float]:
    """Home (latitude °, longitude °, altitude m AMSL): HOME_* moved by this instance's
    offset, or its line of the home file."""
    base = (
        float(store.get("HOME_LAT")), float(store.get("HOME_LON")), float(store.get("HOME_ALT")),
    )  # fmt: skip
    return _placement(arguments).home(_instance(arguments), base)


@dataclass
class Boot:
    """What one boot of the autopilot owns. A reboot in place (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
    drops it and builds the next from the files, exactly as the first was built; the zenoh
    session, the plant and the MAVLink links (their sockets, peers and sequence numbers)
    outlive it."""

    store: ParameterStore
    config: FlightConfig
    vehicle: Commander | ScriptedControl
    logger: OnboardLogger | None
    server: MavlinkServer | None
    recorder: RunRecorder | None
    loop: FlightLoop

    def reboot_requested(self) -> bool:
        """Whether a ground station asked for a reboot that was accepted."""
        return isinstance(self.vehicle, Commander) and self.vehicle.reboot_requested

    def fly(self, stop: Callable[[], bool]) -> FlightSummary:
        """Fly until ``stop()``, the end of the duration, or an accepted reboot."""
        return self.loop.run(lambda: stop() or self.reboot_requested())

    def shutdown(self) -> None:
        """What the vehicle still has to say goes out (a reboot is accepted between ticks,
        after the tick that would have sent its STATUSTEXT); pending parameter writes are
        finished and applied (logged, broadcast) while the logger and the links are still
        open; then the log is closed."""
        if self.server is not None:
            for severity, text in self.vehicle.messages:
                self.server.statustext(severity, text)
        self.vehicle.messages.clear()
        self.store.close()
        if self.logger is not None:
            self.logger.stop()


def _boot(
    arguments: argparse.Namespace,
    store: ParameterStore,
    config: FlightConfig,
    links: MavlinkLinks | None,
    link: PlantLink,
    start: tuple[float, float, float],
    reference_kind: int | None,
    reference_params: FloatArray,
) -> Boot:
    """Build one boot of the autopilot on the parameters in ``store`` (see :class:`Boot`)."""
    home = _home(store, arguments)
    home_world = np.asarray(start, dtype=np.float64)
    logger = _onboard_logger(arguments, store, config, (home, home_world))
    vehicle: Commander | ScriptedControl
    source: SetpointSource
    if reference_kind is None:
        vehicle = Commander(store, home_world, Home(*home))
        source = vehicle
    else:
        vehicle = ScriptedControl()
        source = ScriptedReference(reference_kind, reference_params)
    if logger is not None:
        # Every log names its mode, also when no ground station link (which logs each
        # change) is configured: log viewers draw the flight by mode.
        logger.mode(vehicle.mode, MODE_NAMES.get(vehicle.mode, str(vehicle.mode)))
    observer = None
    server = None
    if links is not None:
        system_id = int(store.get("SYSID_THISMAV"))
        links.system_id = system_id
        mission_file = _mission_file(arguments)
        server = MavlinkServer(
            links,
            store,
            vehicle,
            system_id,
            __version__,
            on_mission_change=_mission_keeper(vehicle, mission_file),
            log_storage=logger.directory if logger is not None else None,
        )
        server.missions.home = MissionItem(
            command=NAV_WAYPOINT, frame=MAV_FRAME_GLOBAL, x=home[0], y=home[1], z=home[2]
        )
        if isinstance(vehicle, Commander) and mission_file is not None:
            for orphan in remove_orphaned_temporaries(mission_file):
                log.info("removed %s, left by a mission write that was killed", orphan)
            items, warning = load_mission(mission_file)
            if warning:
                log.warning("%s", warning)
            server.missions.load(items)
            vehicle.mission = items
            vehicle.mission_report = MissionEvents(server, vehicle, logger)
        observer = GroundStations(server, vehicle, home, home_world, logger)
    recorder = RunRecorder() if arguments.out is not None else None
    loop = FlightLoop(config, link, store, source, observer, recorder, logger, idle=server)
    return Boot(store, config, vehicle, logger, server, recorder, loop)


def _reboot_config(
    arguments: argparse.Namespace, store: ParameterStore, info: PlantInfo, spent_s: float
) -> tuple[FlightConfig, str | None]:
    """The flight configuration of a boot after a reboot in place, and a warning if the
    parameters ask for rates the running plant does not have (they need the processes to be
    started again; a reboot keeps the plant's). ``--duration`` bounds the whole run, so a
    later boot gets what the earlier ones left of it."""
    config = _flight_config(arguments, store)
    warning = None
    if (config.loop_rate_hz, config.sim_rate_hz) != (info.loop_rate_hz, info.sim_rate_hz):
        warning = (
            f"LOOP_RATE_HZ {config.loop_rate_hz} and SIM_RATE_HZ {config.sim_rate_hz} take "
            f"effect when the plant starts again; it runs at {info.loop_rate_hz} and "
            f"{info.sim_rate_hz} Hz"
        )
        config = replace(config, loop_rate_hz=info.loop_rate_hz, sim_rate_hz=info.sim_rate_hz)
    if config.duration_s is not None:
        config = replace(config, duration_s=max(0.0, config.duration_s - spent_s))
    return config, warning


def _boot_run_file(out: Path, boot_number: int) -> Path:
    """Where the run file of boot ``boot_number`` (1-based) goes once a later boot began:
    ``run.npz`` → ``run.boot1.npz``; the last boot's is ``--out`` itself."""
    return out.with_name(f"{out.stem}.boot{boot_number}{out.suffix}")


def _save_run(
    path: Path, boot: Boot, summary: FlightSummary, arguments: argparse.Namespace
) -> None:
    assert boot.recorder is not None
    config = boot.config
    boot.recorder.save(
        path,
        summary.metrics,
        {
            "version": __version__,
            "parameters": dict(boot.store.snapshot()),
            "faults": list(arguments.fault),
            "trajectory": arguments.trajectory,
            "loop_rate_hz": config.loop_rate_hz,
            "sim_rate_hz": config.sim_rate_hz,
            "lockstep": config.lockstep,
            "settle_s": config.settle_s,
            "link_delay_ticks": config.state_delay_ticks,
            "command_delay_ticks": config.command_delay_ticks,
            "link_impair": link_impair.describe()
            if (link_impair := arguments.link_impair)
            else None,
        },
    )
    print(f"run file: {path}")


def _plant_connect(config: zenoh.Config) -> list[str]:
    """Where a plant-sim child connects: this firmware's Unix-domain socket if it listens on
    one, else its listening endpoints, from this host; for a client (which listens nowhere),
    the router it connects to."""
    listen, connect = transport.endpoints(config)
    if security.config_value(config, "mode") == "client":
        return connect
    local = [endpoint for endpoint in listen if transport.is_unix_socket(endpoint)]
    return local or [transport.local_connect_endpoint(endpoint) for endpoint in listen]


def _plant_socket(arguments: argparse.Namespace) -> Path | None:
    """Where this firmware listens for its plant-sim child: a Unix-domain socket in a fresh
    folder only its user may enter, when it starts a plant in lockstep on the built-in zenoh
    settings (a config file chooses its own transports: a secured one has TLS on every
    link). A lockstep tick is about 9 % shorter than over loopback TCP (DESIGN.md, the plant
    link); observers still reach the vehicle on the TCP endpoint. Realtime keeps TCP: a
    plant that stops reading fills a Unix socket's small buffer within seconds, and zenoh's
    put then blocks the loop instead of dropping the command (measured), so the plant-loss
    failsafe would never run.

    The folder is in the temporary directory (``TMPDIR``), or in ``/tmp`` when the socket's
    path would not fit a socket address there (``SOCKET_PATH_BYTES``), or nowhere: then
    None, and the child connects over TCP."""
    child = not (arguments.no_plant or arguments.plant == "inproc")
    if not (child and arguments.lockstep and arguments.zenoh_config is None):
        return None
    for parent in dict.fromkeys([tempfile.gettempdir(), "/tmp"]):
        try:
            _remove_orphan_plant_sockets(Path(parent))
            folder = Path(
                tempfile.mkdtemp(prefix=f"{PLANT_SOCKET_PREFIX}{os.getpid()}-", dir=parent)
            )
        except OSError:
            continue  # no such directory, or not ours to write
        if len(os.fsencode(folder / PLANT_SOCKET_NAME)) <= SOCKET_PATH_BYTES:
            return folder / PLANT_SOCKET_NAME
        folder.rmdir()
    log.info("no folder for the plant's Unix-domain socket fits a socket address: over TCP")
    return None


def _remove_orphan_plant_sockets(temporary: Path) -> None:
    """Remove the socket folders of firmwares of this user that are gone: a SIGKILLed
    firmware cannot remove its own, so the next one to make a socket does. The folder is
    named after its firmware's pid; one whose pid is alive (or cannot be asked about) stays,
    and so does one being made right now, whose firmware is alive by definition."""
    for folder in temporary.glob(f"{PLANT_SOCKET_PREFIX}*-*"):
        pid_text = folder.name.removeprefix(PLANT_SOCKET_PREFIX).partition("-")[0]
        if not pid_text.isdigit():
            continue  # not ours: the naming of an older release, or someone else's
        try:
            if folder.lstat().st_uid != os.getuid() or not folder.is_dir():
                continue
            os.kill(int(pid_text), 0)
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except OSError:
            continue  # alive under another user (EPERM), or the folder went meanwhile


def _zenoh_configs(
    arguments: argparse.Namespace, plant_socket: Path | None = None
) -> tuple[zenoh.Config, str | None]:
    """This process's zenoh config, checked, and the config file of a plant-sim child (also
    checked here, with the endpoints the child will get, so that a bad one is named before
    the child starts); ``plant_socket``: a Unix-domain socket to listen on as well, for the
    child. Raises FcsimError (WireConfigError or ConfigError)."""
    listen = arguments.zenoh_listen
    if plant_socket is not None:
        listen = [*(listen or [DEFAULT_LISTEN]), transport.unix_socket_endpoint(plant_socket)]
    config = transport.build_config(
        listen,
        arguments.zenoh_connect,
        arguments.zenoh_config,
        default_listen=[DEFAULT_LISTEN] if arguments.instance is None else [],
        default_connect=[DEFAULT_PLANT_ENDPOINT] if arguments.no_plant else [],
        vehicle=arguments.vehicle,
        # A swarm's plant world takes the queued transport (transport.QUEUED_TUNING); its
        # instances ask for it too rather than rely on zenoh settling a mismatch.
        tuning=transport.DEFAULT_TUNING if arguments.instance is None else transport.QUEUED_TUNING,
    )
    if arguments.no_plant or arguments.plant == "inproc":
        return config, None
    for endpoint in _plant_connect(config):
        if re.search(r":0(?:[?#]|$)", endpoint):
            raise ConfigError(
                f"zenoh endpoint {endpoint}: port 0 (any free port) cannot be given to the "
                "plant-sim child to connect to; give a port, or --plant inproc"
            )
    plant_config = arguments.plant_zenoh_config
    if plant_config is None and arguments.zenoh_config is not None:
        if security.config_value(config, "access_control/enabled"):
            raise ConfigError(
                f"--zenoh-config {arguments.zenoh_config} has access control, so the plant-sim "
                "child needs its own identity: give --plant-zenoh-config (e.g. "
                "config/zenoh/plant-1.json5), or --plant inproc"
            )
        plant_config = arguments.zenoh_config
    if plant_config is not None:
        plant_config = str(Path(plant_config).resolve())  # the child may run elsewhere
        transport.build_config([], _plant_connect(config), plant_config, vehicle=arguments.vehicle)
    return config, plant_config


SUPERVISOR_ONLY = {"--count", "--zenoh-listen", "--zenoh-connect", "--plant-zenoh-config"}
"""Options of ``--count`` that are the supervisor's and the plant's, not the instances'."""
COUNT_REFUSES = (
    ("instance", "--instance"),
    ("vehicle", "--vehicle"),
    ("params_file", "--params-file"),
    ("mavlink", "--mavlink"),
)
"""Options that name one vehicle, which ``--count`` numbers itself: (dest, option)."""


def _check_swarm_options(parser: argparse.ArgumentParser, arguments: argparse.Namespace) -> None:
    """Refuse what ``--count`` and ``--instance`` cannot go with (exit 2 naming it), then
    make an instance what its number says: vehicle id, no plant of its own, its log
    directory."""
    if arguments.count is not None:
        if not 1 <= arguments.count <= MAX_COUNT:
            parser.error(f"--count {arguments.count}: N must be 1..{MAX_COUNT}")
        for dest, option in COUNT_REFUSES:
            if getattr(arguments, dest) is not None:
                parser.error(
                    f"--count numbers its instances itself: {option} cannot go with it "
                    "(see docs/many-vehicles.md)"
                )
        if arguments.plant == "inproc" or arguments.no_plant:
            parser.error(
                "--count starts one plant-sim --vehicles N for all instances: not with "
                f"{'--plant inproc' if arguments.plant == 'inproc' else '--no-plant'}"
            )
    if arguments.instance is not None:
        if not 0 <= arguments.instance <= MAX_INSTANCE:
            parser.error(f"--instance {arguments.instance}: I must be 0..{MAX_INSTANCE}")
        if arguments.vehicle is not None:
            parser.error(
                f"--instance {arguments.instance} is vehicle {vehicle_id(arguments.instance)}: "
                "--vehicle cannot go with it"
            )
        if arguments.plant == "inproc":
            parser.error("--instance flies against a plant started elsewhere: not --plant inproc")
        arguments.no_plant = True
        arguments.vehicle = vehicle_id(arguments.instance)
        if arguments.log_dir != "none":
            arguments.log_dir = str(Path(arguments.log_dir) / arguments.vehicle)
        if arguments.out is not None:
            out = arguments.out
            arguments.out = out.with_name(f"{out.stem}-{arguments.vehicle}{out.suffix}")
    if arguments.vehicle is None:
        arguments.vehicle = "1"
    try:
        if arguments.mavlink is None:
            instances = range(arguments.count or 1) if arguments.count else [_instance(arguments)]
            _numbering(arguments).check(instances)
        _placement(arguments).check(arguments.count or _instance(arguments) + 1)
    except ConfigError as error:
        parser.error(str(error))


def _numbering(arguments: argparse.Namespace) -> Numbering:
    return Numbering(arguments.tcp_port_base, arguments.gcs_udp_port, arguments.api_udp_port_base)


def _mavlink_specs(arguments: argparse.Namespace) -> list[str]:
    """This vehicle's MAVLink endpoints: ``--mavlink``, else its instance's numbered links
    (a single vehicle is instance 0: the classic 14550, 14540 and 5760)."""
    specs = arguments.mavlink
    if specs is None:
        specs = _numbering(arguments).mavlink_specs(_instance(arguments))
    return [] if specs == ["none"] else list(specs)


def _option_flags(parser: argparse.ArgumentParser) -> dict[str, bool]:
    """Every long option of ``parser`` -> whether it takes a value."""
    return {
        option: action.nargs != 0
        for action in parser._actions  # argparse has no public list of its actions
        for option in action.option_strings
        if option.startswith("--")
    }


def _supervise(
    parser: argparse.ArgumentParser, arguments: argparse.Namespace, argv: list[str]
) -> int:
    """``--count N``: the plant and the N instances (``swarm.run_supervisor``)."""
    count = int(arguments.count)
    try:
        kind, params, base = _reference(arguments)
        starts = [_place(arguments, kind, params, base, i)[1] for i in range(count)]
        _zenoh_configs(arguments)  # a bad config is named before anything starts
    except FcsimError as error:
        parser.error(str(error))
    defaults = PARAMETERS.defaults()
    loop_rate = arguments.loop_rate_hz or int(defaults["LOOP_RATE_HZ"])
    sim_rate = arguments.sim_rate_hz or int(defaults["SIM_RATE_HZ"])
    listen = arguments.zenoh_listen or [DEFAULT_PLANT_ENDPOINT]
    plant_config = arguments.plant_zenoh_config or arguments.zenoh_config
    plant = [
        "--vehicles", str(count),
        "--sim-rate-hz", str(sim_rate),
        "--loop-rate-hz", str(loop_rate),
        # In lockstep an instance waits --plant-timeout for each state and the world holds
        # a step for a silent vehicle's command up to the controller timeout: the world must
        # give up first, or the instances still flying time out on the one that crashed.
        # Likewise the first step waits for late instances at most half as long as the
        # instances wait for it.
        "--controller-timeout", f"{arguments.plant_timeout / 2:g}",
        "--join-timeout", f"{arguments.startup_timeout / 2:g}",
        *[option for start in starts
          for option in ("--initial-position", format_position(np.asarray(start)))],
        *(["--lockstep"] if arguments.lockstep else []),
        *[option for endpoint in listen for option in ("--zenoh-listen", endpoint)],
        # Connected to its own endpoints, so that it connects nowhere else: plant-sim's
        # default would join a single vehicle's network on 7447 (two vehicle 1s).
        *[option for endpoint in listen
          for option in ("--zenoh-connect", transport.local_connect_endpoint(endpoint))],
        *(["--zenoh-config", str(Path(plant_config).resolve())] if plant_config else []),
        "--log-level", arguments.log_level,
    ]  # fmt: skip
    # Over ``listen``, not a Unix-domain socket as a single vehicle's plant child: 64
    # instances on one (lockstep) froze the plant in its declarations (zenoh blocked on the
    # socket), where loopback TCP runs (DESIGN.md, the plant link).
    instance = [
        *[option for endpoint in listen
          for option in ("--zenoh-connect", transport.local_connect_endpoint(endpoint))],
        *without_options(argv, SUPERVISOR_ONLY, _option_flags(parser)),
    ]  # fmt: skip
    stop = StopFlag()
    stop.install()
    startup.ready()  # the supervisor runs as long as the swarm, with the collector on
    return run_supervisor(SwarmPlan(plant, instance, count), stop)


def _who(arguments: argparse.Namespace) -> str:
    """``instance I (vehicle V): `` before an instance's errors, so that a swarm's log says
    whose they are."""
    if arguments.instance is None:
        return ""
    return f"instance {arguments.instance} (vehicle {arguments.vehicle}): "


class NotHostedError(FcsimError, LookupError):
    """The plant this instance reached hosts other vehicles (or none answered)."""


def _check_hosted(session: zenoh.Session, arguments: argparse.Namespace) -> list[str]:
    """An instance whose vehicle the plant does not host fails now, naming the vehicles that
    answered, instead of waiting for an answer that never comes; else the vehicles hosted."""
    answered, key = hosted_vehicles(session, arguments.vehicle, arguments.startup_timeout)
    if arguments.vehicle in answered:
        return answered
    if not answered:
        raise NotHostedError(
            f"no plant answered on {key} within {arguments.startup_timeout:g} s (is plant-sim "
            "--vehicles N running on the zenoh endpoint this instance connects to?)"
        )
    raise NotHostedError(
        f"the plant does not host vehicle {arguments.vehicle}: on {key} answered vehicle"
        f"{'s' if len(answered) > 1 else ''} {', '.join(answered)}"
    )


def main(argv: list[str] | None = None) -> int:
    """Exit status 0 after a flight, 1 when the plant or a link failed, 2 on a bad option."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    arguments = parser.parse_args(argv)
    logging.basicConfig(level=arguments.log_level, format="firmware-sim: %(levelname)s %(message)s")
    _check_swarm_options(parser, arguments)
    if arguments.count is not None:
        return _supervise(parser, arguments, argv)
    if arguments.trajectory == "none" and (
        arguments.gains or arguments.controller or arguments.ftc
    ):
        parser.error(
            "--gains, --controller and --ftc go with --trajectory; otherwise use parameters "
            "(SMC_TYPE, FTC_MODE)"
        )
    if arguments.no_plant and arguments.plant == "inproc":
        parser.error("--no-plant uses a plant started elsewhere; it cannot go with --plant inproc")
    if arguments.link_impair is not None and arguments.lockstep:
        parser.error(
            "--link-impair works on the wall clock (realtime); in lockstep use "
            "--link-delay-ticks and --command-delay-ticks"
        )
    if arguments.plant_zenoh_config is not None and (
        arguments.no_plant or arguments.plant == "inproc"
    ):
        parser.error(
            "--plant-zenoh-config is for the plant-sim child: not with --no-plant or --plant inproc"
        )
    try:
        kind, params, start = _reference(arguments)
        params, start = _place(arguments, kind, params, start, _instance(arguments))
        _wipe(arguments)
        store = _store(arguments)
        config = _flight_config(arguments, store)
        specs = _mavlink_specs(arguments)
        signing, key_file = _signing(arguments)
        if arguments.realtime_priority is not None:
            check_realtime_priority(arguments.realtime_priority)
    except ConfigError as error:
        parser.error(str(error))
    stop = StopFlag()
    stop.install()
    plant: subprocess.Popen[bytes] | None = None
    hosted: HostedPlant | None = None
    links: MavlinkLinks | None = None
    boot: Boot | None = None
    plant_socket = _plant_socket(arguments)
    try:
        zenoh_config, plant_config = _zenoh_configs(arguments, plant_socket)
        session = transport.open_config(zenoh_config, arguments.zenoh_config)
    except FcsimError as error:
        store.close()
        _remove_plant_socket(plant_socket)
        print(f"firmware-sim: {error}", file=sys.stderr)
        return 2
    link = PlantLink(
        session,
        arguments.vehicle,
        lockstep=config.lockstep,
        impairment=arguments.link_impair,
    )
    try:
        if specs:
            links = MavlinkLinks(specs, int(store.get("SYSID_THISMAV")), signing=signing)
        if arguments.plant == "inproc":
            hosted = HostedPlant(
                session,
                arguments.vehicle,
                sim_rate_hz=config.sim_rate_hz,
                loop_rate_hz=config.loop_rate_hz,
                lockstep=config.lockstep,
                initial_position=start,
            )
        elif not arguments.no_plant:
            plant = start_plant(
                [
                    "--vehicle", arguments.vehicle,
                    "--sim-rate-hz", str(config.sim_rate_hz),
                    "--loop-rate-hz", str(config.loop_rate_hz),
                    "--initial-position", ",".join(f"{v:.17g}" for v in start),
                    *(["--lockstep"] if config.lockstep else []),
                    *[option for endpoint in _plant_connect(zenoh_config)
                      for option in ("--zenoh-connect", endpoint)],
                    *(["--zenoh-config", plant_config] if plant_config else []),
                    "--log-level", arguments.log_level,
                ]
            )  # fmt: skip
        world: list[str] | None = None
        if arguments.instance is not None:
            world = _check_hosted(session, arguments)
        # The first boot is built while a plant process starts (its kernels warm up meanwhile).
        boot = _boot(arguments, store, config, links, link, start, kind, params)
        # Its kernels are in the compile cache now: a swarm's supervisor starts the other
        # instances on a cold cache once they are (core._jit).
        mark_warm(FIRMWARE_KERNELS)
        info = link.wait_for_plant(arguments.startup_timeout)
        if bool(info.lockstep) != config.lockstep or info.loop_rate_hz != config.loop_rate_hz:
            raise ConfigError(
                f"the plant runs {'lockstep' if info.lockstep else 'realtime'} at loop rate "
                f"{info.loop_rate_hz} Hz, this firmware "
                f"{'lockstep' if config.lockstep else 'realtime'} at {config.loop_rate_hz} Hz"
            )
        if state_spin_s(config.lockstep, config.wait_method) > 0.0:
            # A plant started elsewhere may step a world of several vehicles, where a poll for
            # the state takes the cores the others need (plant_link.state_spin_s). The plant
            # says how many in its info. For a plant before wire 1.3, the vehicles that answer
            # a query of every vehicle's info are a guess: a session that has not yet learned
            # the other vehicles' queryables hears its own alone (seen in a world of three). A
            # plant child or the plant in process hosts this vehicle alone.
            vehicles = info.world_vehicles
            if not vehicles:
                if world is None and plant is None and hosted is None:
                    world, _ = hosted_vehicles(
                        session, arguments.vehicle, arguments.startup_timeout
                    )
                vehicles = 1 if world is None else len(world)
            link.state_spin_s = state_spin_s(config.lockstep, config.wait_method, vehicles)
            log.info(
                "the plant hosts %d vehicle(s): %s for each state",
                vehicles,
                "polling" if link.state_spin_s > 0.0 else "blocking",
            )
        if arguments.realtime_priority is not None:
            # Now: the zenoh session's threads and the plant process keep the normal
            # scheduler; the loop's thread, and the parameter writer it starts, get SCHED_FIFO.
            try:
                use_realtime_priority(arguments.realtime_priority)
            except ConfigError as error:
                print(f"firmware-sim: --realtime-priority: {error}", file=sys.stderr)
                return 2
        # What is built by now lives as long as the process: frozen out of the collector,
        # which is then on (off since the first import: firmware_sim.startup). No collection
        # first: it would free 58 objects of 146 000, for 84 ms of start-up.
        startup.ready()
        boots = 1
        spent_s = 0.0
        while True:
            if not config.lockstep:
                # Realtime: the parameter file is written off the loop's thread (a write is
                # longer than a tick). Lockstep keeps writing on the loop's thread, so that a
                # change's tick depends on simulated time only (DESIGN.md "Two clocks").
                boot.store.start_writer()
            current = boot
            summary = current.fly(stop)
            if stop() or not current.reboot_requested():
                break
            # Reboot in place: the boot that ends keeps its run file beside --out, its log
            # is closed, the plant starts a new flight, and the next boot reads the files.
            spent_s += summary.ticks / config.loop_rate_hz if config.lockstep else summary.wall_s
            if arguments.out is not None:
                _save_run(_boot_run_file(arguments.out, boots), current, summary, arguments)
            current.shutdown()
            boot = None
            link.reset_plant()
            store = _store(arguments)
            config, warning = _reboot_config(arguments, store, info, spent_s)
            boot = _boot(arguments, store, config, links, link, start, kind, params)
            if boot.server is not None and current.server is not None:
                boot.server.take_backlog(current.server)
            boots += 1
            log.info("rebooted in place (boot %d)", boots)
            if warning is not None:
                log.warning("%s", warning)
                if isinstance(boot.vehicle, Commander):
                    boot.vehicle.messages.append((SEVERITY_WARNING, warning))
        _print_summary(summary, boot.config, scripted=kind is not None)
        _print_impairment_summary(link)
        if links is not None:
            _print_link_summary(links, boot.server)
        if arguments.out is not None:
            _save_run(arguments.out, boot, summary, arguments)
    except FcsimError as error:
        print(f"firmware-sim: {_who(arguments)}{error}", file=sys.stderr)
        return 1
    finally:
        if boot is not None:
            boot.shutdown()
        else:
            store.close()
        close_signing(signing, key_file)
        link.close()
        if links is not None:
            links.close()
        if hosted is not None:
            hosted.close()
        if plant is not None:
            stop_process(plant)
        transport.close_session(session)
        _remove_plant_socket(plant_socket)
    return 0


def _remove_plant_socket(plant_socket: Path | None) -> None:
    """Remove the plant socket's folder (zenoh leaves the socket and its lock file)."""
    if plant_socket is not None:
        shutil.rmtree(plant_socket.parent, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
