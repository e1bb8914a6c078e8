r"""Vehicles in lanes: the block layout that lets the compiler compute many vehicles at once.

**Layout.** A *block* is up to ``LANES`` vehicles side by side in one flat float64 buffer,
component-major: component c of lane ℓ at ``block[c * LANES + ℓ]``. A kernel over a block
runs each equation in a loop ``for lane in range(lanes)`` over a straight-line body, and LLVM
turns that loop into vector instructions, eight vehicles to an AVX-512 register (four with
AVX2). A batch of B vehicles is ⌈B / LANES⌉ blocks; one vehicle is a block of one lane, which
runs the same loop's scalar remainder: the same source, so the same equation for both.

What the compiler needs for that, measured with numba 0.60+ on this project's AVX-512 VM
(an RK4 step of the quadrotor, one thread, 2026-12-25):

- **A constant lane stride.** In one buffer at ``slot * LANES + lane`` the distance between
  any two components is a known multiple of LANES, so the loop needs no check that its loads
  and stores overlap. (A 2-D array's strides are run-time values in numba: the loop stays
  scalar.)
- **LANES = 16.** LLVM does not vectorize a loop of a known trip count under 16 that would need
  run-time checks (its tiny-trip-count threshold): blocks of 8 ran the step in 141 ns a
  vehicle, scalar, as fast as the row-per-vehicle code (139 ns); blocks of 16 in 33 ns.
- **No libm.** Without a vector math library a call to ``math.sin`` keeps the loop scalar, so
  :func:`sincos` is a polynomial in plain arithmetic.
- **Selects, not branches.** A data-dependent ``if`` around a store makes the vector loop
  mask its memory accesses; ``a if condition else b`` on values already computed is a select.

**sin and cos** (:func:`sincos`): Cody-Waite reduction r = x − q·π/2 with q = round(2x/π) and
π/2 split in three parts (fdlibm's; the first two have 33 significant bits, so q·part is exact
for |q| < 2²⁰ and the subtractions lose nothing), then fdlibm's minimax polynomials for sin
and cos on |r| ≤ π/4 (error below one ulp there); the quadrant q mod 4 picks the pair and
the signs, computed in floating point (an int64 ``q & 3`` has no AVX2 vector form, and keeps
the loop scalar). Against numpy on angles in ±30 rad: at most 1 ulp (sin) and 2 ulp (cos)
(``tests/unit/test_core_lanes.py``). It relies on IEEE arithmetic (``core._jit``):
reassociation would fold the split constants of the reduction back into one and lose the
bits they keep.

**atan** (:func:`atan`): fdlibm's. |x| is reduced by atan x = atan c + atan((x − c)/(1 + c·x))
to |t| ≤ 7/16 about one of c = 0, 1/2, 1, 3/2, ∞ (the last: atan x = π/2 + atan(−1/x)),
chosen by selects on |x|; every lane computes the one quotient its interval needs, then
fdlibm's odd polynomial of degree 23 on t, and adds atan c split in a high and a low part.
Against numpy on ±20: at most 1 ulp (``tests/unit/test_core_lanes.py``).

Must not import: anything of the project outside ``firmware_sim.core``.
"""

import math

import numpy as np

from firmware_sim.core._jit import inline_kernel, kernel
from firmware_sim.core.arrays import FloatArray

LANES = 16
"""Vehicles per block (module docstring: why 16)."""

_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00
"""π/2, its first 33 bits."""
_PIO2_2 = 6.07710050630396597660e-11
"""π/2 − _PIO2_1, its first 33 bits."""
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


@kernel
def sincos(angle: float) -> tuple[float, float]:
    """(sin angle, cos angle), in arithmetic the lane loops vectorize (module docstring)."""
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


_ATAN_HIGH = (
    4.63647609000806093515e-01,
    7.85398163397448278999e-01,
    9.82793723247329054082e-01,
    1.57079632679489655800e00,
)
"""atan(1/2), atan(1), atan(3/2), atan(∞), their high parts (fdlibm's atanhi)."""
_ATAN_LOW = (
    2.26987774529616870924e-17,
    3.06161699786838301793e-17,
    1.39033110312309984516e-17,
    6.12323399573676603587e-17,
)
"""The rest of each (fdlibm's atanlo)."""
_AT = (
    3.33333333333329318027e-01,
    -1.99999999998764832476e-01,
    1.42857142725034663711e-01,
    -1.11111104054623557880e-01,
    9.09088713343650656196e-02,
    -7.69187620504482999495e-02,
    6.66107313738753120669e-02,
    -5.83357013379057348645e-02,
    4.97687799461593236017e-02,
    -3.65315727442169155270e-02,
    1.62858201153657823623e-02,
)


@inline_kernel
def atan(x: float) -> float:
    """atan x, in arithmetic the lane loops vectorize (module docstring)."""
    magnitude = abs(x)
    above_half = magnitude >= 0.4375
    above_one = magnitude >= 0.6875
    above_one_half = magnitude >= 1.1875
    above_far = magnitude >= 2.4375
    numerator = magnitude
    denominator = 1.0
    numerator = 2.0 * magnitude - 1.0 if above_half else numerator
    denominator = 2.0 + magnitude if above_half else denominator
    numerator = magnitude - 1.0 if above_one else numerator
    denominator = magnitude + 1.0 if above_one else denominator
    numerator = magnitude - 1.5 if above_one_half else numerator
    denominator = 1.0 + 1.5 * magnitude if above_one_half else denominator
    numerator = -1.0 if above_far else numerator
    denominator = magnitude if above_far else denominator
    t = numerator / denominator
    high = 0.0
    low = 0.0
    high = _ATAN_HIGH[0] if above_half else high
    low = _ATAN_LOW[0] if above_half else low
    high = _ATAN_HIGH[1] if above_one else high
    low = _ATAN_LOW[1] if above_one else low
    high = _ATAN_HIGH[2] if above_one_half else high
    low = _ATAN_LOW[2] if above_one_half else low
    high = _ATAN_HIGH[3] if above_far else high
    low = _ATAN_LOW[3] if above_far else low
    z = t * t
    w = z * z
    odd = z * (_AT[0] + w * (_AT[2] + w * (_AT[4] + w * (_AT[6] + w * (_AT[8] + w * _AT[10])))))
    even = w * (_AT[1] + w * (_AT[3] + w * (_AT[5] + w * (_AT[7] + w * _AT[9]))))
    result = high - ((t * (odd + even) - low) - t) if above_half else t - t * (odd + even)
    return math.copysign(result, x)


@inline_kernel
def to_lane(row: FloatArray, block: FloatArray, slot: int, lane: int) -> None:
    """Components ``slot``… of lane ``lane`` of ``block`` := ``row`` (n,)."""
    for component in range(row.shape[0]):
        block[(slot + component) * LANES + lane] = row[component]


@inline_kernel
def from_lane(block: FloatArray, slot: int, lane: int, row: FloatArray) -> None:
    """``row`` (n,) := components ``slot``… of lane ``lane`` of ``block``."""
    for component in range(row.shape[0]):
        row[component] = block[(slot + component) * LANES + lane]
