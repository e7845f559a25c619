"""Ingest limits from the headers of every format, before any point is read (issue 15, item 7)."""

from __future__ import annotations

from pathlib import Path

import cv2
import laspy
import numpy as np
import open3d as o3d
import pytest

from pipeline.geometry.transforms import pose_matrix
from pipeline.ingest.headers import (
    check_image_frames,
    check_point_files,
    image_pixel_count,
    las_point_count,
    pcd_point_count,
    ply_point_count,
)
from pipeline.ingest.limits import IngestLimits
from pipeline.ingest.run import ingest_source
from pipeline.io.formats.pointfiles import PointFileFolderSource
from pipeline.io.formats.rosbag import RosbagSource
from pipeline.io.sequence.folder import write_poses
from tests.test_io_rosbag import _simple_bag

HUGE = 10**12


def _lying_ply(path: Path, vertices: int) -> Path:
    """A PLY header claiming ``vertices`` float vertices, followed by 12 bytes of data."""
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment made by a test\n"
        f"element vertex {vertices}\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n"
    )
    path.write_bytes(header.encode() + b"\0" * 12)
    return path


def _lying_pcd(path: Path, points: int) -> Path:
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        f"WIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA binary\n"
    )
    path.write_bytes(header.encode() + b"\0" * 12)
    return path


def _las(path: Path, n: int) -> Path:
    las = laspy.LasData(laspy.LasHeader(point_format=0, version="1.2"))
    las.header.scales = np.array([1e-3, 1e-3, 1e-3])
    las.header.offsets = np.zeros(3)
    las.x, las.y, las.z = np.arange(n), np.zeros(n), np.ones(n)
    las.write(str(path))
    return path


def test_header_counts_of_each_format(tmp_path: Path) -> None:
    assert ply_point_count(_lying_ply(tmp_path / "a.ply", HUGE)) == HUGE
    assert pcd_point_count(_lying_pcd(tmp_path / "a.pcd", HUGE)) == HUGE
    assert las_point_count(_las(tmp_path / "a.las", 7)) == 7
    real = o3d.geometry.PointCloud()
    real.points = o3d.utility.Vector3dVector(np.zeros((5, 3)))
    assert o3d.io.write_point_cloud(str(tmp_path / "r.ply"), real)
    assert o3d.io.write_point_cloud(str(tmp_path / "r.pcd"), real)
    assert ply_point_count(tmp_path / "r.ply") == 5
    assert pcd_point_count(tmp_path / "r.pcd") == 5
    depth = np.zeros((48, 64), dtype=np.uint16)
    assert cv2.imwrite(str(tmp_path / "d.png"), depth)
    assert image_pixel_count(tmp_path / "d.png") == 64 * 48


def test_malformed_headers_name_the_file(tmp_path: Path) -> None:
    (tmp_path / "x.ply").write_bytes(b"not a ply\n")
    with pytest.raises(ValueError, match=r"x\.ply: not a PLY file"):
        ply_point_count(tmp_path / "x.ply")
    (tmp_path / "y.ply").write_bytes(b"ply\nformat ascii 1.0\n" + b"comment x\n" * 10_000)
    with pytest.raises(ValueError, match=r"y\.ply: no complete header"):
        ply_point_count(tmp_path / "y.ply")
    (tmp_path / "z.pcd").write_bytes(b"VERSION 0.7\nPOINTS many\nDATA ascii\n")
    with pytest.raises(ValueError, match=r"z\.pcd: header POINTS is not an integer"):
        pcd_point_count(tmp_path / "z.pcd")
    (tmp_path / "w.las").write_bytes(b"LASF" + b"\0" * 10)
    with pytest.raises(ValueError, match=r"w\.las: not a readable LAS/LAZ file"):
        las_point_count(tmp_path / "w.las")
    (tmp_path / "i.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(ValueError, match=r"i\.png: unreadable image header"):
        image_pixel_count(tmp_path / "i.png")


def test_point_files_over_the_limits_are_refused_from_headers(tmp_path: Path) -> None:
    files = [_las(tmp_path / f"{i}.las", 10) for i in range(3)]
    assert check_point_files(tmp_path, files, IngestLimits(max_points_per_frame=10)) == 3 * 10 * 15
    with pytest.raises(ValueError, match=r"0\.las: 10 points in one frame; at most 9"):
        check_point_files(tmp_path, files, IngestLimits(max_points_per_frame=9))
    with pytest.raises(ValueError, match="ARBORIST_MAX_RECORDING_BYTES"):
        check_point_files(tmp_path, files, IngestLimits(max_recording_bytes=2 * 10 * 15))


def test_image_frames_count_one_point_per_pixel(tmp_path: Path) -> None:
    paths = []
    for i in range(2):
        paths.append(tmp_path / f"{i}.png")
        assert cv2.imwrite(str(paths[-1]), np.zeros((48, 64), dtype=np.uint16))
    assert check_image_frames(tmp_path, paths, IngestLimits(), with_colors=False) == 2 * 3072 * 12
    with pytest.raises(ValueError, match=r"0\.png: 3072 points in one frame"):
        check_image_frames(
            tmp_path, paths, IngestLimits(max_points_per_frame=3071), with_colors=False
        )


def test_ingest_of_a_lying_ply_is_refused_before_reading(tmp_path: Path) -> None:
    """A 200-byte PLY claiming 10^12 vertices: refused from the header, nothing allocated."""
    src = tmp_path / "walk"
    src.mkdir()
    for i in range(2):
        _lying_ply(src / f"{i:06d}.ply", HUGE if i == 1 else 1)
    times = np.array([0.0, 0.1])
    write_poses(
        src / "poses.txt", times, pose_matrix(np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))
    )
    source = PointFileFolderSource(src)
    target = tmp_path / "store"
    with pytest.raises(ValueError, match=r"000001\.ply: 1000000000000 points in one frame"):
        ingest_source(source, target, limits=IngestLimits())
    assert not target.exists()


def test_rosbag_clouds_over_the_limit_are_refused_before_decoding(tmp_path: Path) -> None:
    source = RosbagSource(_simple_bag(tmp_path / "b.bag", ros1=True))  # 2 x 3 organized clouds
    source.check_limits(IngestLimits(max_points_per_frame=6))
    with pytest.raises(ValueError, match=r"topic /points, message 0: 6 points in one frame"):
        source.check_limits(IngestLimits(max_points_per_frame=5))
    with pytest.raises(ValueError, match="ARBORIST_MAX_RECORDING_BYTES"):
        source.check_limits(IngestLimits(max_recording_bytes=6 * 15))
    target = tmp_path / "store"
    with pytest.raises(ValueError, match="6 points in one frame"):
        ingest_source(source, target, limits=IngestLimits(max_points_per_frame=5))
    assert not target.exists()
