"""Procedural forest plot: ground, trees (with branches, foliage, crowns), bushes and logs.

The plot is the square ``[-plot_size_m / 2, plot_size_m / 2]^2`` of the world x-y plane (z up).
A walking path crosses it along +x; trees keep ``path_clearance_m`` from it. Everything is
drawn from one ``numpy.random.Generator`` so a seed fixes the scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from pipeline.io.sequence.folder import TreeRecord
from pipeline.sim.ground import HeightField, random_height_field
from pipeline.sim.primitives import ConeSet, EllipsoidSet, SurfaceClass
from pipeline.sim.scene_config import SceneConfig

BREAST_HEIGHT_M = 1.3
_TRUNK_SINK_M = 0.3  # trunks start below the ground so slopes leave no gap
_BARK_RGB = (95, 70, 50)
_FOLIAGE_RGB = (60, 110, 40)
_BUSH_RGB = (50, 95, 35)
_LOG_RGB = (110, 95, 80)


@dataclass(frozen=True)
class Tree:
    """Ground truth and trunk geometry of one tree.

    Parameters
    ----------
    tree_id : int
        Id, >= 0 (the ``instance`` value of its trunk and branch pixels).
    x_m, y_m, base_z_m : float
        Where the trunk axis meets the ground, world frame, metres.
    dbh_m : float
        Diameter at breast height (perpendicular to the axis, at 1.3 m above the base), metres.
    height_m : float
        Height of the top above the base, metres.
    lean_deg, lean_azimuth_deg : float
        Lean from vertical and its direction (counter-clockwise from +x), degrees.
    top_radius_fraction : float
        Radius at the top as a fraction of the radius at breast height (linear taper).
    """

    tree_id: int
    x_m: float
    y_m: float
    base_z_m: float
    dbh_m: float
    height_m: float
    lean_deg: float
    lean_azimuth_deg: float
    top_radius_fraction: float

    @property
    def axis(self) -> npt.NDArray[np.float64]:
        """Unit trunk axis (3,), pointing up."""
        lean, az = math.radians(self.lean_deg), math.radians(self.lean_azimuth_deg)
        return np.array(
            [math.sin(lean) * math.cos(az), math.sin(lean) * math.sin(az), math.cos(lean)]
        )

    @property
    def axis_length_m(self) -> float:
        """Length of the trunk axis from the base to the top, metres."""
        return self.height_m / math.cos(math.radians(self.lean_deg))

    def radius_at_m(self, s_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Trunk radius (metres) at distance ``s_m`` along the axis from the base."""
        s_bh = BREAST_HEIGHT_M / math.cos(math.radians(self.lean_deg))
        r_bh = self.dbh_m / 2.0
        slope = r_bh * (1.0 - self.top_radius_fraction) / (self.axis_length_m - s_bh)
        return r_bh + slope * (s_bh - np.asarray(s_m, dtype=np.float64))

    def point_at_m(self, s_m: float) -> npt.NDArray[np.float64]:
        """Point on the axis at distance ``s_m`` from the base (3,), metres."""
        return np.array([self.x_m, self.y_m, self.base_z_m]) + s_m * self.axis

    def to_record(self) -> TreeRecord:
        """The ``trees.csv`` row of this tree."""
        return TreeRecord(
            self.tree_id,
            self.x_m,
            self.y_m,
            self.dbh_m,
            self.height_m,
            self.lean_deg,
            self.lean_azimuth_deg,
        )


@dataclass(frozen=True, eq=False)
class Scene:
    """A generated plot.

    Parameters
    ----------
    config : SceneConfig
        What it was generated from.
    ground : HeightField
        Ground surface.
    trees : tuple of Tree
        Ground truth, ids ``0 .. len(trees) - 1``.
    cones : ConeSet
        Trunks, branches and logs.
    ellipsoids : EllipsoidSet
        Low foliage, crowns and bushes.
    path_xy_m : ndarray of shape (M, 2)
        Dense polyline (about 0.1 m spacing) of the walking path, world x-y, metres.
    """

    config: SceneConfig
    ground: HeightField
    trees: tuple[Tree, ...]
    cones: ConeSet
    ellipsoids: EllipsoidSet
    path_xy_m: npt.NDArray[np.float64]


