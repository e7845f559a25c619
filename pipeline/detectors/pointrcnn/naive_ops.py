"""Naive references of :mod:`pipeline.detectors.pointrcnn.ops` (tests and benchmarks only).

Python loops over clouds, centres and query points, with numpy doing the arithmetic of one row:
the straightforward way to write the operations, and the definition the vectorized versions are
checked against (``tests/test_pointnet_ops.py``) and timed against
(``benchmarks/pointnet_ops.py``). Squared distances are formed as ``dx * dx + dy * dy + dz * dz``
in the input's dtype, as in :mod:`~pipeline.detectors.pointrcnn.ops`, so the indices agree exactly.
The detector never calls these.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["ball_query_naive", "farthest_point_sample_naive", "three_nn_naive"]


def _d2(points: npt.NDArray[np.floating], centre: npt.NDArray[np.floating]) -> npt.NDArray:
    d0 = points[:, 0] - centre[0]
    d1 = points[:, 1] - centre[1]
    d2 = points[:, 2] - centre[2]
    return d0 * d0 + d1 * d1 + d2 * d2


def farthest_point_sample_naive(xyz: npt.NDArray[np.floating], n_samples: int) -> npt.NDArray:
    """(B, N, 3) -> (B, n_samples) int64; first pick 0, lowest index among ties."""
    batch, n_points, _ = xyz.shape
    out = np.zeros((batch, n_samples), dtype=np.int64)
    for b in range(batch):
        nearest = np.full(n_points, np.inf, dtype=xyz.dtype)
        last = 0
        for i in range(1, n_samples):
            nearest = np.minimum(nearest, _d2(xyz[b], xyz[b, last]))
            last = int(np.argmax(nearest))
            out[b, i] = last
    return out


def ball_query_naive(
    xyz: npt.NDArray[np.floating],
    centres: npt.NDArray[np.floating],
    radius_m: float,
    n_neighbours: int,
) -> tuple[npt.NDArray, npt.NDArray]:
    """(B, N, 3), (B, M, 3) -> idx (B, M, k), count (B, M); same padding rule as ``ops``."""
    batch, n_centres, _ = centres.shape
    idx = np.zeros((batch, n_centres, n_neighbours), dtype=np.int64)
    count = np.zeros((batch, n_centres), dtype=np.int64)
    r2 = float(radius_m) ** 2
    for b in range(batch):
        for m in range(n_centres):
            inside = np.flatnonzero(_d2(xyz[b], centres[b, m]) <= r2)[:n_neighbours]
            count[b, m] = len(inside)
            if len(inside):
                idx[b, m] = inside[np.arange(n_neighbours) % len(inside)]
    return idx, count


def three_nn_naive(
    unknown: npt.NDArray[np.floating], known: npt.NDArray[np.floating]
) -> tuple[npt.NDArray, npt.NDArray]:
    """(B, N, 3), (B, M, 3) -> squared distances (B, N, 3) increasing, indices (B, N, 3)."""
    batch, n_unknown, _ = unknown.shape
    d_out = np.zeros((batch, n_unknown, 3), dtype=unknown.dtype)
    i_out = np.zeros((batch, n_unknown, 3), dtype=np.int64)
    for b in range(batch):
        for n in range(n_unknown):
            d2 = _d2(known[b], unknown[b, n])
            best = np.argsort(d2, kind="stable")[:3]
            d_out[b, n] = d2[best]
            i_out[b, n] = best
    return d_out, i_out
