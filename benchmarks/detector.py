"""Benchmark: the DBSCAN baseline, the BEV detector, PointRCNN and the tracker on a walk none saw.

The protocol of issue 12 by default. Setup, the product's way (the ``arborist`` CLI in a fresh data
directory below ``.bench-tmp/``, or ``--work DIR``):

1. ``arborist simulate`` two default plots (random layout, seeds ``--train-seeds``, default 1 and
   2), keeping every ``--stride``-th camera frame (default 20), at ``--width`` x ``--height``
   (default 1280 x 720);
2. per plot ``ingest``, ``fuse``, ``cluster``, ``review --accept-proposed``, ``labels --sparsify``
   (the app's default parameters): the labels are the product's own auto-labels;
3. ``arborist export`` both, the second plot as validation.

Training (timed): the BEV detector with :func:`pipeline.detectors.training.train` on the export for
``--max-minutes`` (default 15) on the CPU, ``--threads`` torch threads (default
``$ARBORIST_TORCH_THREADS``, else torch's one per core); PointRCNN for ``--pointrcnn-minutes`` (a
smoke run on the CPU; 0 skips it).

Evaluation: a walk of another seed and layout (``--eval-seed`` 11, ``--eval-layout rows``, its
first ``--eval-frames`` 600 camera frames: 30 kept), simulated the same way but never ingested or
labelled. Every kept frame goes, dense as recorded, to each detector (the trained ones sparsify it
as their export was, from the checkpoint); truth is :func:`pipeline.evaluation.truth.frame_truth`
(trees whose trunk the frame shows, true camera frame, diameter at breast height). Scoring is the
paper's protocol (:mod:`pipeline.evaluation.range_bins`: within 15 m, per-frame linear assignment
on the 2-D centre distance, 1 m cutoff). ``infer_ms_per_frame`` is the median wall time of
``detect`` on one dense frame with one torch thread (sparsification included for the trained
detectors); ``network_ms_per_frame`` the same from the sparse frame. The baseline's
``min_cluster_points`` (2,000 at 1280 x 720, the paper's) scales with the pixel count.

Tracking (issue 13): each detector's detections are tracked over the walk with the recording's
poses (``poses.txt``, as the product would) by :func:`pipeline.tracking.track_sequence` (tracks
deleted after the paper's 100 camera frames unseen: ``100 / stride`` kept frames), the
measurement noise ``R`` from the model's validation errors (its checkpoint's
``measurement_sd_m``; the tracker's default for the baseline); the tracks alive after each frame
are scored per frame like a detector (``tracker (NAME)``) and the tree map against the world's
trees (:func:`pipeline.evaluation.report.build_report`; ``report/`` holds its JSON, CSV and PNG).

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.detector [--keep] [--work DIR] [--max-minutes 15]
        [--threads N] [--pointrcnn-minutes 3] [--stride 20] [--width 1280 --height 720]

``--keep`` keeps the work folder (exports, walk, training runs, report). ``--reuse DIR`` skips the
setup and uses the export and walk a ``--keep`` run left in DIR: it trains again (the runs in
``DIR/bev`` and ``DIR/pointrcnn`` are replaced) and evaluates; with ``--no-train`` it only evaluates
the checkpoints already there. ``--export DIR`` trains on another export instead (e.g. one of
:mod:`benchmarks.truth_export`, for diagnosis; the result says so).

``--quick``: 640 x 360, 600 camera frames per walk (30 kept), clusters of 500 points (the
default 2,000 finds none in so few low-resolution frames), 2 training minutes, 1 PointRCNN
minute -- a check that everything runs. Progress goes to stderr; the last line of stdout is one
JSON object: per model ``model``, ``train_minutes``, ``device``, ``infer_ms_per_frame`` and per
1 m bin from 1 to 10 m ``matched``, ``false_positives``, ``missed``, ``median_diameter_error_m``,
``median_position_error_m`` (plus recall, precision, F1); per tracker the same and its
``tree_map`` scores; the targets' verdicts (``bev_targets``, ``tracker_targets``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from benchmarks import (
    emit,
    exit_cleanly_on_sigterm,
    log,
    machine_info,
    remove_scratch,
    scratch_dir,
)
from pipeline.baseline import BaselineConfig
from pipeline.detectors.base import Detector, TreeDetection
from pipeline.detectors.registry import FamilyUnavailable, baseline_detector, get_family
from pipeline.detectors.registry import load_detector as load_trained
from pipeline.detectors.training import EpochMetrics, TrainConfig, train
from pipeline.evaluation.range_bins import (
    FramePair,
    RangeBinConfig,
    RangeBinReport,
    evaluate_frames,
)
from pipeline.evaluation.report import EvaluationReport, build_report, write_report
from pipeline.evaluation.truth import frame_truth, world_trees
from pipeline.io.sequence.folder import read_poses, read_sequence_folder
from pipeline.tracking import FieldOfView, TrackerConfig, TrackingResult, track_sequence

#: The ``arborist`` command of this checkout (the interpreter running the benchmark, so that a
#: copy of the repository on PYTHONPATH runs its own code).
ARBORIST = [sys.executable, "-c", "import sys; from app.cli.main import main; sys.exit(main())"]
BINS = range(1, 10)  # [1, 2) ... [9, 10) m
#: Name of the training export in the benchmark's data directory (``data/exports/export``).
EXPORT_NAME = "export"


def cli(data_dir: Path, *args: str) -> None:
    """Run one ``arborist`` command in the benchmark's data directory."""
    env = {**os.environ, "ARBORIST_DATA_DIR": str(data_dir)}
    t0 = time.perf_counter()
    done = subprocess.run([*ARBORIST, *args], env=env, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"arborist {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}")
    last = done.stdout.strip().splitlines()[-1:] or [""]
    log(f"arborist {' '.join(args)} ({time.perf_counter() - t0:.0f} s): {last[0][:200]}")


