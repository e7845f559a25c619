"""Simulated stereo sensor (noise model, flying pixels, ranges) and sequence generation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import binary_erosion

from pipeline.io.sequence.folder import read_sequence_folder
from pipeline.sim import (
    CameraIntrinsics,
    FrameSimulator,
    HeightField,
    SceneConfig,
    SimConfig,
    StereoNoiseConfig,
    SurfaceClass,
    apply_stereo_noise,
    build_scene,
    build_trajectory,
    generate_sequence,
)
from pipeline.sim.primitives import ConeSet, EllipsoidSet
from pipeline.sim.scene import Scene

# A 160 x 90 crop around the centre of the ZED 2 HD720 image: same focal length, so the same
# disparity noise in pixels, but few pixels.
CROP = CameraIntrinsics(
    width_px=160, height_px=90, fx_px=528.0, fy_px=528.0, cx_px=79.5, cy_px=44.5
)
TINY = CameraIntrinsics().resized(160, 90)
FLAT = HeightField(0.0, (0.0, 0.0), np.zeros((0, 2)), np.zeros(0), np.zeros(0))


def _trunk_scene(trunks_xy_r: list[tuple[float, float, float]]) -> Scene:
    n = len(trunks_xy_r)
    start = np.array([[x, y, -0.5] for x, y, _ in trunks_xy_r])
    cones = ConeSet(
        start,
        np.tile([0.0, 0.0, 1.0], (n, 1)),
        np.full(n, 10.0),
        [r for *_, r in trunks_xy_r],
        [r for *_, r in trunks_xy_r],
        np.arange(n),
        np.full(n, SurfaceClass.TRUNK),
        np.full((n, 3), 90),
    )
    empty = EllipsoidSet(np.zeros((0, 3)), np.zeros((0, 3)), [], [], np.zeros((0, 3)))
    return Scene(SceneConfig(), FLAT, (), cones, empty, np.array([[0.0, 0.0], [1.0, 0.0]]))


def _look(yaw_rad: float, height_m: float = 1.35) -> np.ndarray:
    pose = np.eye(4)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    pose[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    pose[2, 3] = height_m
    return pose


# ---------------------------------------------------------------- noise model


def test_depth_error_on_trunks_grows_with_range_squared():
    """Fit sigma_z = c * z^p on non-edge trunk pixels: p ~ 2 and c ~ sigma_d / (fx B)."""
    distances = [2.0, 3.0, 4.5, 6.5, 9.0, 12.0, 15.0]
    azimuths = np.radians(np.arange(len(distances)) * 40.0)
    trunks = [
        (d * math.cos(a), d * math.sin(a), 0.35) for d, a in zip(distances, azimuths, strict=True)
    ]
    noise = StereoNoiseConfig(sigma_disparity_px=0.3)
    sim = FrameSimulator(_trunk_scene(trunks), CROP, noise)
    z_mean, z_sigma = [], []
    for i, a in enumerate(azimuths):
        errors, depths = [], []
        for draw in range(3):
            frame = sim.render(_look(float(a)), np.random.default_rng(100 * i + draw))
            good = (frame.instance == i) & ~frame.flying & np.isfinite(frame.points[..., 0])
            errors.append(frame.points[..., 0][good] - frame.depth_true_m[good])
            depths.append(frame.depth_true_m[good])
        err, dep = np.concatenate(errors), np.concatenate(depths)
        assert err.size > 500
        z_mean.append(dep.mean())
        z_sigma.append(err.std())
    slope, intercept = np.polyfit(np.log(z_mean), np.log(z_sigma), 1)
    assert slope == pytest.approx(2.0, abs=0.15)
    model = noise.sigma_disparity_px / CROP.focal_baseline_px_m
    assert math.exp(intercept) == pytest.approx(model, rel=0.2)
    # The paper's effect: beyond ~5 m a single frame's trunk points are decimetres off.
    far = np.interp(9.0, z_mean, z_sigma)
    assert far > 0.3 and np.interp(2.0, z_mean, z_sigma) < 0.03


def test_flying_pixels_smear_trunk_edges_between_foreground_and_background():
    sim = FrameSimulator(
        _trunk_scene([(4.0, 0.0, 0.3), (14.0, 1.2, 0.6)]),
        CROP,
        StereoNoiseConfig(sigma_disparity_px=0.0, flying_halfwidth_px=2),
    )
    frame = sim.render(_look(0.0), np.random.default_rng(0))
    row = 30  # above the horizon: trunk 0 in front of trunk 1 / sky
    z, true = frame.points[row, :, 0], frame.depth_true_m[row]
    trunk0 = np.flatnonzero(frame.instance[row] == 0)
    left, right = trunk0.min(), trunk0.max()
    assert (
        frame.flying[row, left - 2 : left + 2].all()
        and frame.flying[row, right - 1 : right + 3].all()
    )
    interior = trunk0[(trunk0 > left + 2) & (trunk0 < right - 2)]
    assert not frame.flying[row, interior].any()
    assert np.allclose(z[interior], true[interior], atol=1e-4)  # no noise configured
    edge = np.flatnonzero(frame.flying[row] & np.isfinite(z))
    assert np.all((z[edge] >= 3.69) & (z[edge] <= 20.0))
    assert np.sum(z[edge] > 4.0) >= 2  # mixed depths behind the trunk surface
    # Smooth ground away from occluders is never an edge pixel.
    ground = binary_erosion(frame.semantic == SurfaceClass.GROUND, np.ones((5, 5)))
    assert ground.sum() > 500
    assert not frame.flying[ground].any()


def test_range_limits_sky_and_dropouts():
    depth = np.full((40, 60), np.inf, np.float32)
    depth[20:, :] = np.linspace(0.1, 40.0, 60, dtype=np.float32)[None, :]
    cfg = StereoNoiseConfig(sigma_disparity_px=0.0, flying_halfwidth_px=0)
    out = apply_stereo_noise(depth, 63.36, cfg, np.random.default_rng(0)).depth_m
    assert np.isnan(out[:20]).all()
    z = out[20:]
    assert np.nanmax(z) <= 20.0 and np.nanmin(z) >= 0.3
    assert np.array_equal(np.isfinite(z), (depth[20:] >= 0.3) & (depth[20:] <= 20.0))
    drop = StereoNoiseConfig(sigma_disparity_px=0.0, flying_halfwidth_px=0, dropout_fraction=0.5)
    dropped = apply_stereo_noise(depth, 63.36, drop, np.random.default_rng(0)).depth_m
    ratio = np.isfinite(dropped).sum() / np.isfinite(out).sum()
    assert 0.4 < ratio < 0.6


def test_correlated_noise_keeps_its_standard_deviation():
    depth = np.full((200, 200), 5.0, np.float32)
    fb = 63.36
    for corr in (0.0, 2.0):
        cfg = StereoNoiseConfig(sigma_disparity_px=0.4, noise_correlation_px=corr)
        z = apply_stereo_noise(depth, fb, cfg, np.random.default_rng(1)).depth_m
        disparity_noise = fb / z - fb / 5.0
        assert disparity_noise.std() == pytest.approx(0.4, rel=0.1)
    smooth = np.diff(disparity_noise, axis=1).std() / disparity_noise.std()
    assert smooth < 0.8  # neighbours correlated (independent noise gives sqrt(2))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"sigma_disparity_px": -0.1},
        {"max_range_m": 0.2},
        {"flying_halfwidth_px": 1.5},
        {"dropout_fraction": 1.0},
        {"edge_threshold_disparity_px": 0.0},
    ],
)
def test_noise_config_rejects_bad_values(kwargs):
    with pytest.raises(ValueError, match="StereoNoiseConfig"):
        StereoNoiseConfig(**kwargs)


# ---------------------------------------------------------------- generation


def _tiny_config(seed: int = 3, **kwargs) -> SimConfig:
    scene = SceneConfig(plot_size_m=20.0, n_trees=25)
    return SimConfig(seed=seed, scene=scene, camera=TINY, n_frames=5, **kwargs)


def test_generate_sequence_writes_a_readable_folder(tmp_path: Path):
    progress: list[tuple[int, int]] = []
    cfg = _tiny_config()
    result = generate_sequence(
        tmp_path / "seq", cfg, on_progress=lambda d, t: progress.append((d, t))
    )
    assert result.n_frames == 5 and result.n_trees > 10
    assert progress == [(i, 5) for i in range(6)]
    names = sorted(p.name for p in (tmp_path / "seq" / "pointcloud").iterdir())
    assert names == [f"{i:06d}.npz" for i in range(5)]
    for path in (
        result.calibration_path,
        result.poses_path,
        result.poses_true_path,
        result.trees_path,
        result.metadata_path,
    ):
        assert path.is_file()
    seq = read_sequence_folder(tmp_path / "seq")
    assert len(seq) == 5 and seq.metadata is not None and seq.metadata["seed"] == 3
    assert seq.calibration.image_width_px == 160 and seq.calibration.baseline_m == 0.12
    frame = seq.load_frame(4)
    assert frame.points.shape == (90, 160, 3) and frame.points.dtype == np.float32
    assert frame.colors is not None and frame.instance is not None
    assert frame.semantic is not None
    nan = np.isnan(frame.points).any(axis=-1)
    sky = frame.semantic == SurfaceClass.SKY
    # Sky has no depth except flying pixels within the matching window of an object.
    window = 2 * cfg.noise.flying_halfwidth_px + 1
    open_sky = binary_erosion(sky, np.ones((window, window)), border_value=1)
    assert open_sky.sum() > 100
    assert nan[open_sky].all()
    assert not nan[frame.semantic == SurfaceClass.GROUND].all()
    trees = frame.instance[frame.instance >= 0]
    assert trees.size and set(np.unique(trees)) <= {t.tree_id for t in seq.ground_truth.trees}


def test_ground_truth_round_trips_through_the_files(tmp_path: Path):
    cfg = _tiny_config()
    generate_sequence(tmp_path, cfg)
    scene = build_scene(cfg)
    traj = build_trajectory(cfg, scene)
    seq = read_sequence_folder(tmp_path)
    assert seq.ground_truth is not None
    assert seq.ground_truth.trees == tuple(t.to_record() for t in scene.trees)
    assert np.allclose(seq.ground_truth.poses_true, traj.poses_c2w, atol=1e-12)
    assert np.allclose(seq.timestamps_s, traj.timestamps_s)
    drift = np.linalg.norm(seq.poses[:, :3, 3] - traj.poses_c2w[:, :3, 3], axis=1)
    assert 0 < drift.max() < 0.05


def test_same_seed_gives_identical_frames_and_other_seed_differs(tmp_path: Path):
    def arrays(root: Path, cfg: SimConfig, workers: int = 1) -> list[bytes]:
        generate_sequence(root, cfg, workers=workers)
        seq = read_sequence_folder(root)
        out = []
        for i in range(len(seq)):
            f = seq.load_frame(i)
            out += [f.points.tobytes(), f.colors.tobytes(), f.instance.tobytes()]
        return [
            *out,
            (root / "poses.txt").read_bytes(),
            (root / "ground_truth/trees.csv").read_bytes(),
        ]

    a = arrays(tmp_path / "a", _tiny_config(seed=7))
    b = arrays(tmp_path / "b", _tiny_config(seed=7), workers=2)
    c = arrays(tmp_path / "c", _tiny_config(seed=8))
    assert a == b
    assert all(x != y for x, y in zip(a, c, strict=True))


def test_generation_refuses_non_empty_directory_unless_overwrite(tmp_path: Path):
    (tmp_path / "keep.txt").write_text("x")
    cfg = _tiny_config(frame_stride=2)
    with pytest.raises(ValueError, match="not empty"):
        generate_sequence(tmp_path, cfg)
    result = generate_sequence(tmp_path, cfg, overwrite=True)
    assert not (tmp_path / "keep.txt").exists()
    assert result.n_frames == 3  # camera frames 0, 2, 4
    seq = read_sequence_folder(tmp_path)
    assert np.allclose(seq.timestamps_s, np.array([0, 2, 4]) / 60.0)


def test_sim_config_validation():
    with pytest.raises(ValueError, match="seed"):
        SimConfig(seed=-1)
    with pytest.raises(ValueError, match="frame_stride"):
        SimConfig(frame_stride=0)
    with pytest.raises(ValueError, match="n_frames"):
        SimConfig(n_frames=0)
    with pytest.raises(ValueError, match="n_frames must be in"):
        build_trajectory(
            SimConfig(n_frames=10**6, scene=SceneConfig(plot_size_m=20.0)),
            build_scene(SimConfig(scene=SceneConfig(plot_size_m=20.0))),
        )
