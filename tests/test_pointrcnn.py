"""Tree PointRCNN: box coding, NMS, pooling, shapes and losses on tiny inputs, config round-trip,
and a CPU overfit of synthetic frames (cylinders standing on a plane)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator

import numpy as np
import pytest
import torch

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.family import DatasetStats, TrainingFrame
from pipeline.detectors.pointrcnn import rcnn, rpn
from pipeline.detectors.pointrcnn.boxes import bev_iou, bev_nms, points_in_trunks
from pipeline.detectors.pointrcnn.config import PointRCNNConfig, config_from_dict
from pipeline.detectors.pointrcnn.family import FAMILY, prepare_points
from pipeline.detectors.pointrcnn.model import PointRCNN

GROUND_Z_M = -1.2
TREE_HEIGHT_M = 4.0

#: A network small enough to overfit a few frames on a CPU within seconds.
TINY = PointRCNNConfig(
    num_points=512,
    sa_npoints=(128, 32, 8),
    sa_radii_m=(0.3, 0.8, 2.0),
    sa_nsamples=(16, 16, 8),
    sa_mlps=((16, 16), (32, 32), (48, 48)),
    fp_mlps=((32, 32), (32, 32), (48, 48)),
    roi_points=32,
    rcnn_rois_per_frame=16,
    rcnn_widths=(32,),
    rcnn_fc=32,
)


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    """One intra-op thread: these tiny networks run many small ops, and on a shared 2-core machine
    two spinning threads per op made a training step ~17x slower (4.7 s against 0.27 s)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def synthetic_frame(seed: int, n_trees: int = 3) -> TrainingFrame:
    """A ground plane and ``n_trees`` vertical cylinders, sampled on the half facing the camera."""
    rng = np.random.default_rng(seed)
    n_ground = 700
    ground = np.column_stack([
        rng.uniform(1, 10, n_ground), rng.uniform(-5, 5, n_ground),
        GROUND_Z_M + rng.normal(0, 0.01, n_ground),
    ])  # fmt: skip
    parts, trees = [ground], []
    while len(trees) < n_trees:
        x, y = rng.uniform(2.5, 8), rng.uniform(-3.5, 3.5)
        if any(math.hypot(x - t.x_m, y - t.y_m) < 1.5 for t in trees):
            continue
        radius = rng.uniform(0.12, 0.25)
        azimuth = math.atan2(y, x) + math.pi + rng.uniform(-math.pi / 2, math.pi / 2, 200)
        z = rng.uniform(GROUND_Z_M, GROUND_Z_M + TREE_HEIGHT_M, 200)
        parts.append(
            np.column_stack([x + radius * np.cos(azimuth), y + radius * np.sin(azimuth), z])
        )
        trees.append(TreeDetection(x, y, GROUND_Z_M, 2 * radius, TREE_HEIGHT_M))
    xyz = np.concatenate(parts).astype(np.float32)
    points = np.column_stack([xyz, np.zeros(len(xyz), np.float32)])
    return TrainingFrame("synthetic", f"{seed:06d}", points, tuple(trees))


def stats_of(frames: list[TrainingFrame]) -> DatasetStats:
    trees = [t for f in frames for t in f.trees]
    return DatasetStats(
        frames=len(frames), trees=len(trees),
        mean_diameter_m=float(np.mean([t.diameter_m for t in trees])),
        mean_height_m=float(np.mean([t.height_m for t in trees])),
        mean_z_bottom_m=float(np.mean([t.z_bottom_m for t in trees])),
    )  # fmt: skip


def test_config_round_trip_through_json() -> None:
    for config in (PointRCNNConfig(), TINY):
        values = json.loads(json.dumps(config.as_dict()))
        assert FAMILY.config_from_dict(values) == config
    assert FAMILY.default_config() == PointRCNNConfig()
    with pytest.raises(ValueError, match="unknown keys"):
        config_from_dict({"num_points": 100, "anchor_size": 3})
    with pytest.raises(ValueError, match="num_points"):
        PointRCNNConfig(num_points=0)
    with pytest.raises(ValueError, match="sa_radii_m needs 4 entries"):
        PointRCNNConfig(sa_radii_m=(0.1, 0.2))
    with pytest.raises(ValueError, match="sa_npoints"):
        PointRCNNConfig(num_points=512)  # 1024 centres from 512 points


