"""Benchmark: label recall and error per 1 m range bin to 15 m, and discovery across densities.

Two tables (issue 11 items 1 and 8), against the simulator's truth on a held-out random plot
(default 20 m, 15 stems, seed 7, drifted poses):

``--table labels`` (default): one recording (default 1280 x 720, every 5th frame) goes through the
pipeline with the app's default parameters (:func:`pipeline.evaluation.pipeline_run.run_pipeline`: fuse to
4.5 m, cluster, label every proposed cluster), which is BEFORE (the fused map's clusters only, as
before far discovery), and then through far discovery (:func:`pipeline.cluster.far_run.
find_far_trees`, 15 m) whose trees are labelled too: AFTER (near + far labels). A tree counts in a
frame when that frame shows it: at least ``--min-pixels`` trunk pixels (full-resolution equivalent;
the issue's ">= 30 trunk points") more than 0.5 m above its base, ray cast noise-free from the
true pose within 15 m. Per 1 m bin of its true horizontal range: ``recall`` (frames x trees shown
that have a label of a cluster matched to the tree; clusters are matched to stems by trunk centre
within 0.5 m, Hungarian), the label's centre error against the true trunk centre at breast height
in the true camera frame (p50, p95), the diameter error ``(dx + dy) / 2 - dbh`` (mean absolute),
and false labels (of clusters matched to no stem). Box bottoms against the true ground under the
tree, labels without points in the frame and without points in its sparsified scan (the
export's velodyne file, which drops them), far trees found and false.

Both tables also give the fused map's clustering as :mod:`benchmarks.quality` scores it
(``near_*``: recall over the trees observable within the fusion range, false clusters, DBH MAE,
the label error p95 under 5 m against the seen trunk surface) and far discovery's trees
(``far_*``: found, false, diameter MAE).

``--table clustering``: those figures for 1280 x 720 / 640 x 360 x every 5th / every 30th frame
of the same plot, one row each (``--width``/``--height``/``--stride`` of a ``labels`` run give one
of them with its bins).

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.labels [--table labels|clustering] [--width 1280 --height 720]
        [--stride 5] [--plot-size 20] [--trees 15] [--seed 7] [--min-pixels 30] [--keep]

The last line of stdout is one JSON object. Simulated folders go below ``.bench-tmp/`` and are
deleted afterwards unless ``--keep``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from app.services.clustering import ClusterParams
from app.services.labeling import LabelParams
from app.services.mapping import FuseParams
from benchmarks import emit, exit_cleanly_on_sigterm, log, machine_info, remove_scratch, scratch_dir
from benchmarks.quality import fusion_config, label_config, plot_config
from pipeline.cluster.far import FarCamera, FarTree
from pipeline.cluster.far_run import far_tree_feet, far_tree_hulls, find_far_trees
from pipeline.evaluation.detection import match_clusters
from pipeline.evaluation.labels import bottom_errors
from pipeline.evaluation.pipeline_run import PipelineRun, evaluate_run, run_pipeline
from pipeline.geometry.transforms import apply, invert
from pipeline.ingest.open import open_source
from pipeline.io.sequence.folder import read_sequence_folder
from pipeline.labels import FrameLabel, label_sequence
from pipeline.sim import SimConfig, build_scene, generate_sequence
from pipeline.sim.scene import BREAST_HEIGHT_M, Scene
from pipeline.sim.truth import seen_trunks
from pipeline.sparsify import SparsifyConfig, sparsify

Labels = tuple[tuple[FrameLabel, ...], ...]
EDGES = tuple(float(e) for e in range(16))


def _points(folder: Path, index: int) -> npt.NDArray[np.float32]:
    return open_source(folder).load_frame(index).points


def _camera(config: SimConfig) -> FarCamera:
    c = config.camera
    return FarCamera(c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.width_px, c.height_px,
                     stereo_baseline_m=c.baseline_m)  # fmt: skip


def far_labels(
    run: PipelineRun, config: SimConfig, log_: Any = log
) -> tuple[tuple[FarTree, ...], Labels, float]:
    """Far discovery on ``run``'s folder and the labels of its trees (cluster ids after the
    run's), and the seconds it took."""
    t0 = time.perf_counter()
    known = [c for c in run.clustering.clusters if c.geometry.trunk_xy is not None]
    known_xy = np.array([c.geometry.trunk_xy for c in known]).reshape(-1, 2)
    radius = np.array([max(c.geometry.box.dx, c.geometry.box.dy) / 2 for c in known])
    load = partial(_points, run.folder)
    found = find_far_trees(load, run.poses, _camera(config), known_xy=known_xy,
                           known_radius_m=radius)  # fmt: skip
    first = len(run.clustering.clusters)
    per_frame = label_sequence(
        far_tree_hulls(found.trees, first), run.poses, load, config=label_config(LabelParams()),
        feet=far_tree_feet(found.trees, first),
    )  # fmt: skip
    seconds = time.perf_counter() - t0
    log_(f"far discovery: {len(found.trees)} trees ({seconds:.0f} s)")
    return found.trees, per_frame, seconds


