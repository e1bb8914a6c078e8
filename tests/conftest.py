"""Shared pytest configuration: every test gets the marker of the folder it lives in, the
``processes`` fixture stops every process a test started, pass or fail, and
``short_temporary`` gives a TMPDIR where a Unix-domain socket's path fits; ``-n auto`` runs
WORKERS_PER_CORE pytest-xdist workers a core."""

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support import Processes

TESTS_DIR = Path(__file__).resolve().parent
FOLDER_MARKERS = ("unit", "protocol", "e2e")
XDIST_WORKERS_ENV = "PYTEST_XDIST_AUTO_NUM_WORKERS"
WORKERS_PER_CORE = 1.5
"""pytest-xdist workers a core for ``-n auto`` (rounded). One a core left about a fifth of the
CPU idle: much of the suite waits on the wall clock (realtime flights, failsafe and retry
timeouts of seconds), and a worker waiting so holds its core for nothing. An uncapped lockstep
vehicle takes whatever a core has free, so more workers cost less CPU, not more. The whole
suite on 2 cores, 2026-12-25 00:33-01:05, nothing else running (wall s / CPU s): 2 workers
259 / 404 and 257 / 406; 3: 216 / 382 and 205 / 363; 4: 199 / 345 and 213 / 389; 6: 229 /
414. 3 and 4 are alike, and 3 load the realtime tests less."""


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto`` (as ``make test`` runs): WORKERS_PER_CORE workers for each core we may use,
    unless PYTEST_XDIST_AUTO_NUM_WORKERS says how many (then pytest-xdist reads it)."""
    if XDIST_WORKERS_ENV in os.environ:
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, round(WORKERS_PER_CORE * (cores or 1)))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark items under tests/unit, tests/protocol and tests/e2e with unit, protocol, e2e."""
    for item in items:
        try:
            folder = Path(item.path).resolve().relative_to(TESTS_DIR).parts[0]
        except (ValueError, IndexError):
            continue
        if folder in FOLDER_MARKERS:
            item.add_marker(getattr(pytest.mark, folder))


@pytest.fixture
def processes() -> Iterator[Processes]:
    """Start processes through this; they are killed when the test ends, pass or fail."""
    tracker = Processes()
    try:
        yield tracker
    finally:
        tracker.stop_all()


@pytest.fixture
def short_temporary(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A fresh TMPDIR, for this process and the ones it starts, short enough for a socket
    address (pytest's own folders may not be); removed after the test."""
    folder = Path(tempfile.mkdtemp(prefix="fcsim-t-", dir="/tmp"))
    monkeypatch.setenv("TMPDIR", str(folder))
    monkeypatch.setattr("tempfile.tempdir", None)  # tempfile reads TMPDIR once, then caches
    yield folder
    shutil.rmtree(folder)
