r"""The batch layout of the kernels: blocks of ``LANES`` vehicles, struct of arrays within a block.

**Layout.** The kernels that fly vehicles (``dynamics``, ``control``, ``guidance``, ``sim``)
work on *blocks*: ``LANES`` vehicles side by side in one flat float64 buffer, component-major,
component c of lane ℓ at ``block[c * LANES + ℓ]``. Each kernel's block holds everything it
reads and writes at fixed slots (``PB_*`` of the plant, ``CB_*`` of the controller, ``RB_*``,
``MB_*``). Each equation is written once, as a function of one vehicle's scalars (``mixer``,
``faults``, ``smc``, ``guidance``) called in a loop ``for lane in range(lanes)`` over a
straight-line body, and LLVM turns that loop into one pass of 4-wide vector instructions
(``vfmadd…pd ymm``): four vehicles for the price of one. What the compiler needs for that,
each point measured on numba 0.68 / AVX2:

- **One buffer, constant slots, a constant lane stride.** A loop of four iterations is
  vectorized only if it needs no run-time checks. With 2-D (component, vehicle) arrays the
  strides are run-time values, and with separate arrays per quantity LLVM must check that
  they do not overlap; either keeps the loop scalar. In one buffer at ``slot * LANES + lane``
  the distance between any two slots is a known multiple of LANES. Model values are read
  into locals before the loop (a load from the model array inside it would need a check).
- **LANES = 4**: a 256-bit AVX2 register holds four float64, so one block is one vector and
  no remainder is left. (8 measured about as fast per vehicle, and doubles what a batch of
  up to four costs.)
- **No calls and no branches around memory in the loop.** A call left in the loop (LLVM's
  inliner gives up on larger functions) keeps it scalar, hence ``_jit.inline_kernel``; a
  call that passes arrays also adds reference counting around it. A data-dependent ``if`` is
  written as ``a if condition else b`` on values already computed, which LLVM turns into a
  select; a load inside a branch, or a store of "the old value or a new one", makes the
  vectorized loop mask its memory accesses, which costs more than the arithmetic.
- **Big loops.** LLVM fully unrolls a four-trip loop whose body is small before its loop
  vectorizer runs, and numba leaves the straight-line (SLP) vectorizer off, so a small
  loop stays scalar: the trig of the RK4 probes lives in the derivative's loop, and the
  reference's small loops keep a run-time lane count (which is not unrolled).
- **No libm.** Without a vector math library (numba has none here) a call to ``math.sin`` or
  ``math.atan`` keeps the loop scalar. So :func:`sincos` and :func:`arctan` below are
  polynomials in plain arithmetic. ``math.floor`` returns an int64 in numba (and AVX2 has no
  float-to-int64 vector conversion), so floors are ``np.floor``, which stays a float.

**Batch of one.** The firmware flies one vehicle per process through ``*_one`` entry points
with the historical row arguments. Each writes its rows into lane 0 of a block
(:func:`scatter`), runs the *same* block kernel with ``lanes = 1`` and reads lane 0 back
(:func:`gather`). A block kernel inlines its lane loops once with the constant LANES and once
with the constant 1, so the batch gets vector code and the single vehicle scalar code of the
same source, without computing three idle lanes. One implementation of each equation serves
flight and batch; the two compiled forms agree to rounding (firmware and batched metrics to
1e-9 in the e2e tests; ~3e-14 on the final state of a 30 s helix, as before the layout).

**sin and cos** (:func:`sincos`): Cody-Waite reduction r = x − q·π/2 with q = round(2x/π)
and π/2 split into three parts (fdlibm's: the first two have 33 significant bits, so q·part
is exact for |q| < 2²⁰ and the subtractions lose nothing), then fdlibm's minimax polynomials
for sin and cos on |r| ≤ π/4 (error below one ulp there). The quadrant q mod 4 picks the pair
and the signs. It is computed in floating point, m = q − 4·⌊q/4⌋, and picked by comparisons
on m: converting q to an integer and taking ``q & 3`` is an int64 operation on a float
vector that AVX2 lacks, and LLVM then keeps the whole loop scalar. Measured against numpy on
4·10⁵ angles in ±30 rad: at most 1 ulp (sin), 2 ulp (cos).

**atan** (:func:`arctan`): Cephes' ``atan``: |x| > tan(3π/8) uses π/2 − atan(1/|x|),
|x| > 0.66 uses π/4 + atan((|x| − 1)/(|x| + 1)), then a (4, 5) rational minimax
approximation on |x| ≤ 0.66; the three ranges are selects. At most 1 ulp from numpy's.

Both are :func:`_jit.ordered_kernel`: reassociation would fold the split constants of the
reduction and reorder the polynomials.

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import inline_kernel, ordered_kernel
from firmware_sim.core.arrays import FloatArray

LANES = 4
"""Vehicles per block: the float64 width of an AVX2 register (module docstring)."""

_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00
"""π/2, first 33 bits."""
_PIO2_2 = 6.07710050630396597660e-11
"""π/2 − _PIO2_1, first 33 bits."""
_PIO2_3 = 2.02226624879595063154e-21
"""π/2 − _PIO2_1 − _PIO2_2."""
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11

_TAN_3PI_8 = 2.41421356237309504880
_MOREBITS = 6.123233995736765886130e-17
"""π/2 − fl(π/2)."""
_P0 = -8.750608600031904122785e-01
_P1 = -1.615753718733365076637e01
_P2 = -7.500855792314704667340e01
_P3 = -1.228866684490136173410e02
_P4 = -6.485021904942025371773e01
_Q0 = 2.485846490142306297962e01
_Q1 = 1.650270098316988542046e02
_Q2 = 4.328810604912902668951e02
_Q3 = 4.853903996359136964868e02
_Q4 = 1.945506571482613964425e02


@ordered_kernel
def sincos(angle: float) -> tuple[float, float]:
    """(sin angle, cos angle), vectorizable (module docstring)."""
    quadrant = np.floor(angle * _TWO_OVER_PI + 0.5)
    r = angle - quadrant * _PIO2_1
    r = r - quadrant * _PIO2_2
    r = r - quadrant * _PIO2_3
    z = r * r
    sin_r = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    cos_r = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    m = quadrant - 4.0 * np.floor(quadrant * 0.25)  # q mod 4 as 0.0, 1.0, 2.0 or 3.0
    odd = (m == 1.0) | (m == 3.0)
    sin_base = cos_r if odd else sin_r
    cos_base = sin_r if odd else cos_r
    sine = -sin_base if m >= 2.0 else sin_base
    cosine = -cos_base if (m == 1.0) | (m == 2.0) else cos_base
    return sine, cosine


@ordered_kernel
def arctan(x: float) -> float:
    """atan x in (−π/2, π/2), vectorizable (module docstring)."""
    a = abs(x)
    large = a > _TAN_3PI_8
    middle = a > 0.66
    reduced = -1.0 / a if large else ((a - 1.0) / (a + 1.0) if middle else a)
    base = 0.5 * math.pi if large else (0.25 * math.pi if middle else 0.0)
    extra = _MOREBITS if large else (0.5 * _MOREBITS if middle else 0.0)
    z = reduced * reduced
    p = (((_P0 * z + _P1) * z + _P2) * z + _P3) * z + _P4
    q = ((((z + _Q0) * z + _Q1) * z + _Q2) * z + _Q3) * z + _Q4
    y = base + (reduced * (z * p / q) + reduced + extra)
    return math.copysign(y, x)


@inline_kernel
def gather(block: FloatArray, slot: int, lane: int, row: FloatArray) -> None:
    """``row`` (n,) := lane ``lane`` of components ``slot``… of ``block``."""
    for component in range(row.shape[0]):
        row[component] = block[(slot + component) * LANES + lane]


@inline_kernel
def scatter(row: FloatArray, block: FloatArray, slot: int, lane: int) -> None:
    """Lane ``lane`` of components ``slot``… of ``block`` := ``row`` (n,)."""
    for component in range(row.shape[0]):
        block[(slot + component) * LANES + lane] = row[component]


@inline_kernel
def copy_between(
    source_block: FloatArray, source: int, target_block: FloatArray, target: int, components: int
) -> None:
    """``components`` components of every lane from slot ``source`` of one block to slot
    ``target`` of another."""
    for i in range(components * LANES):
        target_block[target * LANES + i] = source_block[source * LANES + i]
