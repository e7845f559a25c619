"""Ground plane by RANSAC (the paper's step: 1000 iterations, 0.5 m threshold)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class RansacConfig:
    """Parameters of :func:`ransac_ground`.

    Parameters
    ----------
    distance_m : float, default=0.5
        Points within this distance of the plane are ground (the paper's 0.5 m).
    iterations : int, default=1000
        Candidate planes (the paper's 1000).
    max_tilt_deg : float or None, default=30.0
        Candidates whose normal is farther than this from +z are skipped (the world is z up, and a
        wall of trunks must not win). None accepts any plane, as Open3D's ``segment_plane`` does.
    score_sample : int, default=200000
        Candidates are scored on a fixed random subset of this many points; the final inliers use
        every point. Ties in the subset are negligible at this size.
    refine_steps : int, default=2
        Least-squares refits of the best plane to its inliers (0: the raw RANSAC plane, as Open3D
        returns it). With a 0.5 m slab any plane inside the slab scores the same; refitting centres
        it on the ground instead of tilting it into the trunk bases.
    seed : int, default=0
    """

    distance_m: float = 0.5
    iterations: int = 1000
    max_tilt_deg: float | None = 30.0
    score_sample: int = 200_000
    refine_steps: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if not math.isfinite(self.distance_m) or self.distance_m <= 0:
            raise ValueError(f"distance_m must be > 0, got {self.distance_m}")
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if self.max_tilt_deg is not None and not 0 < self.max_tilt_deg <= 90:
            raise ValueError(f"max_tilt_deg must be in (0, 90], got {self.max_tilt_deg}")
        if self.refine_steps < 0:
            raise ValueError(f"refine_steps must be >= 0, got {self.refine_steps}")
        if self.score_sample < 100:
            raise ValueError(f"score_sample must be >= 100, got {self.score_sample}")


@dataclass(frozen=True, eq=False)
class GroundPlane:
    """The plane ``normal . p + offset = 0`` (unit normal, pointing up) and the ground mask."""

    normal: npt.NDArray[np.float64]
    offset: float
    ground: npt.NDArray[np.bool_]

    def signed_height(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Signed distance of (N, 3) points above the plane, metres."""
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset


def ransac_ground(points: npt.ArrayLike, config: RansacConfig | None = None) -> GroundPlane:
    """Fit the ground plane of a z-up map by RANSAC and mark the points within ``distance_m``.

    Parameters
    ----------
    points : array-like of shape (N, 3)
        Finite points, metres, N >= 3.
    config : RansacConfig, optional

    Raises
    ------
    ValueError
        Fewer than 3 points, non-finite points, or no candidate plane within the tilt limit.
    """
    cfg = config or RansacConfig()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if len(pts) < 3:
        raise ValueError(f"need at least 3 points for a plane, got {len(pts)}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    rng = np.random.default_rng(cfg.seed)
    sample = (
        pts
        if len(pts) <= cfg.score_sample
        else pts[rng.choice(len(pts), cfg.score_sample, replace=False)]
    )
    centre = sample.mean(axis=0)
    sample = sample - centre

    triples = rng.integers(0, len(sample), size=(cfg.iterations, 3))
    a, b, c = sample[triples[:, 0]], sample[triples[:, 1]], sample[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    valid = norms > 1e-9
    normals[valid] /= norms[valid, None]
    normals[normals[:, 2] < 0] *= -1
    if cfg.max_tilt_deg is not None:
        valid &= normals[:, 2] >= math.cos(math.radians(cfg.max_tilt_deg))
    if not np.any(valid):
        raise ValueError("no candidate plane within the tilt limit; is the map z up?")
    offsets = -np.einsum("ij,ij->i", normals, a)

    best_count, best = -1, -1
    block = max(1, 20_000_000 // max(len(sample), 1))
    candidates = np.flatnonzero(valid)
    for start in range(0, len(candidates), block):
        idx = candidates[start : start + block]
        dist = np.abs(sample @ normals[idx].T + offsets[idx])  # (S, B)
        counts = np.count_nonzero(dist <= cfg.distance_m, axis=0)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best = int(counts[k]), int(idx[k])
    normal, offset = normals[best], float(offsets[best] - normals[best] @ centre)
    for _ in range(cfg.refine_steps):
        inliers = pts[np.abs(pts @ normal + offset) <= cfg.distance_m]
        normal, offset = _least_squares_plane(inliers, normal)
    ground = np.abs(pts @ normal + offset) <= cfg.distance_m
    return GroundPlane(normal=normal, offset=offset, ground=ground)


def _least_squares_plane(
    points: npt.NDArray[np.float64], previous: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], float]:
    """Total-least-squares plane through ``points``, normal oriented like ``previous``."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[-1]
    if normal @ previous < 0:
        normal = -normal
    return normal, float(-normal @ centre)
