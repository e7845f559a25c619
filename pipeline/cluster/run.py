"""The clustering stage of the paper: ground removal, DBSCAN, size threshold, per-cluster measures.

Clusters of at least ``min_cluster_points`` (the paper's ``p_min`` = 2000) are tree clusters.
Smaller clusters of at least ``min_candidate_points`` are kept as *candidates* instead of thrown away,
so that a reviewer can promote thin trunks (the paper's annotator had to add 12 missed thin trees by
hand); anything smaller is noise.

With ``trunks=True`` (the default) every tree cluster is also checked for a trunk
(:mod:`pipeline.cluster.trunk`: a straight, nearly vertical run of circular slices from near the
ground up over 1.5 m). This is where the paper's annotator removed its 5 false clusters by hand:

* A cluster with a trunk becomes a *proposed* tree whose points are the trunk's (within the fitted
  radius plus ``trunk.margin_m`` of the axis): attached low foliage, branches, a crown seen from far
  and stray surface are cut off and become noise (-1), so that the labels' boxes (their size is the
  tree's diameter) and the diameter are the trunk's. Its measures (DBH, trunk centre, base,
  height) are :func:`~pipeline.cluster.geometry.measure_cluster`'s on the trunk's points, the same
  a reviewer's edit re-measures. When the rest of the cluster (beyond ``trunk_clearance_m`` of the first
  trunk) still holds ``min_cluster_points`` and a second trunk, that is a proposed tree too (two
  trees linked by foliage or smear), up to ``max_trunks_per_cluster``. Clusters without a trunk
  that stand on top of each other (overlapping x-y footprints: a trunk cut in two by foliage in
  front of it) are searched once more together.
* A cluster without a trunk -- a bush or a log (too low), a crown (no trunk under it), a foliage
  blob -- becomes a *candidate* with all its points, for the reviewer.

``trunks=False`` is the paper's rule: every cluster of ``min_cluster_points`` is proposed as is.

Rules that follow the map (issue 11 item 8): with ``density_scaled=True`` the map's surface density
and noise are measured on its non-ground points (:mod:`pipeline.cluster.density`) and the size rules
(``min_cluster_points``, ``min_candidate_points``) scale with the density, the circle fits' inlier
distances (trunk slices, DBH) with the surface noise, relative to the maps they were tuned on; the
result's notes give the rules used.

Ground that can't be fooled: with ``ground="ransac"`` the plane is checked
(:func:`pipeline.ground.check.check_plane`: most points above it, near the lowest points); a
plane that fails (a plot cleaned of its ground, whose densest layer is the canopy; a steep slope)
is replaced by the terrain model, and the result says so (:attr:`ClusteringResult.ground_used`,
:attr:`ClusteringResult.notes`). :meth:`ClusteringResult.summary` is the run's one-line summary,
which also says why a run proposes nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from pipeline.cluster.dbscan import dbscan
from pipeline.cluster.density import (
    REFERENCE_DENSITY_PER_M2,
    REFERENCE_NOISE_M,
    measure_density,
    scaled_count,
    scaled_distance,
)
from pipeline.cluster.geometry import TreeGeometry, measure_cluster
from pipeline.cluster.trunk import TrunkConfig, TrunkModel, fit_trunk, trunk_mask
from pipeline.ground.check import PlaneCheckConfig, check_plane
from pipeline.ground.ransac import GroundPlane, RansacConfig, ransac_ground
from pipeline.ground.terrain import TerrainConfig, terrain_ground

GroundMethod = Literal["ransac", "terrain"]
HeightFn = Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]


@dataclass(frozen=True)
class ClusterConfig:
    """Parameters of :func:`cluster_map` (defaults: the paper's).

    Parameters
    ----------
    ground : {"ransac", "terrain"}, default="ransac"
        One RANSAC plane (the paper) or a terrain-following ground model (sloped plots).
    ransac : RansacConfig
        1000 iterations, 0.5 m.
    terrain : TerrainConfig
    eps_m : float, default=0.1
    min_samples : int, default=10
    min_cluster_points : int, default=2000
        Clusters this size or larger are proposed trees.
    min_candidate_points : int, default=100
        Smaller clusters down to this size are kept as candidates; below it, noise.
    breast_height_m : float, default=1.3
        Height of the diameter measurement above the ground.
    trunks : bool, default=True
        Check every cluster of ``min_cluster_points`` for a trunk (module docstring); False: the
        paper's rule, every such cluster is proposed.
    trunk : TrunkConfig
        The trunk model's parameters.
    max_trunks_per_cluster : int, default=3
    trunk_clearance_m : float, default=0.15
        After a trunk is found, the search for another one in the same cluster ignores the points
        within the trunk's radius plus this distance of its axis, and a second trunk whose axis
        (at breast height) is nearer than the two radii plus this distance is not a tree.
    stack_margin_m : float, default=0.1
        Clusters without a trunk whose x-y footprints, grown by this, overlap are searched
        together once more (a trunk cut in two by foliage in front of it), when together they
        hold ``min_cluster_points`` and one of them does on its own.
    plane_check : PlaneCheckConfig or None
        Tests of the RANSAC plane (module docstring); a plane that fails them gives way to the
        terrain model. None trusts the plane (the paper).
    density_scaled : bool, default=False
        Scale the size rules with the map's surface density and the inlier distances with its
        surface noise (module docstring); False: the counts and distances as given.
    reference_density_per_m2 : float, default=20000.0
        Surface density (points per m^2) that ``min_cluster_points`` and ``min_candidate_points``
        are meant for.
    reference_noise_m : float, default=0.008
        Surface thickness (RMS, m) that the inlier distances (``trunk.inlier_m``,
        ``dbh_inlier_m``) are meant for.
    dbh_inlier_m : float, default=0.02
        Inlier distance of the DBH circle fit, metres.
    """

    ground: GroundMethod = "ransac"
    ransac: RansacConfig = field(default_factory=RansacConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    eps_m: float = 0.1
    min_samples: int = 10
    min_cluster_points: int = 2000
    min_candidate_points: int = 100
    breast_height_m: float = 1.3
    trunks: bool = True
    trunk: TrunkConfig = field(default_factory=TrunkConfig)
    max_trunks_per_cluster: int = 3
    trunk_clearance_m: float = 0.15
    stack_margin_m: float = 0.1
    plane_check: PlaneCheckConfig | None = field(default_factory=PlaneCheckConfig)
    density_scaled: bool = False
    reference_density_per_m2: float = REFERENCE_DENSITY_PER_M2
    reference_noise_m: float = REFERENCE_NOISE_M
    dbh_inlier_m: float = 0.02

    def __post_init__(self) -> None:
        if not (self.reference_density_per_m2 > 0 and self.reference_noise_m > 0):
            raise ValueError("reference_density_per_m2 and reference_noise_m must be > 0")
        if not self.dbh_inlier_m > 0:
            raise ValueError(f"dbh_inlier_m must be > 0, got {self.dbh_inlier_m}")
        if self.ground not in ("ransac", "terrain"):
            raise ValueError(f"ground must be 'ransac' or 'terrain', got {self.ground!r}")
        if not 1 <= self.min_candidate_points <= self.min_cluster_points:
            raise ValueError(
                "need 1 <= min_candidate_points <= min_cluster_points, got "
                f"{self.min_candidate_points}, {self.min_cluster_points}"
            )
        if self.eps_m <= 0 or self.min_samples < 1:
            raise ValueError(
                f"need eps_m > 0 and min_samples >= 1, got {self.eps_m}, {self.min_samples}"
            )
        if self.max_trunks_per_cluster < 1 or not self.trunk_clearance_m >= 0:
            raise ValueError("need max_trunks_per_cluster >= 1 and trunk_clearance_m >= 0")
        if not self.stack_margin_m >= 0:
            raise ValueError(f"stack_margin_m must be >= 0, got {self.stack_margin_m}")


@dataclass(frozen=True, eq=False)
class ClusterSummary:
    """One kept cluster: its label in :attr:`ClusteringResult.labels` and its measures."""

    label: int
    point_count: int
    is_candidate: bool
    geometry: TreeGeometry


@dataclass(frozen=True, eq=False)
class ClusteringResult:
    """Ground mask and cluster label per map point (-1: ground, noise or a dropped tiny cluster)."""

    ground: npt.NDArray[np.bool_]
    labels: npt.NDArray[np.int32]
    clusters: tuple[ClusterSummary, ...]
    ground_height: HeightFn
    ground_used: GroundMethod = "ransac"
    notes: tuple[str, ...] = ()
    dbscan_clusters: int = 0  # DBSCAN clusters of any size

    @property
    def proposed(self) -> tuple[ClusterSummary, ...]:
        return tuple(c for c in self.clusters if not c.is_candidate)

    def summary(self, config: ClusterConfig | None = None) -> str:
        """One line: what was found, on which ground, and why nothing was when nothing was."""
        cfg = config or ClusterConfig()
        n_points, n_ground = len(self.ground), int(np.count_nonzero(self.ground))
        above = n_points - n_ground
        n_prop = len(self.proposed)
        n_cand = len(self.clusters) - n_prop
        notes = "".join(f"; {n}" for n in self.notes)
        ground = f"ground: {self.ground_used}{notes}"
        if n_prop:
            return f"{n_prop} proposed, {n_cand} candidates ({ground})"
        if above == 0:
            why = f"every one of the map's {n_points:,} points is ground; check the ground settings"
        elif not self.clusters:
            why = (
                f"the map has {above:,} non-ground points and DBSCAN (eps {cfg.eps_m:g} m, "
                f"{cfg.min_samples} samples) found {self.dbscan_clusters} clusters, none of "
                f"{cfg.min_candidate_points} points or more; check the fusion range"
            )
        else:
            why = (
                f"{n_cand} candidates, none with a trunk of {cfg.min_cluster_points} points or "
                f"more, among the map's {above:,} non-ground points; review the candidates"
            )
        return f"0 clusters found: {why} ({ground})"


def plane_height(plane: GroundPlane) -> HeightFn:
    """Height of a (non-vertical) plane at (M, 2) positions."""
    nx, ny, nz = (float(v) for v in plane.normal)

    def height(xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        q = np.asarray(xy, dtype=np.float64)
        return -(nx * q[:, 0] + ny * q[:, 1] + plane.offset) / nz

    return height


@dataclass(frozen=True, eq=False)
class Ground:
    """The ground :func:`remove_ground` used: mask, height function, method and notes."""

    mask: npt.NDArray[np.bool_]
    height: HeightFn
    method: GroundMethod
    notes: tuple[str, ...] = ()


def remove_ground(points: npt.NDArray[np.float64], config: ClusterConfig) -> Ground:
    """The configured ground; a RANSAC plane that fails its check gives way to the terrain."""
    if config.ground == "terrain":
        model = terrain_ground(points, config.terrain)
        return Ground(model.ground, model.height_at, "terrain")
    try:
        plane = ransac_ground(points, config.ransac)
    except ValueError as exc:  # no plane within the tilt limit, too few points in the slab
        reason = f"no RANSAC plane ({exc})"
    else:
        if config.plane_check is None:
            return Ground(plane.ground, plane_height(plane), "ransac")
        check = check_plane(points, plane, config.ransac.distance_m, config.plane_check)
        if check.ok:
            return Ground(plane.ground, plane_height(plane), "ransac")
        reason = str(check.reason)
    model = terrain_ground(points, config.terrain)
    return Ground(model.ground, model.height_at, "terrain", (f"terrain model used: {reason}",))


def _overlap(a: TrunkModel, b: TrunkModel, cfg: ClusterConfig) -> bool:
    """True when two trunks at breast height are nearer than their radii plus
    ``trunk_clearance_m``: one tree's trunk and a ghost of it (the fused surface a TSDF leaves
    behind a thin trunk), not two trees."""
    h = cfg.breast_height_m
    gap = float(np.hypot(*(a.centre_at(h) - b.centre_at(h))))
    return gap < float(a.radius_at(h)) + float(b.radius_at(h)) + cfg.trunk_clearance_m


Found = dict[int, tuple[npt.NDArray[np.intp], list[tuple[TrunkModel, npt.NDArray[np.bool_]]]]]


def _without_ghosts(found: Found, cfg: ClusterConfig) -> Found:
    """Drop every trunk that overlaps (:func:`_overlap`) a better supported one -- more slices,
    then more points -- in any cluster; a cluster left without trunks is trunkless."""
    ranked = sorted(((-model.slices, -int(np.count_nonzero(mask)), i, k)
                     for i, (_, trunks) in found.items()
                     for k, (model, mask) in enumerate(trunks)))  # fmt: skip
    kept: list[tuple[int, int]] = []
    for _, _, i, k in ranked:
        model = found[i][1][k][0]
        if not any(_overlap(model, found[j][1][m][0], cfg) for j, m in kept):
            kept.append((i, k))
    out: Found = {}
    for i, (members, trunks) in found.items():
        mine = [trunks[k] for k in range(len(trunks)) if (i, k) in kept]
        if mine:
            out[i] = (members, mine)
    return out


def _trunks(
    pts: npt.NDArray[np.float64], height: HeightFn, cfg: ClusterConfig
) -> list[tuple[TrunkModel, npt.NDArray[np.bool_]]]:
    """The trunks of one tree cluster and their point masks (module docstring)."""
    h = pts[:, 2] - height(pts[:, :2])
    free = np.ones(len(pts), dtype=bool)
    found: list[tuple[TrunkModel, npt.NDArray[np.bool_]]] = []
    while len(found) < cfg.max_trunks_per_cluster:
        if found and np.count_nonzero(free) < cfg.min_cluster_points:
            break
        model = fit_trunk(pts[free], h[free], cfg.trunk)
        if model is None or any(_overlap(model, other, cfg) for other, _ in found):
            break
        found.append((model, trunk_mask(pts, h, model, cfg.trunk.margin_m) & free))
        free &= ~trunk_mask(pts, h, model, cfg.trunk_clearance_m)
    return found


def _stacks(
    groups: list[npt.NDArray[np.intp]], pts: npt.NDArray[np.float64], cfg: ClusterConfig
) -> list[list[int]]:
    """Groups of trunkless clusters whose x-y footprints (grown by ``stack_margin_m``) overlap:
    fragments of one tree cut apart by occlusion. Only groups of at least two clusters that hold
    ``min_cluster_points`` together, one of them a tree cluster on its own, are returned."""
    if len(groups) < 2:
        return []
    lo = np.array([pts[g, :2].min(axis=0) for g in groups]) - cfg.stack_margin_m
    hi = np.array([pts[g, :2].max(axis=0) for g in groups]) + cfg.stack_margin_m
    parent = list(range(len(groups)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    overlap = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
    for i, j in zip(*np.nonzero(np.triu(overlap, k=1)), strict=True):
        parent[root(int(i))] = root(int(j))
    chains: dict[int, list[int]] = {}
    for i in range(len(groups)):
        chains.setdefault(root(i), []).append(i)
    sizes = [len(g) for g in groups]
    return [
        c for c in chains.values()
        if len(c) > 1 and sum(sizes[i] for i in c) >= cfg.min_cluster_points
        and max(sizes[i] for i in c) >= cfg.min_cluster_points
    ]  # fmt: skip


def cluster_map(points: npt.ArrayLike, config: ClusterConfig | None = None) -> ClusteringResult:
    """Remove the ground of a z-up map, cluster the rest, find trunks, measure every kept cluster.

    Parameters
    ----------
    points : array-like of shape (N, 3)
        World-frame map, metres, finite.
    config : ClusterConfig, optional
    """
    cfg = config or ClusterConfig()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
        raise ValueError(f"points must have shape (N, 3) with N >= 3, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("map points must be finite")
    found_ground = remove_ground(pts, cfg)
    ground, height = found_ground.mask, found_ground.height
    above = np.flatnonzero(~ground)
    labels = np.full(len(pts), -1, dtype=np.int32)
    if above.size == 0:
        return ClusteringResult(ground, labels, (), height, found_ground.method, found_ground.notes)
    notes = found_ground.notes
    if cfg.density_scaled and above.size >= 4:
        cfg, note = _scaled(cfg, pts[above])
        notes = (*notes, note)
    raw = dbscan(pts[above], eps_m=cfg.eps_m, min_samples=cfg.min_samples).labels
    order = np.argsort(raw, kind="stable")
    ids, starts, counts = np.unique(raw[order], return_index=True, return_counts=True)
    groups = [above[order[start : start + count]]
              for old, start, count in zip(ids, starts, counts, strict=True)
              if old >= 0 and count >= cfg.min_candidate_points]  # fmt: skip
    found: Found = {}
    stacked: dict[int, list[int]] = {}
    consumed: set[int] = set()
    if cfg.trunks:
        for i, members in enumerate(groups):
            if len(members) >= cfg.min_cluster_points:
                trunks = _trunks(pts[members], height, cfg)
                if trunks:
                    found[i] = (members, trunks)
        trunkless = [i for i in range(len(groups)) if i not in found]
        for chain in _stacks([groups[i] for i in trunkless], pts, cfg):
            members = np.concatenate([groups[trunkless[c]] for c in chain])
            trunks = _trunks(pts[members], height, cfg)
            if trunks:
                first, *rest = sorted(trunkless[c] for c in chain)
                found[first] = (members, trunks)
                stacked[first] = rest
        found = _without_ghosts(found, cfg)
        consumed = {i for first in found for i in stacked.get(first, [])}
    clusters: list[ClusterSummary] = []
    for i, members in enumerate(groups):
        if i in consumed:
            continue
        if i in found:
            union, trunks = found[i]
            for _model, mask in trunks:
                label = len(clusters)
                labels[union[mask]] = label
                geometry = measure_cluster(
                    pts[union[mask]],
                    ground_height=height,
                    breast_height_m=cfg.breast_height_m,
                    inlier_m=cfg.dbh_inlier_m,
                )
                clusters.append(ClusterSummary(label, int(np.count_nonzero(mask)), False, geometry))
            continue
        label = len(clusters)
        labels[members] = label
        geometry = measure_cluster(
            pts[members],
            ground_height=height,
            breast_height_m=cfg.breast_height_m,
            inlier_m=cfg.dbh_inlier_m,
        )
        candidate = len(members) < cfg.min_cluster_points or cfg.trunks
        clusters.append(ClusterSummary(label, len(members), candidate, geometry))
    n_dbscan = int(np.count_nonzero(ids >= 0))
    return ClusteringResult(ground, labels, tuple(clusters), height, found_ground.method, notes,
                            n_dbscan)  # fmt: skip


def _scaled(cfg: ClusterConfig, above: npt.NDArray[np.float64]) -> tuple[ClusterConfig, str]:
    """``cfg`` with its rules scaled to the map's density and noise, and the note saying so."""
    density = measure_density(above)
    size = scaled_count(cfg.min_cluster_points, density, cfg.reference_density_per_m2)
    small = min(size, scaled_count(cfg.min_candidate_points, density, cfg.reference_density_per_m2))
    trunk_inlier = scaled_distance(cfg.trunk.inlier_m, density, cfg.reference_noise_m)
    dbh_inlier = scaled_distance(cfg.dbh_inlier_m, density, cfg.reference_noise_m)
    scaled = replace(cfg, min_cluster_points=size, min_candidate_points=small,
                     trunk=replace(cfg.trunk, inlier_m=trunk_inlier), dbh_inlier_m=dbh_inlier)  # fmt: skip
    note = (
        f"rules scaled to the map's {density.surface_density_per_m2:,.0f} points/m^2 and "
        f"{density.surface_noise_m * 1000:.0f} mm surfaces: min_cluster_points {size}, "
        f"min_candidate_points {small}, inlier {trunk_inlier:.3f} m"
    )
    return scaled, note
