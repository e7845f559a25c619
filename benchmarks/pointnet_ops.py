"""Benchmark: the vectorized PointNet++ operations against their naive loop versions.

Steps:

1. Make ``--batch`` clouds of ``--points`` points shaped like a sparse forest frame: a ground
   plane 1.2 m below the camera over 1..15 m ahead and +-8 m to the sides (60 % of the points)
   and vertical trunk shells of 0.1..0.25 m radius (the rest), float32.
2. Limit torch, BLAS and OpenMP to one thread (one core, like the detector on a laptop core).
3. For each operation, run ours (:mod:`pipeline.detectors.pointrcnn.ops`, torch on the CPU) and
   the naive peer (:mod:`pipeline.detectors.pointrcnn.naive_ops`: Python loops over clouds and
   centres / query points, numpy for one row) on the same input and check that the indices are
   identical:

   - farthest point sampling ``--points`` -> ``--fps-samples`` (the first level of the backbone)
     and ``--fps-samples`` -> ``--fps-samples-2`` (the second);
   - ball query of the ``--fps-samples`` centres, radius ``--radius-m``, ``--neighbours``;
   - three nearest neighbours of all ``--points`` points among the ``--fps-samples`` centres
     (feature propagation back to the input).

4. Time ours ``--repeats`` times (best of) and the peer once, in CPU seconds of this
   single-threaded process (``time.process_time``; ``*_wall_s`` give wall-clock time).
   ``speedup_*`` is peer time / our time.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.pointnet_ops [--batch 2] [--points 16384]
        [--fps-samples 4096] [--fps-samples-2 1024] [--radius-m 0.3] [--neighbours 16]
        [--repeats 3] [--seed 0]

The last line of stdout is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from threadpoolctl import threadpool_limits

from benchmarks import emit, exit_cleanly_on_sigterm, log, machine_info
from pipeline.detectors.pointrcnn import ops
from pipeline.detectors.pointrcnn.naive_ops import (
    ball_query_naive,
    farthest_point_sample_naive,
    three_nn_naive,
)


def forest_clouds(batch: int, n_points: int, seed: int) -> npt.NDArray[np.float32]:
    """(batch, n_points, 3) clouds of ground and trunk shells (module docstring)."""
    rng = np.random.default_rng(seed)
    out = np.empty((batch, n_points, 3), dtype=np.float32)
    for b in range(batch):
        n_ground = int(0.6 * n_points)
        ground = np.column_stack([
            rng.uniform(1, 15, n_ground), rng.uniform(-8, 8, n_ground),
            rng.normal(-1.2, 0.02, n_ground),
        ])  # fmt: skip
        n_trunk = n_points - n_ground
        centres = np.column_stack([rng.uniform(2, 15, 20), rng.uniform(-7, 7, 20)])
        radii = rng.uniform(0.1, 0.25, 20)
        which = rng.integers(0, 20, n_trunk)
        angle = rng.uniform(0, 2 * np.pi, n_trunk)
        trunk = np.column_stack([
            centres[which, 0] + radii[which] * np.cos(angle),
            centres[which, 1] + radii[which] * np.sin(angle),
            rng.uniform(-1.2, 3.0, n_trunk),
        ])  # fmt: skip
        out[b] = np.concatenate([ground, trunk])[rng.permutation(n_points)]
    return out


def timed(fn: Callable[[], Any], repeats: int) -> tuple[Any, float, float]:
    """Result, best CPU seconds and best wall seconds over ``repeats`` calls."""
    best_cpu = best_wall = float("inf")
    result = None
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        result = fn()
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    return result, best_cpu, best_wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--points", type=int, default=16384)
    parser.add_argument("--fps-samples", type=int, default=4096)
    parser.add_argument("--fps-samples-2", type=int, default=1024)
    parser.add_argument("--radius-m", type=float, default=0.3)
    parser.add_argument("--neighbours", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    exit_cleanly_on_sigterm()
    info = machine_info()
    torch.set_num_threads(1)
    figures: dict[str, Any] = {}
    with threadpool_limits(limits=1), torch.no_grad():
        clouds = forest_clouds(args.batch, args.points, args.seed)
        xyz = torch.from_numpy(clouds)
        log(f"{args.batch} clouds of {args.points} points; one thread")

        def compare(name: str, ours: Callable[[], Any], peer: Callable[[], Any]) -> Any:
            got, cpu, wall = timed(ours, args.repeats)
            log(f"{name}: ours {cpu:.3f} s CPU; running the naive peer")
            ref, peer_cpu, peer_wall = timed(peer, 1)
            figures[f"{name}_ours_s"] = round(cpu, 4)
            figures[f"{name}_naive_s"] = round(peer_cpu, 4)
            figures[f"{name}_ours_wall_s"] = round(wall, 4)
            figures[f"{name}_naive_wall_s"] = round(peer_wall, 4)
            figures[f"speedup_{name}"] = round(peer_cpu / max(cpu, 1e-9), 2)
            log(f"{name}: naive {peer_cpu:.3f} s CPU, speedup {figures[f'speedup_{name}']}")
            return got, ref

        got, ref = compare(
            "fps",
            lambda: ops.farthest_point_sample(xyz, args.fps_samples),
            lambda: farthest_point_sample_naive(clouds, args.fps_samples),
        )
        if not np.array_equal(got.numpy(), ref):
            raise SystemExit("farthest point sampling: ours and the naive peer disagree")
        level1 = torch.gather(xyz, 1, got.unsqueeze(-1).expand(-1, -1, 3)).contiguous()
        level1_np = level1.numpy()
        got2, ref2 = compare(
            "fps_level2",
            lambda: ops.farthest_point_sample(level1, args.fps_samples_2),
            lambda: farthest_point_sample_naive(level1_np, args.fps_samples_2),
        )
        if not np.array_equal(got2.numpy(), ref2):
            raise SystemExit("farthest point sampling (level 2): ours and the peer disagree")
        (idx, count), (ref_idx, ref_count) = compare(
            "ball_query",
            lambda: ops.ball_query(xyz, level1, args.radius_m, args.neighbours),
            lambda: ball_query_naive(clouds, level1_np, args.radius_m, args.neighbours),
        )
        if not (np.array_equal(idx.numpy(), ref_idx) and np.array_equal(count.numpy(), ref_count)):
            raise SystemExit("ball query: ours and the naive peer disagree")
        figures["ball_query_mean_neighbours"] = round(float(count.float().mean()), 2)
        (_d2, nn_idx), (_ref_d2, ref_nn) = compare(
            "three_nn",
            lambda: ops.three_nn(xyz, level1),
            lambda: three_nn_naive(clouds, level1_np),
        )
        if not np.array_equal(nn_idx.numpy(), ref_nn):
            raise SystemExit("three_nn: ours and the naive peer disagree")
    figures["identical_indices"] = True
    info["loadavg_1m_end"] = round(os.getloadavg()[0], 2)
    emit({
        "benchmark": "pointnet_ops", "batch": args.batch, "points": args.points,
        "fps_samples": args.fps_samples, "fps_samples_2": args.fps_samples_2,
        "radius_m": args.radius_m, "neighbours": args.neighbours, "threads": 1,
        **figures, "machine": info,
    })  # fmt: skip


if __name__ == "__main__":
    main()
