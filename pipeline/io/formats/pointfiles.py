"""Point cloud files: per-frame ``.ply`` / ``.pcd`` / ``.las`` / ``.laz`` and fused ``map.ply``.

Per-frame files
---------------
:func:`read_point_file` reads one frame. The points of a per-frame file are taken to be in the
camera frame (x forward, y left, z up, metres); no axis conversion is applied. Clouds are
unorganized, ``(N, 3)``. NaN coordinates are kept (open3d is asked not to drop them).

- ``.ply`` / ``.pcd``: read with open3d; colours (when present) become uint8 RGB.
- ``.las`` / ``.laz``: read with laspy; ``x y z`` are the scaled coordinates (scale and offset
  applied). When the point format has ``red green blue`` they become uint8 RGB: 16-bit values
  are divided by 257 and rounded; when no channel exceeds 255 the file is taken to store 8-bit
  values in the 16-bit fields (a common writer habit) and they are used as they are.

Point-file folder
-----------------
:class:`PointFileFolderSource` opens a folder of per-frame files::

    <root>/
        poses.txt          required, one ``t tx ty tz qx qy qz qw`` line per frame
        frame_0.ply        per-frame files, all with the same extension
        frame_1.ply        (.ply, .pcd, .las or .laz), in natural name order
        ...                (frame_2 before frame_10)
        map.ply            optional fused map, not a frame (see read_map_ply)

Line ``i`` of ``poses.txt`` is the pose (``T_world_camera``) of the ``i``-th file in that order.

Fused map
---------
:func:`read_map_ply` reads a fused map. The paper's code writes ``map.obj`` that is really PLY,
so the file is recognised by its ``ply`` magic line, whatever its extension.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import numpy.typing as npt

from pipeline.ingest.headers import check_point_files, point_file_count
from pipeline.ingest.limits import IngestLimits
from pipeline.io.sequence.folder import POSES_FILE, Calibration, Frame, read_poses

__all__ = [
    "MAP_FILE",
    "POINT_FILE_EXTENSIONS",
    "PointFileFolderSource",
    "cloud_header_point_count",
    "natural_key",
    "read_cloud_file",
    "read_map_ply",
    "read_point_file",
]

POINT_FILE_EXTENSIONS = (".ply", ".pcd", ".las", ".laz")
MAP_FILE = "map.ply"
_OPEN3D_EXTENSIONS = (".ply", ".pcd")
_LAS_EXTENSIONS = (".las", ".laz")
_DIGITS = re.compile(r"(\d+)")


# --------------------------------------------------------------------------------------------
# Single files
# --------------------------------------------------------------------------------------------


def read_point_file(path: Path) -> Frame:
    """Read one per-frame point file as a :class:`Frame` in the camera frame.

    Parameters
    ----------
    path : Path
        A ``.ply``, ``.pcd``, ``.las`` or ``.laz`` file (extension case-insensitive). Its points
        are taken to be camera-frame coordinates in metres (x forward, y left, z up).

    Returns
    -------
    Frame
        ``points`` float32 of shape (N, 3); ``colors`` uint8 of shape (N, 3) when the file has
        colours, else None.

    Raises
    ------
    ValueError
        Naming the file, for a missing file, an unknown extension, an unreadable or empty file.
    """
    path = Path(path)
    points64, colors = read_cloud_file(path)
    points = np.ascontiguousarray(points64, dtype=np.float32)
    try:
        return Frame(points=points, colors=colors)
    except ValueError as exc:  # pragma: no cover - shapes and dtypes are built above
        raise ValueError(f"{path}: {exc}") from exc


def read_cloud_file(
    path: Path,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8] | None]:
    """Read any point file (``.ply``, ``.pcd``, ``.las``, ``.laz``) at full precision.

    Parameters
    ----------
    path : Path
        The file; the extension (case-insensitive) picks the reader.

    Returns
    -------
    points : ndarray of shape (N, 3), float64
        Coordinates as stored (LAS: scale and offset applied), metres; georeferenced clouds keep
        their precision (float32 would round UTM coordinates to decimetres).
    colors : ndarray of shape (N, 3), uint8, or None
        RGB colours when the file has them (see the module docstring for 16-bit LAS colours).

    Raises
    ------
    ValueError
        Naming the file, for a missing file, an unknown extension, an unreadable or empty file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in POINT_FILE_EXTENSIONS:
        raise ValueError(
            f"{path}: unknown point file extension {path.suffix!r} "
            f"(expected one of {', '.join(POINT_FILE_EXTENSIONS)})"
        )
    if not path.is_file():
        raise ValueError(f"{path}: missing point file")
    if suffix in _LAS_EXTENSIONS:
        return _read_las(path)
    points, colors = _read_open3d(path, fmt=suffix[1:])
    return points.astype(np.float64), colors


def cloud_header_point_count(path: Path) -> int | None:
    """The point count a point file's header claims, read without loading the points.

    LAS/LAZ: the header's point count; PLY: ``element vertex N``; PCD: ``POINTS N`` (the readers of
    :mod:`pipeline.ingest.headers`). None when a PLY or PCD header does not say (the caller then
    checks after reading). ``ValueError`` naming the file for an unreadable LAS header.
    """
    try:
        return point_file_count(path)
    except ValueError:
        if Path(path).suffix.lower() in _LAS_EXTENSIONS:
            raise
        return None


