"""Fixtures of the end-to-end tests."""

from collections.abc import Iterator

import pytest

from tests.e2e.support import Processes


@pytest.fixture
def processes() -> Iterator[Processes]:
    """Start processes through this; they are killed when the test ends, pass or fail."""
    tracker = Processes()
    try:
        yield tracker
    finally:
        tracker.stop_all()
