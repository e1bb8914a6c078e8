"""A pytest plugin for users' mission tests: a real vehicle in a few lines.

Registered as the pytest entry point ``fcsim``, so installing the project is enough:

    def test_takeoff(vehicle):
        vehicle.action.set_mode("GUIDED")
        vehicle.action.arm()
        vehicle.action.takeoff(5)
        vehicle.telemetry.wait_altitude(5, tolerance=0.3, timeout_s=60)

``vehicle`` starts a firmware with its plant in process (``--plant inproc``) in lockstep on free
loopback ports, as fast as it goes (no ``--speedup`` cap), yields a connected ``gcs_tools``
client, and stops the vehicle on teardown, also when the test fails. That is the fastest mode
that keeps the promise below: the plant placement and the pace change nothing in a lockstep
flight (``tests/e2e/test_helix_mission.py`` compares the two placements bit for bit).
``vehicle_factory(...)`` does the same with options: the controller, a gain preset or ``.parm``
file, faults, seed, a speed-up cap, realtime, a plant process. ``rebooted_vehicle`` is
``vehicle`` without a process start per test: one firmware per test module, reset to defaults
and rebooted in place (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) before each test (``reboot_fresh``);
a flight after such a reboot is the flight of a fresh start. ``wait_vehicle_time`` waits on
simulated time, with a wall-clock bound. ``swarm(n, arguments=None)`` starts ``firmware-sim
--count n`` (:func:`launch_swarm`) and returns a :class:`Swarm`: ``.vehicle(i)`` a client over
instance i's TCP port, ``.vehicle_by_sysid(k)`` one over the shared UDP port with system id k;
all stopped on teardown.

Determinism: a lockstep flight is the same, bit for bit, relative to its arming tick, however
long the vehicle waited on the ground and whenever the ground station's commands arrived
before arming, given the same parameters, mission and fault schedule
(``tests/e2e/test_helix_mission.py`` shows it on the paper's 100 s helix with two faults).
What makes it hold, and what a test must do for it:

- in lockstep, time is the tick counter; the wall clock paces nothing but ``--speedup``;
- disarmed on the ground, the plant's state is exactly static (ground contact, motors
  stopped) and the controller's integrators are held at zero, so the state at arming does
  not depend on when arming happens;
- set the mode to AUTO first, then arm: arming in AUTO starts the mission on the arming tick.
  Arming in GUIDED and switching to AUTO later starts it at whatever tick the mode command
  arrives, which depends on the wall clock;
- schedule faults relative to arming (``FLT_START``, ``FLT_START_M<i>`` ≥ 0, ``gcs fault
  inject --at``): start times count in whole microseconds from the arming tick, so a fault
  begins on the same plant sub-step in every run. A fault set "now" (-1, or a motor switched
  off by MAV_CMD_INJECT_FAILURE, which is run-time state a restart clears) starts when its
  command arrives, and so does anything else a ground station changes in flight
  (parameters, modes, targets);
- the only random numbers are the sensor noise's (SIM_SEED, SIM_NOISE_*; none by default),
  a function of the seed and the ticks since arming (``core.sensors``).

This module is the one place in ``firmware_sim`` that uses ``gcs_tools``: it is a test harness
for users, not flight code.
"""

import contextlib
import os
import secrets
import signal
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from firmware_sim.testing.zygote import ForkedProcess, shared_zygote
from gcs_tools.client import Vehicle
from gcs_tools.errors import GcsTimeoutError

CONNECT_BOUND_S = 120.0
"""How long a vehicle may take to come up (a cold compile cache takes tens of seconds)."""
LOCKSTEP_VEHICLE_NICE = 10
"""The niceness :func:`launch_vehicle` adds to a lockstep vehicle. Uncapped, it ticks as fast
as it can also while its test has nothing for it to do (a test between two requests, or
another test of the session working), and it has no deadline to keep: at a lower priority it
takes only the CPU the test processes and programs do not want. This suite on this 2-core
machine, with 3 workers, took 294-297 s of wall time and 535 s of CPU (4 runs) at the same
priority, and 267 s and 483 s with its lockstep vehicles at niceness 10 (281-283 s with its
realtime vehicles lowered too). A realtime vehicle keeps the caller's priority: its ticks
have deadlines."""