def read_map_ply(path: Path) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None]:
    """Read a fused point cloud map stored as PLY (``map.ply``, or the paper code's ``map.obj``).

    Parameters
    ----------
    path : Path
        Any file whose first line is the PLY magic ``ply``; the extension is not looked at.

    Returns
    -------
    points : ndarray of shape (N, 3), float32
        World-frame coordinates, metres.
    colors : ndarray of shape (N, 3), uint8, or None
        RGB colours when the file has them.

    Raises
    ------
    ValueError
        Naming the file, for a missing file, a file that is not PLY, or an unreadable or empty
        one.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: missing map file")
    try:
        with path.open("rb") as handle:
            magic = handle.readline(8)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read map file ({exc})") from exc
    if magic.rstrip(b"\r\n") != b"ply":
        raise ValueError(f"{path}: not a PLY file (its first line is not the 'ply' magic)")
    return _read_open3d(path, fmt="ply")


def _read_open3d(
    path: Path, *, fmt: str
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None]:
    # open3d returns an empty cloud (and logs a warning) instead of raising for a broken file;
    # the warning is silenced here because the empty result becomes our own error.
    import open3d as o3d  # imported here: it costs ~250 MB in every process that loads it

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.io.read_point_cloud(
            path, format=fmt, remove_nan_points=False, remove_infinite_points=False
        )
    points = np.asarray(cloud.points, dtype=np.float32).reshape(-1, 3)
    if len(points) == 0:
        raise ValueError(f"{path}: no points read (the file is empty or not a valid {fmt} file)")
    colors = None
    if cloud.has_colors():
        unit = np.asarray(cloud.colors, dtype=np.float64).reshape(-1, 3)
        colors = np.clip(np.rint(unit * 255.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(points), colors


def _read_las(path: Path) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8] | None]:
    import laspy

    try:
        las = laspy.read(path)
    except (laspy.errors.LaspyException, OSError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{path}: not a readable LAS/LAZ file ({exc})") from exc
    points = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]).astype(
        np.float64
    )
    if len(points) == 0:
        raise ValueError(f"{path}: no points")
    names = set(las.point_format.dimension_names)
    colors = None
    if {"red", "green", "blue"} <= names:
        rgb = np.column_stack(
            [np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)]
        ).astype(np.uint32)
        if rgb.max(initial=0) > 255:
            rgb = (rgb + 128) // 257
        colors = rgb.astype(np.uint8)
    return points, colors


# --------------------------------------------------------------------------------------------
# Folder of per-frame files
# --------------------------------------------------------------------------------------------


def natural_key(name: str) -> tuple[tuple[int, str | int], ...]:
    """Sort key ordering digit runs by value: ``frame_2`` before ``frame_10``."""
    parts = _DIGITS.split(name)
    return tuple((1, int(p)) if i % 2 else (0, p.lower()) for i, p in enumerate(parts))


class PointFileFolderSource:
    """A folder of per-frame point files with a ``poses.txt``; a :class:`SequenceSource`.

    Parameters
    ----------
    root : Path
        The folder (see the module docstring for the layout).
    poses_path : Path, optional
        The poses file; default ``root / "poses.txt"``.

    Attributes
    ----------
    format : str
        ``"pointfiles"``.
    root : Path
        The folder.
    calibration : None
        Per-frame files are unorganized; there are no intrinsics.
    timestamps_s : ndarray of shape (N,), float64
        From the poses file, seconds, strictly increasing.
    poses : ndarray of shape (N, 4, 4), float64
        ``T_world_camera`` from the poses file.
    frame_paths : tuple of Path, length N
        The per-frame files in natural name order.

    Raises
    ------
    ValueError
        Naming the folder or file, for a missing folder, no point files, mixed extensions, a
        malformed poses file, or a file count that differs from the pose count.
    """

    format: str = "pointfiles"
    calibration: Calibration | None = None

    def __init__(self, root: Path, *, poses_path: Path | None = None) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"{self.root}: not a point-file folder (no such directory)")
        self.poses_path = Path(poses_path) if poses_path is not None else self.root / POSES_FILE
        files = [
            p
            for p in self.root.iterdir()
            if p.is_file()
            and p.suffix.lower() in POINT_FILE_EXTENSIONS
            and p.name.lower() != MAP_FILE
            and not p.name.startswith(".")
        ]
        if not files:
            raise ValueError(
                f"{self.root}: no point files ({', '.join(POINT_FILE_EXTENSIONS)}) in the folder"
            )
        suffixes = sorted({p.suffix.lower() for p in files})
        if len(suffixes) > 1:
            raise ValueError(
                f"{self.root}: point files must all have the same extension, found "
                f"{', '.join(suffixes)}"
            )
        self.frame_paths: tuple[Path, ...] = tuple(
            sorted(files, key=lambda p: (natural_key(p.name), p.name))
        )
        self.timestamps_s, self.poses = read_poses(self.poses_path)
        if len(self.timestamps_s) != len(self.frame_paths):
            raise ValueError(
                f"{self.root}: {len(self.frame_paths)} point files (*{suffixes[0]}) but "
                f"{self.poses_path} has {len(self.timestamps_s)} poses"
            )

    def __len__(self) -> int:
        return len(self.frame_paths)

    def check_limits(self, limits: IngestLimits) -> None:
        """Points per frame and bytes of the recording, from the files' headers (no points read)."""
        check_point_files(self.root, self.frame_paths, limits)

    def load_frame(self, index: int) -> Frame:
        """Read frame ``index`` (0-based); ``ValueError`` naming the file when it is malformed."""
        if not 0 <= index < len(self.frame_paths):
            raise IndexError(f"frame index {index} out of range 0..{len(self.frame_paths) - 1}")
        return read_point_file(self.frame_paths[index])
