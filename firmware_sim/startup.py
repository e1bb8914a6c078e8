"""How the two programs start, ``firmware-sim`` and ``plant-sim``: with Python's garbage
collector off from their first import until they are ready to run, then with what the start
built frozen out of it (:func:`ready`).

A start builds some 150 000 objects that live as long as the process (modules; numba's
kernels, types and registries as they load from the compile cache; the boot) and frees
almost none: a full collection just before the first tick freed 58 of them. With the
collector on, that growth alone sets off collections that walk the growing heap, each of them
for nothing: in one start of ``firmware-sim`` (a lockstep flight, its plant in process) 271
young, 24 middle and 2 full collections, 0.12 s of its 0.7 s start. Off until :func:`ready`,
none runs. A 0.5 s lockstep hover, the whole command timed 10 times each, interleaved
(2026-12-25, load below 1): its plant in process 0.64 s against 0.75 s wall (median; ratio
0.87); with its plant-sim child, both started so, 1.39 s against 1.88 s (0.73). Off from
``main()`` instead of from the first import, the first ratio was 0.93: the imports are half of
it, which is why the programs' console scripts and
``python -m firmware_sim.autopilot`` / ``python -m firmware_sim.plant`` (how the firmware
starts its plant child and a swarm its instances) start here rather than in the program's
module. What the program's module does when called in a process of someone else's (a test,
the pytest plugin's zygote) is the same but for the imports: :func:`ready` freezes and turns
the collector on, which is on already.

Must not import: anything of the project but by name at run time (it runs before the program's
own imports, which are what it makes cheaper).
"""

import gc
import importlib


def run_program(module: str) -> int:
    """Import ``module`` and run its ``main()`` with the collector off until the program calls
    :func:`ready` (and on again, whatever happens, when ``main`` returns); its exit status."""
    gc.disable()
    try:
        program = importlib.import_module(module)
        return int(program.main())
    finally:
        gc.enable()


def ready() -> None:
    """The program is about to run: everything built so far lives as long as the process, so
    it is frozen out of the collector (a full collection then walks only what is allocated
    from here on: 1-2 ms, where it walked all of it in 76-117 ms, a stall of 30-47 ticks;
    docs/reliability.md), and the collector is on."""
    gc.freeze()
    gc.enable()


def firmware_sim() -> int:
    """The ``firmware-sim`` console script."""
    return run_program("firmware_sim.autopilot.main")


def plant_sim() -> int:
    """The ``plant-sim`` console script."""
    return run_program("firmware_sim.plant.main")
