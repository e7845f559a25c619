"""The paper's tree tracker: one Kalman filter per tree, batched over all live tracks.

Per frame (:meth:`TreeTracker.step`), given the frame's detections (camera frame) and its
camera-to-world pose:

1. Detections below ``min_score`` or outside the field of view are ignored; the others'
   bottom centres are moved into the world frame with the pose: measurements ``z = [x, y, w]``.
2. Every track is predicted (``P += Q``) and those whose trunk is no longer in the camera's field
   of view (:class:`~pipeline.tracking.config.FieldOfView`, in this frame's camera frame) are
   deleted: the camera has left them behind. A tree hidden behind another one *inside* the view
   keeps its track (it only misses detections).
3. Tracks and measurements are associated (the rule of
   :func:`~pipeline.tracking.associate.associate` on the squared Mahalanobis distances,
   chi-square gate; the Hungarian step only where tracks and detections conflict); matched
   tracks are updated.
4. Tracks without a detection age by one frame; a confirmed track is deleted after
   ``max_age_frames`` frames in a row without one, a tentative one after
   ``tentative_max_age_frames``. Each unmatched measurement starts a tentative track
   (``P = R``); a track is confirmed once ``min_hits`` detections were associated with it.

"Frames" are the steps of the tracker: the frames it is given, in order (a strided recording
ages its tracks by one per kept frame).

All live tracks are one float64 table, one row per field of :data:`COLUMNS` and one column per
track (by increasing id), and a frame is two numba kernels over it
(:mod:`pipeline.tracking.kernels`) with ``scipy.optimize.linear_sum_assignment`` between them
when there are conflicts. Every confirmed track, deleted or alive, is kept for the tree map
(:meth:`TreeTracker.tree_map`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from pipeline.detectors.base import TreeDetection
from pipeline.tracking.config import FieldOfView, TrackerConfig
from pipeline.tracking.kalman import unpack
from pipeline.tracking.kernels import (
    BAD_DETECTIONS,
    BAD_POSE,
    CONFLICT,
    begin_frame,
    finish_frame,
    pack_params,
)
from pipeline.tracking.tree_map import TreeMap

__all__ = ["COLUMNS", "FRAME_TRACK_COLUMNS", "FrameTracks", "TreeTracker"]

FloatArray = npt.NDArray[np.float64]

#: Fields (rows) of the live-track table: state ``x`` (``x, y, w``), the mean detected height,
#: the last matched score, the mean world height of the matched detections' bottoms, packed
#: ``P``, the number of detections, the frames since the last one, the track id, its first and
#: last detection, whether it was matched in the current frame, the frames without a detection
#: after which it is deleted and its price in the assignment (``gate`` while tentative).
COLUMNS = (
    "x", "y", "w", "height", "score", "z_bottom", "Pxx", "Pxy", "Pyy", "Pww",
    "hits", "misses", "id", "first_frame", "last_frame", "matched", "max_misses", "penalty",
)  # fmt: skip
(X, Y, W, HT, SC, ZB, PXX, PXY, PYY, PWW, HITS, MISSES, ID, FIRST, LAST, MATCHED, LIMIT,
 PEN) = range(len(COLUMNS))  # fmt: skip

#: Columns of :attr:`FrameTracks.rows`: the track, whether it is confirmed and was matched in
#: this frame, and its trunk in this frame's camera frame (``TreeDetection`` fields).
FRAME_TRACK_COLUMNS = (
    "track_id", "confirmed", "matched", "x_m", "y_m", "z_bottom_m", "diameter_m", "height_m",
    "score",
)  # fmt: skip


@dataclass(frozen=True, eq=False)
class FrameTracks:
    """The live tracks after one frame, in that frame's camera frame.

    Attributes
    ----------
    frame : int
        Frame index.
    rows : ndarray of shape (K, 9)
        One row per live track, columns :data:`FRAME_TRACK_COLUMNS` (metres; ``score`` is that of
        the last matched detection), by increasing track id.
    """

    frame: int
    rows: FloatArray

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def track_ids(self) -> npt.NDArray[np.int64]:
        return self.rows[:, 0].astype(np.int64)

    @property
    def confirmed(self) -> npt.NDArray[np.bool_]:
        return self.rows[:, 1] > 0

    @property
    def matched(self) -> npt.NDArray[np.bool_]:
        return self.rows[:, 2] > 0

    def detections(self, *, confirmed_only: bool = True) -> tuple[TreeDetection, ...]:
        """The tracks' trunks as detections of this frame (camera frame)."""
        rows = self.rows[self.confirmed] if confirmed_only else self.rows
        return tuple(TreeDetection(*(float(v) for v in r[3:9])) for r in rows)

    def xyd(self, *, confirmed_only: bool = True) -> FloatArray:
        """``[x_m, y_m, diameter_m]`` rows of the tracks (camera frame), shape (K, 3)."""
        rows = self.rows[self.confirmed] if confirmed_only else self.rows
        return rows[:, (3, 4, 6)]