def _bins(
    per_frame: Labels,
    cluster_tree: dict[int, int],
    scene: Scene,
    poses_true: npt.NDArray[np.float64],
    shown: npt.NDArray[np.bool_],
) -> tuple[list[dict[str, Any]], dict[str, float]]:
    """Per 1 m bin: recall, centre and diameter errors, false labels (module docstring)."""
    centres = np.array([t.point_at_m(BREAST_HEIGHT_M / t.axis[2]) for t in scene.trees])
    dbh = np.array([t.dbh_m for t in scene.trees])
    n = len(EDGES) - 1
    shown_n, hit_n, false_n = np.zeros(n, int), np.zeros(n, int), np.zeros(n, int)
    errs: list[list[float]] = [[] for _ in range(n)]
    diam: list[list[float]] = [[] for _ in range(n)]
    for k, labels in enumerate(per_frame):
        local = apply(invert(poses_true[k]), centres)
        rng = np.hypot(local[:, 0], local[:, 1])
        b = np.searchsorted(EDGES, rng, side="right") - 1
        by_tree = {cluster_tree[f.cluster_id]: f for f in labels if f.cluster_id in cluster_tree}
        for f in labels:
            r = float(np.hypot(f.box.x, f.box.y))
            if f.cluster_id not in cluster_tree and r < EDGES[-1]:
                false_n[int(r)] += 1
        for t in np.flatnonzero(shown[k]):
            if not 0 <= b[t] < n:
                continue
            shown_n[b[t]] += 1
            label = by_tree.get(int(t))
            if label is None:
                continue
            hit_n[b[t]] += 1
            errs[b[t]].append(float(np.hypot(label.box.x - local[t, 0], label.box.y - local[t, 1])))
            diam[b[t]].append(abs((label.box.dx + label.box.dy) / 2 - dbh[t]))
    rows = []
    for i in range(n):
        e, d = np.array(errs[i]), np.array(diam[i])
        rows.append({
            "lo_m": EDGES[i], "hi_m": EDGES[i + 1], "shown": int(shown_n[i]),
            "labelled": int(hit_n[i]),
            "recall": round(hit_n[i] / shown_n[i], 3) if shown_n[i] else None,
            "centre_p50_m": round(float(np.percentile(e, 50)), 3) if len(e) else None,
            "centre_p95_m": round(float(np.percentile(e, 95)), 3) if len(e) else None,
            "diameter_mae_m": round(float(d.mean()), 3) if len(d) else None,
            "false": int(false_n[i]),
        })  # fmt: skip

    def recall(hi: int) -> float:
        return round(float(hit_n[:hi].sum() / max(1, shown_n[:hi].sum())), 3)

    def p95(lo: int, hi: int) -> float:
        e = np.concatenate([np.array(errs[i]) for i in range(lo, hi)] + [np.zeros(0)])
        return round(float(np.percentile(e, 95)), 3) if len(e) else float("nan")

    return rows, {"recall_lt10": recall(10), "recall_lt15": recall(15),
                  "centre_p95_lt5_m": p95(0, 5), "centre_p95_5_10_m": p95(5, 10),
                  "centre_p95_10_15_m": p95(10, 15)}  # fmt: skip


