"""Trees beyond the fused map: discovery on the long-range evidence map, geometry from near views.

The fused map ends at the fusion range (4.5 m), so a tree that the camera sees at 5-15 m but never
passes closely has no cluster and no label. :func:`discover_far_trees` finds such trees on the
long-range evidence map (:mod:`pipeline.mapping.far`):

1. The map's voxels between ``band_low_m`` and ``band_low_m + n_slices * slice_m`` above the ground
   are binned into ``cell_m`` columns and ``n_slices`` height slices. A slice's evidence is its
   voxels' evidence over the voxels of a face-on surface through it (``(cell_m / voxel_m) *
   (slice_m / voxel_m)``): about the number of frames that saw a surface there, whatever the range,
   the resolution or the noise (the map's normalisation), so the rules below hold at 640 x 360 as
   at 1280 x 720.
2. A column's *trunk evidence* is its weakest slice's (a trunk fills every slice from near the
   ground to above breast height; a bush or a log leaves the upper ones empty, a crown the lower
   ones), smoothed over 3 x 3 columns. Its local maxima (within ``nms_radius_m``) with at least
   ``min_evidence_frames`` and a ``min_seen_fraction`` of the frames that had the column in view
   (inside the image, within range) are trees, strongest first; a weaker maximum within the depth
   smear (``tail_sigmas`` times the stereo noise at the stronger one's nearest range) of a
   stronger one along its viewing ray is that one's smear, not a tree.
3. Trees within ``known_clearance_m`` of a tree already known (the fused map's clusters) are left
   out: the near map measures those better.
4. Each tree is measured from its nearest observations: the voxels within ``measure_radius_m``
   weighted by their inverse-variance ``info`` (nearest views dominate). Across the viewing
   direction (from the info-weighted camera position) a trunk's visible surface spreads evenly
   over its diameter, and lateral positions are precise even far away (the noise is along the
   ray): the diameter is the width at half its maximum of the lateral profile of the voxels'
   evidence (every frame's view counts alike there; the nearest view alone may see part of a
   trunk), in ``profile_bin_m`` bins smoothed over three, around its peak, the lateral centre that
   width's middle (foliage and neighbours beside the trunk, thinner in the profile, are left out);
   along the ray the front surface lies on average ``pi r / 4`` in front of the axis, so the
   centre is the weighted median depth of the trunk's voxels plus that. Then once more on the
   voxels within the found radius plus ``2 cell_m``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from pipeline.geometry.transforms import invert
from pipeline.mapping.far import FarMap
from pipeline.types import FloatArray

__all__ = ["FarCamera", "FarConfig", "FarTree", "cylinder_hull", "discover_far_trees"]

GroundHeight = Callable[[FloatArray], FloatArray]
_PEAK_SEARCH_M = 0.15  # the trunk's lateral profile peaks within this of the evidence peak


@dataclass(frozen=True)
class FarCamera:
    """Pinhole camera of the frames (px): ``u = cx - fx y / x``, ``v = cy - fy z / x``."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int
    stereo_noise_px: float = 0.3
    stereo_baseline_m: float = 0.12

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "stereo_noise_px", "stereo_baseline_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if self.width_px < 1 or self.height_px < 1:
            raise ValueError(f"image size must be >= 1 px, got {self.width_px}x{self.height_px}")

    def sigma_m(self, range_m: float) -> float:
        """Expected stereo depth noise (m) at ``range_m``."""
        return self.stereo_noise_px * range_m**2 / (self.fx_px * self.stereo_baseline_m)


