"""The tracker's Kalman filter, batched over tracks (textbook names: ``x P F H Q R S K``).

Arrays are component-major: a batch of states is ``(3, N)``, one column per track, so that
every component is one contiguous row and each step is a few whole-row operations.

State ``x = [x, y, w]``: trunk centre in the world frame and diameter (metres). Motion is the
identity (``F = I``) and a detection measures the state directly (``H = I``), so

* predict: ``x' = x``, ``P' = P + Q``;
* innovation ``y = z - x``, its covariance ``S = P + R``, squared Mahalanobis distance
  ``d2 = y^T S^-1 y``;
* update: ``K = P S^-1``, ``x' = x + K y``, ``P' = (I - K) P``.

The position and the diameter never mix: ``Q``, ``R`` and the first ``P`` (the first
measurement's ``R``) are block diagonal, a ``2 x 2`` position block and a diameter variance, and
the equations above keep every ``P`` so. The covariances are therefore *packed* as four numbers
per track, ``[Pxx, Pxy, Pyy, Pww]`` (:data:`PACKED`), which keeps the batched arithmetic to a few
array operations per frame; :func:`unpack` and :func:`pack` convert from and to ``3 x 3``.

These functions are the reference form of the equations: :class:`~pipeline.tracking.TreeTracker`
runs them written out per track, in the same order of operations, inside the numba kernels of
:mod:`pipeline.tracking.kernels`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "PACKED",
    "inverse_innovation",
    "mahalanobis_sq",
    "pack",
    "predict",
    "unpack",
    "update",
]

FloatArray = npt.NDArray[np.float64]

#: Fields of a packed covariance, shape (..., 4).
PACKED = ("Pxx", "Pxy", "Pyy", "Pww")


def pack(P: npt.ArrayLike) -> FloatArray:
    """Packed covariances ``(4, N)`` of block-diagonal ``(N, 3, 3)`` ones (or ``(3, 3)`` -> (4,)).

    ``ValueError`` when a matrix is not symmetric or couples the diameter with the position.
    """
    m = np.asarray(P, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"covariances must have shape (..., 3, 3), got {m.shape}")
    if not np.allclose(m, np.swapaxes(m, -1, -2)):
        raise ValueError("covariances must be symmetric")
    if np.any(m[..., :2, 2] != 0):
        raise ValueError("the diameter must not be correlated with the position (block diagonal)")
    return np.stack([m[..., 0, 0], m[..., 0, 1], m[..., 1, 1], m[..., 2, 2]])


def unpack(p: npt.ArrayLike) -> FloatArray:
    """Full ``(N, 3, 3)`` covariances from packed ``(4, N)`` ones (``(4,)`` -> ``(3, 3)``)."""
    q = np.asarray(p, dtype=np.float64)
    if q.shape[:1] != (4,):
        raise ValueError(f"packed covariances must have shape (4, ...), got {q.shape}")
    out = np.zeros((*q.shape[1:], 3, 3))
    out[..., 0, 0], out[..., 1, 1], out[..., 2, 2] = q[0], q[2], q[3]
    out[..., 0, 1] = out[..., 1, 0] = q[1]
    return out


def predict(x: FloatArray, p: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Predict every track one frame: ``x' = F x = x``, ``P' = F P F^T + Q = P + Q``.

    ``x`` (3, N), ``p`` (4, N) packed, ``q`` (4,) packed; returns new arrays.
    """
    return x.copy(), p + np.asarray(q, dtype=np.float64)[:, None]


def inverse_innovation(p: FloatArray, r: FloatArray) -> FloatArray:
    """Packed ``S^-1`` with ``S = P + R``: (4, N) from ``p`` (4, N) and ``r`` (4,), packed."""
    sxx, sxy, syy, sww = p + np.asarray(r, dtype=np.float64)[:, None]
    inv_det = 1.0 / (sxx * syy - sxy * sxy)
    out = np.empty_like(p)
    np.multiply(syy, inv_det, out=out[0])
    np.multiply(sxy, -inv_det, out=out[1])
    np.multiply(sxx, inv_det, out=out[2])
    np.divide(1.0, sww, out=out[3])
    return out


def mahalanobis_sq(x: FloatArray, s_inv: FloatArray, z: FloatArray) -> FloatArray:
    """Squared Mahalanobis distances ``y^T S^-1 y`` of every track to every measurement.

    Parameters
    ----------
    x : ndarray of shape (3, N)
        Predicted states (``H x``), one column per track.
    s_inv : ndarray of shape (4, N)
        Packed inverse innovation covariances (:func:`inverse_innovation`).
    z : ndarray of shape (3, M)
        Measurements ``[x, y, w]``, world frame, metres, one column per measurement.

    Returns
    -------
    ndarray of shape (N, M)
    """
    dx = z[0] - x[0][:, None]
    dy = z[1] - x[1][:, None]
    dw = z[2] - x[2][:, None]
    a, b2, c, e = s_inv[0][:, None], 2.0 * s_inv[1][:, None], s_inv[2][:, None], s_inv[3][:, None]
    return (a * dx + b2 * dy) * dx + c * dy * dy + e * dw * dw


def update(
    x: FloatArray, p: FloatArray, z: FloatArray, s_inv: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Kalman update of matched tracks, column ``k`` of ``x`` with measurement ``z[:, k]``.

    Parameters
    ----------
    x : ndarray of shape (3, K)
        Predicted states.
    p : ndarray of shape (4, K)
        Packed predicted covariances.
    z : ndarray of shape (3, K)
        Measurements.
    s_inv : ndarray of shape (4, K)
        Packed ``S^-1`` of these tracks (:func:`inverse_innovation`).

    Returns
    -------
    x, p : ndarrays of shape (3, K) and (4, K)
        ``x + K y`` and ``(I - K) P`` with ``K = P S^-1``.
    """
    pxx, pxy, pyy, pww = p
    a, b, c, e = s_inv
    # K = P S^-1 (2 x 2 position block; the diameter gain is pww * e)
    kxx, kxy = pxx * a + pxy * b, pxx * b + pxy * c
    kyx, kyy = pxy * a + pyy * b, pxy * b + pyy * c
    kww = pww * e
    yx, yy, yw = z - x
    x_new = np.empty_like(x)
    x_new[0] = x[0] + kxx * yx + kxy * yy
    x_new[1] = x[1] + kyx * yx + kyy * yy
    x_new[2] = x[2] + kww * yw
    # (I - K) P, symmetric by construction: P - P S^-1 P
    p_new = np.empty_like(p)
    p_new[0] = pxx - (kxx * pxx + kxy * pxy)
    p_new[1] = pxy - (kxx * pxy + kxy * pyy)
    p_new[2] = pyy - (kyx * pxy + kyy * pyy)
    p_new[3] = pww - kww * pww
    return x_new, p_new
