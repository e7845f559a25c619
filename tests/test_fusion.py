"""Fusion of posed frames: the voxel mean (unorganized points) and the TSDF (organized frames)."""

from __future__ import annotations

from functools import partial

import numpy as np
import numpy.typing as npt
import pytest

from pipeline.executor import ProcessPoolExecutor
from pipeline.mapping.fusion import FusionConfig, fuse_frames
from pipeline.mapping.tsdf import edge_mask, recover_pinhole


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
    cfg = FusionConfig(method="voxel_mean", voxel_m=0.02, weighting="uniform", min_observations=2)
    fused = fuse_frames(_loader(frames), poses, config=cfg)
    np.testing.assert_allclose(fused.points, [[1.01, 0.01, 0.01]], atol=1e-6)
    assert fused.observations.tolist() == [2]
    assert fused.frames_used == 3
    assert fused.method == "voxel_mean"
    kept_all = fuse_frames(
        _loader(frames), poses, config=FusionConfig(method="voxel_mean", voxel_m=0.02,
                                                    min_observations=1)
    )  # fmt: skip
    assert len(kept_all.points) == 2
    # With the default 1.5 cm voxels the first two points fall into different voxels.
    assert (
        len(fuse_frames(_loader(frames), poses, config=FusionConfig(min_observations=1)).points)
        == 3
    )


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


# ---------------------------------------------------------------- TSDF of organized frames

FX, CX, CY = 50.0, 39.5, 29.5  # an 80 x 60 pinhole camera


def _organized(depth: npt.NDArray[np.float64]) -> npt.NDArray[np.float32]:
    """Back-project a depth image (x forward) through the toy camera: (H, W, 3)."""
    v, u = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]].astype(np.float64)
    return np.stack([depth, -(u - CX) / FX * depth, -(v - CY) / FX * depth], -1).astype(np.float32)


def test_recover_pinhole_is_exact_and_refuses_other_clouds() -> None:
    points = _organized(np.full((60, 80), 3.0))
    assert recover_pinhole(points) == pytest.approx((FX, FX, CX, CY), abs=1e-4)
    assert recover_pinhole(np.full((60, 80, 3), np.nan, np.float32)) is None
    bent = points.copy()
    bent[..., 1] *= 1.0 + 0.1 * (bent[..., 1] / bent[..., 0]) ** 2  # radial distortion
    with pytest.raises(ValueError, match="pinhole"):
        recover_pinhole(bent)


def test_edge_mask_drops_the_far_side_of_a_depth_edge() -> None:
    depth = np.full((5, 8), 4.0, np.float32)
    depth[:, :3] = 2.0  # a near object on the left
    depth[0, 7] = np.nan  # no depth counts as far: its neighbours stay
    mask = edge_mask(depth, jump=0.3, window_px=3)
    expected = np.zeros((5, 8), bool)
    expected[:, 3] = True  # the far pixels next to the near object
    expected[0, 7] = True  # (a pixel without depth is "behind" everything; it has none anyway)
    np.testing.assert_array_equal(mask, expected)
    wider = edge_mask(depth, jump=0.3, window_px=5)
    assert wider[:, 3:5].all() and not wider[:, :3].any() and not wider[1:, 5:].any()
    assert not edge_mask(depth, jump=1.5, window_px=3)[:, :7].any()  # 2 m vs 4 m: a jump of 1


def _wall_frames(n: int, sigma_m: float, seed: int) -> list[npt.NDArray[np.float32]]:
    rng = np.random.default_rng(seed)
    return [_organized(2.0 + rng.normal(0.0, sigma_m, (60, 80))) for _ in range(n)]


def test_tsdf_averages_a_noisy_wall_onto_the_plane() -> None:
    # A wall 2 m ahead, seen 16 times with 2 cm depth noise per pixel: one frame scatters over
    # +-6 cm; the mean of 16 depths has sigma 5 mm, and so has the fused surface (99 % of it within
    # 1.2 cm of the plane, none beyond 2.5 cm). The 8 cm truncation exceeds half an 8-voxel block
    # (16 cm): every frame must still update the voxels of the surface's own block.
    frames = _wall_frames(16, 0.02, seed=1)
    poses = np.tile(np.eye(4), (16, 1, 1))
    cfg = FusionConfig(method="tsdf", voxel_m=0.02, truncation_m=0.08, edge_jump=None)
    fused = fuse_frames(_loader(frames), poses, config=cfg)
    assert fused.method == "tsdf" and fused.frames_used == 16
    x = fused.points[:, 0]
    assert np.ptp(frames[0][..., 0]) > 0.1
    assert np.percentile(np.abs(x - 2.0), 99) < 0.012
    assert np.max(np.abs(x - 2.0)) < 0.025
    assert abs(float(np.mean(x)) - 2.0) < 0.001
    # The wall's extent: the 80 x 60 pixel centres span 79 and 59 px, 3.16 m x 2.36 m at 2 m;
    # the border voxels, seen by no pixel of their own, give at most 5 cm a side.
    assert 3.06 < np.ptp(fused.points[:, 1]) <= 3.16 + 1e-3
    assert 2.26 < np.ptp(fused.points[:, 2]) <= 2.36 + 1e-3
    assert fused.observations.min() >= cfg.min_observations
    # Most of the surface was updated by every frame (the rest lies where range bands meet).
    assert np.mean(fused.observations == 16) > 0.8
    auto = fuse_frames(_loader(frames), poses, config=FusionConfig(voxel_m=0.02,
                                                                  truncation_m=0.08,
                                                                  edge_jump=None))  # fmt: skip
    assert auto.method == "tsdf"  # organized pinhole frames: auto takes the TSDF
    np.testing.assert_array_equal(auto.points, fused.points)