def test_bin_coding_round_trip_exact_toy() -> None:
    config = PointRCNNConfig()  # scope 1.0 m, bins of 0.2 m: 10 bins
    means = torch.tensor([0.4, 5.0, -1.0])
    xyz = torch.tensor([[2.0, 1.0, 0.0], [5.0, -1.0, 0.5]])
    trunks = torch.tensor([[2.35, 0.8, -1.2, 0.3, 6.0], [4.5, -1.05, -0.9, 0.5, 4.0]])
    target = rpn.encode_targets(xyz, trunks, means, config)
    # x: shift 0.35 + 1.0 = 1.35 m -> bin 6 (1.2..1.4), residual (1.35 - 1.3) / 0.2 = 0.25.
    assert target["x_bin"].tolist() == [6, 2]
    assert target["x_res"][0].item() == pytest.approx(0.25, abs=1e-5)
    assert target["d_res"].tolist() == pytest.approx([0.3 / 0.4 - 1, 0.25], abs=1e-6)
    nb = config.loc_bins
    reg = torch.zeros(2, 4 * nb + 3)
    rows = torch.arange(2)
    reg[rows, target["x_bin"]] = 10.0
    reg[rows, nb + target["x_bin"]] = target["x_res"]
    reg[rows, 2 * nb + target["y_bin"]] = 10.0
    reg[rows, 3 * nb + target["y_bin"]] = target["y_res"]
    reg[:, 4 * nb] = target["z_res"]
    reg[:, 4 * nb + 1] = target["d_res"]
    reg[:, 4 * nb + 2] = target["h_res"]
    decoded = rpn.decode_boxes(xyz, reg, means, config)
    torch.testing.assert_close(decoded, trunks, atol=1e-5, rtol=0)


def test_points_in_trunks_and_bev_iou_toy() -> None:
    trunks = torch.tensor([[0.0, 0.0, -1.0, 0.4, 2.0]])
    xyz = torch.tensor([[0.2, 0.0, 0.0], [0.25, 0.0, 0.0], [0.0, 0.0, 1.05], [0.0, 0.1, -1.0]])
    assert points_in_trunks(xyz, trunks)[:, 0].tolist() == [True, False, False, True]
    assert points_in_trunks(xyz, trunks, 0.1)[:, 0].tolist() == [True, True, True, True]
    a = torch.tensor([[0.0, 0.0, 0.0, 1.0]])
    b = torch.tensor([[0.5, 0.0, 0.0, 1.0], [3.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.1]])
    # Half overlap: 0.5 / 1.5; no overlap; a 0.1 square inside a 1.0 square, and at min side 0.5.
    assert bev_iou(a, b)[0].tolist() == pytest.approx([1 / 3, 0.0, 0.01])
    assert bev_iou(a, b, min_side_m=0.5)[0, 2].item() == pytest.approx(0.25)


def test_bev_nms_toy() -> None:
    trunks = torch.tensor(
        [[0.0, 0.0, 0, 0.3], [0.1, 0.0, 0, 0.3], [2.0, 0.0, 0, 0.3], [0.5, 0.0, 0, 0.3]]
    )
    scores = torch.tensor([0.5, 0.9, 0.7, 0.8])
    # By score: 1 (kept), 3 (0.4 m from 1: overlaps at min side 0.5 -> suppressed), 2 (kept), 0.
    keep = bev_nms(trunks, scores, 0.1, min_side_m=0.5)
    assert keep.tolist() == [1, 2]
    assert bev_nms(trunks, scores, 0.1).tolist() == [1, 3, 2]  # 0.3 m squares: 3 is clear of 1
    assert bev_nms(trunks, scores, 0.1, max_keep=1).tolist() == [1]
    assert bev_nms(trunks[:0], scores[:0], 0.1).tolist() == []


