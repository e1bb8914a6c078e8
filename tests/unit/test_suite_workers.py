"""How many pytest-xdist workers ``-n auto`` (``make test``) starts: the suite's own rule in
``tests/conftest.py``, one and a half a usable core, unless the user's environment says."""

import os

import pytest

from tests import conftest


@pytest.mark.parametrize(("cores", "workers"), [(1, 2), (2, 3), (4, 6), (16, 24)])
def test_auto_gives_one_and_a_half_workers_a_usable_core(
    cores: int, workers: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(conftest.XDIST_WORKERS_ENV, raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)))
    assert conftest.pytest_xdist_auto_num_workers(None) == workers  # type: ignore[arg-type]


def test_the_environment_variable_of_pytest_xdist_still_decides(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(conftest.XDIST_WORKERS_ENV, "5")
    # None hands the question to pytest-xdist's own hook, which reads the variable.
    assert conftest.pytest_xdist_auto_num_workers(None) is None  # type: ignore[arg-type]
