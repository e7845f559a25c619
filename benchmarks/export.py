"""Benchmark: labels, sparsification and KITTI export of a 2,000-frame 720p sequence.

The issue's target: ``generate_labels`` + ``sparsify_sequence`` + ``export_dataset`` of a
2,000-frame 1280 x 720 sequence in under 2 minutes on 2 cores, with peak memory (RSS of the whole
process tree) under 2 GB.

Setup (not timed):

1. Simulate ``--distinct`` frames (default 100, every ``--stride``-th camera frame, default 9, of the walk) of
   a 20 m plot with two rows of 10 trees along the walk, at ``--width`` x ``--height``.
2. Build a ``--frames``-frame sequence folder (default 2,000) whose ``pointcloud/NNNNNN.npz`` are
   hard links cycling over those frames, with the poses cycled the same way (frame ``i`` has the
   pose of distinct frame ``i % distinct``, so every frame sees the map where its points are).
3. In a fresh data directory: ingest it (a ~27 GB store: every stored frame is its own file),
   fuse the map from the distinct frames only (the other frames repeat them; the fused map is
   handed to the 2,000-frame sequence as its ``map.ply``), cluster (``ClusterParams()``) and
   accept every proposed cluster (``review.accept_all_proposed``).

Timed: a fresh subprocess (what a CLI run costs: imports included in its wall time but not in
``seconds``) opens the data directory and runs ``generate_labels_and_sparsify`` (labels and sparse
frames from one read of each frame) and ``export_dataset`` on one
``pipeline.executor.ProcessPoolExecutor(--workers)``; with ``--separate``, ``generate_labels`` then
``sparsify_sequence`` (two passes) instead of the first. The parent samples
the memory of that subprocess's tree (it, the forkserver and the pool workers) with psutil every
0.1 s (peaks between samples are missed; ``ru_maxrss`` of each process is exact but per
process). ``seconds`` is the wall time of the three stages, pool start-up and shut-down included.

The disk must hold the distinct frames, the store, the sparse frames and the export and keep
``--min-free-gib`` free (default 15); otherwise the frame count is scaled down and the JSON says so
in ``scaled_down_from``. Everything is written below ``.bench-tmp/`` and deleted afterwards, even
on failure. The machine is shared: ``loadavg_1m_*`` show how busy it was.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.export [--frames 2000] [--distinct 100] [--workers 2]
        [--width 1280 --height 720] [--stride 9] [--separate] [--compare]

The last line of stdout is one JSON object with ``frames``, ``seconds``, ``peak_rss_mb`` and a
per-stage breakdown.
"""

from __future__ import annotations

import argparse
import json
import os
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
    remove_scratch,
    scratch_dir,
    tree_bytes,
)

GB = 1000**3
MB = 1000**2
TARGET_SECONDS = 120.0
TARGET_PEAK_BYTES = 2 * GB
SEQUENCE = "bench-export"
DISTINCT_SEQUENCE = "bench-export-distinct"
DATASET = "bench-export"
#: Per frame on top of the store: the sparse frame (at most 128 x 512 points x 16 bytes) and its
#: export copy, labels, calibration, generously.
SPARSE_EXPORT_BYTES_PER_FRAME = 2 * (128 * 512 * 16 + 8192)


def _sim_config(distinct: int, width: int, height: int, stride: int) -> Any:
    """A 20 m plot with two rows of 10 trees along the walk (2 m apart, rows 4 m apart)."""
    from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig

    camera = CameraIntrinsics()
    if (width, height) != (camera.width_px, camera.height_px):
        camera = camera.resized(width, height)
    scene = SceneConfig(layout="rows", plot_size_m=20.0, row_tree_spacing_m=2.0, row_spacing_m=4.0)
    return SimConfig(
        seed=0, scene=scene, camera=camera, n_frames=distinct * stride, frame_stride=stride
    )


