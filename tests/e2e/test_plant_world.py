"""One ``plant-sim --vehicles 3 --lockstep`` world flown by three ``firmware-sim --no-plant``
processes, one per vehicle, each with its own faults.

Each vehicle's run file equals, element for element, the run of the same flight with the plant
in the firmware's process (``--plant inproc``): the world integrates its rows independently
and the barrier takes exactly one command of each per step. Then one firmware is SIGKILLed in
flight: the plant names its vehicle as a lost controller and the other two finish their
flights.
"""

import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX, reference
from firmware_sim.testing import free_port
from tests.support import FIRMWARE, NO_LOGS, PLANT, RUN_BOUND_S, Processes, run_firmware

pytestmark = pytest.mark.e2e

DURATION_S = 30
TICKS = DURATION_S * 400
FAULTS = {
    "1": [],
    "2": ["--fault", "motor2:speed:0.54@10"],
    "3": ["--fault", "supply:0.3@5", "--fault", "motor1:thrust:0.2@15"],
}
RUN_FIELDS = ("time_us", "state", "setpoint", "control", "plant", "faults", "metrics")


def helix_start() -> str:
    """The helix's start on the ground, as ``firmware-sim`` puts its own plant there."""
    start = reference(REF_HELIX, PAPER_HELIX[None], 0.0)[0]
    return f"{start[0]:.17g},{start[1]:.17g},0"


def load(path: Path) -> dict[str, Any]:
    with np.load(path) as data:
        return {name: data[name] for name in data.files}


KILL_DURATION_S = 10
"""The flight of the test that kills one firmware: the others need only go on past it."""


def flight(vehicle: str, duration_s: int = DURATION_S) -> list[str]:
    return [
        "--lockstep", "--trajectory", "helix", "--duration", str(duration_s),
        "--vehicle", vehicle, *FAULTS[vehicle],
    ]  # fmt: skip


