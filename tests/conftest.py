"""Shared pytest configuration: every test gets the marker of the folder it lives in, the
``processes`` fixture stops every process a test started, pass or fail, and
``short_temporary`` gives a TMPDIR where a Unix-domain socket's path fits."""

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support import Processes

TESTS_DIR = Path(__file__).resolve().parent
FOLDER_MARKERS = ("unit", "protocol", "e2e")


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
