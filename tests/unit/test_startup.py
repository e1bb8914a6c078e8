"""How the programs start (``firmware_sim.startup``): the collector is off from the first import
of the program's module until it calls ``ready``, on (and what was built frozen) after it, and on
again whatever ``main`` does; ``python -m firmware_sim.autopilot`` and ``python -m
firmware_sim.plant`` are the two programs, as their console scripts are."""

from __future__ import annotations

import gc
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

from firmware_sim import __version__, startup
from tests.support import REPO_ROOT

PROGRAM = "fcsim_startup_probe"


@pytest.fixture
def probe(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A program module whose import and ``main`` note whether the collector was on."""
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path / f"{PROGRAM}.py"
    sys.modules.pop(PROGRAM, None)
    gc.unfreeze()  # this test process's objects go back to the collector
    gc.enable()


def write_probe(path: Path, main_body: str) -> None:
    path.write_text(
        "import gc\n"
        "from firmware_sim import startup\n"
        "seen = {'at import': gc.isenabled()}\n"
        "def main():\n"
        f"{main_body}"
    )


def test_the_collector_is_off_until_ready_and_on_after(probe: Path) -> None:
    write_probe(
        probe,
        "    seen['in main'] = gc.isenabled()\n"
        "    objects = [[] for _ in range(1000)]\n"
        "    startup.ready()\n"
        "    seen['frozen'] = gc.get_freeze_count()\n"
        "    seen['after ready'] = gc.isenabled()\n"
        "    return 7\n",
    )
    assert gc.isenabled()
    status = startup.run_program(PROGRAM)
    seen = sys.modules[PROGRAM].seen
    assert status == 7
    assert seen["at import"] is False and seen["in main"] is False
    assert seen["after ready"] is True
    assert seen["frozen"] >= 1000, f"only {seen['frozen']} objects frozen"
    assert gc.isenabled()


@pytest.mark.parametrize("how", ["returns before ready", "raises"])
def test_the_collector_is_on_again_however_main_ends(probe: Path, how: str) -> None:
    body = "    return 2\n" if how == "returns before ready" else "    raise SystemExit(2)\n"
    write_probe(probe, body)
    if how == "raises":
        with pytest.raises(SystemExit):
            startup.run_program(PROGRAM)
    else:
        assert startup.run_program(PROGRAM) == 2
    assert gc.isenabled(), f"the collector stayed off after main {how}"


@pytest.mark.parametrize(
    ("package", "program"),
    [("firmware_sim.autopilot", "firmware-sim"), ("firmware_sim.plant", "plant-sim")],
)
def test_each_package_runs_its_program(package: str, program: str) -> None:
    result = subprocess.run(
        [sys.executable, "-m", package, "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        cwd=REPO_ROOT,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"usage: {program} "), result.stdout[:200]


def test_the_console_scripts_start_through_startup() -> None:
    scripts = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["firmware-sim"] == "firmware_sim.startup:firmware_sim"
    assert scripts["plant-sim"] == "firmware_sim.startup:plant_sim"
    version = subprocess.run(
        [sys.executable, "-m", "firmware_sim.autopilot", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        cwd=REPO_ROOT,
    )
    assert version.returncode == 0 and __version__ in version.stdout + version.stderr
