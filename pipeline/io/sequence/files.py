"""Per-file readers and writers of a sequence folder (layout in :mod:`pipeline.io.sequence.folder`),
and :class:`SequenceFolder`, an opened folder whose frames load lazily through :func:`read_frame`.

Each reader validates one file and raises ``ValueError`` naming the file (and line) and the
problem; each writer writes atomically and durably (:func:`pipeline.store.atomic.write_atomic`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from pipeline.geometry.transforms import poses_to_rows, rows_to_poses
from pipeline.io.sequence.records import Calibration, Frame, GroundTruth, TreeRecord
from pipeline.store.atomic import write_atomic

CALIBRATION_FILE = "calibration.yaml"
POSES_FILE = "poses.txt"
POINTCLOUD_DIR = "pointcloud"
TREES_FILE = "ground_truth/trees.csv"
POSES_TRUE_FILE = "ground_truth/poses_true.txt"
METADATA_FILE = "sequence.json"
TREES_CSV_HEADER = ("tree_id", "x", "y", "dbh_m", "height_m", "lean_deg", "lean_azimuth_deg")
_CALIBRATION_KEYS = ("fx", "fy", "cx", "cy", "image_width", "image_height", "baseline")


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def frame_path(root: Path, index: int) -> Path:
    """Path of frame ``index`` (0-based) in the sequence folder ``root``."""
    if index < 0 or index > 999_999:
        raise ValueError(f"frame index must be in 0..999999, got {index}")
    return Path(root) / POINTCLOUD_DIR / f"{index:06d}.npz"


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
    write_atomic(path, yaml.safe_dump(data, sort_keys=False).encode())
    return path


def write_poses(path: Path, timestamps_s: npt.ArrayLike, poses_c2w: npt.ArrayLike) -> Path:
    """Write poses as ``t tx ty tz qx qy qz qw`` lines (format of ``poses.txt``).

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
    return write_atomic(Path(path), text.encode())


def write_trees_csv(path: Path, trees: Sequence[TreeRecord]) -> Path:
    """Write ground-truth trees as ``trees.csv`` (header ``TREES_CSV_HEADER``)."""
    ids = [t.tree_id for t in trees]
    if len(set(ids)) != len(ids):
        raise ValueError("tree ids must be unique")

    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(TREES_CSV_HEADER)
    for t in trees:
        values = (t.x_m, t.y_m, t.dbh_m, t.height_m, t.lean_deg, t.lean_azimuth_deg)
        writer.writerow([int(t.tree_id), *(repr(float(v)) for v in values)])
    return write_atomic(Path(path), text.getvalue().encode())


def write_frame(path: Path, frame: Frame, *, compress: bool = False) -> Path:
    """Write one frame as ``.npz`` (atomically and durably).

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

    return write_atomic(Path(path), save)


def write_metadata(root: Path, metadata: Mapping[str, Any]) -> Path:
    """Write ``sequence.json`` (a JSON object) into ``root``."""
    text = json.dumps(dict(metadata), indent=2, sort_keys=True) + "\n"
    path = Path(root) / METADATA_FILE
    return write_atomic(path, text.encode())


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
    return _validated_frame(path, arrays, image_hw)


def check_frame_file(path: Path, *, image_hw: tuple[int, int] | None = None) -> None:
    """Validate a frame ``.npz`` from its array headers only (no array data is read).

    Catches what :func:`read_frame` would (missing or truncated file, no ``points``, wrong dtypes
    or shapes, a size that differs from the calibration) at the cost of a few hundred bytes per
    file, so a whole sequence can be checked before an ingest is queued.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: missing frame file")
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with archive.open(info) as member:
                    major, _minor = np.lib.format.read_magic(member)
                    read_header = (
                        np.lib.format.read_array_header_1_0
                        if major == 1
                        else np.lib.format.read_array_header_2_0
                    )
                    shape, _fortran, dtype = read_header(member)
                    header_bytes = member.tell()
                expected = header_bytes + int(np.prod(shape)) * dtype.itemsize
                if info.file_size != expected:
                    raise ValueError(f"array {info.filename} holds {info.file_size} bytes, "
                                     f"its header needs {expected}")  # fmt: skip
                arrays[info.filename[:-4]] = np.empty(shape, dtype=dtype)  # no memory touched
    except (OSError, EOFError, zipfile.BadZipFile, ValueError) as exc:
        raise ValueError(f"{path}: unreadable frame file ({exc})") from exc
    _validated_frame(path, arrays, image_hw)


def _validated_frame(
    path: Path, arrays: dict[str, np.ndarray], image_hw: tuple[int, int] | None
) -> Frame:
    """The frame of ``arrays`` (read from ``path``), checked; ``ValueError`` naming the file."""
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


@dataclass(frozen=True, eq=False)
class SequenceFolder:
    """A validated sequence folder (see :mod:`pipeline.io.sequence.folder`); frames load lazily.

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
