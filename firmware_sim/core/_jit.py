"""A typed face for numba's compiler, and a compile cache that cannot go stale.

numba ships no type stubs: a bare ``@numba.njit`` would make every kernel ``Any``, so the
decorators here are cast back to the decorated function's type.

Kernels are compiled with ``cache=True`` so that a process started after the first compile
(the plant, the firmware, every test process) pays no compile time. numba keys its cache on
the timestamp of the file that defines a kernel only, not on the kernels it calls from other
files, nor on the compiler flags here; an edit to ``dynamics.py`` would leave ``sim.simulate``
running stale machine code. So the cache lives in a directory named after a hash of every
source file of ``firmware_sim.core``: any edit starts a fresh cache. ``FCSIM_JIT_CACHE``
overrides the parent directory (default ``~/.cache/fcsim``).

Within it, a kernel is cached under its package's name (``firmware_sim.core``,
``benchmarks``), not under a hash of the folder it lies in, as numba's own locator for a cache
directory does (``ProjectCacheLocator``): numba already checks each file's content (its stamp
is a hash of the source), so a second clone of the same sources, or CI's fresh checkout on a
machine that ran the suite before, finds its kernels compiled. With numba's locator every
clone compiled them all again: a fresh clone's ``make test`` ran pytest in 242-251 s where the
checkout it came from took 205-216 s; so, on a cache an earlier clone had filled, 216 s, its
unit tests 24 s of test time instead of 60-70 s (2026-12-25, ``benchmarks/suite_time.py``).

Kernels run without numba's runtime (NRT) unless they allocate (:func:`allocating_kernel`).
With it, every view a kernel takes of an array (a row, a slice: the project's kernels take
many, so that each names what it reads) counts a reference up on the array's owner and down
again when the view dies, and each count is an atomic add on memory: a locked instruction,
which also holds back the core's other loads and stores. A batch tick made so many that they
were 40 % of it (``sim.simulate``, B = 1: 569 ns a vehicle-tick; 338 ns with numba's own
switch that makes the counts plain adds, for measurement only: threads share the owners).
Without the runtime there are none, and none is needed: a kernel's views die before it
returns, while its caller holds the arrays they view. numba refuses to compile such a kernel
if it allocates or returns an array, so the rule cannot be broken by accident.

Kernels compute in IEEE arithmetic: no LLVM fast-math flag. With them (contraction into
fused multiply-adds, reciprocals for divisions, reassociation, approximate functions) a
result depends on what LLVM inlined where, and numba compiles one kernel several times in
several contexts: each callee into its own library and again, re-optimized, into each
caller's (as ``linkonce_odr`` copies), and which copy runs depends on what the process had
compiled or loaded before. A process that compiled the kernels ran the callees' own copies;
one that loaded ``sim.simulate`` from the cache ran the copies inside it. So the same
``simulate`` call gave other bits on a cold cache than on a warm one: a noisy vehicle on the
100 s helix ended 36 m apart (2026-12-25). Without the flags every copy computes what the
source says, in its order, so every copy gives the same bits; so does the source run as
Python (``NUMBA_DISABLE_JIT``; ``tests/unit/test_core_sim_exact.py``), and so does a firmware
flight against ``simulate`` of the same flight (``tests/e2e/test_link_delay.py``). The cost,
once the divisions LLVM had turned into multiplications were written as multiplications
(2026-12-25, best of 3 of 5-6 rounds against the flags): the plant's sub-step 174 against 128
ns for one vehicle, 38-40 against 33-34 in blocks; ``simulate`` one vehicle 509-543 against
408-525 ns a tick, 16 vehicles 203-211 against 220-224. Fused multiply-adds written out
(``llvm.fma``) in the RK4 steps and the sine's polynomials did not win it back.

A cold cache costs each process that finds it cold the whole compile (16 s for a short
lockstep flight's firmware and plant on 2026-12-24): N processes started at once on it
compile the same kernels N times over, on the same cores (a swarm of 32 took 479 s to come
up on two). So a program marks the cache once its kernels are in it (:func:`mark_warm`),
and ``firmware-sim --count`` starts one instance first on an unmarked cache and the rest
once it is marked.

Must not import: anything of the project.
"""

import contextlib
import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba
from numba.core import caching

F = TypeVar("F", bound=Callable[..., Any])


def _cache_directory() -> Path:
    digest = hashlib.sha256()
    digest.update(numba.__version__.encode())
    for source in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(source.name.encode())
        digest.update(source.read_bytes())
    parent = Path(os.environ.get("FCSIM_JIT_CACHE", Path.home() / ".cache" / "fcsim"))
    return parent / f"jit-{digest.hexdigest()[:16]}"


