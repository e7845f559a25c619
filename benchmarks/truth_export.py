"""A KITTI export labelled with the simulator's truth: the detectors' ceiling, for diagnosis.

The detector benchmark trains on the product's own exports (auto-labels from reviewed clusters).
This script writes an export in the same format whose labels are the simulator's ground truth
instead, so a training run on it shows what the detector can reach when every trunk a frame shows
is labelled (and how far the auto-labels hold it back). Per simulated sequence folder:

1. every frame sparsified with the default :class:`~pipeline.sparsify.SparsifyConfig` (the
   paper's 128 lines) and the folder's camera, written to an
   :class:`~pipeline.store.arraystore.ArrayStore` below ``OUT/stores/``;
2. labels: :func:`pipeline.evaluation.truth.frame_truth` (trees whose trunk the frame shows, true
   camera frame, diameter at breast height), as upright boxes standing on the local ground (the
   2nd percentile of the sparse points' heights within 1 m of the trunk, else the frame's) and
   as tall as the tree;
3. :func:`pipeline.export.export_kitti` of all folders, the one named by ``--val`` as validation.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.truth_export SIM_FOLDER... --out DIR [--val NAME]

The last line of stdout is one JSON object: ``export``, ``frames``, ``labels`` per sequence.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from benchmarks import emit, log
from pipeline.evaluation.truth import frame_truth, world_trees
from pipeline.export import ExportConfig, ExportSequence, export_kitti
from pipeline.export.sparsify_record import write_sparsify_record
from pipeline.geometry.boxes import Box3D
from pipeline.io.sequence.folder import read_sequence_folder
from pipeline.labels import FrameLabel
from pipeline.sparsify import SparsifyConfig, sparsify
from pipeline.store.arraystore import ArrayStore

GROUND_RADIUS_M = 1.0


def truth_sequence(folder_path: Path, out: Path) -> tuple[ExportSequence, int]:
    """Sparse frames of one simulated folder in a store below ``out`` and their truth labels."""
    folder = read_sequence_folder(folder_path)
    c = folder.calibration
    config = SparsifyConfig()
    name = folder_path.name
    store = ArrayStore(out / "stores" / name)
    truth = frame_truth(folder_path)
    heights = dict(zip(world_trees(folder_path).ids.tolist(),
                       world_trees(folder_path).height_m.tolist(), strict=True))  # fmt: skip
    labels: list[tuple[FrameLabel, ...]] = []
    count = 0
    for i in range(len(folder)):
        sparse = sparsify(folder.load_frame(i).points.astype(np.float32), config=config,
                          fx_px=c.fx_px, fy_px=c.fy_px, cx_px=c.cx_px, cy_px=c.cy_px)  # fmt: skip
        store.write_frame(i, sparse, kind="sparse")
        frame_ground = float(np.percentile(sparse[:, 2], 2)) if len(sparse) else -1.5
        boxes = []
        for tree_id, (x, y, d) in zip(truth[i].ids.tolist(), truth[i].trees, strict=True):
            near = np.hypot(sparse[:, 0] - x, sparse[:, 1] - y) < GROUND_RADIUS_M
            ground = float(np.percentile(sparse[near, 2], 2)) if near.sum() >= 5 else frame_ground
            h = float(heights[tree_id])
            box = Box3D(float(x), float(y), ground + h / 2, float(d), float(d), h)
            boxes.append(FrameLabel(int(tree_id), box, int(near.sum())))
        labels.append(tuple(boxes))
        count += len(boxes)
    write_sparsify_record(store.root, config)
    calib = folder.calibration
    return ExportSequence(name, store.root, calib, tuple(range(len(folder))), tuple(labels),
                          sparsify=config), count  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folders", type=Path, nargs="+", help="simulated sequence folders")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--val", default=None, help="folder name of the validation sequence")
    args = parser.parse_args()
    sequences, counts = [], {}
    for path in args.folders:
        seq, n = truth_sequence(path, args.out)
        log(f"{path.name}: {len(seq.frame_indices)} frames, {n} truth labels")
        sequences.append(seq)
        counts[seq.name] = {"frames": len(seq.frame_indices), "labels": n}
    val = (args.val,) if args.val else ()
    export = args.out / "export"
    export_kitti(sequences, export, ExportConfig(val_sequences=val))
    emit({"benchmark": "truth_export", "export": str(export), "sequences": counts})


if __name__ == "__main__":
    sys.exit(main())
