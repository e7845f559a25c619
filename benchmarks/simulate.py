"""Benchmark: simulate a 720p analytic sequence (default 2,000 frames at 1280 x 720, 2 workers).

Measures wall time, frames per second, bytes written and peak memory of
``pipeline.sim.generate_sequence`` with the configuration ``arborist simulate`` builds (seed 0,
40 trees, drifted poses, uncompressed frames with colours and labels).

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.simulate [--frames 2000] [--width 1280 --height 720]
        [--workers 2] [--out DIR] [--keep] [--min-free-gib 15]

The output goes to a new folder under ``.bench-tmp/`` (or ``--out``, which must be absent or
empty) and is deleted afterwards, even on failure, unless ``--keep``. When the disk cannot hold
the frames and still keep ``--min-free-gib`` free, the frame count is scaled down (the JSON
says so in ``scaled_down_from``). The last line of stdout is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks import (
    BENCH_TMP,
    GIB,
    MIB,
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
from pipeline.sim import CameraIntrinsics, SimConfig, generate_sequence

#: Bytes of one uncompressed frame per pixel: points float32 x 3, colours uint8 x 3,
#: instance int32, semantic uint8.
BYTES_PER_PIXEL = 12 + 3 + 4 + 1
#: ``.npz`` container overhead per frame (zip entries and ``.npy`` headers), generous.
FRAME_OVERHEAD_BYTES = 4096


def frame_bytes_estimate(width: int, height: int) -> int:
    """Bytes of one simulated ``pointcloud/NNNNNN.npz`` frame (uncompressed, with labels)."""
    return width * height * BYTES_PER_PIXEL + FRAME_OVERHEAD_BYTES


def sim_config(frames: int, width: int, height: int, seed: int = 0) -> SimConfig:
    """The configuration ``arborist simulate --frames N --width W --height H`` uses."""
    camera = CameraIntrinsics()
    if (width, height) != (camera.width_px, camera.height_px):
        camera = camera.resized(width, height)
    return SimConfig(seed=seed, camera=camera, n_frames=frames)


def frames_that_fit(
    frames: int, per_frame: int, free: int, min_free: int, reserved: int = 0
) -> int:
    """The largest frame count <= ``frames`` whose output leaves ``min_free`` bytes free."""
    room = free - min_free - reserved
    return max(0, min(frames, room // per_frame))


def run(
    frames: int,
    width: int,
    height: int,
    workers: int,
    out: Path | None,
    keep: bool,
    min_free_gib: float,
) -> dict[str, Any]:
    if out is not None and out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SystemExit(f"--out {out}: must be absent or an empty folder")
    per_frame = frame_bytes_estimate(width, height)
    free = free_bytes(out if out is not None else BENCH_TMP)
    fit = frames_that_fit(frames, per_frame, free, int(min_free_gib * GIB))
    scaled_from = None
    if fit < frames:
        if fit < 1:
            raise SystemExit(
                f"not enough disk: {free / GIB:.1f} GiB free, one frame needs "
                f"{per_frame / MIB:.1f} MiB and {min_free_gib:g} GiB must stay free"
            )
        log(
            f"SCALED DOWN: {frames} frames need ~{frames * per_frame / GIB:.1f} GiB but only "
            f"{free / GIB:.1f} GiB are free and {min_free_gib:g} GiB must stay free; "
            f"simulating {fit} frames instead"
        )
        scaled_from, frames = frames, fit
    info = machine_info()
    config = sim_config(frames, width, height)
    log(
        f"simulating {frames} frames at {width}x{height} with {workers} workers "
        f"(~{frames * per_frame / GIB:.1f} GiB; {free / GIB:.1f} GiB free)"
    )
    created = out is None or not out.exists()
    target = scratch_dir("simulate") / "sequence" if out is None else out
    scratch_root = target.parent if out is None else None
    last_report = [time.perf_counter()]

    def progress(done: int, total: int) -> None:
        now = time.perf_counter()
        if now - last_report[0] >= 30 or done == total:
            last_report[0] = now
            log(f"simulate: {done}/{total} frames")

    try:
        usage0 = resource.getrusage(resource.RUSAGE_SELF)
        start = time.perf_counter()
        with TreeMemorySampler(pid=os.getpid()) as sampler:
            result = generate_sequence(target, config, workers=workers, on_progress=progress)
        wall = elapsed_since(start)
        usage1 = resource.getrusage(resource.RUSAGE_SELF)
        written = tree_bytes(target)
        frame_files = sum(1 for _ in (target / "pointcloud").glob("*.npz"))
    finally:
        if keep:
            log(f"kept the output in {target}")
        elif scratch_root is not None:
            remove_scratch(scratch_root)
        elif created:
            shutil.rmtree(target, ignore_errors=True)
        else:  # the user's empty folder: remove what we wrote into it, keep the folder
            for child in target.iterdir():
                if child.is_dir() and not child.is_symlink():
                    shutil.rmtree(child, ignore_errors=True)
                else:
                    child.unlink(missing_ok=True)
    cpu_user = usage1.ru_utime - usage0.ru_utime
    cpu_sys = usage1.ru_stime - usage0.ru_stime
    figures: dict[str, Any] = {
        "benchmark": "simulate",
        **info,
        "loadavg_1m_end": round(os.getloadavg()[0], 2),
        "sensor": getattr(config, "sensor", "analytic"),
        "frames": result.n_frames,
        "scaled_down_from": scaled_from,
        "width": width,
        "height": height,
        "workers": workers,
        "wall_s": wall,
        "generate_elapsed_s": round(result.elapsed_s, 3),
        "frames_per_s": round(result.n_frames / wall, 3),
        "s_per_frame": round(wall / result.n_frames, 4),
        "cpu_user_s": round(cpu_user, 1),
        "cpu_sys_s": round(cpu_sys, 1),
        "cpu_utilisation": round((cpu_user + cpu_sys) / wall, 2),
        "bytes_written": written,
        "gib_written": round(written / GIB, 2),
        "bytes_per_frame": round(written / result.n_frames),
        "write_mib_per_s": round(written / MIB / wall, 1),
        "frame_files": frame_files,
        "peak_rss_self_mib": round(maxrss_bytes(resource.RUSAGE_SELF) / MIB, 1),
        "peak_rss_children_mib": round(maxrss_bytes(resource.RUSAGE_CHILDREN) / MIB, 1),
        **sampler.figures(),
        "kept": str(target) if keep else None,
    }
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=2000, help="camera frames (default 2000)")
    parser.add_argument("--width", type=int, default=1280, help="image width (default 1280)")
    parser.add_argument("--height", type=int, default=720, help="image height (default 720)")
    parser.add_argument("--workers", type=int, default=2, help="render threads (default 2)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (absent or empty)")
    parser.add_argument("--keep", action="store_true", help="keep the output folder")
    parser.add_argument(
        "--min-free-gib", type=float, default=15.0, help="disk to leave free (default 15 GiB)"
    )
    args = parser.parse_args(argv)
    if args.frames < 1 or args.workers < 1 or args.width < 16 or args.height < 16:
        parser.error("--frames and --workers must be >= 1, --width/--height >= 16")
    exit_cleanly_on_sigterm()
    emit(
        run(
            args.frames,
            args.width,
            args.height,
            args.workers,
            args.out,
            args.keep,
            args.min_free_gib,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
