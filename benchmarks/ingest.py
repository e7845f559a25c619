"""Benchmark: ingest a 2,000-frame 720p sequence folder; the target is peak memory under 2 GB.

Steps:

1. Simulate ``--distinct`` frames (default 100) once, at ``--width`` x ``--height``.
2. Build a ``--frames``-frame sequence folder (default 2,000) whose ``pointcloud/NNNNNN.npz`` are
   hard links cycling over those frames (so the input costs the disk only the distinct frames),
   with 2,000 poses: the simulated walk's poses cycled, each cycle's translations shifted by
   the walk's extent so that every pose is distinct, timestamps continuing on the camera clock;
   same ``calibration.yaml`` and ground truth.
3. Run ``arborist ingest`` (what users run) in a subprocess with a fresh ``ARBORIST_DATA_DIR``
   and ``ARBORIST_EXECUTOR=local``, ``ARBORIST_EXECUTOR_WORKERS=--workers``, under
   ``/usr/bin/time -v`` where it exists, sampling the memory of the whole process tree (the CLI,
   the forkserver and the pool workers) with psutil.
4. Naive peer, same run: a subprocess that opens the same folder and loads ``--naive-frames``
   frames (default 200) into one list before doing anything, as an ingest that loads first and
   writes afterwards would. Its memory is extrapolated linearly to ``--frames``:
   ``base + (peak - base) / naive_frames * frames``.

The store ingest writes holds points and colours (15 bytes per pixel: ~27.6 GB for 2,000 720p
frames). When the disk cannot hold it and keep ``--min-free-gib`` free (default 15), the frame
count is scaled down and the JSON says so in ``scaled_down_from``. Everything is written below
``.bench-tmp/`` and deleted afterwards, even on failure.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.ingest [--frames 2000] [--distinct 100] [--workers 2]
        [--naive-frames 200] [--skip-naive] [--width 1280 --height 720]

The last line of stdout is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from benchmarks import (
    BENCH_TMP,
    GIB,
    MIB,
    REPO_ROOT,
    TreeMemorySampler,
    elapsed_since,
    emit,
    exit_cleanly_on_sigterm,
    free_bytes,
    log,
    machine_info,
    maxrss_bytes,
    remove_scratch,
    scratch_dir,
    tree_bytes,
)
from benchmarks.simulate import frame_bytes_estimate, frames_that_fit, sim_config
from pipeline.io.sequence.folder import (
    CALIBRATION_FILE,
    POINTCLOUD_DIR,
    POSES_FILE,
    POSES_TRUE_FILE,
    TREES_FILE,
    frame_path,
    read_poses,
    write_poses,
)
from pipeline.sim import generate_sequence

#: Bytes per pixel of a stored frame: points float32 x 3 and colours uint8 x 3.
STORE_BYTES_PER_PIXEL = 12 + 3
#: Per stored frame: two ``.npy`` headers and two ``.meta.json`` sidecars, generous.
STORE_OVERHEAD_BYTES = 4 * 4096
#: Database, poses, ground truth, logs.
FIXED_RESERVE_BYTES = 256 * MIB
#: The naive peer may use at most this share of the memory available when it starts.
NAIVE_MEMORY_SHARE = 0.6
GB = 1000**3
TARGET_PEAK_BYTES = 2 * GB


def store_bytes_estimate(width: int, height: int) -> int:
    return width * height * STORE_BYTES_PER_PIXEL + STORE_OVERHEAD_BYTES


def _cycled_poses(poses: np.ndarray, n: int) -> np.ndarray:
    """``n`` poses: ``poses`` repeated, cycle ``c`` shifted by ``c`` times the walk's extent."""
    k = len(poses)
    t = poses[:, :3, 3]
    step = t[1] - t[0] if k > 1 else np.zeros(3)
    shift = t[-1] - t[0] + step
    if np.linalg.norm(shift) < 1e-3:  # a walk that comes back to its start
        shift = np.array([1.0, 0.0, 0.0])
    index = np.arange(n)
    out = poses[index % k].copy()
    out[:, :3, 3] += (index // k)[:, None] * shift[None, :]
    return out


def build_cycled_folder(distinct: Path, target: Path, n: int) -> int:
    """Write an ``n``-frame sequence folder at ``target`` hard-linking the frames of ``distinct``.

    Returns the number of distinct frame files it links to.
    """
    times, poses = read_poses(distinct / POSES_FILE)
    k = len(times)
    dt = float(times[1] - times[0]) if k > 1 else 1.0 / 60.0
    new_times = np.arange(n, dtype=np.float64) * dt
    (target / POINTCLOUD_DIR).mkdir(parents=True)
    shutil.copyfile(distinct / CALIBRATION_FILE, target / CALIBRATION_FILE)
    write_poses(target / POSES_FILE, new_times, _cycled_poses(poses, n))
    if (distinct / POSES_TRUE_FILE).is_file():
        (target / POSES_TRUE_FILE).parent.mkdir(parents=True, exist_ok=True)
        _, true_poses = read_poses(distinct / POSES_TRUE_FILE)
        write_poses(target / POSES_TRUE_FILE, new_times, _cycled_poses(true_poses, n))
    if (distinct / TREES_FILE).is_file():
        (target / TREES_FILE).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(distinct / TREES_FILE, target / TREES_FILE)
    for i in range(n):
        os.link(frame_path(distinct, i % k), frame_path(target, i))
    return k


def _parse_gnu_time(path: Path) -> dict[str, Any]:
    """The maximum RSS of a ``/usr/bin/time -v`` report (the largest single process it saw)."""
    if not path.is_file():
        return {}
    text = path.read_text()
    out: dict[str, Any] = {}
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    if m:
        out["time_v_max_single_process_rss_mib"] = round(int(m.group(1)) / 1024, 1)
    return out


def run_ingest_cli(seq: Path, data_dir: Path, workers: int, logs: Path) -> dict[str, Any]:
    """Run ``arborist ingest`` on ``seq`` and measure it."""
    arborist = REPO_ROOT / ".venv" / "bin" / "arborist"
    if not arborist.is_file():
        found = shutil.which("arborist")
        if found is None:
            raise SystemExit("cannot find the arborist CLI (.venv/bin/arborist)")
        arborist = Path(found)
    cli = [str(arborist), "ingest", str(seq), "--name", "bench-ingest"]
    time_report = logs / "time-v.txt"
    gnu_time = Path("/usr/bin/time")
    cmd = [str(gnu_time), "-v", "-o", str(time_report), *cli] if gnu_time.is_file() else cli
    if not gnu_time.is_file():
        log("/usr/bin/time not found: only the psutil samples measure the ingest")
    env = {
        **os.environ,
        "ARBORIST_DATA_DIR": str(data_dir),
        "ARBORIST_EXECUTOR": "local",
        "ARBORIST_EXECUTOR_WORKERS": str(workers),
    }
    log(f"running: {' '.join(cmd)}")
    with (logs / "ingest.stdout").open("wb") as out, (logs / "ingest.stderr").open("wb") as err:
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, env=env, cwd=REPO_ROOT)
        try:
            with TreeMemorySampler(proc.pid) as sampler:
                rc = proc.wait()
        except BaseException:
            proc.kill()  # the one process we started; its pool exits with it
            proc.wait()
            raise
        wall = elapsed_since(start)
    if rc != 0:
        tail = (logs / "ingest.stderr").read_text(errors="replace")[-3000:]
        raise SystemExit(f"arborist ingest failed (exit {rc}):\n{tail}")
    figures: dict[str, Any] = {
        "wall_s": wall,
        **sampler.figures(),
        "rusage_children_max_single_process_rss_mib": round(
            maxrss_bytes(resource.RUSAGE_CHILDREN) / MIB, 1
        ),
        **_parse_gnu_time(time_report),
        "cli_output": (logs / "ingest.stdout").read_text(errors="replace").strip()[-300:],
    }
    return figures