def _make_path(config: SceneConfig, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    half = config.plot_size_m / 2.0
    x_way = np.linspace(-half + config.path_margin_m, half - config.path_margin_m, 5)
    if config.layout == "rows":
        y_way = rng.uniform(-0.3, 0.3, len(x_way))
    else:
        y_way = rng.uniform(-half / 2.0, half / 2.0, len(x_way))
    x = np.arange(x_way[0], x_way[-1], 0.1)
    x = np.append(x, x_way[-1])
    return np.column_stack([x, CubicSpline(x_way, y_way, bc_type="natural")(x)])


def _draw_dbh(config: SceneConfig, rng: np.random.Generator, n: int) -> npt.NDArray[np.float64]:
    dbh = np.exp(rng.normal(math.log(config.dbh_median_m), config.dbh_log_sigma, n))
    return np.clip(dbh, config.dbh_min_m, config.dbh_max_m)


def _place_stems(
    config: SceneConfig, rng: np.random.Generator, path: cKDTree
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Stem positions (n, 2) and DBHs (n,) with minimum spacing and path clearance."""
    half = config.plot_size_m / 2.0
    xy: list[tuple[float, float]] = []
    radii: list[float] = []

    def try_add(x: float, y: float, dbh: float) -> bool:
        r = dbh / 2.0
        if abs(x) > half or abs(y) > half or path.query([x, y])[0] < config.path_clearance_m + r:
            return False
        for (ox, oy), orad in zip(xy, radii, strict=True):
            if math.hypot(x - ox, y - oy) < max(config.min_spacing_m, r + orad + 0.2):
                return False
        xy.append((x, y))
        radii.append(r)
        return True

    n_random = config.n_trees if config.layout == "random" else config.row_background_trees
    if config.layout == "rows":
        offsets = (np.arange(config.n_rows) - (config.n_rows - 1) / 2.0) * config.row_spacing_m
        n_per_row = max(1, int(config.plot_size_m // config.row_tree_spacing_m))
        along = (np.arange(n_per_row) - (n_per_row - 1) / 2.0) * config.row_tree_spacing_m
        for offset in offsets:
            for x in along:
                jitter = rng.uniform(-config.row_jitter_m, config.row_jitter_m, 2)
                try_add(
                    float(x + jitter[0]), float(offset + jitter[1]), _draw_dbh(config, rng, 1)[0]
                )
    band = (config.n_rows * config.row_spacing_m / 2.0 + 1.0) if config.layout == "rows" else 0.0
    placed, attempts = 0, 0
    while placed < n_random and attempts < 200 * max(n_random, 1):
        attempts += 1
        x, y = rng.uniform(-half, half, 2)
        if abs(y) < band:
            continue
        placed += try_add(float(x), float(y), _draw_dbh(config, rng, 1)[0])
    return np.asarray(xy, dtype=np.float64).reshape(-1, 2), 2.0 * np.asarray(radii)


def _jitter_rgb(rng: np.random.Generator, base: tuple[int, int, int], spread: int) -> list[int]:
    return [
        int(c) for c in np.clip(np.asarray(base) + rng.integers(-spread, spread + 1, 3), 0, 255)
    ]


class _Builder:
    """Accumulates primitives before freezing them into ``ConeSet`` / ``EllipsoidSet``."""

    def __init__(self) -> None:
        self.cone_rows: list[list[float]] = []  # start(3) vec(3) r0 r1 inst cls rgb(3)
        self.ellipsoid_rows: list[list[float]] = []  # center(3) radii(3) inst cls rgb(3)

    def cone(
        self,
        start: np.ndarray,
        end: np.ndarray,
        r0: float,
        r1: float,
        inst: int,
        cls: SurfaceClass,
        rgb: list[int],
    ) -> None:
        vec = np.asarray(end, float) - np.asarray(start, float)
        self.cone_rows.append([*start, *vec, r0, r1, inst, int(cls), *rgb])

    def ellipsoid(
        self, center: np.ndarray, radii: np.ndarray, inst: int, cls: SurfaceClass, rgb: list[int]
    ) -> None:
        self.ellipsoid_rows.append([*center, *radii, inst, int(cls), *rgb])

    def freeze(self) -> tuple[ConeSet, EllipsoidSet]:
        c = np.asarray(self.cone_rows, dtype=np.float64).reshape(-1, 13)
        e = np.asarray(self.ellipsoid_rows, dtype=np.float64).reshape(-1, 11)
        length = np.linalg.norm(c[:, 3:6], axis=1)
        cones = ConeSet(
            start=c[:, 0:3],
            axis=c[:, 3:6],
            length_m=length,
            radius_start_m=c[:, 6],
            radius_end_m=c[:, 7],
            instance=c[:, 8].astype(np.int32),
            semantic=c[:, 9].astype(np.uint8),
            color=c[:, 10:13].astype(np.uint8),
        )
        ells = EllipsoidSet(
            center=e[:, 0:3],
            radii_m=e[:, 3:6],
            instance=e[:, 6].astype(np.int32),
            semantic=e[:, 7].astype(np.uint8),
            color=e[:, 8:11].astype(np.uint8),
        )
        return cones, ells


def _add_tree(b: _Builder, tree: Tree, config: SceneConfig, rng: np.random.Generator) -> None:
    bark = _jitter_rgb(rng, _BARK_RGB, 15)
    start = tree.point_at_m(-_TRUNK_SINK_M)
    end = tree.point_at_m(tree.axis_length_m)
    b.cone(
        start,
        end,
        float(tree.radius_at_m(-_TRUNK_SINK_M)),
        float(tree.radius_at_m(tree.axis_length_m)),
        tree.tree_id,
        SurfaceClass.TRUNK,
        bark,
    )
    for _ in range(rng.poisson(config.branches_per_tree)):
        s = rng.uniform(min(1.8, 0.5 * tree.height_m), 0.9 * tree.axis_length_m)
        az, el = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(10.0, 60.0))
        direction = np.array(
            [math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)]
        )
        length = rng.uniform(0.4, 1.2) * (1.0 + 4.0 * tree.dbh_m)
        r0 = float(np.clip(0.3 * tree.radius_at_m(s), 0.01, 0.08))
        origin = tree.point_at_m(s)
        b.cone(
            origin,
            origin + length * direction,
            r0,
            0.3 * r0,
            tree.tree_id,
            SurfaceClass.BRANCH,
            bark,
        )
    for _ in range(rng.poisson(config.low_foliage_per_tree)):
        radius = rng.uniform(0.2, 0.5, 3)
        az = rng.uniform(0, 2 * math.pi)
        off = tree.dbh_m / 2.0 + 0.7 * radius[:2].mean()
        center = tree.point_at_m(rng.uniform(0.4, 2.0)) + off * np.array(
            [math.cos(az), math.sin(az), 0.0]
        )
        b.ellipsoid(center, radius, -1, SurfaceClass.FOLIAGE, _jitter_rgb(rng, _FOLIAGE_RGB, 20))
    if config.crowns:
        horizontal = float(np.clip(0.12 * tree.height_m + 2.0 * tree.dbh_m, 0.8, 5.0))
        radii = np.array([horizontal, horizontal, 0.25 * tree.height_m]) * rng.uniform(0.8, 1.2)
        center = tree.point_at_m(0.78 * tree.axis_length_m)
        b.ellipsoid(center, radii, -1, SurfaceClass.FOLIAGE, _jitter_rgb(rng, _FOLIAGE_RGB, 20))


def _add_clutter(
    b: _Builder,
    config: SceneConfig,
    ground: HeightField,
    rng: np.random.Generator,
    path: cKDTree,
    stems: cKDTree | None,
    stem_r: np.ndarray,
) -> None:
    half = config.plot_size_m / 2.0

    def clear(points: np.ndarray, margin: float) -> bool:
        if np.any(path.query(points)[0] < config.path_clearance_m + margin):
            return False
        if stems is None:
            return True
        dist, idx = stems.query(points)
        return bool(np.all(dist > stem_r[idx] + margin))

    for _ in range(config.n_bushes):
        for _attempt in range(50):
            xy = rng.uniform(-half, half, 2)
            radii = np.array([*rng.uniform(0.3, 1.0, 2), rng.uniform(0.3, 0.8)])
            if clear(xy[None], float(radii[:2].max())):
                z = float(ground.height_m(xy[0], xy[1])) + 0.3 * radii[2]
                b.ellipsoid(
                    np.array([xy[0], xy[1], z]),
                    radii,
                    -1,
                    SurfaceClass.BUSH,
                    _jitter_rgb(rng, _BUSH_RGB, 15),
                )
                break
    for _ in range(config.n_logs):
        for _attempt in range(50):
            center = rng.uniform(-half, half, 2)
            az, length = rng.uniform(0, math.pi), rng.uniform(2.0, 6.0)
            radius = rng.uniform(0.08, 0.25)
            half_vec = 0.5 * length * np.array([math.cos(az), math.sin(az)])
            samples = center + np.linspace(-1.0, 1.0, 9)[:, None] * half_vec
            if clear(samples, radius):
                ends = [center - half_vec, center + half_vec]
                p0, p1 = (
                    np.array([e[0], e[1], float(ground.height_m(*e)) + 0.8 * radius]) for e in ends
                )
                b.cone(
                    p0,
                    p1,
                    radius,
                    0.85 * radius,
                    -1,
                    SurfaceClass.LOG,
                    _jitter_rgb(rng, _LOG_RGB, 15),
                )
                break


def generate_scene(config: SceneConfig, rng: np.random.Generator) -> Scene:
    """Generate a forest plot.

    Parameters
    ----------
    config : SceneConfig
        Plot parameters.
    rng : numpy.random.Generator
        Source of randomness; the same generator state gives the same scene.

    Returns
    -------
    Scene
    """
    ground = random_height_field(
        rng,
        slope_deg=config.slope_deg,
        slope_azimuth_deg=config.slope_azimuth_deg,
        bump_amplitude_m=config.bump_amplitude_m,
        bump_wavelength_range_m=config.bump_wavelength_range_m,
        n_bump_waves=config.n_bump_waves,
    )
    path_xy = _make_path(config, rng)
    path_tree = cKDTree(path_xy)
    xy, dbh = _place_stems(config, rng, path_tree)
    builder = _Builder()
    trees = []
    for tree_id, ((x, y), d) in enumerate(zip(xy, dbh, strict=True)):
        height = BREAST_HEIGHT_M + 24.0 * (1.0 - math.exp(-4.0 * d)) * rng.uniform(0.85, 1.15)
        lean = min(abs(rng.normal(0.0, config.lean_sigma_deg)), config.lean_max_deg)
        tree = Tree(
            tree_id,
            float(x),
            float(y),
            float(ground.height_m(x, y)),
            float(d),
            float(max(height, 2.5)),
            float(lean),
            float(rng.uniform(0.0, 360.0)),
            config.top_radius_fraction,
        )
        trees.append(tree)
        _add_tree(builder, tree, config, rng)
    stems = cKDTree(xy) if len(xy) else None
    _add_clutter(builder, config, ground, rng, path_tree, stems, dbh / 2.0)
    cones, ellipsoids = builder.freeze()
    path_xy.setflags(write=False)
    return Scene(config, ground, tuple(trees), cones, ellipsoids, path_xy)
