"""Stereo pairs to organized pseudo-lidar clouds (SGBM), KITTI calibration and the stereo folder."""

from __future__ import annotations

import pickle
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.executor import SerialExecutor
from pipeline.io.formats.stereo import (
    StereoParams,
    compute_stereo_frame,
    disparity_sgbm,
    disparity_to_points,
    open_stereo_folder,
    read_kitti_left_extrinsic,
    read_kitti_stereo_calib,
)
from pipeline.io.sequence.folder import Calibration, write_calibration

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
KITTI02 = REALDATA / "kitti_odometry_02"

W, H, SHIFT_PX = 160, 96, 20
CAL = Calibration(
    fx_px=100.0, fy_px=100.0, cx_px=80.0, cy_px=48.0, image_width_px=W, image_height_px=H,
    baseline_m=0.5,
)  # fmt: skip
PARAMS = StereoParams(num_disparities=32, block_size=5)


def textured_pair(shift_px: int = SHIFT_PX) -> tuple[np.ndarray, np.ndarray]:
    """A fronto-parallel textured plane: ``left(u) = right(u - shift)``."""
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, size=(H, W + shift_px), dtype=np.uint8)
    texture = cv2.GaussianBlur(texture, (3, 3), 0.8)
    left = np.ascontiguousarray(texture[:, :W])
    right = np.ascontiguousarray(texture[:, shift_px : shift_px + W])
    return left, right


def test_textured_plane_depth() -> None:
    left, right = textured_pair()
    disparity = disparity_sgbm(left, right, PARAMS)
    assert disparity.dtype == np.float32
    assert disparity.shape == (H, W)
    valid = np.isfinite(disparity)
    assert valid[:, PARAMS.num_disparities :].mean() > 0.9
    assert not valid[:, : PARAMS.num_disparities - 1].any()
    points = disparity_to_points(disparity, CAL)
    expected_m = CAL.fx_px * CAL.baseline_m / SHIFT_PX  # 2.5 m
    x = points[..., 0][np.isfinite(points[..., 0])]
    assert abs(np.median(x) - expected_m) < 0.02 * expected_m
    assert np.mean(np.abs(x - expected_m) < 0.05 * expected_m) > 0.95


def test_disparity_to_points_geometry() -> None:
    disparity = np.full((H, W), np.nan, dtype=np.float32)
    disparity[48, 80] = 10.0  # principal point -> straight ahead
    disparity[0, 130] = 25.0  # right of and above the centre
    disparity[10, 10] = 0.5  # below min_disparity_px
    points = disparity_to_points(disparity, CAL)
    assert points.shape == (H, W, 3)
    assert points.dtype == np.float32
    np.testing.assert_allclose(points[48, 80], [5.0, 0.0, 0.0], atol=1e-6)
    z = 100.0 * 0.5 / 25.0  # 2 m
    np.testing.assert_allclose(points[0, 130], [z, -(130 - 80) * z / 100, (48 - 0) * z / 100])
    assert np.isnan(points[10, 10]).all()
    assert np.isfinite(points).all(axis=-1).sum() == 2
    far = disparity_to_points(disparity, CAL, max_depth_m=3.0)
    assert np.isnan(far[48, 80]).all() and np.isfinite(far[0, 130]).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_disparities": 40}, "multiple of 16"),
        ({"num_disparities": 0}, "multiple of 16"),
        ({"block_size": 4}, "odd"),
        ({"p1": 100, "p2": 50}, "p1 < p2"),
        ({"mode": "fast"}, "mode"),
        ({"min_disparity_px": 0.0}, "min_disparity_px"),
        ({"max_depth_m": -1.0}, "max_depth_m"),
        ({"uniqueness_ratio": 1.5}, "integer"),
    ],
)
def test_params_validation(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        StereoParams(**kwargs)  # type: ignore[arg-type]


def test_params_default_penalties() -> None:
    assert StereoParams(block_size=3).penalties == (72, 288)
    assert StereoParams(p1=10, p2=20).penalties == (10, 20)


KITTI_CALIB = """P0: 700 0 600 0 0 700 180 0 0 0 1 0
P1: 700 0 600 -378 0 700 180 0 0 0 1 0
P2: 700 0 600 42 0 700 180 0.7 0 0 1 0
P3: 700 0 600 -322 0 700 180 0.7 0 0 1 0
"""


def test_kitti_calib(tmp_path: Path) -> None:
    path = tmp_path / "calib.txt"
    path.write_text(KITTI_CALIB)
    cal = read_kitti_stereo_calib(path, image_width_px=1200, image_height_px=360)
    assert (cal.fx_px, cal.fy_px, cal.cx_px, cal.cy_px) == (700, 700, 600, 180)
    assert cal.baseline_m == pytest.approx(0.52)
    assert (cal.image_width_px, cal.image_height_px) == (1200, 360)
    offset = read_kitti_left_extrinsic(path)
    np.testing.assert_allclose(offset[:3, 3], [0.0, 0.06, 0.001])  # camera 2 is 6 cm left


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (KITTI_CALIB.replace("P3:", "Q3:"), "missing projection matrix line"),
        (KITTI_CALIB.replace("-322 0 700", "-322 0"), "line 4: P3 needs 12"),
        (KITTI_CALIB.replace("42 0", "x 0"), "line 3: not a number"),
        (KITTI_CALIB.replace("P3: 700", "P3: 710"), "different intrinsics"),
        (KITTI_CALIB.replace("-322", "400"), "baseline"),
    ],
)
def test_kitti_calib_malformed_names_file(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "calib.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        read_kitti_stereo_calib(path, image_width_px=10, image_height_px=10)
    assert str(path) in str(info.value)


def make_folder(root: Path, n: int = 2) -> Path:
    left, right = textured_pair()
    for i in range(n):
        (root / "left").mkdir(parents=True, exist_ok=True)
        (root / "right").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "left" / f"{i:06d}.png"), left)
        cv2.imwrite(str(root / "right" / f"{i:06d}.png"), right)
    write_calibration(root, CAL)
    (root / "poses.txt").write_text("".join(f"{i} {i} 0 0 0 0 0 1\n" for i in range(n)))
    return root


