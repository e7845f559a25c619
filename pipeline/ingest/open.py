"""Open a recording as a :class:`~pipeline.ingest.source.SequenceSource`, detecting its format."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.ingest.limits import IngestLimits, check_frame_headers
from pipeline.ingest.source import Calibration, Frame, SequenceSource
from pipeline.io.formats.map_cloud import MAP_CLOUD_FILES, MapCloudSource, find_map_cloud
from pipeline.io.sequence.files import check_frame_file
from pipeline.io.sequence.folder import (
    CALIBRATION_FILE,
    POINTCLOUD_DIR,
    SequenceFolder,
    read_sequence_folder,
)

FORMATS = ("folder", "stereo", "depth", "pointfiles", "rosbag", "map")
POINT_SUFFIXES = (".ply", ".pcd", ".las", ".laz")


@dataclass(frozen=True, eq=False)
class FolderSource:
    """The sequence folder format (``calibration.yaml``, ``poses.txt``, ``pointcloud/``)."""

    folder: SequenceFolder
    format: str = "folder"
    limits: IngestLimits = field(default_factory=IngestLimits)

    @property
    def root(self) -> Path:
        return self.folder.root

    @property
    def calibration(self) -> Calibration | None:
        return self.folder.calibration

    @property
    def timestamps_s(self) -> npt.NDArray[np.float64]:
        return self.folder.timestamps_s

    @property
    def poses(self) -> npt.NDArray[np.float64]:
        return self.folder.poses

    def __len__(self) -> int:
        return len(self.folder)

    def preflight(self) -> None:
        """Check every frame file's headers (cheap); ``ValueError`` naming the first bad one."""
        self.check_limits()
        hw = (self.folder.calibration.image_height_px, self.folder.calibration.image_width_px)
        for index, path in enumerate(self.folder.frame_paths):
            self._check_inside(index)
            check_frame_file(path, image_hw=hw)

    def check_limits(self, limits: IngestLimits | None = None) -> None:
        """Points per frame and bytes of the recording, from the frame headers (no data read).

        ``limits`` defaults to the source's own.
        """
        bounds = limits or self.limits
        total = 0
        for index, path in enumerate(self.folder.frame_paths):
            self._check_inside(index)
            total += check_frame_headers(path, bounds)
            bounds.check_recording_bytes(self.folder.root, total)

    def _check_inside(self, index: int) -> None:
        path = self.folder.frame_paths[index]
        resolved_root = self.folder.root.resolve()
        if resolved_root not in path.resolve().parents:
            raise ValueError(f"{path}: resolves outside the sequence folder {resolved_root}")

    def load_frame(self, index: int) -> Frame:
        self._check_inside(index)
        check_frame_headers(self.folder.frame_paths[index], self.limits)
        return self.folder.load_frame(index)


def detect_format(path: Path) -> str:
    """The format of ``path`` (see :data:`FORMATS`); ``ValueError`` when none matches.

    In order: a single ``.las``/``.laz``/``.ply``/``.pcd`` file is a map-only recording (``map``); a
    sequence folder (``calibration.yaml`` and ``pointcloud/``); a ROS 1 ``.bag`` file or a ROS 2 bag
    folder (``metadata.yaml``); stereo pairs (``image_2/`` + ``image_3/`` or ``left/`` + ``right/``);
    depth images (``depth/``); a folder of per-frame ``.ply``/``.pcd``/``.las``/``.laz``; a folder
    holding only a ``map.ply`` (or ``map.obj``) is a map-only recording too.
    """
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: no such file or directory")
    if p.is_file():
        if p.suffix == ".bag":
            return "rosbag"
        if p.suffix.lower() in POINT_SUFFIXES:
            return "map"
        raise ValueError(
            f"{p}: unknown recording file (expected a ROS 1 .bag, or a {', '.join(POINT_SUFFIXES)} "
            "map cloud)"
        )
    if (p / CALIBRATION_FILE).is_file() and (p / POINTCLOUD_DIR).is_dir():
        return "folder"
    if (p / "metadata.yaml").is_file():
        return "rosbag"
    if ((p / "image_2").is_dir() and (p / "image_3").is_dir()) or (
        (p / "left").is_dir() and (p / "right").is_dir()
    ):
        return "stereo"
    if (p / "depth").is_dir():
        return "depth"
    if any(
        f.suffix.lower() in POINT_SUFFIXES and f.name not in MAP_CLOUD_FILES for f in p.iterdir()
    ):
        return "pointfiles"
    if find_map_cloud(p) is not None:
        return "map"
    raise ValueError(
        f"{p}: unknown recording format (expected a sequence folder with {CALIBRATION_FILE} and "
        f"{POINTCLOUD_DIR}/, stereo image folders, a depth/ folder, per-frame point files, a ROS "
        f"bag, or a map cloud file or map.ply; supported: {', '.join(FORMATS)})"
    )


