"""The paper's tree tracker: one Kalman filter per tree, batched over all live tracks.

Per frame (:meth:`TreeTracker.step`), given the frame's detections (camera frame) and its
camera-to-world pose:

1. Detections below ``min_score`` or outside the field of view are ignored; the others'
   bottom centres are moved into the world frame with the pose: measurements ``z = [x, y, w]``.
2. Every track is predicted (``P += Q``) and those whose trunk is no longer in the camera's field
   of view (:class:`~pipeline.tracking.config.FieldOfView`, in this frame's camera frame) are
   deleted: the camera has left them behind. A tree hidden behind another one *inside* the view
   keeps its track (it only misses detections).
3. Tracks and measurements are associated (:func:`~pipeline.tracking.associate.associate` on the
   squared Mahalanobis distances, chi-square gate); matched tracks are updated.
4. Tracks without a detection age by one frame; a confirmed track is deleted after
   ``max_age_frames`` frames in a row without one, a tentative one after
   ``tentative_max_age_frames``. Each unmatched measurement starts a tentative track
   (``P = R``); a track is confirmed once ``min_hits`` detections were associated with it.

"Frames" are the steps of the tracker: the frames it is given, in order (a strided recording
ages its tracks by one per kept frame).

All live tracks are one float64 table, one row per field of :data:`COLUMNS` and one column per
track, so that a frame costs a fixed number of whole-row array operations whatever the number of
trees. Every confirmed track, deleted or alive, is kept
for the tree map (:meth:`TreeTracker.tree_map`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.detectors.base import TreeDetection
from pipeline.tracking.associate import associate
from pipeline.tracking.config import FieldOfView, TrackerConfig
from pipeline.tracking.kalman import inverse_innovation, mahalanobis_sq, unpack, update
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
    """(M, 6) rows ``x y z_bottom diameter height score`` from detections or such an array."""
    if isinstance(detections, np.ndarray):
        arr = np.asarray(detections, dtype=np.float64)
    else:
        items = list(detections)  # type: ignore[call-overload]
        if items and isinstance(items[0], TreeDetection):
            arr = np.array(
                [(d.x_m, d.y_m, d.z_bottom_m, d.diameter_m, d.height_m, d.score) for d in items]
            )
        else:
            arr = np.asarray(items, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 6))
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise ValueError(
            "detections must be TreeDetections or an (M, 6) array of x_m y_m z_bottom_m "
            f"diameter_m height_m score, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("detections must be finite")
    return arr


def _check_pose(pose: npt.ArrayLike) -> FloatArray:
    m = np.asarray(pose, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"camera_to_world must be a finite (4, 4) matrix, got shape {m.shape}")
    return m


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
        self._r_cam = (sx * sx, sy * sy, sw * sw)
        qx, qy, qw = cfg.process_sd_m
        self._q = np.array([qx * qx, 0.0, qy * qy, qw * qw])[:, None]
        self._gate = cfg.gate
        self._tentative_penalty = self._gate if cfg.prefer_confirmed else 0.0
        half = np.radians(self.fov.horizontal_fov_deg) / 2
        self._tan_half, self._half_inv_cos = float(np.tan(half)), float(0.5 / np.cos(half))
        self._range_sq = self.fov.max_range_m**2
        self._tracks = np.zeros((len(COLUMNS), 0))
        self._archive: list[FloatArray] = []
        self._next_id = 0
        self._last_frame: int | None = None

    # -- state ---------------------------------------------------------------------------------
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
        wedge ``|y| <= x tan(h)`` (distance of the centre to its edge line <= w / 2)."""
        return np.asarray(
            (x > 0)
            & (x * x + y * y <= self._range_sq)
            & (np.abs(y) <= x * self._tan_half + w * self._half_inv_cos)
        )

    def _r_world(self, rot: FloatArray) -> FloatArray:
        """Packed ``R`` in the world frame: the camera's x/y noise rotated with the pose."""
        rxx, ryy, rww = self._r_cam
        a, b, c, d = rot[0, 0], rot[0, 1], rot[1, 0], rot[1, 1]
        return np.array(
            [a * a * rxx + b * b * ryy, a * c * rxx + b * d * ryy, c * c * rxx + d * d * ryy, rww]
        )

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
        """
        frame = int(frame)
        if self._last_frame is not None and frame <= self._last_frame:
            raise ValueError(f"frames must increase: {frame} after {self._last_frame}")
        det = _as_rows(detections).T  # (6, M)
        pose = _check_pose(camera_to_world)
        self._last_frame = frame
        rot, origin = pose[:3, :3], pose[:3, 3:4]
        cfg = self.config
        if det.shape[1]:
            keep = self._in_view(det[0], det[1], det[3])
            if cfg.min_score > -np.inf:
                keep &= det[5] >= cfg.min_score
            if not keep.all():
                det = det[:, keep]
        # measurements z = [x, y, w]: bottom centres in the world frame, detected diameters
        z = rot @ det[:3] + origin
        z_bottom = z[2].copy()
        z[2] = det[3]
        t = self._tracks
        t[PXX : PWW + 1] += self._q  # predict: x' = x, P' = P + Q
        t[MATCHED] = 0.0
        if t.shape[1]:
            cam = rot.T @ (t[(X, Y, ZB), :] - origin)
            visible = self._in_view(cam[0], cam[1], t[W])
            if not visible.all():
                self._drop(~visible)
                t = self._tracks
        if t.shape[1] and z.shape[1]:
            s_inv = inverse_innovation(t[PXX : PWW + 1], self._r_world(rot))
            d2 = mahalanobis_sq(t[X : W + 1], s_inv, z)
            pairs = associate(d2, self._gate, row_penalty=t[PEN])
            rows, cols = pairs.tracks, pairs.detections
            if len(rows):
                sub = t[:, rows]
                x_new, p_new = update(
                    sub[X : W + 1], sub[PXX : PWW + 1], z[:, cols], s_inv[:, rows]
                )
                sub[X : W + 1] = x_new
                sub[PXX : PWW + 1] = p_new
                hits = sub[HITS] + 1
                sub[ZB] += (z_bottom[cols] - sub[ZB]) / hits
                sub[HT] += (det[4, cols] - sub[HT]) / hits
                sub[SC] = det[5, cols]
                sub[HITS] = hits
                sub[MISSES] = -1  # +1 below
                sub[LAST] = frame
                sub[MATCHED] = 1.0
                confirmed = hits >= cfg.min_hits
                sub[LIMIT] = np.where(confirmed, cfg.max_age_frames, cfg.tentative_max_age_frames)
                sub[PEN] = np.where(confirmed, 0.0, self._tentative_penalty)
                t[:, rows] = sub
                if len(rows) < z.shape[1]:
                    free = pairs.unmatched_detections
                    z, z_bottom, det = z[:, free], z_bottom[free], det[:, free]
                else:
                    z = z[:, :0]
        if t.shape[1]:
            t[MISSES] += 1
            old = t[MISSES] >= t[LIMIT]
            if old.any():
                self._drop(old)
        if z.shape[1]:
            self._birth(frame, z, z_bottom, det, self._r_world(rot))
        return self._frame_output(frame, rot, origin)

    def _birth(
        self, frame: int, z: FloatArray, z_bottom: FloatArray, det: FloatArray, r: FloatArray
    ) -> None:
        k = z.shape[1]
        cfg = self.config
        confirmed = cfg.min_hits <= 1
        new = np.empty((len(COLUMNS), k))
        new[X : W + 1] = z
        new[HT] = det[4]
        new[SC] = det[5]
        new[ZB] = z_bottom
        new[PXX : PWW + 1] = r[:, None]
        new[ID] = np.arange(self._next_id, self._next_id + k)
        new[(HITS, MISSES, FIRST, LAST, MATCHED, LIMIT, PEN), :] = np.array(
            [1.0, 0.0, frame, frame, 1.0,
             cfg.max_age_frames if confirmed else cfg.tentative_max_age_frames,
             0.0 if confirmed else self._tentative_penalty]
        )[:, None]  # fmt: skip
        self._next_id += k
        self._tracks = np.concatenate([self._tracks, new], axis=1)

    def _drop(self, mask: npt.NDArray[np.bool_]) -> None:
        """Delete the tracks of ``mask``, keeping the confirmed ones for the tree map."""
        gone = self._tracks[:, mask]
        gone = gone[:, gone[HITS] >= self.config.min_hits]
        if gone.shape[1]:
            self._archive.append(gone)
        self._tracks = self._tracks[:, ~mask]

    def _frame_output(self, frame: int, rot: FloatArray, origin: FloatArray) -> FrameTracks:
        t = self._tracks
        out = np.empty((len(FRAME_TRACK_COLUMNS), t.shape[1]))
        out[0] = t[ID]
        np.greater_equal(t[HITS], self.config.min_hits, out=out[1])
        out[2] = t[MATCHED]
        out[3:6] = rot.T @ (t[(X, Y, ZB), :] - origin)
        out[6:9] = t[W : SC + 1]
        return FrameTracks(frame, out.T)

    # -- the map -------------------------------------------------------------------------------
    def tree_map(self) -> TreeMap:
        """One row per confirmed track so far, deleted or alive, by increasing id."""
        live = self._tracks[:, self._tracks[HITS] >= self.config.min_hits]
        table = np.concatenate([*self._archive, live], axis=1)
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
