"""The textured stereo sensor: rendered pairs, SGBM depth, written images, generation and CLI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.ndimage import binary_erosion

from pipeline.ingest.open import open_source
from pipeline.io.formats.stereo import StereoParams
from pipeline.io.sequence.folder import read_sequence_folder
from pipeline.sim import (
    CameraIntrinsics,
    HeightField,
    SceneConfig,
    SimConfig,
    StereoFrameSimulator,
    StereoRenderConfig,
    SurfaceClass,
    default_stereo_params,
    generate_sequence,
)
from pipeline.sim.primitives import ConeSet, EllipsoidSet
from pipeline.sim.scene import Scene
from pipeline.sim.stereo_render import right_camera_pose
from pipeline.sim.texture import fbm, value_noise

ROOT = Path(__file__).resolve().parents[1]
CAM = CameraIntrinsics().resized(320, 180)
TINY = CameraIntrinsics().resized(160, 90)
FLAT = HeightField(0.0, (0.0, 0.0), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
POSE = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1.35], [0, 0, 0, 1]])


def _trunk_scene() -> Scene:
    """Trunk 0 three metres ahead (radius 0.2 m), trunk 1 at 6 m to the left, a bush."""
    trunks = [(3.0, 0.0, 0.2), (6.0, 1.6, 0.25)]
    n = len(trunks)
    radii = np.array([r for *_, r in trunks])
    cones = ConeSet(
        np.array([[x, y, -0.5] for x, y, _ in trunks]),
        np.tile([0.0, 0.0, 1.0], (n, 1)),
        np.full(n, 10.0),
        radii,
        radii,
        np.arange(n, dtype=np.int32),
        np.full(n, SurfaceClass.TRUNK, dtype=np.uint8),
        np.tile(np.array([95, 70, 50], dtype=np.uint8), (n, 1)),
    )
    bush = EllipsoidSet(
        np.array([[5.0, -2.0, 0.3]]),
        np.array([[0.6, 0.6, 0.5]]),
        np.array([-1], dtype=np.int32),
        np.array([SurfaceClass.BUSH], dtype=np.uint8),
        np.array([[50, 95, 35]], dtype=np.uint8),
    )
    return Scene(SceneConfig(), FLAT, (), cones, bush, np.array([[0.0, 0.0], [1.0, 0.0]]))


@pytest.fixture(scope="module")
def trunk_frame():
    sim = StereoFrameSimulator(_trunk_scene(), CAM)
    return sim.render(POSE, np.random.default_rng(0))


def test_trunk_depth_from_sgbm_is_within_five_percent(trunk_frame):
    frame = trunk_frame.frame
    trunk = frame.instance == 0
    measured = trunk & np.isfinite(frame.points[..., 0])
    assert trunk.sum() > 1000 and measured.sum() > 0.7 * trunk.sum()
    z, z_true = frame.points[..., 0][measured], frame.depth_true_m[measured]
    assert 2.7 < np.median(z_true) < 2.9
    assert abs(np.median(z) / np.median(z_true) - 1.0) < 0.05
    assert np.median(np.abs(z / z_true - 1.0)) < 0.05
    assert frame.points.dtype == np.float32 and frame.points.shape == (180, 320, 3)
    assert np.array_equal(frame.colors, trunk_frame.left)


def test_right_image_is_shifted_by_the_disparity_on_the_trunk(trunk_frame):
    """Block shift of a trunk patch between the images is fx * B / z (no SGBM involved)."""
    frame = trunk_frame.frame
    left = cv2.cvtColor(trunk_frame.left, cv2.COLOR_RGB2GRAY).astype(np.float64)
    right = cv2.cvtColor(trunk_frame.right, cv2.COLOR_RGB2GRAY).astype(np.float64)
    rows = slice(60, 120)
    inner = binary_erosion(frame.instance == 0, np.ones((1, 7)))[rows]
    cols = np.flatnonzero(inner.all(axis=0))
    assert cols.size >= 8
    patch = left[rows, cols]
    shifts = np.arange(0, 16)
    ssd = np.array([np.sum((patch - right[rows, cols - s]) ** 2) for s in shifts])
    k = int(np.argmin(ssd))
    a, b, c = ssd[k - 1], ssd[k], ssd[k + 1]
    shift = k + 0.5 * (a - c) / (a - 2 * b + c)
    expected = CAM.focal_baseline_px_m / np.median(frame.depth_true_m[rows, cols])
    assert abs(shift - expected) < 0.4, (shift, expected)
    assert np.nanmedian(trunk_frame.disparity[rows, cols]) == pytest.approx(expected, abs=0.4)


def test_open_sky_has_no_depth(trunk_frame):
    frame = trunk_frame.frame
    sky = frame.semantic == SurfaceClass.SKY
    above_horizon = np.arange(CAM.height_px)[:, None] < CAM.cy_px - 10
    open_sky = binary_erosion(sky, np.ones((7, 7)), border_value=1) & above_horizon
    assert open_sky.sum() > 5000
    assert np.isnan(frame.points[open_sky]).all()
    # Without the texture confidence filter SGBM propagates depth into the sky.
    raw = StereoFrameSimulator(_trunk_scene(), CAM, texture_threshold=0.0)
    unfiltered = raw.render(POSE, np.random.default_rng(0)).frame.points
    assert np.isfinite(unfiltered[open_sky][:, 0]).mean() > 0.2


def test_images_are_deterministic_and_views_match():
    clean = StereoRenderConfig(image_noise_sigma=0.0)
    sim = StereoFrameSimulator(_trunk_scene(), CAM, render_config=clean)
    a = sim.renderer.render_pair(POSE, np.random.default_rng(1))
    b = sim.renderer.render_pair(POSE, np.random.default_rng(2))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], a[1])
    right_pose = right_camera_pose(POSE, CAM.baseline_m)
    assert np.allclose(right_pose[:3, 3], [0.0, -0.12, 1.35])
    noisy = StereoFrameSimulator(_trunk_scene(), CAM).renderer.render_pair(
        POSE, np.random.default_rng(1)
    )
    residual = noisy[0].astype(float) - a[0]
    assert 1.5 < residual.std() < 2.5


def test_value_noise_is_a_smooth_function_of_the_point():
    pts = np.random.default_rng(0).uniform(-50, 50, (1000, 3)).astype(np.float32)
    v = value_noise(pts, 3)
    assert v.dtype == np.float32 and v.min() >= 0 and v.max() < 1
    assert np.array_equal(v, value_noise(pts.copy(), 3))
    assert not np.array_equal(v, value_noise(pts, 4))
    assert np.abs(value_noise(pts + 1e-3, 3) - v).max() < 0.01
    fine = fbm(pts, np.full(1000, 1e-3), 4, 0.7, 0)
    blurred = fbm(pts, np.full(1000, 0.9), 4, 0.7, 0)  # only the coarsest octave survives
    assert fine.std() > blurred.std() > 0
    assert np.all(fbm(pts, np.full(1000, 2.0), 4, 0.7, 0) == 0)
    with pytest.raises(ValueError, match="shape"):
        value_noise(np.zeros((4, 4)), 0)


def test_default_params_follow_the_resolution():
    assert default_stereo_params(CameraIntrinsics()).num_disparities == 128
    assert default_stereo_params(CAM).num_disparities == 32
    assert default_stereo_params(TINY).num_disparities == 16
    with pytest.raises(ValueError, match="image width"):
        StereoFrameSimulator(_trunk_scene(), TINY, StereoParams(num_disparities=160))


def _config(seed: int = 3, **kwargs) -> SimConfig:
    scene = SceneConfig(n_trees=12, plot_size_m=20.0)
    return SimConfig(
        seed=seed, scene=scene, camera=TINY, n_frames=6, frame_stride=2, sensor="stereo", **kwargs
    )


def test_stereo_generation_writes_images_and_opens_as_a_folder(tmp_path: Path):
    result = generate_sequence(tmp_path, _config())
    assert result.n_frames == 3
    names = [f"{i:06d}.png" for i in range(3)]
    for side in ("left", "right"):
        assert sorted(p.name for p in (tmp_path / side).iterdir()) == names
    source = open_source(tmp_path, "folder")
    assert source.format == "folder" and len(source) == 3
    assert open_source(tmp_path).format == "folder"
    seq = read_sequence_folder(tmp_path)
    assert seq.metadata is not None and seq.metadata["config"]["sensor"] == "stereo"
    assert seq.metadata["config"]["stereo"]["num_disparities"] == 16
    frame = seq.load_frame(2)
    bgr = cv2.imread(str(tmp_path / "left" / names[2]))
    assert bgr is not None and frame.colors is not None
    left = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    assert left.shape == (90, 160, 3) and np.array_equal(frame.colors, left)
    assert frame.instance is not None and frame.semantic is not None
    valid = np.isfinite(frame.points[..., 0])
    assert valid.mean() > 0.2
    assert np.nanmax(frame.points[..., 0]) <= 20.0
    # The pairs also open as a stereo folder (matched again at ingest).
    stereo = open_source(tmp_path, "stereo", {"sgbm": {"num_disparities": 16}})
    assert len(stereo) == 3


def test_same_seed_gives_identical_pngs_and_frames(tmp_path: Path):
    def files(root: Path, cfg: SimConfig, workers: int) -> list[bytes]:
        generate_sequence(root, cfg, workers=workers)
        paths = sorted((root / "left").iterdir()) + sorted((root / "right").iterdir())
        return [p.read_bytes() for p in paths + sorted((root / "pointcloud").iterdir())]

    a = files(tmp_path / "a", _config(seed=7), 1)
    b = files(tmp_path / "b", _config(seed=7), 2)
    c = files(tmp_path / "c", _config(seed=8), 1)
    assert a == b
    assert all(x != y for x, y in zip(a, c, strict=True))


def test_sim_config_sensor_validation():
    with pytest.raises(ValueError, match="sensor"):
        SimConfig(sensor="lidar")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="StereoParams"):
        SimConfig(sensor="stereo", stereo={"num_disparities": 16})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="image width"):
        SimConfig(sensor="stereo", camera=TINY, stereo=StereoParams(num_disparities=160))
    assert SimConfig(camera=TINY, stereo=StereoParams(num_disparities=160)).sensor == "analytic"
    assert SimConfig(camera=TINY).stereo_params.max_depth_m == 20.0


def test_cli_simulate_with_the_stereo_sensor(tmp_path: Path):
    out = tmp_path / "sim"
    args = ["simulate", str(out), "--sensor", "stereo", "--frames", "10", "--stride", "5",
            "--width", "160", "--height", "90", "--trees", "6", "--plot-size-m", "20"]  # fmt: skip
    made = subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args],
        cwd=ROOT,
        env=dict(os.environ, ARBORIST_DATA_DIR=str(tmp_path / "data")),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert made.returncode == 0, made.stderr
    assert "wrote 2 frames" in made.stdout
    for side in ("left", "right"):
        assert sorted(p.name for p in (out / side).iterdir()) == ["000000.png", "000001.png"]
