"""The ``gcs`` CLI as a user runs it (``python -m gcs_tools.cli``, a subprocess each time)
against a real vehicle (``tests.support.start_vehicle``), and its exit statuses: 0 success,
1 refused or failed (the message names what was refused and why), 2 usage, 3 timeout.

Every run has a bound (``tests.support.GCS_BOUND_S``) so that a hang fails the test instead
of the suite; the bound is never a speed assertion.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from firmware_sim.parameters import read_parm
from tests.support import Processes, VehicleProcess, expect, free_tcp_port, gcs, start_vehicle

pytestmark = pytest.mark.protocol

REPO_ROOT = Path(__file__).resolve().parents[2]
TABLE6 = REPO_ROOT / "params" / "table6-cascaded.parm"
CONNECT_S = "60"
"""--timeout of the first run against a fresh vehicle (it may still be starting)."""


@pytest.fixture
def vehicle(processes: Processes, tmp_path: Path) -> VehicleProcess:
    started = start_vehicle(processes, tmp_path / "params.parm")
    # The first run waits for the vehicle to come up; later runs find it ready.
    first = gcs("--connect", started.tcp_url, "--timeout", CONNECT_S, "params", "get", "SMC_Z_K")
    assert first.returncode == 0, (
        f"vehicle not reachable: {first.stderr}\nlog: {started.log_path.read_text()[-2000:]}"
    )
    assert first.stdout.strip() == "155.5", f"SMC_Z_K default printed as {first.stdout!r}"
    return started


def test_params_get_set_list_and_a_refused_value(vehicle: VehicleProcess) -> None:
    url = ["--connect", vehicle.tcp_url]
    refused = gcs(*url, "params", "set", "SMC_Z_K", "900")
    expect(refused, 1)
    assert "SMC_Z_K" in refused.stderr and "900" in refused.stderr, refused.stderr
    assert "maximum 500" in refused.stderr, f"refusal does not name the limit: {refused.stderr}"
    assert refused.stdout == "", "errors belong on stderr"

    accepted = gcs(*url, "params", "set", "SMC_Z_K", "160.5")
    expect(accepted, 0)
    assert accepted.stdout.strip() == "SMC_Z_K = 160.5"

    listed = gcs(*url, "params", "list", "--filter", "SMC_Z_*")
    expect(listed, 0)
    rows = dict(line.split() for line in listed.stdout.splitlines())
    assert rows == {"SMC_Z_C": "16.56", "SMC_Z_K": "160.5", "SMC_Z_KI": "2"}, listed.stdout

    missing = gcs(*url, "params", "get", "NO_SUCH_PARAM")
    expect(missing, 1)
    assert "NO_SUCH_PARAM" in missing.stderr, missing.stderr


def test_params_diff_load_save(vehicle: VehicleProcess, tmp_path: Path) -> None:
    url = ["--connect", vehicle.tcp_url]
    entries = {entry.name: entry.value for entry in read_parm(TABLE6)}
    diff = gcs(*url, "params", "diff", str(TABLE6))
    expect(diff, 0)
    changed = [line.split()[0] for line in diff.stdout.splitlines()[:-1]]
    assert "CSMC_Z_C_IN" in changed and "SMC_TYPE" not in changed, diff.stdout
    assert diff.stdout.splitlines()[-1] == f"{len(changed)} parameter(s) differ"

    dry = gcs(*url, "params", "load", str(TABLE6), "--dry-run")
    expect(dry, 0)
    assert "CSMC_Z_C_IN      16 -> 17.1833" in dry.stdout, dry.stdout
    assert dry.stdout.splitlines()[-1] == f"{len(changed)} parameter(s) would change (dry run)"

    loaded = gcs(*url, "params", "load", str(TABLE6))
    expect(loaded, 0)
    assert loaded.stdout.splitlines()[-1] == f"{len(changed)} parameter(s) changed", (
        f"the dry run changed something, or the load did not: {loaded.stdout}"
    )
    again = gcs(*url, "params", "load", str(TABLE6))
    expect(again, 0)
    assert again.stdout.strip() == "0 parameter(s) changed", again.stdout

    saved = tmp_path / "saved.parm"
    expect(gcs(*url, "params", "save", str(saved)), 0)
    written = {entry.name: entry.value for entry in read_parm(saved)}
    assert all(written[name] == value for name, value in entries.items()), (
        f"saved file does not hold the loaded table: {written}"
    )


def test_a_flight_and_refusals_from_the_command_line(vehicle: VehicleProcess) -> None:
    url = ["--connect", vehicle.tcp_url]
    steps: list[tuple[list[str], int, str]] = [
        (["mode", "LAND"], 0, "mode LAND"),
        (["arm"], 1, "MAV_RESULT_DENIED: PreArm: cannot arm in LAND"),
        (["takeoff", "5"], 1, "takeoff needs GUIDED"),
        (["mode", "GUIDED"], 0, "mode GUIDED"),
        (["arm"], 0, "armed"),
        (["takeoff", "3"], 0, "taking off to 3 m"),
        (["goto-local", "1", "0", "-3"], 0, "going to NED 1, 0, -3 m"),
        (["goto", "47.3977432", "8.5455942", "3"], 0, "going to 47.3977432, 8.5455942 at 3 m"),
        (["watch", "--count", "2", "--interval", "0.2"], 0, "GUIDED ARMED"),
        (["rtl"], 0, "returning to launch"),
        (["land"], 0, "landing"),
        (["disarm", "--force"], 0, "disarmed"),
    ]
    for arguments, status, text in steps:
        result = gcs(*url, *arguments)
        expect(result, status)
        shown = result.stdout if status == 0 else result.stderr
        assert text in shown, f"gcs {' '.join(arguments)}: {text!r} not in {shown!r}"
        if arguments[0] == "watch":
            assert len(result.stdout.splitlines()) == 2, f"watch --count 2: {result.stdout!r}"


@pytest.mark.parametrize(
    "arguments",
    [
        ["mode", "STABILIZE"],
        ["takeoff", "high"],
        ["--connect", "nonsense", "arm"],
        ["params"],
    ],
    ids=["unknown-mode", "not-a-number", "bad-url", "no-action"],
)
def test_usage_errors_exit_2(arguments: list[str]) -> None:
    result = gcs(*arguments)
    expect(result, 2)
    assert result.stdout == "" and result.stderr, f"usage error output: {result}"


def test_a_malformed_parm_file_fails_before_connecting(tmp_path: Path) -> None:
    broken = tmp_path / "broken.parm"
    broken.write_text("SMC_Z_K 155.5\nSMC_Z_C abc\n")
    url = f"tcp:127.0.0.1:{free_tcp_port()}"  # nothing there: the file is checked first
    result = gcs("--connect", url, "--timeout", "5", "params", "load", str(broken))
    expect(result, 1)
    assert "broken.parm:2" in result.stderr and "'abc'" in result.stderr, result.stderr


def test_a_port_nothing_listens_on_is_a_timeout() -> None:
    url = f"tcp:127.0.0.1:{free_tcp_port()}"
    result = gcs("--connect", url, "--timeout", "0.5", "arm")
    expect(result, 3)
    assert url in result.stderr and "HEARTBEAT" in result.stderr, result.stderr
