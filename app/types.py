"""The array aliases every numerical module annotates with (one definition, imported everywhere)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: Float arrays: quaternions, vectors, angles, times in s (the shape is in each docstring).
Array = NDArray[np.float64]
#: Masks (which samples are valid, received, updated).
BoolArray = NDArray[np.bool_]
#: Counters and µs clocks (int64).
IntArray = NDArray[np.int64]

__all__ = ["Array", "BoolArray", "IntArray"]