EPHEMERAL_PORTS = Path("/proc/sys/net/ipv4/ip_local_port_range")
"""Linux's range of ports it hands out by itself (to a connecting socket, to a bind to 0)."""
FIXED_PORTS_SPAN = 16384
"""How many ports below the ephemeral range :func:`free_port` draws from (16384-32767 with
Linux's default range)."""
_port_cursor: list[int] = []
"""Where this process's walk through the fixed ports is (empty until the first draw)."""


def fixed_port_range(ephemeral: Path = EPHEMERAL_PORTS) -> range | None:
    """Ports the kernel never hands out by itself: the FIXED_PORTS_SPAN below its ephemeral
    range, or what is above it when too little is below; None where the range is not known
    (not Linux) or leaves no room."""
    try:
        low, high = (int(value) for value in ephemeral.read_text().split())
    except (OSError, ValueError):
        return None
    if low - 1024 >= 1024:
        return range(max(1024, low - FIXED_PORTS_SPAN), low)
    if 65535 - high >= 1024:
        return range(high + 1, 65536)
    return None


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that nothing is bound to right now, for a process to bind soon.

    A port from a bind to 0 lies in the kernel's ephemeral range, so between this probe and
    the vehicle's bind the kernel may hand it to any socket that connects or binds to 0 (seen
    in a parallel suite: a vehicle's TCP port taken, "Address already in use"). The port comes
    from :func:`fixed_port_range` instead, where only an explicit bind can take it: each
    process walks those ports in order from a random start, so parallel test processes draw
    different ports, and the probe's bind skips any that something holds. Where that range is
    not known, a bind to 0 gives the port."""
    ports = fixed_port_range()
    if ports is not None:
        if not _port_cursor:
            _port_cursor.append(secrets.randbelow(len(ports)))
        for _ in range(len(ports)):
            port = ports[_port_cursor[0] % len(ports)]
            _port_cursor[0] += 1
            with socket.socket(socket.AF_INET, kind) as probe:
                try:
                    probe.bind(("127.0.0.1", port))
                except OSError:
                    continue
                return port
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


FRESH_MODULES = {
    "firmware-sim": "firmware_sim.autopilot",
    "plant-sim": "firmware_sim.plant",
    "gcs": "gcs_tools.cli",
}
"""What ``python -m`` runs for each program of ``zygote.PROGRAMS`` in a fresh interpreter: the
firmware and the plant as their console scripts start them (``firmware_sim.startup``)."""


def fresh_command(program: str) -> list[str]:
    """The command line that starts ``program`` (a key of ``zygote.PROGRAMS``) as a fresh
    interpreter: ``python -m`` of its module (:data:`FRESH_MODULES`)."""
    return [sys.executable, "-m", FRESH_MODULES[program]]


ProcessHandle = subprocess.Popen[str] | ForkedProcess
"""A started program: what ``VehicleProcess`` and the tests use of it is common to both."""


def _end(process: ProcessHandle, number: int, bound_s: float, kill: Callable[[], None]) -> int:
    """Signal ``process`` to end (``number``: the Ctrl-C it handles), wait up to ``bound_s``,
    then ``kill()`` it if it has not ended; its exit status."""
    if process.poll() is None:
        process.send_signal(number)
        try:
            process.wait(bound_s)
        except subprocess.TimeoutExpired:
            kill()
    return process.wait()


@dataclass
class VehicleProcess:
    """A running firmware-sim (with its plant in process or as a child) serving MAVLink on
    loopback."""

    process: ProcessHandle
    """The firmware's process: a ``subprocess.Popen`` or a zygote's child."""
    tcp_port: int
    """``tcpin`` endpoint: connect with ``tcp:127.0.0.1:PORT``."""
    udp_port: int
    """``udpin`` endpoint: connect with ``udpout:127.0.0.1:PORT``."""
    log_path: Path
    """The firmware's and plant's stderr."""
    params_file: Path
    """Where its parameters persist (its mission beside it, its logs in ``<stem>-logs/``)."""
    zenoh_listen: str = ""
    """The zenoh endpoint it listens on (``tcp/127.0.0.1:PORT``), where a plant started by
    hand (``plant-sim --zenoh-connect``) finds it."""

    @property
    def tcp_url(self) -> str:
        return f"tcp:127.0.0.1:{self.tcp_port}"

    @property
    def udp_url(self) -> str:
        return f"udpout:127.0.0.1:{self.udp_port}"

    def finish(self, bound_s: float = CONNECT_BOUND_S) -> int:
        """Stop the firmware as Ctrl-C does (SIGTERM), so that it ends its flight and writes
        its run file (``--out``); its exit status. Killed if it has not ended in ``bound_s``."""
        return _end(self.process, signal.SIGTERM, bound_s, self.stop)

    def stop(self) -> None:
        """Kill the firmware and its plant (the plant also stops by itself when orphaned)."""
        children = Path(f"/proc/{self.process.pid}/task/{self.process.pid}/children")
        with contextlib.suppress(OSError):
            for pid in children.read_text().split():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(int(pid), signal.SIGKILL)
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()


def firmware_arguments(
    params_file: Path,
    tcp_port: int,
    udp_port: int,
    zenoh_port: int,
    plant: str,
    arguments: list[str] | None = None,
) -> list[str]:
    """The ``firmware-sim`` command line of a test vehicle (see :func:`launch_vehicle`):
    MAVLink on ``tcpin`` and ``udpin`` loopback ports, zenoh listening on a loopback port, the
    parameters, mission and logs beside ``params_file``, then ``--plant`` and ``arguments``
    (lockstep when None)."""
    return [
        "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}",
        "--mavlink", f"tcpin:127.0.0.1:{tcp_port}",
        "--mavlink", f"udpin:127.0.0.1:{udp_port}",
        "--params-file", str(params_file),
        "--log-dir", str(params_file.with_name(f"{params_file.stem}-logs")),
        "--plant", plant,
        *(arguments if arguments is not None else ["--lockstep"]),
    ]  # fmt: skip


def launch_vehicle(
    params_file: Path,
    arguments: list[str] | None = None,
    *,
    plant: str = "inproc",
    ports: tuple[int, int, int] | None = None,
) -> VehicleProcess:
    """Start firmware-sim (lockstep, uncapped, unless ``arguments`` say otherwise) with its
    plant placed as ``plant`` says (``--plant``: "inproc" in its process, "process" a
    plant-sim child; firmware-sim refuses another value, naming the allowed ones, in the
    vehicle's log), its parameters and mission persisted beside ``params_file`` and its
    onboard logs in ``<params_file stem>-logs/`` beside it, on free loopback ports (or on
    ``ports``, TCP, UDP and zenoh, an earlier start's: a restart with the same command line).

    Forked from this process's zygote (``zygote``: the same program, without its second or two
    of imports and kernel loads) unless forking is off (:func:`set_forking`, pytest's
    ``--fcsim-exec``), when it is a fresh ``python -m firmware_sim.autopilot``. A lockstep
    vehicle runs :data:`LOCKSTEP_VEHICLE_NICE` lower in priority than its caller."""
    tcp_port, udp_port, zenoh_port = ports or (
        free_port(),
        free_port(socket.SOCK_DGRAM),
        free_port(),
    )
    argv = firmware_arguments(params_file, tcp_port, udp_port, zenoh_port, plant, arguments)
    log_path = params_file.with_suffix(".log")
    nice = LOCKSTEP_VEHICLE_NICE if "--lockstep" in argv else 0
    process: ProcessHandle
    if _forking:
        log_path.write_text("")  # the child appends; a start begins its log afresh
        process = shared_zygote().spawn("firmware-sim", argv, stderr=log_path, nice=nice)
    else:
        with log_path.open("w") as log:  # a file, not a pipe: a pipe nobody reads fills up
            process = subprocess.Popen(
                ["nice", "-n", str(nice), *fresh_command("firmware-sim"), *argv],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=log,
                text=True,
            )
    return VehicleProcess(
        process, tcp_port, udp_port, log_path, params_file, f"tcp/127.0.0.1:{zenoh_port}"
    )


_forking = True


def set_forking(enabled: bool) -> None:
    """Whether :func:`launch_vehicle` and :func:`run_program` fork from the zygote (the
    default) or start fresh interpreters."""
    global _forking
    _forking = enabled


def forking() -> bool:
    """Whether vehicles and programs are forked from the zygote (:func:`set_forking`)."""
    return _forking


def run_program(
    program: str,
    argv: list[str],
    *,
    timeout_s: float,
    cwd: Path | None = None,
    started: list[ProcessHandle] | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run ``firmware-sim``, ``plant-sim`` or ``gcs`` with ``argv`` to completion, as
    ``subprocess.run(..., capture_output=True, text=True, timeout=timeout_s)`` does: forked
    from the zygote, or a fresh ``python -m`` of its module when forking is off. The process
    is appended to ``started`` as soon as it runs (a tracker that stops it, and its children,
    if the caller fails)."""
    if _forking:
        return shared_zygote().run(program, argv, timeout_s=timeout_s, cwd=cwd, started=started)
    process = subprocess.Popen(
        [*fresh_command(program), *argv],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
    )
    if started is not None:
        started.append(process)
    try:
        stdout, stderr = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.communicate()
        raise
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--fcsim-exec",
        action="store_true",
        help="start every vehicle and program as a fresh interpreter instead of forking it "
        "from a warmed-up parent (firmware_sim.testing.zygote)",
    )


