"""Reading KITTI exports for training, and seeded augmentation (toy exports with known trees).

``make_export`` (also used by the other trainer and BEV tests) writes a real export through
``pipeline.export.export_kitti``: synthetic sparse frames with a ground plane and the camera-facing
half of a few vertical cylinders (trunks) whose boxes are the labels.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.family import TrainingFrame
from pipeline.detectors.training import (
    AugmentConfig,
    InputPreparation,
    augment_frame,
    dataset_stats,
    load_split,
    read_input_preparation,
)
from pipeline.export import ExportConfig, ExportSequence, export_kitti
from pipeline.geometry.boxes import Box3D
from pipeline.io.sequence.records import Calibration
from pipeline.labels import FrameLabel
from pipeline.sparsify import SparsifyConfig
from pipeline.store.arraystore import ArrayStore

CALIB = Calibration(
    fx_px=528.0, fy_px=528.0, cx_px=633.0, cy_px=373.0,
    image_width_px=1280, image_height_px=720, baseline_m=0.12,
)  # fmt: skip
GROUND_Z_M = -1.2
TRUNK_TOP_M = 2.0


def trunk_layout(seed: int, n: int = 4) -> list[tuple[float, float, float]]:
    """``n`` trunks ``(x, y, diameter)`` in the forward wedge, at least 1.5 m apart."""
    rng = np.random.default_rng(seed)
    out: list[tuple[float, float, float]] = []
    while len(out) < n:
        x, y = rng.uniform(1.5, 8.0), rng.uniform(-3.0, 3.0)
        if abs(math.atan2(y, x)) < 0.7 and all(math.hypot(x - a, y - b) > 1.5 for a, b, _ in out):
            out.append((x, y, float(rng.uniform(0.2, 0.5))))
    return out


def toy_frame(trunks: list[tuple[float, float, float]], seed: int) -> np.ndarray:
    """(N, 4) float32: ground points plus the camera-facing half of each trunk's surface."""
    rng = np.random.default_rng(seed)
    ground = np.column_stack(
        [rng.uniform(0.5, 12, 1500), rng.uniform(-6, 6, 1500), np.full(1500, GROUND_Z_M)]
    )
    parts = [ground]
    for x, y, d in trunks:
        facing = math.atan2(-y, -x)
        ang = facing + rng.uniform(-1.3, 1.3, 300)
        z = rng.uniform(GROUND_Z_M, TRUNK_TOP_M, 300)
        parts.append(np.column_stack([x + d / 2 * np.cos(ang), y + d / 2 * np.sin(ang), z]))
    xyz = np.vstack(parts)
    out = np.zeros((len(xyz), 4), np.float32)
    out[:, :3] = xyz
    out[:, 3] = rng.uniform(0, 1, len(xyz))
    return out


def trunk_box(x: float, y: float, d: float) -> Box3D:
    h = TRUNK_TOP_M - GROUND_Z_M
    return Box3D(x, y, GROUND_Z_M + h / 2, d, d, h)


def make_export(
    root: Path,
    *,
    sequences: dict[str, int] | None = None,
    val: tuple[str, ...] = ("walk_b",),
    labels: bool = True,
    sparsify: dict[str, SparsifyConfig] | None = None,
) -> Path:
    """An export at ``root / "export"``: per sequence name its frame count (default 3 and 2);
    ``sparsify`` gives sequences their recorded sparsify parameters (default: none recorded)."""
    sequences = sequences or {"walk_a": 3, "walk_b": 2}
    exports = []
    for s, (name, n) in enumerate(sequences.items()):
        store = ArrayStore(root / "stores" / name)
        frame_labels = []
        for i in range(n):
            trunks = trunk_layout(100 * s + i)
            store.write_frame(i, toy_frame(trunks, 100 * s + i), kind="sparse")
            boxes = [FrameLabel(k, trunk_box(*t), 300) for k, t in enumerate(trunks)]
            frame_labels.append(tuple(boxes) if labels else ())
        exports.append(
            ExportSequence(
                name,
                store.root,
                CALIB,
                tuple(range(n)),
                tuple(frame_labels),
                sparsify=(sparsify or {}).get(name),
            )
        )
    out = root / "export"
    export_kitti(exports, out, ExportConfig(val_sequences=val))
    return out


def test_load_split_reads_frames_labels_and_sequences(tmp_path: Path) -> None:
    export = make_export(tmp_path)
    train = load_split([export], "train")
    val = load_split([export], "val")
    assert [f.sequence for f in train] == ["walk_a"] * 3
    assert [(f.sequence, f.frame_id) for f in val] == [("walk_b", "000003"), ("walk_b", "000004")]
    first = train[0]
    assert first.points.dtype == np.float32 and first.points.shape[1] == 4
    np.testing.assert_array_equal(first.points, toy_frame(trunk_layout(0), 0))
    want = sorted(trunk_layout(0))
    got = sorted((t.x_m, t.y_m, t.diameter_m) for t in first.trees)
    # The label file rounds to centimetres (KITTI's %.2f).
    np.testing.assert_allclose(got, want, atol=0.0051)
    for t in first.trees:
        assert t.z_bottom_m == pytest.approx(GROUND_Z_M, abs=0.006)
        assert t.height_m == pytest.approx(TRUNK_TOP_M - GROUND_Z_M, abs=0.006)


def test_two_exports_keep_sequence_names_apart(tmp_path: Path) -> None:
    a = make_export(tmp_path / "a")
    b = make_export(tmp_path / "b")
    train = load_split([a, b], "train")
    assert len(train) == 6
    assert [f.sequence for f in train] == ["0/export/walk_a"] * 3 + ["1/export/walk_a"] * 3


