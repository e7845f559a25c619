"""Ground plane by RANSAC (the paper's step: 1000 iterations, 0.5 m threshold).

The best candidate is found exactly (the first with the most sample points within the threshold),
but without testing every point against every candidate: bounds from boxes of points skip most
tests (see :func:`_best_candidate`). The refits are total least squares from the inliers' moments,
one pass over the map each.
"""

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

    best = _best_candidate(sample, normals, offsets, np.flatnonzero(valid), cfg.distance_m)
    normal, offset = normals[best], float(offsets[best] - normals[best] @ centre)
    for _ in range(cfg.refine_steps):
        normal, offset = _refit(pts, normal, offset, cfg.distance_m, centre)
    ground = _slab_mask(pts, normal, offset, cfg.distance_m)
    return GroundPlane(normal=normal, offset=offset, ground=ground)


#: Points per chunk of the passes over the whole map (in cache).
_CHUNK = 1 << 16
_REFIT_CHUNK = 1 << 14
#: Below this many point-candidate tests the plain count is as fast as the boxes.
_DENSE_LIMIT = 10_000_000
#: Candidates counted exactly at a time.
_EXACT_BLOCK = 16
#: Sides of the finest boxes, in units of the slab half-width, and the number of levels (each
#: level's boxes are twice the next one's along every axis).
_FINEST_BOX = (1.0, 1.0, 0.0625)
_BOX_LEVELS = 3


def _slab_mask(
    points: npt.NDArray[np.float64], normal: npt.NDArray[np.float64], offset: float, distance: float
) -> npt.NDArray[np.bool_]:
    """``|points @ normal + offset| <= distance``, chunk by chunk (in cache)."""
    out = np.empty(len(points), dtype=bool)
    for start in range(0, len(points), _CHUNK):
        h = points[start : start + _CHUNK] @ normal
        h += offset
        np.abs(h, out=h)
        np.less_equal(h, distance, out=out[start : start + _CHUNK])
    return out


def _refit(
    points: npt.NDArray[np.float64],
    normal: npt.NDArray[np.float64],
    offset: float,
    distance: float,
    origin: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], float]:
    """Total-least-squares plane through the points within ``distance`` of the plane.

    One pass, chunk by chunk: the inliers' first and second moments about ``origin`` (near the
    points, so that they do not cancel); the normal is the least eigenvector of their scatter
    matrix (the last right singular vector of the centred inliers), oriented like ``normal``.
    """
    n, total, scatter = 0, np.zeros(3), np.zeros((3, 3))
    for start in range(0, len(points), _REFIT_CHUNK):
        chunk = points[start : start + _REFIT_CHUNK]
        h = chunk @ normal
        h += offset
        np.abs(h, out=h)
        weight = (h <= distance).astype(np.float64)
        part = np.ascontiguousarray((chunk - origin).T)  # (3, m): rows for BLAS
        weighted = part * weight
        n += int(weight.sum())
        total += weighted.sum(axis=1)
        scatter += weighted @ part.T
    if n < 3:
        raise ValueError("fewer than 3 points within the slab to refit the plane")
    mean = total / n
    scatter -= n * np.outer(mean, mean)
    _, vectors = np.linalg.eigh(scatter)
    refit = vectors[:, 0]
    if refit @ normal < 0:
        refit = -refit
    return refit, float(-refit @ (mean + origin))


