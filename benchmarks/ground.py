"""Ground removal benchmark: trunk points lost to RANSAC (one plane) and to the terrain model.

For each slope (``--slopes``, percent grade; ``SceneConfig.slope_deg = atan(grade)``, uphill
towards ``--azimuth`` degrees, with ground bumps of up to ``--bump-amplitude`` m, by default the
simulator's 0.25 m), simulates a seeded random plot (``--trees`` stems, 640 x 360 analytic
stereo, true poses, every ``--stride``-th camera frame), opens it as ingest does,
fuses it with the app's default :class:`~app.services.mapping.FuseParams` (``--fusion`` picks
another ``FusionConfig.method``), and removes the ground
with :func:`~pipeline.ground.ransac.ransac_ground` (``RansacConfig()``: the paper's 1000
iterations and 0.5 m) and with :func:`~pipeline.ground.terrain.terrain_ground`
(``TerrainConfig()``). Against the simulator's ground truth (its trees and height field):

* trunk points: map points within ``dbh / 2 + 0.05`` m (horizontally) of a true trunk axis (at
  the point's height, so leaning stems count), below the tree top and more than 0.3 m above the
  true local ground ``h(x, y)``; ``*_trunk_removed`` counts those a method marks as ground;
* ground points: map points within 0.1 m of ``h(x, y)``; ``*_ground_left`` counts those a method
  does not mark as ground, ``*_ground_recall`` is the fraction it marks;
* ``*_above_removed``: all map points more than 0.3 m above ``h(x, y)`` (trunks, bushes, logs,
  noise) marked as ground.

Prints a table and, as its last line, one JSON object keyed by slope (``"0"``, ``"10"``, ...)
with ``ransac_trunk_removed``, ``terrain_trunk_removed``, ``ransac_ground_left``,
``terrain_ground_left``, the recalls and more. Run from the repository root:
``.venv/bin/python -m benchmarks.ground --help``. The simulated frames go to temporary folders
under ``--work-dir`` (default ``.bench-tmp``) that are deleted afterwards unless ``--keep``.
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
from pipeline.ground.ransac import RansacConfig, ransac_ground
from pipeline.ground.terrain import TerrainConfig, terrain_ground
from pipeline.ingest.open import open_source
from pipeline.ingest.source import SequenceSource
from pipeline.mapping.fusion import FusionMethod, fuse_frames
from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, build_scene, generate_sequence
from pipeline.sim.scene import Scene

TRUNK_MARGIN_M = 0.05
ABOVE_GROUND_M = 0.3
GROUND_TOLERANCE_M = 0.1
METHODS = ("ransac", "terrain")


def plot_config(
    slope_pct: float,
    *,
    seed: int = 5,
    trees: int = 15,
    plot_size_m: float = 20.0,
    azimuth_deg: float = 45.0,
    width_px: int = 640,
    height_px: int = 360,
    frame_stride: int = 10,
    bump_amplitude_m: float | None = None,
) -> SimConfig:
    """A random plot of ``trees`` stems on a ``slope_pct`` % slope, walked with true poses; the
    ground bumps are the simulator's default unless ``bump_amplitude_m`` is given."""
    bumps = {} if bump_amplitude_m is None else {"bump_amplitude_m": bump_amplitude_m}
    scene = SceneConfig(
        layout="random",
        plot_size_m=plot_size_m,
        n_trees=trees,
        slope_deg=math.degrees(math.atan(slope_pct / 100.0)),
        slope_azimuth_deg=azimuth_deg,
        **bumps,  # type: ignore[arg-type]
    )
    return SimConfig(
        seed=seed,
        scene=scene,
        camera=CameraIntrinsics().resized(width_px, height_px),
        drift=None,
        frame_stride=frame_stride,
        write_labels=False,
        write_colors=False,
    )


def trunk_mask(points: npt.ArrayLike, scene: Scene) -> npt.NDArray[np.bool_]:
    """Map points on a true trunk, more than ``ABOVE_GROUND_M`` above the ground (docstring)."""
    pts = np.asarray(points, dtype=np.float64)
    above = pts[:, 2] - scene.ground.height_m(pts[:, 0], pts[:, 1]) > ABOVE_GROUND_M
    mask = np.zeros(len(pts), dtype=bool)
    for tree in scene.trees:
        axis = tree.axis
        s = (pts[:, 2] - tree.base_z_m) / axis[2]  # distance along the axis at the point's height
        along = (s >= 0) & (s <= tree.axis_length_m)
        centre = np.array([tree.x_m, tree.y_m]) + s[:, None] * axis[None, :2]
        near = np.hypot(*(pts[:, :2] - centre).T) <= tree.dbh_m / 2 + TRUNK_MARGIN_M
        mask |= along & near
    return mask & above