def simulate(
    data_dir: Path,
    out: Path,
    seed: int,
    layout: str,
    args: argparse.Namespace,
    frames: int | None,
) -> None:
    extra = ["--frames", str(frames)] if frames else []
    cli(data_dir, "simulate", str(out), "--seed", str(seed), "--layout", layout,
        "--stride", str(args.stride), "--width", str(args.width), "--height", str(args.height),
        *extra)  # fmt: skip


def build_export(work: Path, data_dir: Path, args: argparse.Namespace) -> Path:
    names = []
    for seed in args.train_seeds:
        name = f"plot{seed}"
        folder = work / name
        simulate(data_dir, folder, seed, "random", args, args.frames)
        cli(data_dir, "ingest", str(folder), "--name", name)
        cluster = ["cluster", *(["--min-cluster-points", "500"] if args.quick else [])]
        for step in (["fuse"], cluster, ["review", "--accept-proposed"],
                     ["labels", "--sparsify"]):  # fmt: skip
            cli(data_dir, step[0], name, *step[1:])
        names.append(name)
    cli(data_dir, "export", *names, "--out", EXPORT_NAME, "--val", names[-1])
    return prepared_export(work)


def prepared_export(work: Path) -> Path:
    """The export a setup in ``work`` wrote (``data/exports/export``; ``export`` of older runs)."""
    for path in (work / "data" / "exports" / EXPORT_NAME, work / EXPORT_NAME):
        if path.is_dir():
            return path
    raise FileNotFoundError(f"no prepared export in {work} (data/exports/{EXPORT_NAME})")


