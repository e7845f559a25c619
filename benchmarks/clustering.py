"""Benchmark: ground removal + DBSCAN on the maps users have, against Open3D and the ``dbscan``
package, one JSON row per map.

Maps (:mod:`benchmarks.maps`): ``dense-2m`` and ``dense-4m`` (synthetic plots with dense
understory, bushes and foliage, 2 M and 4 M points), ``tls-pine`` (the real terrestrial scan in
``../shared/realdata/forest``, when present), ``simulated-2m`` (the project's own simulator and
fusion: the benchmark's earlier map).

Timed per map, in interleaved rounds (the order rotates each round, so that load from other work
on the machine hits all alike; best of ``--repeats`` kept), inputs float64 in memory:

* ``ours``: :func:`pipeline.ground.ransac.ransac_ground` (1000 iterations, 0.5 m) + selecting the
  non-ground points + :func:`pipeline.cluster.dbscan.dbscan` (eps 0.1 m, min_samples 10).
* ``open3d``: ``segment_plane(distance_threshold=0.5, ransac_n=3, num_iterations=1000)`` +
  ``select_by_index(inliers, invert=True)`` + ``cluster_dbscan(eps=0.1, min_points=10)``
  (``min_points`` counts the point itself, as ``min_samples`` does: checked on a small cloud).
* ``dbscan_pkg``: ``dbscan.DBSCAN`` (Wang, Gu and Shun 2020, exact parallel grid DBSCAN) on *our*
  non-ground points, same eps and min_samples, in a child process per round (its worker threads
  keep spinning after it returns and would slow down the next round).

The comparators are the real packages of the ``bench`` extra; each row names them with their
versions. A missing one stops the benchmark before anything is timed: ``<name> is not installed:
pip install -e '.[bench]'`` (exit status 2). Nothing is ever measured in its place.

Correctness per map: ``ari_core``, the adjusted Rand index of our labels against scikit-learn's
exact DBSCAN on the same points over the points core for both (required >= 0.999), with
``core_mask_equal`` and ``noise_mask_equal``; the package's agreement (it is not quite exact: it
calls a few points non-core that have ``min_samples`` neighbours). Memory: the peak RSS each
DBSCAN adds, in a child process of its own, on its second full run (allocator retention included),
and the bound of our live arrays (:func:`pipeline.cluster.dbscan.dbscan_memory_bytes`). The
package is timed in a fresh child process per round after a warm-up on 1,000 points (its thread
pool started), ours in the benchmark's process (compiled kernels loaded). Once per
run, numba's compile time: the first call with an empty cache (cold) and with the cache written
(warm: what every CLI call pays).

Targets per row (``targets_met``): ground + clustering >= 2.5x faster than Open3D, DBSCAN no slower
than the package, ``ari_core`` >= 0.999.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.clustering [--maps dense-2m,dense-4m,tls-pine,simulated-2m]
        [--repeats 3] [--keep] [--skip-compile]

Each map's row is printed as one JSON line when it is done; the last line is one JSON object with
all rows and the machine.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import importlib.util
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks import BENCH_TMP, REPO_ROOT, emit, exit_cleanly_on_sigterm, log, machine_info
from benchmarks import maps as bench_maps
from pipeline.cluster.dbscan import dbscan, dbscan_memory_bytes
from pipeline.cluster.dbscan_grid import build_grid
from pipeline.ground.ransac import ransac_ground

EPS_M = 0.1
MIN_SAMPLES = 10
PLANE_DISTANCE_M = 0.5
PLANE_ITERATIONS = 1000
SIM_POINTS = 2_000_000
#: (import name, distribution name) of the comparators: the ``bench`` extra.
COMPARATORS = (("open3d", "open3d"), ("dbscan", "dbscan"))
TARGET_SPEEDUP_VS_OPEN3D = 2.5
TARGET_DBSCAN_VS_PKG = 1.0
TARGET_ARI = 0.999

FloatArray = npt.NDArray[np.float64]
MapResult = tuple[npt.NDArray[np.float32] | None, dict[str, Any]]


def _dense(points: int, seed: int) -> Callable[[float], MapResult]:
    def make(scale: float) -> MapResult:
        cloud = bench_maps.dense_forest(round(points * scale), seed=seed)
        return cloud, {"map_kind": "synthetic dense forest", "map_seed": seed}

    return make


def _tls(scale: float) -> MapResult:
    return bench_maps.real_tls_plot(), {"map_kind": "real TLS scan (TreeLS pine_plot.laz)"}


def _simulated(scale: float) -> MapResult:
    cloud, info = bench_maps.simulated_plot(SIM_POINTS)
    return cloud, {"map_kind": "simulated + fused (the project's simulator)", **info}


MAPS: dict[str, Callable[[float], MapResult]] = {
    "dense-2m": _dense(2_000_000, seed=0),
    "dense-4m": _dense(4_000_000, seed=1),
    "tls-pine": _tls,
    "simulated-2m": _simulated,
}


def comparator_versions() -> dict[str, str]:
    """Version of each comparator; exits with status 2 naming the first missing one."""
    versions = {}
    for module, dist in COMPARATORS:
        try:
            found = importlib.util.find_spec(module) is not None
            version = importlib.metadata.version(dist)
        except (ImportError, ValueError, importlib.metadata.PackageNotFoundError):
            found = False
        if not found:
            print(f"{dist} is not installed: pip install -e '.[bench]'", file=sys.stderr)
            raise SystemExit(2)
        versions[dist] = version
    return versions


def run_ours(pts: FloatArray) -> dict[str, Any]:
    t0 = time.perf_counter()
    plane = ransac_ground(pts)
    above = pts[~plane.ground]
    t1 = time.perf_counter()
    result = dbscan(above, eps_m=EPS_M, min_samples=MIN_SAMPLES)
    t2 = time.perf_counter()
    return {"ground_s": t1 - t0, "dbscan_s": t2 - t1, "above": above, "result": result}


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


def _peak_rss_reset() -> None:
    """Reset this process's peak RSS (``VmHWM``) to its current RSS (Linux >= 4.0)."""
    Path("/proc/self/clear_refs").write_text("5")


