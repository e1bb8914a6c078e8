"""``gcs tune`` against a real vehicle: ``--from-vehicle`` starts from the gains the vehicle
holds (read over the parameter protocol), ``--apply`` writes the result back with PARAM_SET;
bad options exit 2 naming the value, before any work; and a run in which no gain set flies
exits 4, says so, and writes its report but no ``.parm``.
"""

import json
from pathlib import Path

import pytest

from firmware_sim.parameters import read_parm
from tests.support import Processes, expect, gcs, start_vehicle

pytestmark = pytest.mark.protocol

CONNECT_S = "60"
SMALL = ("--duration", "0.5", "--generations", "3", "--esa", "prey_population=12", "--quiet")


def test_from_vehicle_then_apply(processes: Processes, tmp_path: Path) -> None:
    vehicle = start_vehicle(processes, tmp_path / "params.parm")
    url = ["--connect", vehicle.tcp_url]
    ready = gcs(*url, "--timeout", CONNECT_S, "params", "set", "SMC_TYPE", "0")
    assert ready.returncode == 0, f"{ready.stderr}\nlog: {vehicle.log_path.read_text()[-2000:]}"
    expect(gcs(*url, "params", "set", "SMC_RLL_K", "1.5"), 0)
    expect(gcs(*url, "params", "set", "SMC_Z_KI", "3"), 0)

    parm, report = tmp_path / "tuned.parm", tmp_path / "tuned.json"
    tuned = gcs(
        *url, "tune", "--from-vehicle", "--apply", "--seed", "2", *SMALL,
        "--out", str(parm), "--report", str(report),
    )  # fmt: skip
    expect(tuned, 0)
    data = json.loads(report.read_text())
    assert data["options"]["controller"] == "regular", "the vehicle's SMC_TYPE 0"
    command = data["command"]
    assert command[0] == "gcs" and "tune" in command and vehicle.tcp_url in command, command
    assert data["start"]["source"].startswith("vehicle ")
    assert data["start"]["gains"]["roll"]["k"] == 1.5, data["start"]["gains"]
    assert data["start"]["gains"]["z"]["ki"] == 3.0, "untuned gains come from the vehicle"
    assert data["best_gains"]["z"]["ki"] == 3.0
    assert "applied to the vehicle" in tuned.stdout, tuned.stdout

    written = {entry.name: entry.value for entry in read_parm(parm)}
    assert written["SMC_Z_KI"] == 3.0 and written["SMC_TYPE"] == 0
    listed = gcs(*url, "params", "list", "SMC_*")
    expect(listed, 0)
    on_vehicle = {
        name: float(value) for name, value in (l.split() for l in listed.stdout.splitlines())
    }
    for name, value in written.items():
        assert on_vehicle[name] == pytest.approx(value, rel=1e-7), (name, value, on_vehicle[name])


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (("--controller", "pid"), "'pid'"),
        (("--fault", "motor9:speed:0.3"), "motor 9"),
        (("--steps", "sequential"), "'sequential'"),
        (("--esa", "appetite=2"), "'appetite'"),
        (("--generations", "-1"), "--generations -1"),
        (("--duration", "0"), "--duration '0'"),
        (("--start", "table9"), "'table9'"),
        (("--box", "huge"), "'huge'"),
        (("--attitude-delay", "0.5"), "needs --steps simultaneous"),
        (("--steps", "simultaneous", "--attitude-delay", "-1"), "--attitude-delay '-1'"),
        (("--population-cap", "2"), "population cap 2"),
    ],
)
def test_bad_options_exit_2_naming_the_value(options: tuple[str, ...], named: str) -> None:
    result = gcs("tune", *options, "--quiet")
    expect(result, 2)
    assert named in result.stderr, result.stderr
    assert result.stdout == ""


def test_a_run_in_which_nothing_flies_exits_4_without_a_parm(tmp_path: Path) -> None:
    # Motor 1 at 10 % of its speed (1 % of its thrust) from t = 0: every set falls.
    parm, report = tmp_path / "tuned.parm", tmp_path / "tuned.json"
    result = gcs(
        "tune", "--controller", "cascaded", "--fault", "motor1:speed:0.9", "--seed", "1",
        "--generations", "3", "--population-cap", "8", "--quiet",
        "--out", str(parm), "--report", str(report),
    )  # fmt: skip
    expect(result, 4)
    assert "no gain set of the run flies the step test" in result.stderr, result.stderr
    assert str(parm) in result.stderr and "not written" in result.stderr, result.stderr
    assert not parm.exists()
    data = json.loads(report.read_text())
    assert data["upright"] is False and data["start"]["upright"] is False
    assert data["parm"] is None and data["fitness"]["z"] == 0.0, data["fitness"]