def test_focal_loss_known_values() -> None:
    logits = torch.tensor([0.0, 0.0, 5.0])
    labels = torch.tensor([1, 0, -1])
    # p = 0.5 for both labelled points: weight alpha * 0.5**2 resp. (1 - alpha) * 0.5**2, ce log 2.
    expected = (0.25 * 0.25 + 0.75 * 0.25) * math.log(2) / 1
    assert rpn.focal_loss(logits, labels, 0.25, 2.0).item() == pytest.approx(expected)


def test_roi_pooling_canonical_transform_toy() -> None:
    config = PointRCNNConfig(roi_points=4, roi_enlarge_m=0.1)
    # A RoI straight left of the camera (azimuth 90 deg): canonical +x is the world +y.
    rois = torch.tensor([[[0.0, 5.0, -1.0, 0.4, 2.0], [30.0, 30.0, 0.0, 0.4, 2.0]]])
    xyz = torch.tensor([[[0.1, 5.2, -0.5], [9.0, 9.0, 9.0], [-0.2, 4.9, 0.0]]])
    features = torch.tensor([[[1.0, 2.0, 3.0]]])
    local, pooled, nonempty = rcnn.pool_rois(
        xyz, features, torch.tensor([[0.5, 0.1, 0.9]]), rois, config
    )
    assert nonempty.tolist() == [[True, False]]
    # Points 0 and 2, then repeated: canonical x = world dy, canonical y = -world dx.
    torch.testing.assert_close(local[0, 0, 0], torch.tensor([0.2, -0.1, 0.2, -0.1]))
    torch.testing.assert_close(local[0, 1, 0], torch.tensor([-0.1, 0.2, -0.1, 0.2]))
    torch.testing.assert_close(local[0, 2, 0], torch.tensor([0.5, 1.0, 0.5, 1.0]))
    assert pooled[0, 0, 0].tolist() == [1.0, 3.0, 1.0, 3.0]
    assert pooled[0, :, 1].abs().sum().item() == 0.0


def test_refinement_targets_invert_exactly() -> None:
    config = PointRCNNConfig()
    rois = torch.tensor(
        [[[3.0, 2.0, -1.1, 0.3, 4.0], [8.0, -4.0, -1.0, 0.5, 3.0], [0.0, 9.0, 0, 1, 1]]]
    )
    trunks = torch.tensor([[[3.1, 2.2, -1.2, 0.35, 5.0], [8.0, -4.4, -1.0, 0.4, 3.5]]])
    labels, residual, regress = rcnn.refinement_targets(rois, trunks, torch.tensor([2]), config)
    # Distances 0.224 (positive), 0.4 (ignored: between 0.25 and 0.5), about 9.9 (background).
    assert labels.tolist() == [[1, -1, 0]]
    assert regress.tolist() == [[True, True, False]]
    refined = rcnn.apply_refinement(rois[:, :2], residual[:, :2])
    torch.testing.assert_close(refined, trunks, atol=1e-5, rtol=0)


def test_prepare_points_sampling() -> None:
    config = PointRCNNConfig(num_points=8, sa_npoints=(4, 2, 1, 1))
    points = np.array([[1, 0, 0, 0], [np.nan, 0, 0, 0], [20, 0, 0, 0], [2, 1, 0, 0]], np.float32)
    out = prepare_points(points, config, torch.Generator().manual_seed(1))
    assert out.shape == (8, 3)
    assert {tuple(r) for r in out.tolist()} == {(1.0, 0.0, 0.0), (2.0, 1.0, 0.0)}
    with pytest.raises(ValueError, match="no finite point"):
        prepare_points(points[1:3], config)
    with pytest.raises(ValueError, match=r"\(N, 3\) or \(N, 4\)"):
        prepare_points(np.zeros((4, 2)), config)


