"""Benchmark: ground removal + DBSCAN of a ~2,000,000-point simulated map, against Open3D and the
``dbscan`` package.

The map: a simulated 40 m plot with 60 trees (seed 1), walked by the analytic 640 x 360 camera on
its true poses, every ``stride``-th camera frame fused by :func:`pipeline.mapping.fusion.fuse_frames`
(2 cm voxels, default config). The largest stride of 40, 34, 30, 25, 20, 15, 10, 5 (the paper's)
whose map has at least ``--points`` points is used, and a fixed random subset of exactly
``--points`` is kept, so the map keeps nearly its fused density (the paper's maps had 1.1-2.2 M
points). The map is cached as ``.npy`` under ``.bench-tmp/``
and deleted at the end unless ``--keep``.

Timed (best of ``--repeats``, inputs already float64 in memory):

* ``ours``: :func:`pipeline.ground.ransac.ransac_ground` (1000 iterations, 0.5 m) + selecting the
  non-ground points + :func:`pipeline.cluster.dbscan.dbscan` (eps 0.1 m, min_samples 10).
* ``open3d``: ``segment_plane(distance_threshold=0.5, ransac_n=3, num_iterations=1000)`` +
  ``select_by_index(inliers, invert=True)`` + ``cluster_dbscan(eps=0.1, min_points=10)``.
  Open3D's ``min_points`` counts the point itself (its radius search returns the query point), so
  ``min_points=10`` is scikit-learn's ``min_samples=10``; the script checks this on a small cloud.
  ``segment_plane`` keeps its default ``probability`` (it may stop before 1000 iterations once the
  inlier ratio makes that unnecessary), as the issue's call does.
* ``dbscan_pkg``: ``dbscan.DBSCAN`` (Wang, Gu and Shun's parallel exact DBSCAN) on *our* non-ground
  points, same eps and min_samples; falls back to scikit-learn ``DBSCAN(algorithm="kd_tree")`` when
  the package is not installed (``dbscan_pkg_impl`` says which). It runs in a child process per
  round: its worker threads keep spinning after it returns and would slow down the next round.

Rounds interleave the three, so that load from other work on the machine hits them alike.

``ari``: adjusted Rand index of our labels against exact DBSCAN on the same non-ground points:
scikit-learn's (up to 1.5 M points; the ``dbscan`` package above that, which is not quite exact: it
calls a few points non-core that have ``min_samples`` neighbours), over the points that are core
for both (``ari`` = ``ari_core``); ``ari_all`` is over every point, noise as one label (a border
point within eps of two clusters may legitimately go to either). ``core_mask_equal`` and
``noise_mask_equal`` compare the core and noise sets with the reference's.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.clustering [--points 2000000] [--repeats 5] [--keep]
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks import BENCH_TMP, emit, exit_cleanly_on_sigterm, log, machine_info
from pipeline.cluster.dbscan import dbscan
from pipeline.ground.ransac import ransac_ground

EPS_M = 0.1
MIN_SAMPLES = 10
PLANE_DISTANCE_M = 0.5
PLANE_ITERATIONS = 1000
SEED = 1
PLOT_M = 40.0
N_TREES = 60
WIDTH, HEIGHT = 640, 360
#: Camera-frame strides tried in turn (fewest frames first) until the map is big enough.
STRIDES = (40, 34, 30, 25, 20, 15, 10, 5)
#: scikit-learn (exact) is the reference up to this many non-ground points; the package above it.
SKLEARN_MAX_POINTS = 1_500_000

FloatArray = npt.NDArray[np.float64]


def map_path(points: int) -> Path:
    return BENCH_TMP / f"clustering-map-s{SEED}-{WIDTH}x{HEIGHT}-{points}.npy"


def fuse_map(stride: int) -> npt.NDArray[np.float32]:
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
        seed=SEED,
        scene=SceneConfig(plot_size_m=PLOT_M, n_trees=N_TREES),
        camera=zed2_hd720().resized(WIDTH, HEIGHT),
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

    fused = fuse_frames(load, trajectory.poses_c2w[cams], on_progress=progress)
    return fused.points


def build_map(points: int) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
    """The benchmark map of exactly ``points`` points (cached), and how it was made."""
    path = map_path(points)
    info: dict[str, Any] = {"map_cached": path.exists()}
    if path.exists():
        log(f"map: cached {path}")
        return np.load(path), info
    started = time.perf_counter()
    fused = np.zeros((0, 3), dtype=np.float32)
    for stride in STRIDES:
        log(f"map: simulating and fusing every {stride}th frame ...")
        fused = fuse_map(stride)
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


def run_ours(pts: FloatArray) -> dict[str, Any]:
    t0 = time.perf_counter()
    plane = ransac_ground(pts)
    above = pts[~plane.ground]
    t1 = time.perf_counter()
    result = dbscan(above, eps_m=EPS_M, min_samples=MIN_SAMPLES)
    t2 = time.perf_counter()
    return {
        "ground_s": t1 - t0,
        "dbscan_s": t2 - t1,
        "above": above,
        "labels": result.labels,
        "core": result.core,
    }


def run_open3d(pts: FloatArray) -> dict[str, Any]:
    import open3d as o3d

    o3d.utility.random.seed(0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    t0 = time.perf_counter()
    _model, inliers = pcd.segment_plane(
        distance_threshold=PLANE_DISTANCE_M, ransac_n=3, num_iterations=PLANE_ITERATIONS
    )
    rest = pcd.select_by_index(inliers, invert=True)
    t1 = time.perf_counter()
    labels = np.asarray(rest.cluster_dbscan(eps=EPS_M, min_points=MIN_SAMPLES))
    t2 = time.perf_counter()
    return {
        "ground_s": t1 - t0,
        "dbscan_s": t2 - t1,
        "n_above": len(rest.points),
        "n_clusters": int(labels.max()) + 1,
    }


def time_dbscan_pkg(path: str) -> tuple[str, float, Any, Any]:
    """Run the DBSCAN to race on the points saved at ``path``: the ``dbscan`` package, else
    scikit-learn's k-d tree DBSCAN. Returns (which, seconds, labels, core mask).

    Called in a child process that exits afterwards: the package's worker threads keep spinning
    after it returns, which would slow down whatever ran next in the same process.
    """
    above = np.load(path)
    try:
        from dbscan import DBSCAN as pkg_dbscan  # noqa: N811
    except ImportError:
        t0 = time.perf_counter()
        labels, core = sklearn_dbscan(above)
        return "sklearn DBSCAN(algorithm='kd_tree')", time.perf_counter() - t0, labels, core
    t0 = time.perf_counter()
    labels, core = pkg_dbscan(above, eps=EPS_M, min_samples=MIN_SAMPLES)
    elapsed = time.perf_counter() - t0
    return "dbscan (PyPI)", elapsed, np.asarray(labels), np.asarray(core, dtype=bool)


def run_dbscan_pkg(path: Path) -> tuple[str, float, Any, Any]:
    """:func:`time_dbscan_pkg` in a fresh child process."""
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as ex:
        return ex.submit(time_dbscan_pkg, str(path)).result()


def sklearn_dbscan(above: FloatArray) -> tuple[Any, Any]:
    """scikit-learn's exact DBSCAN: labels and core mask."""
    from sklearn.cluster import DBSCAN

    model = DBSCAN(eps=EPS_M, min_samples=MIN_SAMPLES, algorithm="kd_tree", n_jobs=-1)
    labels = model.fit_predict(above)
    core = np.zeros(len(above), dtype=bool)
    core[model.core_sample_indices_] = True
    return labels, core