def _peak_rss_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmHWM in /proc/self/status")


def child_dbscan(path: str, which: str, memory: bool = False) -> dict[str, Any]:
    """In a fresh process: one DBSCAN (``ours`` or ``pkg``) of the points at ``path`` after a
    warm-up on 1,000 of them (our compiled kernels loaded, the package's thread pool started);
    seconds, labels and core mask. With ``memory``, a first full run before the measured one, and
    the peak RSS the measured run added (bytes): the steady state of a process that clusters maps,
    allocator retention included."""
    import psutil

    above = np.load(path)
    if which == "pkg":
        from dbscan import DBSCAN as pkg_dbscan  # noqa: N811

        def run(points: FloatArray) -> tuple[Any, Any]:
            return pkg_dbscan(points, eps=EPS_M, min_samples=MIN_SAMPLES)
    else:

        def run(points: FloatArray) -> tuple[Any, Any]:
            result = dbscan(points, eps_m=EPS_M, min_samples=MIN_SAMPLES)
            return result.labels, result.core

    run(above[:1000])
    if memory:
        run(above)
    _peak_rss_reset()
    before = psutil.Process().memory_info().rss
    t0 = time.perf_counter()
    labels, core = run(above)
    seconds = time.perf_counter() - t0
    return {
        "seconds": seconds,
        "labels": np.asarray(labels),
        "core": np.asarray(core, dtype=bool),
        "extra_bytes": max(0, _peak_rss_bytes() - before),
    }


def in_child(path: Path, which: str, memory: bool = False) -> dict[str, Any]:
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as ex:
        return ex.submit(child_dbscan, str(path), which, memory).result()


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
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        ours = np.asarray(cloud.cluster_dbscan(eps=EPS_M, min_points=m))
        ref = DBSCAN(eps=EPS_M, min_samples=m).fit_predict(pts)
        ok &= bool(np.array_equal(ours < 0, ref < 0)) and adjusted_rand_score(ref, ours) == 1.0
    return ok


def compile_times() -> dict[str, Any]:
    """numba's cost on the first call of a fresh process: with an empty cache, then cached."""
    code = (
        "import time; t = time.perf_counter(); import numpy as np; "
        "from pipeline.cluster.dbscan import dbscan; "
        "dbscan(np.random.default_rng(0).uniform(0, 1, (2000, 3))); "
        "print(time.perf_counter() - t)"
    )
    figures: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="numba-cache-", dir=BENCH_TMP) as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for name in ("cold", "warm", "warm_again"):
            done = subprocess.run(
                [sys.executable, "-c", code], cwd=REPO_ROOT, env=env, capture_output=True,
                text=True, check=True, timeout=600,
            )  # fmt: skip
            figures[f"first_call_{name}_s"] = round(float(done.stdout.strip()), 3)
    return figures


