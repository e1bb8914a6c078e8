"""Helpers of the protocol and end-to-end tests: free loopback ports, and firmware and plant
runs as real processes that are always stopped, also when a test fails."""

import contextlib
import os
import signal
import subprocess
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import zenoh

from firmware_sim.testing import (
    ProcessHandle,
    VehicleProcess,
    free_port,
    fresh_command,
    launch_vehicle,
    run_program,
)
from firmware_sim.wire import security
from firmware_sim.wire.dataflash import read_log
from gcs_tools.client import Vehicle
from gcs_tools.errors import GcsTimeoutError

FIRMWARE = fresh_command("firmware-sim")
PLANT = fresh_command("plant-sim")
NO_LOGS = ["--log-dir", "none"]
RUN_BOUND_S = 300.0
"""A bound so that a broken build fails instead of hanging CI; never a speed assertion."""


def zenoh_endpoint(scheme: str = "tcp") -> str:
    """A fresh loopback zenoh endpoint (``tcp/``, or ``tls/`` for a secured link)."""
    return f"{scheme}/127.0.0.1:{free_port()}"


def child_pids(pid: int) -> list[int]:
    """Direct children of ``pid`` (Linux /proc)."""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    try:
        return [int(p) for p in path.read_text().split()]
    except FileNotFoundError:
        return []