def open3d_min_points_check() -> bool:
    """Open3D ``min_points`` == scikit-learn ``min_samples`` (the point itself counted)?"""
    import open3d as o3d
    from sklearn.cluster import DBSCAN
    from sklearn.metrics import adjusted_rand_score

    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1.5, size=(6000, 3))
    ok = True
    for m in (5, 10, 20):
        ours = np.asarray(
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).cluster_dbscan(
                eps=EPS_M, min_points=m
            )
        )
        ref = DBSCAN(eps=EPS_M, min_samples=m).fit_predict(pts)
        ok &= bool(np.array_equal(ours < 0, ref < 0)) and adjusted_rand_score(ref, ours) == 1.0
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=2_000_000, help="map size")
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds; best of each kept")
    parser.add_argument("--keep", action="store_true", help="keep the cached map in .bench-tmp/")
    args = parser.parse_args(argv)
    if args.points < 1000 or args.repeats < 1:
        parser.error("need --points >= 1000 and --repeats >= 1")
    exit_cleanly_on_sigterm()
    from sklearn.metrics import adjusted_rand_score

    result: dict[str, Any] = {"benchmark": "clustering", **machine_info()}
    BENCH_TMP.mkdir(exist_ok=True)
    above_path = BENCH_TMP / f"clustering-above-{os.getpid()}.npy"
    try:
        cloud, map_info = build_map(args.points)
        pts = cloud.astype(np.float64)
        result.update(points=len(pts), **map_info)

        # Rounds interleave the three, so that load from other work on the machine hits them alike.
        ours_runs: list[dict[str, Any]] = []
        o3d_runs: list[dict[str, Any]] = []
        pkg_times: list[float] = []
        impl, pkg_labels, pkg_core = "", None, None
        for round_ in range(args.repeats):
            log(f"round {round_ + 1}/{args.repeats}: ours, open3d, dbscan package ...")
            ours_runs.append(run_ours(pts))
            o3d_runs.append(run_open3d(pts))
            above = ours_runs[0]["above"]
            if round_ == 0:
                np.save(above_path, above)
            impl, seconds, pkg_labels, pkg_core = run_dbscan_pkg(above_path)
            pkg_times.append(seconds)
        assert pkg_labels is not None and pkg_core is not None
        ours = min(ours_runs, key=lambda r: r["ground_s"] + r["dbscan_s"])
        o3d_best = min(o3d_runs, key=lambda r: r["ground_s"] + r["dbscan_s"])
        for run in ours_runs[1:]:  # every run must give the same result
            if not (
                np.array_equal(run["labels"], ours["labels"]) and len(run["above"]) == len(above)
            ):
                raise SystemExit("ours is not deterministic")
        labels, core = ours["labels"], ours["core"]

        if len(above) <= SKLEARN_MAX_POINTS:
            log(f"reference: scikit-learn DBSCAN on the {len(above):,} non-ground points ...")
            ref_impl = "sklearn DBSCAN (exact)"
            ref_labels, ref_core = sklearn_dbscan(above)
        else:
            ref_impl, ref_labels, ref_core = impl, pkg_labels, pkg_core
        both_core = core & ref_core
        ari_core = float(adjusted_rand_score(ref_labels[both_core], labels[both_core]))
        ari_all = float(adjusted_rand_score(ref_labels, labels))
        pkg_both = core & pkg_core
        ours_s = ours["ground_s"] + ours["dbscan_s"]
        open3d_s = o3d_best["ground_s"] + o3d_best["dbscan_s"]
        pkg_s = min(pkg_times)
        our_dbscan_s = min(r["dbscan_s"] for r in ours_runs)
        sizes = np.bincount(labels[labels >= 0])
        result.update(
            non_ground_points=len(above),
            clusters=len(sizes),
            clusters_ge_2000=int(np.count_nonzero(sizes >= 2000)),
            ours_ground_s=round(ours["ground_s"], 3),
            ours_dbscan_s=round(ours["dbscan_s"], 3),
            ours_runs_s=[round(r["ground_s"] + r["dbscan_s"], 3) for r in ours_runs],
            ours_dbscan_runs_s=[round(r["dbscan_s"], 3) for r in ours_runs],
            open3d_ground_s=round(o3d_best["ground_s"], 3),
            open3d_dbscan_s=round(o3d_best["dbscan_s"], 3),
            open3d_runs_s=[round(r["ground_s"] + r["dbscan_s"], 3) for r in o3d_runs],
            open3d_non_ground_points=o3d_best["n_above"],
            open3d_clusters=o3d_best["n_clusters"],
            open3d_min_points_includes_self=open3d_min_points_check(),
            dbscan_pkg_impl=impl,
            dbscan_pkg_runs_s=[round(t, 3) for t in pkg_times],
            dbscan_pkg_vs_ours_dbscan=round(pkg_s / our_dbscan_s, 2),
            reference=ref_impl,
            core_mask_equal=bool(np.array_equal(core, ref_core)),
            noise_mask_equal=bool(np.array_equal(labels < 0, ref_labels < 0)),
            ari_core=round(ari_core, 6),
            ari_all=round(ari_all, 6),
            dbscan_pkg_core_flags_differing=int(np.count_nonzero(core != pkg_core)),
            dbscan_pkg_ari_core=round(
                float(adjusted_rand_score(pkg_labels[pkg_both], labels[pkg_both])), 6
            ),
            loadavg_1m_end=round(os.getloadavg()[0], 2),
        )
        result.update(
            ours_s=round(ours_s, 3),
            open3d_s=round(open3d_s, 3),
            speedup=round(open3d_s / ours_s, 2),
            dbscan_pkg_s=round(pkg_s, 3),
            ari=round(ari_core, 6),
        )
        log(
            f"ours {ours_s:.3f} s (ground {ours['ground_s']:.3f} + dbscan {ours['dbscan_s']:.3f}); "
            f"open3d {open3d_s:.3f} s (plane {o3d_best['ground_s']:.3f} + dbscan "
            f"{o3d_best['dbscan_s']:.3f}); speedup {open3d_s / ours_s:.2f}x; "
            f"{impl} {pkg_s:.3f} s vs our dbscan {our_dbscan_s:.3f} s; "
            f"ARI vs {ref_impl}: core {ari_core:.6f}, all {ari_all:.6f}"
        )
    finally:
        with contextlib.suppress(OSError):
            above_path.unlink()
        if not args.keep:
            with contextlib.suppress(OSError):
                map_path(args.points).unlink()
            with contextlib.suppress(OSError):
                BENCH_TMP.rmdir()
    emit(result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