def _without_sparse_points(folder: Path, per_frame: Labels, config: SimConfig) -> int:
    """Labels with no point of the frame's sparsified scan (the export's velodyne file) inside:
    the export drops them (issue 11 item 3)."""
    c = config.camera
    empty = 0
    for k, labels in enumerate(per_frame):
        if not labels:
            continue
        sparse = sparsify(_points(folder, k), config=SparsifyConfig(), fx_px=c.fx_px,
                          image_width_px=c.width_px, cx_px=c.cx_px, cy_px=c.cy_px, fy_px=c.fy_px)  # fmt: skip
        xyz = np.asarray(sparse[:, :3], dtype=np.float64)
        empty += sum(not np.any(f.box.contains(xyz)) for f in labels)
    return empty


def _match(xy: Sequence[npt.ArrayLike], ids: Sequence[int], scene: Scene) -> dict[int, int]:
    trees_xy = np.array([[t.x_m, t.y_m] for t in scene.trees])
    matching = match_clusters(np.array(xy).reshape(-1, 2), trees_xy, 0.5)
    return {ids[c]: t for c, t in matching.tree_of().items()}


def labels_table(folder: Path, config: SimConfig, args: argparse.Namespace) -> dict[str, Any]:
    """BEFORE and AFTER per range bin (module docstring)."""
    scene = build_scene(config)
    run = run_pipeline(folder, fusion=fusion_config(FuseParams()),
                       cluster=ClusterParams().to_config(),
                       labels=label_config(LabelParams()), log=log)  # fmt: skip
    far, far_frames, far_seconds = far_labels(run, config)
    after = tuple(a + b for a, b in zip(run.per_frame, far_frames, strict=True))
    gt = read_sequence_folder(folder).ground_truth
    if gt is None or gt.poses_true is None:
        raise SystemExit(f"{folder}: not a simulated plot (no ground_truth/poses_true.txt)")
    scale = args.truth_scale
    truth_cam = config.camera.resized(round(config.camera.width_px * scale),
                                      round(config.camera.height_px * scale))  # fmt: skip
    t0 = time.perf_counter()
    seen = seen_trunks(scene, truth_cam, gt.poses_true, range_m=15.0, min_height_m=0.5)
    log(f"truth ray cast ({time.perf_counter() - t0:.0f} s)")
    shown = seen.pixels / scale**2 >= args.min_pixels
    near = run.clustering.proposed
    near_xy: list[npt.ArrayLike] = [c.geometry.box.center[:2] if c.geometry.trunk_xy is None
                                    else c.geometry.trunk_xy for c in near]  # fmt: skip
    near_ids = [c.label for c in near]
    first = len(run.clustering.clusters)
    before_map = _match(near_xy, near_ids, scene)
    after_map = _match(near_xy + [t.centre_xy for t in far],
                       near_ids + [first + i for i in range(len(far))], scene)  # fmt: skip
    near_truth = config.camera.resized(max(16, round(config.camera.width_px * scale)),
                                       max(16, round(config.camera.height_px * scale)))  # fmt: skip
    report = evaluate_run(run, scene, truth_camera=near_truth, log=log)
    before_rows, before = _bins(run.per_frame, before_map, scene, gt.poses_true, shown)
    after_rows, after_sum = _bins(after, after_map, scene, gt.poses_true, shown)
    feet = {t: (tree.x_m, tree.y_m, tree.base_z_m) for t, tree in enumerate(scene.trees)}
    bottom, _ = bottom_errors(after, after_map, feet, gt.poses_true)
    far_ids = {first + i for i in range(len(far))}
    dbh = np.array([t.dbh_m for t in scene.trees])
    far_matched = {c: t for c, t in after_map.items() if c in far_ids}
    print("range bin   BEFORE recall  centre p95   AFTER recall  centre p95  diam MAE  shown")
    for b, a in zip(before_rows, after_rows, strict=True):
        print(f"{a['lo_m']:4.0f}-{a['hi_m']:<4.0f} {b['recall']!s:>12} {b['centre_p95_m']!s:>11} "
              f"{a['recall']!s:>14} {a['centre_p95_m']!s:>11} {a['diameter_mae_m']!s:>9} "
              f"{a['shown']:6d}")  # fmt: skip
    matched_trees = set(after_map.values())
    return {
        "width": config.camera.width_px, "height": config.camera.height_px,
        "stride": config.frame_stride, "frames": report.frames, "map_points": report.map_points,
        "near_trees_observable": report.trees, "near_found": report.found,
        "near_recall": round(report.recall, 3), "near_proposed": report.proposed,
        "near_candidates": report.candidates, "near_false": report.false_clusters,
        "near_dbh_mae_m": round(report.dbh_mae_m, 3), "near_dbh_count": report.dbh_count,
        "near_label_err_m_lt5": round(report.label_err_m_lt5, 3),
        "trees_labelled": len(matched_trees), "gt_trees": report.gt_trees,
        "trees_shown": int(np.count_nonzero(shown.any(axis=0))),
        "before": before, "after": after_sum,
        "bottom_p95_m": round(float(np.percentile(np.abs(bottom), 95)), 3) if len(bottom) else None,
        "bottom_within_0_1": round(float(np.mean(np.abs(bottom) <= 0.1)), 3) if len(bottom) else None,
        "labels_without_points": sum(f.points_inside == 0 for fr in after for f in fr),
        "labels_without_sparse_points": _without_sparse_points(folder, after, config),
        "labels_before": sum(len(f) for f in run.per_frame),
        "labels_after": sum(len(f) for f in after),
        "far_trees": len(far),
        "far_false": len(far) - len(far_matched),
        "far_diameter_mae_m": round(float(np.mean([abs(far[c - first].diameter_m - dbh[t])
                                                   for c, t in far_matched.items()])), 3)
        if far_matched else None,
        "far_seconds": round(far_seconds, 1),
        "bins_before": before_rows, "bins_after": after_rows,
    }  # fmt: skip