def _open_folder(p: Path, limits: IngestLimits, **options: Any) -> SequenceSource:
    return FolderSource(read_sequence_folder(p), limits=limits)


def _open_stereo(p: Path, limits: IngestLimits, **options: Any) -> SequenceSource:
    from pipeline.io.formats.stereo import StereoParams, open_stereo_folder

    sgbm = options.pop("sgbm", None)
    params = StereoParams(**sgbm) if isinstance(sgbm, Mapping) else None
    return open_stereo_folder(p, params=params, **options)


def _open_depth(p: Path, limits: IngestLimits, **options: Any) -> SequenceSource:
    from pipeline.io.formats.depth import open_depth_folder

    return open_depth_folder(p, **options)


def _open_pointfiles(p: Path, limits: IngestLimits, **options: Any) -> SequenceSource:
    from pipeline.io.formats.pointfiles import PointFileFolderSource

    poses = options.pop("poses_path", None)
    return PointFileFolderSource(p, poses_path=Path(poses) if poses else None)


def _open_rosbag(p: Path, limits: IngestLimits, **options: Any) -> SequenceSource:
    from pipeline.io.formats.rosbag import RosbagSource

    return RosbagSource(p, **options)


def _open_map(p: Path, limits: IngestLimits, **options: Any) -> SequenceSource:
    path = p if p.is_file() else find_map_cloud(p)
    if path is None:
        raise ValueError(f"{p}: no map cloud ({' or '.join(MAP_CLOUD_FILES)}) in the folder")
    if path.suffix.lower() not in (*POINT_SUFFIXES, ".obj"):
        raise ValueError(f"{path}: a map cloud must be one of {', '.join(POINT_SUFFIXES)}")
    return MapCloudSource(path, limits=limits)


OPTIONS: dict[str, frozenset[str]] = {
    "folder": frozenset(),
    "stereo": frozenset({"pose_convention", "rate_hz", "sgbm"}),
    "depth": frozenset({"depth_scale", "max_depth_m", "poses_file", "pose_convention", "rate_hz"}),
    "pointfiles": frozenset({"poses_path"}),
    "rosbag": frozenset({"cloud_topic", "pose_topic", "frame_id", "max_time_gap_s"}),
    "map": frozenset(),
}

_OPENERS: dict[str, Callable[..., SequenceSource]] = {
    "folder": _open_folder,
    "stereo": _open_stereo,
    "depth": _open_depth,
    "pointfiles": _open_pointfiles,
    "rosbag": _open_rosbag,
    "map": _open_map,
}


def open_source(
    path: Path,
    fmt: str = "auto",
    options: Mapping[str, Any] | None = None,
    *,
    limits: IngestLimits | None = None,
) -> SequenceSource:
    """Open ``path`` in format ``fmt`` (``"auto"`` detects it).

    Parameters
    ----------
    path : Path
        Recording folder or file.
    fmt : str, default="auto"
        One of :data:`FORMATS`, or ``"auto"``.
    options : mapping, optional
        Format options: ``stereo``: ``pose_convention`` (camera/optical), ``rate_hz``, ``sgbm``
        (a mapping of :class:`~pipeline.io.formats.stereo.StereoParams` fields); ``depth``: ``depth_scale``,
        ``max_depth_m``, ``poses_file``, ``pose_convention``, ``rate_hz``; ``pointfiles``:
        ``poses_path``; ``rosbag``: ``cloud_topic``, ``pose_topic``, ``frame_id``,
        ``max_time_gap_s``.
    limits : IngestLimits, optional
        Size limits; the folder format checks them from its frame headers before reading.

    Raises
    ------
    ValueError
        Unknown format or option, or a malformed recording, naming the file and the problem.
    """
    p = Path(path)
    chosen = detect_format(p) if fmt == "auto" else fmt
    if chosen not in _OPENERS:
        raise ValueError(f"unknown format {fmt!r}; supported: auto, {', '.join(FORMATS)}")
    given = dict(options or {})
    unknown = sorted(set(given) - OPTIONS[chosen])
    if unknown:
        allowed = ", ".join(sorted(OPTIONS[chosen])) or "none"
        raise ValueError(
            f"unknown option(s) {', '.join(unknown)} for format {chosen!r} (allowed: {allowed})"
        )
    return _OPENERS[chosen](p, limits or IngestLimits(), **given)
