"""Many vehicles: the numbering of firmware instances, their homes, and ``firmware-sim --count N``.

Instance ``i`` (0-based) of a swarm is vehicle ``str(i + 1)`` on zenoh, SYSID_THISMAV ``i + 1``
by default, and has three MAVLink links (ArduPilot's ``-I`` and PX4's conventions):

- ``tcpin:127.0.0.1:(TCP_BASE + 10 i)``, one TCP port per instance;
- ``udpout:127.0.0.1:GCS_PORT``, shared by every instance (a ground station tells the vehicles
  apart by system id);
- ``udpout:127.0.0.1:(API_BASE + i)``, one port per instance for a MAVSDK-style API client.

Its start in the plant's world frame is a base point plus its offset (``--offset-line
BEARING,METRES``, ``core.formation``), and its geodetic home is HOME_LAT/LON/ALT moved by that
offset (``mavlink.frames``), so that one world point has the same latitude and longitude in
every instance. A home file gives each instance's home instead, one ``LAT,LON,ALT`` line per
instance; the offset is then line i's position seen from line 0.

``firmware-sim --count N`` is a supervisor (:func:`run_supervisor`): one ``plant-sim
--vehicles N`` child and N ``firmware-sim --instance i`` children (on a cold compile cache,
instance 0 first and the others once it has put the firmware's kernels in the cache,
``core._jit``). Ctrl-C or SIGTERM stops them all; an instance that ends (crash,
``--duration``) is logged and the others fly on (the plant handles its vehicle as a lost
controller); when every instance has ended the plant is stopped.

Must not import: ``firmware_sim.plant`` (the plant is another program), ``gcs_tools``.
"""

import contextlib
import ctypes
import logging
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from firmware_sim.autopilot.processes import STOP_GRACE_S, StopFlag, start_plant, stop_process
from firmware_sim.core._jit import is_warm
from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.formation import offset_line, parse_offset_line
from firmware_sim.mavlink import frames
from firmware_sim.parameters.spec import Registry

MAX_COUNT = 64
"""The most instances ``--count`` starts (the plant's world and the port plan are sized so)."""
MAX_INSTANCE = 254
"""The highest ``--instance``: its SYSID_THISMAV default, ``instance + 1``, is at most 255."""
DEFAULT_TCP_BASE = 5760
DEFAULT_GCS_PORT = 14550
DEFAULT_API_BASE = 14540
TCP_STRIDE = 10
"""Instance i's TCP port is ``TCP_BASE + TCP_STRIDE * i`` (ArduPilot SITL's ``-I``)."""
SUPERVISOR_POLL_S = 0.1
"""How often the supervisor looks at its children (it does nothing else)."""
FIRMWARE_KERNELS = "firmware"
"""The compile-cache mark of a firmware whose kernels are in the cache (``core._jit``)."""
COLD_CACHE_BOUND_S = 600.0
"""How long the other instances wait for the first to fill a cold compile cache; then they
start anyway (a cache that cannot be marked, or a machine slower than any seen)."""

log = logging.getLogger("firmware.swarm")

PR_SET_PDEATHSIG = 1


def vehicle_id(instance: int) -> str:
    """The zenoh vehicle id of ``instance``: ``str(instance + 1)``."""
    return str(instance + 1)


def system_id(instance: int) -> int:
    """The default SYSID_THISMAV of ``instance``: ``instance + 1``."""
    return instance + 1


@dataclass(frozen=True)
class Numbering:
    """The port plan of a swarm; a base of 0 turns that family of links off."""

    tcp_base: int = DEFAULT_TCP_BASE
    gcs_port: int = DEFAULT_GCS_PORT
    api_base: int = DEFAULT_API_BASE

    def tcp_port(self, instance: int) -> int | None:
        """The ``tcpin`` port of ``instance``, None when TCP is off."""
        return self.tcp_base + TCP_STRIDE * instance if self.tcp_base else None

    def api_port(self, instance: int) -> int | None:
        """The API ``udpout`` port of ``instance``, None when API links are off."""
        return self.api_base + instance if self.api_base else None

    def mavlink_specs(self, instance: int) -> list[str]:
        """The MAVLink endpoint specs of ``instance``, in the order of the single vehicle's
        defaults (GCS, API, TCP; the order is each link's signing link id)."""
        specs = []
        if self.gcs_port:
            specs.append(f"udpout:127.0.0.1:{self.gcs_port}")
        if (api := self.api_port(instance)) is not None:
            specs.append(f"udpout:127.0.0.1:{api}")
        if (tcp := self.tcp_port(instance)) is not None:
            specs.append(f"tcpin:127.0.0.1:{tcp}")
        return specs

    def check(self, instances: Sequence[int]) -> None:
        """ConfigError naming the option and value when a port of ``instances`` is out of
        range or used twice (a TCP port on a UDP port's number counts as twice: one number,
        one link, is what a person can keep apart)."""
        for option, value in (
            ("--tcp-port-base", self.tcp_base),
            ("--gcs-udp-port", self.gcs_port),
            ("--api-udp-port-base", self.api_base),
        ):
            if not 0 <= value <= 65535:
                raise ConfigError(f"{option} {value}: a port is 1..65535 (0 turns it off)")
        owners: dict[int, str] = {}
        if self.gcs_port:
            owners[self.gcs_port] = f"the shared GCS UDP port (--gcs-udp-port {self.gcs_port})"
        for instance in instances:
            for port, what in (
                (self.api_port(instance), f"--api-udp-port-base {self.api_base} + {instance}"),
                (
                    self.tcp_port(instance),
                    f"--tcp-port-base {self.tcp_base} + {TCP_STRIDE}*{instance}",
                ),
            ):
                if port is None:
                    continue
                kind = "API UDP" if what.startswith("--api") else "TCP"
                label = f"the {kind} port {port} of instance {instance} ({what})"
                if port > 65535:
                    raise ConfigError(f"{label} is beyond 65535: choose a lower base or fewer")
                if port in owners:
                    raise ConfigError(f"{label} is also {owners[port]}: choose other bases")
                owners[port] = label