def test_tsdf_moves_the_wall_with_the_pose_and_executors_agree() -> None:
    frames = _wall_frames(6, 0.005, seed=2)
    poses = np.tile(np.eye(4), (6, 1, 1))
    poses[:, :3, 3] = [10.0, -1.0, 0.5]
    cfg = FusionConfig(method="tsdf", voxel_m=0.02, edge_jump=None)
    serial = fuse_frames(_loader(frames), poses, config=cfg, merge_every=4)
    assert np.max(np.abs(serial.points[:, 0] - 12.0)) < 0.01
    with ProcessPoolExecutor(2) as pool:
        parallel = fuse_frames(_loader(frames), poses, config=cfg, executor=pool, merge_every=4)
    np.testing.assert_array_equal(parallel.points, serial.points)


def test_tsdf_updates_the_surface_block_for_a_wide_truncation() -> None:
    # A 0.3 m truncation is almost two 16 cm blocks: Open3D's own block selection then skips the
    # block holding the surface (pipeline.mapping.tsdf.Integrator._blocks); every frame must
    # still reach it.
    frames = _wall_frames(3, 0.0, seed=0)
    poses = np.tile(np.eye(4), (3, 1, 1))
    cfg = FusionConfig(method="tsdf", voxel_m=0.02, truncation_m=0.3, max_truncation_m=0.3,
                       band_m=10.0, edge_jump=None)  # fmt: skip
    fused = fuse_frames(_loader(frames), poses, config=cfg)
    assert len(fused.points) > 10_000
    np.testing.assert_allclose(fused.points[:, 0], 2.0, atol=1e-4)
    assert fused.observations.tolist() == [3] * len(fused.points)


def test_tsdf_range_limit_and_empty_frames() -> None:
    far = _organized(np.full((60, 80), 7.0))  # beyond the 4.5 m default range
    poses = np.tile(np.eye(4), (2, 1, 1))
    fused = fuse_frames(_loader([far, far]), poses, config=FusionConfig(method="tsdf"))
    assert len(fused.points) == 0 and fused.frames_used == 0


def test_tsdf_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown method"):
        FusionConfig(method="mesh")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_truncation_m >= truncation_m > 0"):
        FusionConfig(truncation_m=0.2, max_truncation_m=0.1)
    with pytest.raises(ValueError, match="supersample"):
        FusionConfig(supersample=0)
    with pytest.raises(ValueError, match="edge_window_px"):
        FusionConfig(edge_window_px=4)
    with pytest.raises(ValueError, match="edge_jump"):
        FusionConfig(edge_jump=0.0)
    with pytest.raises(ValueError, match="band_m"):
        FusionConfig(band_m=-1.0)
    flat = [np.zeros((4, 3), np.float32)]
    with pytest.raises(ValueError, match=r"frame 0: TSDF fusion needs organized \(H, W, 3\)"):
        fuse_frames(_loader(flat), np.eye(4)[None], config=FusionConfig(method="tsdf"))


def test_tsdf_skips_a_band_without_depth() -> None:
    # Open3D aborts ("No block is touched") on a depth image without a valid pixel; a range band
    # whose pixels all lost their depth (e.g. to the edge filter) must be skipped, not crash.
    from pipeline.mapping.tsdf import Integrator, PreparedFrame

    integrator = Integrator(FusionConfig(method="tsdf").tsdf_settings(), with_colors=False)
    band = np.full((60, 80), 255, np.uint8)
    band[10, 10] = 0
    frame = PreparedFrame(depth=np.zeros((60, 80), np.float32), band=band, colors=None,
                          intrinsics=(50.0, 50.0, 40.0, 30.0))  # fmt: skip
    assert integrator.add(frame, np.eye(4))
    assert len(integrator.voxels(1.0)[0]) == 0