def pytest_configure(config: pytest.Config) -> None:
    if config.getoption("--fcsim-exec", default=False):
        set_forking(False)


SWARM_TCP_STRIDE = 10
"""Instance i's TCP port is the base + 10 i (``firmware_sim.autopilot.swarm``)."""


def free_port_run(kind: int, count: int, stride: int, avoid: set[int]) -> int:
    """A base port P such that P + stride*i, i < count, are free now and none is in ``avoid``.

    A run that fails moves :func:`free_port`'s walk past its span: the walk draws ports in
    order, so the next base would otherwise fall inside the same run (a run of 32 after the
    32 TCP ports 10 apart just drawn met one of them on every one of 200 tries)."""
    span = stride * (count - 1)
    allowed = fixed_port_range()
    for _ in range(200):
        base = free_port(kind)
        ports = range(base, base + span + 1, stride)
        inside = ports[-1] in allowed if allowed is not None else ports[-1] <= 65535
        if inside and not avoid.intersection(ports) and _all_bindable(kind, ports):
            return base
        if _port_cursor:
            _port_cursor[0] += span
    raise RuntimeError(f"no run of {count} free loopback ports {stride} apart found")


def _all_bindable(kind: int, ports: range) -> bool:
    """Whether every one of ``ports`` on 127.0.0.1 binds right now."""
    try:
        with contextlib.ExitStack() as stack:
            for port in ports:
                probe = stack.enter_context(socket.socket(socket.AF_INET, kind))
                probe.bind(("127.0.0.1", port))
    except OSError:
        return False
    return True


