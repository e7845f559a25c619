"""Sequence folder: the on-disk format of one stereo recording (real or simulated).

Layout
------
::

    <root>/
        calibration.yaml              required
        poses.txt                     required
        pointcloud/NNNNNN.npz         required, one file per line of poses.txt
        ground_truth/trees.csv        optional (simulated data)
        ground_truth/poses_true.txt   optional (simulated data)
        sequence.json                 optional metadata
        left/ right/ depth/ map.ply   optional, not read yet

Any other file or folder is ignored by the reader.

``calibration.yaml``
    A YAML mapping (read with ``yaml.safe_load``) with the keys ``fx``, ``fy`` (focal lengths,
    pixels, > 0), ``cx``, ``cy`` (principal point, pixels), ``image_width``, ``image_height``
    (integers, pixels, > 0) and ``baseline`` (stereo baseline, metres, > 0). Extra keys are
    ignored. These are the intrinsics of the (left) camera whose pixels the organized clouds
    follow.

``poses.txt``
    One line per frame, ``t tx ty tz qx qy qz qw``, whitespace separated: ``t`` is the
    timestamp in seconds (strictly increasing), ``tx ty tz`` the camera position in the world
    frame (metres) and ``qx qy qz qw`` the camera-to-world rotation as a Hamilton unit
    quaternion, scalar last. The quaternion is normalised on reading; a zero quaternion is an
    error. Blank lines and lines starting with ``#`` are skipped. Line ``i`` (counting only pose
    lines, from 0) is the pose of ``pointcloud/{i:06d}.npz``. The camera frame is x forward,
    y left, z up; the world frame is z up.

``pointcloud/NNNNNN.npz``
    NumPy ``.npz`` archives named by the 0-based frame index with six digits (``000000.npz``,
    ``000001.npz``, ...); indices must be exactly ``0 .. N-1`` for the ``N`` poses. Arrays:

    - ``points`` (required): float32, either organized ``(image_height, image_width, 3)`` or
      unorganized ``(N, 3)``; camera-frame coordinates in metres (x forward, y left, z up);
      NaN where a pixel has no depth.
    - ``colors`` (optional): uint8 RGB with the same leading shape as ``points`` plus ``3``.
    - ``instance`` (optional, simulator): int32 with the leading shape of ``points``; the
      ground-truth tree id of the trunk or branch seen in that pixel, ``-1`` for none.
    - ``semantic`` (optional, simulator): uint8 with the leading shape of ``points``; the
      surface class (0 sky/none, 1 ground, 2 trunk, 3 branch, 4 foliage, 5 bush, 6 log).

``ground_truth/trees.csv``
    CSV with the header ``tree_id,x,y,dbh_m,height_m,lean_deg,lean_azimuth_deg``: integer
    unique id (the value used in ``instance``), stem base position in the world frame (metres,
    where the trunk axis meets the ground), diameter at breast height (metres, measured
    perpendicular to the axis at 1.3 m above the local ground), height of the top above the base
    (metres), lean from vertical (degrees) and lean azimuth (degrees, counter-clockwise from the
    world +x axis).

``ground_truth/poses_true.txt``
    The true poses in the format of ``poses.txt`` (``poses.txt`` may hold drifted estimates);
    it must have as many lines as ``poses.txt``.

``sequence.json``
    A JSON object with free-form metadata; the simulator writes ``seed``, ``config`` and
    ``software_version``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
from scipy.spatial.transform import Rotation

CALIBRATION_FILE = "calibration.yaml"
POSES_FILE = "poses.txt"
POINTCLOUD_DIR = "pointcloud"
TREES_FILE = "ground_truth/trees.csv"
POSES_TRUE_FILE = "ground_truth/poses_true.txt"
METADATA_FILE = "sequence.json"
TREES_CSV_HEADER = ("tree_id", "x", "y", "dbh_m", "height_m", "lean_deg", "lean_azimuth_deg")
_FRAME_NAME = re.compile(r"^(\d{6})\.npz$")
_CALIBRATION_KEYS = ("fx", "fy", "cx", "cy", "image_width", "image_height", "baseline")
_ORTHONORMAL_TOL = 1e-6


# --------------------------------------------------------------------------------------------
# Quaternions and poses
# --------------------------------------------------------------------------------------------


def quat_xyzw_to_matrix(quat_xyzw: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Convert Hamilton quaternions (scalar last) to rotation matrices.

    Parameters
    ----------
    quat_xyzw : array-like of shape (..., 4)
        Quaternions ``qx qy qz qw``; normalised here, need not be unit.

    Returns
    -------
    ndarray of shape (..., 3, 3), float64
        Rotation matrices ``R`` such that ``v_world = R @ v_local``.

    Raises
    ------
    ValueError
        If the shape is wrong, a value is not finite, or a quaternion has zero norm.
    """
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternions must have shape (..., 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("quaternions must be finite")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("quaternion with zero norm")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    rot = np.empty((*q.shape[:-1], 3, 3), dtype=np.float64)
    rot[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    rot[..., 0, 1] = 2.0 * (x * y - z * w)
    rot[..., 0, 2] = 2.0 * (x * z + y * w)
    rot[..., 1, 0] = 2.0 * (x * y + z * w)
    rot[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    rot[..., 1, 2] = 2.0 * (y * z - x * w)
    rot[..., 2, 0] = 2.0 * (x * z - y * w)
    rot[..., 2, 1] = 2.0 * (y * z + x * w)
    rot[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return rot


def matrix_to_quat_xyzw(rotation: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Convert rotation matrices to unit Hamilton quaternions (scalar last, ``qw >= 0``).

    Parameters
    ----------
    rotation : array-like of shape (..., 3, 3)
        Proper rotation matrices (orthonormal within 1e-6, determinant +1).

    Returns
    -------
    ndarray of shape (..., 4), float64
        ``qx qy qz qw`` with ``qw >= 0``.

    Raises
    ------
    ValueError
        If the shape is wrong or a matrix is not a proper rotation.
    """
    rot = np.asarray(rotation, dtype=np.float64)
    if rot.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {rot.shape}")
    _check_rotations(rot, "rotation")
    flat = rot.reshape(-1, 3, 3)
    quat = Rotation.from_matrix(flat).as_quat()
    quat = np.where(quat[:, 3:4] < 0.0, -quat, quat)
    return np.asarray(quat.reshape((*rot.shape[:-2], 4)), dtype=np.float64)


def _check_rotations(rot: npt.NDArray[np.float64], what: str) -> None:
    if not np.all(np.isfinite(rot)):
        raise ValueError(f"{what}: matrices must be finite")
    gram = np.einsum("...ji,...jk->...ik", rot, rot)
    if np.any(np.abs(gram - np.eye(3)) > _ORTHONORMAL_TOL) or np.any(np.linalg.det(rot) < 0):
        raise ValueError(f"{what}: not a proper rotation matrix (orthonormal, det +1)")


def poses_to_rows(timestamps_s: npt.ArrayLike, poses_c2w: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Convert timestamps and 4x4 poses to ``t tx ty tz qx qy qz qw`` rows.

    Parameters
    ----------
    timestamps_s : array-like of shape (N,)
        Seconds, strictly increasing.
    poses_c2w : array-like of shape (N, 4, 4)
        Camera-to-world homogeneous transforms.

    Returns
    -------
    ndarray of shape (N, 8), float64
    """
    times = np.asarray(timestamps_s, dtype=np.float64)
    poses = np.asarray(poses_c2w, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or times.shape != (poses.shape[0],):
        raise ValueError(
            f"need timestamps (N,) and poses (N, 4, 4), got {times.shape} and {poses.shape}"
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(poses))):
        raise ValueError("timestamps and poses must be finite")
    if np.any(np.diff(times) <= 0.0):
        raise ValueError("timestamps must be strictly increasing")
    if not np.allclose(poses[:, 3, :], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError("poses must have last row [0, 0, 0, 1]")
    quat = matrix_to_quat_xyzw(poses[:, :3, :3])
    return np.column_stack([times, poses[:, :3, 3], quat])


def rows_to_poses(rows: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Convert ``t tx ty tz qx qy qz qw`` rows (N, 8) to camera-to-world poses (N, 4, 4)."""
    arr = np.asarray(rows, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 8:
        raise ValueError(f"pose rows must have shape (N, 8), got {arr.shape}")
    poses = np.zeros((arr.shape[0], 4, 4), dtype=np.float64)
    poses[:, :3, :3] = quat_xyzw_to_matrix(arr[:, 4:8])
    poses[:, :3, 3] = arr[:, 1:4]
    poses[:, 3, 3] = 1.0
    return poses


# --------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    """Intrinsics of the camera whose pixels the organized point clouds follow.

    Parameters
    ----------
    fx_px, fy_px : float
        Focal lengths in pixels, > 0.
    cx_px, cy_px : float
        Principal point in pixels.
    image_width_px, image_height_px : int
        Image size in pixels, > 0.
    baseline_m : float
        Stereo baseline in metres, > 0.
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    image_width_px: int
    image_height_px: int
    baseline_m: float

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "cx_px", "cy_px", "baseline_m"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if self.fx_px <= 0 or self.fy_px <= 0:
            raise ValueError(f"focal lengths must be > 0, got fx={self.fx_px}, fy={self.fy_px}")
        if self.baseline_m <= 0:
            raise ValueError(f"baseline_m must be > 0, got {self.baseline_m}")
        for name in ("image_width_px", "image_height_px"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")


@dataclass(frozen=True)
class TreeRecord:
    """Ground truth of one tree (one row of ``ground_truth/trees.csv``).

    Parameters
    ----------
    tree_id : int
        Unique id, >= 0; the value in the per-pixel ``instance`` arrays.
    x_m, y_m : float
        Stem base (trunk axis at the ground) in the world frame, metres.
    dbh_m : float
        Diameter at breast height (1.3 m above local ground), metres, > 0.
    height_m : float
        Height of the top above the base, metres, > 0.
    lean_deg : float
        Lean of the trunk axis from vertical, degrees, in [0, 90).
    lean_azimuth_deg : float
        Direction of the lean, degrees counter-clockwise from world +x.
    """

    tree_id: int
    x_m: float
    y_m: float
    dbh_m: float
    height_m: float
    lean_deg: float
    lean_azimuth_deg: float

    def __post_init__(self) -> None:
        if isinstance(self.tree_id, bool) or not isinstance(self.tree_id, int | np.integer):
            raise ValueError(f"tree_id must be an integer, got {self.tree_id!r}")
        if self.tree_id < 0:
            raise ValueError(f"tree_id must be >= 0, got {self.tree_id}")
        values = (self.x_m, self.y_m, self.dbh_m, self.height_m, self.lean_deg)
        if not all(math.isfinite(v) for v in (*values, self.lean_azimuth_deg)):
            raise ValueError(f"tree {self.tree_id}: values must be finite")
        if self.dbh_m <= 0 or self.height_m <= 0:
            raise ValueError(f"tree {self.tree_id}: dbh_m and height_m must be > 0")
        if not 0.0 <= self.lean_deg < 90.0:
            raise ValueError(f"tree {self.tree_id}: lean_deg must be in [0, 90)")


@dataclass(frozen=True, eq=False)
class Frame:
    """One point cloud frame.

    Parameters
    ----------
    points : ndarray of shape (H, W, 3) or (N, 3), float32
        Camera-frame points in metres (x forward, y left, z up), NaN where no depth.
    colors : ndarray of shape points.shape, uint8, optional
        RGB colours.
    instance : ndarray of shape points.shape[:-1], int32, optional
        Ground-truth tree id per point, -1 for none (simulator).
    semantic : ndarray of shape points.shape[:-1], uint8, optional
        Surface class per point (simulator; see the module docstring).
    """

    points: npt.NDArray[np.float32]
    colors: npt.NDArray[np.uint8] | None = None
    instance: npt.NDArray[np.int32] | None = None
    semantic: npt.NDArray[np.uint8] | None = None

    def __post_init__(self) -> None:
        points = self.points
        if not isinstance(points, np.ndarray) or points.dtype != np.float32:
            dtype = getattr(points, "dtype", type(points).__name__)
            raise ValueError(f"'points' must be a float32 array, got {dtype}")
        if not (points.ndim in (2, 3) and points.shape[-1] == 3):
            raise ValueError(f"'points' must have shape (H, W, 3) or (N, 3), got {points.shape}")
        lead = points.shape[:-1]
        optional = (
            ("colors", self.colors, np.uint8, (*lead, 3)),
            ("instance", self.instance, np.int32, lead),
            ("semantic", self.semantic, np.uint8, lead),
        )
        for name, arr, dtype, shape in optional:
            if arr is None:
                continue
            if not isinstance(arr, np.ndarray) or arr.dtype != dtype:
                got = getattr(arr, "dtype", type(arr).__name__)
                raise ValueError(f"'{name}' must be a {np.dtype(dtype).name} array, got {got}")
            if arr.shape != shape:
                raise ValueError(f"'{name}' must have shape {shape}, got {arr.shape}")

    @property
    def organized(self) -> bool:
        """True for an (H, W, 3) cloud."""
        return self.points.ndim == 3


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Simulator ground truth found in ``ground_truth/`` (each part optional).

    Parameters
    ----------
    trees : tuple of TreeRecord or None
        Content of ``trees.csv``.
    timestamps_s : ndarray of shape (N,) or None
        Timestamps of ``poses_true.txt``, seconds.
    poses_true : ndarray of shape (N, 4, 4), float64, or None
        True camera-to-world poses.
    """

    trees: tuple[TreeRecord, ...] | None
    timestamps_s: npt.NDArray[np.float64] | None
    poses_true: npt.NDArray[np.float64] | None


@dataclass(frozen=True, eq=False)
class SequenceFolder:
    """A validated sequence folder (see the module docstring); frames are loaded lazily.

    Parameters
    ----------
    root : Path
        Folder path.
    calibration : Calibration
        From ``calibration.yaml``.
    timestamps_s : ndarray of shape (N,), float64
        Frame timestamps, seconds, strictly increasing.
    poses : ndarray of shape (N, 4, 4), float64
        Camera-to-world poses from ``poses.txt``.
    frame_paths : tuple of Path, length N
        ``pointcloud/NNNNNN.npz`` files in frame order.
    ground_truth : GroundTruth or None
        Present when ``ground_truth/`` holds ``trees.csv`` or ``poses_true.txt``.
    metadata : dict or None
        Content of ``sequence.json``.
    """

    root: Path
    calibration: Calibration
    timestamps_s: npt.NDArray[np.float64]
    poses: npt.NDArray[np.float64]
    frame_paths: tuple[Path, ...]
    ground_truth: GroundTruth | None
    metadata: dict[str, Any] | None

    def __len__(self) -> int:
        return len(self.frame_paths)

    def load_frame(self, index: int) -> Frame:
        """Load and validate frame ``index`` (0-based); raises ValueError naming the file."""
        if not 0 <= index < len(self.frame_paths):
            raise IndexError(f"frame index {index} out of range 0..{len(self.frame_paths) - 1}")
        hw = (self.calibration.image_height_px, self.calibration.image_width_px)
        return read_frame(self.frame_paths[index], image_hw=hw)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def frame_path(root: Path, index: int) -> Path:
    """Path of frame ``index`` (0-based) in the sequence folder ``root``."""
    if index < 0 or index > 999_999:
        raise ValueError(f"frame index must be in 0..999999, got {index}")
    return Path(root) / POINTCLOUD_DIR / f"{index:06d}.npz"


def _atomic_write(path: Path, write: Any, mode: str = "w") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as handle:
            write(handle)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_calibration(root: Path, calibration: Calibration) -> Path:
    """Write ``calibration.yaml`` into ``root``; returns its path."""
    data = {
        "fx": float(calibration.fx_px),
        "fy": float(calibration.fy_px),
        "cx": float(calibration.cx_px),
        "cy": float(calibration.cy_px),
        "image_width": int(calibration.image_width_px),
        "image_height": int(calibration.image_height_px),
        "baseline": float(calibration.baseline_m),
    }
    path = Path(root) / CALIBRATION_FILE
    _atomic_write(path, lambda f: yaml.safe_dump(data, f, sort_keys=False))
    return path


def write_poses(path: Path, timestamps_s: npt.ArrayLike, poses_c2w: npt.ArrayLike) -> Path:
    """Write poses as ``t tx ty tz qx qy qz qw`` lines (see the module docstring).

    Parameters
    ----------
    path : Path
        Output file (e.g. ``root / "poses.txt"``).
    timestamps_s : array-like of shape (N,)
        Seconds, strictly increasing.
    poses_c2w : array-like of shape (N, 4, 4)
        Camera-to-world transforms with proper rotations.
    """
    rows = poses_to_rows(timestamps_s, poses_c2w)
    text = "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in rows)
    _atomic_write(Path(path), lambda f: f.write(text))
    return Path(path)


def write_trees_csv(path: Path, trees: Sequence[TreeRecord]) -> Path:
    """Write ground-truth trees as ``trees.csv`` (header ``TREES_CSV_HEADER``)."""
    ids = [t.tree_id for t in trees]
    if len(set(ids)) != len(ids):
        raise ValueError("tree ids must be unique")

    def write(handle: Any) -> None:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(TREES_CSV_HEADER)
        for t in trees:
            values = (t.x_m, t.y_m, t.dbh_m, t.height_m, t.lean_deg, t.lean_azimuth_deg)
            writer.writerow([int(t.tree_id), *(repr(float(v)) for v in values)])

    _atomic_write(Path(path), write)
    return Path(path)


def write_frame(path: Path, frame: Frame, *, compress: bool = False) -> Path:
    """Write one frame as ``.npz`` (atomically: temporary file, then rename).

    Parameters
    ----------
    path : Path
        Usually ``frame_path(root, index)``.
    frame : Frame
        Arrays to store; ``None`` members are omitted.
    compress : bool, default=False
        Use ``np.savez_compressed`` (smaller, slower).
    """
    arrays: dict[str, Any] = {"points": frame.points}
    for name in ("colors", "instance", "semantic"):
        value = getattr(frame, name)
        if value is not None:
            arrays[name] = value

    def save(handle: Any) -> None:
        if compress:
            np.savez_compressed(handle, **arrays)
        else:
            np.savez(handle, **arrays)

    _atomic_write(Path(path), save, mode="wb")
    return Path(path)


def write_metadata(root: Path, metadata: Mapping[str, Any]) -> Path:
    """Write ``sequence.json`` (a JSON object) into ``root``."""
    text = json.dumps(dict(metadata), indent=2, sort_keys=True) + "\n"
    path = Path(root) / METADATA_FILE
    _atomic_write(path, lambda f: f.write(text))
    return path


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


def read_calibration(path: Path) -> Calibration:
    """Read and validate ``calibration.yaml``; errors name the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: missing calibration file")
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(
            f"{path}: expected a YAML mapping with keys {', '.join(_CALIBRATION_KEYS)}"
        )
    missing = [k for k in _CALIBRATION_KEYS if k not in data]
    if missing:
        raise ValueError(f"{path}: missing key(s) {', '.join(missing)}")
    for key in _CALIBRATION_KEYS:
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{path}: key '{key}' must be a number, got {value!r}")
    for key in ("image_width", "image_height"):
        value = data[key]
        if not float(value).is_integer():
            raise ValueError(f"{path}: key '{key}' must be an integer, got {value!r}")
    try:
        return Calibration(
            fx_px=float(data["fx"]),
            fy_px=float(data["fy"]),
            cx_px=float(data["cx"]),
            cy_px=float(data["cy"]),
            image_width_px=int(data["image_width"]),
            image_height_px=int(data["image_height"]),
            baseline_m=float(data["baseline"]),
        )
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def read_poses(path: Path) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Read a poses file; returns ``(timestamps_s (N,), poses_c2w (N, 4, 4))``.

    Raises ValueError naming the file and line for a missing file, a wrong number of columns,
    a non-numeric or non-finite value, a zero quaternion, non-increasing timestamps or no poses.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: missing poses file")
    rows: list[list[float]] = []
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text file ({exc})") from exc
    for number, line in enumerate(lines, start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.split()
        if len(fields) != 8:
            raise ValueError(
                f"{path}, line {number}: expected 8 values 't tx ty tz qx qy qz qw', "
                f"got {len(fields)}"
            )
        try:
            values = [float(f) for f in fields]
        except ValueError as exc:
            raise ValueError(f"{path}, line {number}: not a number ({exc})") from exc
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"{path}, line {number}: NaN or infinite value")
        if math.fsum(v * v for v in values[4:]) < 1e-12:
            raise ValueError(f"{path}, line {number}: quaternion has zero norm")
        if rows and values[0] <= rows[-1][0]:
            raise ValueError(
                f"{path}, line {number}: timestamp {values[0]!r} is not greater than the "
                f"previous {rows[-1][0]!r} (timestamps must be strictly increasing)"
            )
        rows.append(values)
    if not rows:
        raise ValueError(f"{path}: no poses")
    arr = np.asarray(rows, dtype=np.float64)
    return arr[:, 0].copy(), rows_to_poses(arr)


def read_trees_csv(path: Path) -> tuple[TreeRecord, ...]:
    """Read ``ground_truth/trees.csv``; errors name the file and line."""
    path = Path(path)
    try:
        with path.open(newline="") as handle:
            table = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read ({exc})") from exc
    if not table or tuple(c.strip() for c in table[0]) != TREES_CSV_HEADER:
        raise ValueError(f"{path}: header must be {','.join(TREES_CSV_HEADER)}")
    trees: list[TreeRecord] = []
    seen: set[int] = set()
    for number, row in enumerate(table[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(TREES_CSV_HEADER):
            raise ValueError(
                f"{path}, line {number}: expected {len(TREES_CSV_HEADER)} columns, got {len(row)}"
            )
        try:
            tree = TreeRecord(int(row[0]), *(float(c) for c in row[1:]))
        except ValueError as exc:
            raise ValueError(f"{path}, line {number}: {exc}") from exc
        if tree.tree_id in seen:
            raise ValueError(f"{path}, line {number}: duplicate tree_id {tree.tree_id}")
        seen.add(tree.tree_id)
        trees.append(tree)
    return tuple(trees)


def read_frame(path: Path, *, image_hw: tuple[int, int] | None = None) -> Frame:
    """Load and validate one ``.npz`` frame.

    Parameters
    ----------
    path : Path
        The ``.npz`` file.
    image_hw : tuple of int, optional
        ``(image_height, image_width)`` that an organized cloud must match.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: missing frame file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: unreadable frame file ({exc})") from exc
    if "points" not in arrays:
        raise ValueError(f"{path}: no 'points' array (found {sorted(arrays)})")
    try:
        frame = Frame(
            points=arrays["points"],
            colors=arrays.get("colors"),
            instance=arrays.get("instance"),
            semantic=arrays.get("semantic"),
        )
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    if frame.organized and image_hw is not None and frame.points.shape[:2] != image_hw:
        raise ValueError(
            f"{path}: organized 'points' has shape {frame.points.shape} but calibration.yaml "
            f"says image_height x image_width = {image_hw[0]} x {image_hw[1]}"
        )
    return frame


def _frame_files(root: Path, n_poses: int) -> tuple[Path, ...]:
    folder = root / POINTCLOUD_DIR
    if not folder.is_dir():
        raise ValueError(f"{folder}: missing point cloud folder")
    indices = sorted(int(m.group(1)) for p in folder.iterdir() if (m := _FRAME_NAME.match(p.name)))
    if len(indices) != n_poses:
        raise ValueError(
            f"{folder}: {len(indices)} frame files (NNNNNN.npz) but {root / POSES_FILE} has "
            f"{n_poses} poses"
        )
    for expected, index in enumerate(indices):
        if index != expected:
            raise ValueError(f"{frame_path(root, expected)}: missing frame file")
    return tuple(frame_path(root, i) for i in range(n_poses))


def read_sequence_folder(path: Path) -> SequenceFolder:
    """Read and validate a sequence folder (see the module docstring).

    Frames are only listed here; ``SequenceFolder.load_frame`` loads and checks their arrays.

    Raises
    ------
    ValueError
        With a message naming the offending file, for a missing folder or calibration,
        bad or missing YAML keys, a non-positive focal length, malformed poses (NaN or inf,
        wrong column count, non-increasing timestamps), a frame/pose count mismatch, a
        missing frame file, or malformed ground truth or metadata.
    """
    root = Path(path)
    if not root.is_dir():
        raise ValueError(f"{root}: not a sequence folder (no such directory)")
    calibration = read_calibration(root / CALIBRATION_FILE)
    timestamps, poses = read_poses(root / POSES_FILE)
    frames = _frame_files(root, len(timestamps))

    trees_path, true_path = root / TREES_FILE, root / POSES_TRUE_FILE
    ground_truth = None
    if trees_path.is_file() or true_path.is_file():
        trees = read_trees_csv(trees_path) if trees_path.is_file() else None
        true_times, true_poses = read_poses(true_path) if true_path.is_file() else (None, None)
        if true_times is not None and len(true_times) != len(timestamps):
            raise ValueError(
                f"{true_path}: {len(true_times)} poses but {root / POSES_FILE} has "
                f"{len(timestamps)}"
            )
        ground_truth = GroundTruth(trees, true_times, true_poses)

    metadata = None
    meta_path = root / METADATA_FILE
    if meta_path.is_file():
        try:
            metadata = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{meta_path}: not valid JSON ({exc})") from exc
        if not isinstance(metadata, dict):
            raise ValueError(f"{meta_path}: expected a JSON object")
    return SequenceFolder(root, calibration, timestamps, poses, frames, ground_truth, metadata)
