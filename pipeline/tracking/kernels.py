"""The tracker's per-frame work compiled with numba: two kernels over packed arrays.

:meth:`~pipeline.tracking.tracker.TreeTracker.step` is :func:`begin_frame` (validation of the
frame's numbers, the detections in view moved into the world frame, predict, deletion of the
tracks that left the view, the gated Mahalanobis cost matrix, the pairs without a rival and,
for the tracks and detections with several gated partners, the assignment problem of
:func:`~pipeline.tracking.associate.associate`), ``scipy.optimize.linear_sum_assignment`` on that
problem only when there is one, and :func:`finish_frame` (update of the matched
tracks, ageing and deletion, births, the frame's output rows). The arithmetic is that of
:mod:`pipeline.tracking.kalman` written out per track, in the same order of operations, so that
the tracks are those of the batched numpy equations.

Packed arrays (all float64 unless said):

* ``table`` (:data:`~pipeline.tracking.tracker.COLUMNS`, capacity): the live tracks, columns
  ``0 .. n-1`` in increasing id; ``archive`` (same rows, capacity): the deleted confirmed ones;
* ``state`` (int64, 3): ``[n live, n archived, next id]``;
* ``params`` (:data:`N_PARAMS`): the constants of the configuration, see :func:`pack_params`;
* ``det`` (M, 6): the frame's detections ``x y z_bottom diameter height score`` (camera frame);
  ``pose`` (4, 4): camera to world;
* scratch, capacity at least the frame's: ``z`` (6, M) kept measurements ``x y w z_bottom
  height score`` (world frame), ``d2`` (N, M) squared Mahalanobis distances, ``s_inv`` (4, N)
  packed ``S^-1``, ``match`` (int64, N) each track's detection or -1, ``busy`` (int64,
  2 x max(N, M)) the tracks and detections in conflict.

The caller reserves the capacities (:meth:`TreeTracker.step` grows the arrays before each frame).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = ["BAD_DETECTIONS", "BAD_POSE", "CONFLICT", "N_PARAMS", "begin_frame", "finish_frame"]

# rows of the track table (as pipeline.tracking.tracker.COLUMNS)
X, Y, W, HT, SC, ZB, PXX, PXY, PYY, PWW = range(10)
HITS, MISSES, ID, FIRST, LAST, MATCHED, LIMIT, PEN = range(10, 18)
# entries of params
GATE, TAN_HALF, HALF_INV_COS, RANGE_SQ, MIN_SCORE, RXX, RYY, RWW = range(8)
Q0, Q1, Q2, Q3, MIN_HITS, MAX_AGE, TENTATIVE_AGE, TENTATIVE_PENALTY = range(8, 16)
#: Length of the ``params`` array.
N_PARAMS = 16
# entries of state
N_LIVE, N_ARCHIVED, NEXT_ID = range(3)

#: :func:`begin_frame` results: the association has conflicts for the Hungarian step; a
#: detection or the pose is not finite (nothing was changed).
CONFLICT, BAD_DETECTIONS, BAD_POSE = 1, -1, -2
#: Cost of a pair outside the gate in the assignment problem (as in associate).
OUTSIDE = 1e12


def pack_params(
    *,
    gate: float,
    tan_half: float,
    half_inv_cos: float,
    range_sq_m2: float,
    min_score: float,
    r_cam: tuple[float, float, float],
    q: tuple[float, float, float, float],
    min_hits: int,
    max_age_frames: int,
    tentative_max_age_frames: int,
    tentative_penalty: float,
) -> npt.NDArray[np.float64]:
    """The ``params`` array of the kernels (module docstring), shape (:data:`N_PARAMS`,)."""
    return np.array(
        [gate, tan_half, half_inv_cos, range_sq_m2, min_score, *r_cam, *q, min_hits,
         max_age_frames, tentative_max_age_frames, tentative_penalty],
        dtype=np.float64,
    )  # fmt: skip


@njit(cache=True, inline="always")
def _in_view(x: float, y: float, w: float, params: np.ndarray) -> bool:
    return (
        x > 0
        and x * x + y * y <= params[RANGE_SQ]
        and abs(y) <= x * params[TAN_HALF] + w * params[HALF_INV_COS]
    )


@njit(cache=True, inline="always")
def _r_world(pose: np.ndarray, params: np.ndarray) -> tuple[float, float, float, float]:
    """Packed ``R`` in the world frame: the camera's x/y noise rotated with the pose."""
    rxx, ryy = params[RXX], params[RYY]
    a, b, c, d = pose[0, 0], pose[0, 1], pose[1, 0], pose[1, 1]
    return (
        a * a * rxx + b * b * ryy,
        a * c * rxx + b * d * ryy,
        c * c * rxx + d * d * ryy,
        params[RWW],
    )


