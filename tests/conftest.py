"""Shared pytest configuration: every test gets the marker of the folder it lives in."""

from pathlib import Path

import pytest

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
