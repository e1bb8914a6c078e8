"""Suite time: what ``make test`` on a fresh clone costs, phase by phase.

Clones the repository's committed HEAD into a temporary directory and runs there what
``make test`` runs, timing each phase: install (``make install``: the venv and the package
with its dev dependencies, from the package registry), bytecode (``make bytecode``: the
project's own, compiled), lint (ruff check and format check), types (mypy), then pytest as
``make test`` runs it (``-n auto --dist loadfile``: one and a half workers a core,
``tests/conftest.py``), and, from its JUnit report, the test time of each directory
(``tests/unit``, ``tests/protocol``, ``tests/e2e``, ``examples``: the sum over its tests, which
run side by side on the workers, so the sums add up to more than the wall time). Goal: the
whole ≤ 300 s on an otherwise idle 2-core machine.

Floor, measured in the same clone: ``pytest --collect-only`` of the whole suite, what running
no test at all costs (interpreter start-up, imports, collection); the ratio says how much of
the pytest time is the tests themselves.

    .venv/bin/python -m benchmarks.suite_time [--keep]
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from xml.etree import ElementTree

REPO_ROOT = Path(__file__).resolve().parents[1]
TEST_DIRECTORIES = ("tests/unit", "tests/protocol", "tests/e2e", "examples")
GOAL_S = 300.0
PYTEST_OPTIONS = ("-n", "auto", "--dist", "loadfile")
"""What ``make test`` gives pytest (the Makefile's test target)."""


def directory_seconds(report: Path) -> dict[str, float]:
    """Seconds of test time per test directory in a JUnit report (setup, call, teardown)."""
    totals = dict.fromkeys(TEST_DIRECTORIES, 0.0)
    for case in ElementTree.parse(report).iter("testcase"):
        module = case.get("classname", "").replace(".", "/")
        for directory in TEST_DIRECTORIES:
            if module.startswith(directory + "/"):
                totals[directory] += float(case.get("time", "0"))
    return totals


def timed(label: str, command: list[str], cwd: Path, results: list[tuple[str, float]]) -> None:
    """Run ``command`` in ``cwd``, failing loudly; append (label, wall seconds)."""
    began = time.perf_counter()
    completed = subprocess.run(command, cwd=cwd, capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - began
    if completed.returncode != 0:
        raise SystemExit(
            f"{label} failed (exit {completed.returncode}):\n{completed.stdout[-3000:]}\n"
            f"{completed.stderr[-3000:]}"
        )
    results.append((label, elapsed))
    print(f"  {label:24s} {elapsed:7.1f} s", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", action="store_true", help="keep the clone and print its path")
    arguments = parser.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="suite-time-"))
    clone = workdir / "clone"
    try:
        subprocess.run(
            ["git", "clone", "--quiet", str(REPO_ROOT), str(clone)], check=True, timeout=300
        )
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=clone, capture_output=True, text=True
        ).stdout.strip()
        print(f"make test phases on a fresh clone of {head}, {os.cpu_count()} CPUs, "
              f"load average {os.getloadavg()[0]:.2f} at the start:")  # fmt: skip
        results: list[tuple[str, float]] = []
        python = str(clone / ".venv" / "bin" / "python")
        timed("install", ["make", "--no-print-directory", "install"], clone, results)
        timed("bytecode", ["make", "--no-print-directory", "bytecode"], clone, results)
        timed("lint", ["make", "--no-print-directory", "lint"], clone, results)
        timed("types", ["make", "--no-print-directory", "typecheck"], clone, results)
        report = workdir / "junit.xml"
        timed("pytest", [python, "-m", "pytest", "-q", *PYTEST_OPTIONS, f"--junitxml={report}"],
              clone, results)  # fmt: skip
        for directory, seconds in directory_seconds(report).items():
            print(f"    {directory:22s} {seconds:7.1f} s of tests (summed over workers)")
        floor: list[tuple[str, float]] = []
        timed("floor: --collect-only", [python, "-m", "pytest", "-q", "--collect-only"], clone,
              floor)  # fmt: skip
        total = sum(seconds for _, seconds in results)
        pytest_s = sum(seconds for label, seconds in results if label.startswith("pytest"))
        print(
            f"total {total:.1f} s (goal ≤ {GOAL_S:g} s: {'met' if total <= GOAL_S else 'NOT met'}"
            f"); pytest {pytest_s:.1f} s, {pytest_s / floor[0][1]:.1f}x its collect-only floor "
            f"of {floor[0][1]:.1f} s; load average {os.getloadavg()[0]:.2f} at the end"
        )
    finally:
        if arguments.keep:
            print(f"clone kept in {clone}", file=sys.stderr)
        else:
            shutil.rmtree(workdir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
