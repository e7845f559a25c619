"""BEV detector: rasterisation, target encoding/decoding round trip, shapes, losses, CPU overfit."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.bev import FAMILY, BevConfig
from pipeline.detectors.bev.raster import N_CHANNELS, rasterize
from pipeline.detectors.bev.targets import bev_losses, decode, encode_targets
from pipeline.detectors.family import DatasetStats, TrainingFrame
from pipeline.evaluation.range_bins import FramePair, evaluate_frames
from tests.test_training_data import GROUND_Z_M, TRUNK_TOP_M, toy_frame, trunk_layout

SMALL = BevConfig(x_max_m=9.6, y_half_width_m=4.8)  # 96 x 96 cells
STATS = DatasetStats(frames=1, trees=1, mean_diameter_m=0.35, mean_height_m=3.0,
                     mean_z_bottom_m=-1.0)  # fmt: skip


def test_config_validation_and_shapes() -> None:
    assert BevConfig().grid_shape == (152, 224)
    assert BevConfig().output_shape == (76, 112)
    assert SMALL.output_cell_m == pytest.approx(0.2)
    with pytest.raises(ValueError, match="multiple of 4"):
        BevConfig(x_max_m=15.15)
    with pytest.raises(ValueError, match="score_threshold"):
        BevConfig(score_threshold=1.0)
    with pytest.raises(ValueError, match="unknown keys"):
        BevConfig.from_dict({"cells": 3})
    assert BevConfig.from_dict(SMALL.as_dict()) == SMALL


def test_rasterize_cell_statistics_exactly() -> None:
    cfg = BevConfig(x_max_m=0.4, y_half_width_m=0.2, z_min_m=-1.0, z_max_m=1.0, use_intensity=True)
    pts = np.array(
        [[0.05, -0.15, 0.0, 0.2], [0.05, -0.15, 0.5, 0.4],  # cell (0, 0)
         [0.35, 0.15, -1.0, 1.0],                          # cell (3, 3)
         [0.35, 0.25, 0.0, 1.0], [0.2, 0.0, 1.5, 1.0],     # outside in y, above z_max
         [np.nan, 0.0, 0.0, 0.0]],
        np.float32,
    )  # fmt: skip
    grid = rasterize(pts, cfg)
    assert grid.shape == (N_CHANNELS, 4, 4) and grid.dtype == torch.float32
    assert grid[0, 0, 0] == pytest.approx(math.log1p(2) / 4)
    assert grid[1].sum() == 2 and grid[1, 0, 0] == 1 and grid[1, 3, 3] == 1
    assert grid[2, 0, 0] == pytest.approx(0.75) and grid[3, 0, 0] == pytest.approx(0.5)
    assert grid[4, 0, 0] == pytest.approx(0.625) and grid[5, 0, 0] == pytest.approx(0.3)
    assert grid[2, 3, 3] == 0.0 and grid[3, 3, 3] == 0.0 and grid[5, 3, 3] == pytest.approx(1.0)
    assert grid[6, 0, 0] == pytest.approx(math.hypot(0.05, 0.15) / 0.4)
    no_intensity = rasterize(pts, BevConfig(x_max_m=0.4, y_half_width_m=0.2, z_min_m=-1.0,
                                            z_max_m=1.0))  # fmt: skip
    assert no_intensity[5].abs().sum() == 0
    torch.testing.assert_close(no_intensity[[0, 1, 2, 3, 4, 6]], grid[[0, 1, 2, 3, 4, 6]])


def test_encode_decode_round_trip_is_exact() -> None:
    trees = [
        TreeDetection(3.03, -1.27, -1.1, 0.31, 2.9),
        TreeDetection(5.55, 2.01, -0.8, 0.52, 4.1),
        TreeDetection(8.99, 0.19, -1.3, 0.18, 1.7),
        TreeDetection(12.0, 0.0, -1.0, 0.3, 3.0),  # outside the small grid: no target
    ]
    t = encode_targets(trees, SMALL, STATS)
    assert t["heatmap"].shape == (1, 48, 48) and t["offset"].shape == (2, 48, 48)
    assert t["size"].shape == (3, 48, 48) and t["mask"].sum() == 3
    assert t["heatmap"].max() == 1.0 and np.sum(t["heatmap"] == 1.0) == 3
    found = decode(
        torch.from_numpy(t["heatmap"]), torch.from_numpy(t["offset"]),
        torch.from_numpy(t["size"]), SMALL, STATS,
    )  # fmt: skip
    assert len(found) == 3
    got = sorted((d.x_m, d.y_m, d.z_bottom_m, d.diameter_m, d.height_m) for d in found)
    want = sorted((d.x_m, d.y_m, d.z_bottom_m, d.diameter_m, d.height_m) for d in trees[:3])
    np.testing.assert_allclose(got, want, atol=1e-5)  # float32 targets
    assert all(d.score == 1.0 for d in found)


def test_decode_threshold_and_order() -> None:
    heat = torch.zeros(1, 48, 48)
    heat[0, 10, 10], heat[0, 30, 20], heat[0, 5, 40] = 0.5, 0.9, 0.2
    config = BevConfig(x_max_m=9.6, y_half_width_m=4.8, score_threshold=0.3)
    found = decode(heat, torch.zeros(2, 48, 48), torch.zeros(3, 48, 48), config, STATS)
    assert [d.score for d in found] == pytest.approx([0.9, 0.5])
    assert found[0].x_m == pytest.approx(6.0) and found[0].y_m == pytest.approx(-0.8)
    assert found[0].diameter_m == pytest.approx(0.35) and found[0].z_bottom_m == pytest.approx(-1)


def _frames(n: int) -> list[TrainingFrame]:
    out = []
    for i in range(n):
        trunks = trunk_layout(i)
        trees = tuple(
            TreeDetection(x, y, GROUND_Z_M, d, TRUNK_TOP_M - GROUND_Z_M) for x, y, d in trunks
        )
        out.append(TrainingFrame("toy", f"{i:06d}", toy_frame(trunks, i), trees))
    return out


def test_shapes_and_losses_on_tiny_inputs() -> None:
    torch.manual_seed(0)
    frames = _frames(2)
    model = FAMILY.build(SMALL, STATS)
    batch = FAMILY.collate(frames, SMALL, STATS)
    assert batch["grid"].shape == (2, N_CHANNELS, 96, 96)
    assert batch["heatmap"].shape == (2, 1, 48, 48) and batch["mask"].sum() == 8
    out = model(batch["grid"])
    assert out["heatmap"].shape == (2, 1, 48, 48)
    assert out["offset"].shape == (2, 2, 48, 48) and out["size"].shape == (2, 3, 48, 48)
    losses = FAMILY.losses(model, batch, SMALL)
    assert set(losses) == {"total", "heatmap", "offset", "size"}
    assert all(v.ndim == 0 and torch.isfinite(v) for v in losses.values())
    # Perfect outputs: offset and size terms vanish and the heatmap term is far lower.
    logit = torch.logit(batch["heatmap"].clamp(1e-4, 1 - 1e-4))
    logit = torch.where(batch["mask"] > 0, torch.full_like(logit, 12.0), logit - 4.0)
    perfect = {"heatmap": logit, "offset": batch["offset"], "size": batch["size"]}
    ideal = bev_losses(perfect, batch, SMALL)
    assert float(ideal["offset"]) == 0.0 and float(ideal["size"]) == 0.0
    assert float(ideal["heatmap"]) < 0.1 * float(losses["heatmap"].detach())


#: A narrower grid and network, so that the overfit takes seconds.
# The decoding floor of the previous default (0.3): a raw family decodes without calibration here.
TINY = BevConfig(x_max_m=9.6, y_half_width_m=3.2, channels=(8, 16, 32), score_threshold=0.3)


def test_cpu_overfit_of_a_few_frames_finds_the_trees() -> None:
    torch.manual_seed(0)
    frames = _frames(3)
    model = FAMILY.build(TINY, STATS)
    opt = torch.optim.Adam(model.parameters(), lr=0.01)
    batch = FAMILY.collate(frames, TINY, STATS)
    first = None
    for _ in range(40):
        loss = FAMILY.losses(model, batch, TINY)["total"]
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.2 * first
    model.eval()
    pairs = []
    for f in frames:
        found = FAMILY.detect(model, f.points, TINY, STATS)
        pairs.append(FramePair.of([[d.x_m, d.y_m, d.diameter_m] for d in found],
                                  [[t.x_m, t.y_m, t.diameter_m] for t in f.trees]))  # fmt: skip
    totals = evaluate_frames(pairs).totals()
    assert totals == {"matched": 12, "false_positives": 0, "missed": 0}
    report = evaluate_frames(pairs)
    errors = [b.position_error_m[0] for b in report.bins if b.matched]
    assert max(errors) < 0.1
    diameter_errors = [b.diameter_error_m[0] for b in report.bins if b.matched]
    assert max(diameter_errors) < 0.1