def run_naive_peer(seq: Path, n: int) -> dict[str, Any]:
    """Run this module's ``--naive-peer`` mode in a subprocess and measure it the same way."""
    cmd = [sys.executable, "-m", "benchmarks.ingest", "--naive-peer", str(seq), "--naive-frames"]
    cmd.append(str(n))
    log(f"naive peer: loading {n} frames into one list")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, cwd=REPO_ROOT, text=True)
    try:
        with TreeMemorySampler(proc.pid) as sampler:
            stdout, _ = proc.communicate()
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    if proc.returncode != 0:
        raise SystemExit(f"naive peer failed (exit {proc.returncode})")
    inner = json.loads(stdout.strip().splitlines()[-1])
    return {**inner, **sampler.figures()}


def naive_peer_main(seq: Path, n: int) -> int:
    """Load ``n`` frames of ``seq`` into one list (the naive ingest's first step); print JSON."""
    from pipeline.ingest.open import open_source

    source = open_source(seq, "auto")
    me = psutil.Process()
    base = me.memory_info().rss
    start = time.perf_counter()
    frames = [source.load_frame(i) for i in range(n)]
    load_s = elapsed_since(start)
    held = sum(
        a.nbytes
        for f in frames
        for a in (f.points, f.colors, f.instance, f.semantic)
        if a is not None
    )
    result = {
        "frames_loaded": len(frames),
        "base_rss_bytes": base,
        "peak_rss_bytes": maxrss_bytes(resource.RUSAGE_SELF),
        "array_bytes_held": held,
        "load_s": load_s,
    }
    del frames
    print(json.dumps(result), flush=True)
    return 0