def train_model(
    kind: str, export: Path, out: Path, minutes: float, args: argparse.Namespace
) -> tuple[Path, float, str, int]:
    """Train one family on the export for ``minutes``; its best checkpoint, training minutes,
    device and epochs. A run already in ``out`` is replaced."""
    if out.exists():
        shutil.rmtree(out)
    config = TrainConfig(family=kind, epochs=10_000, max_minutes=minutes, seed=args.seed,  # type: ignore[arg-type]
                         device="cpu", patience_epochs=None, num_threads=args.threads)  # fmt: skip
    log(f"{kind}: training for {minutes} min on {export}")

    def report(m: EpochMetrics) -> None:
        recall = [b.recall for b in m.bins[1:10]]
        diameter = [b.median_diameter_error_m for b in m.bins[1:10]]
        log(f"{kind} epoch {m.epoch} ({m.seconds:.0f} s, {m.elapsed_s / 60:.1f} of {minutes} "
            f"min): train {m.train_losses['total']:.3f} val {m.val_loss:.3f} recall 1-10 m "
            f"{' '.join('-' if math.isnan(r) else f'{r:.2f}' for r in recall)} diameter "
            f"{' '.join('-' if math.isnan(d) else f'{d:.3f}' for d in diameter)}")  # fmt: skip

    t0 = time.perf_counter()
    result = train([export], out, config, on_epoch=report, resume=False)
    minutes_taken = (time.perf_counter() - t0) / 60
    return result.checkpoint_best, minutes_taken, result.device, result.epochs


def reused_run(run: Path) -> tuple[Path, float, str, int] | None:
    """Checkpoint, training minutes, device and epochs of a finished run a --keep left behind."""
    best, metrics = run / "checkpoint_best.pt", run / "metrics.json"
    if not (best.is_file() and metrics.is_file()):
        return None
    data = json.loads(metrics.read_text())
    epochs = data["epochs"]
    return best, epochs[-1]["elapsed_s"] / 60, data["device"], len(epochs)


def rows_of(found: tuple[TreeDetection, ...]) -> list[list[float]]:
    return [[d.x_m, d.y_m, d.diameter_m] for d in found]


def bins_of(name: str, report: RangeBinReport) -> dict[str, Any]:
    """One method's per-range-bin figures, 1 to 10 m."""
    bins = {}
    for k in BINS:
        b = report.bins[k].as_dict()
        bins[f"{k}-{k + 1}m"] = {key: _round(b[key]) for key in (
            "matched", "false_positives", "missed", "median_diameter_error_m",
            "median_position_error_m", "recall", "precision", "f1")}  # fmt: skip
    return {"model": name, "bins": bins, "totals": report.totals()}


def score(name: str, found: list[tuple[TreeDetection, ...]], truth: list[Any]) -> dict[str, Any]:
    """The paper's per-range-bin figures of one model's detections on the evaluation frames."""
    report = evaluate_frames(
        (FramePair.of(rows_of(d), t) for d, t in zip(found, truth, strict=True)), RangeBinConfig()
    )
    return bins_of(name, report)


def run_detectors(
    folder: Any, detectors: dict[str, Detector]
) -> tuple[dict[str, list[tuple[TreeDetection, ...]]], dict[str, dict[str, float]]]:
    """Every frame through every detector, one frame in memory at a time; per model its
    detections and median milliseconds per dense frame (and per sparse frame where it has one)."""
    found: dict[str, list[tuple[TreeDetection, ...]]] = {name: [] for name in detectors}
    dense_ms: dict[str, list[float]] = {name: [] for name in detectors}
    sparse_ms: dict[str, list[float]] = {name: [] for name in detectors}
    for i in range(len(folder)):
        points = folder.load_frame(i).points
        for name, det in detectors.items():
            t0 = time.perf_counter()
            found[name].append(det.detect(points))
            dense_ms[name].append((time.perf_counter() - t0) * 1000)
            sparse_input = getattr(det, "sparse_input", None)
            if sparse_input is not None:
                sparse = sparse_input(points)
                t0 = time.perf_counter()
                det.detect(sparse)
                sparse_ms[name].append((time.perf_counter() - t0) * 1000)
    timing = {
        name: {"infer_ms_per_frame": round(statistics.median(dense_ms[name]), 1)}
        | (
            {"network_ms_per_frame": round(statistics.median(sparse_ms[name]), 1)}
            if sparse_ms[name]
            else {}
        )
        for name in detectors
    }
    return found, timing


def _round(v: Any) -> Any:
    if isinstance(v, float):
        return None if math.isnan(v) else round(v, 4)
    return v