def _as_rows(detections: npt.ArrayLike | object) -> FloatArray:
    """(M, 6) rows ``x y z_bottom diameter height score`` from detections or such an array
    (C-contiguous float64; finiteness is checked by the kernel)."""
    if isinstance(detections, np.ndarray):
        arr = np.ascontiguousarray(detections, dtype=np.float64)
    else:
        items = list(detections)  # type: ignore[call-overload]
        if items and isinstance(items[0], TreeDetection):
            arr = np.array(
                [(d.x_m, d.y_m, d.z_bottom_m, d.diameter_m, d.height_m, d.score) for d in items]
            )
        else:
            arr = np.ascontiguousarray(items, dtype=np.float64)
    if arr.size == 0:
        return _NO_DETECTIONS
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise ValueError(
            "detections must be TreeDetections or an (M, 6) array of x_m y_m z_bottom_m "
            f"diameter_m height_m score, got shape {arr.shape}"
        )
    return arr


_NO_DETECTIONS = np.zeros((0, 6))  # size 0: nothing to change in it
_NO_PAIRS = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))


def _check_pose(pose: npt.ArrayLike) -> FloatArray:
    m = np.ascontiguousarray(pose, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"camera_to_world must be a finite (4, 4) matrix, got shape {m.shape}")
    return m


def _grown(a: np.ndarray, *shape: int) -> np.ndarray:
    """``a`` enlarged (doubling) to at least ``shape`` along each axis, contents kept."""
    new = tuple(max(have, 2 * have if need > have else have, need)
                for have, need in zip(a.shape, shape, strict=True))  # fmt: skip
    out = np.zeros(new, dtype=a.dtype)
    out[tuple(slice(0, s) for s in a.shape)] = a
    return out


