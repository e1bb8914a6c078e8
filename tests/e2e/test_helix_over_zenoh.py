"""The paper's helix flown by ``firmware-sim`` over zenoh, in lockstep: with the plant hosted in
its process (``--plant inproc``) where the test is about flight, as a ``plant-sim`` child where
it is about the processes.

Also: the two placements give the same run, bit for bit; a run in realtime with the plant in
process flies; neither process hangs when the other stops or stalls.
"""

import math
import os
import select
import signal
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.support import (
    FIRMWARE,
    NO_LOGS,
    RUN_BOUND_S,
    Processes,
    alive,
    child_pids,
    run_firmware,
    zenoh_endpoint,
)

PAPER_FAULTS = ["--fault", "motor2:speed:0.54@20", "--fault", "motor1:speed:0.55@40"]
IN_PROCESS = ["--plant", "inproc"]


def load(path: Path) -> dict[str, Any]:
    with np.load(path) as data:
        return {name: data[name] for name in data.files}


def position_errors_after(run: dict[str, Any], settle_s: float) -> np.ndarray[Any, Any]:
    """|p − p_d| (m) at every tick at or after ``settle_s``, from the run file alone."""
    after = run["time"][:, 0] >= settle_s
    position = run["state"][after, 0:3]
    target = run["setpoint"][after, 0:3]
    return np.asarray(np.linalg.norm(position - target, axis=1))


def fly(processes: Processes, tmp_path: Path, name: str, arguments: list[str]) -> dict[str, Any]:
    out = tmp_path / f"{name}.npz"
    result = run_firmware(
        processes,
        ["--lockstep", "--trajectory", "helix", "--out", str(out), "--vehicle", name, *arguments],
    )
    assert result.returncode == 0, f"firmware-sim exited {result.returncode}:\n{result.stderr}"
    run = load(out)
    run["stdout"] = result.stdout
    return run


@pytest.mark.parametrize("controller", ["regular", "cascaded"])
def test_fault_free_helix_tracks_within_two_metres(
    processes: Processes, tmp_path: Path, controller: str
) -> None:
    run = fly(
        processes,
        tmp_path,
        controller,
        ["--duration", "60", "--controller", controller, "--gains", "table2", *IN_PROCESS],
    )
    ticks = len(run["time_us"])
    assert ticks == 60 * 400, f"{ticks} ticks recorded, expected 24000 (60 s at 400 Hz)"
    errors = position_errors_after(run, 10.0)
    assert errors.max() < 2.0, f"max position error after 10 s {errors.max():.3f} m, limit 2.0 m"
    # The position PD of eq. (37) feeds back velocity, not velocity error: it lags the 1 m/s
    # helix by k_d·v/k_p = 1.5 m. A much smaller error would mean the loop is not the paper's.
    assert errors.mean() > 1.3, f"mean position error {errors.mean():.3f} m, expected ~1.5 m lag"
    assert "position error after t = 10 s: max" in run["stdout"], run["stdout"]


def test_cascaded_smc_survives_the_papers_faults(processes: Processes, tmp_path: Path) -> None:
    run = fly(
        processes,
        tmp_path,
        "faults",
        [
            "--duration",
            "60",
            "--controller",
            "cascaded",
            "--gains",
            "table2",
            *PAPER_FAULTS,
            *IN_PROCESS,
        ],
    )
    roll, pitch, height = run["state"][:, 6], run["state"][:, 7], run["state"][:, 2]
    tilt = np.maximum(np.abs(roll), np.abs(pitch)).max()
    assert tilt < 1.2, f"max tilt {tilt:.3f} rad, limit 1.2 rad (upright)"
    assert height.min() > -1.0, f"min height {height.min():.3f} m, limit -1 m"
    errors = position_errors_after(run, 10.0)
    assert errors.max() < 3.0, f"max position error after 10 s {errors.max():.3f} m, limit 3 m"
    time_s = run["time"][:, 0]
    speed_loss = run["faults"][:, 0:4]
    assert np.all(speed_loss[time_s < 20.0] == 0.0), "a fault was active before 20 s"
    assert np.allclose(speed_loss[(time_s > 20.01) & (time_s < 40.0), 1], 0.54), "motor 2 fault"
    assert np.allclose(speed_loss[time_s > 40.01, 0], 0.55), "motor 1 fault after 40 s"
    # Passive control: the controller is never told; it answers through the motor commands.
    motor2_command = run["control"][:, 1]
    before = motor2_command[(time_s > 15) & (time_s < 20)].mean()
    after = motor2_command[(time_s > 25) & (time_s < 40)].mean()
    assert after > 1.5 * before, f"motor 2 command {before:.1f} → {after:.1f} rad/s after fault"


def test_plant_in_process_and_plant_process_give_bit_identical_runs(
    processes: Processes, tmp_path: Path
) -> None:
    """The paper's experiment (docs/paper.md), the 100 s helix with both faults, in both
    placements: also a determinism test, since the two runs share no process, thread or
    timing."""
    arguments = ["--duration", "100", "--controller", "cascaded", "--gains", "table2"]
    child = fly(processes, tmp_path, "child", [*arguments, *PAPER_FAULTS, "--plant", "process"])
    hosted = fly(processes, tmp_path, "hosted", [*arguments, *PAPER_FAULTS, *IN_PROCESS])
    assert len(child["time_us"]) == 100 * 400, f"{len(child['time_us'])} ticks, expected 40000"
    assert child["faults"][:, 0:4].any(), "no fault was active: the runs would show less"
    for name in ("time_us", "state", "setpoint", "control", "plant", "faults", "metrics"):
        same = child[name] == hosted[name]
        if not same.all():
            row = int(np.flatnonzero(~same.reshape(len(same), -1).all(axis=1))[0])
            pytest.fail(f"{name} differs from row {row}: {child[name][row]} vs {hosted[name][row]}")


