"""``.parm`` files: MAVProxy / Mission Planner syntax, atomic writes, validation."""

import os
from pathlib import Path

import pytest

from firmware_sim.parameters.definitions import PARAMETERS
from firmware_sim.parameters.errors import ParameterFileError
from firmware_sim.parameters.parm import (
    ParmEntry,
    read_parm,
    remove_orphaned_temporaries,
    validate_parm,
    write_parm,
)

pytestmark = pytest.mark.unit

MAVPROXY_STYLE = (
    "# MAVProxy parameter save\n"
    "\n"
    "SMC_Z_C          16.560000\n"
    "SMC_Z_K\t155.5\n"
    "SMC_TYPE,0\n"
    "  RTL_ALT , 20   # trailing comment\n"
    "SIM_SEED 1e3\n"
    "   # indented comment\n"
    "FLT_START -1\n"
)


def test_reading_a_mavproxy_style_file_with_comments_tabs_and_commas(tmp_path: Path):
    path = tmp_path / "saved.parm"
    path.write_text(MAVPROXY_STYLE, encoding="utf-8")
    assert read_parm(path) == [
        ParmEntry(3, "SMC_Z_C", 16.56),
        ParmEntry(4, "SMC_Z_K", 155.5),
        ParmEntry(5, "SMC_TYPE", 0.0),
        ParmEntry(6, "RTL_ALT", 20.0),
        ParmEntry(7, "SIM_SEED", 1000.0),
        ParmEntry(9, "FLT_START", -1.0),
    ]
    assert validate_parm(path, PARAMETERS) == []


def test_crlf_and_a_byte_order_mark_are_read(tmp_path: Path):
    path = tmp_path / "windows.param"
    path.write_bytes(b"\xef\xbb\xbfSMC_Z_C,16.56\r\nSMC_Z_K,155.5\r\n")
    assert [(e.name, e.value) for e in read_parm(path)] == [("SMC_Z_C", 16.56), ("SMC_Z_K", 155.5)]


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        ("SMC_Z_C", "expected NAME VALUE, found 1 field"),
        ("SMC_Z_C 1 2", "found 3 field"),
        ("SMC_Z_C nan", "not a decimal number"),
        ("SMC_Z_C inf", "not a decimal number"),
        ("SMC_Z_C 1_000", "not a decimal number"),
        ("SMC_Z_C 1e999", "not a finite number"),
        ("smc_z_c 1", "does not match"),
        ("A_NAME_LONGER_THAN_16 1", "more than 16"),
    ],
)
def test_a_malformed_line_raises_naming_file_line_and_reason(
    tmp_path: Path, line: str, reason: str
):
    path = tmp_path / "bad.parm"
    path.write_text(f"# header\nSMC_Z_K 1\n{line}\n", encoding="utf-8")
    with pytest.raises(ParameterFileError) as info:
        read_parm(path)
    assert info.value.line == 3 and info.value.path == path
    assert str(info.value).startswith(f"{path}:3: ") and reason in str(info.value), info.value


def test_write_then_read_round_trips_exactly_and_leaves_no_temporary_file(tmp_path: Path):
    path = tmp_path / "out.parm"
    values = {"SMC_Z_C": 16.56, "SMC_TYPE": 0, "HOME_LAT": 47.397742, "CSMC_Z_K_OUT": 1.5966}
    write_parm(path, values, "first line\nsecond line")
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# first line\n# second line\nSMC_Z_C          16.56\n"), text
    assert "SMC_TYPE         0\n" in text, "an int must be written without a decimal point"
    assert {e.name: e.value for e in read_parm(path)} == values
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.parm"]


def test_a_failed_write_keeps_the_old_file_and_removes_the_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    path = tmp_path / "out.parm"
    write_parm(path, {"SMC_Z_C": 1.0}, "old")
    before = path.read_bytes()

    def crash(source: object, target: object) -> None:
        raise OSError("simulated crash")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        write_parm(path, {"SMC_Z_C": 2.0}, "new")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.parm"]


def _dead_pid() -> int:
    """The pid of a process that has ended (a child, started and reaped)."""
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_start_removes_what_killed_writers_left_and_nothing_a_running_one_writes(
    tmp_path: Path,
):
    path = tmp_path / "out.parm"
    write_parm(path, {"SMC_Z_C": 1.0}, "old")
    before = path.read_bytes()
    dead = tmp_path / f".out.parm.{_dead_pid()}.k3j2h1.tmp"  # killed before its rename
    running = tmp_path / f".out.parm.{os.getpid()}.a8b7c6.tmp"  # a write in progress
    other = tmp_path / f".mission-1.json.{_dead_pid()}.x1y2z3.tmp"  # another file's
    for leftover in (dead, running, other):
        leftover.write_text("SMC_Z_C 2\n")
    assert remove_orphaned_temporaries(path) == [dead]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["out.parm", running.name, other.name]
    ), "only the dead writer's temporary of this file goes"
    assert path.read_bytes() == before, "the file holds its last complete write, untouched"


def test_the_temporary_file_of_a_write_names_the_writing_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    seen: list[str] = []
    real_replace = os.replace

    def spy(source: str, target: str) -> None:
        seen.append(Path(source).name)
        real_replace(source, target)

    monkeypatch.setattr(os, "replace", spy)
    write_parm(tmp_path / "out.parm", {"SMC_Z_C": 1.0}, "header")
    assert len(seen) == 1 and seen[0].startswith(f".out.parm.{os.getpid()}."), seen
    assert seen[0].endswith(".tmp"), seen


def test_validate_reports_every_problem_against_the_registry(tmp_path: Path):
    path = tmp_path / "check.parm"
    path.write_text(
        "SMC_Z_K 900\nNOT_DECLARED 1\nSMC_TYPE 0.5\nbroken line here\nSMC_Z_C 2\nSMC_Z_C 3\n",
        encoding="utf-8",
    )
    problems = validate_parm(path, PARAMETERS)
    expected = [
        (1, "SMC_Z_K = 900 rejected: above maximum 500"),
        (2, "unknown parameter NOT_DECLARED"),
        (3, "SMC_TYPE = 0.5 rejected: not an integer"),
        (4, "expected NAME VALUE"),
        (6, "SMC_Z_C already set on line 5"),
    ]
    assert len(problems) == len(expected), "\n".join(problems)
    for problem, (line, reason) in zip(problems, expected, strict=True):
        assert problem.startswith(f"{path}:{line}: ") and reason in problem, problem


def test_a_rewrite_keeps_the_file_mode_and_a_new_file_is_world_readable(tmp_path: Path):
    path = tmp_path / "out.parm"
    write_parm(path, {"SMC_Z_C": 1.0}, "new")
    assert path.stat().st_mode & 0o777 == 0o644, oct(path.stat().st_mode)
    path.chmod(0o640)
    write_parm(path, {"SMC_Z_C": 2.0}, "again")
    assert path.stat().st_mode & 0o777 == 0o640, oct(path.stat().st_mode)
