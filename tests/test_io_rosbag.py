"""ROS 1 / ROS 2 bags: PointCloud2 frames and PoseStamped / Odometry / TFMessage poses."""

from __future__ import annotations

import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from pipeline.geometry.transforms import pose_matrix
from pipeline.io.formats.rosbag import RosbagSource, decode_pointcloud2, list_topics

CLOUD = "sensor_msgs/msg/PointCloud2"
POSE = "geometry_msgs/msg/PoseStamped"
ODOM = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
BASE_NS = 1_700_000_000_000_000_000


def _store(ros1: bool) -> Any:
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if TF not in ts.fielddefs:  # the noetic store lacks tf2_msgs
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    return ts


def _header(ts: Any, ns: int, frame: str) -> Any:
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    extra = {"seq": 0} if "seq" in dict(ts.fielddefs["std_msgs/msg/Header"][1]) else {}
    return ts.types["std_msgs/msg/Header"](**extra, stamp=stamp, frame_id=frame)


def _cloud(
    ts: Any,
    ns: int,
    points: npt.NDArray[np.float32],
    colors: npt.NDArray[np.uint8] | None = None,
    *,
    frame: str = "camera",
    pad: int = 0,
    names: Sequence[str] = ("x", "y", "z"),
) -> Any:
    """A PointCloud2 with float32 fields at 0, 4, 8, packed rgb at 16 and row padding."""
    field = ts.types["sensor_msgs/msg/PointField"]
    organized = points.ndim == 3
    h, w = points.shape[:2] if organized else (1, points.shape[0])
    point_step, row_step = 20, 20 * w + pad
    buf = np.zeros((h, row_step), dtype=np.uint8)
    rec = np.zeros(
        (h, w),
        dtype={
            "names": ["p", "rgb"],
            "formats": ["<3f4", "<u4"],
            "offsets": [0, 16],
            "itemsize": 20,
        },
    )
    rec["p"] = points.reshape(h, w, 3)
    fields = [field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(names)]
    if colors is not None:
        c = colors.reshape(h, w, 3).astype(np.uint32)
        rec["rgb"] = (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]
        fields.append(field(name="rgb", offset=16, datatype=7, count=1))
    buf[:, : 20 * w] = rec.view(np.uint8).reshape(h, 20 * w)
    return ts.types[CLOUD](
        header=_header(ts, ns, frame),
        height=h,
        width=w,
        fields=fields,
        is_bigendian=False,
        point_step=point_step,
        row_step=row_step,
        data=buf.reshape(-1),
        is_dense=False,
    )