@dataclass
class SwarmProcess:
    """A running ``firmware-sim --count N`` (its plant-sim and N instances) on loopback."""

    process: subprocess.Popen[str]
    count: int
    tcp_base: int
    gcs_port: int
    api_base: int
    zenoh_listen: str
    """The plant's zenoh endpoint (``tcp/127.0.0.1:PORT``): ``firmware-sim --instance`` and
    other tools connect there."""
    log_path: Path
    """The supervisor's, the plant's and every instance's stderr."""
    directory: Path
    """Its working directory: parameters in ``logs/params-<vehicle>.parm``, onboard logs in
    ``logs/<vehicle>/``."""

    def tcp_url(self, instance: int) -> str:
        """Instance ``instance``'s ``tcpin`` endpoint, for a client: ``tcp:127.0.0.1:PORT``."""
        return f"tcp:127.0.0.1:{self.tcp_base + SWARM_TCP_STRIDE * instance}"

    @property
    def gcs_udp_url(self) -> str:
        """The shared port every instance sends to, for a client: ``udpin:127.0.0.1:PORT``."""
        return f"udpin:127.0.0.1:{self.gcs_port}"

    def api_udp_url(self, instance: int) -> str:
        """Instance ``instance``'s API port, for a client: ``udpin:127.0.0.1:PORT``."""
        return f"udpin:127.0.0.1:{self.api_base + instance}"

    def children(self) -> dict[str, int]:
        """The swarm's processes by role: ``"plant"`` and ``"instance <i>"`` -> pid."""
        roles: dict[str, int] = {}
        path = Path(f"/proc/{self.process.pid}/task/{self.process.pid}/children")
        with contextlib.suppress(OSError):
            for pid in (int(p) for p in path.read_text().split()):
                with contextlib.suppress(OSError):
                    argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                    if b"firmware_sim.plant" in argv:
                        roles["plant"] = pid
                    elif b"--instance" in argv:
                        roles[f"instance {int(argv[argv.index(b'--instance') + 1])}"] = pid
        return roles

    def finish(self, bound_s: float = CONNECT_BOUND_S) -> int:
        """Stop the swarm as Ctrl-C does (SIGINT to the supervisor, which stops the rest); its
        exit status. Everything is killed if it has not ended in ``bound_s``."""
        return _end(self.process, signal.SIGINT, bound_s, self.stop)

    def stop(self) -> None:
        """Kill every process of the swarm (instances, plant, supervisor)."""
        for pid in self.children().values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()


