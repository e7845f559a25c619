"""Depth images (16-bit PNG, TUM scale) to organized clouds in our camera frame."""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.executor import SerialExecutor
from pipeline.io.formats.depth import (
    compute_depth_frame,
    depth_to_points,
    open_depth_folder,
    read_depth_png,
)
from pipeline.io.sequence.folder import Calibration, write_calibration

W, H = 8, 6
CAL = Calibration(
    fx_px=4.0, fy_px=5.0, cx_px=3.0, cy_px=2.0, image_width_px=W, image_height_px=H, baseline_m=0.1
)


def write_depth(path: Path, values: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), values)
    return path


def toy_depth() -> np.ndarray:
    raw = np.zeros((H, W), dtype=np.uint16)
    raw[2, 3] = 5000  # (v, u) = (cy, cx): 1 m straight ahead
    raw[0, 7] = 10000  # 2 m, right of and above the centre
    return raw


def make_folder(root: Path, n: int = 2, *, color: bool = True, poses: int | None = None) -> Path:
    write_calibration(root, CAL)
    for i in range(n):
        write_depth(root / "depth" / f"{i:04d}.png", toy_depth())
        if color:
            rgb = np.full((H, W, 3), (10, 20, 30), dtype=np.uint8)  # BGR on disk
            write_depth(root / "rgb" / f"{i:04d}.png", rgb)
    lines = [f"{0.1 * i} {i} 0 0 0 0 0 1" for i in range(n if poses is None else poses)]
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    return root


def test_toy_pixel_round_trips_exactly(tmp_path: Path) -> None:
    path = write_depth(tmp_path / "d.png", toy_depth())
    depth = read_depth_png(path)
    assert depth.dtype == np.float32
    assert depth[2, 3] == 1.0
    assert np.isnan(depth[0, 0])
    points = depth_to_points(depth, CAL)
    assert points.shape == (H, W, 3)
    assert points.dtype == np.float32
    np.testing.assert_array_equal(points[2, 3], [1.0, 0.0, 0.0])
    # u=7, v=0, z=2: x_opt = (7-3)*2/4 = 2, y_opt = (0-2)*2/5 = -0.8 -> (2, -2, 0.8).
    np.testing.assert_allclose(points[0, 7], [2.0, -2.0, 0.8], rtol=1e-6)
    assert np.isnan(points).any(axis=-1).sum() == H * W - 2


def test_depth_scale_and_cutoff(tmp_path: Path) -> None:
    path = write_depth(tmp_path / "d.png", toy_depth())
    np.testing.assert_allclose(read_depth_png(path, depth_scale=1000.0)[2, 3], 5.0)
    points = depth_to_points(read_depth_png(path), CAL, max_depth_m=1.5)
    assert np.isfinite(points[2, 3]).all()
    assert np.isnan(points[0, 7]).all()


@pytest.mark.parametrize("scale", [0.0, -5.0, float("nan"), float("inf")])
def test_bad_scale_names_file(tmp_path: Path, scale: float) -> None:
    path = write_depth(tmp_path / "d.png", toy_depth())
    with pytest.raises(ValueError, match="depth_scale") as info:
        read_depth_png(path, depth_scale=scale)
    assert str(path) in str(info.value)
    root = make_folder(tmp_path / "seq")
    with pytest.raises(ValueError, match="depth_scale") as info:
        open_depth_folder(root, depth_scale=scale)
    assert str(root) in str(info.value)


def test_eight_bit_png_is_rejected(tmp_path: Path) -> None:
    path = write_depth(tmp_path / "d8.png", np.full((H, W), 7, dtype=np.uint8))
    with pytest.raises(ValueError, match="16-bit") as info:
        read_depth_png(path)
    assert str(path) in str(info.value)
    colour = write_depth(tmp_path / "c16.png", np.zeros((H, W, 3), dtype=np.uint16))
    with pytest.raises(ValueError, match="single-channel") as info:
        read_depth_png(colour)
    assert str(colour) in str(info.value)


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="missing depth image") as info:
        read_depth_png(tmp_path / "none.png")
    assert "none.png" in str(info.value)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png")
    with pytest.raises(ValueError, match="unreadable") as info:
        read_depth_png(junk)
    assert str(junk) in str(info.value)


def test_depth_folder_source(tmp_path: Path) -> None:
    root = make_folder(tmp_path / "seq", n=3)
    source = open_depth_folder(root)
    assert source.format == "depth"
    assert len(source) == 3
    assert source.poses.shape == (3, 4, 4)
    np.testing.assert_allclose(source.timestamps_s, [0.0, 0.1, 0.2])
    frame = source.load_frame(1)
    assert frame.organized
    np.testing.assert_array_equal(frame.points[2, 3], [1.0, 0.0, 0.0])
    assert frame.colors is not None
    np.testing.assert_array_equal(frame.colors[0, 0], [30, 20, 10])  # RGB
    tasks = [pickle.loads(pickle.dumps(source.frame_task(i))) for i in range(len(source))]
    frames = SerialExecutor().map(compute_depth_frame, tasks)
    np.testing.assert_array_equal(frames[2].points, frame.points)
    with pytest.raises(IndexError):
        source.load_frame(3)


def test_depth_folder_without_colour(tmp_path: Path) -> None:
    source = open_depth_folder(make_folder(tmp_path / "seq", color=False))
    assert source.load_frame(0).colors is None


def test_depth_folder_count_mismatch(tmp_path: Path) -> None:
    root = make_folder(tmp_path / "seq", n=2, poses=3)
    with pytest.raises(ValueError, match="3 poses but") as info:
        open_depth_folder(root)
    assert str(root / "poses.txt") in str(info.value)
    (root / "poses.txt").write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n")
    (root / "rgb" / "0001.png").unlink()
    with pytest.raises(ValueError, match="1 colour images but") as info:
        open_depth_folder(root)
    assert str(root / "rgb") in str(info.value)


def test_depth_folder_missing_parts(tmp_path: Path) -> None:
    root = make_folder(tmp_path / "seq")
    (root / "poses.txt").unlink()
    with pytest.raises(ValueError, match="missing poses") as info:
        open_depth_folder(root)
    assert str(root / "poses.txt") in str(info.value)
    (root / "calibration.yaml").unlink()
    with pytest.raises(ValueError, match="missing calibration") as info:
        open_depth_folder(root)
    assert str(root / "calibration.yaml") in str(info.value)
    empty = tmp_path / "empty"
    write_calibration(empty, CAL)
    with pytest.raises(ValueError, match="missing image folder") as info:
        open_depth_folder(empty)
    assert str(empty / "depth") in str(info.value)
    with pytest.raises(ValueError, match="no such directory") as info:
        open_depth_folder(tmp_path / "absent")
    assert "absent" in str(info.value)


def test_depth_image_of_wrong_size(tmp_path: Path) -> None:
    root = make_folder(tmp_path / "seq", color=False)
    bad = write_depth(root / "depth" / "0001.png", np.ones((H + 1, W), dtype=np.uint16))
    source = open_depth_folder(root)
    with pytest.raises(ValueError, match="calibration says") as info:
        source.load_frame(1)
    assert str(bad) in str(info.value)