def test_stats_and_input_preparation(tmp_path: Path) -> None:
    export = make_export(tmp_path)
    stats = dataset_stats(load_split([export], "train"))
    diameters = [d for i in range(3) for _, _, d in trunk_layout(i)]
    assert stats.frames == 3 and stats.trees == 12
    assert stats.mean_diameter_m == pytest.approx(np.mean(diameters), abs=0.006)
    prep = read_input_preparation([export])
    assert (prep.fx_px, prep.fy_px, prep.cx_px, prep.cy_px) == (528.0, 528.0, 633.0, 373.0)
    assert prep.sparsify == SparsifyConfig() and not prep.recorded


LINES_64 = SparsifyConfig(n_lines=64, n_azimuth_bins=256)


def test_recorded_sparsify_parameters_are_used(tmp_path: Path) -> None:
    export = make_export(tmp_path, sparsify={"walk_a": LINES_64, "walk_b": LINES_64})
    prep = read_input_preparation([export])
    assert prep.recorded and prep.sparsify == LINES_64
    other = make_export(tmp_path / "b", sparsify={"walk_a": LINES_64, "walk_b": LINES_64})
    assert read_input_preparation([export, other]) == prep
    assert InputPreparation.from_dict(prep.as_dict()) == prep


def test_sequences_sparsified_differently_are_refused(tmp_path: Path) -> None:
    mixed = make_export(tmp_path / "m", sparsify={"walk_a": LINES_64, "walk_b": SparsifyConfig()})
    with pytest.raises(ValueError, match=r"'walk_a' of .* but sequence 'walk_b' .*n_lines': 128"):
        read_input_preparation([mixed])
    a = make_export(tmp_path / "a", sparsify={"walk_a": LINES_64, "walk_b": LINES_64})
    b = make_export(tmp_path / "b", sparsify={"walk_a": SparsifyConfig(n_lines=32)})
    with pytest.raises(ValueError, match="sparsified alike"):
        read_input_preparation([a, b])
    # An unrecorded sequence counts as the default: it disagrees with a recorded 64 lines ...
    half = make_export(tmp_path / "h", sparsify={"walk_a": LINES_64})
    with pytest.raises(ValueError, match=r"'walk_b' .*not recorded: the default assumed"):
        read_input_preparation([half])
    # ... and agrees with a recorded default, but then not everything was recorded.
    agree = make_export(tmp_path / "g", sparsify={"walk_a": SparsifyConfig()})
    prep = read_input_preparation([agree])
    assert prep.sparsify == SparsifyConfig() and not prep.recorded


def test_bad_exports_raise_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        load_split([tmp_path / "nowhere"], "train")
    (tmp_path / "plain").mkdir()
    with pytest.raises(ValueError, match="not a KITTI export"):
        load_split([tmp_path / "plain"], "train")
    with pytest.raises(ValueError, match="no export folders"):
        load_split([], "train")
    unlabelled = make_export(tmp_path / "u", labels=False)
    with pytest.raises(ValueError, match="no labels at all"):
        load_split([unlabelled], "train")
    single = make_export(tmp_path / "s", sequences={"walk_a": 2}, val=())
    with pytest.raises(ValueError, match="empty split"):
        load_split([single], "val")


def _frame() -> TrainingFrame:
    trunks = [(4.0, 1.0, 0.3), (7.0, -2.0, 0.4)]
    trees = tuple(TreeDetection(x, y, GROUND_Z_M, d, 3.2) for x, y, d in trunks)
    return TrainingFrame("s", "000000", toy_frame(trunks, 1), trees)


def test_no_augmentation_is_the_identity() -> None:
    frame = _frame()
    out = augment_frame(frame, AugmentConfig.none(), np.random.default_rng(0))
    np.testing.assert_allclose(out.points, frame.points, atol=1e-6)
    assert out.trees == frame.trees


def test_augmentation_moves_points_and_trees_together_and_is_seeded() -> None:
    frame = _frame()
    cfg = AugmentConfig(mirror_probability=1.0, max_rotation_deg=30.0, scale_range=(0.9, 1.1),
                        max_dropout=0.0, noise_m_per_m2=0.0)  # fmt: skip
    out = augment_frame(frame, cfg, np.random.default_rng(7))
    again = augment_frame(frame, cfg, np.random.default_rng(7))
    np.testing.assert_array_equal(out.points, again.points)
    assert out.trees == again.trees
    # Each trunk's surface points stay at radius d/2 (scaled) around the moved trunk centre.
    for before, after in zip(frame.trees, out.trees, strict=True):
        scale = after.diameter_m / before.diameter_m
        assert 0.9 <= scale <= 1.1
        r = np.hypot(out.points[:, 0] - after.x_m, out.points[:, 1] - after.y_m)
        assert np.sum(np.abs(r - after.diameter_m / 2) < 1e-4) == 300
        assert after.z_bottom_m == pytest.approx(before.z_bottom_m * scale)


def test_dropout_and_noise() -> None:
    frame = _frame()
    cfg = AugmentConfig(0.0, 0.0, (1.0, 1.0), max_dropout=0.5, noise_m_per_m2=0.01)
    out = augment_frame(frame, cfg, np.random.default_rng(3))
    assert 0.5 * len(frame.points) <= len(out.points) < len(frame.points)
    assert out.trees == frame.trees
    with pytest.raises(ValueError, match="max_dropout"):
        AugmentConfig(max_dropout=1.0)