@dataclass(frozen=True)
class FarConfig:
    """Parameters of :func:`discover_far_trees` (module docstring).

    Parameters
    ----------
    cell_m : float, default=0.1
        Column edge, metres (a multiple of the map's voxel is best).
    band_low_m : float, default=0.3
        Bottom of the lowest slice above the ground, metres.
    slice_m : float, default=0.5
        Slice height, metres.
    n_slices : int, default=4
        Slices (0.3-2.3 m above the ground by default: from near the ground to above breast height).
    min_evidence_frames : float, default=2.0
        Least trunk evidence, in frames' worth of a surface.
    min_seen_fraction : float, default=0.05
        Least trunk evidence per frame that had the column in view.
    nms_radius_m : float, default=0.6
        Two trees are at least this far apart, metres.
    tail_sigmas : float, default=3.0
        Depth smear of a tree along its viewing ray, in stereo noise sigmas at its nearest range.
    tail_width_m : float, default=0.3
        Half-width of that smear across the ray, metres.
    known_clearance_m : float, default=0.5
        Trees nearer than their known neighbour's radius plus this are that neighbour, metres.
    measure_radius_m : float, default=0.4
        Voxels within this of a tree's column measure it, metres.
    max_range_m : float, default=15.0
        Columns farther than this from every camera are never in view, metres.
    profile_bin_m : float, default=0.02
        Bin of the lateral profile that measures the diameter, metres.
    """

    cell_m: float = 0.1
    band_low_m: float = 0.3
    slice_m: float = 0.5
    n_slices: int = 4
    min_evidence_frames: float = 2.0
    min_seen_fraction: float = 0.05
    nms_radius_m: float = 0.6
    tail_sigmas: float = 3.0
    tail_width_m: float = 0.3
    known_clearance_m: float = 0.5
    measure_radius_m: float = 0.4
    max_range_m: float = 15.0
    profile_bin_m: float = 0.02

    def __post_init__(self) -> None:
        for name in ("cell_m", "slice_m", "nms_radius_m", "tail_width_m", "measure_radius_m",
                     "max_range_m", "min_evidence_frames", "profile_bin_m"):  # fmt: skip
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("band_low_m", "min_seen_fraction", "tail_sigmas", "known_clearance_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if isinstance(self.n_slices, bool) or not isinstance(self.n_slices, int):
            raise ValueError(f"n_slices must be an integer, got {self.n_slices!r}")
        if self.n_slices < 1:
            raise ValueError(f"n_slices must be >= 1, got {self.n_slices}")


@dataclass(frozen=True, eq=False)
class FarTree:
    """One tree found on the long-range map (world frame, metres).

    Attributes
    ----------
    centre_xy : ndarray of shape (2,)
        Trunk centre.
    diameter_m : float
        Trunk diameter (the band's, about breast height).
    base_z_m : float
        Ground height under the centre.
    top_z_m : float
        Highest point of the tree's column seen (world z).
    nearest_m : float
        Nearest horizontal range at which it was seen.
    evidence_frames : float
        Its trunk evidence (frames' worth).
    seen_fraction : float
        Evidence per frame that had it in view.
    point_count : int
        Points of the map's voxels that measured it.
    """

    centre_xy: FloatArray
    diameter_m: float
    base_z_m: float
    top_z_m: float
    nearest_m: float
    evidence_frames: float
    seen_fraction: float
    point_count: int


def cylinder_hull(
    centre_xy: npt.ArrayLike, diameter_m: float, base_z_m: float, top_z_m: float, n: int = 16
) -> FloatArray:
    """Points on an upright cylinder's two rims, shape (2 n, 3): the camera-frame axis-aligned box
    of them is ``diameter_m`` wide in x and y for any camera yaw (the circle's extent), from
    ``base_z_m`` to ``top_z_m`` high."""
    c = np.asarray(centre_xy, dtype=np.float64).reshape(2)
    if not (math.isfinite(diameter_m) and diameter_m > 0 and top_z_m > base_z_m):
        raise ValueError(f"need diameter_m > 0 and top_z_m > base_z_m, got {diameter_m}, "
                         f"{base_z_m}, {top_z_m}")  # fmt: skip
    angle = 2 * np.pi * np.arange(n) / n
    rim = c + diameter_m / 2 * np.column_stack([np.cos(angle), np.sin(angle)])
    return np.vstack([np.column_stack([rim, np.full(n, base_z_m)]),
                      np.column_stack([rim, np.full(n, top_z_m)])])  # fmt: skip


@dataclass(frozen=True, eq=False)
class _Grid:
    origin: FloatArray  # (2,) corner of column (0, 0)
    shape: tuple[int, int]
    cell_m: float

    def centres(self) -> FloatArray:
        i, j = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        return self.origin + (np.stack([i, j], axis=-1) + 0.5) * self.cell_m

    def index(self, xy: FloatArray) -> npt.NDArray[np.int64]:
        return np.floor((xy - self.origin) / self.cell_m).astype(np.int64)


def _in_view(grid: _Grid, z_mid: FloatArray, poses: FloatArray, camera: FarCamera,
             max_range_m: float) -> FloatArray:  # fmt: skip
    """Frames that had each column's mid-band point inside the image and within range."""
    centres = grid.centres().reshape(-1, 2)
    world = np.column_stack([centres, z_mid.reshape(-1), np.ones(len(centres))])
    count = np.zeros(len(centres))
    for pose in poses:
        local = world @ invert(pose).T
        x = local[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = camera.cx_px - camera.fx_px * local[:, 1] / x
            v = camera.cy_px - camera.fy_px * local[:, 2] / x
        ok = (x > 0.1) & (np.hypot(x, local[:, 1]) <= max_range_m)
        ok &= (u >= 0) & (u < camera.width_px) & (v >= 0) & (v < camera.height_px)
        count += ok
    return count.reshape(grid.shape)


def _peaks(trunk: FloatArray, seen: FloatArray, grid: _Grid, config: FarConfig) -> FloatArray:
    """Candidate tree columns (x, y), strongest first, and their evidence and seen fraction."""
    smooth = ndimage.uniform_filter(trunk, 3, mode="constant")
    size = max(3, 2 * round(config.nms_radius_m / grid.cell_m) + 1)
    is_max = smooth == ndimage.maximum_filter(smooth, size, mode="constant")
    fraction = np.divide(smooth, seen, out=np.zeros_like(smooth), where=seen > 0)
    keep = is_max & (smooth >= config.min_evidence_frames) & (fraction >= config.min_seen_fraction)
    ij = np.argwhere(keep)
    order = np.argsort(-smooth[keep], kind="stable")
    ij = ij[order]
    xy = grid.origin + (ij + 0.5) * grid.cell_m
    return np.column_stack([xy, smooth[ij[:, 0], ij[:, 1]], fraction[ij[:, 0], ij[:, 1]]])


def _measure(
    far: FarMap, near: npt.NDArray[np.intp], peak_xy: FloatArray, bin_m: float
) -> tuple[FloatArray, float, FloatArray, float] | None:
    """Centre, diameter, viewing camera and nearest range of one tree from its voxels."""
    pts, info = far.points[near], far.info[near]
    if len(pts) < 3 or info.sum() <= 0:
        return None
    camera = np.average(far.camera_xy[near], axis=0, weights=info)
    ray = peak_xy - camera
    if np.hypot(*ray) < 1e-6:
        return None
    u = ray / np.hypot(*ray)
    side = np.array([-u[1], u[0]])
    rel = pts[:, :2] - peak_xy
    lateral, depth = rel @ side, rel @ u
    reach = max(float(np.abs(lateral).max()), bin_m)
    edges = np.arange(-reach, reach + 2 * bin_m, bin_m) - bin_m / 2
    profile = np.convolve(np.histogram(lateral, bins=edges, weights=far.evidence[near])[0], np.ones(3) / 3,
                          mode="same")  # fmt: skip
    middle = int(np.searchsorted(edges, 0.0)) - 1
    span = max(1, round(_PEAK_SEARCH_M / bin_m))
    lo_i = max(0, middle - span)
    peak = lo_i + int(np.argmax(profile[lo_i : middle + span + 1]))
    left = right = peak
    while left > 0 and profile[left - 1] >= profile[peak] / 2:
        left -= 1
    while right < len(profile) - 1 and profile[right + 1] >= profile[peak] / 2:
        right += 1
    a, b = float(edges[left]), float(edges[right + 1])
    diameter = max(b - a, far.voxel_m)
    inside = (lateral >= a) & (lateral <= b)
    order = np.argsort(depth[inside])
    cum = np.cumsum(info[inside][order]) / info[inside].sum()
    front = float(depth[inside][order][min(np.searchsorted(cum, 0.5), len(cum) - 1)])
    centre = peak_xy + side * (a + b) / 2 + u * (front + math.pi * diameter / 8)
    return centre, diameter, camera, float(far.nearest_m[near].min())


def _is_tail(xy: FloatArray, kept: list[tuple[FloatArray, FloatArray, float]],
             camera: FarCamera, config: FarConfig) -> bool:  # fmt: skip
    """True when ``xy`` lies in the depth smear of a stronger tree along its viewing ray."""
    for centre, cam, nearest in kept:
        ray = centre - cam
        length = float(np.hypot(*ray))
        u = ray / length
        rel = xy - centre
        along, across = float(rel @ u), abs(float(rel @ np.array([-u[1], u[0]])))
        if across <= config.tail_width_m and abs(along) <= config.tail_sigmas * camera.sigma_m(
            nearest
        ):
            return True
    return False


def discover_far_trees(
    far: FarMap,
    ground_height: GroundHeight,
    poses: npt.ArrayLike,
    camera: FarCamera,
    *,
    known_xy: npt.ArrayLike | None = None,
    known_radius_m: npt.ArrayLike | None = None,
    config: FarConfig | None = None,
) -> tuple[FarTree, ...]:
    """The trees of the long-range map that are not known yet (module docstring).

    Parameters
    ----------
    far : FarMap
        The long-range evidence map (:func:`pipeline.mapping.far.far_map`).
    ground_height : callable
        Ground height (M,) at (M, 2) world positions, metres.
    poses : array-like of shape (K, 4, 4)
        ``T_world_camera`` of the frames that made the map (for the in-view counts).
    camera : FarCamera
    known_xy : array-like of shape (J, 2), optional
        Trunk centres of the trees already known (the fused map's clusters), metres.
    known_radius_m : array-like of shape (J,), optional
        Their radii, metres (default 0).
    config : FarConfig, default=FarConfig()

    Returns
    -------
    tuple of FarTree
        Strongest evidence first.
    """
    cfg = config or FarConfig()
    pose_arr = np.asarray(poses, dtype=np.float64)
    if pose_arr.ndim != 3 or pose_arr.shape[1:] != (4, 4):
        raise ValueError(f"poses must have shape (K, 4, 4), got {pose_arr.shape}")
    known = np.zeros((0, 2)) if known_xy is None else np.asarray(known_xy, dtype=np.float64)
    known = known.reshape(-1, 2)
    radius = (np.zeros(len(known)) if known_radius_m is None
              else np.asarray(known_radius_m, dtype=np.float64).reshape(-1))  # fmt: skip
    if len(radius) != len(known):
        raise ValueError(f"need one known radius per known tree, got {len(radius)}, {len(known)}")
    if len(far.points) == 0:
        return ()
    pts = far.points
    height = pts[:, 2] - np.asarray(ground_height(pts[:, :2]), dtype=np.float64)
    top = cfg.band_low_m + cfg.n_slices * cfg.slice_m
    band = np.flatnonzero((height >= cfg.band_low_m) & (height < top))
    if len(band) == 0:
        return ()
    lo = pts[band, :2].min(axis=0) - 2 * cfg.cell_m
    hi = pts[band, :2].max(axis=0) + 2 * cfg.cell_m
    shape = tuple(int(v) for v in np.ceil((hi - lo) / cfg.cell_m))
    grid = _Grid(lo, (shape[0], shape[1]), cfg.cell_m)
    ij = grid.index(pts[band, :2])
    slice_of = np.minimum(((height[band] - cfg.band_low_m) // cfg.slice_m).astype(np.int64),
                          cfg.n_slices - 1)  # fmt: skip
    evidence = np.zeros((*grid.shape, cfg.n_slices))
    np.add.at(evidence, (ij[:, 0], ij[:, 1], slice_of), far.evidence[band])
    evidence /= (cfg.cell_m / far.voxel_m) * (cfg.slice_m / far.voxel_m)
    trunk = evidence.min(axis=2)
    mid = (
        ground_height(grid.centres().reshape(-1, 2))
        + cfg.band_low_m
        + cfg.n_slices * cfg.slice_m / 2
    )
    seen = _in_view(grid, np.asarray(mid), pose_arr, camera, cfg.max_range_m)
    above = np.flatnonzero(height >= cfg.band_low_m)
    above_ij = grid.index(pts[above, :2])
    inside = np.all((above_ij >= 0) & (above_ij < np.array(grid.shape)), axis=1)
    above, above_ij = above[inside], above_ij[inside]
    flat = above_ij[:, 0] * grid.shape[1] + above_ij[:, 1]
    order = np.argsort(flat, kind="stable")
    flat_keys = flat[order]
    kept: list[tuple[FloatArray, FloatArray, float]] = []
    out: list[FarTree] = []
    reach = math.ceil(cfg.measure_radius_m / cfg.cell_m)
    for x, y, strength, fraction in _peaks(trunk, seen, grid, cfg):
        peak = np.array([x, y])
        ci, cj = grid.index(peak[None])[0]
        keys = np.array([(ci + di) * grid.shape[1] + cj + dj
                         for di in range(-reach, reach + 1) for dj in range(-reach, reach + 1)
                         if 0 <= ci + di < grid.shape[0] and 0 <= cj + dj < grid.shape[1]])  # fmt: skip
        lo_at = np.searchsorted(flat_keys, keys, "left")
        hi_at = np.searchsorted(flat_keys, keys, "right")
        column = above[np.concatenate([order[a:b] for a, b in zip(lo_at, hi_at, strict=True)])]
        column = column[np.hypot(*(pts[column, :2] - peak).T) <= cfg.measure_radius_m]
        near = column[height[column] < top]
        measured = _measure(far, near, peak, cfg.profile_bin_m)
        if measured is not None:  # again on the trunk alone: foliage and neighbours left out
            tight = near[np.hypot(*(pts[near, :2] - measured[0]).T)
                         <= min(cfg.measure_radius_m, measured[1] / 2 + 2 * cfg.cell_m)]  # fmt: skip
            measured = _measure(far, tight, measured[0], cfg.profile_bin_m) or measured
        if measured is None:
            continue
        centre, diameter, cam, nearest = measured
        if any(np.hypot(*(centre - c)) < cfg.nms_radius_m for c, _, _ in kept):
            continue
        if _is_tail(centre, kept, camera, cfg):
            continue
        kept.append((centre, cam, nearest))
        if len(known) and np.any(
            np.hypot(*(known - centre).T) < radius + diameter / 2 + cfg.known_clearance_m
        ):
            continue
        base = float(np.asarray(ground_height(centre[None]), dtype=np.float64).reshape(-1)[0])
        trunk_pts = column[np.hypot(*(pts[column, :2] - centre).T) <= diameter / 2 + cfg.cell_m]
        top_z = float(np.percentile(pts[trunk_pts, 2], 99)) if len(trunk_pts) else base + top
        out.append(FarTree(centre, float(diameter), base, max(top_z, base + top), nearest,
                           float(strength), float(fraction), int(far.counts[near].sum())))  # fmt: skip
    return tuple(out)
