"""Readers for trajectory files (TUM and KITTI odometry) into our pose conventions.

Every reader returns ``(timestamps_s, poses)``: timestamps in seconds, shape (N,), strictly
increasing, and camera-to-world transforms ``T_world_camera`` of shape (N, 4, 4), float64, with the
camera frame x forward, y left, z up (metres). Malformed input raises ``ValueError`` naming the file
(and the line, where there is one) and the problem.

Formats
-------
TUM (``t tx ty tz qx qy qz qw``)
    Whitespace separated, ``#`` comments and blank lines skipped; the rotation is a Hamilton
    quaternion, scalar last. The same line format is used by two kinds of file that differ in the
    camera axes:

    - the paper's / our ``poses.txt``, already in our camera convention: ``convention="camera"``;
    - TUM RGB-D ground truth (``groundtruth.txt``), which is the pose of the *optical* frame of the
      Kinect colour camera (x right, y down, z forward) in the motion-capture world, whose z axis
      is already up: ``convention="optical"``. Only the camera axes are converted,
      ``T_w_c = T_w_o @ C``; the world is kept as it is (``optical_pose_to_camera`` would also
      rotate the world, which is right for KITTI but not for TUM's z-up mocap world).

    There is no default: the two files look identical, so the caller must say which one it has.
KITTI odometry (12 values per line)
    Row-major ``[R | t]`` (3 x 4) of camera 0 in the optical frame of the first camera (x right,
    y down, z forward). Converted with :func:`~pipeline.ingest.source.optical_pose_to_camera`, so
    the world becomes x forward, y left, z up as seen from the first camera (z is "up" as far as the
    first camera was level). Timestamps come from a separate ``times.txt`` (one value per line) or
    a fixed rate. The printed matrices are rounded; rotations within ``rotation_tol`` of
    orthonormal are accepted and projected onto the nearest rotation (SVD).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from pipeline.geometry.transforms import pose_matrix
from pipeline.ingest.source import OPT_TO_CAM, optical_pose_to_camera

PoseFormat = Literal["tum", "kitti"]
Convention = Literal["camera", "optical"]
OnDuplicate = Literal["error", "drop"]
Trajectory = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]

__all__ = [
    "detect_pose_format",
    "read_folder_poses",
    "read_kitti_odometry",
    "read_kitti_times",
    "read_poses_any",
    "read_tum",
]

_COLUMNS: dict[str, int] = {"tum": 8, "kitti": 12}
_DEFAULT_ROTATION_TOL = 1e-4


def _read_rows(path: Path, n_columns: int | None, what: str) -> tuple[np.ndarray, list[int]]:
    """Numeric rows of a whitespace table (``#`` comments skipped) and their 1-based line numbers."""
    if not path.is_file():
        raise ValueError(f"{path}: missing {what} file")
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read {what} file as text ({exc})") from exc
    rows: list[list[float]] = []
    numbers: list[int] = []
    for number, line in enumerate(lines, start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.split()
        if n_columns is not None and len(fields) != n_columns:
            raise ValueError(
                f"{path}, line {number}: expected {n_columns} values per {what} line, "
                f"got {len(fields)}"
            )
        try:
            values = [float(f) for f in fields]
        except ValueError as exc:
            raise ValueError(f"{path}, line {number}: not a number ({exc})") from exc
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"{path}, line {number}: NaN or infinite value")
        rows.append(values)
        numbers.append(number)
    if not rows:
        raise ValueError(f"{path}: empty {what} file (no data lines)")
    return np.asarray(rows, dtype=np.float64), numbers


def _check_times(
    path: Path, times: np.ndarray, numbers: list[int], on_duplicate: OnDuplicate
) -> npt.NDArray[np.bool_]:
    """Mask of rows to keep; raises for decreasing (or, with ``"error"``, repeated) timestamps."""
    keep = np.ones(len(times), dtype=bool)
    last = -math.inf
    for i, t in enumerate(times):
        if t > last:
            last = t
            continue
        if t == last and on_duplicate == "drop":
            keep[i] = False
            continue
        raise ValueError(
            f"{path}, line {numbers[i]}: timestamp {t!r} is not greater than the previous "
            f"{last!r} (timestamps must be strictly increasing"
            + (
                "; pass on_duplicate='drop' to keep the first of repeated timestamps)"
                if t == last
                else ")"
            )
        )
    return keep


def _camera_axes_from_optical(poses_world_optical: np.ndarray) -> npt.NDArray[np.float64]:
    """``T_w_c = T_w_o @ C``: optical camera axes to ours, world unchanged."""
    c = np.eye(4)
    c[:3, :3] = OPT_TO_CAM.T  # p_opt = OPT_TO_CAM.T @ p_cam
    return np.asarray(poses_world_optical @ c, dtype=np.float64)


def read_tum(
    path: Path, *, convention: Convention, on_duplicate: OnDuplicate = "error"
) -> Trajectory:
    """Read a TUM-format trajectory (``t tx ty tz qx qy qz qw`` lines).

    Parameters
    ----------
    path : Path
        The text file; ``#`` comments and blank lines are skipped.
    convention : {"camera", "optical"}
        Axes of the camera the file describes (no default, see the module docstring):
        ``"camera"`` for our / the paper's ``poses.txt`` (x forward, y left, z up, returned as is);
        ``"optical"`` for TUM RGB-D ground truth (x right, y down, z forward), converted.
    on_duplicate : {"error", "drop"}, default="error"
        What to do with a timestamp equal to the previous one (real TUM files have a few):
        raise, or drop the later line. Decreasing timestamps always raise.

    Returns
    -------
    timestamps_s : ndarray of shape (N,), float64
        Seconds, strictly increasing.
    poses : ndarray of shape (N, 4, 4), float64
        ``T_world_camera`` in our camera convention.

    Raises
    ------
    ValueError
        Naming the file (and line): missing or empty file, wrong column count, non-numeric or
        non-finite value, zero quaternion, non-increasing timestamps, unknown convention.
    """
    path = Path(path)
    if convention not in ("camera", "optical"):
        raise ValueError(f"{path}: convention must be 'camera' or 'optical', got {convention!r}")
    rows, numbers = _read_rows(path, _COLUMNS["tum"], "TUM pose ('t tx ty tz qx qy qz qw')")
    for i in np.flatnonzero(np.linalg.norm(rows[:, 4:8], axis=1) < 1e-12):
        raise ValueError(f"{path}, line {numbers[i]}: quaternion has zero norm")
    keep = _check_times(path, rows[:, 0], numbers, on_duplicate)
    rows = rows[keep]
    poses = pose_matrix(rows[:, 1:4], rows[:, 4:8]).reshape(-1, 4, 4)
    if convention == "optical":
        poses = _camera_axes_from_optical(poses)
    return rows[:, 0].copy(), poses


def read_kitti_times(path: Path) -> npt.NDArray[np.float64]:
    """Read a KITTI ``times.txt`` (one timestamp in seconds per line, strictly increasing).

    Returns
    -------
    ndarray of shape (N,), float64
    """
    path = Path(path)
    rows, numbers = _read_rows(path, 1, "timestamp")
    times = rows[:, 0].copy()
    _check_times(path, times, numbers, "error")
    return times


def _nearest_rotations(
    path: Path, rotations: np.ndarray, numbers: list[int], tol: float
) -> npt.NDArray[np.float64]:
    gram = np.einsum("nji,njk->nik", rotations, rotations)
    error = np.abs(gram - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rotations)
    for i in np.flatnonzero((error > tol) | (det <= 0.0)):
        raise ValueError(
            f"{path}, line {numbers[i]}: not a rotation matrix (|R^T R - I| = {error[i]:.3g} "
            f"> {tol:g} or det {det[i]:.6g} <= 0)"
        )
    u, _, vt = np.linalg.svd(rotations)
    return np.asarray(u @ vt, dtype=np.float64)


def read_kitti_odometry(
    path: Path,
    *,
    times_path: Path | None = None,
    rate_hz: float = 10.0,
    rotation_tol: float = _DEFAULT_ROTATION_TOL,
) -> Trajectory:
    """Read KITTI odometry poses (12 values ``[R | t]`` row-major per line), in our conventions.

    Parameters
    ----------
    path : Path
        The poses file (e.g. ``poses/00.txt``): camera 0 (optical) in the first camera's frame.
    times_path : Path, optional
        ``times.txt`` with one timestamp (seconds) per pose. When None, timestamps are
        ``i / rate_hz``.
    rate_hz : float, default=10.0
        Frame rate used when ``times_path`` is None (KITTI records at about 10 Hz), > 0.
    rotation_tol : float, default=1e-4
        Largest accepted ``|R^T R - I|`` entry; accepted rotations are re-orthonormalised.

    Returns
    -------
    timestamps_s : ndarray of shape (N,), float64
    poses : ndarray of shape (N, 4, 4), float64
        ``T_world_camera``, camera x forward, y left, z up; the first KITTI pose (identity)
        stays the identity.

    Raises
    ------
    ValueError
        Naming the file (and line): missing or empty file, wrong column count, non-finite value,
        non-rotation matrix, non-increasing times, times/pose count mismatch, bad ``rate_hz``.
    """
    path = Path(path)
    if not (math.isfinite(rotation_tol) and rotation_tol > 0):
        raise ValueError(f"{path}: rotation_tol must be a positive number, got {rotation_tol!r}")
    rows, numbers = _read_rows(path, _COLUMNS["kitti"], "KITTI pose ('[R | t]', 12 values)")
    matrices = rows.reshape(-1, 3, 4)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :3] = _nearest_rotations(path, matrices[:, :, :3], numbers, rotation_tol)
    poses[:, :3, 3] = matrices[:, :, 3]
    if times_path is not None:
        times = read_kitti_times(Path(times_path))
        if len(times) != len(poses):
            raise ValueError(
                f"{times_path}: {len(times)} timestamps but {path} has {len(poses)} poses"
            )
    else:
        if isinstance(rate_hz, bool) or not (
            isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0
        ):
            raise ValueError(f"{path}: rate_hz must be a positive number, got {rate_hz!r}")
        times = np.arange(len(poses), dtype=np.float64) / float(rate_hz)
    return times, optical_pose_to_camera(poses)


