"""Weighted voxel sums: a point map that keeps, per voxel, the weighted sum of its points.

A voxel's point is the weighted mean of every observation that fell into it, and merging two grids
adds their sums, so a map grown frame by frame stays the weighted mean of all its observations
(re-downsampling a map from its own means would weigh the newest frame as much as all earlier ones
together). Used by :mod:`pipeline.mapping.refine`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.geometry.transforms import apply
from pipeline.types import FloatArray

__all__ = ["WeightedVoxels", "voxel_keys"]

_KEY_BITS = 21  # per axis: 2^21 voxels of 5 cm = 105 km
_KEY_OFFSET = 1 << (_KEY_BITS - 1)


@dataclass(frozen=True, eq=False)
class WeightedVoxels:
    """Weighted voxel sums.

    Attributes
    ----------
    keys : ndarray of shape (K,), int64
        Sorted voxel keys (:func:`voxel_keys`), one per voxel.
    sums : ndarray of shape (K, 3), float64
        Sum of ``weight * point`` over the voxel's observations, metres.
    weights : ndarray of shape (K,), float64
        Summed weights (> 0).
    counts : ndarray of shape (K,), float64
        Number of points that fell into the voxel.
    """

    keys: npt.NDArray[np.int64]
    sums: FloatArray
    weights: FloatArray
    counts: FloatArray

    @property
    def means(self) -> FloatArray:
        """Weighted mean point of each voxel, (K, 3), metres."""
        return self.sums / self.weights[:, None]

    @staticmethod
    def binned(
        keys: npt.NDArray[np.int64], sums: FloatArray, weights: FloatArray, counts: FloatArray
    ) -> WeightedVoxels:
        """Rows with equal keys summed."""
        uniq, inverse = np.unique(keys, return_inverse=True)
        table = np.column_stack([sums, weights, counts])
        out: FloatArray = np.stack(
            [np.bincount(inverse, weights=table[:, c], minlength=len(uniq)) for c in range(5)],
            axis=1,
        ).astype(np.float64)
        return WeightedVoxels(uniq, out[:, :3], out[:, 3], out[:, 4])

    @staticmethod
    def of(
        points: FloatArray, weights: FloatArray, counts: FloatArray, voxel_m: float
    ) -> WeightedVoxels:
        """Weighted points binned into ``voxel_m`` voxels."""
        return WeightedVoxels.binned(
            voxel_keys(points, voxel_m), points * weights[:, None], weights, counts
        )

    def transformed(self, pose: FloatArray, voxel_m: float) -> WeightedVoxels:
        """The voxel means moved by ``pose`` and binned again (in the world grid)."""
        return WeightedVoxels.of(
            np.asarray(apply(pose, self.means), dtype=np.float64),
            self.weights,
            self.counts,
            voxel_m,
        )

    def merged(self, other: WeightedVoxels) -> WeightedVoxels:
        """Both grids' observations together (same voxel edge)."""
        return WeightedVoxels.binned(
            np.concatenate([self.keys, other.keys]),
            np.concatenate([self.sums, other.sums]),
            np.concatenate([self.weights, other.weights]),
            np.concatenate([self.counts, other.counts]),
        )

    def selected(self, mask: npt.NDArray[np.bool_]) -> WeightedVoxels:
        """The voxels where ``mask`` (K,) is true."""
        return WeightedVoxels(
            self.keys[mask], self.sums[mask], self.weights[mask], self.counts[mask]
        )


def voxel_keys(points: FloatArray, voxel_m: float) -> npt.NDArray[np.int64]:
    """One int64 key per point of ``points`` (N, 3), metres, for cubic voxels of edge ``voxel_m``.

    Raises ValueError for points beyond 2^20 voxels from the origin.
    """
    ijk = np.floor(points / voxel_m).astype(np.int64) + _KEY_OFFSET
    if np.any(ijk < 0) or np.any(ijk >= (1 << _KEY_BITS)):
        raise ValueError("points lie outside the +-2^20 voxel range of the map; re-centre them")
    return (ijk[:, 0] << (2 * _KEY_BITS)) | (ijk[:, 1] << _KEY_BITS) | ijk[:, 2]
