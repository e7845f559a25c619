"""Vectorized PointNet++ operations against their naive references (exact indices)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.detectors.pointrcnn import ops
from pipeline.detectors.pointrcnn.naive_ops import (
    ball_query_naive,
    farthest_point_sample_naive,
    three_nn_naive,
)


def _cloud(seed: int, batch: int, n: int, scale: float = 2.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.random((batch, n, 3)) * scale).astype(np.float32)


@pytest.mark.parametrize(("seed", "n", "m"), [(0, 50, 10), (1, 300, 64), (2, 7, 7)])
def test_fps_matches_naive_exactly(seed: int, n: int, m: int) -> None:
    xyz = _cloud(seed, 3, n)
    got = ops.farthest_point_sample(torch.from_numpy(xyz), m).numpy()
    np.testing.assert_array_equal(got, farthest_point_sample_naive(xyz, m))
    assert all(len(set(row)) == m for row in got.tolist())  # never picks a point twice


def test_fps_toy_line_known_answer() -> None:
    # Points on a line at 0, 1, 2, 3, 10: start 0, farthest 10, then 3 (7 from 10, 3 from 0)...
    xyz = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [10, 0, 0]]])
    assert ops.farthest_point_sample(xyz, 4).tolist() == [[0, 4, 3, 1]]  # 3 gets 3 > 2 of 2
    with pytest.raises(ValueError, match="n_samples"):
        ops.farthest_point_sample(xyz, 6)


def test_fps_ties_take_lowest_index() -> None:
    xyz = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [-1, 0, 0]]])
    assert ops.farthest_point_sample(xyz, 2).tolist() == [[0, 1]]


@pytest.mark.parametrize(("radius", "k"), [(0.3, 8), (0.6, 16), (0.05, 4)])
def test_ball_query_matches_naive_exactly(radius: float, k: int) -> None:
    xyz = _cloud(3, 2, 400)
    centres = _cloud(4, 2, 40)
    idx, count = ops.ball_query(torch.from_numpy(xyz), torch.from_numpy(centres), radius, k)
    ref_idx, ref_count = ball_query_naive(xyz, centres, radius, k)
    np.testing.assert_array_equal(idx.numpy(), ref_idx)
    np.testing.assert_array_equal(count.numpy(), ref_count)
    assert (ref_count == 0).any() or radius > 0.05  # the small radius exercises empty balls


def test_ball_query_toy_padding() -> None:
    xyz = torch.tensor([[[0.0, 0, 0], [5, 0, 0], [0.5, 0, 0], [0, 0.9, 0]]])
    centres = torch.tensor([[[0.0, 0, 0], [20, 0, 0]]])
    idx, count = ops.ball_query(xyz, centres, 1.0, 4)
    assert idx.tolist() == [[[0, 2, 3, 0], [0, 0, 0, 0]]]
    assert count.tolist() == [[3, 0]]


def test_ball_query_blocks_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    xyz = torch.from_numpy(_cloud(5, 2, 200))
    centres = xyz[:, :50]
    whole = ops.ball_query(xyz, centres, 0.5, 8)
    monkeypatch.setattr(ops, "QUERY_BLOCK_ELEMENTS", 300)  # several blocks of centres
    blocked = ops.ball_query(xyz, centres, 0.5, 8)
    assert torch.equal(whole[0], blocked[0]) and torch.equal(whole[1], blocked[1])


def test_three_nn_matches_naive_exactly() -> None:
    unknown = _cloud(6, 2, 120)
    known = _cloud(7, 2, 30)
    d2, idx = ops.three_nn(torch.from_numpy(unknown), torch.from_numpy(known))
    ref_d2, ref_idx = three_nn_naive(unknown, known)
    np.testing.assert_array_equal(idx.numpy(), ref_idx)
    np.testing.assert_array_equal(d2.numpy(), ref_d2)


def test_grouping_and_interpolation_toy() -> None:
    feats = torch.tensor([[[10.0, 20.0, 30.0, 40.0]]])  # (B=1, C=1, N=4)
    idx = torch.tensor([[[3, 0], [1, 1]]])
    assert ops.group_points(feats, idx).tolist() == [[[[40.0, 10.0], [20.0, 20.0]]]]
    assert ops.gather_points(feats, torch.tensor([[2, 0]])).tolist() == [[[30.0, 10.0]]]
    w = torch.tensor([[[0.5, 0.25, 0.25]]])
    out = ops.three_interpolate(feats, torch.tensor([[[0, 1, 3]]]), w)
    assert out.tolist() == [[[5.0 + 5.0 + 10.0]]]


def test_first_k_true_rule() -> None:
    mask = torch.tensor([[False, True, False, True, True], [False] * 5, [True] * 5])
    idx, count = ops.first_k_true(mask, 4)
    assert idx.tolist() == [[1, 3, 4, 1], [0, 0, 0, 0], [0, 1, 2, 3]]
    assert count.tolist() == [3, 0, 4]


def test_three_nn_ties_and_sparse_known_points() -> None:
    # Known points far apart (the radius must grow) and an exact tie (lowest index wins).
    known = torch.tensor([[[0.0, 0, 0], [10, 0, 0], [-10, 0, 0], [0, 50, 0], [0, 0, 3]]])
    unknown = torch.tensor([[[0.0, 0, 0], [0, 0, 1.5], [0, 100, 0]]])
    d2, idx = ops.three_nn(unknown, known)
    assert idx.tolist() == [[[0, 4, 1], [0, 4, 1], [3, 0, 4]]]
    assert d2[0, 1].tolist() == [2.25, 2.25, 102.25]
    ref_d2, ref_idx = three_nn_naive(unknown.numpy(), known.numpy())
    np.testing.assert_array_equal(idx.numpy(), ref_idx)
    np.testing.assert_array_equal(d2.numpy(), ref_d2)
    # float64 clouds take the all-pairs path: same answer.
    d64, i64 = ops.three_nn(unknown.double(), known.double())
    assert i64.tolist() == idx.tolist()
    assert d64.tolist() == d2.double().tolist()


def test_three_nn_on_forest_like_cloud_matches_naive() -> None:
    rng = np.random.default_rng(8)
    ground = np.column_stack([rng.uniform(1, 15, 600), rng.uniform(-8, 8, 600), np.full(600, -1.2)])
    trunk = np.column_stack([5 + 0.2 * np.cos(a := rng.uniform(0, 6.3, 300)), 0.2 * np.sin(a),
                             rng.uniform(-1.2, 3, 300)])  # fmt: skip
    cloud = np.concatenate([ground, trunk]).astype(np.float32)[None]
    known = cloud[:, ::7].copy()
    d2, idx = ops.three_nn(torch.from_numpy(cloud), torch.from_numpy(known))
    ref_d2, ref_idx = three_nn_naive(cloud, known)
    np.testing.assert_array_equal(idx.numpy(), ref_idx)
    np.testing.assert_array_equal(d2.numpy(), ref_d2)
