"""Pure, batch-first flight math of the emulator: the paper's quadrotor model, mixer, faults,
sliding-mode controllers, position loop and references.

Every function takes a leading batch axis B (B = 1 in flight, thousands when tuning) and
controller memory is passed in and returned, never hidden in an object. The kernels are
compiled with numba so that one implementation serves both batch sizes.

Must not import: anything of the project outside ``firmware_sim.core``, and no third-party
package but numpy and numba. No I/O here.
"""
