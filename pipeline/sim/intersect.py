"""Analytic ray intersections, vectorized over rays.

Every ray starts at the origin (callers shift the scene so that the camera is at the origin,
which keeps float32 precise) and points along ``dirs``. The returned ray parameter ``t`` is the
smallest hit with ``t_min < t <= t_max``, or ``inf`` for none. With the camera rays of
``pipeline.sim.camera.pixel_rays`` (forward component 1, rotated into the world axes) ``t`` is
the depth in metres.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pipeline.sim.ground import HeightField

F32 = npt.NDArray[np.float32]


def ray_cone_t(
    dirs: F32,
    start: npt.ArrayLike,
    axis: npt.ArrayLike,
    length_m: float,
    radius_start_m: float,
    radius_end_m: float,
    *,
    t_min: float = 1e-3,
    dirs_sq: F32 | None = None,
) -> F32:
    """Intersect rays with one truncated cone (open ends; a cylinder when the radii match).

    Solves ``|w_perp + t d_perp|^2 = (r(s))^2`` with ``s = (t d - start) . axis`` and
    ``r(s) = radius_start - k s``, keeping roots with ``0 <= s <= length``.

    Parameters
    ----------
    dirs : ndarray of shape (..., 3), float32
        Ray directions (any length).
    start : array-like of shape (3,)
        Cone start relative to the ray origin, metres.
    axis : array-like of shape (3,)
        Unit axis direction.
    length_m, radius_start_m, radius_end_m : float
        Cone length and end radii, metres.
    t_min : float, default=1e-3
        Hits at ``t <= t_min`` are ignored.
    dirs_sq : ndarray of shape (...,), float32, optional
        Precomputed ``|dirs|^2``.

    Returns
    -------
    ndarray of shape (...,), float32
        Ray parameter of the nearest hit, ``inf`` where none.
    """
    a = np.asarray(axis, dtype=np.float64)
    w = -np.asarray(start, dtype=np.float64)  # ray origin minus cone start
    k = (radius_start_m - radius_end_m) / length_m
    wa = float(w @ a)
    wp = w - wa * a
    big_r = radius_start_m - k * wa
    da = dirs @ a.astype(np.float32)
    dwp = dirs @ wp.astype(np.float32)
    dd = np.einsum("...i,...i->...", dirs, dirs) if dirs_sq is None else dirs_sq
    qa = dd - da * da * np.float32(1.0 + k * k)
    qb = dwp + da * np.float32(big_r * k)
    qc = np.float32(float(wp @ wp) - big_r * big_r)
    disc = qb * qb - qa * qc
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(disc)
        inv = np.float32(1.0) / qa
        best = np.full(da.shape, np.inf, dtype=np.float32)
        for sign in (-1.0, 1.0):
            t = (-qb + np.float32(sign) * root) * inv
            s = np.float32(wa) + t * da
            ok = (t > t_min) & (s >= 0.0) & (s <= length_m) & (t < best)
            np.copyto(best, t, where=ok)
    return best


def ray_ellipsoid_t(
    dirs: F32, center: npt.ArrayLike, radii_m: npt.ArrayLike, *, t_min: float = 1e-3
) -> F32:
    """Intersect rays with one axis-aligned ellipsoid.

    Parameters
    ----------
    dirs : ndarray of shape (..., 3), float32
        Ray directions.
    center : array-like of shape (3,)
        Centre relative to the ray origin, metres.
    radii_m : array-like of shape (3,)
        Semi-axes along x, y, z, metres.
    t_min : float, default=1e-3
        Hits at ``t <= t_min`` are ignored (a ray starting inside sees the far wall).

    Returns
    -------
    ndarray of shape (...,), float32
        Nearest hit, ``inf`` where none.
    """
    inv_r = 1.0 / np.asarray(radii_m, dtype=np.float64)
    o = -np.asarray(center, dtype=np.float64) * inv_r
    d = dirs * inv_r.astype(np.float32)
    qa = np.einsum("...i,...i->...", d, d)
    qb = d @ o.astype(np.float32)
    qc = np.float32(o @ o - 1.0)
    disc = qb * qb - qa * qc
    with np.errstate(invalid="ignore"):
        root = np.sqrt(disc)
        near = (-qb - root) / qa
        far = (-qb + root) / qa
    t = np.where(near > t_min, near, far)
    return np.where((disc >= 0) & (t > t_min), t, np.float32(np.inf)).astype(np.float32)


def ray_heightfield_t(
    dirs: F32,
    origin: npt.ArrayLike,
    ground: HeightField,
    *,
    t_min: float = 1e-3,
    t_max: float,
    tol_m: float = 1e-4,
    newton_steps: int = 4,
    max_steps: int = 40,
) -> F32:
    """Intersect rays from ``origin`` with the ground height field (first hit).

    ``f(t) = o_z + t d_z - h(o_xy + t d_xy)`` is positive above the ground and its second
    derivative is bounded by ``M = sum_k a_k (k_k . d_xy)^2``, so
    ``f(t + D) >= f + f' D - M D^2 / 2``. Stepping by the first positive root ``D`` of that
    bound never passes the first intersection and converges quadratically near it (a safe
    Newton iteration). Marching starts where the ray is ``bump_bound_m`` above the plane.
    Steep rays, whose ``f`` is strictly decreasing (slope over the plane steeper than twice
    the bumps' Lipschitz bound), have a single root and take plain Newton steps instead.

    Parameters
    ----------
    dirs : ndarray of shape (..., 3), float32
        Ray directions.
    origin : array-like of shape (3,)
        Ray origin in the world frame, metres (float64, not shifted).
    ground : HeightField
        The ground.
    t_min, t_max : float
        Search interval of the ray parameter (``t_max`` keyword-only, required).
    tol_m : float, default=1e-4
        A ray has converged when its step is shorter than this (ray-parameter units).
    newton_steps : int, default=4
        Newton steps for steep rays (unconverged ones continue with safe steps).
    max_steps : int, default=40
        Steps before giving up; rays still above the ground by more than 1 cm then (grazing
        a crest) count as misses.

    Returns
    -------
    ndarray of shape (...,), float32
        First hit, ``inf`` where none in ``(t_min, t_max]``.
    """
    o = np.asarray(origin, dtype=np.float64)
    gx, gy = ground.gradient
    bound = ground.bump_bound_m
    c0 = np.float32(o[2] - ground.plane_height_m(o[0], o[1]))
    flat = dirs.reshape(-1, 3)
    out = np.full(flat.shape[0], np.inf, dtype=np.float32)
    slope = flat[:, 2] - np.float32(gx) * flat[:, 0] - np.float32(gy) * flat[:, 1]
    # f(t) >= c0 + t * slope - bound: only these rays can dip below the ground within t_max.
    idx = np.flatnonzero(c0 + t_max * np.minimum(slope, 0.0) - bound <= 0.0)
    if idx.size == 0:
        return out.reshape(dirs.shape[:-1])
    s = slope[idx]
    w = ground.wave_vectors_rad_per_m.astype(np.float32) @ flat[idx, :2].T  # (K, M)
    phase0 = (ground.wave_vectors_rad_per_m @ o[:2] + ground.phases_rad).astype(np.float32)
    amps = ground.amplitudes_m.astype(np.float32)

    def f_df(t: F32, s: F32, w: npt.NDArray[np.float32]) -> tuple[F32, F32]:
        f = c0 + t * s
        df = s.copy()
        for k in range(len(amps)):
            phase = phase0[k] + t * w[k]
            f -= amps[k] * np.sin(phase)
            df -= (amps[k] * w[k]) * np.cos(phase)
        return f, df

    # Steep rays (|s| > 2 L, L the bumps' Lipschitz bound) see a strictly decreasing f with a
    # single root in the bracket where the ray is +-bound from the plane: plain Newton there.
    steep = np.flatnonzero(s + 2.0 * (np.abs(w).T @ amps) < 0.0)
    if steep.size:
        s_st, w_st = s[steep], w[:, steep]
        lo, hi = (c0 - bound) / -s_st, (c0 + bound) / -s_st
        t = np.clip(c0 / -s_st, lo, hi)
        for _ in range(newton_steps):
            f, df = f_df(t, s_st, w_st)
            step = f / df
            t = np.clip(t - step, lo, hi)
        done = np.abs(step) < tol_m
        good = done & (t > t_min) & (t <= t_max)
        out[idx[steep[good]]] = t[good]
        rest = np.ones(idx.size, dtype=bool)
        rest[steep[done]] = False
        idx, s, w = idx[rest], s[rest], w[:, rest]
        if idx.size == 0:
            return out.reshape(dirs.shape[:-1])
    curvature = (w * w).T @ amps  # bound of |f''|
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(s < 0, (c0 - bound) / -s, t_min)
    t = np.clip(np.nan_to_num(t, nan=t_min), t_min, t_max).astype(np.float32)
    f = np.zeros_like(t)
    for step_no in range(max_steps):
        f, df = f_df(t, s, w)
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.sqrt(df * df + 2.0 * curvature * np.maximum(f, 0.0))
            step = 2.0 * np.maximum(f, 0.0) / (root - df)
        step = np.nan_to_num(step, nan=np.inf, posinf=np.inf)
        t = t + step
        hit = step < tol_m
        gone = t > t_max
        if step_no % 4 == 3 or step_no == max_steps - 1:
            done = hit | gone
            good = hit & ~gone
            out[idx[good]] = t[good]
            keep = ~done
            idx, t, s, w, curvature = idx[keep], t[keep], s[keep], w[:, keep], curvature[keep]
            f = f[keep]
            if idx.size == 0:
                break
    grazing = f < 0.01
    out[idx[grazing]] = t[grazing]
    return out.reshape(dirs.shape[:-1])
