"""ROS 1 (``.bag``) and ROS 2 (bag directory) recordings, read through ``rosbags``.

Frames come from one ``sensor_msgs/msg/PointCloud2`` topic, poses from one
``geometry_msgs/msg/PoseStamped``, ``nav_msgs/msg/Odometry`` or ``tf2_msgs/msg/TFMessage`` topic.

Conventions
-----------
- Cloud points are used as they are: the cloud's frame is taken to follow ROS REP 103 body axes
  (x forward, y left, z up), which are our camera axes. Clouds in an ``*_optical_frame``
  (z forward) are not converted.
- A pose message gives ``T_world_camera`` directly: the pose (or transform) of the cloud's
  frame in the message's parent frame, which is taken as the world. For ``TFMessage`` only the
  direct transforms of one child frame are used; tf trees are not chained.
- Times are the message header stamps; a zero stamp falls back to the bag's receive time.
- Each cloud takes the pose with the nearest stamp (no interpolation). Clouds with no pose
  within ``max_time_gap_s``, and clouds whose stamp repeats the previous one, are dropped and
  counted in ``RosbagSource.skipped_frames``.

Streaming
---------
``RosbagSource.__init__`` reads the bag once, keeping only stamps and poses (each cloud is
deserialized one at a time and dropped). ``load_frame(i)`` seeks the bag to that cloud's
receive time and decodes that one message, so memory stays bounded by one cloud. The open
reader is cached per process (one bag at a time) so that frame loads do not re-read the bag
index; sources pickle without it.
"""

from __future__ import annotations

import atexit
import os
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from pipeline.geometry.transforms import pose_matrix
from pipeline.ingest.headers import check_point_counts
from pipeline.ingest.limits import IngestLimits
from pipeline.io.formats.pointcloud2 import decode_pointcloud2
from pipeline.io.sequence.folder import Calibration, Frame

__all__ = [
    "CLOUD_TYPE",
    "POSE_TYPES",
    "RosbagSource",
    "decode_pointcloud2",
    "list_topics",
]

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POSE_TYPES = (POSE_STAMPED, ODOMETRY, TF_MESSAGE)
STATIC_TF_TOPIC = "/tf_static"  # never auto-picked as the pose topic


# --------------------------------------------------------------------------------------------
# Opening bags
# --------------------------------------------------------------------------------------------


def _new_reader(path: Path) -> AnyReader:
    if not path.exists():
        raise ValueError(f"{path}: no such bag file or directory")
    store = Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE
    try:
        reader = AnyReader([path], default_typestore=get_typestore(store))
        reader.open()
    except (AnyReaderError, OSError) as exc:
        raise ValueError(f"{path}: not a readable ROS 1 or ROS 2 bag ({exc})") from exc
    return reader


@contextmanager
def _opened(path: Path) -> Iterator[AnyReader]:
    reader = _new_reader(path)
    try:
        yield reader
    finally:
        reader.close()


_cache_lock = threading.Lock()
_cache: list[tuple[tuple[int, str, int], AnyReader]] = []  # at most one (key, open reader)


@contextmanager
def _cached(path: Path) -> Iterator[AnyReader]:
    """The open reader of ``path`` for this process, reopened when the file changed."""
    key = (os.getpid(), str(path.resolve()), path.stat().st_mtime_ns)
    with _cache_lock:
        if not _cache or _cache[0][0] != key:
            _close_cached()
            _cache.append((key, _new_reader(path)))
        yield _cache[0][1]


def _close_cached() -> None:
    while _cache:
        (pid, _, _), reader = _cache.pop()
        if pid == os.getpid():  # a reader inherited through fork is dropped, not used
            with suppress(AnyReaderError):
                reader.close()


atexit.register(_close_cached)