@njit(cache=True)
def _compact(
    table: np.ndarray,
    archive: np.ndarray,
    state: np.ndarray,
    drop: np.ndarray,
    params: np.ndarray,
) -> None:
    """Delete the tracks flagged in ``drop``, keeping order; confirmed ones go to the archive."""
    n, kept, na = state[N_LIVE], 0, state[N_ARCHIVED]
    rows = table.shape[0]
    for i in range(n):
        if drop[i]:
            if table[HITS, i] >= params[MIN_HITS]:
                for r in range(rows):
                    archive[r, na] = table[r, i]
                na += 1
        else:
            if kept != i:
                for r in range(rows):
                    table[r, kept] = table[r, i]
            kept += 1
    state[N_LIVE], state[N_ARCHIVED] = kept, na


@njit(cache=True)
def begin_frame(
    table: np.ndarray,
    archive: np.ndarray,
    state: np.ndarray,
    det: np.ndarray,
    pose: np.ndarray,
    params: np.ndarray,
    z: np.ndarray,
    d2: np.ndarray,
    s_inv: np.ndarray,
    match: np.ndarray,
    busy: np.ndarray,
) -> tuple[int, int, np.ndarray]:
    """Steps 1-3 of a frame up to the association (module docstring).

    Returns ``(code, m, cost)``: ``m`` kept measurements in ``z[:, :m]``; ``code`` 0 when
    ``match`` holds the association; :data:`CONFLICT` when some tracks and detections have
    several gated partners: ``match`` holds the pairs without a rival, ``busy[0, :R]`` and
    ``busy[1, :C]`` the rows and columns in conflict (increasing) and ``cost`` (R, C) their
    assignment problem (``d2`` plus the row's penalty inside the gate, :data:`OUTSIDE` outside),
    exactly that of :func:`~pipeline.tracking.associate.associate`, for
    ``scipy.optimize.linear_sum_assignment``; :data:`BAD_DETECTIONS` or :data:`BAD_POSE`
    (then nothing was changed). ``busy`` is int64 (2, max(N, M)).
    """
    no_cost = np.empty((0, 0))
    for i in range(4):
        for j in range(4):
            if not math.isfinite(pose[i, j]):
                return BAD_POSE, 0, no_cost
    n_det = det.shape[0]
    for j in range(n_det):
        for c in range(6):
            if not math.isfinite(det[j, c]):
                return BAD_DETECTIONS, 0, no_cost
    # measurements: detections in view (and scored enough), bottom centres in the world frame
    m = 0
    for j in range(n_det):
        if _in_view(det[j, 0], det[j, 1], det[j, 3], params) and det[j, 5] >= params[MIN_SCORE]:
            d0, d1, d2_ = det[j, 0], det[j, 1], det[j, 2]
            z[0, m] = pose[0, 0] * d0 + pose[0, 1] * d1 + pose[0, 2] * d2_ + pose[0, 3]
            z[1, m] = pose[1, 0] * d0 + pose[1, 1] * d1 + pose[1, 2] * d2_ + pose[1, 3]
            z[3, m] = pose[2, 0] * d0 + pose[2, 1] * d1 + pose[2, 2] * d2_ + pose[2, 3]
            z[2, m] = det[j, 3]
            z[4, m] = det[j, 4]
            z[5, m] = det[j, 5]
            m += 1
    # predict (P += Q) and delete the tracks outside this frame's view
    n = state[N_LIVE]
    any_gone = False
    for i in range(n):
        table[PXX, i] += params[Q0]
        table[PXY, i] += params[Q1]
        table[PYY, i] += params[Q2]
        table[PWW, i] += params[Q3]
        table[MATCHED, i] = 0.0
        vx, vy = table[X, i] - pose[0, 3], table[Y, i] - pose[1, 3]
        vz = table[ZB, i] - pose[2, 3]
        cx = pose[0, 0] * vx + pose[1, 0] * vy + pose[2, 0] * vz
        cy = pose[0, 1] * vx + pose[1, 1] * vy + pose[2, 1] * vz
        gone = not _in_view(cx, cy, table[W, i], params)
        match[i] = 1 if gone else 0
        any_gone |= gone
    if any_gone:
        _compact(table, archive, state, match, params)
        n = state[N_LIVE]
    for i in range(n):
        match[i] = -1
    if n == 0 or m == 0:
        return 0, m, no_cost
    # S^-1 = (P + R)^-1 per track, squared Mahalanobis distances and the gate
    r0, r1, r2, r3 = _r_world(pose, params)
    gate = params[GATE]
    col_hits = np.zeros(m, dtype=np.int64)
    row_hits = np.zeros(n, dtype=np.int64)
    row_of = np.empty(m, dtype=np.int64)
    conflict = False
    for i in range(n):
        sxx, sxy = table[PXX, i] + r0, table[PXY, i] + r1
        syy, sww = table[PYY, i] + r2, table[PWW, i] + r3
        inv_det = 1.0 / (sxx * syy - sxy * sxy)
        a, b, c, e = syy * inv_det, sxy * -inv_det, sxx * inv_det, 1.0 / sww
        s_inv[0, i], s_inv[1, i], s_inv[2, i], s_inv[3, i] = a, b, c, e
        b2 = 2.0 * b
        x0, x1, x2 = table[X, i], table[Y, i], table[W, i]
        for j in range(m):
            dx, dy, dw = z[0, j] - x0, z[1, j] - x1, z[2, j] - x2
            v = (a * dx + b2 * dy) * dx + c * dy * dy + e * dw * dw
            d2[i, j] = v
            if v <= gate:
                row_hits[i] += 1
                col_hits[j] += 1
                row_of[j] = i
                match[i] = j
        conflict |= row_hits[i] > 1
    for j in range(m):
        conflict |= col_hits[j] > 1
    if not conflict:
        return 0, m, no_cost
    # a gated pair is in every assignment when neither its track nor its detection has another
    # gated partner; the rows and columns of the other gated pairs go to the Hungarian step
    n_rows = n_cols = 0
    for i in range(n):
        h = row_hits[i]
        if h > 1 or (h == 1 and col_hits[match[i]] > 1):
            busy[0, n_rows] = i
            n_rows += 1
            match[i] = -1
    for j in range(m):
        h = col_hits[j]
        if h > 1 or (h == 1 and row_hits[row_of[j]] > 1):
            busy[1, n_cols] = j
            n_cols += 1
    cost = np.empty((n_rows, n_cols))
    for a in range(n_rows):
        i = busy[0, a]
        pen = table[PEN, i]
        for b in range(n_cols):
            v = d2[i, busy[1, b]]
            cost[a, b] = v + pen if v <= gate else OUTSIDE
    return CONFLICT, m, cost