CACHE_DIRECTORY = _cache_directory()
numba.config.CACHE_DIR = str(CACHE_DIRECTORY)  # type: ignore[attr-defined]
PROJECT_ROOT = Path(__file__).resolve().parents[2]
"""The folder that holds the ``firmware_sim`` package (the checkout, or site-packages)."""


class ProjectCacheLocator(caching.UserProvidedCacheLocator):
    """numba's locator for ``CACHE_DIR``, with the subfolder named after the kernel's package
    (its folder relative to PROJECT_ROOT) instead of a hash of its absolute path; files
    outside PROJECT_ROOT are left to numba's own locators."""

    def __init__(self, py_func: Callable[..., Any], py_file: str) -> None:
        super().__init__(py_func, py_file)  # type: ignore[no-untyped-call]
        package = Path(py_file).resolve().parent.relative_to(PROJECT_ROOT)
        self._cache_path = str(CACHE_DIRECTORY / ".".join(package.parts))

    @classmethod
    def from_function(cls, py_func: Callable[..., Any], py_file: str) -> Any:
        if not Path(py_file).resolve().is_relative_to(PROJECT_ROOT):
            return None
        return super().from_function(py_func, py_file)  # type: ignore[no-untyped-call]


NUMBA_LOCATORS = (
    "UserProvidedCacheLocator,InTreeCacheLocator,UserWideCacheLocator,IPythonCacheLocator,"
    "ZipCacheLocator"
)
"""numba's own locators, in its order (``numba.core.caching``), for NUMBA_CACHE_LOCATOR_CLASSES."""
_numba_config: Any = numba.config  # sets its settings from the environment: no attributes typed
_numba_config.CACHE_LOCATOR_CLASSES = ",".join(
    (f"{__name__}.ProjectCacheLocator", _numba_config.CACHE_LOCATOR_CLASSES or NUMBA_LOCATORS)
)


def _warm_mark(program: str) -> Path:
    return CACHE_DIRECTORY / f"{program}.warm"


def mark_warm(program: str) -> None:
    """Note in the cache that ``program`` has run each of its kernels once, so that they are
    in it: who starts many copies of ``program`` at once can then start them all
    (:func:`is_warm`). A cache that cannot be written is left unmarked."""
    with contextlib.suppress(OSError):
        CACHE_DIRECTORY.mkdir(parents=True, exist_ok=True)
        _warm_mark(program).touch()


def is_warm(program: str) -> bool:
    """Whether :func:`mark_warm` was called for ``program`` on this cache (these sources)."""
    return _warm_mark(program).exists()


_COMPILE_OPTIONS: dict[str, Any] = {
    "cache": True,
    "nogil": True,
    "error_model": "numpy",
}
_WITHOUT_RUNTIME: dict[str, Any] = {"_nrt": False}
"""numba's (private) switch of its runtime, which its own tests use: see the module docstring."""


def kernel(function: F) -> F:
    """Compile ``function`` in nopython mode, without numba's runtime; the result is callable
    from Python and kernels. It may not allocate or return an array (numba refuses to compile
    it: "NRT required but not enabled", or "Only accept returning of array passed into the
    function as argument"): :func:`allocating_kernel` may."""
    return cast(F, numba.njit(**_COMPILE_OPTIONS, **_WITHOUT_RUNTIME)(function))


def allocating_kernel(function: F) -> F:
    """Like :func:`kernel`, with numba's runtime: for a kernel that allocates an array or
    returns one (the batch forms, the simulation's driver), never one on a per-tick path."""
    return cast(F, numba.njit(**_COMPILE_OPTIONS)(function))


def inline_kernel(function: F) -> F:
    """Like :func:`kernel`, and inlined into the kernels that call it (numba inlines it before
    compiling them): for a small kernel on a hot path, where a call between compiled
    functions, each array passed as its seven fields, costs more than the body."""
    compiled = numba.njit(**_COMPILE_OPTIONS, **_WITHOUT_RUNTIME, inline="always")
    return cast(F, compiled(function))


def parallel_kernel(function: F) -> F:
    """Like :func:`allocating_kernel`, with ``numba.prange`` loops spread over the cores."""
    return cast(F, numba.njit(**_COMPILE_OPTIONS, parallel=True)(function))


prange = numba.prange
thread_count = numba.get_num_threads
"""The threads a :func:`parallel_kernel` spreads its ``prange`` over (callable in kernels)."""