def test_realtime_run_with_the_plant_in_process_hovers(
    processes: Processes, tmp_path: Path
) -> None:
    out = tmp_path / "realtime.npz"
    result = run_firmware(
        processes, ["--trajectory", "hover", "--duration", "8", "--out", str(out), *IN_PROCESS]
    )
    assert result.returncode == 0, f"firmware-sim exited {result.returncode}:\n{result.stderr}"
    run = load(out)
    ticks = len(run["time_us"])
    assert abs(ticks - 8 * 400) <= 8, f"{ticks} ticks in 8 s of realtime, expected about 3200"
    # Realtime: the plant integrates on its own clock, so the run is not reproducible bit for
    # bit; it must still climb from the ground to the hover point (it settles in about 6 s).
    height = run["state"][:, 2]
    target = run["setpoint"][-1, 2]
    assert target > 0.5, f"hover target {target} m: the test would show nothing"
    last_second = height[-400:]
    worst = float(np.abs(last_second - target).max())
    assert worst < 0.1, f"off the {target} m hover point by up to {worst:.3f} m in the last second"


def test_bad_plant_placement_is_refused_naming_the_allowed_ones(processes: Processes) -> None:
    result = run_firmware(processes, ["--plant", "thread", "--duration", "1"])
    assert result.returncode == 2, f"exit {result.returncode}, expected 2:\n{result.stderr}"
    for part in ("--plant", "'thread'", "'process'", "'inproc'"):
        assert part in result.stderr, f"{part!r} not named in: {result.stderr}"
    both = run_firmware(processes, ["--plant", "inproc", "--no-plant", "--duration", "1"])
    assert both.returncode == 2, f"exit {both.returncode}, expected 2:\n{both.stderr}"
    assert "--no-plant" in both.stderr and "--plant inproc" in both.stderr, both.stderr


def test_run_file_is_readable_with_numpy_alone(processes: Processes, tmp_path: Path) -> None:
    run = fly(processes, tmp_path, "fields", ["--duration", "2"])
    for name, width in [("state", 12), ("setpoint", 10), ("control", 31), ("faults", 9)]:
        assert run[name].shape == (800, width), f"{name} has shape {run[name].shape}"
    assert np.all(np.diff(run["time_us"]) == 2500), "ticks are not 2500 µs apart"
    assert math.isclose(run["setpoint"][0, 0], 20.0), "helix does not start at x = 20 m"


def test_no_plant_gives_a_clear_startup_timeout(processes: Processes) -> None:
    result = run_firmware(
        processes,
        [
            "--lockstep",
            "--no-plant",
            "--zenoh-connect",
            zenoh_endpoint(),
            "--startup-timeout",
            "1",
            "--duration",
            "1",
        ],
    )
    assert result.returncode == 1, f"exit {result.returncode}, expected 1:\n{result.stderr}"
    assert "fcsim/v1/1/plant/info" in result.stderr, result.stderr
    assert "no plant answered within 1 s" in result.stderr, result.stderr


def _start_long_flight(processes: Processes) -> tuple[subprocess.Popen[str], int]:
    """A lockstep flight that would take long; returns the firmware and its plant's pid once
    the flight is under way (the plant has answered the first tick)."""
    firmware = processes.start(
        [
            *FIRMWARE,
            "--zenoh-listen",
            zenoh_endpoint(),
            "--mavlink",
            "none",
            *NO_LOGS,
            "--lockstep",
            "--trajectory",
            "helix",
            "--duration",
            "100000",
            "--plant-timeout",
            "1",
            "--log-level",
            "INFO",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert firmware.stderr is not None
    for line in firmware.stderr:
        # Past the first tick, whose answer may take the longer startup allowance.
        if "the plant answered the first tick" in line:
            break
    else:
        pytest.fail(f"firmware ended before its first tick was answered, exit {firmware.wait()}")
    plants = child_pids(firmware.pid)
    assert len(plants) == 1, f"expected one plant child, found {plants}"
    return firmware, plants[0]


@pytest.mark.parametrize("plant_signal", [signal.SIGSTOP, signal.SIGKILL])
def test_firmware_reports_a_stalled_or_dead_plant(
    processes: Processes, plant_signal: signal.Signals
) -> None:
    firmware, plant = _start_long_flight(processes)
    os.kill(plant, plant_signal)
    try:
        _, stderr = firmware.communicate(timeout=RUN_BOUND_S)
    finally:
        if plant_signal == signal.SIGSTOP and alive(plant):
            os.kill(plant, signal.SIGKILL)
    assert firmware.returncode == 1, f"firmware exit {firmware.returncode}, expected 1"
    assert "fcsim/v1/1/plant/state: the plant did not answer tick" in stderr, stderr


def test_plant_stops_when_the_firmware_is_killed(processes: Processes) -> None:
    firmware, plant = _start_long_flight(processes)
    exited = os.pidfd_open(plant)  # readable once the plant has ended
    try:
        firmware.kill()
        firmware.wait()
        readable, _, _ = select.select([exited], [], [], RUN_BOUND_S)
    finally:
        os.close(exited)
    assert readable, f"plant {plant} still running {RUN_BOUND_S:g} s after its firmware died"
