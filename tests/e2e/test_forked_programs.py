"""Programs forked from the test plugin's zygote are the programs a fresh interpreter runs:
the same output and exit status, the requester's working directory and environment, and a
SIGKILL reported as -9 (``firmware_sim/testing/zygote.py``)."""

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from firmware_sim.testing import (
    LOCKSTEP_VEHICLE_NICE,
    forking,
    launch_vehicle,
    run_program,
    set_forking,
)
from firmware_sim.testing.door import REFUSED_STATUS
from firmware_sim.testing.zygote import Zygote, shared_zygote
from gcs_tools.client import Vehicle
from tests.support import child_pids, zenoh_endpoint

BOUND_S = 120.0


@pytest.fixture
def both_ways() -> Iterator[None]:
    """Restore the plugin's forking setting after a test that switches it."""
    was = forking()
    try:
        yield
    finally:
        set_forking(was)


def _run_both(program: str, argv: list[str], cwd: Path) -> tuple[object, object]:
    outcomes = []
    for fork in (True, False):
        set_forking(fork)
        result = run_program(program, argv, timeout_s=BOUND_S, cwd=cwd)
        outcomes.append((result.returncode, result.stdout, result.stderr))
    return outcomes[0], outcomes[1]


@pytest.mark.usefixtures("both_ways")
@pytest.mark.parametrize(
    ("program", "argv", "status"),
    [
        ("gcs", ["--help"], 0),
        ("firmware-sim", ["--help"], 0),
        ("plant-sim", ["--help"], 0),
        ("gcs", ["--bogus-option"], 2),
        ("firmware-sim", ["--plant", "bogus"], 2),
    ],
)
def test_a_forked_program_says_and_exits_what_a_fresh_one_does(
    program: str, argv: list[str], status: int, tmp_path: Path
) -> None:
    forked, fresh = _run_both(program, argv, tmp_path)
    assert forked == fresh, f"{program} {argv}: forked {forked!r}, fresh {fresh!r}"
    assert forked[0] == status, f"{program} {argv} exited {forked[0]}, expected {status}"


def test_a_forked_program_works_in_the_callers_directory_and_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MAVLINK20", "1")
    # A relative --out lands in the caller's directory, not the zygote's.
    result = run_program(
        "firmware-sim",
        ["--lockstep", "--mavlink", "none", "--log-dir", "none", "--plant", "inproc",
         "--zenoh-listen", zenoh_endpoint(), "--trajectory", "hover", "--duration", "0.5",
         "--out", "hover.npz"],
        timeout_s=BOUND_S,
        cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "hover.npz").is_file(), f"no hover.npz in {tmp_path}: {result.stdout}"
    zygote = shared_zygote()
    child = zygote.spawn(
        "gcs", ["--help"], stdout=tmp_path / "out.txt", stderr=tmp_path / "err.txt"
    )
    assert child.wait(BOUND_S) == 0
    assert "usage: gcs" in (tmp_path / "out.txt").read_text()


def test_a_forked_vehicle_serves_mavlink_and_a_sigkill_reads_as_minus_nine(
    tmp_path: Path,
) -> None:
    vehicle = launch_vehicle(tmp_path / "vehicle.parm")
    try:
        with Vehicle.connect(vehicle.tcp_url, timeout_s=BOUND_S) as client:
            assert client.params.get("SYSID_THISMAV") == 1.0
    finally:
        vehicle.stop()
    assert vehicle.process.returncode == -signal.SIGKILL


def thread_niceness(pid: int) -> dict[int, int]:
    """Each thread's niceness, by thread id (field 19 of ``/proc/PID/task/TID/stat``, counted
    after the parenthesised name, which may hold spaces)."""
    niceness = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        niceness[int(task.name)] = int(fields[19 - 3])
    return niceness