def start_world(processes: Processes, tmp_path: Path, *options: str) -> tuple[str, Path]:
    """A lockstep plant-sim of three vehicles at the helix start; its endpoint and log."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "plant.log"
    with log.open("w") as stderr:
        processes.start(
            [
                *PLANT, "--vehicles", "3", "--lockstep", "--zenoh-listen", endpoint,
                "--initial-position", helix_start(), *options,
            ],
            stderr=stderr,
        )  # fmt: skip
    return endpoint, log


def params_file(path: Path) -> Path:
    """An empty parameter file (all defaults) outside the repository."""
    path.touch()
    return path


def start_firmware(
    processes: Processes,
    tmp_path: Path,
    endpoint: str,
    vehicle: str,
    *arguments: str,
    duration_s: int = DURATION_S,
    **options: Any,
) -> subprocess.Popen[str]:
    return processes.start(
        [
            *FIRMWARE, "--no-plant", "--zenoh-connect", endpoint,
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
            "--mavlink", "none", *NO_LOGS,
            "--params-file", str(params_file(tmp_path / f"params-{vehicle}.parm")),
            "--out", str(tmp_path / f"world-{vehicle}.npz"), *flight(vehicle, duration_s),
            *arguments,
        ],
        **options,
    )  # fmt: skip


def test_each_vehicle_of_a_world_flies_the_run_of_its_own_plant_bit_for_bit(
    processes: Processes, tmp_path: Path
) -> None:
    endpoint, plant_log = start_world(processes, tmp_path)
    firmwares = {}
    for vehicle in FAULTS:
        with (tmp_path / f"firmware-{vehicle}.log").open("w") as stderr:
            firmwares[vehicle] = start_firmware(
                processes, tmp_path, endpoint, vehicle, "--log-level", "INFO",
                stderr=stderr, stdout=subprocess.DEVNULL,
            )  # fmt: skip
    for vehicle, firmware in firmwares.items():
        status = firmware.wait(RUN_BOUND_S)
        log = (tmp_path / f"firmware-{vehicle}.log").read_text()
        assert status == 0, f"firmware of vehicle {vehicle} exited {status}:\n{log}"
        # In a world of several, a firmware's poll for its state would take the others' cores.
        assert "the plant hosts 3 vehicle(s): blocking for each state" in log, log
    for vehicle in FAULTS:
        alone = tmp_path / f"alone-{vehicle}.npz"
        result = run_firmware(
            processes,
            [*flight(vehicle), "--plant", "inproc", "--params-file",
             str(params_file(tmp_path / f"alone-{vehicle}.parm")), "--out", str(alone)],
        )  # fmt: skip
        assert result.returncode == 0, f"inproc run exited {result.returncode}:\n{result.stderr}"
        world, single = load(tmp_path / f"world-{vehicle}.npz"), load(alone)
        assert len(world["time_us"]) == TICKS, f"vehicle {vehicle}: {len(world['time_us'])} ticks"
        for name in RUN_FIELDS:
            same = world[name] == single[name]
            if not same.all():
                row = int(np.flatnonzero(~same.reshape(len(same), -1).all(axis=1))[0])
                pytest.fail(
                    f"vehicle {vehicle}: {name} differs from row {row}: {world[name][row]} in "
                    f"the world vs {single[name][row]} alone\n{plant_log.read_text()}"
                )
    runs = [load(tmp_path / f"world-{vehicle}.npz") for vehicle in FAULTS]
    assert runs[1]["faults"][:, 1].max() == pytest.approx(0.54), "vehicle 2's fault not active"
    assert not runs[0]["faults"].any(), "vehicle 1 flew with a fault: faults leak between rows"
    assert not np.array_equal(runs[0]["state"], runs[2]["state"]), "vehicles 1 and 3 flew alike"


def test_a_killed_firmware_is_named_lost_and_the_others_finish(
    processes: Processes, tmp_path: Path
) -> None:
    endpoint, plant_log = start_world(processes, tmp_path, "--controller-timeout", "0.5")
    victim = start_firmware(
        processes,
        tmp_path,
        endpoint,
        "2",
        "--log-level",
        "INFO",
        duration_s=KILL_DURATION_S,
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
    )
    others = {}
    for vehicle in ("1", "3"):
        with (tmp_path / f"firmware-{vehicle}.log").open("w") as stderr:
            others[vehicle] = start_firmware(
                processes,
                tmp_path,
                endpoint,
                vehicle,
                duration_s=KILL_DURATION_S,
                stderr=stderr,
                stdout=subprocess.DEVNULL,
            )
    assert victim.stderr is not None
    for line in victim.stderr:
        if "the plant answered the first tick" in line:
            break
    else:
        pytest.fail(f"vehicle 2's firmware ended before its first tick, exit {victim.wait()}")
    victim.kill()
    victim.wait()
    for vehicle, firmware in others.items():
        status = firmware.wait(RUN_BOUND_S)
        log = (tmp_path / f"firmware-{vehicle}.log").read_text()
        assert status == 0, f"vehicle {vehicle}'s firmware exited {status}:\n{log}"
        ticks = len(load(tmp_path / f"world-{vehicle}.npz")["time_us"])
        expected = KILL_DURATION_S * 400
        assert ticks == expected, f"vehicle {vehicle} flew {ticks} ticks, expected {expected}"
    text = plant_log.read_text()
    assert "lost controller: vehicle 2 (fcsim/v1/2/fc/motors)" in text, text


def test_a_firmware_polls_for_the_state_of_a_plant_of_one_vehicle_started_elsewhere(
    processes: Processes, tmp_path: Path
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    processes.start(
        [*PLANT, "--lockstep", "--zenoh-listen", endpoint, "--initial-position", helix_start()],
        stderr=subprocess.DEVNULL,
    )
    log = tmp_path / "firmware-1.log"
    with log.open("w") as stderr:
        firmware = start_firmware(
            processes, tmp_path, endpoint, "1", "--log-level", "INFO", duration_s=1,
            stderr=stderr, stdout=subprocess.DEVNULL,
        )  # fmt: skip
    status = firmware.wait(RUN_BOUND_S)
    assert status == 0, f"firmware exited {status}:\n{log.read_text()}"
    assert "the plant hosts 1 vehicle(s): polling for each state" in log.read_text()
