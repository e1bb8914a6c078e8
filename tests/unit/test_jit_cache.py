"""Where compiled kernels are cached (``firmware_sim.core._jit``): in a folder named after the
hash of the core's sources, then after the kernel's package, never after the folder the checkout
lies in, so that another clone of the same sources finds them compiled."""

from pathlib import Path

import pytest

from firmware_sim.core import _jit, dynamics


def module_kernel() -> None:
    """A plain function of this file, for the locator to place."""


def test_a_core_kernel_is_cached_under_its_package_name_in_the_sources_folder() -> None:
    locator = dynamics.plant_tick_lanes._cache._impl.locator
    assert isinstance(locator, _jit.ProjectCacheLocator)
    assert Path(locator.get_cache_path()) == _jit.CACHE_DIRECTORY / "firmware_sim.core"
    assert _jit.CACHE_DIRECTORY.name.startswith("jit-")


def test_the_folder_is_the_package_relative_to_the_project_not_the_checkout_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(_jit, "CACHE_DIRECTORY", tmp_path)  # the locator makes its folder
    locator = _jit.ProjectCacheLocator.from_function(module_kernel, __file__)
    assert Path(locator.get_cache_path()) == tmp_path / "tests.unit"
    assert (tmp_path / "tests.unit").is_dir()


def test_a_file_outside_the_project_is_left_to_numbas_own_locators(tmp_path: Path) -> None:
    outside = tmp_path / "elsewhere.py"
    outside.write_text("def f():\n    pass\n")
    assert _jit.ProjectCacheLocator.from_function(module_kernel, str(outside)) is None