def detect_pose_format(path: Path) -> PoseFormat:
    """``"tum"`` (8 columns) or ``"kitti"`` (12 columns), from the first data line of ``path``.

    Raises
    ------
    ValueError
        Missing or empty file, or a first data line with another column count (names the line).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: missing poses file")
    try:
        with path.open() as handle:
            for number, line in enumerate(handle, start=1):
                stripped = line.strip()
                if not stripped or stripped.startswith("#"):
                    continue
                n = len(stripped.split())
                for name, columns in _COLUMNS.items():
                    if n == columns:
                        return "tum" if name == "tum" else "kitti"
                raise ValueError(
                    f"{path}, line {number}: {n} values; expected 8 (TUM 't tx ty tz qx qy qz "
                    f"qw') or 12 (KITTI '[R | t]')"
                )
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: cannot read poses file as text ({exc})") from exc
    raise ValueError(f"{path}: empty poses file (no data lines)")


def read_poses_any(
    path: Path,
    *,
    tum_convention: Convention,
    times_path: Path | None = None,
    rate_hz: float = 10.0,
    on_duplicate: OnDuplicate = "error",
) -> Trajectory:
    """Read a TUM or KITTI trajectory, detected with :func:`detect_pose_format`.

    Parameters
    ----------
    path : Path
        Poses file.
    tum_convention : {"camera", "optical"}
        Passed to :func:`read_tum` when the file is TUM format (ignored for KITTI, which is always
        optical).
    times_path, rate_hz
        Passed to :func:`read_kitti_odometry` for KITTI files; ``times_path`` must be None for TUM
        files, which carry their own timestamps.
    on_duplicate : {"error", "drop"}, default="error"
        Passed to :func:`read_tum`.

    Returns
    -------
    timestamps_s : ndarray of shape (N,), float64
    poses : ndarray of shape (N, 4, 4), float64
    """
    path = Path(path)
    fmt = detect_pose_format(path)
    if fmt == "kitti":
        return read_kitti_odometry(path, times_path=times_path, rate_hz=rate_hz)
    if times_path is not None:
        raise ValueError(
            f"{path}: TUM-format poses carry their own timestamps; times file {times_path} given"
        )
    return read_tum(path, convention=tum_convention, on_duplicate=on_duplicate)


def read_folder_poses(
    root: Path,
    poses_file: str = "poses.txt",
    *,
    tum_convention: Convention,
    rate_hz: float = 10.0,
) -> Trajectory:
    """Poses of a recording folder: ``root / poses_file``, with ``root / "times.txt"`` for KITTI.

    TUM-format files carry their own timestamps; KITTI-format files use ``times.txt`` beside them
    when present, else ``i / rate_hz``. See :func:`read_poses_any` for the parameters.
    """
    path = Path(root) / poses_file
    times_path = Path(root) / "times.txt"
    use_times = detect_pose_format(path) == "kitti" and times_path.is_file()
    return read_poses_any(
        path,
        tum_convention=tum_convention,
        times_path=times_path if use_times else None,
        rate_hz=rate_hz,
    )
