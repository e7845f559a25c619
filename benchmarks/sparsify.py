"""Benchmark: sparsify 1280 x 720 stereo frames; target >= 200 frames/s on one core, >= 5x numpy.

Steps:

1. Pin to one thread: ``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` and
   ``NUMBA_NUM_THREADS`` are set to 1 before numpy or numba is imported (the output says whether
   they were), the BLAS/OpenMP pools are limited to one thread (threadpoolctl) and the process is
   pinned to one CPU (``os.sched_setaffinity``). Torch is not used.
2. Render ``--distinct`` stereo-like 720p depth maps with the ZED 2 HD720 intrinsics (fx = fy =
   528, cx = 633, cy = 373): a ground plane 1.2 m below the camera and ``--trees`` vertical
   cylinders (trunks, 0.1..0.5 m radius, 2..18 m away), depth from a disparity with 0.05 px of
   noise, no depth past 20 m (the ZED's default limit) or in the sky (~30 % NaN). Back-project
   them with :func:`pipeline.io.formats.depth.depth_to_points`, as ingest does: float32 ``(H, W, 3)``.
3. Load the old implementation (the ``pipeline/sparsify`` package at ``--old-rev``, read with
   ``git show`` into a temporary package ``sparsify_old``), so that old and new run in one process.
4. Check, on every distinct frame, that the new :func:`pipeline.sparsify.sparsify` with the
   intrinsics (the fast path), the same call without ``cx_px``/``cy_px``/``fy_px`` (the general
   path), the old implementation and the ``np.unique`` peer keep exactly the same points, and that
   new and old give bit-identical rows with uint8 colours.
5. Warm up (the numba kernels and the cached pixel cells), then ``--rounds`` interleaved rounds
   (the order rotates every round): the new implementation over ``--frames`` frames, the old one
   over as many, the peer over ``--peer-frames`` frames, cycling over the distinct frames.
6. The peer is the plain numpy approach: every point's squared range (float32, the same formula
   as ours, so that ties agree) and cell from its angles, ``np.unique(cells,
   return_inverse=True)``, then the nearest per cell from ``np.lexsort`` by (range, cell) and
   ``np.unique(return_index=True)``.
7. Cold and warm start of the numba kernels, each in a fresh interpreter: with an empty
   ``NUMBA_CACHE_DIR`` (compiled) and again with that cache filled (loaded from disk): the
   import of :mod:`pipeline.sparsify` and the first frame, which also builds the pixel cells.

Frame rates are frames per CPU-second of this single-threaded process (``time.process_time``):
on a shared machine that is what one core delivers, whereas wall-clock time also counts the time
other processes held the core (``*_fps_wall``; on an idle machine the two agree). Each figure is
the best round; the medians are given too. ``ratio_new_old`` (the main evidence on a loaded
machine) is the median over rounds of new / old frames per second measured in the same round;
``speedup`` is ``ours_fps / unique_fps``. The load average is given at the start and the end.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.sparsify [--frames 40] [--peer-frames 2] [--rounds 10]
        [--distinct 4] [--trees 30] [--seed 0] [--old-rev bb6dfbe] [--skip-cold]

The last line of stdout is one JSON object with the figures.
"""

from __future__ import annotations

import os
import sys

# One thread everywhere, before numpy (and numba) are imported.
THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMBA_NUM_THREADS",
)
THREADS_SET_BEFORE_IMPORT = "numpy" not in sys.modules and "numba" not in sys.modules
for _name in THREAD_VARIABLES:
    os.environ[_name] = "1"

import argparse  # noqa: E402
import importlib  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from types import ModuleType  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from benchmarks import (  # noqa: E402
    REPO_ROOT,
    emit,
    exit_cleanly_on_sigterm,
    log,
    machine_info,
    numba_start_seconds,
)
from pipeline.io.formats.depth import depth_to_points  # noqa: E402
from pipeline.io.sequence.records import Calibration  # noqa: E402
from pipeline.sparsify import (  # noqa: E402
    EDGE_TOLERANCE_RAD,
    SparsifyConfig,
    sparsify,
    sparsify_indices,
)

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
#: The last commit of the previous fast path (session 4: per-pixel branchy range compare in numba).
OLD_REV = "bb6dfbe"
OLD_PACKAGE = "sparsify_old"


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