def alive(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "State:\tZ" not in status


class Processes:
    """Every process a test starts; all are killed at teardown."""

    def __init__(self) -> None:
        self.started: list[ProcessHandle] = []

    def start(self, command: list[str], **options: object) -> subprocess.Popen[str]:
        process = subprocess.Popen(  # type: ignore[call-overload]
            command, stdin=subprocess.DEVNULL, text=True, **options
        )
        self.started.append(process)
        return process

    def stop_all(self) -> None:
        for process in self.started:
            for pid in child_pids(process.pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            if process.poll() is None:
                process.kill()
            process.wait()


def run_firmware(
    processes: Processes,
    arguments: list[str],
    timeout_s: float = RUN_BOUND_S,
    *,
    zenoh_listen: str | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run firmware-sim (with its plant child) to completion on a fresh zenoh endpoint (or
    ``zenoh_listen``), writing no onboard log unless ``arguments`` give a ``--log-dir``."""
    listen = zenoh_listen or zenoh_endpoint()
    # --log-dir none: no onboard logs in the repository's logs/; a test that wants them
    # passes its own --log-dir, which argparse takes as the later one.
    return run_program(
        "firmware-sim",
        ["--zenoh-listen", listen, "--mavlink", "none", *NO_LOGS, *arguments],
        timeout_s=timeout_s,
        started=processes.started,
    )


def start_vehicle(
    processes: Processes,
    params_file: Path,
    arguments: list[str] | None = None,
    *,
    plant: str = "inproc",
) -> VehicleProcess:
    """Start an interactive vehicle (lockstep, uncapped, its plant in process, unless told
    otherwise) with its parameters persisted in ``params_file``. Stopped by ``processes``."""
    vehicle = launch_vehicle(params_file, arguments, plant=plant)
    processes.started.append(vehicle.process)
    return vehicle


TWO_STATION_SPEEDUP = 5
"""The lockstep cap of a vehicle that two ground stations read in turn, one of them on UDP,
where a test waits on the other for a message sent once (a parameter change broadcast).

While one station waits for its own answer, the other's datagrams queue in its socket. An
uncapped lockstep vehicle streams telemetry in vehicle time, about 2000 messages a wall
second at its 46x here, and each station gets all of them: one thread reading two stations
cannot keep up, and on a loaded machine the kernel dropped the one broadcast (seen once in a
fresh-clone suite). At 5x a station gets about 250 a second."""


def start_two_station_vehicle(processes: Processes, params_file: Path) -> VehicleProcess:
    """A lockstep vehicle capped at :data:`TWO_STATION_SPEEDUP`, its plant in process."""
    return start_vehicle(
        processes, params_file, ["--lockstep", "--speedup", str(TWO_STATION_SPEEDUP)]
    )


GCS_BOUND_S = 90.0
"""Bound on one ``gcs`` CLI run, so that a hang fails the test instead of the suite."""
REPO_ROOT = Path(__file__).resolve().parents[1]


def gcs(*arguments: str) -> subprocess.CompletedProcess[str]:
    """Run ``gcs ARGUMENTS`` (the ground-station CLI) to completion, from the repository root.

    Records no tlog (``--tlog none`` goes first, so the repository's ``logs/`` stays clean);
    a test that wants one passes its own ``--tlog``, which argparse takes as the later one."""
    return run_program("gcs", ["--tlog", "none", *arguments], timeout_s=GCS_BOUND_S, cwd=REPO_ROOT)


def expect(result: subprocess.CompletedProcess[str], status: int) -> None:
    """Assert that a ``gcs`` run exited with ``status``, showing its output if not."""
    assert result.returncode == status, (
        f"{' '.join(map(str, result.args))} exited {result.returncode}, expected {status}\n"
        f"stdout: {result.stdout}\nstderr: {result.stderr}"
    )


def log_ends_disarmed(path: Path) -> bool:
    """Whether the onboard log at ``path`` is complete: it ends with the disarming."""
    if not path.exists():
        return False
    log = read_log(path.read_bytes())
    names = [m.name for m in log.messages]
    if log.torn_tail_bytes or "ARM" not in names:
        return False
    # The disarming and what is told about it are written together, as the log's last chunk.
    last_arm = len(names) - 1 - names[::-1].index("ARM")
    tail = names[last_arm + 1 :]
    return log.messages[last_arm]["ArmState"] == 0 and set(tail) <= {"MSG"}


CLIENT_CONNECT_S = 60.0
"""Bound of a client's connect (the vehicle's start included): reached only when broken."""
CLIENT_BOUND_S = 20.0
"""Bound of every other wait of a client."""


def vehicle_log(vehicle: VehicleProcess) -> str:
    """The end of the firmware's stderr log, for a failure message."""
    return vehicle.log_path.read_text(errors="replace")[-2000:]


def connect_client(vehicle: VehicleProcess, url: str | None = None) -> Vehicle:
    """A ``gcs_tools`` client of ``vehicle`` (TCP unless ``url``); a vehicle that never
    answers fails the test with its exit status and log."""
    try:
        connected = Vehicle.connect(url or vehicle.tcp_url, timeout_s=CLIENT_CONNECT_S)
    except GcsTimeoutError as error:
        raise AssertionError(
            f"{error}; vehicle exit status {vehicle.process.poll()}, log:\n{vehicle_log(vehicle)}"
        ) from None
    connected.link.timeout_s = CLIENT_BOUND_S
    return connected


def stop_gracefully(vehicle: VehicleProcess) -> None:
    """Stop a vehicle as an operator would (SIGTERM: it stops its plant, then exits)."""
    vehicle.process.send_signal(signal.SIGTERM)
    vehicle.process.wait(timeout=CLIENT_BOUND_S)


def start_vehicles_on_one_port(
    processes: Processes,
    directory: Path,
    system_ids: list[int],
    gcs_port: int,
    arguments: list[str] | None = None,
) -> list[VehicleProcess]:
    """Single vehicles (lockstep, uncapped, plant in process, unless ``arguments`` say
    otherwise), each with its own SYSID_THISMAV from ``system_ids`` and, beside its own
    ``tcpin`` and ``udpin`` ports, a ``udpout`` to the one UDP port ``gcs_port`` that a ground
    station listens on (``udpin:127.0.0.1:<gcs_port>``): a swarm's shared port. Stopped by
    ``processes``."""
    shared_link = ["--mavlink", f"udpout:127.0.0.1:{gcs_port}"]
    started = []
    for system_id in system_ids:
        params_file = directory / f"vehicle-{system_id}.parm"
        params_file.write_text(f"SYSID_THISMAV,{system_id}\n")
        own = arguments if arguments is not None else ["--lockstep"]
        started.append(start_vehicle(processes, params_file, [*own, *shared_link]))
    return started


def firmware_helix(
    processes: Processes, directory: Path, name: str, options: list[str], seconds: float
) -> dict[str, np.ndarray]:
    """Every array of the run file of ``firmware-sim --lockstep --trajectory helix --controller
    cascaded --plant inproc`` flown for ``seconds`` with ``options`` (the gains among them),
    as vehicle ``name``; asserts it exited 0. What :func:`batch_helix` is compared with."""
    out = directory / f"{name}.npz"
    result = run_firmware(
        processes,
        [
            "--lockstep", "--trajectory", "helix", "--duration", f"{seconds:g}",
            "--controller", "cascaded", "--out", str(out), "--vehicle", name,
            "--plant", "inproc", *options,
        ],
    )  # fmt: skip
    assert result.returncode == 0, f"firmware-sim exited {result.returncode}:\n{result.stderr}"
    with np.load(out) as run:
        return {field: np.asarray(run[field]) for field in run.files}


def first_difference(
    flown: Mapping[str, np.ndarray], other: Mapping[str, np.ndarray], fields: Iterable[str]
) -> str | None:
    """Where two runs' arrays of ``fields`` first differ, bit for bit (a firmware run file
    against another, or against :func:`batch_helix`: the batch core computes what the
    firmware computes, ``core._jit``), as a message naming the field, the row and both
    rows; None if they are equal."""
    for field in fields:
        first = np.ascontiguousarray(flown[field])
        second = np.ascontiguousarray(other[field])
        if first.shape != second.shape:
            return f"{field}: shape {first.shape} against {second.shape}"
        rows = first.reshape(len(first), -1)
        other_rows = second.reshape(rows.shape)
        differing = (rows.view(np.uint8) != other_rows.view(np.uint8)).any(axis=1)
        if differing.any():
            row = int(np.flatnonzero(differing)[0])
            return f"{field} differs from row {row}: {rows[row]} against {other_rows[row]}"
    return None


def batch_helix(
    duration_s: float,
    faults: list[str] | tuple[str, ...] = (),
    state_delay_ticks: int = 0,
    command_delay_ticks: int = 0,
    sensor_noise: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The record (``core.sim.split_record``, every tick) of the helix flown by the batch
    core, one vehicle, the cascaded SMC with Table 2, as ``firmware-sim --lockstep
    --trajectory helix --gains table2`` flies it: what a firmware run file is compared with."""
    from firmware_sim.core import sim
    from firmware_sim.core.faults import fault_vector, parse_fault
    from firmware_sim.core.gains import preset
    from firmware_sim.core.guidance import REF_HELIX
    from gcs_tools.envelope import HelixFlight

    flight = HelixFlight(duration_s=duration_s)
    _, _, records = sim.simulate(
        flight.start()[None],
        preset("table2", "cascaded").to_vector()[None],
        flight.model.to_vector(),
        fault_vector([parse_fault(spec) for spec in faults])[None],
        REF_HELIX,
        flight.reference_params[None].copy(),
        flight.loop_rate_hz,
        flight.substeps,
        flight.ticks,
        10.0,
        1,
        np.array([state_delay_ticks]),
        np.array([command_delay_ticks]),
        sensor_noise=None if sensor_noise is None else sensor_noise[None],
    )
    return sim.split_record(records[0])


def transport_settings(config: zenoh.Config) -> list[object]:
    """A zenoh config's unicast transport: [lowlatency, qos enabled]."""
    return [
        security.config_value(config, f"transport/unicast/{key}")
        for key in ("lowlatency", "qos/enabled")
    ]