def _best_candidate(
    sample: npt.NDArray[np.float64],
    normals: npt.NDArray[np.float64],
    offsets: npt.NDArray[np.float64],
    candidates: npt.NDArray[np.int64],
    distance: float,
) -> int:
    """The first of ``candidates`` with the most ``sample`` points within ``distance``.

    Exact, without testing every point against every candidate. The sample is binned into boxes:
    a box wholly within a candidate's slab adds all its points to the count, one wholly outside
    none, and only the points of the boxes the slab cuts are tested one by one. The box counts
    bound each candidate's count from below and above; the best bound is counted exactly, and the
    candidates whose upper bound falls short of the best count so far are dropped. Finer boxes
    (tighter bounds) then sort out the candidates left, until they are all counted or dropped.
    Small problems are simply counted point by point.
    """
    if len(sample) * len(candidates) <= _DENSE_LIMIT:
        return _best_candidate_dense(sample, normals, offsets, candidates, distance)
    normals, offsets = normals[candidates], offsets[candidates]
    alive = np.arange(len(candidates))
    best_count, best = -1, -1
    levels = _box_levels(sample, distance)
    for level, boxes in enumerate(levels):
        _, cut, lower, upper = boxes.classify(normals[alive], offsets[alive], distance)
        final = level == len(levels) - 1
        if final:  # count the rest, best upper bound first, while any can still win
            order = np.argsort(-upper, kind="stable")
            order = order[upper[order] >= max(best_count, int(lower.max()))]
            block = _EXACT_BLOCK
        else:  # count the best lower bound: a good count, to drop candidates by
            order, block = np.argsort(-lower, kind="stable")[:1], 1
        counted = []
        for start in range(0, len(order), block):
            chunk = order[start : start + block]
            chunk = chunk[upper[chunk] >= best_count]
            if chunk.size == 0:
                break
            counts = lower[chunk] + boxes.count_cut(
                cut[:, chunk], normals[alive[chunk]], offsets[alive[chunk]], distance
            )
            counted.append(chunk)
            for k in np.flatnonzero(counts >= best_count):
                count, cand = int(counts[k]), int(alive[chunk[k]])
                if count > best_count or (count == best_count and cand < best):
                    best_count, best = count, cand
        keep = upper >= best_count
        if counted:
            keep[np.concatenate(counted)] = False
        alive = alive[keep]
        if alive.size == 0:
            break
    return int(candidates[best])