class TreeTracker:
    """Online tracker of trees (module docstring).

    Parameters
    ----------
    config : TrackerConfig, optional
    fov : FieldOfView, optional
        The camera's view; default :class:`FieldOfView` ``()``.
    """

    def __init__(self, config: TrackerConfig | None = None, fov: FieldOfView | None = None):
        self.config = config or TrackerConfig()
        self.fov = fov or FieldOfView()
        cfg = self.config
        sx, sy, sw = cfg.measurement_sd_m
        qx, qy, qw = cfg.process_sd_m
        gate = cfg.gate
        half = np.radians(self.fov.horizontal_fov_deg) / 2
        self._tan_half, self._half_inv_cos = float(np.tan(half)), float(0.5 / np.cos(half))
        self._range_sq = self.fov.max_range_m**2
        self._params = pack_params(
            gate=gate,
            tan_half=self._tan_half,
            half_inv_cos=self._half_inv_cos,
            range_sq_m2=self._range_sq,
            min_score=cfg.min_score,
            r_cam=(sx * sx, sy * sy, sw * sw),
            q=(qx * qx, 0.0, qy * qy, qw * qw),
            min_hits=cfg.min_hits,
            max_age_frames=cfg.max_age_frames,
            tentative_max_age_frames=cfg.tentative_max_age_frames,
            tentative_penalty=gate if cfg.prefer_confirmed else 0.0,
        )
        # packed arrays of the kernels (pipeline.tracking.kernels): live tracks, deleted
        # confirmed ones, [n live, n archived, next id], and per-frame scratch
        self._table = np.zeros((len(COLUMNS), 64))
        self._archive = np.zeros((len(COLUMNS), 64))
        self._state = np.zeros(3, dtype=np.int64)
        self._z = np.zeros((6, 64))
        self._d2 = np.zeros((64, 64))
        self._s_inv = np.zeros((4, 64))
        self._match = np.zeros(64, dtype=np.int64)
        self._busy = np.zeros((2, 64), dtype=np.int64)
        self._last_frame: int | None = None

    # -- state ---------------------------------------------------------------------------------
    @property
    def _tracks(self) -> FloatArray:
        """The live part of the track table, (len(COLUMNS), N) (a view)."""
        return self._table[:, : self._state[0]]

    @property
    def x(self) -> FloatArray:
        """States ``[x, y, w]`` of the live tracks, (N, 3), world frame, metres."""
        return self._tracks[X : W + 1].T.copy()

    @property
    def P(self) -> FloatArray:  # noqa: N802  (textbook name)
        """Covariances of the live tracks, (N, 3, 3), square metres."""
        return unpack(self._tracks[PXX : PWW + 1])

    @property
    def track_ids(self) -> npt.NDArray[np.int64]:
        return self._tracks[ID].astype(np.int64)

    @property
    def confirmed(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self._tracks[HITS] >= self.config.min_hits)

    def _in_view(self, x: FloatArray, y: FloatArray, w: FloatArray) -> npt.NDArray[np.bool_]:
        """:meth:`FieldOfView.contains` without trigonometry: the trunk's circle touches the
        wedge ``|y| <= x tan(h)`` (distance of the centre to its edge line <= w / 2); the
        kernels' test, array form."""
        return np.asarray(
            (x > 0)
            & (x * x + y * y <= self._range_sq)
            & (np.abs(y) <= x * self._tan_half + w * self._half_inv_cos)
        )

    def _reserve(self, n_tracks: int, n_detections: int) -> None:
        """Grow the packed arrays for a frame of ``n_detections`` with ``n_tracks`` live."""
        total = n_tracks + n_detections
        if self._table.shape[1] < total:
            self._table = _grown(self._table, len(COLUMNS), total)
        if self._archive.shape[1] < self._state[1] + n_tracks:
            self._archive = _grown(self._archive, len(COLUMNS), int(self._state[1]) + n_tracks)
        if self._z.shape[1] < n_detections:
            self._z = _grown(self._z, 6, n_detections)
        if self._d2.shape[0] < n_tracks or self._d2.shape[1] < n_detections:
            self._d2 = _grown(self._d2, n_tracks, n_detections)
        if self._s_inv.shape[1] < n_tracks:
            self._s_inv = _grown(self._s_inv, 4, n_tracks)
            self._match = _grown(self._match, n_tracks)
        if self._busy.shape[1] < total:
            self._busy = _grown(self._busy, 2, total)

    # -- one frame -----------------------------------------------------------------------------
    def step(
        self, frame: int, detections: npt.ArrayLike | object, camera_to_world: npt.ArrayLike
    ) -> FrameTracks:
        """Process one frame (module docstring) and return its live tracks.

        Parameters
        ----------
        frame : int
            Frame index, larger than that of the previous step.
        detections : sequence of TreeDetection or array-like of shape (M, 6)
            The frame's detections in its camera frame; an array has the columns
            ``x_m y_m z_bottom_m diameter_m height_m score``.
        camera_to_world : array-like of shape (4, 4)
            The frame's pose.

        Raises
        ------
        ValueError
            For a frame not after the previous one, malformed or non-finite detections or pose
            (the tracker is left as it was).
        """
        frame = int(frame)
        if self._last_frame is not None and frame <= self._last_frame:
            raise ValueError(f"frames must increase: {frame} after {self._last_frame}")
        det = _as_rows(detections)
        pose = _check_pose(camera_to_world)
        n = int(self._state[0])
        self._reserve(n, len(det))
        table, archive, state = self._table, self._archive, self._state
        z, s_inv, match = self._z, self._s_inv, self._match
        d2, busy = self._d2, self._busy
        code, m, cost = begin_frame(
            table, archive, state, det, pose, self._params, z, d2, s_inv, match, busy
        )
        if code == BAD_POSE:
            raise ValueError("camera_to_world must be a finite (4, 4) matrix")
        if code == BAD_DETECTIONS:
            raise ValueError("detections must be finite")
        self._last_frame = frame
        rows_a, cols_a = linear_sum_assignment(cost) if code == CONFLICT else _NO_PAIRS
        rows = finish_frame(
            table, archive, state, pose, self._params, z, m, s_inv, match, frame, d2, busy,
            rows_a, cols_a,
        )  # fmt: skip
        return FrameTracks(frame, rows)

    # -- the map -------------------------------------------------------------------------------
    def tree_map(self) -> TreeMap:
        """One row per confirmed track so far, deleted or alive, by increasing id."""
        live = self._tracks[:, self._tracks[HITS] >= self.config.min_hits]
        table = np.concatenate([self._archive[:, : self._state[1]], live], axis=1)
        table = table[:, np.argsort(table[ID], kind="stable")]
        return TreeMap(
            ids=table[ID].astype(np.int64),
            x_m=table[X].copy(),
            y_m=table[Y].copy(),
            diameter_m=table[W].copy(),
            diameter_sd_m=np.sqrt(table[PWW]),
            observations=table[HITS].astype(np.int64),
            first_frame=table[FIRST].astype(np.int64),
            last_frame=table[LAST].astype(np.int64),
            z_bottom_m=table[ZB].copy(),
            height_m=table[HT].copy(),
        )