def targets(bev: dict[str, Any], baseline: dict[str, Any]) -> dict[str, Any]:
    near = [f"{k}-{k + 1}m" for k in range(1, 7)]
    far = [f"{k}-{k + 1}m" for k in range(5, 10)]

    def fp_rate(b: dict[str, Any]) -> float:
        n = b["matched"] + b["false_positives"]
        return b["false_positives"] / n if n else math.nan

    def ok(values: list[bool]) -> bool:
        return all(values)

    return {
        "recall_ge_0.9_up_to_7m": ok([(bev["bins"][k]["recall"] or 0) >= 0.9 for k in near]),
        "false_positives_le_10pct_up_to_7m": ok([fp_rate(bev["bins"][k]) <= 0.1 for k in near]),
        "f1_above_baseline_past_5m": ok(
            [(bev["bins"][k]["f1"] or 0) > (baseline["bins"][k]["f1"] or 0) for k in far]
        ),
        "median_diameter_error_le_0.05m_up_to_7m": ok(
            [(bev["bins"][k]["median_diameter_error_m"] or 1) <= 0.05 for k in near]
        ),
        "ge_20_fps_one_core": bev["infer_ms_per_frame"] <= 50.0,
        "train_under_30_min": bev["train_minutes"] < 30.0,
    }


def track_all(
    eval_folder: Path,
    found: dict[str, list[tuple[TreeDetection, ...]]],
    detectors: dict[str, Detector],
    stride: int,
) -> tuple[dict[str, TrackingResult], dict[str, list[float]]]:
    """Each detector's detections tracked over the walk with the recording's poses; per tracker
    the measurement noise it used (the model's validation errors where recorded).

    The paper deletes a track after 100 camera frames (1.67 s at 60 Hz) without a detection; the
    walk keeps every ``stride``-th frame, so ``max_age_frames`` is ``100 / stride`` kept frames
    (the same time)."""
    max_age = max(1, round(TrackerConfig().max_age_frames / stride))
    _, poses = read_poses(eval_folder / "poses.txt")
    c = read_sequence_folder(eval_folder).calibration
    fov = FieldOfView.from_intrinsics(c.fx_px, c.image_width_px, RangeBinConfig().eval_range_m)
    results, noise = {}, {}
    for name, per_frame in found.items():
        measured = getattr(detectors[name], "measurement_sd_m", None)
        config = TrackerConfig(max_age_frames=max_age)
        if measured is not None:
            config = replace(config, measurement_sd_m=measured)
        results[f"tracker ({name})"] = track_sequence(dict(enumerate(per_frame)), poses, config,
                                                      fov=fov)  # fmt: skip
        noise[f"tracker ({name})"] = [round(v, 4) for v in config.measurement_sd_m]
    return results, noise


def tracker_rows(report: EvaluationReport, noise: dict[str, list[float]]) -> list[dict[str, Any]]:
    """Per tracker: its per-frame bins (as a detector's) and its tree map's scores."""
    rows = []
    for method in report.methods:
        if method.kind != "tracker":
            continue
        row = bins_of(method.name, method.bins)
        assert method.tree_map_eval is not None and method.tree_map_eval.near_path is not None
        row["tree_map"] = {
            "all": {k: _round(v) for k, v in method.tree_map_eval.all_trees.as_dict().items()},
            "within_7m_of_path": {
                k: _round(v) for k, v in method.tree_map_eval.near_path.as_dict().items()
            },
        }
        row["measurement_sd_m"] = noise[method.name]
        rows.append(row)
    return rows


def tracker_targets(
    trackers: list[dict[str, Any]], detectors: list[dict[str, Any]]
) -> dict[str, dict[str, bool]]:
    """Issue 13's acceptance, per tracker: more trees found at >= 5 m than any single-frame
    detector with fewer false trees (per-frame protocol, bins 5-10 m), and its tree map's
    median diameter error <= 0.05 m and position error <= 0.10 m near the path (7 m)."""
    far = [f"{k}-{k + 1}m" for k in range(5, 10)]

    def total(row: dict[str, Any], key: str) -> int:
        return sum(row["bins"][k][key] for k in far)

    best_found = max(total(d, "matched") for d in detectors)
    fewest_false = min(total(d, "false_positives") for d in detectors)
    out = {}
    for t in trackers:
        near = t["tree_map"]["within_7m_of_path"]
        out[t["model"]] = {
            "finds_more_trees_past_5m_than_any_detector": total(t, "matched") > best_found,
            "fewer_false_trees_past_5m_than_any_detector": total(t, "false_positives")
            < fewest_false,
            "tree_map_median_diameter_error_le_0.05m": (near["median_diameter_error_m"] or 1)
            <= 0.05,
            "tree_map_median_position_error_le_0.10m": (near["median_position_error_m"] or 1)
            <= 0.10,
        }
    return out