def _pose_parts(ts: Any, t: Sequence[float], q: Sequence[float]) -> tuple[Any, Any]:
    point = ts.types["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2])
    quat = ts.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
    return point, quat


def _pose_msg(ts: Any, msgtype: str, ns: int, t: Sequence[float], q: Sequence[float]) -> Any:
    point, quat = _pose_parts(ts, t, q)
    pose = ts.types["geometry_msgs/msg/Pose"](position=point, orientation=quat)
    header = _header(ts, ns, "map")
    if msgtype == POSE:
        return ts.types[POSE](header=header, pose=pose)
    cov = np.zeros(36, dtype=np.float64)
    vec = ts.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    twist = ts.types["geometry_msgs/msg/Twist"](linear=vec, angular=vec)
    return ts.types[ODOM](
        header=header,
        child_frame_id="camera",
        pose=ts.types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=ts.types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
    )


def _tf_msg(ts: Any, ns: int, items: Sequence[tuple[str, Sequence[float], Sequence[float]]]) -> Any:
    out = []
    for child, t, q in items:
        vec = ts.types["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2])
        _, quat = _pose_parts(ts, t, q)
        transform = ts.types["geometry_msgs/msg/Transform"](translation=vec, rotation=quat)
        out.append(
            ts.types["geometry_msgs/msg/TransformStamped"](
                header=_header(ts, ns, "odom"), child_frame_id=child, transform=transform
            )
        )
    return ts.types[TF](transforms=out)


def _write_bag(path: Path, ros1: bool, messages: Sequence[tuple[str, str, int, Any]]) -> Path:
    """Write (topic, msgtype, log_ns, msg) tuples to a ROS 1 .bag or a ROS 2 bag directory."""
    ts = _store(ros1)
    with Writer1(path) if ros1 else Writer2(path, version=9) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, ns, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            raw = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            writer.write(conns[topic], ns, raw)
    return path


def _trajectory(n: int) -> tuple[list[list[float]], list[list[float]]]:
    trans = [[0.5 * i, -0.25 * i, 1.0 + 0.1 * i] for i in range(n)]
    quats = [[0.0, 0.0, float(np.sin(0.1 * i)), float(np.cos(0.1 * i))] for i in range(n)]
    return trans, quats


def _clouds(n: int, organized: bool) -> list[tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]]:
    rng = np.random.default_rng(7)
    shape = (2, 3) if organized else (5,)
    out = []
    for _ in range(n):
        pts = rng.uniform(-10, 10, (*shape, 3)).astype(np.float32)
        pts.reshape(-1, 3)[1] = np.nan
        out.append((pts, rng.integers(0, 256, (*shape, 3)).astype(np.uint8)))
    return out


def _simple_bag(path: Path, ros1: bool, pose_type: str = POSE, n: int = 3) -> Path:
    ts = _store(ros1)
    trans, quats = _trajectory(n)
    msgs = []
    for i, (pts, cols) in enumerate(_clouds(n, organized=ros1)):
        ns = BASE_NS + i * 100_000_000
        msgs.append(("/points", CLOUD, ns, _cloud(ts, ns, pts, cols, pad=4)))
        msgs.append(
            ("/pose", pose_type, ns + 1000, _pose_msg(ts, pose_type, ns, trans[i], quats[i]))
        )
    return _write_bag(path, ros1, msgs)


# --------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("ros1", "pose_type"), [(True, POSE), (False, ODOM), (True, ODOM)])
def test_bag_round_trip(tmp_path: Path, ros1: bool, pose_type: str) -> None:
    path = _simple_bag(tmp_path / ("rec.bag" if ros1 else "rec"), ros1, pose_type)
    assert list_topics(path) == {"/points": CLOUD, "/pose": pose_type}
    src = RosbagSource(path)
    assert (len(src), src.format, src.calibration, src.skipped_frames) == (3, "rosbag", None, 0)
    assert (src.cloud_topic, src.pose_topic, src.frame_id) == ("/points", "/pose", None)
    np.testing.assert_array_equal(src.timestamps_s, (BASE_NS + np.arange(3) * 1e8) / 1e9)
    trans, quats = _trajectory(3)
    np.testing.assert_array_equal(src.poses, pose_matrix(trans, quats))
    for i, (pts, cols) in enumerate(_clouds(3, organized=ros1)):
        frame = src.load_frame(i)
        assert frame.points.dtype == np.float32 and frame.points.shape == pts.shape
        np.testing.assert_array_equal(frame.points, pts)  # NaN in the same places
        assert frame.colors is not None
        np.testing.assert_array_equal(frame.colors, cols)
    with pytest.raises(IndexError):
        src.load_frame(3)
    again = pickle.loads(pickle.dumps(src))
    np.testing.assert_array_equal(again.load_frame(2).points, src.load_frame(2).points)


def test_unmatched_clouds_are_skipped_and_counted(tmp_path: Path) -> None:
    ts = _store(False)
    pts = np.arange(6, dtype=np.float32).reshape(2, 3)
    msgs = []
    for i in range(4):
        ns = BASE_NS + i * 10**9
        msgs.append(("/cloud", CLOUD, ns, _cloud(ts, ns, pts + i)))
    for i in (0, 2, 3):  # frame 1 has no pose within 0.05 s; frame 3's pose is 0.04 s late
        ns = BASE_NS + i * 10**9 + (40_000_000 if i == 3 else 0)
        msgs.append(("/odom", ODOM, ns, _pose_msg(ts, ODOM, ns, [i, 0, 0], [0, 0, 0, 1])))
    path = _write_bag(tmp_path / "gap", False, sorted(msgs, key=lambda m: m[2]))
    src = RosbagSource(path)
    assert len(src) == 3 and src.skipped_frames == 1
    np.testing.assert_array_equal(src.poses[:, 0, 3], [0.0, 2.0, 3.0])
    np.testing.assert_array_equal(src.load_frame(1).points, pts + 2)
    assert src.load_frame(1).colors is None
    strict = RosbagSource(path, max_time_gap_s=0.01)
    assert len(strict) == 2 and strict.skipped_frames == 2


def test_tf_child_frame_choice(tmp_path: Path) -> None:
    ts = _store(False)
    msgs = []
    for i in range(2):
        ns = BASE_NS + i * 10**8
        cloud = _cloud(ts, ns, np.ones((3, 3), np.float32) * i, frame="zed_left")
        msgs.append(("/zed/points", CLOUD, ns, cloud))
        tf = _tf_msg(
            ts, ns, [("zed_left", [i, 0, 0], [0, 0, 0, 1]), ("base", [0, i, 0], [0, 0, 1, 0])]
        )
        msgs.append(("/tf", TF, ns, tf))
    msgs.append(
        ("/tf_static", TF, BASE_NS, _tf_msg(ts, BASE_NS, [("imu", [0, 0, 0], [0, 0, 0, 1])]))
    )
    path = _write_bag(tmp_path / "tf", False, msgs)
    src = RosbagSource(path)  # /tf_static is not a candidate; the clouds' frame is a tf child
    assert (src.pose_topic, src.frame_id) == ("/tf", "zed_left")
    np.testing.assert_array_equal(src.poses[:, :3, 3], [[0, 0, 0], [1, 0, 0]])
    base = RosbagSource(path, frame_id="base")
    np.testing.assert_array_equal(base.poses[1], pose_matrix([0, 1, 0], [0, 0, 1, 0]))
    with pytest.raises(ValueError, match=f"{path}: .*no transforms to child frame 'nope'.*base"):
        RosbagSource(path, frame_id="nope")


def test_decode_big_endian_float64_organized() -> None:
    ts = _store(False)
    field = ts.types["sensor_msgs/msg/PointField"]
    pts = np.arange(2 * 2 * 3, dtype=np.float64).reshape(2, 2, 3)
    pts[0, 1] = np.nan
    data = pts.astype(">f8").tobytes()
    msg = ts.types[CLOUD](
        header=_header(ts, 1, "c"),
        height=2,
        width=2,
        is_bigendian=True,
        point_step=24,
        row_step=48,
        fields=[field(name=n, offset=8 * i, datatype=8, count=1) for i, n in enumerate("xyz")],
        data=np.frombuffer(data, np.uint8),
        is_dense=False,
    )
    frame = decode_pointcloud2(msg)
    assert frame.organized and frame.points.dtype == np.float32
    np.testing.assert_array_equal(frame.points, pts.astype(np.float32))


# --------------------------------------------------------------------------------------------
# Bad inputs: every message names the bag
# --------------------------------------------------------------------------------------------


def test_not_a_bag(tmp_path: Path) -> None:
    garbage = tmp_path / "junk.bag"
    garbage.write_bytes(b"not a bag at all")
    empty_dir = tmp_path / "nobag"
    empty_dir.mkdir()
    for path in (garbage, empty_dir):
        with pytest.raises(ValueError, match=f"{path}: not a readable ROS 1 or ROS 2 bag"):
            RosbagSource(path)
        with pytest.raises(ValueError, match=str(path)):
            list_topics(path)
    with pytest.raises(ValueError, match="no such bag"):
        RosbagSource(tmp_path / "missing.bag")


def test_missing_topics_and_ambiguous_candidates(tmp_path: Path) -> None:
    ts = _store(True)
    cloud = _cloud(ts, BASE_NS, np.zeros((2, 3), np.float32))
    pose = _pose_msg(ts, POSE, BASE_NS, [0, 0, 0], [0, 0, 0, 1])
    no_cloud = _write_bag(tmp_path / "a.bag", True, [("/pose", POSE, BASE_NS, pose)])
    with pytest.raises(ValueError, match=f"{no_cloud}: no cloud topic .*/pose"):
        RosbagSource(no_cloud)
    no_pose = _write_bag(tmp_path / "b.bag", True, [("/c", CLOUD, BASE_NS, cloud)])
    with pytest.raises(ValueError, match=f"{no_pose}: no pose topic"):
        RosbagSource(no_pose)
    several = _write_bag(
        tmp_path / "c.bag",
        True,
        [
            ("/c1", CLOUD, BASE_NS, cloud),
            ("/c2", CLOUD, BASE_NS, cloud),
            ("/p1", POSE, BASE_NS, pose),
            ("/p2", POSE, BASE_NS, pose),
        ],
    )
    with pytest.raises(ValueError, match=f"{several}: several cloud topics.*/c1, /c2"):
        RosbagSource(several)
    with pytest.raises(ValueError, match=f"{several}: several pose topics.*/p1, /p2"):
        RosbagSource(several, cloud_topic="/c2")
    src = RosbagSource(several, cloud_topic="/c2", pose_topic="/p1")
    assert len(src) == 1
    with pytest.raises(ValueError, match=f"{several}: cloud topic '/p1' is type {POSE}"):
        RosbagSource(several, cloud_topic="/p1", pose_topic="/p1")
    with pytest.raises(ValueError, match=f"{several}: pose topic '/x' is not in the bag"):
        RosbagSource(several, cloud_topic="/c1", pose_topic="/x")
    with pytest.raises(ValueError, match=f"{several}: frame_id selects a tf child frame"):
        RosbagSource(several, cloud_topic="/c1", pose_topic="/p1", frame_id="camera")


def test_missing_xyz_fields_and_no_pose_in_time(tmp_path: Path) -> None:
    ts = _store(False)
    cloud = _cloud(ts, BASE_NS, np.zeros((2, 3), np.float32), names=("x", "y", "intensity"))
    pose = _pose_msg(ts, POSE, BASE_NS, [0, 0, 0], [0, 0, 0, 1])
    path = _write_bag(
        tmp_path / "nofield",
        False,
        [
            ("/c", CLOUD, BASE_NS, cloud),
            ("/p", POSE, BASE_NS, pose),
        ],
    )
    with pytest.raises(ValueError, match=f"{path}: topic /c: PointCloud2 has no field.* z"):
        RosbagSource(path)
    late = _pose_msg(ts, POSE, BASE_NS + 10**9, [0, 0, 0], [0, 0, 0, 1])
    good = _cloud(ts, BASE_NS, np.zeros((2, 3), np.float32))
    path = _write_bag(
        tmp_path / "late",
        False,
        [
            ("/c", CLOUD, BASE_NS, good),
            ("/p", POSE, BASE_NS + 10**9, late),
        ],
    )
    with pytest.raises(ValueError, match=f"{path}: none of the 1 clouds on /c has a pose"):
        RosbagSource(path)
