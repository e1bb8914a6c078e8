"""Every shell block a doc marks as runnable, run as a reader would run it, so that the docs
cannot rot: one test per doc, its blocks in file order, against one lockstep vehicle.

The convention is in docs/README.md ("Runnable examples"); the reader of the marks is
``tests/markdown_docs.py``. How a block runs:

- **the vehicle**: the module's one lockstep vehicle (``shared_vehicle_process`` of the
  ``fcsim`` pytest plugin: plant in process, uncapped, MAVLink and zenoh on free loopback
  ports), made fresh (``rebooted_vehicle``: defaults, no mission, no logs, rebooted in place)
  before each doc, so every doc starts from the vehicle ``make run`` gives a new reader;
- **the commands**: a folder put first on PATH holds ``gcs``, which adds ``--connect`` for that
  vehicle, and ``firmware-sim``, which adds a free ``--zenoh-listen`` port (a block may start
  ``firmware-sim`` only with ``--mavlink none``: the vehicle to talk to is the test's, and the
  default ports are a user's; ``tls/`` when the block gives a ``--zenoh-config``, as the
  shipped secured configurations allow only TLS). So a block says ``gcs params get
  SMC_PIT_K``, as a reader types it with ``make run`` going. Both are forked from the test
  process's zygote through its door (``firmware_sim/testing/door.py``: the program runs on
  the command's streams, exits with its status and is killed with it), since a fresh ``gcs``
  costs 0.35-0.40 s of CPU in imports and the docs run about 90. The venv's own programs
  (``python``, ``mavproxy.py``) follow; imports come from this checkout (PYTHONPATH);
- **the folder**: each doc's blocks run in a fresh folder holding a copy of ``params/`` and
  ``config/`` (the files blocks read; no certificates) and an empty ``logs/``, one folder
  for the whole doc, so a block sees what the blocks above it wrote (a mission file, a
  pulled log) and nothing lands in the repository;
- **the shell**: bash with ``-e -o pipefail``, stdin closed, each block bounded by
  BLOCK_BOUND_S; whatever a block left running is killed with its process group. A failure
  names the doc's file and line, the block's and the failing command's, with the output.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_sim.testing import VehicleProcess
from firmware_sim.testing.zygote import shared_zygote
from gcs_tools.client import Vehicle
from tests.markdown_docs import (
    REPO_ROOT,
    RUNNABLE_MARK,
    ShellBlock,
    doc_files,
    runnable_blocks,
    runnable_marks,
)

BLOCK_BOUND_S = 300.0
"""Bound on one block, so that a hang fails its doc instead of the suite; never a speed limit."""
COPIED_FOLDERS = ("params", "config")
"""What a block's folder holds of the repository: the files docs read (and an empty ``logs/``,
where the programs write by default, as in a checkout); never certificates a developer made
in the checkout (``config/zenoh/certs``, git-ignored): a block makes its own."""
FAILED_AT = "@@doc-block-failed-at"
"""What the ERR trap prints before the failing command's line number and exit status."""

DOCS_WITH_BLOCKS = [path for path in doc_files() if runnable_marks(path)]


def write_commands(folder: Path, vehicle: VehicleProcess) -> None:
    """``gcs`` and ``firmware-sim`` for the blocks (see the module docstring)."""
    folder.mkdir()
    python = sys.executable
    zygote = shared_zygote()
    gcs = folder / "gcs"
    gcs_command = shlex.join([*zygote.door_command("gcs"), "--connect", vehicle.tcp_url])
    gcs.write_text(f'#!/bin/sh\nexec {gcs_command} "$@"\n')
    firmware = folder / "firmware-sim"
    firmware.write_text(
        f"#!{python}\n"
        "import os, sys\n"
        "if '--mavlink' not in sys.argv or sys.argv[sys.argv.index('--mavlink') + 1] != 'none':\n"
        "    sys.exit('a runnable block may start firmware-sim only with --mavlink none')\n"
        "from firmware_sim.testing import free_port\n"
        "port = free_port()\n"
        # The shipped zenoh configurations (config/zenoh) allow only tls/ endpoints.
        "scheme = 'tls' if '--zenoh-config' in sys.argv else 'tcp'\n"
        f"command = {zygote.door_command('firmware-sim')!r}\n"
        "os.execv(command[0], [*command, '--zenoh-listen', f'{scheme}/127.0.0.1:{port}',\n"
        "         *sys.argv[1:]])\n"
    )
    for script in (gcs, firmware):
        script.chmod(0o755)


def block_environment(commands: Path) -> dict[str, str]:
    path = os.pathsep.join([str(commands), str(Path(sys.executable).parent), os.environ["PATH"]])
    python_path = os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PATH": path, "PYTHONPATH": python_path}


def run_block(block: ShellBlock, folder: Path, environment: dict[str, str]) -> None:
    """Run ``block`` in bash in ``folder``; fail naming the doc's line if it fails."""
    # Line 1 is the trap, so the block's line k is the script's line k + 1.
    script = f"trap 'echo \"{FAILED_AT} $LINENO $?\" >&2' ERR\n{block.text}\n"
    process = subprocess.Popen(
        ["bash", "--noprofile", "--norc", "-e", "-o", "pipefail", "-c", script],
        cwd=folder,
        env=environment,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = process.communicate(timeout=BLOCK_BOUND_S)
        timed_out = False
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        stdout, stderr = process.communicate()
        timed_out = True
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)  # what the block left running
    if timed_out:
        pytest.fail(
            f"{block.where}: the block did not finish within {BLOCK_BOUND_S:g} s\n"
            f"stdout:\n{stdout}\nstderr:\n{stderr}",
            pytrace=False,
        )
    if process.returncode != 0:
        where = block.where
        status = process.returncode
        for line in stderr.splitlines():
            if line.startswith(FAILED_AT):
                script_line, status_text = line.split()[1:3]
                where = f"{block.path}:{block.line + int(script_line) - 2}"
                status = int(status_text)
        command = (REPO_ROOT / block.path).read_text("utf-8").splitlines()
        failing = command[int(where.rsplit(":", 1)[1]) - 1].strip()
        shown = "\n".join(line for line in stderr.splitlines() if not line.startswith(FAILED_AT))
        pytest.fail(
            f"{where}: `{failing}` exited {status} (block at {block.where})\n"
            f"stdout:\n{stdout}\nstderr:\n{shown}",
            pytrace=False,
        )


@pytest.mark.parametrize("doc", DOCS_WITH_BLOCKS, ids=str)
def test_runnable_blocks(
    doc: Path,
    rebooted_vehicle: Vehicle,
    shared_vehicle_process: VehicleProcess,
    tmp_path: Path,
) -> None:
    blocks = runnable_blocks(doc)
    assert blocks, f"{doc} holds {RUNNABLE_MARK} but no runnable block"
    folder = tmp_path / "work"
    folder.mkdir()
    for name in COPIED_FOLDERS:
        shutil.copytree(REPO_ROOT / name, folder / name, ignore=shutil.ignore_patterns("certs"))
    (folder / "logs").mkdir()
    commands = tmp_path / "bin"
    write_commands(commands, shared_vehicle_process)
    environment = block_environment(commands)
    for block in blocks:
        run_block(block, folder, environment)
