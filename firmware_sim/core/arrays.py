"""Array type aliases shared by the core.

Must not import: anything of the project.
"""

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
"""float64 array; shapes are given where it is used."""

IntArray = npt.NDArray[np.int64]
"""int64 array."""

BoolArray = npt.NDArray[np.bool_]
"""bool array."""
