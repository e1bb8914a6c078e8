"""Programs forked from the test plugin's zygote are the programs a fresh interpreter runs:
the same output and exit status, the requester's working directory and environment, and a
SIGKILL reported as -9 (``firmware_sim/testing/zygote.py``)."""

import os
import signal
import sys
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
from firmware_sim.testing.zygote import Zygote, shared_zygote
from gcs_tools.client import Vehicle
from tests.support import zenoh_endpoint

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
