"""Benchmark: the tree tracker at 30 trees x 30 detections per frame; targets >= 20,000 frames/s
on one core and >= 5x a straightforward filterpy implementation of the same tracker.

Steps:

1. A scripted scene: ``--trees`` trees (0.1..0.5 m diameter) 3..14 m in front of a camera that
   sways in place (yaw +-3 deg, 0.1 m side to side), so every tree stays in its view. Each frame
   has exactly ``--detections`` detections (noise 0.10 m along the view, 0.05 m across, 0.03 m in
   diameter, camera frame). Two scenes: the headline one detects every tree in every frame
   (30 trees x 30 detections); ``with_misses_and_clutter`` detects each tree with probability
   0.9 and fills the frame's 30 detections with clutter spread over the view, so tentative
   tracks are born and die every frame and the Hungarian step runs on conflicts.
2. The BLAS/OpenMP pools are limited to one thread (``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``,
   ``OPENBLAS_NUM_THREADS`` set to 1 before numpy is imported) and the process is pinned to one
   CPU.
3. Ours: :class:`pipeline.tracking.TreeTracker` ``.step`` per frame, detections as (M, 6)
   arrays. Also timed once: :func:`pipeline.tracking.track_sequence` with the detections as
   :class:`~pipeline.detectors.base.TreeDetection` objects (``objects_frames_per_s``), which
   adds their conversion to arrays.
4. The peer: the same tracker written the straightforward way with filterpy: one
   ``filterpy.kalman.KalmanFilter`` per track (``F = H = I``, ``Q``, ``R`` rotated into the world
   frame, ``P = R`` at birth), per frame ``predict()`` on each, the field-of-view test per track,
   the squared Mahalanobis distance of every track/detection pair with ``numpy.linalg.inv`` of
   each track's ``S``, scipy's Hungarian assignment (``linear_sum_assignment``) under the same
   chi-square gate and confirmed-first pricing, ``update()`` of each matched filter.
5. Both must give the same tracks: per frame the same track ids, confirmation and matches, and
   states equal to 1e-9 m; the tree maps likewise. The script exits non-zero otherwise.
6. Cold and cached start of the numba kernels (:mod:`pipeline.tracking.kernels`), each in a
   fresh interpreter: with an empty ``NUMBA_CACHE_DIR`` (compiled) and again with that cache
   filled (loaded from disk): wall and CPU seconds of importing :mod:`pipeline.tracking`, of
   the first frames (the first with a conflict included: both kernels and their helpers) and of
   the next 100 frames (``--skip-cold`` skips it).
7. With ``--old-rev REV``: the tracker of that revision (``pipeline/tracking/tracker.py`` read
   with ``git show`` into a temporary module, the rest of the package as now) and ours in
   ``--rounds`` interleaved rounds (the order alternates) over ``--frames`` frames of each
   scene, after a check that both give the same tracks (ids, confirmation, matches equal;
   states to 1e-12 m). ``ratio_new_old`` is the median over rounds of new / old frames per
   CPU-second measured in the same round: the evidence that holds on a loaded machine.

Frame rates are frames per CPU-second of this single-threaded process (``time.process_time``):
on a shared machine that is what one core delivers (``*_wall`` give wall-clock figures; on an
idle machine they agree). Each figure is the best of ``--repeats`` whole runs;
``frames_per_s_best_chunk`` is the best ``--chunk`` frames of a run (the least disturbed
stretch). ``numpy_small_op_us`` is the CPU time of one small numpy operation at the time (a
product of two 30-element arrays), for comparing machines and loads.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.tracker [--frames 4000] [--peer-frames 400] [--repeats 3]
        [--chunk 250] [--trees 30] [--detections 30] [--seed 0] [--skip-cold]
        [--old-rev ceee6ff] [--rounds 5]

The last line of stdout is one JSON object with the figures.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from importlib import metadata  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from scipy.optimize import linear_sum_assignment  # noqa: E402

from benchmarks import (  # noqa: E402
    REPO_ROOT,
    emit,
    exit_cleanly_on_sigterm,
    log,
    machine_info,
    numba_start_seconds,
    remove_scratch,
    scratch_dir,
)
from pipeline.detectors.base import TreeDetection  # noqa: E402
from pipeline.tracking import FieldOfView, TrackerConfig, TreeTracker, track_sequence  # noqa: E402

TARGET_FPS = 20_000
TARGET_SPEEDUP = 5.0
FloatArray = npt.NDArray[np.float64]


# -- the scene --------------------------------------------------------------------------------
def scene(
    n_frames: int, n_trees: int, n_detections: int, seed: int, detect_prob: float = 1.0
) -> tuple[FloatArray, list[FloatArray]]:
    """Poses (F, 4, 4) and per-frame (M, 6) detections (step 1 of the module docstring)."""
    rng = np.random.default_rng(seed)
    bearing = rng.uniform(-0.6, 0.6, n_trees)
    rng_m = rng.uniform(3.0, 14.0, n_trees)
    trees = np.column_stack(
        [rng_m * np.cos(bearing), rng_m * np.sin(bearing), rng.uniform(0.1, 0.5, n_trees)]
    )
    poses = np.repeat(np.eye(4)[None], n_frames, axis=0)
    k = np.arange(n_frames)
    yaw = np.radians(3.0) * np.sin(2 * np.pi * k / 120)
    c, s = np.cos(yaw), np.sin(yaw)
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
    poses[:, 1, 3] = 0.1 * np.sin(2 * np.pi * k / 90)
    poses[:, 2, 3] = 1.35
    frames = []
    for i in range(n_frames):
        pose = poses[i]
        world = np.column_stack([trees[:, :2], np.zeros(n_trees)])
        cam = (world - pose[:3, 3]) @ pose[:3, :3]
        sel = np.flatnonzero(rng.random(n_trees) < detect_prob)[:n_detections]
        seen = cam[sel]
        m = len(sel)
        rows = np.empty((n_detections, 6))
        rows[:m, 0] = seen[:, 0] + rng.normal(0, 0.10, m)
        rows[:m, 1] = seen[:, 1] + rng.normal(0, 0.05, m)
        rows[:m, 2] = seen[:, 2]
        rows[:m, 3] = np.abs(trees[sel, 2] + rng.normal(0, 0.03, m))
        clutter = n_detections - m
        b, r = rng.uniform(-0.8, 0.8, clutter), rng.uniform(1.0, 14.0, clutter)
        rows[m:, 0], rows[m:, 1] = r * np.cos(b), r * np.sin(b)
        rows[m:, 2] = -1.35
        rows[m:, 3] = rng.uniform(0.05, 0.5, clutter)
        rows[:, 4] = 5.0
        rows[:, 5] = rng.uniform(0.2, 1.0, n_detections)
        frames.append(rows)
    return poses, frames


# -- the filterpy peer ------------------------------------------------------------------------
@dataclass
class _Track:
    kf: Any
    track_id: int
    hits: int
    misses: int
    z_bottom: float
    height: float
    score: float
    first: int
    last: int


class FilterpyTracker:
    """The same tracker, one filterpy KalmanFilter per track (step 4 of the docstring)."""

    def __init__(self, config: TrackerConfig, fov: FieldOfView) -> None:
        from filterpy.kalman import KalmanFilter

        self.kalman_filter = KalmanFilter
        self.cfg, self.fov = config, fov
        self.q = np.diag(np.square(config.process_sd_m))
        self.r_cam = np.diag(np.square(config.measurement_sd_m))
        self.gate = config.gate
        half = math.radians(fov.horizontal_fov_deg) / 2
        self.tan_half, self.half_inv_cos = math.tan(half), 0.5 / math.cos(half)
        self.tracks: list[_Track] = []
        self.archive: list[_Track] = []
        self.next_id = 0

    def in_view(self, x: float, y: float, w: float) -> bool:
        return (
            x > 0
            and x * x + y * y <= self.fov.max_range_m**2
            and abs(y) <= x * self.tan_half + w * self.half_inv_cos
        )

    def step(self, frame: int, det: FloatArray, pose: FloatArray) -> list[tuple[Any, ...]]:
        cfg = self.cfg
        rot, origin = pose[:3, :3], pose[:3, 3]
        det = np.array(
            [d for d in det if self.in_view(d[0], d[1], d[3]) and d[5] >= cfg.min_score]
        ).reshape(-1, 6)
        world = det[:, :3] @ rot.T + origin
        zs = [np.array([w[0], w[1], d[3]]) for w, d in zip(world, det, strict=True)]
        r = self.r_cam.copy()
        j = rot[:2, :2]
        r[:2, :2] = j @ self.r_cam[:2, :2] @ j.T
        for tr in self.tracks:
            tr.kf.predict()
        kept = []
        for tr in self.tracks:
            x = tr.kf.x[:, 0]
            cam = rot.T @ (np.array([x[0], x[1], tr.z_bottom]) - origin)
            if self.in_view(cam[0], cam[1], x[2]):
                kept.append(tr)
            elif tr.hits >= cfg.min_hits:
                self.archive.append(tr)
        self.tracks = kept
        matched: set[int] = set()
        free = list(range(len(zs)))
        if self.tracks and zs:
            cost = np.zeros((len(self.tracks), len(zs)))
            for i, tr in enumerate(self.tracks):
                s_inv = np.linalg.inv(tr.kf.P + r)
                x = tr.kf.x[:, 0]
                for j_, z in enumerate(zs):
                    y = z - x
                    cost[i, j_] = y @ s_inv @ y
            inside = cost <= self.gate
            priced = cost.copy()
            if cfg.prefer_confirmed:
                for i, tr in enumerate(self.tracks):
                    if tr.hits < cfg.min_hits:
                        priced[i] += self.gate
            rows, cols = linear_sum_assignment(np.where(inside, priced, 1e12))
            used = set()
            for i, j_ in zip(rows, cols, strict=True):
                if not inside[i, j_]:
                    continue
                tr = self.tracks[i]
                tr.kf.update(zs[j_], R=r)
                tr.hits += 1
                tr.z_bottom += (world[j_, 2] - tr.z_bottom) / tr.hits
                tr.height += (det[j_, 4] - tr.height) / tr.hits
                tr.score = det[j_, 5]
                tr.misses = -1
                tr.last = frame
                matched.add(tr.track_id)
                used.add(j_)
            free = [j_ for j_ in range(len(zs)) if j_ not in used]
        kept = []
        for tr in self.tracks:
            tr.misses += 1
            limit = cfg.max_age_frames if tr.hits >= cfg.min_hits else cfg.tentative_max_age_frames
            if tr.misses >= limit:
                if tr.hits >= cfg.min_hits:
                    self.archive.append(tr)
            else:
                kept.append(tr)
        self.tracks = kept
        for j_ in free:
            kf = self.kalman_filter(dim_x=3, dim_z=3)
            kf.x = zs[j_].reshape(3, 1).copy()
            kf.F, kf.H, kf.Q, kf.P, kf.R = np.eye(3), np.eye(3), self.q.copy(), r.copy(), r.copy()
            self.tracks.append(
                _Track(kf, self.next_id, 1, 0, world[j_, 2], det[j_, 4], det[j_, 5], frame, frame)
            )
            matched.add(self.next_id)
            self.next_id += 1
        out = []
        for tr in self.tracks:
            x = tr.kf.x[:, 0]
            cam = rot.T @ (np.array([x[0], x[1], tr.z_bottom]) - origin)
            out.append((tr.track_id, tr.hits >= cfg.min_hits, tr.track_id in matched,
                        *cam, x[2], tr.height, tr.score))  # fmt: skip
        return out

    def tree_map(self) -> list[tuple[int, float, float, float, float, int]]:
        confirmed = [t for t in self.archive + self.tracks if t.hits >= self.cfg.min_hits]
        return sorted(
            (t.track_id, float(t.kf.x[0, 0]), float(t.kf.x[1, 0]), float(t.kf.x[2, 0]),
             math.sqrt(t.kf.P[2, 2]), t.hits)
            for t in confirmed
        )  # fmt: skip


# -- timing -----------------------------------------------------------------------------------
@dataclass
class Timing:
    """CPU and wall seconds of a whole run and the CPU seconds of each chunk of frames."""

    cpu_s: float
    wall_s: float
    chunk_cpu_s: list[float]


def _run(make: Any, poses: FloatArray, frames: list[FloatArray], chunk: int) -> tuple[Timing, Any]:
    tracker = make()
    out: list[Any] = []
    chunks = []
    c0, w0 = time.process_time(), time.perf_counter()
    for start in range(0, len(frames), chunk):
        c = time.process_time()
        out.extend(
            tracker.step(k, frames[k], poses[k])
            for k in range(start, min(start + chunk, len(frames)))
        )
        chunks.append(time.process_time() - c)
    timing = Timing(time.process_time() - c0, time.perf_counter() - w0, chunks)
    return timing, (out, tracker.tree_map())


def _best(fn: Any, repeats: int) -> tuple[Timing, Any]:
    best, out = None, None
    for _ in range(repeats):
        timing, out = fn()
        if best is None or timing.cpu_s < best.cpu_s:
            best = timing
    assert best is not None
    return best, out


def _calibration_us() -> float:
    """Microseconds of one small numpy operation now (a product of two 30-element arrays, best
    of 5 x 20,000): how fast this machine runs numpy's per-call overhead at the time."""
    a = np.random.default_rng(0).random(30)
    best = math.inf
    for _ in range(5):
        c = time.process_time()
        for _ in range(20_000):
            a * a
        best = min(best, (time.process_time() - c) / 20_000 * 1e6)
    return best