def load_old(rev: str, into: Path) -> ModuleType:
    """The ``pipeline/sparsify`` package at git revision ``rev``, importable as ``sparsify_old``."""

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, check=False
        )
        if done.returncode:
            raise SystemExit(f"git {' '.join(args)} failed: {done.stderr.strip()}")
        return done.stdout

    package = into / OLD_PACKAGE
    package.mkdir()
    names = git("ls-tree", "--name-only", f"{rev}:pipeline/sparsify").split()
    for name in (n for n in names if n.endswith(".py")):
        source = git("show", f"{rev}:pipeline/sparsify/{name}")
        (package / name).write_text(source.replace("pipeline.sparsify.", f"{OLD_PACKAGE}."))
    sys.path.insert(0, str(into))
    return importlib.import_module(OLD_PACKAGE)


def time_frames(run_one: Callable[[int], object], frames: int) -> tuple[float, float, float]:
    """CPU seconds, wall seconds and the fastest frame's CPU seconds of ``frames`` calls."""
    fastest = math.inf
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for i in range(frames):
        start = time.process_time()
        run_one(i)
        fastest = min(fastest, time.process_time() - start)
    return time.process_time() - cpu0, time.perf_counter() - wall0, fastest


def pin_to_one_cpu() -> int | None:
    """Pin this process to one CPU it may run on (Linux); returns it, or None."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


COLD_START = """
import sys, time
clocks = [(time.perf_counter(), time.process_time())]
import numpy as np
from pipeline.sparsify import sparsify
clocks.append((time.perf_counter(), time.process_time()))
points = np.load(sys.argv[1])
for _ in range(2):
    start = (time.perf_counter(), time.process_time())
    sparsify(points, fx_px=528.0, fy_px=528.0, cx_px=633.0, cy_px=373.0)
    clocks += [start, (time.perf_counter(), time.process_time())]
