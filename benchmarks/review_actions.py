"""Benchmark (issue 13 item 9): review actions saved by seeding a review from the tree map.

On a held-out simulated walk, the product's way (the ``arborist`` CLI in a fresh data directory
below ``.bench-tmp/``, or ``--work DIR``):

1. ``arborist simulate`` the walk (``--seed`` 11, ``--layout rows``, ``--frames`` 600 camera
   frames kept every ``--stride`` 20th, ``--width`` x ``--height``), ``ingest``, ``fuse``;
2. DBSCAN proposals: ``arborist cluster NAME`` (the app's defaults);
3. tree-map proposals: ``arborist track NAME --model MODEL`` (``baseline`` by default, or a BEV
   model trained here first with ``arborist train --export DIR``), then
   ``arborist cluster NAME --from-tree-map``.

Both proposal sets are scored against the same final labels: the simulator's trees that at least
one frame of the walk shows (:func:`pipeline.evaluation.truth.frame_truth`), in the recording's
world frame. Proposals and trees are paired one to one (linear assignment on the centre distance,
at most ``--match-m`` 0.5 m). The annotator's actions to reach the final labels from a proposal
set: **accept** each paired proposal, **delete** each unpaired one, **draw** each tree without a
proposal. ``saved_actions`` is the DBSCAN total minus the tree map's (also split by kind).

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.review_actions [--model baseline] [--export DIR
        --train-minutes 15] [--width 1280 --height 720] [--keep] [--work DIR]

Progress goes to stderr; the last line of stdout is one JSON object (``dbscan``,
``tree_map``: ``proposals``, ``accept``, ``delete``, ``draw``, ``actions``; ``saved_actions``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from sqlmodel import Session, col, select

from benchmarks import emit, exit_cleanly_on_sigterm, log, machine_info, remove_scratch, scratch_dir
from benchmarks.detector import cli
from pipeline.evaluation.detection import match_clusters
from pipeline.evaluation.truth import frame_truth, world_trees


def proposals(data_dir: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """World x-y centres of the clusters of the first (DBSCAN) and the latest (tree-map) cluster
    run of sequence ``name``, each of shape (K, 2)."""
    from app.models import Cluster, ClusterSet, Sequence
    from app.runtime import Runtime
    from app.settings import Settings

    runtime = Runtime.open(Settings(data_dir=data_dir))
    try:
        with Session(runtime.engine) as session:
            seq = session.exec(select(Sequence).where(Sequence.name == name)).one()
            sets = list(session.exec(select(ClusterSet).where(
                ClusterSet.sequence_id == seq.id).order_by(col(ClusterSet.id))))  # fmt: skip
            if len(sets) < 2:
                raise RuntimeError(f"{name}: expected a DBSCAN and a tree-map cluster run")

            def centres(cluster_set: ClusterSet) -> np.ndarray:
                rows = session.exec(select(Cluster).where(Cluster.cluster_set_id == cluster_set.id))
                return np.array([[c.box_cx, c.box_cy] for c in rows], np.float64).reshape(-1, 2)

            log(f"cluster runs: {[(s.id, s.algorithm, s.cluster_count) for s in sets]}")
            return centres(sets[0]), centres(sets[-1])
    finally:
        runtime.close()


def actions(found: np.ndarray, truth_xy: np.ndarray, match_m: float) -> dict[str, int]:
    m = match_clusters(found, truth_xy, max_distance_m=match_m)
    accept, delete, draw = len(m.pairs), len(m.false_positives), len(m.misses)
    return {"proposals": len(found), "accept": accept, "delete": delete, "draw": draw,
            "actions": accept + delete + draw}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--layout", default="rows")
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--stride", type=int, default=20)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--model", default="baseline", help="baseline, or bev with --export")
    parser.add_argument("--export", type=Path, default=None, help="export to train the BEV on")
    parser.add_argument("--train-minutes", type=float, default=15.0)
    parser.add_argument("--match-m", type=float, default=0.5)
    parser.add_argument("--keep", action="store_true")
    parser.add_argument("--work", type=Path, default=None)
    args = parser.parse_args()
    if args.model != "baseline" and args.export is None:
        parser.error("--model other than baseline needs --export DIR to train it on")
    exit_cleanly_on_sigterm()
    info = machine_info()
    work = args.work or scratch_dir("review-actions")
    work.mkdir(parents=True, exist_ok=True)
    try:
        data_dir, folder, name = work / "data", work / "walk", "walk"
        if not folder.exists():
            cli(data_dir, "simulate", str(folder), "--seed", str(args.seed), "--layout",
                args.layout, "--frames", str(args.frames), "--stride", str(args.stride),
                "--width", str(args.width), "--height", str(args.height))  # fmt: skip
        for step in (["ingest", str(folder), "--name", name], ["fuse", name], ["cluster", name]):
            cli(data_dir, *step)
        if args.model != "baseline":
            cli(data_dir, "train", str(args.export), "--model", "bev", "--name", args.model,
                "--max-minutes", str(args.train_minutes), "--device", "cpu")  # fmt: skip
        cli(data_dir, "track", name, "--model", args.model)
        cli(data_dir, "cluster", name, "--from-tree-map")
        dbscan_xy, seeded_xy = proposals(data_dir, name)
        truth = frame_truth(folder)
        shown = sorted({int(i) for t in truth.values() for i in t.ids})
        trees = world_trees(folder)
        keep = np.isin(trees.ids, shown)
        truth_xy = trees.xy[keep]
        log(f"{len(truth_xy)} trees shown by the walk (of {len(trees)} in the plot)")
        dbscan = actions(dbscan_xy, truth_xy, args.match_m)
        seeded = actions(seeded_xy, truth_xy, args.match_m)
        result: dict[str, Any] = {
            "benchmark": "review_actions", "model": args.model, "trees": len(truth_xy),
            "dbscan": dbscan, "tree_map": seeded,
            "saved_actions": dbscan["actions"] - seeded["actions"],
            "saved_by_kind": {k: dbscan[k] - seeded[k] for k in ("accept", "delete", "draw")},
            "walk": {"seed": args.seed, "layout": args.layout, "frames": args.frames,
                     "stride": args.stride, "size": [args.width, args.height]},
            "match_m": args.match_m, **info,
        }  # fmt: skip
        emit(result)
    finally:
        if args.keep or args.work:
            log(f"kept {work}")
        else:
            remove_scratch(work)


if __name__ == "__main__":
    sys.exit(main())
