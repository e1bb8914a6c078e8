"""The ``gcs`` CLI as a user runs it (``python -m gcs_tools.cli``, a subprocess each time)
against a real vehicle (``tests.support.start_vehicle``): parameters, a flight by ``gcs
action``, ``gcs telemetry``, the ``--json`` listings of parameters and telemetry parsed back
with real values, and one test per exit status: 0 success, 1 refused or failed (the message
names what was refused and why), 2 usage, 3 timeout. The JSON of ``mission show``, ``fault
show`` and ``logs list`` is checked in their own modules, the usage errors one by one in
``tests/unit/test_gcs_cli_usage.py``.

Every run has a bound (``tests.support.GCS_BOUND_S``) so that a hang fails the test instead
of the suite; the bound is never a speed assertion.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from firmware_sim.parameters import PARAMETERS, read_parm
from firmware_sim.testing import free_port
from gcs_tools.client.params import float32
from tests.support import Processes, VehicleProcess, expect, gcs, start_vehicle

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


def test_params_set_and_list(vehicle: VehicleProcess) -> None:
    url = ["--connect", vehicle.tcp_url]
    accepted = gcs(*url, "params", "set", "SMC_Z_K", "160.5")
    expect(accepted, 0)
    assert accepted.stdout.strip() == "SMC_Z_K = 160.5"

    listed = gcs(*url, "params", "list", "SMC_Z_*")
    expect(listed, 0)
    rows = dict(line.split() for line in listed.stdout.splitlines())
    assert rows == {"SMC_Z_C": "16.56", "SMC_Z_K": "160.5", "SMC_Z_KI": "2"}, listed.stdout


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
        (["action", "mode", "LAND"], 0, "mode LAND"),
        (["action", "arm"], 1, "MAV_RESULT_DENIED: PreArm: cannot arm in LAND"),
        (["action", "takeoff", "5"], 1, "takeoff needs GUIDED"),
        (["action", "mode", "GUIDED"], 0, "mode GUIDED"),
        (["action", "arm"], 0, "armed"),
        (["action", "takeoff", "3"], 0, "taking off to 3 m"),
        (["action", "goto-local", "1", "0", "-3"], 0, "going to NED 1, 0, -3 m"),
        (
            ["action", "goto", "47.3977432", "8.5455942", "3"],
            0,
            "going to 47.3977432, 8.5455942 at 3 m",
        ),
        (["telemetry", "watch", "--count", "2", "--interval", "0.2"], 0, "GUIDED ARMED"),
        (["telemetry", "show"], 0, "GUIDED ARMED"),
        (["action", "rtl"], 0, "returning to launch"),
        (["action", "land"], 0, "landing"),
        (["action", "disarm", "--force"], 0, "disarmed"),
    ]
    for arguments, status, text in steps:
        result = gcs(*url, *arguments)
        expect(result, status)
        shown = result.stdout if status == 0 else result.stderr
        assert text in shown, f"gcs {' '.join(arguments)}: {text!r} not in {shown!r}"
        if arguments[:2] == ["telemetry", "watch"]:
            assert len(result.stdout.splitlines()) == 2, f"watch --count 2: {result.stdout!r}"


def test_params_json_listings_hold_the_vehicle_values(
    vehicle: VehicleProcess, tmp_path: Path
) -> None:
    url = ["--connect", vehicle.tcp_url]
    declared = {spec.name: float32(float(spec.default)) for spec in PARAMETERS}
    listed = gcs(*url, "params", "list", "--json")
    expect(listed, 0)
    values = json.loads(listed.stdout)
    assert set(values) == set(declared), f"params list --json names: {sorted(values)}"
    assert values["SMC_PIT_K"] == 7.86, f"SMC_PIT_K {values['SMC_PIT_K']}, shipped 7.86"
    assert float32(values["SMC_PIT_K"]) == declared["SMC_PIT_K"], "the vehicle's float32"
    assert values["SMC_Z_K"] == 155.5 and values["SMC_TYPE"] == 1, values
    assert isinstance(values["SMC_TYPE"], int), "an integer value is a JSON integer"

    matching = gcs(*url, "params", "list", "SMC_Z_*", "--json")
    expect(matching, 0)
    assert json.loads(matching.stdout) == {"SMC_Z_C": 16.56, "SMC_Z_K": 155.5, "SMC_Z_KI": 2}

    two = gcs(*url, "params", "get", "SMC_Z_K", "smc_z_c")
    expect(two, 0)
    assert two.stdout.splitlines() == ["155.5", "16.56"], "one value per line, in order"
    got = gcs(*url, "params", "get", "SMC_Z_K", "smc_z_c", "--json")
    expect(got, 0)
    assert json.loads(got.stdout) == {"SMC_Z_K": 155.5, "SMC_Z_C": 16.56}

    lines = {entry.name: entry.line for entry in read_parm(TABLE6)}
    file_values = {entry.name: entry.value for entry in read_parm(TABLE6)}
    diff = gcs(*url, "params", "diff", str(TABLE6), "--json")
    expect(diff, 0)
    rows = {row["name"]: row for row in json.loads(diff.stdout)}
    assert rows["CSMC_Z_C_IN"] == {
        "name": "CSMC_Z_C_IN", "old": 16, "new": 17.1833, "line": lines["CSMC_Z_C_IN"],
    }, rows["CSMC_Z_C_IN"]  # fmt: skip
    assert "SMC_TYPE" not in rows, "SMC_TYPE 1 is already the vehicle's"
    assert f"{len(rows)} parameter(s) differ" in diff.stderr, "the summary goes to stderr"

    expect(gcs(*url, "params", "load", str(TABLE6)), 0)
    after = json.loads(gcs(*url, "params", "list", "CSMC_*", "--json").stdout)
    shipped = {name: value for name, value in file_values.items() if name.startswith("CSMC_")}
    assert {name: after[name] for name in shipped} == shipped, "the loaded table, as listed"


def test_telemetry_json_is_a_snapshot_and_json_lines(vehicle: VehicleProcess) -> None:
    url = ["--connect", vehicle.tcp_url]
    shown = gcs(*url, "telemetry", "show", "--json")
    expect(shown, 0)
    snapshot = json.loads(shown.stdout)
    assert (snapshot["vehicle_type"], snapshot["autopilot"]) == ("QUADROTOR", "ARDUPILOTMEGA")
    assert snapshot["mode"] == "LOITER" and snapshot["armed"] is False, snapshot
    assert abs(snapshot["relative_alt_m"]) < 0.05, f"on the ground: {snapshot}"
    assert snapshot["heartbeats"] >= 1 and snapshot["time_boot_ms"] > 0, snapshot

    expect(gcs(*url, "action", "mode", "GUIDED"), 0)
    watched = gcs(*url, "telemetry", "watch", "--count", "3", "--interval", "0.2", "--json")
    expect(watched, 0)
    lines = [json.loads(line) for line in watched.stdout.splitlines()]
    assert len(lines) == 3, f"--count 3 gave {len(lines)} lines: {watched.stdout!r}"
    assert all(line["mode"] == "GUIDED" and not line["armed"] for line in lines), lines
    assert all(isinstance(line["statustexts"], list) for line in lines), lines
    times = [line["time_boot_ms"] for line in lines]
    assert times == sorted(times), f"vehicle time goes forward line by line: {times}"


def test_exit_status_0_on_success(vehicle: VehicleProcess) -> None:
    result = gcs("--connect", vehicle.tcp_url, "params", "get", "SMC_Z_K")
    expect(result, 0)
    assert result.stdout == "155.5\n" and result.stderr == "", result


def test_exit_status_1_when_the_vehicle_refuses(vehicle: VehicleProcess) -> None:
    url = ["--connect", vehicle.tcp_url]
    refused = gcs(*url, "params", "set", "SMC_Z_K", "900")
    expect(refused, 1)
    assert "SMC_Z_K" in refused.stderr and "900" in refused.stderr, refused.stderr
    assert "maximum 500" in refused.stderr, f"refusal does not name the limit: {refused.stderr}"
    assert refused.stdout == "", "errors belong on stderr"
    missing = gcs(*url, "params", "get", "NO_SUCH_PARAM")
    expect(missing, 1)
    assert "NO_SUCH_PARAM" in missing.stderr, missing.stderr


@pytest.mark.parametrize(
    "arguments",
    [
        ["action", "mode", "STABILIZE"],
        ["action", "takeoff", "high"],
        ["--connect", "nonsense", "action", "arm"],
        ["params"],
        ["arm"],
    ],
    ids=["unknown-mode", "not-a-number", "bad-url", "no-verb", "a-former-top-level-command"],
)
def test_exit_status_2_on_a_usage_error(arguments: list[str]) -> None:
    result = gcs(*arguments)
    expect(result, 2)
    assert result.stdout == "" and result.stderr, f"usage error output: {result}"


def test_a_malformed_parm_file_fails_before_connecting(tmp_path: Path) -> None:
    broken = tmp_path / "broken.parm"
    broken.write_text("SMC_Z_K 155.5\nSMC_Z_C abc\n")
    url = f"tcp:127.0.0.1:{free_port()}"  # nothing there: the file is checked first
    result = gcs("--connect", url, "--timeout", "5", "params", "load", str(broken))
    expect(result, 1)
    assert "broken.parm:2" in result.stderr and "'abc'" in result.stderr, result.stderr


def test_exit_status_3_when_nothing_answers() -> None:
    url = f"tcp:127.0.0.1:{free_port()}"
    result = gcs("--connect", url, "--timeout", "0.5", "action", "arm")
    expect(result, 3)
    assert url in result.stderr and "HEARTBEAT" in result.stderr, result.stderr
