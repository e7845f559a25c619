"""Pose file readers: TUM and KITTI odometry into our conventions (x fwd, y left, z up)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.geometry.transforms import check_transform
from pipeline.io.formats.poses import (
    detect_pose_format,
    read_folder_poses,
    read_kitti_odometry,
    read_poses_any,
    read_tum,
)

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
TRAJ = REALDATA / "trajectories"
KITTI02 = REALDATA / "kitti_odometry_02"
needs_realdata = pytest.mark.skipif(not TRAJ.is_dir(), reason="shared/realdata not present")

KITTI_IDENTITY = "1 0 0 0 0 1 0 0 0 0 1 0\n"
# Optical camera 1 m ahead (optical z) of the first one, same orientation.
KITTI_FORWARD = "1 0 0 0 0 1 0 0 0 0 1 1\n"


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# --- TUM ---------------------------------------------------------------------------------------


def test_tum_camera_convention_is_returned_as_is(tmp_path: Path) -> None:
    path = write(
        tmp_path / "p.txt", "# t tx ty tz qx qy qz qw\n0.0 1 2 3 0 0 0 1\n\n0.5 4 5 6 0 0 0 2\n"
    )
    times, poses = read_tum(path, convention="camera")
    np.testing.assert_array_equal(times, [0.0, 0.5])
    assert poses.shape == (2, 4, 4)
    assert poses.dtype == np.float64
    np.testing.assert_allclose(poses[1], [[1, 0, 0, 4], [0, 1, 0, 5], [0, 0, 1, 6], [0, 0, 0, 1]])


def test_tum_optical_converts_camera_axes_only(tmp_path: Path) -> None:
    # Identity quaternion: the optical axes equal the world axes, so the camera looks along
    # world +z and its "down" is world +y.
    path = write(tmp_path / "gt.txt", "1.0 1 2 3 0 0 0 1\n")
    _, poses = read_tum(path, convention="optical")
    r = poses[0, :3, :3]
    np.testing.assert_allclose(r[:, 0], [0, 0, 1], atol=1e-12)  # our forward = optical z
    np.testing.assert_allclose(r[:, 1], [-1, 0, 0], atol=1e-12)  # our left = -optical x
    np.testing.assert_allclose(r[:, 2], [0, -1, 0], atol=1e-12)  # our up = -optical y
    np.testing.assert_allclose(poses[0, :3, 3], [1, 2, 3])  # world untouched
    check_transform(poses[0])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty"),
        ("# only a comment\n", "empty"),
        ("0 1 2 3 0 0 0 1\n1 1 2 3 0 0 1\n", "line 2: expected 8"),
        ("0 1 2 nan 0 0 0 1\n", "line 1: NaN or infinite"),
        ("0 1 2 inf 0 0 0 1\n", "line 1: NaN or infinite"),
        ("0 1 2 x 0 0 0 1\n", "line 1: not a number"),
        ("0 1 2 3 0 0 0 0\n", "line 1: quaternion has zero norm"),
        ("1 1 2 3 0 0 0 1\n0.5 1 2 3 0 0 0 1\n", "line 2: timestamp"),
        ("1 1 2 3 0 0 0 1\n1 1 2 3 0 0 0 1\n", "on_duplicate='drop'"),
    ],
)
def test_tum_malformed_names_file(tmp_path: Path, text: str, match: str) -> None:
    path = write(tmp_path / "bad_poses.txt", text)
    with pytest.raises(ValueError, match=match) as info:
        read_tum(path, convention="camera")
    assert str(path) in str(info.value)


def test_tum_missing_file_and_bad_convention(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="missing") as info:
        read_tum(tmp_path / "nope.txt", convention="camera")
    assert "nope.txt" in str(info.value)
    path = write(tmp_path / "p.txt", "0 0 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match="convention") as info:
        read_tum(path, convention="kinect")  # type: ignore[arg-type]
    assert str(path) in str(info.value)


def test_tum_drop_duplicates_keeps_first(tmp_path: Path) -> None:
    path = write(tmp_path / "p.txt", "0 1 0 0 0 0 0 1\n0 2 0 0 0 0 0 1\n1 3 0 0 0 0 0 1\n")
    times, poses = read_tum(path, convention="camera", on_duplicate="drop")
    np.testing.assert_array_equal(times, [0, 1])
    np.testing.assert_array_equal(poses[:, 0, 3], [1, 3])
    bad = write(tmp_path / "dec.txt", "1 0 0 0 0 0 0 1\n0 0 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match="line 2"):
        read_tum(bad, convention="camera", on_duplicate="drop")


# --- KITTI -------------------------------------------------------------------------------------


def test_kitti_conversion_and_rate(tmp_path: Path) -> None:
    path = write(tmp_path / "00.txt", KITTI_IDENTITY + KITTI_FORWARD)
    times, poses = read_kitti_odometry(path, rate_hz=5.0)
    np.testing.assert_allclose(times, [0.0, 0.2])
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(poses[1, :3, 3], [1, 0, 0], atol=1e-12)  # optical z -> our x


def test_kitti_times_file(tmp_path: Path) -> None:
    path = write(tmp_path / "00.txt", KITTI_IDENTITY + KITTI_FORWARD)
    times_path = write(tmp_path / "times.txt", "0.0\n0.1037\n")
    times, _ = read_kitti_odometry(path, times_path=times_path)
    np.testing.assert_allclose(times, [0.0, 0.1037])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty"),
        (KITTI_IDENTITY + "1 0 0 0 0 1 0 0 0 0 1\n", "line 2: expected 12"),
        ("1 0 0 0 0 1 0 nan 0 0 1 0\n", "line 1: NaN or infinite"),
        ("2 0 0 0 0 1 0 0 0 0 1 0\n", "line 1: not a rotation"),
        ("-1 0 0 0 0 1 0 0 0 0 1 0\n", "line 1: not a rotation"),  # reflection
    ],
)
def test_kitti_malformed_names_file(tmp_path: Path, text: str, match: str) -> None:
    path = write(tmp_path / "bad_kitti.txt", text)
    with pytest.raises(ValueError, match=match) as info:
        read_kitti_odometry(path)
    assert str(path) in str(info.value)


def test_kitti_times_problems(tmp_path: Path) -> None:
    path = write(tmp_path / "00.txt", KITTI_IDENTITY + KITTI_FORWARD)
    short = write(tmp_path / "short_times.txt", "0.0\n")
    with pytest.raises(ValueError, match="1 timestamps but") as info:
        read_kitti_odometry(path, times_path=short)
    assert str(short) in str(info.value)
    backwards = write(tmp_path / "back_times.txt", "0.5\n0.1\n")
    with pytest.raises(ValueError, match="line 2: timestamp") as info:
        read_kitti_odometry(path, times_path=backwards)
    assert str(backwards) in str(info.value)
    with pytest.raises(ValueError, match="rate_hz") as info:
        read_kitti_odometry(path, rate_hz=0.0)
    assert str(path) in str(info.value)


def test_kitti_rounded_rotation_is_reorthonormalised(tmp_path: Path) -> None:
    path = write(tmp_path / "00.txt", "1.0000003 0 0 0 0 0.9999998 0 0 0 0 1 0\n")
    _, poses = read_kitti_odometry(path)
    check_transform(poses[0], atol=1e-12)


# --- detection ---------------------------------------------------------------------------------


def test_detect_and_read_any(tmp_path: Path) -> None:
    tum = write(tmp_path / "tum.txt", "# c\n\n0 0 0 0 0 0 0 1\n")
    kitti = write(tmp_path / "kitti.txt", KITTI_IDENTITY)
    assert detect_pose_format(tum) == "tum"
    assert detect_pose_format(kitti) == "kitti"
    assert read_poses_any(tum, tum_convention="camera")[1].shape == (1, 4, 4)
    assert read_poses_any(kitti, tum_convention="camera", rate_hz=2.0)[0].tolist() == [0.0]
    with pytest.raises(ValueError, match="own timestamps") as info:
        read_poses_any(tum, tum_convention="camera", times_path=kitti)
    assert str(tum) in str(info.value)
    odd = write(tmp_path / "odd.txt", "# c\n1 2 3\n")
    with pytest.raises(ValueError, match="line 2: 3 values") as info:
        detect_pose_format(odd)
    assert str(odd) in str(info.value)
    empty = write(tmp_path / "empty.txt", "\n# nothing\n")
    with pytest.raises(ValueError, match="empty") as info:
        detect_pose_format(empty)
    assert str(empty) in str(info.value)


def test_read_folder_poses_uses_times_for_kitti(tmp_path: Path) -> None:
    write(tmp_path / "poses.txt", KITTI_IDENTITY + KITTI_FORWARD)
    write(tmp_path / "times.txt", "0\n0.25\n")
    times, _ = read_folder_poses(tmp_path, tum_convention="camera")
    np.testing.assert_allclose(times, [0, 0.25])


# --- real files --------------------------------------------------------------------------------


@pytest.mark.realdata
@needs_realdata
def test_kitti_00_real() -> None:
    times, poses = read_kitti_odometry(
        TRAJ / "KITTI_00_gt.txt", times_path=TRAJ / "KITTI_00_gt_times.txt"
    )
    assert poses.shape == (4541, 4, 4)
    assert times.shape == (4541,)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-6)
    steps = np.diff(poses[:, :3, 3], axis=0)
    length_m = np.linalg.norm(steps, axis=1).sum()
    assert 3600 < length_m < 3800
    # The car drives forward: each step, seen in the camera frame, is mostly along our +x.
    local = np.einsum("nji,nj->ni", poses[:-1, :3, :3], steps)
    moving = np.linalg.norm(local, axis=1) > 0.1
    forward = local[moving, 0] / np.linalg.norm(local[moving], axis=1)
    assert np.median(forward) > 0.99
    # The first metres go along world +x; the trajectory is nearly planar with z up.
    assert poses[20, 0, 3] > 10 * abs(poses[20, 1, 3])
    xy_extent = np.ptp(poses[:, :2, 3], axis=0).min()
    z_extent = np.ptp(poses[:, 2, 3])
    assert z_extent < 0.01 * length_m
    assert z_extent < 0.1 * xy_extent
    assert np.median(poses[:, 2, 2]) > 0.99  # camera up stays world up


@pytest.mark.realdata
@needs_realdata
def test_kitti_02_real() -> None:
    times, poses = read_poses_any(
        KITTI02 / "poses.txt", tum_convention="camera", times_path=KITTI02 / "times.txt"
    )
    assert poses.shape == (10, 4, 4)
    assert np.all(np.diff(times) > 0)
    assert poses[-1, 0, 3] > 10  # ~13.6 m forward over ten frames
    assert abs(poses[-1, 1, 3]) < 1 and abs(poses[-1, 2, 3]) < 1


@pytest.mark.realdata
@needs_realdata
@pytest.mark.parametrize("name", ["fr2_desk_groundtruth.txt", "freiburg1_xyz-groundtruth.txt"])
def test_tum_real(name: str) -> None:
    path = TRAJ / name
    assert detect_pose_format(path) == "tum"
    times, poses = read_tum(path, convention="optical", on_duplicate="drop")
    assert len(times) > 2000
    assert np.all(np.diff(times) > 0)
    # A hand-held Kinect in a z-up mocap world: height ~1.5 m, our camera z axis points up.
    assert 1.0 < np.median(poses[:, 2, 3]) < 2.0
    assert np.median(poses[:, 2, 2]) > 0.5
    for pose in poses[:: len(poses) // 5]:
        check_transform(pose)


@pytest.mark.realdata
@pytest.mark.skipif(not TRAJ.is_dir(), reason="shared/realdata not present")
def test_tum_real_duplicate_timestamp_is_reported() -> None:
    path = TRAJ / "fr2_desk_groundtruth.txt"
    with pytest.raises(ValueError, match=r"line \d+: timestamp") as info:
        read_tum(path, convention="optical")
    assert str(path) in str(info.value)