def test_shapes_and_losses_on_tiny_batch() -> None:
    torch.manual_seed(0)
    frames = [synthetic_frame(1, n_trees=2), synthetic_frame(2, n_trees=3)]
    stats = stats_of(frames)
    model = FAMILY.build(TINY, stats)
    batch = FAMILY.collate(frames, TINY, stats)
    assert batch["points"].shape == (2, 512, 3)
    assert batch["trunks"].shape == (2, 3, 5)
    assert batch["n_trunks"].tolist() == [2, 3]
    assert batch["trunks"][0, 2].abs().sum().item() == 0.0  # padding
    fg = batch["seg_labels"] == 1
    assert fg.any() and (batch["seg_labels"] == 0).any()
    # Every foreground point lies in the trunk it is assigned to.
    inside = points_in_trunks(batch["points"][fg][:, None, :3], batch["point_trunk"][fg][:, None])
    assert inside.all()
    stage1 = model.forward_rpn(batch["points"])
    assert stage1["logits"].shape == (2, 512)
    assert stage1["reg"].shape == (2, 512, 4 * TINY.loc_bins + 3)
    assert stage1["features"].shape == (2, 32, 512)
    losses = FAMILY.losses(model, batch, TINY)
    assert set(losses) == {
        "rpn_seg",
        "rpn_bin",
        "rpn_res",
        "rpn_size",
        "rcnn_cls",
        "rcnn_reg",
        "total",
    }
    parts = sum(v for k, v in losses.items() if k != "total")
    assert losses["total"].item() == pytest.approx(float(parts.detach()), rel=1e-6)
    assert all(bool(torch.isfinite(v)) and v.ndim == 0 for v in losses.values())
    losses["total"].backward()
    assert all(p.grad is not None for p in model.rcnn.parameters())
    model.eval()
    trunks, scores, valid = model(batch["points"])
    assert trunks.shape == (2, TINY.rpn_post_nms, 5) and scores.shape == valid.shape == (
        2,
        TINY.rpn_post_nms,
    )


def test_build_rejects_empty_statistics() -> None:
    with pytest.raises(ValueError, match="mean diameter"):
        PointRCNN(TINY, DatasetStats(1, 0, 0.0, 0.0, 0.0))


def test_detect_handles_empty_frame_and_wrong_model() -> None:
    frames = [synthetic_frame(3)]
    model = FAMILY.build(TINY, stats_of(frames)).eval()
    assert FAMILY.detect(model, np.full((10, 4), np.nan, np.float32), TINY, stats_of(frames)) == ()
    with pytest.raises(TypeError, match="PointRCNN"):
        FAMILY.detect(torch.nn.Linear(1, 1), frames[0].points, TINY, stats_of(frames))


def test_overfit_finds_the_trees() -> None:
    torch.manual_seed(0)
    frames = [synthetic_frame(seed) for seed in (10, 11, 12)]
    stats = stats_of(frames)
    model = FAMILY.build(TINY, stats)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = last = None
    for _ in range(80):
        model.train()
        losses = FAMILY.losses(model, FAMILY.collate(frames, TINY, stats), TINY)
        optimiser.zero_grad()
        losses["total"].backward()
        optimiser.step()
        values = {k: float(v.detach()) for k, v in losses.items()}
        first = first or values
        last = values
    assert first is not None and last is not None
    assert last["total"] < 0.5 * first["total"]
    assert last["rpn_seg"] < 0.25 * first["rpn_seg"]
    model.eval()
    for frame in frames:
        found = FAMILY.detect(model, frame.points, TINY, stats)
        assert list(found) == sorted(found, key=lambda d: -d.score)
        for tree in frame.trees:
            dist = [math.hypot(d.x_m - tree.x_m, d.y_m - tree.y_m) for d in found]
            assert dist and min(dist) < 0.4, (tree, found)
        assert len(found) <= len(frame.trees) + 1


def test_best_per_cell_keeps_one_box_per_cell() -> None:
    centres = torch.tensor([[0.01, 0.01], [0.05, 0.02], [0.15, 0.0], [3.0, 3.0], [0.02, 0.09]])
    scores = torch.tensor([0.5, 0.9, 0.7, 0.6, 0.9])
    # Cells of 0.1 m: rows 0, 1, 4 share a cell (1 wins the tie with 4: lower index).
    assert rpn.best_per_cell(centres, scores, 0.1).tolist() == [1, 2, 3]
    assert rpn.best_per_cell(centres[:0], scores[:0], 0.1).tolist() == []