def parameter_registry(registry: Registry, instance: int) -> Registry:
    """``registry`` with SYSID_THISMAV defaulting to ``instance + 1``: a value stored in the
    instance's parameter file still wins, as for any parameter, and a reset to defaults gives
    the instance its number back."""
    return Registry(
        replace(spec, default=system_id(instance)) if spec.name == "SYSID_THISMAV" else spec
        for spec in registry
    )


# --- homes -----------------------------------------------------------------------------------

Geodetic = tuple[float, float, float]
"""(latitude °, longitude °, altitude m AMSL)."""


def parse_home_file(path: Path) -> list[Geodetic]:
    """The homes of a home file: one ``LAT,LON,ALT`` line per instance, in instance order;
    blank lines and ``#`` comments are skipped. ConfigError naming the file, the line and the
    value that is not a home."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"--home-file {path}: cannot read it: {error}") from None
    homes: list[Geodetic] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [part.strip() for part in line.split(",")]
        try:
            if len(parts) != 3:
                raise ValueError("not three numbers LAT,LON,ALT")
            lat, lon, alt = (float(part) for part in parts)
            frames.Home(lat, lon, alt)  # the one check of a home
        except ValueError as error:
            raise ConfigError(
                f"--home-file {path} line {number}: {line!r} is not a home LAT,LON,ALT "
                f"(degrees, degrees, metres AMSL): {error}"
            ) from None
        homes.append((lat, lon, alt))
    if not homes:
        raise ConfigError(f"--home-file {path}: no home in it (one LAT,LON,ALT line per instance)")
    return homes


@dataclass(frozen=True)
class Placement:
    """Where instances start and what their homes are: by an offset line from HOME_* (the
    default: one point, no offset), or by a home file."""

    bearing_deg: float = 0.0
    spacing_m: float = 0.0
    homes: tuple[Geodetic, ...] | None = None
    """The home file's lines, or None for the offset line."""
    source: str = ""
    """The option that gave the homes, for messages."""

    def check(self, count: int) -> None:
        """ConfigError when a home file has fewer lines than ``count`` instances."""
        if self.homes is not None and len(self.homes) < count:
            raise ConfigError(
                f"{self.source}: {len(self.homes)} home lines for {count} instances "
                f"(line {len(self.homes) + 1} is missing)"
            )

    def offset(self, instance: int) -> FloatArray:
        """(3,) world-frame offset of ``instance``'s start from the base point (m, NWU)."""
        if self.homes is None:
            line: FloatArray = offset_line(instance + 1, self.bearing_deg, self.spacing_m)
            return np.asarray(line[instance], dtype=np.float64)
        self.check(instance + 1)
        first = frames.Home(*self.homes[0])
        lat, lon, _ = self.homes[instance]
        # The world is flat with its ground at z = 0: the homes place vehicles across it, and
        # each instance's altitude is its own line's (its z = 0 is there).
        ned = frames.ned_from_global(first, lat, lon, first.alt_m)
        return frames.world_from_ned(ned)

    def home(self, instance: int, base_home: Geodetic) -> Geodetic:
        """The geodetic home of ``instance``: its home file line, or ``base_home`` (HOME_*)
        moved by its offset."""
        if self.homes is not None:
            self.check(instance + 1)
            return self.homes[instance]
        offset = self.offset(instance)
        if not np.any(offset):
            return base_home
        return frames.global_from_ned(frames.Home(*base_home), frames.ned_from_world(offset))


def placement(offset_line_text: str | None, home_file: Path | None) -> Placement:
    """The placement the options ask for; ConfigError naming the bad value."""
    if offset_line_text is not None and home_file is not None:
        raise ConfigError("--offset-line and --home-file both place the instances: give one")
    if home_file is not None:
        return Placement(homes=tuple(parse_home_file(home_file)), source=f"--home-file {home_file}")
    if offset_line_text is not None:
        try:
            bearing, spacing = parse_offset_line(offset_line_text)
        except ValueError as error:
            raise ConfigError(f"--offset-line: {error}") from None
        return Placement(bearing, spacing, source=f"--offset-line {offset_line_text}")
    return Placement()


# --- the supervisor --------------------------------------------------------------------------