def _best_candidate_dense(
    sample: npt.NDArray[np.float64],
    normals: npt.NDArray[np.float64],
    offsets: npt.NDArray[np.float64],
    candidates: npt.NDArray[np.int64],
    distance: float,
) -> int:
    best_count, best = -1, -1
    block = max(1, 20_000_000 // max(len(sample), 1))
    for start in range(0, len(candidates), block):
        idx = candidates[start : start + block]
        dist = np.abs(sample @ normals[idx].T + offsets[idx])  # (S, B)
        counts = np.count_nonzero(dist <= distance, axis=0)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best = int(counts[k]), int(idx[k])
    return best


class _Boxes:
    """One level of boxes over the sorted sample: point ranges, counts and axis-aligned bounds."""

    def __init__(
        self,
        points: npt.NDArray[np.float64],
        sizes: npt.NDArray[np.int64],
        lo: npt.NDArray[np.float64],
        hi: npt.NDArray[np.float64],
        margin: float,
    ) -> None:
        self.points, self.sizes = points, sizes
        # Box sizes as matmul weights: float32 sums are exact below 2**24 points.
        self.weights = sizes.astype(np.float32 if len(points) < 1 << 24 else np.float64)
        self.centre32 = (0.5 * (lo + hi)).astype(np.float32)
        self.half32 = (0.5 * (hi - lo)).astype(np.float32)
        self.margin = np.float32(margin)
        self._box_of_point: npt.NDArray[np.int64] | None = None

    @property
    def box_of_point(self) -> npt.NDArray[np.int64]:
        if self._box_of_point is None:
            self._box_of_point = np.repeat(np.arange(len(self.sizes)), self.sizes)
        return self._box_of_point

    def classify(
        self, normals: npt.NDArray[np.float64], offsets: npt.NDArray[np.float64], distance: float
    ) -> tuple[
        npt.NDArray[np.bool_], npt.NDArray[np.bool_], npt.NDArray[np.int64], npt.NDArray[np.int64]
    ]:
        """(boxes, planes) masks: box wholly within ``distance`` of the plane, box cut by the slab;
        and per plane, the points of its inside boxes (a lower bound of its count) and of its
        inside and cut boxes (an upper bound).

        In float32, a few boxes at a time (in cache); the margin covers the rounding, so a box is
        only called inside (or left out) when every one of its points is, and the per-point test
        stays float64.
        """
        n_boxes, n_planes = len(self.sizes), len(normals)
        inside = np.empty((n_boxes, n_planes), dtype=bool)
        cut = np.empty((n_boxes, n_planes), dtype=bool)
        normals32 = np.ascontiguousarray(normals.T, dtype=np.float32)
        abs_normals32 = np.abs(normals32)
        offsets32 = offsets.astype(np.float32)
        rows = max(1, (1 << 16) // max(n_planes, 1))
        d = np.float32(distance)
        lower = np.zeros(n_planes, dtype=self.weights.dtype)
        reach = np.zeros(n_planes, dtype=self.weights.dtype)
        for start in range(0, n_boxes, rows):
            stop = min(start + rows, n_boxes)
            mid = self.centre32[start:stop] @ normals32
            mid += offsets32
            np.abs(mid, out=mid)
            rad = self.half32[start:stop] @ abs_normals32
            rad += self.margin
            far = mid - rad  # nearest distance of the box from the plane
            mid += rad  # farthest
            box_in, box_reach = inside[start:stop], cut[start:stop]
            np.less_equal(mid, d, out=box_in)
            np.less_equal(far, d, out=box_reach)
            weights = self.weights[start:stop]
            lower += weights @ box_in
            reach += weights @ box_reach
        cut ^= inside  # inside boxes are within reach too
        return inside, cut, np.rint(lower).astype(np.int64), np.rint(reach).astype(np.int64)

    def count_cut(
        self,
        cut: npt.NDArray[np.bool_],
        normals: npt.NDArray[np.float64],
        offsets: npt.NDArray[np.float64],
        distance: float,
    ) -> npt.NDArray[np.int64]:
        """Per plane, the points of its cut boxes within ``distance`` (the per-point test)."""
        tested = np.flatnonzero(np.any(cut, axis=1)[self.box_of_point])
        near = np.abs(self.points[tested] @ normals.T + offsets) <= distance
        near &= cut[self.box_of_point[tested]]
        return np.count_nonzero(near, axis=0)


def _box_levels(sample: npt.NDArray[np.float64], distance: float) -> list[_Boxes]:
    """The sample sorted once so that the boxes of every level are runs of it.

    Each level halves the boxes of the one before along every axis, so a point's key is its
    coarsest box followed by one octant bit triple per finer level.
    """
    fine = np.floor((sample - sample.min(axis=0)) / (distance * np.asarray(_FINEST_BOX)))
    fine = fine.astype(np.int64)
    shift = _BOX_LEVELS - 1
    coarse = fine >> shift
    dims = coarse.max(axis=0) + 1
    key = (coarse[:, 0] * dims[1] + coarse[:, 1]) * dims[2] + coarse[:, 2]
    for bit in range(shift - 1, -1, -1):
        octant = (fine >> bit) & 1
        key = (key << 3) | (octant[:, 0] << 2) | (octant[:, 1] << 1) | octant[:, 2]
    order = np.argsort(key)  # any order within a box will do
    key, points = key[order], sample[order]
    # Far above the float32 rounding of the box bounds and products (the sample is centred, so
    # its extent sets the scale), so the classification is rigorous.
    margin = 1e-5 * (1.0 + 3.0 * float(np.abs(sample).max()))
    # The finest boxes from the points, each coarser level from the boxes of the next one.
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    sizes = np.diff(np.r_[starts, len(key)])
    box_key = key[starts]
    lo = np.minimum.reduceat(points, starts, axis=0)
    hi = np.maximum.reduceat(points, starts, axis=0)
    levels = [_Boxes(points, sizes, lo, hi, margin)]
    for _ in range(shift):
        box_key >>= 3
        first = np.flatnonzero(np.r_[True, box_key[1:] != box_key[:-1]])
        box_key, sizes = box_key[first], np.add.reduceat(sizes, first)
        lo, hi = np.minimum.reduceat(lo, first, axis=0), np.maximum.reduceat(hi, first, axis=0)
        levels.append(_Boxes(points, sizes, lo, hi, margin))
    return levels[::-1]
