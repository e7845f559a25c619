"""Maps for the clustering benchmark: dense synthetic forests, the real TLS plot, simulated plots.

* :func:`dense_forest`: a seeded synthetic 40 m plot of ``points`` points, the kind of map where a
  grid DBSCAN's cost grows: bumpy ground (70 % of the points, 2 cm noise), trunks (surfaces of
  leaning cylinders), dense understory (saplings and thin stems), bushes (volumes of points in
  ellipsoids) and foliage (clumps of leaves in the crowns, many of them apart from any other).
  Every point is drawn at random, so the density keeps growing with ``points`` (no voxel grid).
* :func:`real_tls_plot`: the terrestrial laser scan of a 10 x 10 m pine plot in
  ``../shared/realdata/forest/pine_plot.laz`` (114,024 points; tiagodc/TreeLS, GPL-3; see that
  folder's ``SOURCES.md``), or None when the folder is absent.

* :func:`simulated_plot`: a map of the project's own simulator: a simulated 40 m plot with 60 trees
  (seed 1), walked by the analytic 640 x 360 camera on its true poses, every ``stride``-th camera
  frame fused by :func:`pipeline.mapping.fusion.fuse_frames` (2 cm voxels, default config). The
  largest stride of 40, 34, 30, 25, 20, 15, 10, 5 (the paper's) whose map has at least ``points``
  points is used, and a fixed random subset of exactly ``points`` is kept, so the map keeps nearly
  its fused density (the paper's maps had 1.1-2.2 M points). This is the benchmark's earlier map;
  it is cached as ``.npy`` under ``.bench-tmp/``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks import BENCH_TMP, REPO_ROOT, log

FloatArray = npt.NDArray[np.float64]

#: The real TLS plot (not in the repository: the shared data folder beside it).
REAL_TLS_PLOT = REPO_ROOT.parent / "shared" / "realdata" / "forest" / "pine_plot.laz"

PLOT_M = 40.0
#: Shares of the points: ground, trunks, understory, bushes, foliage.
SHARES = (0.70, 0.06, 0.05, 0.08, 0.11)
N_TREES = 90
N_SAPLINGS = 900
N_BUSHES = 260
#: Leaf clumps per tree crown.
CLUMPS_PER_CROWN = 14


def _ground_height(x: FloatArray, y: FloatArray) -> FloatArray:
    return 0.04 * x + 0.3 * np.sin(x / 6.0) * np.cos(y / 9.0) + 0.15 * np.sin(y / 3.5)


def _split(total: int, n: int, rng: np.random.Generator) -> npt.NDArray[np.int64]:
    """``total`` points over ``n`` parts of random (log-normal) sizes."""
    weights = rng.lognormal(0.0, 0.6, n)
    sizes = np.floor(weights / weights.sum() * total).astype(np.int64)
    sizes[: total - int(sizes.sum())] += 1
    return sizes


def dense_forest(points: int, seed: int = 0) -> npt.NDArray[np.float32]:
    """(points, 3) float32: a dense synthetic forest plot (see the module docstring)."""
    rng = np.random.default_rng(seed)
    counts = np.floor(np.asarray(SHARES) * points).astype(np.int64)
    counts[0] += points - int(counts.sum())
    n_ground, n_trunk, n_under, n_bush, n_leaf = (int(c) for c in counts)
    parts: list[FloatArray] = []

    xy = rng.uniform(0, PLOT_M, size=(n_ground, 2))
    z = _ground_height(xy[:, 0], xy[:, 1]) + rng.normal(0, 0.02, n_ground)
    parts.append(np.column_stack([xy, z]))

    stems = rng.uniform(1, PLOT_M - 1, size=(N_TREES, 2))
    radius = np.clip(rng.lognormal(np.log(0.12), 0.4, N_TREES), 0.04, 0.45)
    height = rng.uniform(8, 20, N_TREES)
    lean = rng.normal(0, 0.05, size=(N_TREES, 2))
    for t, m in enumerate(_split(n_trunk, N_TREES, rng)):
        h = rng.uniform(0, height[t], m)
        angle = rng.uniform(0, 2 * np.pi, m)
        r = radius[t] * (1 - 0.6 * h / height[t]) + rng.normal(0, 0.01, m)
        base = _ground_height(stems[t, :1], stems[t, 1:])[0]
        x = stems[t, 0] + lean[t, 0] * h + r * np.cos(angle)
        y = stems[t, 1] + lean[t, 1] * h + r * np.sin(angle)
        parts.append(np.column_stack([x, y, base + h]))

    # Understory: saplings and thin stems, 0.3-2.5 m, 0.5-2 cm radius, with a few twigs' spread.
    spots = rng.uniform(0, PLOT_M, size=(N_SAPLINGS, 2))
    for s, m in enumerate(_split(n_under, N_SAPLINGS, rng)):
        h = rng.uniform(0, rng.uniform(0.3, 2.5), m)
        angle = rng.uniform(0, 2 * np.pi, m)
        r = rng.uniform(0.005, 0.02) + np.abs(rng.normal(0, 0.03, m)) * (h > 0.4)
        base = _ground_height(spots[s, :1], spots[s, 1:])[0]
        x = spots[s, 0] + r * np.cos(angle)
        y = spots[s, 1] + r * np.sin(angle)
        parts.append(np.column_stack([x, y, base + 0.05 + h]))

    # Bushes: volumes (leaves fill them), ellipsoids of 0.2-1 m, some touching the ground.
    centres = rng.uniform(0, PLOT_M, size=(N_BUSHES, 2))
    for b, m in enumerate(_split(n_bush, N_BUSHES, rng)):
        axes = rng.uniform(0.2, 1.0, 3) * np.array([1, 1, 0.7])
        u = rng.normal(size=(m, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        u *= rng.uniform(0, 1, (m, 1)) ** (1 / 3)
        base = _ground_height(centres[b, :1], centres[b, 1:])[0]
        centre = np.array([centres[b, 0], centres[b, 1], base + 0.55 + axes[2]])
        parts.append(centre + u * axes)

    # Foliage: clumps of leaves around the crowns (gaussian clumps of 5-25 cm), and loose leaves.
    n_clumps = N_TREES * CLUMPS_PER_CROWN
    tree = rng.integers(0, N_TREES, n_clumps)
    crown_r = rng.uniform(1.0, 3.0, n_clumps)
    direction = rng.normal(size=(n_clumps, 3)) * np.array([1, 1, 0.5])
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    h = height[tree] * rng.uniform(0.55, 0.95, n_clumps)
    ground = _ground_height(stems[tree, 0], stems[tree, 1])
    clump_xyz = np.column_stack(
        [stems[tree, 0] + lean[tree, 0] * h, stems[tree, 1] + lean[tree, 1] * h, ground + h]
    ) + direction * crown_r[:, None] * rng.uniform(0.3, 1.0, (n_clumps, 1))
    sizes = _split(int(n_leaf * 0.97), n_clumps, rng)
    spread = rng.uniform(0.05, 0.25, n_clumps)
    parts.append(np.repeat(clump_xyz, sizes, axis=0)
                 + rng.normal(size=(int(sizes.sum()), 3)) * np.repeat(spread, sizes)[:, None])  # fmt: skip
    loose = n_leaf - int(sizes.sum())
    pick = rng.integers(0, n_clumps, loose)
    parts.append(clump_xyz[pick] + rng.normal(0, 1.0, (loose, 3)))

    cloud = np.vstack(parts)
    return np.ascontiguousarray(cloud[rng.permutation(len(cloud))], dtype=np.float32)


def real_tls_plot(path: Path = REAL_TLS_PLOT) -> npt.NDArray[np.float32] | None:
    """(114024, 3) float32 of the real TLS pine plot, shifted to its minimum corner (metres), or
    None when the shared data folder is absent."""
    if not path.exists():
        return None
    import laspy

    las = laspy.read(path)
    xyz = np.column_stack([las.x, las.y, las.z]).astype(np.float64)
    return np.ascontiguousarray(xyz - xyz.min(axis=0), dtype=np.float32)


SIM_SEED = 1
SIM_PLOT_M = 40.0
SIM_TREES = 60
SIM_WIDTH, SIM_HEIGHT = 640, 360
#: Camera-frame strides tried in turn (fewest frames first) until the map is big enough.
SIM_STRIDES = (40, 34, 30, 25, 20, 15, 10, 5)


def simulated_plot_path(points: int) -> Path:
    return BENCH_TMP / f"clustering-map-s{SIM_SEED}-{SIM_WIDTH}x{SIM_HEIGHT}-{points}.npy"


def _fuse_simulated(stride: int) -> npt.NDArray[np.float32]:
    """The fused map of every ``stride``-th camera frame of the simulated walk."""
    from pipeline.mapping.fusion import fuse_frames
    from pipeline.sim import (
        SceneConfig,
        SimConfig,
        SimFrame,
        build_scene,
        build_simulator,
        build_trajectory,
        render_camera_frame,
        zed2_hd720,
    )

    cfg = SimConfig(
        seed=SIM_SEED,
        scene=SceneConfig(plot_size_m=SIM_PLOT_M, n_trees=SIM_TREES),
        camera=zed2_hd720().resized(SIM_WIDTH, SIM_HEIGHT),
        frame_stride=stride,
        drift=None,
    )
    scene = build_scene(cfg)
    trajectory = build_trajectory(cfg, scene)
    simulator = build_simulator(cfg, scene)
    cams = list(range(0, len(trajectory), stride))

    def load(index: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None]:
        frame = render_camera_frame(cfg, simulator, trajectory, cams[index])
        assert isinstance(frame, SimFrame)  # the analytic sensor
        return frame.points, None

    def progress(done: int, total: int) -> None:
        if done % 32 == 0 or done == total:
            log(f"  fused {done}/{total} frames")

    return fuse_frames(load, trajectory.poses_c2w[cams], on_progress=progress).points


def simulated_plot(points: int) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
    """The simulated map of exactly ``points`` points (cached), and how it was made."""
    path = simulated_plot_path(points)
    info: dict[str, Any] = {"map_cached": path.exists()}
    if path.exists():
        log(f"map: cached {path}")
        return np.load(path), info
    started = time.perf_counter()
    fused = np.zeros((0, 3), dtype=np.float32)
    for stride in SIM_STRIDES:
        log(f"map: simulating and fusing every {stride}th frame ...")
        fused = _fuse_simulated(stride)
        log(f"map: stride {stride} -> {len(fused):,} points")
        if len(fused) >= points:
            break
    if len(fused) < points:
        raise SystemExit(f"the simulated map has only {len(fused):,} points; ask for fewer")
    keep = np.sort(np.random.default_rng(0).choice(len(fused), points, replace=False))
    cloud = np.ascontiguousarray(fused[keep])
    BENCH_TMP.mkdir(exist_ok=True)
    np.save(path, cloud)
    info.update(
        map_stride=stride,
        map_fused_points=len(fused),
        map_build_s=round(time.perf_counter() - started, 1),
    )
    return cloud, info