def clustering_row(folder: Path, config: SimConfig, args: argparse.Namespace) -> dict[str, Any]:
    """Discovery figures of one recording (module docstring): the labels table without bins."""
    row = labels_table(folder, config, args)
    return {k: v for k, v in row.items() if not k.startswith("bins_")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--table", choices=("labels", "clustering"), default="labels")
    parser.add_argument("--plot-size", type=float, default=20.0, help="metres")
    parser.add_argument("--trees", type=int, default=15)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--stride", type=int, default=5)
    parser.add_argument("--min-pixels", type=float, default=30.0,
                        help="trunk pixels (full resolution) for a frame to show a tree")  # fmt: skip
    parser.add_argument("--truth-scale", type=float, default=0.5)
    parser.add_argument("--workers", type=int, default=1, help="simulator threads")
    parser.add_argument("--keep", action="store_true")
    parser.add_argument("--folder", type=Path, default=None,
                        help="(labels table) evaluate this folder, simulated with the same options")  # fmt: skip
    args = parser.parse_args(argv)
    exit_cleanly_on_sigterm()
    info = machine_info()
    if args.table == "labels":
        runs = [(args.width, args.height, args.stride)]
    else:
        runs = [(1280, 720, 5), (640, 360, 5), (1280, 720, 30), (640, 360, 30)]
    out: list[dict[str, Any]] = []
    for width, height, stride in runs:
        config = plot_config(layout="random", plot_size_m=args.plot_size, trees=args.trees,
                             seed=args.seed, width_px=width, height_px=height,
                             frame_stride=stride)  # fmt: skip
        folder = args.folder if args.table == "labels" and args.folder else scratch_dir("labels")
        try:
            if folder != args.folder:
                t0 = time.perf_counter()
                sim = generate_sequence(folder, config, overwrite=True, workers=args.workers)
                log(f"simulated {width}x{height}/{stride}: {sim.n_frames} frames "
                    f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
            row = (labels_table if args.table == "labels" else clustering_row)(folder, config, args)
        finally:
            if folder != args.folder and not args.keep:
                remove_scratch(folder)
        if args.table == "clustering":
            print({k: v for k, v in row.items()})
        out.append(row)
    result = out[0] if args.table == "labels" else {"rows": out}
    emit({"table": args.table, **result,
          "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
          "machine": info})  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