@njit(cache=True)
def finish_frame(
    table: np.ndarray,
    archive: np.ndarray,
    state: np.ndarray,
    pose: np.ndarray,
    params: np.ndarray,
    z: np.ndarray,
    m: int,
    s_inv: np.ndarray,
    match: np.ndarray,
    frame: int,
    d2: np.ndarray,
    busy: np.ndarray,
    assigned_rows: np.ndarray,
    assigned_cols: np.ndarray,
) -> np.ndarray:
    """Steps 3-4 of a frame after the association; returns the frame's rows, shape (K, 9)
    (:data:`~pipeline.tracking.tracker.FRAME_TRACK_COLUMNS`).

    After a :data:`CONFLICT`, ``assigned_rows`` and ``assigned_cols`` are the pairs of the
    Hungarian step (indices of ``cost``); those inside the gate join ``match``. Otherwise
    they are empty.
    """
    n = state[N_LIVE]
    for k in range(assigned_rows.shape[0]):
        i, j = busy[0, assigned_rows[k]], busy[1, assigned_cols[k]]
        if d2[i, j] <= params[GATE]:
            match[i] = j
    used = np.zeros(m, dtype=np.bool_)
    min_hits = params[MIN_HITS]
    for i in range(n):
        j = match[i]
        if j < 0:
            continue
        used[j] = True
        pxx, pxy, pyy, pww = table[PXX, i], table[PXY, i], table[PYY, i], table[PWW, i]
        a, b, c, e = s_inv[0, i], s_inv[1, i], s_inv[2, i], s_inv[3, i]
        # K = P S^-1 (2 x 2 position block; the diameter gain is pww * e)
        kxx, kxy = pxx * a + pxy * b, pxx * b + pxy * c
        kyx, kyy = pxy * a + pyy * b, pxy * b + pyy * c
        kww = pww * e
        yx, yy, yw = z[0, j] - table[X, i], z[1, j] - table[Y, i], z[2, j] - table[W, i]
        table[X, i] = table[X, i] + kxx * yx + kxy * yy
        table[Y, i] = table[Y, i] + kyx * yx + kyy * yy
        table[W, i] = table[W, i] + kww * yw
        # (I - K) P = P - P S^-1 P
        table[PXX, i] = pxx - (kxx * pxx + kxy * pxy)
        table[PXY, i] = pxy - (kxx * pxy + kxy * pyy)
        table[PYY, i] = pyy - (kyx * pxy + kyy * pyy)
        table[PWW, i] = pww - kww * pww
        hits = table[HITS, i] + 1
        table[ZB, i] += (z[3, j] - table[ZB, i]) / hits
        table[HT, i] += (z[4, j] - table[HT, i]) / hits
        table[SC, i] = z[5, j]
        table[HITS, i] = hits
        table[MISSES, i] = -1.0  # +1 below
        table[LAST, i] = frame
        table[MATCHED, i] = 1.0
        confirmed = hits >= min_hits
        table[LIMIT, i] = params[MAX_AGE] if confirmed else params[TENTATIVE_AGE]
        table[PEN, i] = 0.0 if confirmed else params[TENTATIVE_PENALTY]
    # age every track; delete those without a detection for too long
    any_old = False
    drop = np.empty(n, dtype=np.bool_)
    for i in range(n):
        table[MISSES, i] += 1.0
        drop[i] = table[MISSES, i] >= table[LIMIT, i]
        any_old |= drop[i]
    if any_old:
        _compact(table, archive, state, drop, params)
        n = state[N_LIVE]
    # births: every measurement without a track starts one (P = R)
    r0, r1, r2, r3 = _r_world(pose, params)
    born_confirmed = min_hits <= 1
    next_id = state[NEXT_ID]
    for j in range(m):
        if used[j]:
            continue
        table[X, n], table[Y, n], table[W, n] = z[0, j], z[1, j], z[2, j]
        table[HT, n], table[SC, n], table[ZB, n] = z[4, j], z[5, j], z[3, j]
        table[PXX, n], table[PXY, n], table[PYY, n], table[PWW, n] = r0, r1, r2, r3
        table[ID, n] = next_id
        table[HITS, n], table[MISSES, n] = 1.0, 0.0
        table[FIRST, n], table[LAST, n], table[MATCHED, n] = frame, frame, 1.0
        table[LIMIT, n] = params[MAX_AGE] if born_confirmed else params[TENTATIVE_AGE]
        table[PEN, n] = 0.0 if born_confirmed else params[TENTATIVE_PENALTY]
        next_id += 1
        n += 1
    state[N_LIVE], state[NEXT_ID] = n, next_id
    # the frame's rows: the tracks in this frame's camera frame
    out = np.empty((n, 9))
    for i in range(n):
        vx, vy = table[X, i] - pose[0, 3], table[Y, i] - pose[1, 3]
        vz = table[ZB, i] - pose[2, 3]
        out[i, 0] = table[ID, i]
        out[i, 1] = 1.0 if table[HITS, i] >= min_hits else 0.0
        out[i, 2] = table[MATCHED, i]
        out[i, 3] = pose[0, 0] * vx + pose[1, 0] * vy + pose[2, 0] * vz
        out[i, 4] = pose[0, 1] * vx + pose[1, 1] * vy + pose[2, 1] * vz
        out[i, 5] = pose[0, 2] * vx + pose[1, 2] * vy + pose[2, 2] * vz
        out[i, 6], out[i, 7], out[i, 8] = table[W, i], table[HT, i], table[SC, i]
    return out