def test_stereo_folder_source(tmp_path: Path) -> None:
    source = open_stereo_folder(make_folder(tmp_path / "seq"), params=PARAMS)
    assert source.format == "stereo"
    assert len(source) == 2
    np.testing.assert_allclose(source.poses[1, :3, 3], [1, 0, 0])  # paper format: as is
    frame = source.load_frame(0)
    assert frame.organized and frame.points.shape == (H, W, 3)
    assert frame.colors is not None and frame.colors.shape == (H, W, 3)
    assert np.nanmedian(frame.points[..., 0]) == pytest.approx(2.5, rel=0.02)
    tasks = [pickle.loads(pickle.dumps(source.frame_task(i))) for i in range(len(source))]
    frames = SerialExecutor().map(compute_stereo_frame, tasks)
    np.testing.assert_array_equal(frames[0].points, frame.points)


def test_stereo_folder_problems(tmp_path: Path) -> None:
    root = make_folder(tmp_path / "seq", n=2)
    (root / "poses.txt").write_text("0 0 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match="1 poses but") as info:
        open_stereo_folder(root)
    assert str(root / "poses.txt") in str(info.value)
    (root / "right" / "000001.png").rename(root / "right" / "000009.png")
    with pytest.raises(ValueError, match="right image names differ") as info:
        open_stereo_folder(root)
    assert str(root / "right") in str(info.value)
    (root / "right" / "000009.png").rename(root / "right" / "000001.png")
    (root / "calibration.yaml").unlink()
    with pytest.raises(ValueError, match="missing calibration") as info:
        open_stereo_folder(root)
    assert str(root) in str(info.value)
    with pytest.raises(ValueError, match="no stereo image folders") as info:
        open_stereo_folder(tmp_path)
    assert str(tmp_path) in str(info.value)


def test_stereo_image_of_wrong_size(tmp_path: Path) -> None:
    root = make_folder(tmp_path / "seq")
    bad = root / "right" / "000001.png"
    cv2.imwrite(str(bad), np.zeros((H, W + 2), dtype=np.uint8))
    with pytest.raises(ValueError, match="expected") as info:
        open_stereo_folder(root).load_frame(1)
    assert str(bad) in str(info.value)


@pytest.mark.realdata
@pytest.mark.skipif(not KITTI02.is_dir(), reason="shared/realdata not present")
def test_kitti_odometry_02_pair_0() -> None:
    source = open_stereo_folder(KITTI02)
    assert len(source) == 10
    cal = source.calibration
    assert (cal.image_width_px, cal.image_height_px) == (1241, 376)
    assert cal.fx_px == pytest.approx(718.856)
    assert cal.baseline_m == pytest.approx(0.532, abs=1e-3)
    np.testing.assert_allclose(source.poses[0, :3, 3], [-0.0038, 0.0599, -0.0011], atol=1e-4)
    start = time.perf_counter()
    frame = source.load_frame(0)
    elapsed_s = time.perf_counter() - start
    x = frame.points[..., 0]
    valid = np.isfinite(x)
    median_m = float(np.median(x[valid]))
    print(f"KITTI 02 pair 0: median depth {median_m:.2f} m, valid {valid.mean():.1%}, "
          f"{elapsed_s * 1000:.0f} ms")  # fmt: skip
    assert 10.0 < median_m < 20.0
    assert 0.5 < valid.mean() < 0.95
    # Road below the horizon: the lower image rows lie below the camera (our z < 0).
    assert np.nanmedian(frame.points[-60:, :, 2]) < -1.0
