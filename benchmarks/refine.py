"""Pose refinement benchmark: how much sharper the fused map gets when drifted poses are refined.

Simulates a seeded walk through a small random plot (``--trees`` stems, 640 x 360 analytic
stereo, every ``--stride``-th camera frame) whose ``poses.txt`` holds drifted poses
(:class:`~pipeline.sim.DriftConfig`, its random-walk intensities and jitter times
``--drift-scale``), opens it as ingest does (:func:`~pipeline.ingest.open.open_source`), refines
the drifted poses (:func:`~pipeline.mapping.refine.refine_poses`, default :class:`RefineConfig`
but for ``--correction-gain``) and fuses the frames with the app's default
:class:`~app.services.mapping.FuseParams` three times: with (a) the true
poses (``ground_truth/poses_true.txt``), (b) the drifted poses and (c) the refined poses.

* Sharpness: for the map points within 0.5 m of a true trunk axis and 0.5 to 3 m above its base,
  the trunk surface residual ``|distance to the axis - r|``, with ``r`` the true trunk radius at
  that height (``dbh / 2`` at breast height, with the simulator's linear taper); mean and median
  over those points. Smaller is sharper; the true poses give the floor (stereo noise and clutter
  near the trunks).
* ATE: root mean square of the camera position error against the true poses, metres (no
  alignment: the drifted and refined trajectories share the first frame with the truth).

Prints a table and, as its last line, one JSON object (``ate_drifted_m``, ``ate_refined_m``,
``sharpness_true_m``, ``sharpness_drifted_m``, ``sharpness_refined_m`` (medians), the means, the
refinement's rejected frames and mean fitness, and timings). Run from the repository root:
``.venv/bin/python -m benchmarks.refine --help``. The simulated frames go to a temporary folder
under ``--work-dir`` (default ``.bench-tmp``) that is deleted afterwards unless ``--keep``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from app.services.mapping import FuseParams, fusion_config
from pipeline.ingest.open import open_source
from pipeline.ingest.source import SequenceSource
from pipeline.io.sequence.folder import read_sequence_folder
from pipeline.mapping.fusion import fuse_frames
from pipeline.mapping.refine import RefineConfig, refine_poses
from pipeline.sim import (
    CameraIntrinsics,
    DriftConfig,
    SceneConfig,
    SimConfig,
    StereoNoiseConfig,
    Tree,
    build_scene,
    generate_sequence,
)

AXIS_RADIUS_M = 0.5
DRIFT_INTENSITIES = (
    "translation_walk_m_per_sqrt_s",
    "vertical_walk_m_per_sqrt_s",
    "yaw_walk_deg_per_sqrt_s",
    "jitter_m",
)
BAND_M = (0.5, 3.0)


def plot_config(
    *,
    seed: int = 3,
    trees: int = 15,
    plot_size_m: float = 20.0,
    width_px: int = 640,
    height_px: int = 360,
    frame_stride: int = 5,
    drift_scale: float = 1.0,
    sigma_disparity_px: float | None = None,
    flying_halfwidth_px: int | None = None,
) -> SimConfig:
    """The benchmark walk: a random plot of ``trees`` stems, drift scaled by ``drift_scale``;
    the stereo noise is the simulator's default unless ``sigma_disparity_px`` or
    ``flying_halfwidth_px`` is given."""
    base = DriftConfig()
    drift = replace(base, **{name: getattr(base, name) * drift_scale for name in DRIFT_INTENSITIES})
    noise = StereoNoiseConfig()
    if sigma_disparity_px is not None:
        noise = replace(noise, sigma_disparity_px=sigma_disparity_px)
    if flying_halfwidth_px is not None:
        noise = replace(noise, flying_halfwidth_px=flying_halfwidth_px)
    return SimConfig(
        seed=seed,
        scene=SceneConfig(layout="random", plot_size_m=plot_size_m, n_trees=trees),
        camera=CameraIntrinsics().resized(width_px, height_px),
        drift=drift,
        noise=noise,
        frame_stride=frame_stride,
        write_labels=False,
        write_colors=False,
    )


def trunk_residuals(points: npt.ArrayLike, trees: tuple[Tree, ...]) -> npt.NDArray[np.float64]:
    """``|distance to the axis - radius|`` of the points near each trunk (module docstring).

    A point within ``AXIS_RADIUS_M`` of several axes counts for each.
    """
    pts = np.asarray(points, dtype=np.float64)
    out: list[npt.NDArray[np.float64]] = []
    for tree in trees:
        base = np.array([tree.x_m, tree.y_m, tree.base_z_m])
        axis = tree.axis
        above = pts[:, 2] - tree.base_z_m
        near = pts[(above >= BAND_M[0]) & (above <= BAND_M[1])]
        rel = near - base
        s = rel @ axis
        dist = np.linalg.norm(rel - s[:, None] * axis, axis=1)
        keep = dist <= AXIS_RADIUS_M
        out.append(np.abs(dist[keep] - tree.radius_at_m(s[keep])))
    return np.concatenate(out) if out else np.empty(0)


def ate_m(poses: npt.ArrayLike, poses_true: npt.ArrayLike) -> float:
    """Root mean square camera position error, metres (no alignment)."""
    err = np.asarray(poses)[:, :3, 3] - np.asarray(poses_true)[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def _frame(source: SequenceSource, index: int) -> tuple[npt.NDArray[np.float32], None]:
    return source.load_frame(index).points, None


def evaluate_folder(
    folder: Path, config: SimConfig, *, refine: RefineConfig | None = None, log: Any = None
) -> dict[str, Any]:
    """Refine (``refine``, default ``RefineConfig()``) and fuse ``folder`` (simulated from
    ``config``); the JSON summary."""
    say = log or (lambda _msg: None)
    seconds: dict[str, float] = {}
    source = open_source(folder)
    drifted = np.asarray(source.poses)
    gt = read_sequence_folder(folder).ground_truth
    if gt is None or gt.poses_true is None:
        raise ValueError(f"{folder}: no ground_truth/poses_true.txt (not a simulated plot?)")
    poses_true = np.asarray(gt.poses_true)
    load = partial(_frame, source)

    t0 = time.perf_counter()
    refined = refine_poses(load, drifted, refine or RefineConfig())
    seconds["refine"] = time.perf_counter() - t0
    say(f"refined {len(drifted)} frames: {int(refined.rejected.sum())} rejected, mean fitness "
        f"{refined.mean_fitness or float('nan'):.3f} ({seconds['refine']:.0f} s)")  # fmt: skip

    trees = build_scene(config).trees
    fuse = fusion_config(FuseParams())
    stats: dict[str, dict[str, float]] = {}
    for name, poses in (("true", poses_true), ("drifted", drifted), ("refined", refined.poses)):
        t0 = time.perf_counter()
        fused = fuse_frames(load, poses, config=fuse)
        seconds[f"fuse_{name}"] = time.perf_counter() - t0
        res = trunk_residuals(fused.points, trees)
        stats[name] = {
            "median": float(np.median(res)) if len(res) else math.nan,
            "mean": float(np.mean(res)) if len(res) else math.nan,
            "points": float(len(res)),
            "map_points": float(len(fused.points)),
        }
        say(f"fused with {name} poses: {len(fused.points)} points, {len(res)} near trunks "
            f"({seconds[f'fuse_{name}']:.0f} s)")  # fmt: skip
    summary: dict[str, Any] = {
        "frames": len(drifted),
        "trees": len(trees),
        "ate_drifted_m": ate_m(drifted, poses_true),
        "ate_refined_m": ate_m(refined.poses, poses_true),
        "final_error_drifted_m": ate_m(drifted[-1:], poses_true[-1:]),
        "final_error_refined_m": ate_m(refined.poses[-1:], poses_true[-1:]),
    }
    for name, s in stats.items():
        summary[f"sharpness_{name}_m"] = s["median"]
        summary[f"sharpness_{name}_mean_m"] = s["mean"]
        summary[f"trunk_points_{name}"] = int(s["points"])
    summary["rejected_frames"] = int(refined.rejected.sum())
    summary["mean_fitness"] = refined.mean_fitness
    summary["seconds"] = {k: round(v, 1) for k, v in seconds.items()}
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in summary.items()}


def run(
    config: SimConfig,
    work_dir: Path,
    *,
    refine: RefineConfig | None = None,
    keep: bool = False,
    workers: int = 1,
    log: Any = None,
) -> dict[str, Any]:
    """Simulate ``config`` into a temporary folder under ``work_dir`` and evaluate it."""
    say = log or (lambda _msg: None)
    work_dir.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix="refine-", dir=work_dir))
    try:
        t0 = time.perf_counter()
        sim = generate_sequence(folder, config, overwrite=True, workers=workers)
        elapsed = time.perf_counter() - t0
        say(f"simulated {sim.n_frames} frames, {sim.n_trees} trees ({elapsed:.0f} s)")
        summary = evaluate_folder(folder, config, refine=refine, log=say)
        summary["seconds"] = {"simulate": round(elapsed, 1), **summary["seconds"]}
        return summary
    finally:
        if keep:
            say(f"kept {folder}")
        else:
            shutil.rmtree(folder, ignore_errors=True)


def _print_table(summary: dict[str, Any]) -> None:
    print(f"{'poses':<8} {'ATE m':>8} {'median resid m':>15} {'mean resid m':>13} {'points':>8}")
    for name in ("true", "drifted", "refined"):
        ate = 0.0 if name == "true" else summary[f"ate_{name}_m"]
        median, mean = summary[f"sharpness_{name}_m"], summary[f"sharpness_{name}_mean_m"]
        points = summary[f"trunk_points_{name}"]
        print(f"{name:<8} {ate:8.3f} {median:15.4f} {mean:13.4f} {points:8d}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--trees", type=int, default=15)
    parser.add_argument("--plot-size", type=float, default=20.0, help="metres")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--stride", type=int, default=5, help="keep every n-th camera frame")
    parser.add_argument("--drift-scale", type=float, default=1.0,
                        help="multiplies the default DriftConfig intensities")  # fmt: skip
    parser.add_argument("--sigma-disparity", type=float, default=None,
                        help="stereo disparity noise, px (default 0.3)")  # fmt: skip
    parser.add_argument("--flying-halfwidth", type=int, default=None,
                        help="flying-pixel half width, px; 0: none (default 2)")  # fmt: skip
    parser.add_argument("--correction-gain", type=float, default=1.0,
                        help="RefineConfig.correction_gain, (0, 1]")  # fmt: skip
    parser.add_argument("--workers", type=int, default=1, help="simulator threads")
    parser.add_argument("--work-dir", type=Path, default=Path(".bench-tmp"))
    parser.add_argument("--keep", action="store_true", help="keep the simulated folder")
    args = parser.parse_args(argv)
    config = plot_config(
        seed=args.seed, trees=args.trees, plot_size_m=args.plot_size, width_px=args.width,
        height_px=args.height, frame_stride=args.stride, drift_scale=args.drift_scale,
        sigma_disparity_px=args.sigma_disparity, flying_halfwidth_px=args.flying_halfwidth,
    )  # fmt: skip
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    refine = RefineConfig(correction_gain=args.correction_gain)
    summary = run(
        config, args.work_dir, refine=refine, keep=args.keep, workers=args.workers, log=say
    )
    summary["correction_gain"] = refine.correction_gain
    _print_table(summary)
    print(json.dumps(summary))
    return 0 if math.isfinite(summary["ate_refined_m"]) else 1


if __name__ == "__main__":
    sys.exit(main())