def run(args: argparse.Namespace) -> dict[str, Any]:
    width, height = args.width, args.height
    frames, distinct = args.frames, min(args.distinct, args.frames)
    source_bytes = distinct * frame_bytes_estimate(width, height)
    per_frame = store_bytes_estimate(width, height)
    free = free_bytes(BENCH_TMP)
    min_free = int(args.min_free_gib * GIB)
    fit = frames_that_fit(frames, per_frame, free, min_free, source_bytes + FIXED_RESERVE_BYTES)
    scaled_from = None
    if fit < frames:
        if fit < 1:
            raise SystemExit(
                f"not enough disk: {free / GIB:.1f} GiB free, {args.min_free_gib:g} GiB must stay free"
            )
        log(
            f"SCALED DOWN: ingesting {frames} frames needs ~"
            f"{(frames * per_frame + source_bytes) / GIB:.1f} GiB but only {free / GIB:.1f} GiB "
            f"are free and {args.min_free_gib:g} GiB must stay free; ingesting {fit} frames instead"
        )
        scaled_from, frames = frames, fit
        distinct = min(distinct, frames)
    info = machine_info()
    log(
        f"disk: {free / GIB:.1f} GiB free; this run writes ~{source_bytes / GIB:.1f} GiB of "
        f"distinct frames and a ~{frames * per_frame / GIB:.1f} GiB store"
    )
    work = scratch_dir("ingest")
    try:
        distinct_dir, seq, data_dir, logs = (work / p for p in ("distinct", "seq", "data", "logs"))
        logs.mkdir()
        log(f"simulating {distinct} distinct frames at {width}x{height}")
        start = time.perf_counter()
        generate_sequence(distinct_dir, sim_config(distinct, width, height), workers=args.workers)
        simulate_s = elapsed_since(start)
        linked = build_cycled_folder(distinct_dir, seq, frames)
        input_logical = sum(f.stat().st_size for f in (seq / POINTCLOUD_DIR).iterdir())
        log(f"built a {frames}-frame folder hard-linking {linked} frames; ingesting")
        ingest = run_ingest_cli(seq, data_dir, args.workers, logs)
        store_dir = data_dir / "sequences"
        stored = tree_bytes(store_dir)
        stored_frames = len(list(store_dir.glob("*/frames/*.points.npy")))
        if stored_frames != frames:
            raise SystemExit(f"the store holds {stored_frames} frames, expected {frames}")
        shutil.rmtree(data_dir)  # free the disk before the peer runs
        naive: dict[str, Any] | None = None
        if not args.skip_naive:
            available = psutil.virtual_memory().available
            n_naive = min(args.naive_frames, frames)
            per_loaded = frame_bytes_estimate(width, height)
            limit = int(available * NAIVE_MEMORY_SHARE) // per_loaded
            if n_naive > limit:
                log(f"naive peer: only {limit} frames fit in memory now; loading those")
                n_naive = max(1, limit)
            naive = run_naive_peer(seq, n_naive)
    finally:
        remove_scratch(work)
    peak_pss = ingest["sampled_tree_pss_mib"] * MIB
    peak_rss = ingest["sampled_tree_rss_mib"] * MIB
    figures: dict[str, Any] = {
        "benchmark": "ingest",
        **info,
        "loadavg_1m_end": round(os.getloadavg()[0], 2),
        "frames": frames,
        "scaled_down_from": scaled_from,
        "distinct_frames": distinct,
        "width": width,
        "height": height,
        "workers": args.workers,
        "simulate_distinct_s": simulate_s,
        "input_logical_gib": round(input_logical / GIB, 2),
        "ingest_wall_s": ingest.pop("wall_s"),
    }
    figures["ingest_frames_per_s"] = round(frames / figures["ingest_wall_s"], 2)
    figures.update(
        {
            "store_bytes": stored,
            "store_gib": round(stored / GIB, 2),
            "store_write_mib_per_s": round(stored / MIB / figures["ingest_wall_s"], 1),
            **{f"ingest_{k}": v for k, v in ingest.items()},
            "target_peak_gb": TARGET_PEAK_BYTES / GB,
            "ingest_peak_tree_rss_gb": round(peak_rss / GB, 3),
            "ingest_peak_tree_pss_gb": round(peak_pss / GB, 3),
            "meets_target": peak_rss < TARGET_PEAK_BYTES,
        }
    )
    if naive is not None:
        n = naive["frames_loaded"]
        base, peak = naive["base_rss_bytes"], naive["peak_rss_bytes"]
        slope = (peak - base) / n
        extrapolated = base + slope * frames
        # What a naive ingest would hold if it dropped the labels and kept only what is stored.
        stored_only = base + frames * width * height * STORE_BYTES_PER_PIXEL
        figures.update(
            {
                "naive_frames_loaded": n,
                "naive_load_s": naive["load_s"],
                "naive_base_rss_mib": round(base / MIB, 1),
                "naive_peak_rss_mib": round(peak / MIB, 1),
                "naive_sampled_rss_mib": naive["sampled_tree_rss_mib"],
                "naive_array_mib_held": round(naive["array_bytes_held"] / MIB, 1),
                "naive_mib_per_frame": round(slope / MIB, 2),
                "naive_extrapolated_peak_gib": round(extrapolated / GIB, 2),
                "naive_extrapolated_peak_gb": round(extrapolated / GB, 2),
                "naive_extrapolation": f"linear from {n} to {frames} frames",
                "naive_over_ingest_peak_ratio": round(extrapolated / peak_rss, 1),
                "naive_points_colors_only_extrapolated_gib": round(stored_only / GIB, 2),
                "naive_points_colors_only_over_ingest_peak_ratio": round(stored_only / peak_rss, 1),
            }
        )
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=2000, help="frames to ingest (2000)")
    parser.add_argument("--distinct", type=int, default=100, help="distinct simulated frames (100)")
    parser.add_argument("--width", type=int, default=1280, help="image width (1280)")
    parser.add_argument("--height", type=int, default=720, help="image height (720)")
    parser.add_argument("--workers", type=int, default=2, help="ingest processes (2)")
    parser.add_argument("--naive-frames", type=int, default=200, help="naive peer's frames (200)")
    parser.add_argument("--skip-naive", action="store_true", help="do not run the naive peer")
    parser.add_argument(
        "--min-free-gib", type=float, default=15.0, help="disk to leave free (15 GiB)"
    )
    parser.add_argument("--naive-peer", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.naive_peer is not None:
        return naive_peer_main(args.naive_peer, args.naive_frames)
    if min(args.frames, args.distinct, args.workers, args.naive_frames) < 1:
        parser.error("--frames, --distinct, --workers and --naive-frames must be >= 1")
    exit_cleanly_on_sigterm()
    emit(run(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