def evaluate_map(points: npt.ArrayLike, scene: Scene) -> dict[str, Any]:
    """Ground removal by both methods on one fused map, scored against ``scene``."""
    pts = np.asarray(points, dtype=np.float64)
    height = pts[:, 2] - scene.ground.height_m(pts[:, 0], pts[:, 1])
    trunk = trunk_mask(pts, scene)
    true_ground = np.abs(height) <= GROUND_TOLERANCE_M
    above = height > ABOVE_GROUND_M
    out: dict[str, Any] = {
        "map_points": len(pts),
        "trunk_points": int(trunk.sum()),
        "ground_points": int(true_ground.sum()),
    }
    seconds: dict[str, float] = {}
    for method in METHODS:
        t0 = time.perf_counter()
        if method == "ransac":
            ground = ransac_ground(pts, RansacConfig()).ground
        else:
            ground = terrain_ground(pts, TerrainConfig()).ground
        seconds[method] = round(time.perf_counter() - t0, 1)
        removed = int(np.count_nonzero(ground & trunk))
        out[f"{method}_trunk_removed"] = removed
        out[f"{method}_trunk_removed_fraction"] = removed / max(int(trunk.sum()), 1)
        kept_ground = int(np.count_nonzero(true_ground & ~ground))
        out[f"{method}_ground_left"] = kept_ground
        out[f"{method}_ground_recall"] = 1.0 - kept_ground / max(int(true_ground.sum()), 1)
        out[f"{method}_above_removed"] = int(np.count_nonzero(ground & above))
    out["seconds"] = seconds
    return out


def _frame(source: SequenceSource, index: int) -> tuple[npt.NDArray[np.float32], None]:
    return source.load_frame(index).points, None


def run_slope(
    config: SimConfig,
    work_dir: Path,
    *,
    fusion: FusionMethod = "auto",
    keep: bool = False,
    workers: int = 1,
    log: Any = None,
) -> dict[str, Any]:
    """Simulate, fuse (``FuseParams()`` with ``FusionConfig.method = fusion``) and score one plot."""
    say = log or (lambda _msg: None)
    work_dir.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix="ground-", dir=work_dir))
    try:
        t0 = time.perf_counter()
        sim = generate_sequence(folder, config, overwrite=True, workers=workers)
        simulated = time.perf_counter() - t0
        source = open_source(folder)
        t0 = time.perf_counter()
        fused = fuse_frames(
            partial(_frame, source),
            source.poses,
            config=replace(fusion_config(FuseParams()), method=fusion),
        )
        fused_s = time.perf_counter() - t0
        say(f"slope {config.scene.slope_deg:.1f} deg: {sim.n_frames} frames ({simulated:.0f} s), "
            f"map {len(fused.points)} points ({fused_s:.0f} s)")  # fmt: skip
        result = evaluate_map(fused.points, build_scene(config))
        result["frames"] = sim.n_frames
        result["seconds"] = {"simulate": round(simulated, 1), "fuse": round(fused_s, 1),
                             **result["seconds"]}  # fmt: skip
        return result
    finally:
        if keep:
            say(f"kept {folder}")
        else:
            shutil.rmtree(folder, ignore_errors=True)


def _print_table(results: dict[str, dict[str, Any]]) -> None:
    print(f"{'slope %':>7} {'trunk pts':>9} {'RANSAC trunk removed':>21} "
          f"{'terrain trunk removed':>22} {'RANSAC ground recall':>21} "
          f"{'terrain ground recall':>22}")  # fmt: skip
    for slope, r in results.items():
        cells = [
            f"{r['ransac_trunk_removed']} ({r['ransac_trunk_removed_fraction']:.1%})",
            f"{r['terrain_trunk_removed']} ({r['terrain_trunk_removed_fraction']:.1%})",
        ]
        print(f"{slope:>7} {r['trunk_points']:9d} {cells[0]:>21} {cells[1]:>22} "
              f"{r['ransac_ground_recall']:21.3f} {r['terrain_ground_recall']:22.3f}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slopes", type=float, nargs="+", default=[0.0, 10.0, 20.0],
                        help="percent grades")  # fmt: skip
    parser.add_argument("--azimuth", type=float, default=45.0, help="uphill direction, degrees")
    parser.add_argument("--bump-amplitude", type=float, default=None,
                        help="bound of the ground bumps, m (default: the simulator's, 0.25)")  # fmt: skip
    parser.add_argument("--fusion", choices=["auto", "tsdf", "voxel_mean"], default="auto",
                        help="FusionConfig.method (default: the app's, auto)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--trees", type=int, default=15)
    parser.add_argument("--plot-size", type=float, default=20.0, help="metres")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--stride", type=int, default=10, help="keep every n-th camera frame")
    parser.add_argument("--workers", type=int, default=1, help="simulator threads")
    parser.add_argument("--work-dir", type=Path, default=Path(".bench-tmp"))
    parser.add_argument("--keep", action="store_true", help="keep the simulated folders")
    args = parser.parse_args(argv)
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    results: dict[str, dict[str, Any]] = {}
    for slope in args.slopes:
        config = plot_config(
            slope, seed=args.seed, trees=args.trees, plot_size_m=args.plot_size,
            azimuth_deg=args.azimuth, width_px=args.width, height_px=args.height,
            frame_stride=args.stride, bump_amplitude_m=args.bump_amplitude,
        )  # fmt: skip
        key = f"{slope:g}"
        result = run_slope(config, args.work_dir, fusion=args.fusion, keep=args.keep,
                           workers=args.workers, log=say)  # fmt: skip
        results[key] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in result.items()}
    _print_table(results)
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