print(*(b[k] - a[k] for a, b in zip(clocks[::2], clocks[1::2]) for k in (0, 1)))
"""


def cold_and_warm_start(cloud: npt.NDArray[np.float32], scratch: Path) -> dict[str, float]:
    """Import and first-frame seconds in fresh interpreters: numba cache empty, then filled.

    Wall and CPU seconds of: importing numpy and :mod:`pipeline.sparsify` (numba included), the
    first frame (kernels compiled or loaded, pixel cells built) and the second frame.
    """
    frame = scratch / "frame.npy"
    np.save(frame, cloud)
    parts = ("import", "first_frame", "second_frame")
    return numba_start_seconds(COLD_START, [str(frame)], parts, scratch / "numba-cache")


def rates(cpu_s: list[float], frames: int) -> tuple[float, float]:
    """Best and median frames per CPU-second over rounds."""
    fps = [frames / s for s in cpu_s]
    return max(fps), statistics.median(fps)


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
    colors = [rng.integers(0, 256, size=c.shape, dtype=np.uint8) for c in clouds]
    config = SparsifyConfig()
    camera: dict[str, Any] = {
        "fx_px": calib.fx_px,
        "fy_px": calib.fy_px,
        "cx_px": calib.cx_px,
        "cy_px": calib.cy_px,
    }
    cpu = pin_to_one_cpu()
    with tempfile.TemporaryDirectory(prefix="bench-sparsify-") as scratch_name:
        scratch = Path(scratch_name)
        old = load_old(args.old_rev, scratch)
        with threadpool_limits(limits=1):
            log("checking that new (fast and general path), old and the peer agree")
            points_in, points_out = [], []
            for cloud, rgb in zip(clouds, colors, strict=True):
                fast = sparsify_indices(cloud, config=config, **camera)
                slow = sparsify_indices(cloud, config=config, fx_px=calib.fx_px)
                before = old.sparsify_indices(cloud, config=config, **camera)
                plain = unique_per_cell(cloud, config, calib.fx_px)
                if not all(np.array_equal(fast, other) for other in (slow, before, plain)):
                    raise SystemExit("sparsify (fast, general), the old one and the peer disagree")
                rows = sparsify(cloud, config=config, colors=rgb, **camera)
                if not np.array_equal(
                    rows, old.sparsify(cloud, config=config, colors=rgb, **camera)
                ):
                    raise SystemExit("new and old sparsify rows differ")
                points_in.append(int(np.isfinite(cloud).all(axis=-1).sum()))
                points_out.append(len(fast))
            n = len(clouds)
            runners: dict[str, tuple[Callable[[int], object], int]] = {
                "new": (lambda i: sparsify(clouds[i % n], config=config, **camera), args.frames),
                "old": (
                    lambda i: old.sparsify(clouds[i % n], config=config, **camera),
                    args.frames,
                ),
                "unique": (
                    lambda i: unique_per_cell(clouds[i % n], config, calib.fx_px),
                    args.peer_frames,
                ),
            }
            for run_one, _ in runners.values():  # warm-up: kernels, caches
                time_frames(run_one, n)
            log(
                f"{args.rounds} interleaved rounds: new and old x {args.frames} frames, "
                f"np.unique x {args.peer_frames}"
            )
            cpu_s: dict[str, list[float]] = {name: [] for name in runners}
            wall_s: dict[str, list[float]] = {name: [] for name in runners}
            fastest = {name: math.inf for name in runners}
            names = list(runners)
            for r in range(args.rounds):
                for name in names[r % 3 :] + names[: r % 3]:
                    run_one, frames = runners[name]
                    c, w, f = time_frames(run_one, frames)
                    cpu_s[name].append(c)
                    wall_s[name].append(w)
                    fastest[name] = min(fastest[name], f)
        cold = {} if args.skip_cold else cold_and_warm_start(clouds[0], scratch)
        sys.path.remove(str(scratch))
    new_best, new_median = rates(cpu_s["new"], args.frames)
    old_best, old_median = rates(cpu_s["old"], args.frames)
    peer_best, peer_median = rates(cpu_s["unique"], args.peer_frames)
    per_round_new_old = [o / c for c, o in zip(cpu_s["new"], cpu_s["old"], strict=True)]
    per_round_new_peer = [
        (args.frames / c) / (args.peer_frames / p)
        for c, p in zip(cpu_s["new"], cpu_s["unique"], strict=True)
    ]
    speedup = new_best / peer_best
    return {
        "benchmark": "sparsify",
        **info,
        "loadavg_1m_end": round(os.getloadavg()[0], 2),
        "pinned_cpu": cpu,
        "threads": 1,
        "thread_env": {name: os.environ[name] for name in THREAD_VARIABLES},
        "thread_env_set_before_numpy": THREADS_SET_BEFORE_IMPORT,
        "threadpoolctl_limit": 1,
        "torch_used": False,
        "width": calib.image_width_px,
        "height": calib.image_height_px,
        "config": "128 lines x 512 azimuth cells, -35..+35 deg, camera fov",
        "distinct_frames": n,
        "frames": args.frames,
        "peer_frames": args.peer_frames,
        "rounds": args.rounds,
        "old_rev": args.old_rev,
        "sky_nan_share": round(
            1 - float(np.mean(points_in)) / (calib.image_width_px * calib.image_height_px), 3
        ),
        "points_in": round(float(np.mean(points_in))),
        "points_out": round(float(np.mean(points_out))),
        "ours_ms_per_frame": round(1000 / new_best, 3),
        "ours_fastest_frame_ms": round(1000 * fastest["new"], 3),
        "old_fastest_frame_ms": round(1000 * fastest["old"], 3),
        "ours_fps_median": round(new_median, 1),
        "old_fps_median": round(old_median, 1),
        "unique_fps_median": round(peer_median, 2),
        "ours_fps_wall": round(args.frames / min(wall_s["new"]), 1),
        "old_fps_wall": round(args.frames / min(wall_s["old"]), 1),
        "unique_fps_wall": round(args.peer_frames / min(wall_s["unique"]), 2),
        "ratio_new_old_rounds": [round(v, 2) for v in per_round_new_old],
        "speedup_rounds": [round(v, 1) for v in per_round_new_peer],
        **cold,
        "target_fps": TARGET_FPS,
        "target_speedup": TARGET_SPEEDUP,
        "meets_targets": new_best >= TARGET_FPS and speedup >= TARGET_SPEEDUP,
        "ours_fps": round(new_best, 1),
        "old_fps": round(old_best, 1),
        "unique_fps": round(peer_best, 2),
        "ratio_new_old": round(statistics.median(per_round_new_old), 2),
        "speedup": round(speedup, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=40, help="new and old calls per round")
    parser.add_argument("--peer-frames", type=int, default=2, help="peer calls per round")
    parser.add_argument("--rounds", type=int, default=10, help="interleaved timed rounds")
    parser.add_argument("--distinct", type=int, default=4, help="distinct frames rendered")
    parser.add_argument("--trees", type=int, default=30, help="tree trunks per frame")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--old-rev", default=OLD_REV, help="git revision of the old package")
    parser.add_argument("--skip-cold", action="store_true", help="skip the cold-start runs")
    args = parser.parse_args(argv)
    if min(args.frames, args.peer_frames, args.rounds, args.distinct) < 1 or args.trees < 0:
        parser.error("--frames, --peer-frames, --rounds, --distinct must be >= 1, --trees >= 0")
    exit_cleanly_on_sigterm()
    emit(run(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