@pytest.mark.usefixtures("both_ways")
@pytest.mark.parametrize(
    ("fork", "arguments", "added"),
    [
        (True, None, LOCKSTEP_VEHICLE_NICE),
        (False, None, LOCKSTEP_VEHICLE_NICE),
        (True, [], 0),  # realtime
    ],
)
def test_a_lockstep_vehicle_runs_every_thread_at_a_lower_priority(
    fork: bool, arguments: list[str] | None, added: int, tmp_path: Path
) -> None:
    set_forking(fork)
    vehicle = launch_vehicle(tmp_path / "vehicle.parm", arguments)
    try:
        # Connected: its zenoh session and MAVLink endpoint, and their threads, are up.
        with Vehicle.connect(vehicle.tcp_url, timeout_s=BOUND_S) as client:
            assert client.params.get("SYSID_THISMAV") == 1.0
            niceness = thread_niceness(vehicle.process.pid)
    finally:
        vehicle.stop()
    expected = min(19, os.getpriority(os.PRIO_PROCESS, 0) + added)
    assert len(niceness) > 1, niceness
    assert set(niceness.values()) == {expected}, niceness


def test_the_zygote_refuses_a_program_it_does_not_run(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'mavproxy'"):
        shared_zygote().spawn("mavproxy", [], stderr=tmp_path / "err.txt")


def test_a_zygote_that_cannot_start_says_what_its_interpreter_said(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A shell for an interpreter: it cannot run the zygote's Python, and says so on stderr,
    # which the zygote keeps in a file without a name (nothing is left behind in /tmp).
    monkeypatch.setattr(sys, "executable", "/bin/sh")
    with pytest.raises(RuntimeError, match="the zygote did not start") as raised:
        Zygote()
    message = str(raised.value)
    assert "/bin/sh: " in message, message  # the shell's own complaint, read back


HOVER = ["--lockstep", "--mavlink", "none", "--log-dir", "none", "--plant", "inproc",
         "--trajectory", "hover"]  # fmt: skip


def test_a_door_command_is_the_program_to_a_shell(tmp_path: Path) -> None:
    zygote = shared_zygote()
    forked = zygote.run("gcs", ["--bogus-option"], timeout_s=BOUND_S)
    gcs = " ".join(zygote.door_command("gcs"))
    firmware = " ".join(zygote.door_command("firmware-sim"))
    flight = " ".join([*HOVER, "--zenoh-listen", zenoh_endpoint(), "--duration", "0.5"])
    script = (
        f"{gcs} --bogus-option 2>bogus.txt || echo gcs exited $?\n"
        f"{gcs} --help | head -n 1\n"
        f"mkdir flights && cd flights && {firmware} {flight} --out hover.npz\n"
    )
    result = subprocess.run(
        ["bash", "-e", "-c", script], cwd=tmp_path, capture_output=True, text=True,
        timeout=BOUND_S, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[:2] == ["gcs exited 2", forked.stderr.splitlines()[0]]
    assert (tmp_path / "bogus.txt").read_text() == forked.stderr
    assert (tmp_path / "flights" / "hover.npz").is_file(), result.stdout


def test_the_door_refuses_a_program_the_zygote_does_not_run_naming_it() -> None:
    command = shared_zygote().door_command("gcs")
    command[-1] = "mavproxy"
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=BOUND_S, stdin=subprocess.DEVNULL
    )
    assert result.returncode == REFUSED_STATUS, result
    assert "program 'mavproxy': the zygote runs" in result.stderr, result.stderr
    # The zygote still serves.
    assert shared_zygote().run("gcs", ["--help"], timeout_s=BOUND_S).returncode == 0


def test_a_killed_door_command_takes_its_program_with_it(tmp_path: Path) -> None:
    zygote = shared_zygote()
    before = set(child_pids(zygote.pid))
    argv = [*HOVER, "--zenoh-listen", zenoh_endpoint(), "--duration", "100000"]
    command = subprocess.Popen(
        [*zygote.door_command("firmware-sim"), *argv], cwd=tmp_path,
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + BOUND_S
        while not (program := set(child_pids(zygote.pid)) - before):
            assert command.poll() is None, f"the door command exited {command.returncode}"
            assert time.monotonic() < deadline, "the zygote forked no program"
            time.sleep(0.01)
    finally:
        command.kill()
        command.wait()
    (pid,) = program
    deadline = time.monotonic() + BOUND_S
    while pid in child_pids(zygote.pid):
        assert time.monotonic() < deadline, f"program {pid} outlived its door command"
        time.sleep(0.01)
