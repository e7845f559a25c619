"""Rigid transforms: 4 x 4 homogeneous matrices acting on (N, 3) points.

Convention: ``T_a_b`` maps points from frame ``b`` into frame ``a``; a pose "camera to world" is
``T_world_camera``. Camera frame: x forward, y left, z up (metres).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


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
    """Rotation matrices from Hamilton quaternions ``(x, y, z, w)``, normalised first.

    Parameters
    ----------
    quat_xyzw : array-like of shape (4,) or (N, 4)

    Returns
    -------
    ndarray of shape (3, 3) or (N, 3, 3)
    """
    q = np.asarray(quat_xyzw, dtype=np.float64)
    single = q.ndim == 1
    q = np.atleast_2d(q)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternions must have 4 components (x y z w), got shape {q.shape}")
    norm = np.linalg.norm(q, axis=1)
    if np.any(~np.isfinite(norm)) or np.any(norm < 1e-12):
        raise ValueError("quaternions must be finite and non-zero")
    x, y, z, w = (q / norm[:, None]).T
    m = np.empty((len(q), 3, 3))
    m[:, 0, 0] = 1 - 2 * (y * y + z * z)
    m[:, 0, 1] = 2 * (x * y - z * w)
    m[:, 0, 2] = 2 * (x * z + y * w)
    m[:, 1, 0] = 2 * (x * y + z * w)
    m[:, 1, 1] = 1 - 2 * (x * x + z * z)
    m[:, 1, 2] = 2 * (y * z - x * w)
    m[:, 2, 0] = 2 * (x * z - y * w)
    m[:, 2, 1] = 2 * (y * z + x * w)
    m[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return m[0] if single else m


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
