"""Types shared across the pipeline (and the layers above it): progress callbacks, array aliases.

Import them from here instead of redefining them::

    from pipeline.types import FloatArray, ProgressCallback

The aliases only name an array's dtype; shapes are documented where an array is used.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

__all__ = [
    "BoolArray",
    "Float32Array",
    "FloatArray",
    "FloatingArray",
    "IndexArray",
    "Int32Array",
    "IntArray",
    "ProgressCallback",
    "UInt8Array",
]

ProgressCallback: TypeAlias = Callable[[int, int], None]
"""``on_progress(done, total)``: ``done`` of ``total`` units of work (frames, batches) finished."""

FloatArray: TypeAlias = npt.NDArray[np.float64]
"""float64 array (metres, seconds, transforms unless a docstring says otherwise)."""
Float32Array: TypeAlias = npt.NDArray[np.float32]
"""float32 array (stored point clouds)."""
FloatingArray: TypeAlias = npt.NDArray[np.floating[Any]]
"""Array of any floating dtype."""
IntArray: TypeAlias = npt.NDArray[np.int64]
"""int64 array (voxel keys, point indices into a map)."""
Int32Array: TypeAlias = npt.NDArray[np.int32]
"""int32 array (per-point labels and instance ids)."""
IndexArray: TypeAlias = npt.NDArray[np.intp]
"""Array of the platform's index type (``np.flatnonzero``, ``np.argsort``)."""
BoolArray: TypeAlias = npt.NDArray[np.bool_]
"""Boolean mask."""
UInt8Array: TypeAlias = npt.NDArray[np.uint8]
"""uint8 array (RGB colours, semantic classes)."""
