"""The compiled tracker gives the same tracks as the numpy implementation it replaced.

``tests/test_tracking_reference.npz`` holds the outputs of the numpy ``TreeTracker`` (commit
ceee6ff, before the numba kernels) on the scripted scenes of :func:`scene`: a camera walking
through a random stand of trees (tracks leave the view behind it), detections missed with
probability 0.2, clutter, near-duplicate detections (conflicts for the Hungarian step) and low
scores. Ids, confirmation and matches must be equal; states to 1e-12 m.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.tracking import FieldOfView, TrackerConfig, TreeTracker, track_sequence

REFERENCE = Path(__file__).with_suffix(".npz")

CONFIGS = {
    "default": (TrackerConfig(min_score=0.3), FieldOfView()),
    "plain": (
        TrackerConfig(min_hits=2, max_age_frames=20, prefer_confirmed=False),
        FieldOfView(horizontal_fov_deg=70.0, max_range_m=10.0),
    ),
}


def scene(seed: int, n_frames: int = 150) -> tuple[np.ndarray, list[np.ndarray]]:
    """Poses (F, 4, 4) and per-frame (M, 6) detections of a walk through 80 random trees."""
    rng = np.random.default_rng(seed)
    trees = np.column_stack(
        [rng.uniform(0.0, 40.0, 80), rng.uniform(-8.0, 8.0, 80), rng.uniform(0.1, 0.5, 80)]
    )
    poses = np.repeat(np.eye(4)[None], n_frames, axis=0)
    k = np.arange(n_frames)
    yaw = np.radians(8.0) * np.sin(2 * np.pi * k / 150)
    c, s = np.cos(yaw), np.sin(yaw)
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
    poses[:, 0, 3] = 0.1 * k
    poses[:, 1, 3] = 0.5 * np.sin(2 * np.pi * k / 90)
    poses[:, 2, 3] = 1.35
    frames = []
    for pose in poses:
        world = np.column_stack([trees[:, :2], np.zeros(len(trees))])
        cam = (world - pose[:3, 3]) @ pose[:3, :3]
        near = (cam[:, 0] > 0.5) & (np.hypot(cam[:, 0], cam[:, 1]) < 16.0)
        sel = np.flatnonzero(near & (rng.random(len(trees)) < 0.8))
        rows = [
            np.column_stack(
                [cam[sel, 0] + rng.normal(0, 0.1, len(sel)),
                 cam[sel, 1] + rng.normal(0, 0.05, len(sel)),
                 cam[sel, 2],
                 np.abs(trees[sel, 2] + rng.normal(0, 0.03, len(sel))),
                 np.full(len(sel), 5.0),
                 rng.uniform(0.1, 1.0, len(sel))]
            )
        ]  # fmt: skip
        dup = sel[rng.random(len(sel)) < 0.1]  # a second detection next to a tree
        if len(dup):
            extra = rows[0][np.isin(sel, dup)].copy()
            extra[:, :2] += rng.normal(0, 0.08, (len(dup), 2))
            rows.append(extra)
        n_clutter = int(rng.integers(0, 6))
        b, r = rng.uniform(-0.9, 0.9, n_clutter), rng.uniform(1.0, 15.0, n_clutter)
        clutter = np.column_stack(
            [r * np.cos(b), r * np.sin(b), np.full(n_clutter, -1.35),
             rng.uniform(0.05, 0.5, n_clutter), np.full(n_clutter, 3.0),
             rng.uniform(0.0, 1.0, n_clutter)]
        )  # fmt: skip
        rows.append(clutter)
        det = np.concatenate(rows)
        frames.append(det[rng.permutation(len(det))])
    return poses, frames


def run(name: str, seed: int) -> dict[str, np.ndarray]:
    """Every frame's rows (with the frame index and the row count) and the tree map."""
    cfg, fov = CONFIGS[name]
    poses, frames = scene(seed)
    tracker = TreeTracker(cfg, fov)
    out = [tracker.step(k, frames[k], poses[k]) for k in range(len(frames))]
    tm = tracker.tree_map()
    return {
        "rows": np.concatenate([f.rows for f in out]),
        "counts": np.array([len(f) for f in out]),
        "tree_map": np.column_stack(
            [
                tm.ids,
                tm.x_m,
                tm.y_m,
                tm.diameter_m,
                tm.diameter_sd_m,
                tm.observations,
                tm.first_frame,
                tm.last_frame,
                tm.z_bottom_m,
                tm.height_m,
            ]
        ),
    }


CASES = [(name, seed) for name in CONFIGS for seed in (0, 1)]


@pytest.mark.parametrize(("name", "seed"), CASES)
def test_same_tracks_as_the_numpy_tracker(name: str, seed: int) -> None:
    want = np.load(REFERENCE)
    got = run(name, seed)
    key = f"{name}_{seed}"
    np.testing.assert_array_equal(got["counts"], want[f"{key}_counts"])
    rows, want_rows = got["rows"], want[f"{key}_rows"]
    np.testing.assert_array_equal(rows[:, :3], want_rows[:, :3])  # ids, confirmed, matched
    np.testing.assert_allclose(rows[:, 3:], want_rows[:, 3:], rtol=0, atol=1e-12)
    tm, want_tm = got["tree_map"], want[f"{key}_tree_map"]
    assert tm.shape == want_tm.shape
    np.testing.assert_array_equal(tm[:, [0, 5, 6, 7]], want_tm[:, [0, 5, 6, 7]])
    np.testing.assert_allclose(tm, want_tm, rtol=0, atol=1e-12)


def test_the_scenes_exercise_every_rule() -> None:
    """The reference scenes have conflicts, deletions by view and by age, and births late on."""
    want = np.load(REFERENCE)
    for name, seed in CASES:
        rows = want[f"{name}_{seed}_rows"]
        counts = want[f"{name}_{seed}_counts"]
        ids = rows[:, 0].astype(int)
        assert ids.max() > 3 * counts.max()  # many tracks born and deleted
        assert (rows[:, 1] == 0).any() and (rows[:, 1] == 1).any()
        assert (rows[:, 2] == 0).any()
    tm = want["default_0_tree_map"]
    assert len(tm) > 20 and (tm[:, 7] < 120).any()  # trees left behind by the walk


def test_track_sequence_equals_stepping() -> None:
    cfg, fov = CONFIGS["default"]
    poses, frames = scene(5, n_frames=60)
    result = track_sequence(dict(enumerate(frames)), poses, cfg, fov=fov)
    tracker = TreeTracker(cfg, fov)
    for k, f in enumerate(result.frames):
        np.testing.assert_array_equal(f.rows, tracker.step(k, frames[k], poses[k]).rows)