def bench_map(name: str, cloud: npt.NDArray[np.float32], repeats: int) -> dict[str, Any]:
    from sklearn.metrics import adjusted_rand_score

    pts = cloud.astype(np.float64)
    above_path = BENCH_TMP / f"clustering-above-{os.getpid()}.npy"
    row: dict[str, Any] = {"map": name, "points": len(pts)}
    ours_runs: list[dict[str, Any]] = []
    o3d_runs: list[dict[str, Any]] = []
    pkg_runs: list[dict[str, Any]] = []
    load = [round(os.getloadavg()[0], 2)]
    try:
        for round_ in range(repeats):
            order = ["ours", "open3d", "pkg"]
            if round_:  # ours first in the first round: the package needs our non-ground points
                order = order[round_ % 3 :] + order[: round_ % 3]
            log(f"{name}: round {round_ + 1}/{repeats}: {', '.join(order)} ...")
            for which in order:
                if which == "ours":
                    ours_runs.append(run_ours(pts))
                    if len(ours_runs) == 1:
                        np.save(above_path, ours_runs[0]["above"])
                elif which == "open3d":
                    o3d_runs.append(run_open3d(pts))
                else:
                    pkg_runs.append(in_child(above_path, "pkg"))
            load.append(round(os.getloadavg()[0], 2))
        memory = in_child(above_path, "ours", memory=True)
        pkg_memory = in_child(above_path, "pkg", memory=True)
    finally:
        with contextlib.suppress(OSError):
            above_path.unlink()
    above = ours_runs[0]["above"]
    result = ours_runs[0]["result"]
    for run in ours_runs[1:]:
        if not np.array_equal(run["result"].labels, result.labels):
            raise SystemExit(f"{name}: ours is not deterministic")
    if not np.array_equal(memory["labels"], result.labels):
        raise SystemExit(f"{name}: ours in a child process gave other labels")
    labels, core = result.labels, result.core
    log(f"{name}: reference: scikit-learn DBSCAN on the {len(above):,} non-ground points ...")
    ref_labels, ref_core = sklearn_dbscan(above)
    both = core & ref_core
    pkg = min(pkg_runs, key=lambda r: r["seconds"])
    pkg_both = core & pkg["core"]
    best = min(ours_runs, key=lambda r: r["ground_s"] + r["dbscan_s"])
    o3d_best = min(o3d_runs, key=lambda r: r["ground_s"] + r["dbscan_s"])
    ours_s = best["ground_s"] + best["dbscan_s"]
    open3d_s = o3d_best["ground_s"] + o3d_best["dbscan_s"]
    ours_dbscan_s = min(r["dbscan_s"] for r in ours_runs)
    pkg_s = pkg["seconds"]
    ari_core = float(adjusted_rand_score(ref_labels[both], labels[both]))
    n_cells = build_grid(above, EPS_M).n_cells
    row.update(
        non_ground_points=len(above),
        clusters=result.n_clusters,
        core_points=int(core.sum()),
        ours_s=round(ours_s, 3),
        ours_ground_s=round(best["ground_s"], 3),
        ours_dbscan_s=round(ours_dbscan_s, 3),
        open3d_s=round(open3d_s, 3),
        open3d_ground_s=round(o3d_best["ground_s"], 3),
        open3d_dbscan_s=round(o3d_best["dbscan_s"], 3),
        open3d_non_ground_points=o3d_best["n_above"],
        open3d_clusters=o3d_best["n_clusters"],
        dbscan_pkg_s=round(pkg_s, 3),
        speedup_vs_open3d=round(open3d_s / ours_s, 2),
        dbscan_speedup_vs_pkg=round(pkg_s / ours_dbscan_s, 2),
        ours_runs_s=[round(r["ground_s"] + r["dbscan_s"], 3) for r in ours_runs],
        ours_dbscan_runs_s=[round(r["dbscan_s"], 3) for r in ours_runs],
        open3d_runs_s=[round(r["ground_s"] + r["dbscan_s"], 3) for r in o3d_runs],
        dbscan_pkg_runs_s=[round(r["seconds"], 3) for r in pkg_runs],
        reference="scikit-learn DBSCAN (exact, kd_tree)",
        ari_core=round(ari_core, 6),
        ari_all=round(float(adjusted_rand_score(ref_labels, labels)), 6),
        core_mask_equal=bool(np.array_equal(core, ref_core)),
        noise_mask_equal=bool(np.array_equal(labels < 0, ref_labels < 0)),
        dbscan_pkg_ari_core=round(
            float(adjusted_rand_score(pkg["labels"][pkg_both], labels[pkg_both])), 6
        ),
        dbscan_pkg_core_flags_differing=int(np.count_nonzero(core != pkg["core"])),
        ours_dbscan_peak_extra_mib=round(memory["extra_bytes"] / 2**20, 1),
        dbscan_pkg_peak_extra_mib=round(pkg_memory["extra_bytes"] / 2**20, 1),
        ours_dbscan_live_arrays_bound_mib=round(
            dbscan_memory_bytes(len(above), n_cells, MIN_SAMPLES) / 2**20, 1
        ),
        grid_cells=n_cells,
        loadavg_1m_rounds=load,
    )
    row["targets_met"] = bool(
        row["speedup_vs_open3d"] >= TARGET_SPEEDUP_VS_OPEN3D
        and pkg_s / ours_dbscan_s >= TARGET_DBSCAN_VS_PKG
        and ari_core >= TARGET_ARI
    )
    log(
        f"{name}: ours {ours_s:.3f} s (ground {best['ground_s']:.3f} + dbscan "
        f"{best['dbscan_s']:.3f}); open3d {open3d_s:.3f} s: {open3d_s / ours_s:.2f}x; dbscan "
        f"package {pkg_s:.3f} s vs ours {ours_dbscan_s:.3f} s: {pkg_s / ours_dbscan_s:.2f}x; "
        f"ARI core {ari_core:.6f}"
    )
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--maps", default=",".join(MAPS), help="comma-separated, of: " + ", ".join(MAPS)
    )
    parser.add_argument("--repeats", type=int, default=3, help="timed rounds; best of each kept")
    parser.add_argument("--keep", action="store_true", help="keep the cached simulated map")
    parser.add_argument("--skip-compile", action="store_true", help="do not time numba's compile")
    parser.add_argument(
        "--scale", type=float, default=1.0, help="fraction of the dense maps' points (quick runs)"
    )
    args = parser.parse_args(argv)
    names = [m for m in args.maps.split(",") if m]
    unknown = sorted(set(names) - set(MAPS))
    if unknown or not names or args.repeats < 1 or not 0 < args.scale <= 1:
        parser.error(
            f"unknown maps {unknown}" if unknown else "need maps, --repeats >= 1, 0 < --scale <= 1"
        )
    versions = comparator_versions()
    exit_cleanly_on_sigterm()
    import numba

    summary: dict[str, Any] = {"benchmark": "clustering", **machine_info()}
    summary.update(
        comparators={
            "ground_clustering": f"open3d {versions['open3d']} segment_plane + cluster_dbscan",
            "dbscan": f"dbscan {versions['dbscan']} (Wang, Gu, Shun 2020)",
        },
        numba=numba.__version__,
        dense_map_scale=args.scale,
        numba_threads=numba.get_num_threads(),
        eps_m=EPS_M,
        min_samples=MIN_SAMPLES,
        open3d_min_points_includes_self=open3d_min_points_check(),
    )
    BENCH_TMP.mkdir(exist_ok=True)
    rows: list[dict[str, Any]] = []
    try:
        if not args.skip_compile:
            log("numba: first calls with an empty cache, then cached ...")
            summary["numba_compile"] = compile_times()
        dbscan(np.zeros((10, 3)))  # load the cached kernels before anything is timed
        for name in names:
            cloud, info = MAPS[name](args.scale)
            if cloud is None:
                row: dict[str, Any] = {"map": name, "skipped": "../shared/realdata is absent"}
            else:
                row = {**bench_map(name, cloud, args.repeats), **info}
                row["comparators"] = summary["comparators"]
            emit(row)
            rows.append(row)
    finally:
        if not args.keep:
            with contextlib.suppress(OSError):
                bench_maps.simulated_plot_path(SIM_POINTS).unlink()
        with contextlib.suppress(OSError):
            BENCH_TMP.rmdir()
    measured = [r for r in rows if "skipped" not in r]
    summary.update(
        rows=rows,
        all_targets_met=bool(measured) and all(r["targets_met"] for r in measured),
        loadavg_1m_end=round(os.getloadavg()[0], 2),
    )
    emit(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
