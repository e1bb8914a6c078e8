"""What the ``gcs`` CLI imports before it knows the command (``gcs_tools.cli``'s handler
pattern): building the parser, ``--help`` of every subcommand and the offline commands that do
not simulate import none of numpy, numba, matplotlib or pymavlink; a command imports what it
uses only once it runs. Each case runs in a fresh interpreter, whose ``sys.modules`` is the
measurement."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

HEAVY = ("numpy", "numba", "matplotlib", "pymavlink", "zenoh")

PROBE = textwrap.dedent(
    """
    import contextlib, io, json, sys
    from gcs_tools import cli

    argv = json.loads(sys.argv[1])
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        status = cli.main(argv) if argv else cli.build_parser() and 0
    heavy = sorted({name.split(".")[0] for name in sys.modules} & set(json.loads(sys.argv[2])))
    print(json.dumps({"status": status, "heavy": heavy, "output": out.getvalue()}))
    """
)

SUBCOMMANDS = (
    "params", "action", "mission", "fault", "telemetry", "logs", "plot", "envelope", "tune",
    "swarm",
)  # fmt: skip
VERBS = (
    "params list", "params get", "params diff", "action arm", "action goto-local",
    "action reboot", "mission helix", "mission show", "fault inject", "fault show",
    "telemetry watch", "telemetry show", "logs list", "logs pull", "swarm status",
)  # fmt: skip


def imported_by(argv: list[str], cwd: Path) -> dict[str, object]:
    """Run ``gcs_tools.cli.main(argv)`` (or only build the parser for []) in a fresh
    interpreter; return its exit status, the heavy top-level packages it imported, its
    output."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(argv), json.dumps(HEAVY)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, f"probe for {argv} failed: {done.stderr}"
    result: dict[str, object] = json.loads(done.stdout.splitlines()[-1])
    return result


def test_building_the_parser_imports_nothing_heavy(tmp_path: Path) -> None:
    result = imported_by([], tmp_path)
    assert result["heavy"] == [], f"gcs_tools.cli + build_parser() imported {result['heavy']}"


def test_help_lists_every_subcommand_without_heavy_imports(tmp_path: Path) -> None:
    result = imported_by(["--help"], tmp_path)
    assert result["status"] == 0, result
    assert result["heavy"] == [], f"gcs --help imported {result['heavy']}"
    output = str(result["output"])
    for name in SUBCOMMANDS:
        assert f"\n    {name} " in output, f"gcs --help does not list {name!r}:\n{output}"


@pytest.mark.parametrize("command", [*SUBCOMMANDS, *VERBS])
def test_subcommand_help_imports_nothing_heavy(command: str, tmp_path: Path) -> None:
    result = imported_by([*command.split(), "--help"], tmp_path)
    assert result["status"] == 0, result
    assert result["heavy"] == [], f"gcs {command} --help imported {result['heavy']}"


def test_helix_with_a_home_is_written_without_heavy_imports(tmp_path: Path) -> None:
    path = tmp_path / "helix.txt"
    result = imported_by(["mission", "helix", str(path), "--home", "47", "8", "500"], tmp_path)
    assert result["status"] == 0, result
    assert path.read_text().startswith("QGC WPL 110"), "no mission file written"
    assert result["heavy"] == [], f"gcs mission helix --home imported {result['heavy']}"


def test_a_usage_error_is_found_without_heavy_imports(tmp_path: Path) -> None:
    result = imported_by(["action", "mode", "SPORT"], tmp_path)
    assert result["status"] == 2, result
    assert result["heavy"] == [], f"a usage error imported {result['heavy']}"


def test_a_vehicle_command_imports_pymavlink_but_not_numba(tmp_path: Path) -> None:
    # A supply drop on one motor is refused before connecting, after the client is imported.
    argv = ["fault", "inject", "--motor", "1", "--type", "supply", "--loss", "0.5"]
    result = imported_by(argv, tmp_path)
    assert result["status"] == 2 and "supply drop" in str(result["output"]), result
    assert "pymavlink" in result["heavy"], f"fault inject did not reach the client: {result}"
    for name in ("numba", "matplotlib"):
        assert name not in result["heavy"], f"gcs fault inject imported {name}"


def test_a_parm_file_is_read_without_numba(tmp_path: Path) -> None:
    # A malformed .parm file fails before connecting; reading it needs no parameter
    # declarations, so none of the flight core (firmware_sim.parameters exports lazily).
    bad = tmp_path / "bad.parm"
    bad.write_text("SMC_TYPE 1\nNOT A LINE\n")
    result = imported_by(["--tlog", "none", "params", "diff", str(bad)], tmp_path)
    assert result["status"] == 1 and "bad.parm" in str(result["output"]), result
    assert "numba" not in result["heavy"], f"gcs params diff imported numba: {result}"