def baseline_fp_growth(baseline: dict[str, Any]) -> dict[str, Any]:
    """The baseline's false positives per detection below and past 5 m (issue 13: they grow)."""

    def rate(keys: list[str]) -> float | None:
        fp = sum(baseline["bins"][k]["false_positives"] for k in keys)
        n = fp + sum(baseline["bins"][k]["matched"] for k in keys)
        return round(fp / n, 4) if n else None

    near = rate([f"{k}-{k + 1}m" for k in range(1, 5)])
    far = rate([f"{k}-{k + 1}m" for k in range(5, 10)])
    return {"fp_rate_1_5m": near, "fp_rate_5_10m": far,
            "grows_past_5m": near is not None and far is not None and far > near}  # fmt: skip


def prepare(work: Path, args: argparse.Namespace) -> None:
    """The export and the evaluation walk in ``work`` (module docstring, steps 1-3)."""
    data_dir = work / "data"
    log(f"preparing {work}: two training plots at {args.width} x {args.height}, every "
        f"{args.stride}th frame, then the evaluation walk")  # fmt: skip
    build_export(work, data_dir, args)
    simulate(data_dir, work / "eval", args.eval_seed, args.eval_layout, args, args.eval_frames)


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--max-minutes", type=float, default=15.0)
    parser.add_argument("--pointrcnn-minutes", type=float, default=3.0, help="0 skips it")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads for training (default: $ARBORIST_TORCH_THREADS)")  # fmt: skip
    parser.add_argument("--stride", type=int, default=20)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--frames", type=int, default=None, help="camera frames per walk")
    parser.add_argument("--train-seeds", type=int, nargs=2, default=[1, 2])
    parser.add_argument(
        "--eval-frames",
        type=int,
        default=600,
        help="camera frames of the evaluation walk (600: 30 kept at stride 20)",
    )
    parser.add_argument("--eval-seed", type=int, default=11)
    parser.add_argument("--eval-layout", default="rows")
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument("--keep", action="store_true")
    parser.add_argument("--work", type=Path, default=None, help="work folder (default: scratch)")
    parser.add_argument("--reuse", type=Path, default=None,
                        help="skip the setup: train and evaluate on what a --keep run left there")  # fmt: skip
    parser.add_argument("--no-train", action="store_true",
                        help="with --reuse: evaluate the checkpoints already there")  # fmt: skip
    parser.add_argument("--export", type=Path, default=None,
                        help="train on this export instead of the prepared one")  # fmt: skip
    args = parser.parse_args()
    if args.no_train and not args.reuse:
        parser.error("--no-train needs --reuse DIR")
    if args.quick:
        args.width, args.height, args.frames = 640, 360, args.frames or 600
        args.max_minutes, args.pointrcnn_minutes = 2.0, min(args.pointrcnn_minutes, 1.0)
    return args


