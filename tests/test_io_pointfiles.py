"""Per-frame point files (.ply/.pcd/.las/.laz), fused PLY maps and the point-file folder source."""

from __future__ import annotations

import shutil
from pathlib import Path

import laspy
import numpy as np
import numpy.typing as npt
import open3d as o3d
import pytest

from pipeline.geometry.transforms import pose_matrix
from pipeline.io.formats.pointfiles import (
    PointFileFolderSource,
    natural_key,
    read_map_ply,
    read_point_file,
)
from pipeline.io.sequence.folder import write_poses

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
PINE_PLOT = REALDATA / "forest" / "pine_plot.laz"


def _points(n: int = 6, seed: int = 0) -> npt.NDArray[np.float32]:
    return np.random.default_rng(seed).uniform(-5, 5, (n, 3)).astype(np.float32)


def _colors(n: int = 6, seed: int = 1) -> npt.NDArray[np.uint8]:
    return np.random.default_rng(seed).integers(0, 256, (n, 3)).astype(np.uint8)


def _write_o3d(
    path: Path, points: npt.NDArray[np.float32], colors: npt.NDArray[np.uint8] | None = None
) -> Path:
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points.astype(np.float64))
    if colors is not None:
        cloud.colors = o3d.utility.Vector3dVector(colors.astype(np.float64) / 255.0)
    assert o3d.io.write_point_cloud(str(path), cloud)
    return path


def _write_las(
    path: Path, points: npt.NDArray[np.float32], rgb16: npt.NDArray[np.uint16] | None = None
) -> Path:
    las = laspy.LasData(laspy.LasHeader(point_format=0 if rgb16 is None else 2, version="1.2"))
    las.header.scales = np.array([1e-4, 1e-4, 1e-4])
    las.header.offsets = np.zeros(3)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    if rgb16 is not None:
        las.red, las.green, las.blue = rgb16[:, 0], rgb16[:, 1], rgb16[:, 2]
    las.write(str(path))
    return path


def _poses(n: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    times = 0.1 * np.arange(n, dtype=np.float64) + 5.0
    yaw = np.linspace(0.0, 1.0, n)
    quats = np.column_stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)])
    trans = np.column_stack([np.arange(n, dtype=np.float64), np.ones(n), np.zeros(n)])
    return times, pose_matrix(trans, quats)


# --------------------------------------------------------------------------------------------
# read_point_file
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", [".ply", ".pcd"])
def test_open3d_files_round_trip_points_and_colors(tmp_path: Path, ext: str) -> None:
    pts, cols = _points(), _colors()
    frame = read_point_file(_write_o3d(tmp_path / f"f{ext}", pts, cols))
    assert frame.points.dtype == np.float32 and frame.points.shape == (6, 3)
    np.testing.assert_array_equal(frame.points, pts)
    assert frame.colors is not None
    np.testing.assert_array_equal(frame.colors, cols)


def test_ply_without_colors_keeps_nan(tmp_path: Path) -> None:
    pts = _points()
    pts[2] = np.nan
    frame = read_point_file(_write_o3d(tmp_path / "F.PLY", pts))
    assert frame.colors is None
    assert np.isnan(frame.points[2]).all()
    np.testing.assert_array_equal(frame.points[[0, 1, 3]], pts[[0, 1, 3]])


@pytest.mark.parametrize("ext", [".las", ".laz"])
def test_las_scaled_coordinates_and_16bit_colors(tmp_path: Path, ext: str) -> None:
    pts = np.round(_points().astype(np.float64), 4)
    rgb8 = _colors()
    rgb16 = (rgb8.astype(np.uint16) * 257).astype(np.uint16)
    frame = read_point_file(_write_las(tmp_path / f"f{ext}", pts.astype(np.float32), rgb16))
    assert frame.points.dtype == np.float32
    np.testing.assert_allclose(frame.points, pts, atol=1e-6)
    assert frame.colors is not None
    np.testing.assert_array_equal(frame.colors, rgb8)


def test_las_8bit_values_in_16bit_fields_and_no_colors(tmp_path: Path) -> None:
    pts, rgb8 = _points(), _colors()
    frame = read_point_file(_write_las(tmp_path / "a.las", pts, rgb8.astype(np.uint16)))
    assert frame.colors is not None
    np.testing.assert_array_equal(frame.colors, rgb8)
    assert read_point_file(_write_las(tmp_path / "b.laz", pts)).colors is None


def _garbage(path: Path) -> Path:
    path.write_bytes(b"this is not a point cloud\n" * 4)
    return path


@pytest.mark.parametrize("name", ["bad.ply", "bad.pcd", "bad.las", "bad.laz"])
def test_broken_files_name_the_file(tmp_path: Path, name: str) -> None:
    path = _garbage(tmp_path / name)
    with pytest.raises(ValueError, match=str(path)):
        read_point_file(path)


def test_truncated_laz_names_the_file(tmp_path: Path) -> None:
    good = _write_las(tmp_path / "good.laz", _points(500), None)
    bad = tmp_path / "cut.laz"
    data = good.read_bytes()
    bad.write_bytes(data[: len(data) - 200])
    with pytest.raises(ValueError, match=str(bad)):
        read_point_file(bad)


