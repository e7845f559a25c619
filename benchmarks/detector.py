"""Benchmark: the DBSCAN baseline, the BEV detector and PointRCNN on a walk none of them saw.

Setup, the product's way (the ``arborist`` CLI in a fresh data directory below ``.bench-tmp/``):

1. ``arborist simulate`` two default plots (random layout, seeds ``--train-seeds``, default 1 and
   2), keeping every ``--stride``-th camera frame (default 20), at ``--width`` x ``--height``;
2. per plot ``ingest``, ``fuse``, ``cluster``, ``review --accept-proposed``, ``labels --sparsify``
   (the app's default parameters);
3. ``arborist export`` both, the second plot as validation.

Training (timed): the BEV detector with :func:`pipeline.detectors.training.train` on the export,
``--max-minutes`` (default 15) on the CPU with the machine's threads; PointRCNN (when its family
imports) for ``--pointrcnn-minutes`` (a smoke run on the CPU).

Evaluation: a walk of another seed and layout (``--eval-seed`` 11, ``--eval-layout rows``, its
first ``--eval-frames`` 600 camera frames: 30 kept), simulated the same way but never ingested or
labelled. Every kept frame goes, dense as recorded,
to each detector (the trained ones sparsify it as their export was, from the checkpoint); truth
is :func:`pipeline.evaluation.truth.frame_truth` (trees whose trunk the frame shows, true camera
frame, diameter at breast height). Scoring is the paper's protocol
(:mod:`pipeline.evaluation.range_bins`: within 15 m, per-frame linear assignment on the 2-D
centre distance, 1 m cutoff). ``infer_ms_per_frame`` is the median wall time of ``detect`` on
one dense frame with one torch thread (sparsification included for the trained detectors);
``network_ms_per_frame`` the same from the sparse frame. The baseline's ``min_cluster_points``
(2,000 at 1280 x 720, the paper's) scales with the pixel count of the frames.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.detector [--quick] [--max-minutes 15] [--stride 20]
        [--width 1280 --height 720] [--pointrcnn-minutes 3] [--keep]

``--reuse DIR``: only the evaluation, of the walk and the finished training runs (their best
checkpoints) that a ``--keep`` run left in DIR.

``--quick``: 640 x 360, 600 camera frames per walk (30 kept), clusters of 500 points (the
default 2,000 finds none in so few low-resolution frames), 2 training minutes, 1 PointRCNN
minute -- a check that everything runs. The last line of stdout is one JSON object: per model
``model``, ``train_minutes``, ``device``, ``infer_ms_per_frame`` and per 1 m bin from 1 to 10 m
``matched``, ``false_positives``, ``missed``, ``median_diameter_error_m``,
``median_position_error_m`` (plus recall, precision, F1), and the targets' verdicts.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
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
from pipeline.evaluation.range_bins import FramePair, RangeBinConfig, evaluate_frames
from pipeline.evaluation.truth import frame_truth
from pipeline.io.sequence.folder import read_sequence_folder

#: The ``arborist`` command of this checkout (the interpreter running the benchmark, so that a
#: copy of the repository on PYTHONPATH runs its own code).
ARBORIST = [sys.executable, "-c", "import sys; from app.cli.main import main; sys.exit(main())"]
BINS = range(1, 10)  # [1, 2) ... [9, 10) m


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
    out = work / "export"
    cli(data_dir, "export", *names, "--out", str(out), "--val", names[-1])
    return out


def train_model(
    kind: str, export: Path, out: Path, minutes: float, args: argparse.Namespace
) -> tuple[Path, float, str, int]:
    config = TrainConfig(family=kind, epochs=10_000, max_minutes=minutes, seed=args.seed,  # type: ignore[arg-type]
                         device="cpu", patience_epochs=None)  # fmt: skip

    def report(m: EpochMetrics) -> None:
        recall = [b.recall for b in m.bins[1:7]]
        log(f"{kind} epoch {m.epoch}: train {m.train_losses['total']:.3f} "
            f"val {m.val_loss:.3f} recall 1-7 m "
            f"{', '.join('-' if math.isnan(r) else f'{r:.2f}' for r in recall)} "
            f"({m.elapsed_s / 60:.1f} min)")  # fmt: skip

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


def score(name: str, found: list[tuple[TreeDetection, ...]], truth: list[Any]) -> dict[str, Any]:
    """The paper's per-range-bin figures of one model's detections on the evaluation frames."""
    report = evaluate_frames(
        (FramePair.of(rows_of(d), t) for d, t in zip(found, truth, strict=True)), RangeBinConfig()
    )
    bins = {}
    for k in BINS:
        b = report.bins[k].as_dict()
        bins[f"{k}-{k + 1}m"] = {key: _round(b[key]) for key in (
            "matched", "false_positives", "missed", "median_diameter_error_m",
            "median_position_error_m", "recall", "precision", "f1")}  # fmt: skip
    return {"model": name, "bins": bins, "totals": report.totals()}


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--max-minutes", type=float, default=15.0)
    parser.add_argument("--pointrcnn-minutes", type=float, default=3.0)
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
    parser.add_argument(
        "--reuse",
        type=Path,
        default=None,
        help="evaluate the exports, walk and checkpoints a --keep run left there",
    )
    args = parser.parse_args()
    if args.quick:
        args.width, args.height, args.frames = 640, 360, args.frames or 600
        args.max_minutes, args.pointrcnn_minutes = 2.0, 1.0
    exit_cleanly_on_sigterm()
    info = machine_info()
    work = args.reuse if args.reuse else scratch_dir("detector")
    t_start = time.perf_counter()
    try:
        eval_folder = work / "eval"
        trained: list[tuple[str, Path, float, str, int]] = []
        if args.reuse:
            prep_minutes: float | None = None
            for kind in ("bev", "pointrcnn"):
                found_run = reused_run(work / kind)
                if found_run is not None:
                    trained.append((kind, *found_run))
        else:
            data_dir = work / "data"
            export = build_export(work, data_dir, args)
            simulate(data_dir, eval_folder, args.eval_seed, args.eval_layout, args,
                     args.eval_frames)  # fmt: skip
            prep_minutes = (time.perf_counter() - t_start) / 60
            trained.append(("bev", *train_model("bev", export, work / "bev", args.max_minutes,
                                                args)))  # fmt: skip
            try:
                get_family("pointrcnn")
                trained.append(("pointrcnn", *train_model(
                    "pointrcnn", export, work / "pointrcnn", args.pointrcnn_minutes, args)))  # fmt: skip
            except FamilyUnavailable as exc:
                log(f"PointRCNN skipped: {exc}")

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
        result: dict[str, Any] = {
            "benchmark": "detector", "quick": args.quick, "models": rows,
            "eval": {"seed": args.eval_seed, "layout": args.eval_layout, "frames": len(folder),
                     "camera_frames": args.eval_frames},
            "train": {"seeds": args.train_seeds, "stride": args.stride,
                      "size": [args.width, args.height], "frames_per_walk": args.frames},
            "prep_minutes": None if prep_minutes is None else round(prep_minutes, 1),
            "loadavg_1m_end": round(os.getloadavg()[0], 2), **info,
        }  # fmt: skip
        bev = next(r for r in rows if r["model"] == "bev")
        result["bev_targets"] = targets(bev, rows[0])
        for r in rows:
            log(f"{r['model']}: " + " | ".join(
                f"{k} R {v['recall']} P {v['precision']} dD {v['median_diameter_error_m']}"
                for k, v in r["bins"].items()))  # fmt: skip
        emit(result)
    finally:
        if args.keep or args.reuse:
            log(f"kept {work}")
        else:
            remove_scratch(work)


if __name__ == "__main__":
    sys.exit(main())
