"""Benchmark: sparsify 1280 x 720 stereo frames; target >= 200 frames/s on one core, >= 5x numpy.

Steps:

1. Render ``--distinct`` stereo-like 720p depth maps with the ZED 2 HD720 intrinsics (fx = fy =
   528, cx = 633, cy = 373): a ground plane 1.2 m below the camera and ``--trees`` vertical
   cylinders (trunks, 0.1..0.5 m radius, 2..18 m away), depth from a disparity with 0.05 px of
   noise, no depth past 20 m (the ZED's default limit) or in the sky (~30 % NaN). Back-project
   them with :func:`pipeline.io.depth.depth_to_points`, as ingest does: float32 ``(H, W, 3)``.
2. Pin the process to one CPU and limit the BLAS/OpenMP pools to one thread (threadpoolctl).
3. Check, on every distinct frame, that :func:`pipeline.sparsify.sparsify` with the intrinsics
   (the fast path), the same call without ``cx_px``/``cy_px``/``fy_px`` (the general path) and
   the peer keep exactly the same points.
4. Time ``sparsify`` (default config: 128 lines x 512 azimuth cells over -35..+35 deg) over
   ``--frames`` frames cycling over the distinct ones, after a warm-up that builds the cached
   pixel cells, ``--repeats`` times; the same for the peer over ``--peer-frames`` frames.
5. The peer is the plain numpy approach: every point's squared range (float32, the same formula
   as ours, so that ties agree) and cell from its angles, ``np.unique(cells,
   return_inverse=True)``, then the nearest per cell from ``np.lexsort`` by (range, cell) and
   ``np.unique(return_index=True)``.

The frame rates are frames per CPU-second of this single-threaded process
(``time.process_time``): on a shared machine that is what one core delivers, whereas wall-clock
time also counts the time other processes held the core (``*_fps_wall`` give it; on an idle
machine the two agree). Each figure is the best of the repeats; ``ours_fastest_frame_ms`` is the
least disturbed single frame. ``speedup`` is ``ours_fps / unique_fps``.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.sparsify [--frames 100] [--peer-frames 6] [--repeats 5]
        [--distinct 4] [--trees 30] [--seed 0]

The last line of stdout is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from threadpoolctl import threadpool_limits

from benchmarks import emit, exit_cleanly_on_sigterm, log, machine_info
from pipeline.io.depth import depth_to_points
from pipeline.io.sequence_records import Calibration
from pipeline.sparsify import EDGE_TOLERANCE_RAD, SparsifyConfig, sparsify, sparsify_indices

#: ZED 2 at HD720.
ZED2_HD720 = Calibration(
    fx_px=528.0,
    fy_px=528.0,
    cx_px=633.0,
    cy_px=373.0,
    image_width_px=1280,
    image_height_px=720,
    baseline_m=0.12,
)
CAMERA_HEIGHT_M = 1.2
MAX_DEPTH_M = 20.0
DISPARITY_NOISE_PX = 0.05
TARGET_FPS = 200.0
TARGET_SPEEDUP = 5.0


def stereo_depth(rng: np.random.Generator, n_trees: int, calib: Calibration) -> npt.NDArray:
    """A depth map (H, W) of a ground plane and tree trunks, with stereo noise, NaN for none."""
    u = np.arange(calib.image_width_px, dtype=np.float64)
    v = np.arange(calib.image_height_px, dtype=np.float64)
    a = ((calib.cx_px - u) / calib.fx_px)[None, :]  # ray (1, a, b) in our frame
    b = ((calib.cy_px - v) / calib.fy_px)[:, None]
    with np.errstate(divide="ignore"):
        depth = np.broadcast_to(np.where(b < 0, -CAMERA_HEIGHT_M / b, np.inf), (len(v), len(u)))
    depth = depth.copy()
    for _ in range(n_trees):
        x0 = rng.uniform(2.0, 18.0)
        y0 = rng.uniform(-1.0, 1.0) * x0
        radius = rng.uniform(0.1, 0.5)
        top = rng.uniform(2.0, 6.0) - CAMERA_HEIGHT_M
        # |(t, a t) - (x0, y0)| = radius: the nearer root, where the trunk is below its top.
        qa = 1.0 + a * a
        qb = -2.0 * (x0 + a * y0)
        qc = x0 * x0 + y0 * y0 - radius * radius
        disc = qb * qb - 4.0 * qa * qc
        t = (-qb - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * qa)
        hit = (disc >= 0) & (t > 0) & (b * t <= top)
        depth = np.where(hit & (t < depth), t, depth)
    focal_baseline = calib.fx_px * calib.baseline_m
    with np.errstate(divide="ignore"):
        disparity = focal_baseline / depth + rng.normal(0.0, DISPARITY_NOISE_PX, depth.shape)
        noisy = focal_baseline / disparity
    return np.where((disparity > 0) & (noisy <= MAX_DEPTH_M), noisy, np.nan)


def unique_per_cell(
    points: npt.NDArray[np.float32], config: SparsifyConfig, fx_px: float
) -> npt.NDArray[np.int64]:
    """The plain numpy peer: cell of every point, np.unique, nearest per cell (flat indices)."""
    w = points.shape[1]
    p = points.reshape(-1, 3)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    r2 = x * x + y * y + z * z  # float32, (x*x + y*y) + z*z like sparsify
    index = np.flatnonzero(np.isfinite(r2) & (r2 > 0))
    q = p[index].astype(np.float64)
    elevation = np.arctan2(q[:, 2], np.hypot(q[:, 0], q[:, 1]))
    azimuth = np.arctan2(q[:, 1], q[:, 0])
    lo_el, hi_el = math.radians(config.min_elevation_deg), math.radians(config.max_elevation_deg)
    half = math.atan(w / (2 * fx_px))  # the camera's horizontal field of view
    n_az = config.n_azimuth_bins or w
    tol = EDGE_TOLERANCE_RAD
    keep = (elevation >= lo_el - tol) & (elevation <= hi_el + tol)
    keep &= (azimuth >= -half - tol) & (azimuth <= half + tol)
    line = np.clip(np.floor((elevation - lo_el) / (hi_el - lo_el) * config.n_lines), 0, None)
    column = np.clip(np.floor((azimuth + half) / (2 * half) * n_az), 0, None)
    line = np.minimum(line, config.n_lines - 1).astype(np.int64)
    column = np.minimum(column, n_az - 1).astype(np.int64)
    cells = (line * n_az + column)[keep]
    index, r2 = index[keep], r2[index[keep]]
    _, inverse = np.unique(cells, return_inverse=True)
    order = np.lexsort((r2, inverse))  # stable: range ties keep the lower index first
    _, first = np.unique(inverse[order], return_index=True)
    return index[order[first]].astype(np.int64)


@dataclass(frozen=True)
class Rates:
    """Frames per CPU-second and per wall-second: best repeat, every repeat, fastest frame."""

    cpu_fps: float
    wall_fps: float
    cpu_fps_repeats: list[float]
    fastest_frame_s: float


def measure(run_one: Callable[[int], object], frames: int, repeats: int) -> Rates:
    """Time ``repeats`` runs of ``frames`` calls ``run_one(i)``."""
    cpu_rates: list[float] = []
    wall_rates: list[float] = []
    fastest = math.inf
    for _ in range(repeats):
        cpu0, wall0 = time.process_time(), time.perf_counter()
        for i in range(frames):
            start = time.process_time()
            run_one(i)
            fastest = min(fastest, time.process_time() - start)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        cpu_rates.append(frames / cpu)
        wall_rates.append(frames / wall)
    return Rates(max(cpu_rates), max(wall_rates), cpu_rates, fastest)


def pin_to_one_cpu() -> int | None:
    """Pin this process to one CPU it may run on (Linux); returns it, or None."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def run(args: argparse.Namespace) -> dict[str, Any]:
    info = machine_info()
    calib = ZED2_HD720
    rng = np.random.default_rng(args.seed)
    log(
        f"rendering {args.distinct} stereo-like {calib.image_width_px}x{calib.image_height_px} frames"
    )
    clouds = [
        depth_to_points(stereo_depth(rng, args.trees, calib), calib) for _ in range(args.distinct)
    ]
    config = SparsifyConfig()
    camera: dict[str, Any] = {
        "fx_px": calib.fx_px,
        "fy_px": calib.fy_px,
        "cx_px": calib.cx_px,
        "cy_px": calib.cy_px,
    }
    cpu = pin_to_one_cpu()
    with threadpool_limits(limits=1):
        log("checking that the fast path, the general path and the peer agree")
        points_in, points_out = [], []
        for cloud in clouds:
            fast = sparsify_indices(cloud, config=config, **camera)
            slow = sparsify_indices(cloud, config=config, fx_px=calib.fx_px)
            plain = unique_per_cell(cloud, config, calib.fx_px)
            if not (np.array_equal(fast, slow) and np.array_equal(fast, plain)):
                raise SystemExit("sparsify (fast), sparsify (general) and the peer disagree")
            points_in.append(int(np.isfinite(cloud).all(axis=-1).sum()))
            points_out.append(len(fast))
        n = len(clouds)
        log(f"timing sparsify: {args.repeats} x {args.frames} frames")
        ours = measure(
            lambda i: sparsify(clouds[i % n], config=config, **camera), args.frames, args.repeats
        )
        log(f"timing the np.unique peer: {args.repeats} x {args.peer_frames} frames")
        peer = measure(
            lambda i: unique_per_cell(clouds[i % n], config, calib.fx_px),
            args.peer_frames,
            args.repeats,
        )
        log("timing the general path (reference)")
        general = measure(
            lambda i: sparsify(clouds[i % n], config=config, fx_px=calib.fx_px),
            args.peer_frames,
            args.repeats,
        )
    speedup = ours.cpu_fps / peer.cpu_fps
    return {
        "benchmark": "sparsify",
        **info,
        "loadavg_1m_end": round(os.getloadavg()[0], 2),
        "pinned_cpu": cpu,
        "width": calib.image_width_px,
        "height": calib.image_height_px,
        "config": "128 lines x 512 azimuth cells, -35..+35 deg, camera fov",
        "distinct_frames": n,
        "frames": args.frames,
        "peer_frames": args.peer_frames,
        "repeats": args.repeats,
        "sky_nan_share": round(
            1 - float(np.mean(points_in)) / (calib.image_width_px * calib.image_height_px), 3
        ),
        "ours_ms_per_frame": round(1000 / ours.cpu_fps, 3),
        "ours_fps_repeats": [round(r, 1) for r in ours.cpu_fps_repeats],
        "ours_fastest_frame_ms": round(1000 * ours.fastest_frame_s, 3),
        "unique_fps_repeats": [round(r, 2) for r in peer.cpu_fps_repeats],
        "ours_fps_wall": round(ours.wall_fps, 1),
        "unique_fps_wall": round(peer.wall_fps, 2),
        "speedup_wall": round(ours.wall_fps / peer.wall_fps, 1),
        "general_fps": round(general.cpu_fps, 2),
        "target_fps": TARGET_FPS,
        "target_speedup": TARGET_SPEEDUP,
        "meets_targets": ours.cpu_fps >= TARGET_FPS and speedup >= TARGET_SPEEDUP,
        "points_in": round(float(np.mean(points_in))),
        "points_out": round(float(np.mean(points_out))),
        "ours_fps": round(ours.cpu_fps, 1),
        "unique_fps": round(peer.cpu_fps, 2),
        "speedup": round(speedup, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=100, help="sparsify calls per repeat")
    parser.add_argument("--peer-frames", type=int, default=6, help="peer calls per repeat")
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats (best is kept)")
    parser.add_argument("--distinct", type=int, default=4, help="distinct frames rendered")
    parser.add_argument("--trees", type=int, default=30, help="tree trunks per frame")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    args = parser.parse_args(argv)
    if min(args.frames, args.peer_frames, args.repeats, args.distinct) < 1 or args.trees < 0:
        parser.error("--frames, --peer-frames, --repeats, --distinct must be >= 1, --trees >= 0")
    exit_cleanly_on_sigterm()
    emit(run(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