COLD_START = """
import sys, time
clocks = [(time.perf_counter(), time.process_time())]
import numpy as np
from pipeline.tracking import TreeTracker
from benchmarks.tracker import scene
clocks.append((time.perf_counter(), time.process_time()))
poses, frames = scene(105, 30, 30, 0)
tracker = TreeTracker()
for k in range(5):
    tracker.step(k, frames[k], poses[k])
clocks.append((time.perf_counter(), time.process_time()))
for k in range(5, 105):
    tracker.step(k, frames[k], poses[k])
clocks.append((time.perf_counter(), time.process_time()))
print(*(b[i] - a[i] for a, b in zip(clocks, clocks[1:]) for i in (0, 1)))
"""


def cold_and_cached_start() -> dict[str, float]:
    """Step 6 of the module docstring: seconds in two fresh interpreters sharing a new cache."""
    scratch = scratch_dir("tracker")
    try:
        parts = ("import", "first_5_frames", "next_100_frames")
        return numba_start_seconds(COLD_START, [], parts, scratch / "numba-cache")
    finally:
        remove_scratch(scratch)


def old_against_new(args: argparse.Namespace, cfg: TrackerConfig, fov: FieldOfView) -> Any:
    """Step 7 of the module docstring: ours against the tracker of ``args.old_rev``."""
    scratch = scratch_dir("tracker-old")
    try:
        source = subprocess.run(
            ["git", "show", f"{args.old_rev}:pipeline/tracking/tracker.py"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            check=False,
        )
        if source.returncode:
            raise SystemExit(f"git show {args.old_rev} failed: {source.stderr.strip()}")
        path = scratch / "tracker_old.py"
        path.write_text(source.stdout)
        spec = importlib.util.spec_from_file_location("tracker_old", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["tracker_old"] = module
        spec.loader.exec_module(module)
    finally:
        remove_scratch(scratch)
    result: dict[str, Any] = {"old_rev": args.old_rev}
    for label, detect_prob in (("clean", 1.0), ("with_misses_and_clutter", 0.9)):
        poses, frames = scene(args.frames, args.trees, args.detections, args.seed, detect_prob)

        def timed(make: Any, poses: FloatArray = poses, frames: list[FloatArray] = frames) -> Any:
            tracker = make(cfg, fov)
            c = time.process_time()
            out = [tracker.step(k, frames[k], poses[k]) for k in range(len(frames))]
            return len(frames) / (time.process_time() - c), out

        _, new_out = timed(TreeTracker)
        _, old_out = timed(module.TreeTracker)
        for k, (a, b) in enumerate(zip(new_out, old_out, strict=True)):
            same = a.rows.shape == b.rows.shape and np.array_equal(a.rows[:, :3], b.rows[:, :3])
            if not same or not np.allclose(a.rows, b.rows, rtol=0, atol=1e-12):
                raise SystemExit(f"{label}: the old tracker gives other tracks at frame {k}")
        new_fps, old_fps = [], []
        for r in range(args.rounds):
            makes = [TreeTracker, module.TreeTracker]
            got = {make: timed(make)[0] for make in (makes if r % 2 == 0 else makes[::-1])}
            new_fps.append(got[TreeTracker])
            old_fps.append(got[module.TreeTracker])
        ratios = [a / b for a, b in zip(new_fps, old_fps, strict=True)]
        log(f"old {args.old_rev} against new, {label}: ratios {[round(x, 1) for x in ratios]}")
        result[label] = {
            "new_frames_per_s_best": round(max(new_fps), 1),
            "old_frames_per_s_best": round(max(old_fps), 1),
            "ratio_new_old": round(statistics.median(ratios), 1),
        }
    return result


def _same(ours: Any, peer: Any) -> tuple[bool, str]:
    frames, tree_map = ours
    peer_frames, peer_map = peer
    for k, (a, b) in enumerate(zip(frames, peer_frames, strict=False)):
        rows = np.array(b, dtype=np.float64).reshape(-1, 9)
        if a.rows.shape != rows.shape:
            return False, f"frame {k}: {len(a.rows)} tracks against {len(rows)}"
        if not np.array_equal(a.rows[:, :3], rows[:, :3]):
            return False, f"frame {k}: track ids / confirmed / matched differ"
        if not np.allclose(a.rows[:, 3:], rows[:, 3:], rtol=0, atol=1e-9):
            return False, f"frame {k}: states differ by {np.abs(a.rows[:, 3:] - rows[:, 3:]).max()}"
    n = len(peer_frames)
    if n == len(frames):
        ours_map = np.column_stack(
            [tree_map.ids, tree_map.x_m, tree_map.y_m, tree_map.diameter_m,
             tree_map.diameter_sd_m, tree_map.observations]
        )  # fmt: skip
        theirs = np.array(peer_map, dtype=np.float64).reshape(-1, 6)
        if ours_map.shape != theirs.shape or not np.allclose(ours_map, theirs, atol=1e-9):
            return False, "tree maps differ"
    return True, "same tracks"


def _scenario(
    args: argparse.Namespace, cfg: TrackerConfig, fov: FieldOfView, detect_prob: float
) -> dict[str, Any]:
    n = max(args.frames, args.peer_frames)
    clutter = "clutter fills the rest" if detect_prob < 1 else "no clutter"
    log(f"scene: {args.trees} trees detected with p = {detect_prob} ({clutter}), "
        f"{args.detections} detections per frame, {n} frames")  # fmt: skip
    poses, frames = scene(n, args.trees, args.detections, args.seed, detect_prob)

    def ours(k: int) -> tuple[Timing, Any]:
        return _run(lambda: TreeTracker(cfg, fov), poses[:k], frames[:k], args.chunk)

    def peer(k: int) -> tuple[Timing, Any]:
        return _run(lambda: FilterpyTracker(cfg, fov), poses[:k], frames[:k], args.chunk // 10)

    _, peer_check = peer(args.peer_frames)
    ok, why = _same(ours(args.peer_frames)[1], peer_check)
    log(f"agreement over {args.peer_frames} frames: {why}")
    if not ok:
        raise SystemExit(f"the trackers disagree: {why}")
    log(f"timing ours over {args.frames} frames x {args.repeats}")
    ours_t, ours_out = _best(lambda: ours(args.frames), args.repeats)
    log(f"timing filterpy over {args.peer_frames} frames x {args.repeats}")
    peer_t, _ = _best(lambda: peer(args.peer_frames), args.repeats)
    fps, peer_fps = args.frames / ours_t.cpu_s, args.peer_frames / peer_t.cpu_s
    return {
        "detect_prob": detect_prob,
        "mean_live_tracks": round(float(np.mean([len(f) for f in ours_out[0]])), 1),
        "confirmed_trees_in_map": len(ours_out[1]),
        "same_tracks": ok,
        "frames_per_s": round(fps, 1),
        "frames_per_s_best_chunk": round(
            args.chunk / min(ours_t.chunk_cpu_s[1:] or ours_t.chunk_cpu_s), 1
        ),
        "frames_per_s_wall": round(args.frames / ours_t.wall_s, 1),
        "filterpy_frames_per_s": round(peer_fps, 1),
        "filterpy_frames_per_s_wall": round(args.peer_frames / peer_t.wall_s, 1),
        "speedup": round(fps / peer_fps, 1),
        "_poses": poses,
        "_frames": frames,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    try:
        import filterpy
    except ImportError:
        print("filterpy is not installed: pip install -e '.[bench]'", file=sys.stderr)
        raise SystemExit(2) from None
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    info = machine_info()  # the load at the start
    cfg, fov = TrackerConfig(), FieldOfView()
    calibration_before = _calibration_us()
    clean = _scenario(args, cfg, fov, 1.0)
    cluttered = _scenario(args, cfg, fov, 0.9)
    poses, frames = clean.pop("_poses"), clean.pop("_frames")
    cluttered.pop("_poses"), cluttered.pop("_frames")
    objects = {
        k: tuple(TreeDetection(*(float(v) for v in row)) for row in frames[k])
        for k in range(args.frames)
    }
    c0 = time.process_time()
    track_sequence(objects, poses[: args.frames], cfg, fov=fov)
    objects_fps = args.frames / (time.process_time() - c0)
    calibration = min(calibration_before, _calibration_us())
    start = {} if args.skip_cold else cold_and_cached_start()
    against_old = old_against_new(args, cfg, fov) if args.old_rev else {}
    fps, speedup = clean["frames_per_s"], clean["speedup"]
    return {
        "benchmark": "tracker",
        **info,
        "loadavg_1m_end": round(os.getloadavg()[0], 2),
        "threads": "OMP/MKL/OPENBLAS_NUM_THREADS=1, pinned to one CPU",
        "numpy": np.__version__,
        "scipy": metadata.version("scipy"),
        "filterpy": getattr(filterpy, "__version__", metadata.version("filterpy")),
        "numpy_small_op_us": round(calibration, 3),
        "trees": args.trees,
        "detections_per_frame": args.detections,
        "frames": args.frames,
        "peer_frames": args.peer_frames,
        "with_misses_and_clutter": cluttered,
        "objects_frames_per_s": round(objects_fps, 1),
        "numba_start": start,
        "against_old": against_old,
        **{k: v for k, v in clean.items() if k not in ("frames_per_s", "speedup")},
        "target_fps": TARGET_FPS,
        "target_speedup": TARGET_SPEEDUP,
        "meets_targets": fps >= TARGET_FPS and speedup >= TARGET_SPEEDUP,
        "frames_per_s": fps,
        "filterpy_frames_per_s": clean["filterpy_frames_per_s"],
        "speedup": speedup,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=4000, help="frames timed for ours")
    parser.add_argument("--peer-frames", type=int, default=400, help="frames timed for filterpy")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats (best is kept)")
    parser.add_argument("--chunk", type=int, default=250, help="frames per timed chunk (ours)")
    parser.add_argument("--trees", type=int, default=30, help="trees in view")
    parser.add_argument("--detections", type=int, default=30, help="detections per frame")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--skip-cold", action="store_true", help="skip the cold/cached starts")
    parser.add_argument("--old-rev", default="", help="git revision of a tracker to compare with")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds against it")
    args = parser.parse_args(argv)
    if min(args.frames, args.peer_frames, args.repeats, args.trees, args.detections,
           args.rounds) < 1:  # fmt: skip
        parser.error(
            "--frames, --peer-frames, --repeats, --trees, --detections, --rounds must be >= 1"
        )
    if args.chunk < 10:
        parser.error("--chunk must be >= 10")
    exit_cleanly_on_sigterm()
    emit(run(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