def build_repeated_folder(distinct: Path, target: Path, n: int) -> int:
    """An ``n``-frame folder at ``target`` hard-linking ``distinct``'s frames, poses repeated."""
    from pipeline.io.sequence.folder import (
        CALIBRATION_FILE,
        POINTCLOUD_DIR,
        POSES_FILE,
        frame_path,
        read_poses,
        write_poses,
    )

    times, poses = read_poses(distinct / POSES_FILE)
    k = len(times)
    dt = float(times[1] - times[0]) if k > 1 else 1.0 / 60.0
    (target / POINTCLOUD_DIR).mkdir(parents=True)
    shutil.copyfile(distinct / CALIBRATION_FILE, target / CALIBRATION_FILE)
    write_poses(target / POSES_FILE, np.arange(n) * dt, poses[np.arange(n) % k])
    for i in range(n):
        os.link(frame_path(distinct, i % k), frame_path(target, i))
    return k


def _write_ply(path: Path, points: np.ndarray, colors: np.ndarray | None) -> None:
    """A binary little-endian PLY of float32 x y z (and uint8 red green blue)."""
    n = len(points)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rows = np.empty(n, dtype=np.dtype(fields))
    for i, axis in enumerate("xyz"):
        rows[axis] = points[:, i]
    if colors is not None:
        for i, channel in enumerate(("red", "green", "blue")):
            rows[channel] = colors[:, i]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += ["property float x", "property float y", "property float z"]
    if colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header.append("end_header")
    with path.open("wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(rows.tobytes())


def setup(distinct_dir: Path, seq: Path, data_dir: Path, workers: int) -> dict[str, Any]:
    """Ingest, fuse (distinct frames), cluster and accept; returns the setup's timings."""
    from sqlmodel import Session

    from app.runtime import Runtime
    from app.services import clustering, ingest, mapping, review
    from app.services.storage import sequence_store
    from app.settings import Settings
    from pipeline.executor import ProcessPoolExecutor
    from pipeline.io.sequence.folder import POINTCLOUD_DIR
    from pipeline.store.layout import MAP_COLORS_KEY, MAP_POINTS_KEY

    figures: dict[str, Any] = {}
    runtime = Runtime.open(Settings(data_dir=data_dir, executor="local"))
    try:
        with Session(runtime.engine) as session, ProcessPoolExecutor(workers) as pool:
            sequences_dir = runtime.settings.sequences_dir
            start = time.perf_counter()
            small = ingest.ingest_sequence(
                session, sequences_dir=sequences_dir, data_dir=data_dir, path=distinct_dir,
                name=DISTINCT_SEQUENCE, actor_id=None, executor=pool,
            )  # fmt: skip
            small = mapping.fuse_sequence(
                session, data_dir=data_dir, sequence_id=small.id or 0,
                params=mapping.FuseParams(max_range_m=6.0), actor_id=None, executor=pool,
            )  # fmt: skip
            small_store = sequence_store(data_dir, small)
            points = np.asarray(small_store.read(MAP_POINTS_KEY))
            colors = (
                np.asarray(small_store.read(MAP_COLORS_KEY))
                if small_store.exists(MAP_COLORS_KEY)
                else None
            )
            _write_ply(seq / "map.ply", points, colors)
            shutil.rmtree(small_store.root)  # its frames are not needed any more
            figures["setup_fuse_distinct_s"] = elapsed_since(start)
            figures["map_points"] = len(points)
            log(f"fused {len(points):,} map points from the distinct frames; ingesting {seq}")
            start = time.perf_counter()
            sequence = ingest.ingest_sequence(
                session, sequences_dir=sequences_dir, data_dir=data_dir, path=seq,
                name=SEQUENCE, actor_id=None, executor=pool,
            )  # fmt: skip
            figures["setup_ingest_s"] = elapsed_since(start)
            n_linked = len(list((seq / POINTCLOUD_DIR).iterdir()))
            if sequence.frame_count != n_linked:
                raise SystemExit(f"ingested {sequence.frame_count} frames, expected {n_linked}")
            start = time.perf_counter()
            sequence = mapping.fuse_sequence(
                session, data_dir=data_dir, sequence_id=sequence.id or 0,
                params=mapping.FuseParams(max_range_m=6.0, use_provided_map=True), actor_id=None,
            )  # fmt: skip
            run = clustering.cluster_sequence(
                session, data_dir=data_dir, sequence_id=sequence.id or 0,
                params=clustering.ClusterParams(), actor_id=None,
            )  # fmt: skip
            accepted = review.accept_all_proposed(
                session, cluster_set_id=run.id or 0, actor_id=None
            )
            figures["setup_cluster_s"] = elapsed_since(start)
            figures["accepted_clusters"] = accepted
            figures["store_gib"] = round(tree_bytes(runtime.settings.sequences_dir) / GIB, 2)
            log(f"accepted {accepted} clusters; store {figures['store_gib']} GiB")
    finally:
        runtime.close()
    return figures


def dataset_name(separate: bool) -> str:
    return f"{DATASET}-separate" if separate else DATASET


STAGE_KEYS = (
    "labels_sparsify_s", "labels_sparsify_cpu_s", "labels_s", "labels_cpu_s", "sparsify_s",
    "sparsify_cpu_s", "export_s", "export_cpu_s", "pool_shutdown_s",
)  # fmt: skip


def tree_cpu_s() -> float:
    """CPU seconds of this process and its live descendants (the pool's workers persist)."""
    me = psutil.Process()
    total = 0.0
    for proc in (me, *me.children(recursive=True)):
        try:
            times = proc.cpu_times()
        except psutil.Error:
            continue
        total += times.user + times.system
    return round(total, 2)


def stages_main(data_dir: Path, workers: int, separate: bool) -> int:
    """The timed part, in its own process: labels and sparsify, export; prints JSON.

    By default labels and sparse frames come from one pass over the frames
    (``generate_labels_and_sparsify``); ``separate`` runs ``generate_labels`` then
    ``sparsify_sequence`` instead (two passes, each frame read twice).
    """
    wall_start = time.perf_counter()
    from sqlmodel import Session

    from app.runtime import Runtime
    from app.services import exports, labeling
    from app.services.sequences import get_sequence_by_name
    from app.settings import Settings
    from pipeline.executor import ProcessPoolExecutor

    imports_s = elapsed_since(wall_start)
    runtime = Runtime.open(Settings(data_dir=data_dir, executor="local"))
    out: dict[str, Any] = {"imports_s": imports_s}
    try:
        with Session(runtime.engine) as session:
            sequence = get_sequence_by_name(session, name=SEQUENCE)
            sid = sequence.id or 0
            start = time.perf_counter()
            with ProcessPoolExecutor(workers) as pool:
                if separate:
                    t, cpu = time.perf_counter(), tree_cpu_s()
                    label_set = labeling.generate_labels(
                        session, data_dir=data_dir, sequence_id=sid,
                        params=labeling.LabelParams(), actor_id=None, executor=pool,
                    )  # fmt: skip
                    out["labels_s"] = elapsed_since(t)
                    out["labels_cpu_s"] = round(tree_cpu_s() - cpu, 2)
                    t, cpu = time.perf_counter(), tree_cpu_s()
                    out["sparse_points"] = labeling.sparsify_sequence(
                        session, data_dir=data_dir, sequence_id=sid,
                        params=labeling.SparsifyParams(), actor_id=None, executor=pool,
                    )  # fmt: skip
                    out["sparsify_s"] = elapsed_since(t)
                    out["sparsify_cpu_s"] = round(tree_cpu_s() - cpu, 2)
                else:
                    t, cpu = time.perf_counter(), tree_cpu_s()
                    label_set, out["sparse_points"] = labeling.generate_labels_and_sparsify(
                        session, data_dir=data_dir, sequence_id=sid,
                        params=labeling.LabelParams(), sparsify=labeling.SparsifyParams(),
                        actor_id=None, executor=pool,
                    )  # fmt: skip
                    out["labels_sparsify_s"] = elapsed_since(t)
                    out["labels_sparsify_cpu_s"] = round(tree_cpu_s() - cpu, 2)
                out["boxes"] = label_set.box_count
                out["labeled_frames"] = label_set.labeled_frame_count
                t, cpu = time.perf_counter(), tree_cpu_s()
                dataset = exports.export_dataset(
                    session, data_dir=data_dir, actor_id=None, executor=pool,
                    params=exports.ExportParams(name=dataset_name(separate), sequences=[SEQUENCE],
                                                split="all_train"),
                )  # fmt: skip
                out["export_s"] = elapsed_since(t)
                out["export_cpu_s"] = round(tree_cpu_s() - cpu, 2)
                out["exported_frames"] = dataset.frame_count
                out["exported_labels"] = dataset.label_count
                t = time.perf_counter()
            out["pool_shutdown_s"] = elapsed_since(t)
            out["seconds"] = elapsed_since(start)
            out["frames"] = sequence.frame_count
    finally:
        runtime.close()
    print(json.dumps(out), flush=True)
    return 0


def run_stages(data_dir: Path, workers: int, logs: Path, separate: bool) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "benchmarks.export", "--stages", str(data_dir)]
    cmd += ["--workers", str(workers)] + (["--separate"] if separate else [])
    log(f"timed: {' '.join(cmd)}")
    with (logs / "stages.stderr").open("wb") as err:
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, cwd=REPO_ROOT, text=True)
        try:
            with TreeMemorySampler(proc.pid) as sampler:
                stdout, _ = proc.communicate()
        except BaseException:
            proc.kill()  # the one process we started; its pool exits with it
            proc.wait()
            raise
        wall = elapsed_since(start)
    if proc.returncode != 0:
        tail = (logs / "stages.stderr").read_text(errors="replace")[-3000:]
        raise SystemExit(f"timed stages failed (exit {proc.returncode}):\n{tail}")
    inner = json.loads(stdout.strip().splitlines()[-1])
    return {**inner, "process_wall_s": wall, **sampler.figures(), "_peak": sampler.peak_rss,
            "_peak_pss": sampler.peak_pss}  # fmt: skip


