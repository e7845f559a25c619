"""Benchmark: the frame-parallel stages on Ray (``ARBORIST_EXECUTOR=ray``) against the local pool.

One simulated walk (``--frames`` frames at ``--width`` x ``--height``) is ingested and fused twice
in this process, through the services: first with the local process pool of ``--workers``
processes (the peer), then on a local Ray instance of ``--workers`` CPUs started here
(``ray.init``; its start-up is timed apart). Both runs must store byte-identical frames and map
(the benchmark fails otherwise). Wall-clock seconds per stage; the machine facts in the JSON.

Usage (from the repository root; needs ``pip install -e '.[ray]'``)::

    .venv/bin/python -m benchmarks.executor_ray [--frames 240] [--width 640 --height 360]
        [--workers 2]

The last line of stdout is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from benchmarks import (
    elapsed_since,
    emit,
    exit_cleanly_on_sigterm,
    log,
    machine_info,
    remove_scratch,
    scratch_dir,
)


def _stages(recording: Path, data_dir: Path, executor: Any) -> tuple[dict[str, float], bytes]:
    from app.db.engine import session_scope
    from app.runtime import Runtime
    from app.services import ingest, mapping
    from app.settings import Settings
    from pipeline.store.layout import MAP_POINTS_KEY

    runtime = Runtime.open(Settings(data_dir=data_dir, executor="serial"))
    seconds: dict[str, float] = {}
    try:
        with session_scope(runtime.engine) as session:
            start = time.perf_counter()
            sequence = ingest.ingest_sequence(
                session, sequences_dir=runtime.settings.sequences_dir, data_dir=data_dir,
                path=recording, name="walk", actor_id=None, executor=executor,
            )  # fmt: skip
            seconds["ingest_s"] = elapsed_since(start)
            start = time.perf_counter()
            mapping.fuse_sequence(
                session, data_dir=data_dir, sequence_id=sequence.id or 0,
                params=mapping.FuseParams(max_range_m=6.0), actor_id=None, executor=executor,
            )  # fmt: skip
            seconds["fuse_s"] = elapsed_since(start)
        store = data_dir / "sequences" / str(sequence.id)
        frames = b"".join(p.read_bytes() for p in sorted((store / "frames").glob("*.npy")))
        return seconds, frames + (store / f"{MAP_POINTS_KEY}.npy").read_bytes()
    finally:
        runtime.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=240, help="simulated frames (every 4th kept)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    exit_cleanly_on_sigterm()
    try:
        import ray
    except ImportError:
        raise SystemExit("ray is not installed: pip install -e '.[ray]'") from None
    from pipeline.executor import ProcessPoolExecutor, RayExecutor
    from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, generate_sequence

    scratch = scratch_dir("executor-ray")
    try:
        config = SimConfig(
            seed=4,
            scene=SceneConfig(layout="rows", plot_size_m=16.0),
            camera=CameraIntrinsics().resized(args.width, args.height),
            n_frames=args.frames,
            frame_stride=4,
            drift=None,
        )
        recording = scratch / "sim"
        log(f"simulating {args.frames} frames at {args.width} x {args.height}")
        generate_sequence(recording, config)
        log(f"local pool of {args.workers}")
        with ProcessPoolExecutor(args.workers) as pool:
            local, local_bytes = _stages(recording, scratch / "local", pool)
        start = time.perf_counter()
        ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
        ray_start_s = elapsed_since(start)
        log(f"ray with {args.workers} CPUs (started in {ray_start_s} s)")
        with RayExecutor() as on_ray:
            remote, ray_bytes = _stages(recording, scratch / "ray", on_ray)
        ray.shutdown()
        if local_bytes != ray_bytes:
            raise SystemExit("the Ray run stored different bytes from the local pool's")
        emit(
            {
                "benchmark": "executor_ray",
                "frames_stored": len(list((recording / "pointcloud").glob("*.npz"))),
                "resolution": [args.width, args.height],
                "workers": args.workers,
                "local_pool": local,
                "ray": remote,
                "ray_start_s": ray_start_s,
                "byte_identical": True,
                "ray_version": ray.__version__,
                "machine": machine_info(),
            }
        )
    finally:
        remove_scratch(scratch)


if __name__ == "__main__":
    main()