def launch_swarm(directory: Path, count: int, arguments: list[str] | None = None) -> SwarmProcess:
    """Start ``firmware-sim --count count`` (lockstep, uncapped, unless ``arguments`` say
    otherwise) in ``directory`` (its parameters, missions and logs there) on free loopback
    ports: a zenoh port for its plant, a TCP base whose ``count`` ports (10 apart) are free,
    a shared GCS UDP port and an API base whose ``count`` ports are free."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "logs").mkdir(exist_ok=True)
    zenoh_port = free_port()
    tcp_base = free_port_run(socket.SOCK_STREAM, count, SWARM_TCP_STRIDE, {zenoh_port})
    gcs_port = free_port(socket.SOCK_DGRAM)
    tcp_ports = {tcp_base + SWARM_TCP_STRIDE * i for i in range(count)}
    api_base = free_port_run(socket.SOCK_DGRAM, count, 1, {gcs_port, zenoh_port, *tcp_ports})
    listen = f"tcp/127.0.0.1:{zenoh_port}"
    log_path = directory / "swarm.log"
    command = [
        *fresh_command("firmware-sim"),
        "--count", str(count),
        "--zenoh-listen", listen,
        "--tcp-port-base", str(tcp_base),
        "--gcs-udp-port", str(gcs_port),
        "--api-udp-port-base", str(api_base),
        *(arguments if arguments is not None else ["--lockstep"]),
    ]  # fmt: skip
    with log_path.open("w") as log:  # a file, not a pipe: a pipe nobody reads fills and blocks
        process = subprocess.Popen(
            command,
            cwd=directory,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
        )
    return SwarmProcess(process, count, tcp_base, gcs_port, api_base, listen, log_path, directory)


def wait_vehicle_time(vehicle: Vehicle, seconds: float, bound_s: float = CONNECT_BOUND_S) -> None:
    """Wait until ``seconds`` more of vehicle (simulated) time have passed."""
    start = vehicle.telemetry.latest().time_boot_ms
    vehicle.telemetry.wait_for(
        lambda t: t.time_boot_ms - start >= seconds * 1000,
        f"{seconds:g} s of vehicle time",
        bound_s,
    )


def reboot_fresh(process: VehicleProcess, bound_s: float = CONNECT_BOUND_S) -> None:
    """Make a running vehicle what a fresh start of it would be, without starting a process:
    disarmed (forced, also in the air: the reboot puts the plant back on the ground at home),
    every parameter back to its default, no mission, a reboot in place, then the logs of
    earlier boots erased. A lockstep flight after it is the flight of a fresh start, bit for
    bit relative to arming (``tests/e2e/test_helix_mission.py``); what differs is outside the
    vehicle: log numbers go on counting, and links keep their peers and sequence numbers."""
    with Vehicle.connect(process.tcp_url, timeout_s=bound_s) as client:
        if client.telemetry.latest().armed:
            client.action.disarm(force=True)
        client.params.reset()
        client.mission.clear()
        client.action.reboot()
        client.logs.erase()


VehicleFactory = Callable[..., Vehicle]


@pytest.fixture
def vehicle_factory(tmp_path: Path) -> Iterator[VehicleFactory]:
    """Make vehicles with options; every one is stopped when the test ends.

    Options: ``controller`` ("regular" or "cascaded"), ``gains`` (a ``.parm`` file loaded
    before the test flies), ``faults`` (``FLT_*`` parameter values, e.g. {"FLT_SPD_M2": 0.3,
    "FLT_START": 20}), ``seed`` (SIM_SEED), ``speedup`` (a lockstep cap; None, the default,
    runs as fast as it goes), ``realtime`` (False), ``plant`` ("inproc", the default, or
    "process" for a plant-sim child).
    """
    started: list[tuple[VehicleProcess, Vehicle | None]] = []

    def make(
        controller: str | None = None,
        gains: Path | str | None = None,
        faults: dict[str, float] | None = None,
        seed: int | None = None,
        speedup: float | None = None,
        realtime: bool = False,
        plant: str = "inproc",
    ) -> Vehicle:
        arguments = [] if realtime else ["--lockstep"]
        if speedup is not None and not realtime:
            arguments += ["--speedup", str(speedup)]
        index = len(started)
        process = launch_vehicle(tmp_path / f"vehicle{index}.parm", arguments, plant=plant)
        started.append((process, None))
        try:
            client = Vehicle.connect(process.tcp_url, timeout_s=CONNECT_BOUND_S)
        except GcsTimeoutError as error:
            raise GcsTimeoutError(
                error.what, error.timeout_s, f"vehicle log: {process.log_path.read_text()}"
            ) from error
        started[index] = (process, client)
        if controller is not None:
            client.params.set("SMC_TYPE", {"regular": 0, "cascaded": 1}[controller])
        if gains is not None:
            client.params.load(gains)
        if seed is not None:
            client.params.set("SIM_SEED", seed)
        for name, value in (faults or {}).items():
            client.params.set(name, value)
        return client

    try:
        yield make
    finally:
        for process, client in started:
            if client is not None:
                client.close()
            process.stop()


@pytest.fixture
def vehicle(vehicle_factory: VehicleFactory) -> Vehicle:
    """A vehicle with default parameters, connected, stopped when the test ends."""
    return vehicle_factory()


@pytest.fixture(scope="module")
def shared_vehicle_process(tmp_path_factory: pytest.TempPathFactory) -> Iterator[VehicleProcess]:
    """One lockstep vehicle (plant in process, uncapped) for the tests of a module that use
    :func:`rebooted_vehicle`; stopped after the module."""
    process = launch_vehicle(tmp_path_factory.mktemp("shared-vehicle") / "vehicle.parm")
    try:
        yield process
    finally:
        process.stop()


@pytest.fixture
def rebooted_vehicle(shared_vehicle_process: VehicleProcess) -> Iterator[Vehicle]:
    """:func:`vehicle` without a process start per test: the module's one vehicle, made fresh
    by :func:`reboot_fresh` (defaults, no mission, rebooted in place) before each test, and a
    client connected to it: 0.04 s a test, against 0.21 s for a forked start (measured
    2026-12-24, docs/lockstep-and-testing.md)."""
    if shared_vehicle_process.process.poll() is not None:
        raise RuntimeError(
            f"the module's shared vehicle exited with {shared_vehicle_process.process.returncode}"
            f"; log:\n{shared_vehicle_process.log_path.read_text()[-2000:]}"
        )
    reboot_fresh(shared_vehicle_process)
    client = Vehicle.connect(shared_vehicle_process.tcp_url, timeout_s=CONNECT_BOUND_S)
    try:
        yield client
    finally:
        client.close()


class Swarm:
    """A running swarm (:func:`launch_swarm`) and its ground-station clients, made by the
    :func:`swarm` fixture. Instance i (0-based) is system id i + 1."""

    def __init__(self, process: SwarmProcess) -> None:
        self.process = process
        """The swarm's processes and ports (``tcp_url(i)``, ``gcs_udp_url``, ``api_udp_url(i)``)."""
        self._by_instance: dict[int, Vehicle] = {}
        self._by_sysid: tuple[int, Vehicle] | None = None

    @property
    def count(self) -> int:
        return self.process.count

    def vehicle(self, instance: int) -> Vehicle:
        """A client of instance ``instance`` (0 to count - 1) over its own TCP port, connected
        on the first call and kept; ValueError naming an instance the swarm lacks."""
        self._check_instance(instance)
        client = self._by_instance.get(instance)
        if client is None:
            client = self._connect(self.process.tcp_url(instance), None)
            self._by_instance[instance] = client
        return client

    def vehicle_by_sysid(self, system_id: int) -> Vehicle:
        """A client of system ``system_id`` (1 to count) over the swarm's shared UDP port
        (``Vehicle.connect(gcs_udp_url, system_id=...)``). One client at a time holds the
        shared port (one socket is bound to it): asking for another system closes the
        previous one's client; asking for the same one again returns it."""
        self._check_instance(system_id - 1)
        if self._by_sysid is not None:
            held, client = self._by_sysid
            if held == system_id:
                return client
            client.close()
            self._by_sysid = None
        client = self._connect(self.process.gcs_udp_url, system_id)
        self._by_sysid = (system_id, client)
        return client

    def close(self) -> None:
        """Close every client and kill every process of the swarm."""
        clients = list(self._by_instance.values())
        if self._by_sysid is not None:
            clients.append(self._by_sysid[1])
        for client in clients:
            client.close()
        self._by_instance.clear()
        self._by_sysid = None
        self.process.stop()

    def _check_instance(self, instance: int) -> None:
        if not 0 <= instance < self.count:
            raise ValueError(
                f"instance {instance} (system id {instance + 1}) is not in this swarm of "
                f"{self.count}: instances 0-{self.count - 1}, system ids 1-{self.count}"
            )

    def _connect(self, url: str, system_id: int | None) -> Vehicle:
        if self.process.process.poll() is not None:
            raise RuntimeError(
                f"the swarm exited with {self.process.process.returncode}; log:\n"
                f"{self.process.log_path.read_text()[-2000:]}"
            )
        try:
            return Vehicle.connect(url, timeout_s=CONNECT_BOUND_S, system_id=system_id)
        except GcsTimeoutError as error:
            raise GcsTimeoutError(
                error.what, error.timeout_s,
                f"swarm log: {self.process.log_path.read_text()[-2000:]}",
            ) from error  # fmt: skip


SwarmFactory = Callable[..., Swarm]


@pytest.fixture
def swarm(tmp_path: Path) -> Iterator[SwarmFactory]:
    """Make swarms: ``swarm(n, arguments=None)`` starts ``firmware-sim --count n`` on free
    loopback ports (:func:`launch_swarm`; lockstep and uncapped unless ``arguments`` say
    otherwise) and returns a :class:`Swarm`; every swarm and client is stopped when the test
    ends, pass or fail."""
    started: list[Swarm] = []

    def make(count: int, arguments: list[str] | None = None) -> Swarm:
        directory = tmp_path / f"swarm{len(started)}"
        made = Swarm(launch_swarm(directory, count, arguments))
        started.append(made)
        return made

    try:
        yield make
    finally:
        for made in started:
            made.close()
