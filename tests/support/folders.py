"""Tiny sequence folders for ingest tests, written with the format's own writer."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.io.sequence.folder import (
    Calibration,
    Frame,
    TreeRecord,
    frame_path,
    write_calibration,
    write_frame,
    write_poses,
    write_trees_csv,
)

H, W = 6, 8


def make_folder(root: Path, frames: int = 4, *, with_gt: bool = True) -> Path:
    """A valid folder: ``frames`` organized 6 x 8 clouds moving 0.5 m forward per frame."""
    root.mkdir(parents=True)
    write_calibration(root, Calibration(5.0, 5.0, 4.0, 3.0, W, H, 0.12))
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 0, 3] = 0.5 * np.arange(frames)
    write_poses(root / "poses.txt", np.arange(frames) / 10.0, poses)
    rng = np.random.default_rng(7)
    for i in range(frames):
        points = rng.uniform(1, 5, (H, W, 3)).astype(np.float32)
        points[0, :] = np.nan  # sky
        colors = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
        write_frame(frame_path(root, i), Frame(points, colors))
    if with_gt:
        (root / "ground_truth").mkdir()
        write_trees_csv(
            root / "ground_truth" / "trees.csv", [TreeRecord(1, 2.0, 0.5, 0.3, 9.0, 1.0, 0.0)]
        )
    return root