def main() -> None:
    args = parse_args()
    exit_cleanly_on_sigterm()
    info = machine_info()
    if args.reuse:
        work = args.reuse
    elif args.work:
        work = args.work
        work.mkdir(parents=True, exist_ok=True)
    else:
        work = scratch_dir("detector")
    t_start = time.perf_counter()
    try:
        eval_folder = work / "eval"
        prep_minutes: float | None = None
        if not args.reuse:
            prepare(work, args)
            prep_minutes = (time.perf_counter() - t_start) / 60
            log(f"setup took {prep_minutes:.1f} min")
        export = args.export or prepared_export(work)
        trained: list[tuple[str, Path, float, str, int]] = []
        kinds = ["bev"] + (["pointrcnn"] if args.pointrcnn_minutes > 0 else [])
        for kind in kinds:
            if args.no_train:
                found_run = reused_run(work / kind)
                if found_run is None:
                    log(f"{kind}: no finished run in {work / kind}")
                else:
                    trained.append((kind, *found_run))
                continue
            try:
                get_family(kind)
            except FamilyUnavailable as exc:
                log(f"{kind} skipped: {exc}")
                continue
            minutes = args.max_minutes if kind == "bev" else args.pointrcnn_minutes
            trained.append((kind, *train_model(kind, export, work / kind, minutes, args)))

        folder = read_sequence_folder(eval_folder)
        truth_of = frame_truth(eval_folder)
        truth = [truth_of[i].trees for i in range(len(folder))]
        log(f"evaluating on {len(folder)} frames, {sum(len(t) for t in truth)} trees shown")
        torch.set_num_threads(1)
        c = folder.calibration
        min_points = round(2000 * args.width * args.height / (1280 * 720))
        base_config = BaselineConfig(min_cluster_points=min_points)
        detectors: dict[str, Detector] = {"baseline": baseline_detector(base_config)}
        for kind, ckpt, *_ in trained:
            detectors[kind] = load_trained(
                ckpt, "cpu", intrinsics=(c.fx_px, c.fy_px, c.cx_px, c.cy_px)
            )
        found, timing = run_detectors(folder, detectors)
        rows = [score("baseline", found["baseline"], truth)]
        rows[0].update(train_minutes=0.0, device="cpu", epochs=0, **timing["baseline"],
                       min_cluster_points=min_points)  # fmt: skip
        for kind, _, minutes, device, epochs in trained:
            row = score(kind, found[kind], truth)
            row.update(train_minutes=round(minutes, 2), device=device, epochs=epochs,
                       **timing[kind])  # fmt: skip
            rows.append(row)

        log("tracking each detector's detections over the walk")
        tracking, noise = track_all(eval_folder, found, detectors, args.stride)
        _, poses = read_poses(eval_folder / "poses.txt")
        report = build_report(
            truth={i: truth_of[i] for i in range(len(folder))},
            detections={name: dict(enumerate(per_frame)) for name, per_frame in found.items()},
            tracking=tracking, world_truth=world_trees(eval_folder), path_xy=poses[:, :2, 3],
            title="benchmarks.detector: evaluation walk",
        )  # fmt: skip
        write_report(work / "report", report)
        trackers = tracker_rows(report, noise)
        result: dict[str, Any] = {
            "benchmark": "detector", "quick": args.quick, "models": rows, "trackers": trackers,
            "eval": {"seed": args.eval_seed, "layout": args.eval_layout, "frames": len(folder),
                     "camera_frames": args.eval_frames,
                     "trees_in_plot": len(world_trees(eval_folder))},
            "train": {"seeds": args.train_seeds, "stride": args.stride,
                      "size": [args.width, args.height], "frames_per_walk": args.frames,
                      "export": str(export), "own_export": args.export is None,
                      "threads": args.threads or os.environ.get("ARBORIST_TORCH_THREADS")},
            "prep_minutes": None if prep_minutes is None else round(prep_minutes, 1),
            "loadavg_1m_end": round(os.getloadavg()[0], 2), **info,
        }  # fmt: skip
        bev = next((r for r in rows if r["model"] == "bev"), None)
        if bev is not None:
            result["bev_targets"] = targets(bev, rows[0])
        result["tracker_targets"] = tracker_targets(trackers, rows)
        result["baseline_false_positives"] = baseline_fp_growth(rows[0])
        for r in rows + trackers:
            log(f"{r['model']}: " + " | ".join(
                f"{k} R {v['recall']} P {v['precision']} dD {v['median_diameter_error_m']}"
                for k, v in r["bins"].items()))  # fmt: skip
        emit(result)
    finally:
        if args.keep or args.reuse or args.work:
            log(f"kept {work}")
        else:
            remove_scratch(work)


if __name__ == "__main__":
    sys.exit(main())