def test_missing_empty_and_unknown_extension(tmp_path: Path) -> None:
    missing = tmp_path / "missing.ply"
    with pytest.raises(ValueError, match=f"{missing}: missing point file"):
        read_point_file(missing)
    empty = tmp_path / "empty.ply"
    empty.write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n"
    )
    with pytest.raises(ValueError, match=f"{empty}: no points"):
        read_point_file(empty)
    unknown = tmp_path / "cloud.xyz"
    unknown.write_text("1 2 3\n")
    with pytest.raises(ValueError, match=f"{unknown}: unknown point file extension"):
        read_point_file(unknown)


# --------------------------------------------------------------------------------------------
# read_map_ply
# --------------------------------------------------------------------------------------------


def test_map_ply_and_paper_map_obj(tmp_path: Path) -> None:
    pts, cols = _points(20), _colors(20)
    ply = _write_o3d(tmp_path / "map.ply", pts, cols)
    obj = tmp_path / "map.obj"
    shutil.copyfile(ply, obj)
    for path in (ply, obj):
        points, colors = read_map_ply(path)
        assert points.dtype == np.float32 and colors is not None and colors.dtype == np.uint8
        np.testing.assert_array_equal(points, pts)
        np.testing.assert_array_equal(colors, cols)
    plain = _write_o3d(tmp_path / "plain.ply", pts)
    assert read_map_ply(plain)[1] is None


def test_map_that_is_not_ply(tmp_path: Path) -> None:
    obj = tmp_path / "map.obj"
    obj.write_text("v 1 2 3\nv 4 5 6\n")
    with pytest.raises(ValueError, match=f"{obj}: not a PLY file"):
        read_map_ply(obj)
    broken = tmp_path / "map.ply"
    broken.write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(ValueError, match=str(broken)):
        read_map_ply(broken)
    with pytest.raises(ValueError, match="missing map file"):
        read_map_ply(tmp_path / "nope.ply")


# --------------------------------------------------------------------------------------------
# PointFileFolderSource
# --------------------------------------------------------------------------------------------


def test_natural_key_orders_numbers_by_value() -> None:
    names = ["f10.ply", "f2.ply", "F1.ply", "f1b.ply"]
    assert sorted(names, key=natural_key) == ["F1.ply", "f1b.ply", "f2.ply", "f10.ply"]


def test_folder_source_natural_order_and_poses(tmp_path: Path) -> None:
    times, poses = _poses(3)
    write_poses(tmp_path / "poses.txt", times, poses)
    clouds = {name: _points(4 + i, seed=i) for i, name in enumerate(["c_1", "c_2", "c_10"])}
    for name, pts in clouds.items():
        _write_o3d(tmp_path / f"{name}.pcd", pts)
    _write_o3d(tmp_path / "map.ply", _points(3))  # a fused map is not a frame
    (tmp_path / "notes.txt").write_text("ignored")
    src = PointFileFolderSource(tmp_path)
    assert len(src) == 3 and src.format == "pointfiles" and src.calibration is None
    assert [p.name for p in src.frame_paths] == ["c_1.pcd", "c_2.pcd", "c_10.pcd"]
    np.testing.assert_array_equal(src.timestamps_s, times)
    np.testing.assert_allclose(src.poses, poses, atol=1e-12)
    for i, pts in enumerate(clouds.values()):
        np.testing.assert_array_equal(src.load_frame(i).points, pts)
    with pytest.raises(IndexError):
        src.load_frame(3)


def test_folder_source_custom_poses_path_and_las(tmp_path: Path) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(2):
        _write_las(frames / f"{i}.laz", _points(seed=i))
    times, poses = _poses(2)
    write_poses(tmp_path / "traj.txt", times, poses)
    src = PointFileFolderSource(frames, poses_path=tmp_path / "traj.txt")
    assert len(src) == 2
    np.testing.assert_allclose(src.load_frame(1).points, _points(seed=1), atol=1e-4)


def test_folder_source_errors_name_the_files(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere"
    with pytest.raises(ValueError, match=f"{missing}: not a point-file folder"):
        PointFileFolderSource(missing)
    with pytest.raises(ValueError, match=f"{tmp_path}: no point files"):
        PointFileFolderSource(tmp_path)
    _write_o3d(tmp_path / "a.ply", _points())
    _write_o3d(tmp_path / "b.pcd", _points())
    with pytest.raises(ValueError, match=f"{tmp_path}: .*same extension.*\\.pcd, \\.ply"):
        PointFileFolderSource(tmp_path)
    (tmp_path / "b.pcd").unlink()
    with pytest.raises(ValueError, match=f"{tmp_path / 'poses.txt'}: missing poses file"):
        PointFileFolderSource(tmp_path)
    times, poses = _poses(2)
    write_poses(tmp_path / "poses.txt", times, poses)
    with pytest.raises(ValueError, match="1 point files") as info:
        PointFileFolderSource(tmp_path)
    assert str(tmp_path) in str(info.value) and str(tmp_path / "poses.txt") in str(info.value)
    assert "2 poses" in str(info.value)


@pytest.mark.realdata
@pytest.mark.skipif(not PINE_PLOT.is_file(), reason="shared/realdata not present")
def test_real_pine_plot_laz() -> None:
    frame = read_point_file(PINE_PLOT)
    assert frame.points.shape == (114_024, 3) and frame.points.dtype == np.float32
    assert np.isfinite(frame.points).all()
    assert frame.colors is None
    lo, hi = frame.points.min(axis=0), frame.points.max(axis=0)
    assert np.all(hi - lo > 1.0) and np.all(hi - lo < 100.0)