def run(args: argparse.Namespace) -> dict[str, Any]:
    # Imported here, not at the top: the pool workers import this module (``__main__``), and
    # the simulator does not belong in their memory.
    from benchmarks.ingest import FIXED_RESERVE_BYTES, store_bytes_estimate
    from benchmarks.simulate import frame_bytes_estimate, frames_that_fit
    from pipeline.sim import generate_sequence

    width, height = args.width, args.height
    frames, distinct = args.frames, min(args.distinct, args.frames)
    source_bytes = distinct * (
        frame_bytes_estimate(width, height) + store_bytes_estimate(width, height)
    )
    per_frame = store_bytes_estimate(width, height) + SPARSE_EXPORT_BYTES_PER_FRAME * (
        2 if args.compare else 1
    )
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
            f"SCALED DOWN: {frames} frames need ~{(frames * per_frame + source_bytes) / GIB:.1f} "
            f"GiB but only {free / GIB:.1f} GiB are free and {args.min_free_gib:g} GiB must stay "
            f"free; using {fit} frames instead"
        )
        scaled_from, frames = frames, fit
        distinct = min(distinct, frames)
    info = machine_info()
    total = frames * per_frame + source_bytes
    log(f"disk: {free / GIB:.1f} GiB free; this run writes ~{total / GIB:.1f} GiB")
    work = scratch_dir("export")
    try:
        distinct_dir, seq, data_dir, logs = (work / p for p in ("distinct", "seq", "data", "logs"))
        logs.mkdir()
        log(f"simulating {distinct} distinct frames at {width}x{height}")
        start = time.perf_counter()
        config = _sim_config(distinct, width, height, args.stride)
        sim = generate_sequence(distinct_dir, config, workers=args.workers)
        simulate_s = elapsed_since(start)
        build_repeated_folder(distinct_dir, seq, frames)
        prepared = setup(distinct_dir, seq, data_dir, args.workers)
        timed = run_stages(data_dir, args.workers, logs, args.separate)
        compared: dict[str, Any] | None = None
        if args.compare:  # the other way, on the same store, after the first (same cache state)
            other = run_stages(data_dir, args.workers, logs, not args.separate)
            compared = {
                "stages": "combined" if args.separate else "separate",
                **{k: other[k] for k in (*STAGE_KEYS, "seconds") if k in other},
                "sampled_tree_cpu_s": other.get("sampled_tree_cpu_s"),
                "peak_rss_mb": round(other["_peak"] / MB, 1),
                "loadavg_1m_end": round(os.getloadavg()[0], 2),
            }
        export_dir = data_dir / "exports" / dataset_name(args.separate)
        export_bytes = tree_bytes(export_dir)
        names = [dataset_name(args.separate)] + (
            [dataset_name(not args.separate)] if args.compare else []
        )
        for name in names:
            folder = data_dir / "exports" / name
            velodyne = len(list((folder / "training" / "velodyne").glob("*.bin")))
            if velodyne != frames:
                raise SystemExit(f"the export {name} holds {velodyne} frames, expected {frames}")
    finally:
        remove_scratch(work)
    peak, peak_pss = timed.pop("_peak"), timed.pop("_peak_pss")
    seconds = timed.pop("seconds")
    figures: dict[str, Any] = {
        "benchmark": "export",
        **info,
        "loadavg_1m_end": round(os.getloadavg()[0], 2),
        "scaled_down_from": scaled_from,
        "distinct_frames": distinct,
        "width": width,
        "height": height,
        "trees": sim.n_trees,
        "workers": args.workers,
        "simulate_distinct_s": simulate_s,
        **prepared,
        "stages": "separate" if args.separate else "combined",
        **{k: timed.pop(k) for k in STAGE_KEYS if k in timed},
        **timed,
        # CPU seconds of the timed process tree over the workers: the wall time as many idle
        # cores could not beat (I/O waits come on top). On a shared machine the wall time is
        # longer by the share other processes took.
        "two_core_cpu_bound_s": round(timed["sampled_tree_cpu_s"] / args.workers, 1),
        "export_mib": round(export_bytes / MIB, 1),
        "target_seconds": TARGET_SECONDS,
        "target_peak_rss_mb": TARGET_PEAK_BYTES / MB,
        "peak_pss_mb": round(peak_pss / MB, 1),
        "meets_target": seconds < TARGET_SECONDS and peak < TARGET_PEAK_BYTES,
        "compared": compared,
    }
    figures["frames_per_s"] = round(figures["frames"] / seconds, 2)
    figures["frames"] = figures.pop("frames")
    figures["seconds"] = seconds
    figures["peak_rss_mb"] = round(peak / MB, 1)
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=2000, help="frames of the sequence (2000)")
    parser.add_argument("--distinct", type=int, default=100, help="distinct simulated frames (100)")
    parser.add_argument("--width", type=int, default=1280, help="image width (1280)")
    parser.add_argument("--height", type=int, default=720, help="image height (720)")
    parser.add_argument(
        "--stride", type=int, default=9, help="camera frames per distinct frame (9)"
    )
    parser.add_argument("--workers", type=int, default=2, help="pool processes (2)")
    parser.add_argument(
        "--min-free-gib", type=float, default=15.0, help="disk to leave free (15 GiB)"
    )
    parser.add_argument(
        "--separate",
        action="store_true",
        help="labels, then sparsify, as two passes over the frames (the default: one pass)",
    )
    parser.add_argument(
        "--compare",
        action="store_true",
        help="then time the other way too (separate or combined), on the same store",
    )
    parser.add_argument("--stages", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.stages is not None:
        return stages_main(args.stages, args.workers, args.separate)
    if min(args.frames, args.distinct, args.workers, args.stride) < 1:
        parser.error("--frames, --distinct, --stride and --workers must be >= 1")
    exit_cleanly_on_sigterm()
    emit(run(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