FIRMWARE = [sys.executable, "-m", "firmware_sim.autopilot"]


def _die_with_parent() -> None:
    """In a child, before it runs: the kernel sends it SIGTERM when the supervisor dies, so
    that a supervisor killed outright (SIGKILL) leaves no instance flying."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _start_instance(instance: int, arguments: list[str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [*FIRMWARE, "--instance", str(instance), *arguments],
        stdin=subprocess.DEVNULL,
        process_group=0,  # a Ctrl-C reaches the supervisor, which stops instances, then plant
        preexec_fn=_die_with_parent,  # the supervisor runs no threads
    )


@dataclass(frozen=True)
class SwarmPlan:
    """What the supervisor starts: the plant's command line and each instance's."""

    plant: list[str]
    instance: list[str]
    """Options of every ``firmware-sim --instance i`` (after ``--instance i``)."""
    count: int


def run_supervisor(plan: SwarmPlan, stop: StopFlag) -> int:
    """Run a swarm until every instance has ended or ``stop`` is set; the plant is stopped
    last. Exit status 0 when stopped, or when every instance ended with 0; else 1."""
    plant = start_plant(plan.plant, own_group=True)
    instances: dict[int, subprocess.Popen[bytes]] = {}
    statuses: dict[int, int] = {}
    try:
        if not is_warm(FIRMWARE_KERNELS) and plan.count > 1:
            instances[0] = _start_instance(0, plan.instance)
            _wait_for_warm_kernels(instances[0], stop)
        if not stop():  # a Ctrl-C while instance 0 compiled starts no others
            for instance in range(len(instances), plan.count):
                instances[instance] = _start_instance(instance, plan.instance)
        log.info(
            "swarm of %d: plant pid %d, instances %s",
            plan.count,
            plant.pid,
            ", ".join(f"{i}: pid {p.pid}" for i, p in instances.items()),
        )
        plant_reported = False
        while len(statuses) < plan.count and not stop():
            for instance, process in instances.items():
                if instance not in statuses and (status := process.poll()) is not None:
                    statuses[instance] = status
                    report = log.info if status == 0 else log.error
                    report(
                        "instance %d (vehicle %s) exited with status %d; %d still running",
                        instance,
                        vehicle_id(instance),
                        status,
                        plan.count - len(statuses),
                    )
            if not plant_reported and plant.poll() is not None:
                plant_reported = True
                log.error(
                    "the plant exited with status %d; the instances lose it", plant.returncode
                )
            time.sleep(SUPERVISOR_POLL_S)
    finally:
        stopping = [p for i, p in instances.items() if i not in statuses and p.poll() is None]
        for process in stopping:
            process.terminate()
        deadline = time.monotonic() + STOP_GRACE_S * 3
        for process in stopping:
            try:
                process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        stop_process(plant)
    if stop():
        return 0
    return 0 if all(status == 0 for status in statuses.values()) else 1


def _wait_for_warm_kernels(first: subprocess.Popen[bytes], stop: StopFlag) -> None:
    """On a cold compile cache: wait while ``first`` compiles the firmware's kernels into it,
    so that the other instances load them instead of compiling them all at once on the same
    cores (``core._jit``), until it has, has ended, ``stop`` is set or COLD_CACHE_BOUND_S."""
    log.info(
        "the compile cache is cold: instance 0 compiles the firmware's kernels, the other "
        "instances start once they are in it"
    )
    began = time.monotonic()
    while not is_warm(FIRMWARE_KERNELS):
        if first.poll() is not None or stop():
            return
        if time.monotonic() - began > COLD_CACHE_BOUND_S:
            log.warning(
                "instance 0 filled no compile cache in %.0f s: starting the others",
                COLD_CACHE_BOUND_S,
            )
            return
        time.sleep(SUPERVISOR_POLL_S)
    log.info("the firmware's kernels are in the cache after %.1f s", time.monotonic() - began)


def without_options(argv: Sequence[str], drop: set[str], flags: dict[str, bool]) -> list[str]:
    """``argv`` without the options in ``drop`` (and their values). ``flags`` maps every
    option string of the parser to whether it takes a value; an abbreviation argparse would
    accept is resolved the same way (a unique prefix)."""
    kept: list[str] = []
    tokens = list(argv)
    index = 0
    while index < len(tokens):
        token = tokens[index]
        index += 1
        if token == "--":
            kept.extend(tokens[index - 1 :])
            break
        name, equals, _ = token.partition("=")
        if not name.startswith("--"):
            kept.append(token)
            continue
        matches = [flag for flag in flags if flag == name] or [
            flag for flag in flags if flag.startswith(name)
        ]
        option = matches[0] if len(matches) == 1 else name
        takes_value = flags.get(option, False) and not equals
        if option in drop:
            index += 1 if takes_value else 0
            continue
        kept.append(token)
        if takes_value and index < len(tokens):
            kept.append(tokens[index])
            index += 1
    return kept


def format_position(position: FloatArray) -> str:
    """``X,Y,Z`` for ``plant-sim --initial-position``, exact to the last bit."""
    return ",".join(f"{float(v):.17g}" for v in position)
