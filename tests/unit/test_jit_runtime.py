"""Which kernels run without numba's runtime (``firmware_sim.core._jit``): every per-tick kernel,
so that the views it takes count no references; a kernel that allocates is refused unless it
is declared an allocating one."""

import importlib
import pkgutil
from pathlib import Path

import numba
import numpy as np
import pytest

import firmware_sim.core
from firmware_sim.autopilot import logger
from firmware_sim.core import _jit

ALLOCATING_PER_VEHICLE = {"derivative_one", "plant_tick_one", "controller_tick_one"}
"""``_one`` kernels that allocate: ``dynamics.derivative_one`` and ``plant_tick_one`` make a
block of one lane (tests call them; flights step blocks, ``plant_tick_lanes``),
``controller_tick_one`` its healthy rotors (the batch form ``controller_tick`` calls it;
flights call ``controller_tick_effective_one``)."""


def per_vehicle_kernels() -> dict[str, numba.core.registry.CPUDispatcher]:
    modules = [logger] + [
        importlib.import_module(f"firmware_sim.core.{info.name}")
        for info in pkgutil.iter_modules(firmware_sim.core.__path__)
    ]
    return {
        f"{module.__name__}.{name}": value
        for module in modules
        for name, value in vars(module).items()
        if isinstance(value, numba.core.registry.CPUDispatcher)
        and value.py_func.__module__ == module.__name__
        and (name.endswith(("_one", "_lanes")) or name == "_fly_block")
    }


def test_every_per_vehicle_kernel_but_the_declared_ones_runs_without_the_runtime() -> None:
    kernels = per_vehicle_kernels()
    assert len(kernels) > 40  # the scan finds the core's kernels
    with_runtime = sorted(
        name for name, kernel in kernels.items() if kernel.targetoptions.get("_nrt", True)
    )
    assert [name.rsplit(".", 1)[1] for name in with_runtime] == sorted(ALLOCATING_PER_VEHICLE)
    assert "firmware_sim.core.sim._fly_block" in kernels
    assert "firmware_sim.core.dynamics.plant_tick_lanes" in kernels
    assert "firmware_sim.autopilot.logger.pack_tick_one" in kernels


def test_a_kernel_that_allocates_is_refused_and_an_allocating_kernel_compiles(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(_jit, "CACHE_DIRECTORY", tmp_path)  # kernels of this test cache there

    def ramp_sum(count: int) -> float:
        ramp = np.empty(count)  # an allocation, not returned
        total = 0.0
        for i in range(count):
            ramp[i] = 2.0 * i
            total += ramp[i]
        return total

    def fill(out: np.ndarray) -> None:
        view = out[1:3]  # a view without the runtime: no reference count, none needed
        view[0] = 7.0

    refusal = "NRT required but not enabled|Only accept returning of array passed"
    with pytest.raises(numba.core.errors.NumbaError, match=refusal):
        _jit.kernel(ramp_sum)(3)
    assert _jit.allocating_kernel(ramp_sum)(3) == 6.0
    out = np.zeros(4)
    _jit.kernel(fill)(out)
    assert list(out) == [0.0, 7.0, 0.0, 0.0]
