"""Benchmark: tree-detection and label quality of the pipeline with the app's default parameters.

Simulates a seeded full plot (default: the paper's test site, two rows of trees along a 36 m path
on a 40 m plot plus 34 random background stems, 1280 x 720, every fifth frame, drifted poses;
``--layout random`` for a random plot), then runs the pipeline on it exactly as the app would
with the DEFAULT parameters of its services -- ``FuseParams()``, ``ClusterParams()`` and
``LabelParams()`` converted to pipeline configurations as the services convert them -- and
scores it against the simulator's ground truth (:mod:`pipeline.evaluation.pipeline_run`): recall over the
observable trees, false clusters, DBH errors and per-frame label errors per range bin.

The acceptance targets: recall >= 0.97, false_rate <= 0.02, label_err_m_lt5 < 0.1 m: the 95th
percentile, over the (frame, tree) pairs nearer than 5 m, of the label error
``max(|dcx|, |dcy|, |ddx|, |ddy|)`` -- the largest absolute difference of the box centres' x and
y and of the x and y extents in the frame's camera frame, label (estimated pose, fused map)
against truth (true pose, seen trunk surface; :mod:`pipeline.evaluation.labels`).

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.quality [--layout rows|random] [--plot-size 40] [--trees 34]
        [--seed 11] [--width 1280 --height 720] [--stride 5] [--truth-scale 0.5] [--keep]

Progress goes to stderr, the report to stdout, and the last line of stdout is one JSON object
(``trees``, ``found``, ``recall``, ``false_clusters``, ``false_rate``, ``label_err_m_lt5``,
``dbh_mae_m`` and more). The simulated folder (some 5 GB at 720p, no colours or label arrays) is
written below ``.bench-tmp/`` and deleted afterwards unless ``--keep``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from app.services.clustering import ClusterParams
from app.services.labeling import LabelParams
from app.services.mapping import FuseParams
from benchmarks import emit, exit_cleanly_on_sigterm, log, machine_info, remove_scratch, scratch_dir
from pipeline.evaluation.pipeline_run import QualityReport, evaluate_run, run_pipeline
from pipeline.labels import LabelConfig
from pipeline.mapping.fusion import FusionConfig
from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, build_scene, generate_sequence


def fusion_config(params: FuseParams) -> FusionConfig:
    """``FusionConfig`` of ``params``, as ``app.services.mapping.fuse_sequence`` builds it."""
    return FusionConfig(
        voxel_m=params.voxel_m,
        max_range_m=params.max_range_m,
        min_range_m=params.min_range_m,
        min_observations=params.min_observations,
        weighting=params.weighting,  # type: ignore[arg-type]
    )


def label_config(params: LabelParams) -> LabelConfig:
    """``LabelConfig`` of ``params``, as ``app.services.labeling.generate_labels`` builds it."""
    return LabelConfig(max_range_m=params.max_range_m, min_points_inside=params.min_points_inside)


def plot_config(
    *,
    layout: str = "rows",
    plot_size_m: float = 40.0,
    trees: int = 34,
    seed: int = 11,
    width_px: int = 1280,
    height_px: int = 720,
    frame_stride: int = 5,
    n_frames: int | None = None,
    drift: bool = True,
) -> SimConfig:
    """The benchmark plot: ``trees`` background stems (rows layout) or stems (random layout)."""
    if layout == "rows":
        scene = SceneConfig(layout="rows", plot_size_m=plot_size_m, row_background_trees=trees)
    else:
        scene = SceneConfig(layout="random", plot_size_m=plot_size_m, n_trees=trees)
    config = SimConfig(
        seed=seed,
        scene=scene,
        camera=CameraIntrinsics().resized(width_px, height_px),
        frame_stride=frame_stride,
        n_frames=n_frames,
        write_colors=False,  # not used by the geometry; saves a fifth of the disk
        write_labels=False,  # the ground truth is ray cast again (pipeline.sim.truth)
    )
    return config if drift else replace(config, drift=None)


def print_report(report: QualityReport) -> None:
    """The human-readable report (stdout)."""
    print(f"trees (observable / in plot): {report.trees} / {report.gt_trees}")
    print(f"proposed clusters: {report.proposed} (candidates: {report.candidates})")
    print(f"found: {report.found}  recall: {report.recall:.3f}  false clusters: "
          f"{report.false_clusters} ({report.false_rate:.1%}) at {report.false_cluster_xy}  "
          f"on unobservable trees: {report.extra}  missed: {report.missed_tree_ids}")  # fmt: skip
    print(f"DBH: MAE {report.dbh_mae_m:.3f} m, bias {report.dbh_bias_m:+.3f} m "
          f"over {report.dbh_count} trees")  # fmt: skip
    print(f"box bottoms - true ground: p95 {report.bottom_p95_m:.3f} m, max "
          f"{report.bottom_max_m:.3f} m over {report.bottom_pairs} labels")  # fmt: skip
    print("label error, max |d centre x, y| and |d extent x, y| (m), per range bin:")
    for s in report.bins:
        print(f"  {s['lo_m']:4.0f}-{s['hi_m']:<4.0f} pairs {s['count']:6d}  p50 {s['p50_m']:.3f}  "
              f"p95 {s['p95_m']:.3f}  max {s['max_m']:.3f}  centre p95 {s['centre_p95_m']:.3f}  "
              f"missing {s['missing']}  false {s['false']}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--layout", choices=("rows", "random"), default="rows")
    parser.add_argument("--plot-size", type=float, default=40.0, help="metres")
    parser.add_argument("--trees", type=int, default=34,
                        help="background stems (rows) or all stems (random)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--stride", type=int, default=5, help="keep every n-th camera frame")
    parser.add_argument("--frames", type=int, default=None, help="camera frames (default: walk)")
    parser.add_argument("--truth-scale", type=float, default=0.5,
                        help="resolution of the ground-truth ray cast relative to the camera")  # fmt: skip
    parser.add_argument("--no-drift", action="store_true", help="poses.txt = the true poses")
    parser.add_argument("--workers", type=int, default=2, help="simulator threads")
    parser.add_argument("--keep", action="store_true", help="keep the simulated folder")
    parser.add_argument("--folder", type=Path, default=None,
                        help="evaluate this folder (simulated earlier with the same options)")  # fmt: skip
    args = parser.parse_args(argv)
    exit_cleanly_on_sigterm()
    info = machine_info()
    config = plot_config(
        layout=args.layout, plot_size_m=args.plot_size, trees=args.trees, seed=args.seed,
        width_px=args.width, height_px=args.height, frame_stride=args.stride,
        n_frames=args.frames, drift=not args.no_drift,
    )  # fmt: skip
    truth = config.camera.resized(max(16, round(args.width * args.truth_scale)),
                                  max(16, round(args.height * args.truth_scale)))  # fmt: skip
    folder = args.folder or scratch_dir("quality")
    seconds: dict[str, float] = {}
    try:
        if args.folder is None:
            t0 = time.perf_counter()
            sim = generate_sequence(folder, config, overwrite=True, workers=args.workers)
            seconds["simulate"] = round(time.perf_counter() - t0, 1)
            log(f"simulated {sim.n_frames} frames, {sim.n_trees} trees ({seconds['simulate']} s)")
        run = run_pipeline(folder, fusion=fusion_config(FuseParams()),
                           cluster=ClusterParams().to_config(),
                           labels=label_config(LabelParams()), log=log)  # fmt: skip
        report = evaluate_run(run, build_scene(config), truth_camera=truth, log=log)
    finally:
        if args.folder is None and not args.keep:
            remove_scratch(folder)
        elif args.folder is None:
            log(f"kept {folder}")
    print_report(report)
    summary = report.summary()
    summary["seconds"] = {**seconds, **summary["seconds"]}
    emit({**summary, "config": {k: v for k, v in vars(args).items() if k != "folder"},
          "machine": info})  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
