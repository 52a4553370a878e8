"""Array type aliases shared by the assist package."""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[np.float64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]
IntArray: TypeAlias = npt.NDArray[np.int8]
ArrayLike: TypeAlias = npt.ArrayLike


def as_float(x: ArrayLike) -> FloatArray:
    """Normalise a scalar or array input to a float64 ndarray (0-d for scalars)."""
    return np.asarray(x, dtype=np.float64)
