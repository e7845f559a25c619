"""Rigid transforms: 4 x 4 homogeneous matrices acting on (N, 3) points.

Convention: ``T_a_b`` maps points from frame ``b`` into frame ``a``; a pose "camera to world" is
``T_world_camera``. Camera frame: x forward, y left, z up (metres). Quaternions are Hamilton,
scalar last (``qx qy qz qw``); pose rows are ``t tx ty tz qx qy qz qw`` (as in ``poses.txt``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

FloatArray = npt.NDArray[np.float64]
ORTHONORMAL_TOL = 1e-6
"""Largest entry of ``R^T R - I`` that ``check_rotations`` accepts."""


def check_transform(
    matrix: npt.ArrayLike, *, name: str = "transform", atol: float = 1e-5
) -> FloatArray:
    """Validate a 4 x 4 rigid transform; returns it as float64.

    Raises ``ValueError`` for a wrong shape, non-finite values, a bottom row other than
    ``[0 0 0 1]`` or a rotation part that is not orthonormal with determinant +1.
    """
    t = np.asarray(matrix, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name} contains NaN or inf")
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=atol):
        raise ValueError(f"{name} bottom row must be [0 0 0 1], got {t[3].tolist()}")
    r = t[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=atol) or np.linalg.det(r) < 0:
        raise ValueError(f"{name} rotation is not a proper rotation matrix")
    return t


def invert(transform: npt.ArrayLike) -> FloatArray:
    """Inverse of a rigid transform: ``[R t]^-1 = [R^T, -R^T t]``."""
    t = np.asarray(transform, dtype=np.float64)
    out = np.eye(4)
    r_t = t[:3, :3].T
    out[:3, :3] = r_t
    out[:3, 3] = -r_t @ t[:3, 3]
    return out


def apply(transform: npt.ArrayLike, points: npt.ArrayLike) -> npt.NDArray[np.floating]:
    """Transform (..., 3) points: ``p' = R p + t``. Keeps float32 input as float32; NaN stays NaN."""
    pts = np.asarray(points)
    if pts.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {pts.shape}")
    t = np.asarray(transform, dtype=np.float64)
    dtype = pts.dtype if pts.dtype in (np.float32, np.float64) else np.float64
    r = t[:3, :3].astype(dtype)
    return (pts.astype(dtype, copy=False) @ r.T + t[:3, 3].astype(dtype)).astype(dtype, copy=False)


def quat_xyzw_to_matrix(quat_xyzw: npt.ArrayLike) -> FloatArray:
    """Rotation matrices from Hamilton quaternions ``(x, y, z, w)`` (scalar last).

    Parameters
    ----------
    quat_xyzw : array-like of shape (..., 4), e.g. (4,) or (N, 4)
        Quaternions ``qx qy qz qw``; normalised here, need not be unit.

    Returns
    -------
    ndarray of shape (..., 3, 3), float64
        Rotation matrices ``R`` such that ``v_world = R @ v_local``: (3, 3) for one quaternion,
        (N, 3, 3) for N.

    Raises
    ------
    ValueError
        If the shape is wrong, a value is not finite, or a quaternion has zero norm.
    """
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(
            f"quaternions must have shape (..., 4), 4 components (x y z w), got shape {q.shape}"
        )
    if not np.all(np.isfinite(q)):
        raise ValueError("quaternions must be finite (got NaN or inf)")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("quaternion with zero norm (quaternions must be non-zero)")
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


def matrix_to_quat_xyzw(rotation: npt.ArrayLike) -> FloatArray:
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
    check_rotations(rot, "rotation")
    flat = rot.reshape(-1, 3, 3)
    quat = Rotation.from_matrix(flat).as_quat()
    quat = np.where(quat[:, 3:4] < 0.0, -quat, quat)
    return np.asarray(quat.reshape((*rot.shape[:-2], 4)), dtype=np.float64)


def check_rotations(rot: npt.NDArray[np.float64], what: str) -> None:
    """Raise ``ValueError`` (prefixed ``what``) unless every (..., 3, 3) matrix is a proper rotation.

    Proper: finite, orthonormal within ``ORTHONORMAL_TOL`` and determinant +1.
    """
    if not np.all(np.isfinite(rot)):
        raise ValueError(f"{what}: matrices must be finite")
    gram = np.einsum("...ji,...jk->...ik", rot, rot)
    if np.any(np.abs(gram - np.eye(3)) > ORTHONORMAL_TOL) or np.any(np.linalg.det(rot) < 0):
        raise ValueError(f"{what}: not a proper rotation matrix (orthonormal, det +1)")


def poses_to_rows(timestamps_s: npt.ArrayLike, poses_c2w: npt.ArrayLike) -> FloatArray:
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


def rows_to_poses(rows: npt.ArrayLike) -> FloatArray:
    """Convert ``t tx ty tz qx qy qz qw`` rows (N, 8) to camera-to-world poses (N, 4, 4)."""
    arr = np.asarray(rows, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 8:
        raise ValueError(f"pose rows must have shape (N, 8), got {arr.shape}")
    poses = np.zeros((arr.shape[0], 4, 4), dtype=np.float64)
    poses[:, :3, :3] = quat_xyzw_to_matrix(arr[:, 4:8])
    poses[:, :3, 3] = arr[:, 1:4]
    poses[:, 3, 3] = 1.0
    return poses


def pose_matrix(translation: npt.ArrayLike, quat_xyzw: npt.ArrayLike) -> FloatArray:
    """4 x 4 transform(s) from translation(s) (3,) / (N, 3) and quaternion(s) (4,) / (N, 4)."""
    r = quat_xyzw_to_matrix(quat_xyzw)
    t = np.asarray(translation, dtype=np.float64)
    if r.ndim == 2:
        out = np.eye(4)
        out[:3, :3] = r
        out[:3, 3] = t
        return out
    out = np.tile(np.eye(4), (len(r), 1, 1))
    out[:, :3, :3] = r
    out[:, :3, 3] = t
    return out


def yaw_of(transform: npt.ArrayLike) -> float:
    """Heading (rad) of a transform's x axis in the x-y plane of the target frame."""
    t = np.asarray(transform, dtype=np.float64)
    return float(np.arctan2(t[1, 0], t[0, 0]))
