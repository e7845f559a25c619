"""KITTI object format: labels, calibration, velodyne binaries and our boxes as labels."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.geometry.boxes import CAM_TO_KITTI, Box3D, from_kitti, kitti_corners, project_box_2d
from pipeline.io.formats.kitti import (
    KittiCalib,
    KittiLabel,
    calib_from_intrinsics,
    format_label_line,
    label_from_box,
    parse_label_line,
    read_calib_file,
    read_label_file,
    read_velodyne,
    write_calib_file,
    write_label_file,
    write_velodyne,
)

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
KITTI = REALDATA / "kitti_object" / "training"
FRAMES = [f"{i:06d}" for i in range(6)]
needs_kitti = pytest.mark.skipif(not (KITTI / "calib").is_dir(), reason="shared/realdata absent")

LINE = "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57"


def test_parse_and_format_a_label_line() -> None:
    label = parse_label_line(LINE)
    assert label == KittiLabel(
        type="Car", truncated=0.0, occluded=0, alpha=1.85, bbox=(387.63, 181.54, 423.81, 203.12),
        h=1.67, w=1.87, l=3.69, x=-16.53, y=2.39, z=58.49, ry=1.57,
    )  # fmt: skip
    assert format_label_line(label) == LINE
    scored = parse_label_line(LINE + " 0.8765")
    assert scored.score == 0.8765 and format_label_line(scored) == LINE + " 0.8765"
    dontcare = parse_label_line(
        "DontCare -1 -1 -10 5.00 229.89 214.12 367.61 -1 -1 -1 -1000 -1000 -1000 -10"
    )
    assert (dontcare.occluded, dontcare.truncated, dontcare.x) == (-1, -1.0, -1000.0)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("Car 0.00 0 1.85", "15 or 16 fields"),
        (LINE + " 0.5 7", "15 or 16 fields"),
        (LINE.replace(" 0 1.85", " 1.5 1.85"), "occluded"),
        (LINE.replace(" 0 1.85", " 7 1.85"), "occluded"),
        (LINE.replace("58.49", "far"), "far"),
        (LINE.replace("58.49", "nan"), "finite"),
    ],
)
def test_bad_label_line_names_the_line(line: str, message: str) -> None:
    with pytest.raises(ValueError, match=rf"labels\.txt line 3.*{message}|{message}.*line 3"):
        parse_label_line(line, where="labels.txt line 3")


def test_label_file_round_trip(tmp_path: Path) -> None:
    labels = [parse_label_line(LINE), parse_label_line(LINE.replace("Car", "Tree") + " 0.5")]
    path = write_label_file(tmp_path / "label_2" / "000000.txt", labels)
    assert read_label_file(path) == labels
    assert read_label_file(write_label_file(tmp_path / "empty.txt", [])) == []
    (tmp_path / "bad.txt").write_text(LINE + "\n\nCar 1 2\n")
    with pytest.raises(ValueError, match=r"bad\.txt line 3"):
        read_label_file(tmp_path / "bad.txt")


def test_calib_from_intrinsics_is_our_rectified_stereo_pair(tmp_path: Path) -> None:
    calib = calib_from_intrinsics(fx=500.0, fy=510.0, cx=320.0, cy=240.0, baseline_m=0.12)
    k = np.array([[500.0, 0, 320], [0, 510, 240], [0, 0, 1]])
    np.testing.assert_array_equal(calib.P2, np.hstack([k, np.zeros((3, 1))]))
    assert calib.P3[0, 3] == -500.0 * 0.12
    np.testing.assert_array_equal(calib.P0, calib.P2)
    np.testing.assert_array_equal(calib.P1, calib.P3)
    np.testing.assert_array_equal(calib.R0_rect, np.eye(3))
    np.testing.assert_array_equal(calib.Tr_velo_to_cam, np.hstack([CAM_TO_KITTI, np.zeros((3, 1))]))
    np.testing.assert_array_equal(calib.Tr_imu_to_velo[:, :3], np.eye(3))
    # A point 4 m ahead (our frame) is at rectified z = 4, disparity fx B / Z = 15 px.
    rect = calib.velo_to_rect([[4.0, 0.0, 0.0]])
    np.testing.assert_allclose(rect, [[0.0, 0.0, 4.0]])
    hom = np.append(rect[0], 1.0)
    u2, u3 = (calib.P2 @ hom)[0] / 4.0, (calib.P3 @ hom)[0] / 4.0
    assert u2 - u3 == pytest.approx(15.0)
    # The file round-trips exactly and lists the keys in KITTI's order.
    path = write_calib_file(tmp_path / "calib.txt", calib)
    assert read_calib_file(path) == calib
    keys = [line.split(":")[0] for line in path.read_text().splitlines()]
    assert keys == ["P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"]
    assert [len(line.split()) - 1 for line in path.read_text().splitlines()] == [12] * 4 + [
        9,
        12,
        12,
    ]
    with pytest.raises(ValueError, match="baseline_m"):
        calib_from_intrinsics(500.0, 500.0, 320.0, 240.0, 0.0)


def test_bad_calib_files_raise(tmp_path: Path) -> None:
    good = write_calib_file(tmp_path / "good.txt", calib_from_intrinsics(1, 1, 0, 0, 1)).read_text()
    (tmp_path / "missing.txt").write_text(good.replace("Tr_imu_to_velo", "Other"))
    with pytest.raises(ValueError, match="missing Tr_imu_to_velo"):
        read_calib_file(tmp_path / "missing.txt")
    lines = good.splitlines()
    lines[4] = "R0_rect: 1 0 0 0 1 0 0 0"
    (tmp_path / "short.txt").write_text("\n".join(lines))
    with pytest.raises(ValueError, match=r"short\.txt line 5: R0_rect needs 9 values, got 8"):
        read_calib_file(tmp_path / "short.txt")
    aliased = good.replace("R0_rect", "R_rect").replace("Tr_velo_to_cam", "Tr_velo_cam")
    (tmp_path / "alias.txt").write_text(aliased)
    assert read_calib_file(tmp_path / "alias.txt") == read_calib_file(tmp_path / "good.txt")
    with pytest.raises(ValueError, match=r"P2 must have shape \(3, 4\)"):
        KittiCalib(**{**calib_from_intrinsics(1, 1, 0, 0, 1).__dict__, "P2": np.eye(3)})


def test_velodyne_round_trip_and_errors(tmp_path: Path) -> None:
    pts = np.array([[1.5, -2.0, 0.25, 0.0], [10.0, 3.0, -1.0, 0.5]], dtype=np.float32)
    path = write_velodyne(tmp_path / "000000.bin", pts)
    assert path.read_bytes() == pts.astype("<f4").tobytes()
    np.testing.assert_array_equal(read_velodyne(path), pts)
    assert read_velodyne(write_velodyne(tmp_path / "none.bin", np.zeros((0, 4)))).shape == (0, 4)
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        write_velodyne(tmp_path / "x.bin", pts[:, :3])
    with pytest.raises(ValueError, match="finite"):
        write_velodyne(tmp_path / "x.bin", np.full((1, 4), np.nan))
    (tmp_path / "odd.bin").write_bytes(b"\0" * 20)
    with pytest.raises(ValueError, match="multiple of 16"):
        read_velodyne(tmp_path / "odd.bin")


# fx = fy = 100 px, principal point (50, 50), a 101 x 101 image: pixels 0..100.
CAL = calib_from_intrinsics(100.0, 100.0, 50.0, 50.0, 0.1)
WH = (101, 101)


def test_label_from_box_ahead() -> None:
    box = Box3D(10.0, 0.0, 0.0, 0.0, 2.0, 2.0, yaw=0.3)
    label = label_from_box(box, CAL, WH)
    assert label is not None and label.type == "Tree"
    assert (label.truncated, label.occluded, label.score) == (0.0, 0, None)
    # Bottom centre 1 m below the optical axis: KITTI (0, 1, 10); ry = -yaw - pi/2.
    assert (label.x, label.y, label.z) == pytest.approx((0.0, 1.0, 10.0))
    assert label.ry == pytest.approx(-0.3 - math.pi / 2)
    assert label.alpha == pytest.approx(label.ry)  # straight ahead: atan2(x, z) = 0
    np.testing.assert_allclose(from_kitti(label.kitti_box).as_array(), box.as_array(), atol=1e-12)
    flat = label_from_box(Box3D(10.0, 0.0, 0.0, 0.0, 2.0, 2.0), CAL, WH)  # 2 x 2 m face 10 m ahead
    assert flat is not None and flat.bbox == pytest.approx((40.0, 40.0, 60.0, 60.0))  # 20 x 20 px


def test_upright_label_has_no_heading() -> None:
    # A 0.4 m (x) by 0.3 m (y) trunk box 10 m ahead: ry = 0, l = dy = 0.3, w = dx = 0.4.
    box = Box3D(10.0, 0.0, 0.0, 0.4, 0.3, 2.0)
    label = label_from_box(box, CAL, WH, upright=True)
    assert label is not None
    assert (label.ry, label.l, label.w, label.h) == pytest.approx((0.0, 0.3, 0.4, 2.0))
    assert (label.x, label.y, label.z) == pytest.approx((0.0, 1.0, 10.0))
    general = label_from_box(box, CAL, WH)
    assert general is not None and general.ry == pytest.approx(-math.pi / 2)
    assert label.bbox == pytest.approx(general.bbox)  # the same box, written another way
    back = from_kitti(label.kitti_box)
    np.testing.assert_allclose(np.sort(back.corners(), axis=0), np.sort(box.corners(), axis=0))
    with pytest.raises(ValueError, match="yaw 0"):
        label_from_box(Box3D(10.0, 0.0, 0.0, 0.4, 0.3, 2.0, yaw=0.2), CAL, WH, upright=True)


def test_label_from_box_truncation_and_invisible_boxes() -> None:
    # Centre 5 m left: u spans -10..10 px, half of it left of the image.
    half_out = label_from_box(Box3D(10.0, 5.0, 0.0, 0.0, 2.0, 2.0), CAL, WH, type="Pine")
    assert half_out is not None and half_out.type == "Pine"
    assert half_out.bbox == pytest.approx((0.0, 40.0, 10.0, 60.0))
    assert half_out.truncated == pytest.approx(0.5)
    assert label_from_box(Box3D(-5.0, 0.0, 0.0, 1.0, 1.0, 1.0), CAL, WH) is None  # behind
    assert label_from_box(Box3D(10.0, 30.0, 0.0, 1.0, 1.0, 1.0), CAL, WH) is None  # off-image
    real_like = KittiCalib(**{**CAL.__dict__, "Tr_velo_to_cam": np.eye(3, 4)})
    with pytest.raises(ValueError, match="CAM_TO_KITTI"):
        label_from_box(Box3D(10.0, 0.0, 0.0, 1.0, 1.0, 1.0), real_like, WH)


@pytest.mark.realdata
@needs_kitti
@pytest.mark.parametrize("frame", FRAMES)
def test_real_kitti_label_and_calib_files_round_trip(frame: str, tmp_path: Path) -> None:
    source = KITTI / "label_2" / f"{frame}.txt"
    labels = read_label_file(source)
    for line, label in zip(source.read_text().splitlines(), labels, strict=True):
        fields = line.split()
        printed = [label.truncated, label.occluded, label.alpha, *label.bbox, label.h, label.w]
        printed += [label.l, label.x, label.y, label.z, label.ry]
        assert [label.type, *printed] == [fields[0], *(float(v) for v in fields[1:])]
        if label.type != "DontCare":  # DontCare's "-1" is written "-1.00": same values
            assert format_label_line(label) == line
    written = write_label_file(tmp_path / "label.txt", labels)
    assert read_label_file(written) == labels
    calib_source = KITTI / "calib" / f"{frame}.txt"
    calib = read_calib_file(calib_source)
    copy = write_calib_file(tmp_path / "calib.txt", calib)
    assert read_calib_file(copy) == calib
    assert copy.read_text().strip() == calib_source.read_text().strip()  # same %.12e text


@pytest.mark.realdata
@needs_kitti
@pytest.mark.parametrize("frame", FRAMES)
def test_real_kitti_velodyne_round_trips_and_lies_ahead(frame: str, tmp_path: Path) -> None:
    source = KITTI / "velodyne" / f"{frame}.bin"
    pts = read_velodyne(source)
    assert pts.dtype == np.float32 and pts.shape[1] == 4 and len(pts) > 100_000
    assert write_velodyne(tmp_path / "v.bin", pts).read_bytes() == source.read_bytes()
    calib = read_calib_file(KITTI / "calib" / f"{frame}.txt")
    # KITTI's lidar axes are our camera axes: the rotation is (nearly) CAM_TO_KITTI.
    np.testing.assert_allclose(calib.Tr_velo_to_cam[:, :3], CAM_TO_KITTI, atol=0.02)
    z = calib.velo_to_rect(pts[:, :3])[:, 2]
    ahead, behind = pts[:, 0] > 1.0, pts[:, 0] < -1.0
    assert np.mean(z[ahead] > 0) > 0.999 and np.mean(z[behind] < 0) > 0.999
    # The scan is 360 deg: about half of it is in front of the camera (measured 0.46..0.53).
    assert 0.4 < np.mean(z > 0) < 0.6


@pytest.mark.realdata
@needs_kitti
def test_real_kitti_3d_boxes_project_onto_their_2d_boxes() -> None:
    errors: dict[str, float] = {}
    for frame in FRAMES:
        calib = read_calib_file(KITTI / "calib" / f"{frame}.txt")
        image = cv2.imread(str(KITTI / "image_2" / f"{frame}.png"))
        assert image is not None
        height, width = image.shape[:2]
        for i, label in enumerate(read_label_file(KITTI / "label_2" / f"{frame}.txt")):
            if label.type == "DontCare" or label.truncated != 0 or label.occluded > 1:
                continue
            projected = project_box_2d(kitti_corners(label.kitti_box), calib.P2, (width, height))
            assert projected is not None
            diff = np.subtract(projected, label.bbox)  # x1 y1 x2 y2
            # The 3-D box encloses the object, so its projection encloses the 2-D box ...
            assert diff[0] <= 3 and diff[1] <= 3 and diff[2] >= -3 and diff[3] >= -3
            errors[f"{frame}/{i} {label.type}"] = float(np.abs(diff).max())
    assert len(errors) == 9
    # ... and is tight for rigid objects (measured max 2.05 px, the Misc object in 000002).
    # Pedestrians' arms and legs do not fill their box's sides (measured 9.56 px in 000000).
    rigid = {k: v for k, v in errors.items() if "Pedestrian" not in k}
    assert max(rigid.values()) <= 3.0, rigid
    assert max(errors.values()) <= 10.0, errors