def _deserialize(reader: AnyReader, raw: bytes, conn: Any, path: Path) -> Any:
    try:
        return reader.deserialize(raw, conn.msgtype)
    except (AnyReaderError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: topic {conn.topic}: cannot decode a message ({exc})") from exc


def list_topics(path: Path) -> dict[str, str]:
    """Topics of a bag and their message types (``"sensor_msgs/msg/PointCloud2"`` style).

    Parameters
    ----------
    path : Path
        A ROS 1 ``.bag`` file or a ROS 2 bag directory.

    Raises
    ------
    ValueError
        Naming the path, when it is missing or not a readable bag.
    """
    with _opened(Path(path)) as reader:
        return {conn.topic: conn.msgtype for conn in reader.connections}


# --------------------------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------------------------


def _stamp_ns(header: Any, fallback_ns: int) -> int:
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns if ns != 0 else int(fallback_ns)


def _matrix(t: Any, q: Any) -> npt.NDArray[np.float64]:
    return pose_matrix([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])


# --------------------------------------------------------------------------------------------
# Source
# --------------------------------------------------------------------------------------------


def _pick_topic(
    path: Path, topics: dict[str, str], wanted: str | None, types: Sequence[str], what: str
) -> str:
    candidates = sorted(t for t, ty in topics.items() if ty in types)
    if wanted is not None:
        if topics.get(wanted) not in types:
            found = f"type {topics[wanted]}" if wanted in topics else "not in the bag"
            raise ValueError(
                f"{path}: {what} topic {wanted!r} is {found}; {what} topics: "
                f"{', '.join(candidates) or 'none'}"
            )
        return wanted
    auto = [t for t in candidates if t != STATIC_TF_TOPIC]
    if not auto:
        raise ValueError(
            f"{path}: no {what} topic (types {', '.join(types)}); topics in the bag: "
            f"{', '.join(f'{t} ({ty})' for t, ty in sorted(topics.items())) or 'none'}"
        )
    if len(auto) > 1:
        raise ValueError(
            f"{path}: several {what} topics, choose one with {what}_topic=: {', '.join(auto)}"
        )
    return auto[0]


def _choose_child(
    where: str, parents: dict[str, set[str]], frame_id: str | None, cloud_frame: str
) -> str:
    """The tf child frame to use: ``frame_id``, else the clouds' frame, else the only one."""
    children = sorted(parents)
    if frame_id is None:
        if cloud_frame in parents:
            frame_id = cloud_frame
        elif len(children) == 1:
            frame_id = children[0]
        else:
            raise ValueError(
                f"{where}: several tf child frames, choose one with frame_id=: "
                f"{', '.join(children) or 'none'}"
            )
    if frame_id not in parents:
        raise ValueError(
            f"{where}: no transforms to child frame {frame_id!r}; child frames: "
            f"{', '.join(children) or 'none'}"
        )
    if len(parents[frame_id]) > 1:
        raise ValueError(
            f"{where}: child frame {frame_id!r} has several parents "
            f"{', '.join(sorted(parents[frame_id]))}"
        )
    return frame_id


class RosbagSource:
    """A ROS 1 or ROS 2 bag as a :class:`~pipeline.ingest.source.SequenceSource`.

    Parameters
    ----------
    path : Path
        A ROS 1 ``.bag`` file or a ROS 2 bag directory (with ``metadata.yaml``).
    cloud_topic : str, optional
        The ``sensor_msgs/msg/PointCloud2`` topic; default: the only one in the bag.
    pose_topic : str, optional
        The ``PoseStamped``, ``Odometry`` or ``TFMessage`` topic; default: the only one
        (``/tf_static`` is never picked by default).
    frame_id : str, optional
        For a ``TFMessage`` topic, the child frame whose transforms are the camera poses;
        default: the clouds' ``header.frame_id`` when it is a child frame there, else the only
        child frame. Not allowed with other pose types.
    max_time_gap_s : float, default=0.05
        Largest gap, seconds, between a cloud stamp and the nearest pose stamp.

    Attributes
    ----------
    format : str
        ``"rosbag"``.
    root : Path
        The bag.
    calibration : None
        Bags carry no intrinsics read here.
    timestamps_s : ndarray of shape (N,), float64
        Cloud header stamps, seconds, strictly increasing.
    poses : ndarray of shape (N, 4, 4), float64
        ``T_world_camera`` of each kept cloud.
    cloud_topic, pose_topic : str
        The topics used.
    frame_id : str or None
        The tf child frame used (None for other pose types).
    skipped_frames : int
        Clouds dropped: no pose within ``max_time_gap_s`` or a repeated stamp.

    Raises
    ------
    ValueError
        Naming the bag: not a bag, no or several candidate topics, a topic of the wrong type,
        missing ``x y z`` fields, an unknown tf child frame, or no cloud with a pose.
    """

    format: str = "rosbag"
    calibration: Calibration | None = None

    def __init__(
        self,
        path: Path,
        *,
        cloud_topic: str | None = None,
        pose_topic: str | None = None,
        frame_id: str | None = None,
        max_time_gap_s: float = 0.05,
    ) -> None:
        self.root = Path(path)
        if not (np.isfinite(max_time_gap_s) and max_time_gap_s >= 0):
            raise ValueError(f"max_time_gap_s must be finite and >= 0, got {max_time_gap_s}")
        with _opened(self.root) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            self.cloud_topic = _pick_topic(self.root, topics, cloud_topic, [CLOUD_TYPE], "cloud")
            self.pose_topic = _pick_topic(self.root, topics, pose_topic, POSE_TYPES, "pose")
            pose_type = topics[self.pose_topic]
            if frame_id is not None and pose_type != TF_MESSAGE:
                raise ValueError(
                    f"{self.root}: frame_id selects a tf child frame, but pose topic "
                    f"{self.pose_topic} is {pose_type}"
                )
            clouds, cloud_frame = self._scan_clouds(reader)
            pose_ns, pose_mats = self._scan_poses(reader, pose_type, frame_id, cloud_frame)
        self._match(clouds, pose_ns, pose_mats, max_time_gap_s)

    def _scan_clouds(self, reader: AnyReader) -> tuple[list[tuple[int, int, int]], str]:
        """(stamp_ns, log_ns, nth message at that log time) per cloud, and the first frame id."""
        conns = [c for c in reader.connections if c.topic == self.cloud_topic]
        clouds: list[tuple[int, int, int]] = []
        frame, last_log, nth = "", -1, 0
        self._cloud_points: list[int] = []  # height x width of each message, for check_limits
        self._cloud_colors = False
        for conn, log_ns, raw in reader.messages(connections=conns):
            msg = _deserialize(reader, raw, conn, self.root)
            self._cloud_points.append(int(msg.height) * int(msg.width))
            if not clouds:
                self._cloud_colors = any(f.name in ("rgb", "rgba") for f in msg.fields)
                frame = str(msg.header.frame_id)
                try:
                    decode_pointcloud2(msg)
                except ValueError as exc:
                    raise ValueError(f"{self.root}: topic {self.cloud_topic}: {exc}") from exc
            nth = nth + 1 if log_ns == last_log else 0
            last_log = log_ns
            clouds.append((_stamp_ns(msg.header, log_ns), int(log_ns), nth))
        if not clouds:
            raise ValueError(f"{self.root}: cloud topic {self.cloud_topic} has no messages")
        return clouds, frame

    def _scan_poses(
        self, reader: AnyReader, pose_type: str, frame_id: str | None, cloud_frame: str
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        conns = [c for c in reader.connections if c.topic == self.pose_topic]
        by_child: dict[str, list[tuple[int, npt.NDArray[np.float64]]]] = {}
        parents: dict[str, set[str]] = {}
        where = f"{self.root}: pose topic {self.pose_topic}"
        for conn, log_ns, raw in reader.messages(connections=conns):
            msg = _deserialize(reader, raw, conn, self.root)
            try:
                if pose_type == TF_MESSAGE:
                    for tf in msg.transforms:
                        child = str(tf.child_frame_id)
                        pose = (
                            _stamp_ns(tf.header, log_ns),
                            _matrix(tf.transform.translation, tf.transform.rotation),
                        )
                        by_child.setdefault(child, []).append(pose)
                        parents.setdefault(child, set()).add(str(tf.header.frame_id))
                else:
                    p = msg.pose.pose if pose_type == ODOMETRY else msg.pose
                    pose = (_stamp_ns(msg.header, log_ns), _matrix(p.position, p.orientation))
                    by_child.setdefault("", []).append(pose)
            except ValueError as exc:  # zero or non-finite quaternion
                raise ValueError(f"{where}: {exc}") from exc
        self.frame_id: str | None = None
        if pose_type == TF_MESSAGE:
            self.frame_id = _choose_child(where, parents, frame_id, cloud_frame)
        found = sorted(by_child.get(self.frame_id or "", []), key=lambda s: s[0])
        if not found:
            raise ValueError(f"{where} has no poses")
        return np.array([s[0] for s in found], dtype=np.int64), np.stack([s[1] for s in found])

    def _match(
        self,
        clouds: list[tuple[int, int, int]],
        pose_ns: npt.NDArray[np.int64],
        pose_mats: npt.NDArray[np.float64],
        max_time_gap_s: float,
    ) -> None:
        clouds = sorted(clouds, key=lambda c: c[0])
        stamps = np.array([c[0] for c in clouds], dtype=np.int64)
        right = np.clip(np.searchsorted(pose_ns, stamps), 0, len(pose_ns) - 1)
        left = np.clip(right - 1, 0, len(pose_ns) - 1)
        gap_r, gap_l = np.abs(pose_ns[right] - stamps), np.abs(stamps - pose_ns[left])
        nearest = np.where(gap_l <= gap_r, left, right)
        ok = np.minimum(gap_l, gap_r) <= round(max_time_gap_s * 1e9)
        ok[1:] &= np.diff(stamps) > 0  # a repeated stamp keeps only its first cloud
        if not ok.any():
            raise ValueError(
                f"{self.root}: none of the {len(clouds)} clouds on {self.cloud_topic} has a pose "
                f"on {self.pose_topic} within {max_time_gap_s} s"
            )
        self.skipped_frames = int(np.count_nonzero(~ok))
        self._index: tuple[tuple[int, int, int], ...] = tuple(
            c for c, keep in zip(clouds, ok, strict=True) if keep
        )
        self.timestamps_s: npt.NDArray[np.float64] = stamps[ok].astype(np.float64) / 1e9
        self.poses: npt.NDArray[np.float64] = pose_mats[nearest[ok]]

    def __len__(self) -> int:
        return len(self._index)

    def check_limits(self, limits: IngestLimits) -> None:
        """Points per cloud (``height`` x ``width`` of each message) and bytes of the recording."""
        where = f"{self.root}: topic {self.cloud_topic}, message"
        check_point_counts(
            self.root,
            ((f"{where} {i}", n) for i, n in enumerate(self._cloud_points)),
            limits,
            with_colors=self._cloud_colors,
        )

    def load_frame(self, index: int) -> Frame:
        """Read and decode cloud ``index`` (0-based); ``ValueError`` naming the bag."""
        if not 0 <= index < len(self._index):
            raise IndexError(f"frame index {index} out of range 0..{len(self._index) - 1}")
        stamp_ns, log_ns, nth = self._index[index]
        where = f"{self.root}: topic {self.cloud_topic}, frame {index}"
        if not self.root.exists():
            raise ValueError(f"{self.root}: bag no longer exists")
        with _cached(self.root) as reader:
            conns = [c for c in reader.connections if c.topic == self.cloud_topic]
            found = None
            for i, (conn, t_ns, raw) in enumerate(
                reader.messages(connections=conns, start=log_ns, stop=log_ns + 1)
            ):
                if i == nth:
                    found = _deserialize(reader, raw, conn, self.root)
                    if _stamp_ns(found.header, t_ns) != stamp_ns:
                        found = None
                    break
            if found is None:
                raise ValueError(
                    f"{where}: message not found (the bag changed since it was opened)"
                )
            try:
                return decode_pointcloud2(found)
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from exc
