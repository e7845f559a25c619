"""Sequence folder format: pose helpers, round trips and validation errors."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.io.sequence.folder import (
    Calibration,
    Frame,
    TreeRecord,
    frame_path,
    matrix_to_quat_xyzw,
    quat_xyzw_to_matrix,
    read_poses,
    read_sequence_folder,
    read_trees_csv,
    write_calibration,
    write_frame,
    write_poses,
    write_trees_csv,
)

CALIB = Calibration(
    fx_px=528.0,
    fy_px=528.0,
    cx_px=633.0,
    cy_px=373.0,
    image_width_px=8,
    image_height_px=6,
    baseline_m=0.12,
)


# ---------------------------------------------------------------- quaternions


def test_quaternion_known_rotation_and_round_trip():
    s = math.sqrt(0.5)
    rot = quat_xyzw_to_matrix([0.0, 0.0, s, s])  # +90 degrees about z
    assert np.allclose(rot, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    assert np.allclose(quat_xyzw_to_matrix([0, 0, 0, 2.0]), np.eye(3))  # normalised
    rots = Rotation.random(50, random_state=0).as_matrix()
    quats = matrix_to_quat_xyzw(rots)
    assert np.all(quats[:, 3] >= 0)
    assert np.allclose(np.linalg.norm(quats, axis=1), 1.0)
    assert np.allclose(quat_xyzw_to_matrix(quats), rots, atol=1e-12)
    assert np.allclose(Rotation.from_quat(quats).as_matrix(), rots)  # Hamilton, scalar last


def test_quaternion_helpers_reject_bad_input():
    with pytest.raises(ValueError, match="zero norm"):
        quat_xyzw_to_matrix([0, 0, 0, 0])
    with pytest.raises(ValueError, match="proper rotation"):
        matrix_to_quat_xyzw(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="shape"):
        quat_xyzw_to_matrix([1.0, 0.0, 0.0])


# ---------------------------------------------------------------- round trips


def _poses(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 10, (n, 3))
    return np.arange(n) / 60.0 + 1e9, poses


def test_poses_and_trees_round_trip(tmp_path: Path):
    times, poses = _poses(20)
    write_poses(tmp_path / "poses.txt", times, poses)
    times2, poses2 = read_poses(tmp_path / "poses.txt")
    assert np.array_equal(times2, times)
    assert np.allclose(poses2, poses, atol=1e-12)
    trees = [
        TreeRecord(i, 1.5 * i, -0.1 * i, 0.05 + 0.01 * i, 10.0 + i, 0.5 * i, 33.3 * i)
        for i in range(5)
    ]
    write_trees_csv(tmp_path / "trees.csv", trees)
    assert read_trees_csv(tmp_path / "trees.csv") == tuple(trees)
    assert (tmp_path / "trees.csv").read_text().splitlines()[0] == (
        "tree_id,x,y,dbh_m,height_m,lean_deg,lean_azimuth_deg"
    )


def _make_folder(root: Path, n: int = 3, *, organized: bool = True) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    write_calibration(root, CALIB)
    times, poses = _poses(n)
    write_poses(root / "poses.txt", times, poses)
    for i in range(n):
        shape = (6, 8, 3) if organized else (10, 3)
        pts = np.full(shape, float(i), np.float32)
        write_frame(frame_path(root, i), Frame(points=pts, colors=np.zeros(shape, np.uint8)))
    return root


def test_minimal_folder_reads_and_ignores_extra_files(tmp_path: Path):
    root = _make_folder(tmp_path / "seq")
    (root / "notes.md").write_text("hello")
    (root / "left").mkdir()
    (root / "pointcloud" / ".DS_Store").write_text("junk")
    seq = read_sequence_folder(root)
    assert len(seq) == 3 and seq.calibration == CALIB
    assert seq.ground_truth is None and seq.metadata is None
    assert seq.poses.shape == (3, 4, 4) and seq.poses.dtype == np.float64
    frame = seq.load_frame(2)
    assert np.all(frame.points == 2.0) and frame.instance is None
    unorganized = read_sequence_folder(_make_folder(tmp_path / "flat", organized=False))
    assert unorganized.load_frame(0).points.shape == (10, 3)


# ---------------------------------------------------------------- malformed folders


def _edit(rel: str, text: str) -> Callable[[Path], None]:
    def apply(root: Path) -> None:
        (root / rel).write_text(text)

    return apply


def _calib_text(**override: object) -> str:
    data = {
        "fx": 528.0,
        "fy": 528.0,
        "cx": 633.0,
        "cy": 373.0,
        "image_width": 8,
        "image_height": 6,
        "baseline": 0.12,
    }
    data.update(override)
    return "".join(f"{k}: {v}\n" for k, v in data.items() if v is not None)


GOOD_LINE = "0.0 1 2 3 0 0 0 1\n"

MALFORMED_AT_READ = [
    (
        "missing calibration",
        lambda r: (r / "calibration.yaml").unlink(),
        r"calibration\.yaml: missing calibration file",
    ),
    (
        "missing yaml key",
        _edit("calibration.yaml", _calib_text(baseline=None)),
        r"calibration\.yaml: missing key\(s\) baseline",
    ),
    (
        "yaml not a mapping",
        _edit("calibration.yaml", "- 1\n- 2\n"),
        r"calibration\.yaml: expected a YAML mapping",
    ),
    ("yaml syntax", _edit("calibration.yaml", "fx: [1, 2\n"), r"calibration\.yaml: not valid YAML"),
    (
        "non-numeric key",
        _edit("calibration.yaml", _calib_text(fx="abc")),
        r"calibration\.yaml: key 'fx' must be a number",
    ),
    (
        "zero focal length",
        _edit("calibration.yaml", _calib_text(fx=0.0)),
        r"calibration\.yaml: focal lengths must be > 0",
    ),
    (
        "negative focal length",
        _edit("calibration.yaml", _calib_text(fy=-528.0)),
        r"calibration\.yaml: focal lengths must be > 0",
    ),
    (
        "fractional width",
        _edit("calibration.yaml", _calib_text(image_width=8.5)),
        r"calibration\.yaml: key 'image_width' must be an integer",
    ),
    ("missing poses", lambda r: (r / "poses.txt").unlink(), r"poses\.txt: missing poses file"),
    (
        "pose NaN",
        _edit("poses.txt", GOOD_LINE + "0.1 nan 2 3 0 0 0 1\n" + "0.2 1 2 3 0 0 0 1\n"),
        r"poses\.txt, line 2: NaN or infinite",
    ),
    (
        "pose inf",
        _edit("poses.txt", GOOD_LINE + "0.1 1 2 3 0 0 inf 1\n0.2 1 2 3 0 0 0 1\n"),
        r"poses\.txt, line 2: NaN or infinite",
    ),
    (
        "pose columns",
        _edit("poses.txt", GOOD_LINE + "0.1 1 2 3 0 0 1\n0.2 1 2 3 0 0 0 1\n"),
        r"poses\.txt, line 2: expected 8 values .* got 7",
    ),
    (
        "pose text",
        _edit("poses.txt", GOOD_LINE + "0.1 1 2 x 0 0 0 1\n0.2 1 2 3 0 0 0 1\n"),
        r"poses\.txt, line 2: not a number",
    ),
    (
        "zero quaternion",
        _edit("poses.txt", GOOD_LINE + "0.1 1 2 3 0 0 0 0\n0.2 1 2 3 0 0 0 1\n"),
        r"poses\.txt, line 2: quaternion has zero norm",
    ),
    (
        "timestamps not increasing",
        _edit("poses.txt", GOOD_LINE + "0.2 1 2 3 0 0 0 1\n0.2 1 2 3 0 0 0 1\n"),
        r"poses\.txt, line 3: timestamp 0\.2 is not greater",
    ),
    ("empty poses", _edit("poses.txt", "# nothing\n"), r"poses\.txt: no poses"),
    (
        "more poses than frames",
        _edit("poses.txt", GOOD_LINE + "".join(f"{t} 1 2 3 0 0 0 1\n" for t in (0.1, 0.2, 0.3))),
        r"pointcloud/000003\.npz: missing frame file \(3 frame files .*poses\.txt has 4 poses\)",
    ),
    (
        "more frames than poses",
        lambda r: (r / "pointcloud/000003.npz").write_bytes(
            (r / "pointcloud/000000.npz").read_bytes()
        ),
        r"pointcloud: 4 frame files \(NNNNNN\.npz\) but .*poses\.txt has 3 poses",
    ),
    (
        "frame missing in the middle",
        lambda r: (r / "pointcloud/000001.npz").unlink(),
        r"000001\.npz: missing frame file \(2 frame files \(NNNNNN\.npz\) but .*poses\.txt has "
        r"3 poses\)",
    ),
    (
        "frame gap",
        lambda r: (r / "pointcloud/000001.npz").rename(r / "pointcloud/000007.npz"),
        r"000001\.npz: missing frame file",
    ),
    (
        "no pointcloud folder",
        lambda r: [p.unlink() for p in (r / "pointcloud").iterdir()] and (r / "pointcloud").rmdir(),
        r"pointcloud: missing point cloud folder",
    ),
    (
        "bad trees header",
        _edit("ground_truth/trees.csv", "id,x,y\n1,2,3\n"),
        r"trees\.csv: header must be tree_id,x,y",
    ),
    (
        "bad trees row",
        _edit(
            "ground_truth/trees.csv",
            "tree_id,x,y,dbh_m,height_m,lean_deg,lean_azimuth_deg\n0,1,2,-0.1,5,0,0\n",
        ),
        r"trees\.csv, line 2: tree 0: dbh_m and height_m must be > 0",
    ),
    (
        "true pose count",
        _edit("ground_truth/poses_true.txt", GOOD_LINE),
        r"poses_true\.txt: 1 poses but .*poses\.txt has 3",
    ),
    ("bad metadata", _edit("sequence.json", "{not json"), r"sequence\.json: not valid JSON"),
]


@pytest.mark.parametrize(
    ("case", "breaker", "message"), MALFORMED_AT_READ, ids=[c[0] for c in MALFORMED_AT_READ]
)
def test_malformed_folder_gives_clear_error(tmp_path: Path, case, breaker, message):
    root = _make_folder(tmp_path / "seq")
    (root / "ground_truth").mkdir()
    breaker(root)
    with pytest.raises(ValueError, match=message):
        read_sequence_folder(root)


def _save_npz(**arrays: np.ndarray) -> Callable[[Path], None]:
    def apply(root: Path) -> None:
        np.savez(root / "pointcloud/000001.npz", **arrays)

    return apply


MALFORMED_AT_LOAD = [
    (
        "garbage bytes",
        lambda r: (r / "pointcloud/000001.npz").write_bytes(b"not a zip"),
        r"000001\.npz: unreadable frame file",
    ),
    (
        "no points",
        _save_npz(xyz=np.zeros((6, 8, 3), np.float32)),
        r"000001\.npz: no 'points' array",
    ),
    (
        "float64 points",
        _save_npz(points=np.zeros((6, 8, 3))),
        r"000001\.npz: 'points' must be a float32 array, got float64",
    ),
    (
        "wrong shape",
        _save_npz(points=np.zeros((6, 8, 4), np.float32)),
        r"000001\.npz: 'points' must have shape \(H, W, 3\) or \(N, 3\)",
    ),
    (
        "size differs from calibration",
        _save_npz(points=np.zeros((5, 8, 3), np.float32)),
        r"000001\.npz: organized 'points' has shape \(5, 8, 3\) but calibration\.yaml",
    ),
    (
        "colors dtype",
        _save_npz(points=np.zeros((6, 8, 3), np.float32), colors=np.zeros((6, 8, 3), np.float32)),
        r"000001\.npz: 'colors' must be a uint8 array",
    ),
    (
        "instance shape",
        _save_npz(points=np.zeros((6, 8, 3), np.float32), instance=np.zeros((6, 7), np.int32)),
        r"000001\.npz: 'instance' must have shape \(6, 8\)",
    ),
    (
        "deleted after reading",
        lambda r: (r / "pointcloud/000001.npz").unlink(),
        r"000001\.npz: missing frame file",
    ),
]


@pytest.mark.parametrize(
    ("case", "breaker", "message"), MALFORMED_AT_LOAD, ids=[c[0] for c in MALFORMED_AT_LOAD]
)
def test_malformed_frame_gives_clear_error_on_load(tmp_path: Path, case, breaker, message):
    seq = read_sequence_folder(_make_folder(tmp_path / "seq"))
    breaker(seq.root)
    seq.load_frame(0)  # the others are fine
    with pytest.raises(ValueError, match=message):
        seq.load_frame(1)


def test_missing_folder_and_bad_index(tmp_path: Path):
    with pytest.raises(ValueError, match="no such directory"):
        read_sequence_folder(tmp_path / "nope")
    seq = read_sequence_folder(_make_folder(tmp_path / "seq"))
    with pytest.raises(IndexError):
        seq.load_frame(3)


def test_writers_validate(tmp_path: Path):
    times, poses = _poses(3)
    with pytest.raises(ValueError, match="strictly increasing"):
        write_poses(tmp_path / "p.txt", times[::-1], poses)
    bad = poses.copy()
    bad[0, :3, :3] *= 2.0
    with pytest.raises(ValueError, match="proper rotation"):
        write_poses(tmp_path / "p.txt", times, bad)
    with pytest.raises(ValueError, match="float32"):
        Frame(points=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="unique"):
        write_trees_csv(tmp_path / "t.csv", [TreeRecord(1, 0, 0, 0.1, 5, 0, 0)] * 2)
    with pytest.raises(ValueError, match="focal"):
        Calibration(0.0, 1.0, 0.0, 0.0, 8, 6, 0.1)
    assert not (tmp_path / "p.txt").exists()


def test_check_frame_file_reads_headers_only(tmp_path: Path) -> None:
    from pipeline.io.sequence.files import check_frame_file

    good = tmp_path / "good.npz"
    np.savez(good, points=np.zeros((4, 5, 3), np.float32), colors=np.zeros((4, 5, 3), np.uint8))
    check_frame_file(good, image_hw=(4, 5))
    with pytest.raises(ValueError, match=r"calibration\.yaml"):
        check_frame_file(good, image_hw=(5, 4))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:-30])
    with pytest.raises(ValueError, match=r"cut\.npz: unreadable frame file"):
        check_frame_file(cut)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, points=np.zeros((4, 5, 3), np.float64))
    with pytest.raises(ValueError, match=r"wrong\.npz: 'points' must be a float32 array"):
        check_frame_file(wrong)
    nopoints = tmp_path / "nopoints.npz"
    np.savez(nopoints, xyz=np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="no 'points' array"):
        check_frame_file(nopoints)
    with pytest.raises(ValueError, match="missing frame file"):
        check_frame_file(tmp_path / "absent.npz")
