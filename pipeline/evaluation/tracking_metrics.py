"""Multi-object tracking metrics of tree tracks: CLEAR MOT (MOTA, MOTP, ID switches) and IDF1.

Implemented here from their definitions (Bernardin and Stiefelhagen 2008, "Evaluating multiple
object tracking performance: the CLEAR MOT metrics"; Ristani et al. 2016, "Performance measures
and a data set for multi-target, multi-camera tracking"), with the matching conventions of the
maintained reference implementation, TrackEval. TrackEval itself (PyPI ``trackeval`` 1.3.0) is
not a dependency: it requires ``opencv-python``, and the project depends on
``opencv-python-headless``; both install the same ``cv2`` package, so installing one over the
other replaces its files and removing either breaks ``cv2`` for the whole environment (and it
pulls in ``pycocotools`` too). ``motmetrics`` 1.4 calls ``np.asfarray``, which NumPy 2 removed.
On the same frames these functions gave TrackEval's ``CLEAR`` and ``Identity`` results (with
its similarity set to ``1 - d / (2 * match_distance_m)`` and threshold 0.5; see the report of
the change).

Frames
    Each :class:`TrackingFrame` holds one frame's ground-truth trees and the tracker's output
    trees, each with an id and a 2-D position (metres, any common frame: the camera frame of
    that frame for the per-frame protocol). A tree and a track *can match* in a frame when their
    centres are at most ``match_distance_m`` apart.

CLEAR MOT
    Per frame, trees and tracks are paired by the Hungarian algorithm maximising the total score
    of the pairs that can match: 1000 for a pair that was also paired in the previous frame
    (CLEAR MOT keeps still-valid correspondences first) plus the similarity
    ``1 - d / (2 * match_distance_m)``, in [0.5, 1] (TrackEval's ``CLEAR`` with this similarity
    and its threshold 0.5).
    ``TP`` pairs, ``FN`` unpaired trees, ``FP`` unpaired tracks; an *ID switch* is a tree paired
    with a different track than the last time it was paired (any number of frames before).
    ``MOTA = 1 - (FN + FP + IDSW) / (number of tree instances)``, ``MOTP`` the mean centre
    distance of the pairs (metres; lower is better).

Identity (IDF1)
    Tree ids and track ids are matched one to one for the whole sequence so as to maximise the
    number of frames in which a matched tree and track can match (``IDTP``). ``IDFN`` and ``IDFP``
    are the tree and track instances left over; ``IDF1 = 2 IDTP / (2 IDTP + IDFP + IDFN)``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

__all__ = [
    "ClearMot",
    "IdentityScores",
    "TrackingFrame",
    "TrackingMetrics",
    "clear_mot",
    "frames_from_tracks",
    "identity_scores",
    "tracking_metrics",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class TrackingFrame:
    """One frame: ground-truth ids and positions, track ids and positions.

    Attributes
    ----------
    truth_ids : ndarray of shape (T,), int64
    truth_xy : ndarray of shape (T, 2), metres
    track_ids : ndarray of shape (K,), int64
    track_xy : ndarray of shape (K, 2), metres
    """

    truth_ids: IntArray
    truth_xy: FloatArray
    track_ids: IntArray
    track_xy: FloatArray

    @classmethod
    def of(
        cls,
        truth_ids: npt.ArrayLike,
        truth_xy: npt.ArrayLike,
        track_ids: npt.ArrayLike,
        track_xy: npt.ArrayLike,
    ) -> TrackingFrame:
        """Validated frame: ids unique within the frame, positions finite, shapes consistent."""
        t_ids, k_ids = _ids(truth_ids, "truth_ids"), _ids(track_ids, "track_ids")
        t_xy, k_xy = _xy(truth_xy, len(t_ids), "truth_xy"), _xy(track_xy, len(k_ids), "track_xy")
        return cls(t_ids, t_xy, k_ids, k_xy)


def _ids(values: npt.ArrayLike, name: str) -> IntArray:
    arr = np.asarray(values).reshape(-1)
    integral = np.issubdtype(arr.dtype, np.integer) or np.all(np.equal(np.mod(arr, 1), 0))
    if arr.size and not integral:
        raise ValueError(f"{name} must be integers")
    out = arr.astype(np.int64)
    if len(np.unique(out)) != len(out):
        raise ValueError(f"{name} must be unique within a frame")
    return out


def _xy(values: npt.ArrayLike, n: int, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0 and n == 0:
        return np.zeros((0, 2))
    if arr.shape != (n, 2) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite with shape ({n}, 2), got {arr.shape}")
    return arr


@dataclass(frozen=True)
class ClearMot:
    """CLEAR MOT figures (module docstring); counts are tree / track instances over frames."""

    mota: float
    motp_m: float
    true_positives: int
    false_positives: int
    false_negatives: int
    id_switches: int
    truth_instances: int
    frames: int


@dataclass(frozen=True)
class IdentityScores:
    """Identity figures (module docstring)."""

    idf1: float
    idp: float
    idr: float
    idtp: int
    idfp: int
    idfn: int


@dataclass(frozen=True)
class TrackingMetrics:
    """Both families of figures and the distance that defined a match."""

    clear: ClearMot
    identity: IdentityScores
    match_distance_m: float

    def as_dict(self) -> dict[str, float | int]:
        out: dict[str, float | int] = {"match_distance_m": self.match_distance_m}
        out.update(asdict(self.clear))
        out.update(asdict(self.identity))
        return out


def _check_distance(match_distance_m: float) -> None:
    if not (isinstance(match_distance_m, int | float) and math.isfinite(match_distance_m)):
        raise ValueError(f"match_distance_m must be a number > 0, got {match_distance_m!r}")
    if match_distance_m <= 0:
        raise ValueError(f"match_distance_m must be a number > 0, got {match_distance_m!r}")


def clear_mot(frames: Iterable[TrackingFrame], *, match_distance_m: float = 1.0) -> ClearMot:
    """CLEAR MOT over ``frames`` in order (module docstring).

    Parameters
    ----------
    frames : iterable of TrackingFrame
    match_distance_m : float, default=1.0
        Largest centre distance of a pair, metres, > 0 (the paper's protocol: 1 m).
    """
    _check_distance(match_distance_m)
    tp = fp = fn = idsw = n_truth = n_frames = 0
    dist_sum = 0.0
    last_track: dict[int, int] = {}  # tree id -> track of its last pair
    previous: dict[int, int] = {}  # tree id -> track paired in the previous frame
    for frame in frames:
        n_frames += 1
        t, k = len(frame.truth_ids), len(frame.track_ids)
        n_truth += t
        current: dict[int, int] = {}
        if t and k:
            d = cdist(frame.truth_xy, frame.track_xy)
            ok = d <= match_distance_m
            keep = np.array(
                [[previous.get(int(g)) == int(h) for h in frame.track_ids] for g in frame.truth_ids]
            )
            # score: 1000 for keeping a pair of the previous frame, plus the similarity
            # 1 - d / (2 * match_distance_m) in [0.5, 1]; pairs that cannot match score 0
            score = np.where(ok, 1000.0 * keep + 1.0 - d / (2.0 * match_distance_m), 0.0)
            rows, cols = linear_sum_assignment(score, maximize=True)
            good = ok[rows, cols]
            rows, cols = rows[good], cols[good]
            for r, c in zip(rows, cols, strict=True):
                g, h = int(frame.truth_ids[r]), int(frame.track_ids[c])
                if g in last_track and last_track[g] != h:
                    idsw += 1
                last_track[g] = h
                current[g] = h
            dist_sum += float(d[rows, cols].sum())
            matches = len(rows)
        else:
            matches = 0
        tp += matches
        fn += t - matches
        fp += k - matches
        previous = current
    mota = 1.0 - (fn + fp + idsw) / n_truth if n_truth else math.nan
    motp = dist_sum / tp if tp else math.nan
    return ClearMot(mota, motp, tp, fp, fn, idsw, n_truth, n_frames)


def identity_scores(
    frames: Iterable[TrackingFrame], *, match_distance_m: float = 1.0
) -> IdentityScores:
    """IDF1, IDP, IDR and their counts over ``frames`` (module docstring)."""
    _check_distance(match_distance_m)
    frames = list(frames)
    truth_index = {
        int(g): i for i, g in enumerate(sorted({int(g) for f in frames for g in f.truth_ids}))
    }
    track_index = {
        int(h): i for i, h in enumerate(sorted({int(h) for f in frames for h in f.track_ids}))
    }
    counts = np.zeros((len(truth_index), len(track_index)))
    n_truth = sum(len(f.truth_ids) for f in frames)
    n_track = sum(len(f.track_ids) for f in frames)
    for f in frames:
        if len(f.truth_ids) and len(f.track_ids):
            rows, cols = np.nonzero(cdist(f.truth_xy, f.track_xy) <= match_distance_m)
            g = [truth_index[int(v)] for v in f.truth_ids[rows]]
            h = [track_index[int(v)] for v in f.track_ids[cols]]
            np.add.at(counts, (g, h), 1)
    idtp = 0
    if counts.size:
        rows, cols = linear_sum_assignment(-counts)
        idtp = int(counts[rows, cols].sum())
    idfn, idfp = n_truth - idtp, n_track - idtp
    denom = 2 * idtp + idfp + idfn
    return IdentityScores(
        idf1=2 * idtp / denom if denom else math.nan,
        idp=idtp / n_track if n_track else math.nan,
        idr=idtp / n_truth if n_truth else math.nan,
        idtp=idtp,
        idfp=idfp,
        idfn=idfn,
    )


def tracking_metrics(
    frames: Sequence[TrackingFrame], *, match_distance_m: float = 1.0
) -> TrackingMetrics:
    """:func:`clear_mot` and :func:`identity_scores` of the same frames."""
    return TrackingMetrics(
        clear=clear_mot(frames, match_distance_m=match_distance_m),
        identity=identity_scores(frames, match_distance_m=match_distance_m),
        match_distance_m=float(match_distance_m),
    )


def frames_from_tracks(
    tracks_by_frame: Mapping[int, tuple[npt.ArrayLike, npt.ArrayLike]],
    truth_by_frame: Mapping[int, tuple[npt.ArrayLike, npt.ArrayLike]],
    *,
    eval_range_m: float = 15.0,
) -> list[TrackingFrame]:
    """Tracking frames of the frames that have truth, in frame order, within ``eval_range_m``.

    ``tracks_by_frame[f] = (track_ids (K,), xy (K, 2))`` and ``truth_by_frame[f] = (tree_ids
    (T,), xy (T, 2))``, both in frame ``f``'s camera frame (metres); trees and tracks farther
    than ``eval_range_m`` from the camera (horizontally) are left out, as in the paper's
    protocol. A frame with truth but no tracks has none.
    """
    _check_distance(eval_range_m)
    out = []
    for f in sorted(truth_by_frame):
        g_ids, g_xy = truth_by_frame[f]
        h_ids, h_xy = tracks_by_frame.get(f, (np.zeros(0, np.int64), np.zeros((0, 2))))
        g_xy, h_xy = np.asarray(g_xy, float).reshape(-1, 2), np.asarray(h_xy, float).reshape(-1, 2)
        g_in = np.hypot(g_xy[:, 0], g_xy[:, 1]) <= eval_range_m
        h_in = np.hypot(h_xy[:, 0], h_xy[:, 1]) <= eval_range_m
        out.append(
            TrackingFrame.of(
                np.asarray(g_ids).reshape(-1)[g_in],
                g_xy[g_in],
                np.asarray(h_ids).reshape(-1)[h_in],
                h_xy[h_in],
            )
        )
    return out
