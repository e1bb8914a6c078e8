"""The compiled batch core computes what its Python source says, bit for bit (``core._jit``:
IEEE arithmetic, no fast-math flag). Its flights are therefore the same whether its kernels
were compiled in the process or loaded from the cache (with the flags they were not: a
noisy vehicle's helix ended 36 m apart), and the same as a firmware flight
(``tests/e2e/test_link_delay.py``).

The flight here runs twice: compiled, and in a child interpreter with ``NUMBA_DISABLE_JIT``,
where every kernel is the plain Python function (numpy warns there that the noise's hash
overflows: it wraps, as intended and as compiled). It is short (Python flies its 300
vehicle-ticks in about 0.2 s) and covers every path a tick takes: five vehicles in blocks,
sensor noise, state and command delays, a motor fault from tick 4 (0.01 s), and the
estimator's modes (passive with and without the estimator, reallocation, bank, relaxed).
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from firmware_sim.core.faults import fault_vector, parse_fault
from firmware_sim.core.ftc import ftc_config
from firmware_sim.core.gains import preset
from firmware_sim.core.guidance import PAPER_HELIX, REF_HELIX
from firmware_sim.core.model import PELICAN
from firmware_sim.core.sensors import no_noise, sensor_noise
from firmware_sim.core.sim import simulate_ftc
from firmware_sim.core.state import VehicleState
from tests.support import REPO_ROOT

TICKS = 60
"""At 400 Hz the fault acts for 56 ticks, long enough for the estimator's regression to move
and for the delays' lines to wrap."""

VEHICLES = 5


def exact_flight() -> tuple[np.ndarray, ...]:
    """The flight both runs fly: (states, metrics, records, FTC records)."""
    noise = no_noise(VEHICLES)
    noise[::2] = sensor_noise(seed=3, position_m=0.01, velocity_ms=0.02, attitude_rad=0.003)
    configs = np.stack(
        [
            ftc_config(estimate=False),
            ftc_config(),
            ftc_config("reallocate"),
            ftc_config("bank"),
            ftc_config("relaxed"),
        ]
    )
    gains = np.tile(preset("table2", "cascaded").to_vector(), (VEHICLES, 1))
    return simulate_ftc(
        np.tile(VehicleState.at_rest((20.0, 10.0, 2.0)).vector, (VEHICLES, 1)),
        gains,
        PELICAN.to_vector(),
        np.tile(fault_vector([parse_fault("motor2:speed:0.5@0.01")]), (VEHICLES, 1)),
        REF_HELIX,
        np.tile(PAPER_HELIX, (VEHICLES, 1)),
        400.0,
        3,
        TICKS,
        0.0,
        1,
        np.array([0, 1, 0, 2, 1]),
        np.array([0, 0, 2, 1, 1]),
        fault_gains=gains * 1.1,
        ftc_configs=configs,
        sensor_noise=noise,
    )


def main(out: str) -> None:
    """The child: fly and save."""
    np.savez(out, *exact_flight())


def test_the_compiled_flight_is_the_python_source_flown_bit_for_bit(tmp_path: Path) -> None:
    out = tmp_path / "python.npz"
    child = subprocess.run(
        [sys.executable, "-c", f"from {__name__} import main; main({str(out)!r})"],
        cwd=REPO_ROOT,
        env={**os.environ, "NUMBA_DISABLE_JIT": "1"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert child.returncode == 0, child.stderr
    compiled = exact_flight()
    with np.load(out) as python:
        interpreted = [python[f"arr_{i}"] for i in range(len(compiled))]
    names = ("final states", "metrics", "records", "FTC records")
    for name, ours, theirs in zip(names, compiled, interpreted, strict=True):
        assert ours.shape == theirs.shape, name
        differing = ours != theirs
        assert ours.tobytes() == theirs.tobytes(), (
            f"{name}: compiled and Python differ at {int(differing.sum())} places, by up to "
            f"{float(np.abs(ours - theirs)[differing].max()):.1e}"
        )
    start = VehicleState.at_rest((20.0, 10.0, 2.0)).vector
    moved = np.abs(compiled[0] - start).max(axis=1)
    assert (moved > 1e-4).all(), f"a vehicle did not fly: it moved {moved.min():.1e} at most"
