"""Voxel fusion of posed frames."""

from __future__ import annotations

from functools import partial

import numpy as np
import numpy.typing as npt
import pytest

from pipeline.executor import ProcessPoolExecutor
from pipeline.mapping.fusion import FusionConfig, fuse_frames


def _frames_loader(
    frames: list[npt.NDArray[np.float32]], index: int
) -> tuple[npt.NDArray[np.float32], None]:
    return frames[index], None


def _loader(frames: list[npt.NDArray[np.float32]]) -> partial[tuple[npt.NDArray[np.float32], None]]:
    return partial(_frames_loader, frames)


def test_averages_observations_per_voxel() -> None:
    frames = [
        np.array([[1.005, 0.005, 0.005]], np.float32),
        np.array([[1.015, 0.015, 0.015]], np.float32),
        np.array([[3.005, 0.005, 0.005]], np.float32),  # seen once: dropped
    ]
    poses = np.tile(np.eye(4), (3, 1, 1))
    cfg = FusionConfig(voxel_m=0.02, weighting="uniform", min_observations=2)
    fused = fuse_frames(_loader(frames), poses, config=cfg)
    np.testing.assert_allclose(fused.points, [[1.01, 0.01, 0.01]], atol=1e-6)
    assert fused.observations.tolist() == [2]
    assert fused.frames_used == 3
    kept_all = fuse_frames(_loader(frames), poses, config=FusionConfig(min_observations=1))
    assert len(kept_all.points) == 2


def test_poses_move_points_into_the_world() -> None:
    frames = [np.array([[1.0, 0.0, 0.0]], np.float32)] * 2
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[:, :3, 3] = [10.0, 5.0, 1.0]
    fused = fuse_frames(_loader(frames), poses, config=FusionConfig(voxel_m=0.05))
    np.testing.assert_allclose(fused.points, [[11.0, 5.0, 1.0]], atol=1e-6)


def test_inverse_variance_weights_favour_near_views() -> None:
    # The same voxel seen from 1 m and from 2 m: weights 1 and 1/16.
    near = np.array([[1.0, 0.0, 0.001]], np.float32)
    far = np.array([[2.0, 0.0, 0.009]], np.float32)
    poses = np.stack([np.eye(4), np.eye(4)])
    poses[1, 0, 3] = -1.0  # the far view stands 1 m behind
    fused = fuse_frames(_loader([near, far]), poses, config=FusionConfig(voxel_m=0.05))
    expected_z = (0.001 * 1 + 0.009 / 16) / (1 + 1 / 16)
    assert fused.points[0, 2] == pytest.approx(expected_z, rel=1e-4)


def test_range_limits_and_nan() -> None:
    frame = np.array(
        [[0.1, 0, 0], [5, 0, 0], [11, 0, 0], [np.nan, 0, 0], [5, 0, 30]], np.float32
    )  # z far above counts: the range is horizontal
    poses = np.tile(np.eye(4), (2, 1, 1))
    fused = fuse_frames(_loader([frame, frame]), poses, config=FusionConfig(max_range_m=10))
    np.testing.assert_allclose(fused.points, [[5, 0, 0], [5, 0, 30]], atol=1e-5)


def test_noise_shrinks_and_executors_agree() -> None:
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 40), np.linspace(0, 1, 20)), -1).reshape(-1, 2)
    truth = np.column_stack([np.full(len(grid), 3.1), grid]).astype(np.float32)
    frames = [
        (truth + rng.normal(0, [0.02, 0, 0], truth.shape)).astype(np.float32) for _ in range(30)
    ]
    poses = np.tile(np.eye(4), (30, 1, 1))
    cfg = FusionConfig(voxel_m=0.2, weighting="uniform")
    serial = fuse_frames(_loader(frames), poses, config=cfg, merge_every=7)
    single_sigma = float(np.std(frames[0][:, 0] - 3.1))
    fused_sigma = float(np.std(serial.points[:, 0] - 3.1))
    assert fused_sigma < single_sigma / 2
    seen: list[int] = []
    with ProcessPoolExecutor(2) as pool:
        parallel = fuse_frames(
            _loader(frames),
            poses,
            config=cfg,
            executor=pool,
            on_progress=lambda d, t: seen.append(d),
        )
    np.testing.assert_array_equal(parallel.points, serial.points)
    assert seen[-1] == 30


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="voxel_m"):
        FusionConfig(voxel_m=0)
    with pytest.raises(ValueError, match="min_range_m < max_range_m"):
        FusionConfig(min_range_m=5, max_range_m=4)
    with pytest.raises(ValueError, match=r"poses must have shape \(N, 4, 4\)"):
        fuse_frames(_loader([]), np.eye(4))
    with pytest.raises(ValueError, match="NaN"):
        fuse_frames(_loader([np.zeros((1, 3), np.float32)]), np.full((1, 4, 4), np.nan))
