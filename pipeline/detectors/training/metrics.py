"""Per-epoch metrics: loss terms, validation loss, and the paper's per-range-bin scores."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.family import TrainingFrame
from pipeline.evaluation.detection import match_clusters
from pipeline.evaluation.range_bins import FramePair, RangeBinConfig, evaluate_frames

__all__ = [
    "BinMetrics",
    "EpochMetrics",
    "calibrate_score_threshold",
    "fit_range_bias",
    "measurement_sd",
    "range_bin_metrics",
    "remove_range_bias",
]

#: Score thresholds :func:`calibrate_score_threshold` tries (each at least the family's floor).
THRESHOLD_CANDIDATES: tuple[float, ...] = tuple(round(0.05 * k, 2) for k in range(1, 19))

#: Fewest matched validation pairs from which :func:`measurement_sd` estimates anything.
MIN_PAIRS_FOR_SD = 10
#: Smallest standard deviation :func:`measurement_sd` reports, metres (R must stay positive).
MIN_SD_M = 0.01


@dataclass(frozen=True)
class BinMetrics:
    """Validation scores of one range bin ``[lo_m, hi_m)`` (NaN where undefined)."""

    lo_m: float
    hi_m: float
    matched: int
    false_positives: int
    missed: int
    recall: float
    precision: float
    median_diameter_error_m: float

    def as_dict(self) -> dict[str, Any]:
        return {k: _json_number(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class EpochMetrics:
    """What one training epoch measured.

    Attributes
    ----------
    epoch : int
        1-based epoch number.
    seconds : float
        Wall time of the epoch (training and validation), seconds.
    elapsed_s : float
        Training wall time so far, over resumptions, seconds.
    learning_rate : float
    train_losses : mapping of str to float
        Mean of each loss term over the epoch's batches (``"total"`` included).
    val_losses : mapping of str to float
        The same on the validation split (no augmentation, eval mode).
    bins : tuple of BinMetrics
        Validation detections against the validation labels, the paper's protocol
        (:mod:`pipeline.evaluation.range_bins`), 1 m bins to 15 m.
    best : bool
        Whether this epoch's validation loss is the best so far (checkpoint_best.pt holds it).
    measurement_sd_m : (float, float, float) or None, default=None
        The validation detections' errors as standard deviations of x, y and diameter (m,
        :func:`measurement_sd`): the tracker's default measurement noise for this model; None
        with too few matches.
    score_threshold : float or None, default=None
        The smallest score kept, calibrated on the validation frames
        (:func:`calibrate_score_threshold`); ``bins`` and ``measurement_sd_m`` are of the
        detections it keeps. None: not calibrated (every decoded detection kept).
    range_bias_per_m : float or None, default=None
        The detections' mean error along their viewing ray per metre of range squared
        (1/m, :func:`fit_range_bias`), removed from ``bins`` and ``measurement_sd_m``'s
        detections and by a loaded model. None: not calibrated.
    """

    epoch: int
    seconds: float
    elapsed_s: float
    learning_rate: float
    train_losses: Mapping[str, float]
    val_losses: Mapping[str, float]
    bins: tuple[BinMetrics, ...]
    best: bool
    measurement_sd_m: tuple[float, float, float] | None = None
    score_threshold: float | None = None
    range_bias_per_m: float | None = None

    @property
    def val_loss(self) -> float:
        return float(self.val_losses["total"])

    def as_dict(self) -> dict[str, Any]:
        return {
            "epoch": self.epoch, "seconds": self.seconds, "elapsed_s": self.elapsed_s,
            "learning_rate": self.learning_rate,
            "train_losses": {k: _json_number(v) for k, v in self.train_losses.items()},
            "val_losses": {k: _json_number(v) for k, v in self.val_losses.items()},
            "bins": [b.as_dict() for b in self.bins], "best": self.best,
            "measurement_sd_m": None if self.measurement_sd_m is None
            else list(self.measurement_sd_m),
            "score_threshold": self.score_threshold, "range_bias_per_m": self.range_bias_per_m,
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EpochMetrics:
        return cls(
            epoch=int(d["epoch"]), seconds=float(d["seconds"]), elapsed_s=float(d["elapsed_s"]),
            learning_rate=float(d["learning_rate"]),
            train_losses={k: _number(v) for k, v in d["train_losses"].items()},
            val_losses={k: _number(v) for k, v in d["val_losses"].items()},
            bins=tuple(_bin_from_dict(b) for b in d["bins"]),
            best=bool(d["best"]), measurement_sd_m=_triple(d.get("measurement_sd_m")),
            score_threshold=None if d.get("score_threshold") is None
            else float(d["score_threshold"]),
            range_bias_per_m=None if d.get("range_bias_per_m") is None
            else float(d["range_bias_per_m"]),
        )  # fmt: skip


def _bin_from_dict(b: Mapping[str, Any]) -> BinMetrics:
    return BinMetrics(
        lo_m=float(b["lo_m"]), hi_m=float(b["hi_m"]), matched=int(b["matched"]),
        false_positives=int(b["false_positives"]), missed=int(b["missed"]),
        recall=_number(b["recall"]), precision=_number(b["precision"]),
        median_diameter_error_m=_number(b["median_diameter_error_m"]),
    )  # fmt: skip


def _triple(value: Any) -> tuple[float, float, float] | None:
    if value is None:
        return None
    a, b, c = (float(v) for v in value)
    return (a, b, c)


def _json_number(value: Any) -> Any:
    """NaN as None (JSON has no NaN)."""
    return None if isinstance(value, float) and math.isnan(value) else value


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def range_bin_metrics(
    frames: Sequence[TrainingFrame],
    detections: Sequence[Sequence[TreeDetection]],
    config: RangeBinConfig | None = None,
) -> tuple[BinMetrics, ...]:
    """Score per-frame detections against the frames' labels (the paper's protocol)."""
    pairs = [
        FramePair.of(
            [[d.x_m, d.y_m, d.diameter_m] for d in found],
            [[t.x_m, t.y_m, t.diameter_m] for t in frame.trees],
        )
        for frame, found in zip(frames, detections, strict=True)
    ]
    report = evaluate_frames(pairs, config)
    return tuple(
        BinMetrics(
            b.lo_m,
            b.hi_m,
            b.matched,
            b.false_positives,
            b.missed,
            b.recall,
            b.precision,
            b.diameter_error_m[0],
        )
        for b in report.bins
    )


def measurement_sd(
    frames: Sequence[TrainingFrame],
    detections: Sequence[Sequence[TreeDetection]],
    *,
    max_range_m: float = 10.0,
    match_distance_m: float = 1.0,
) -> tuple[float, float, float] | None:
    """A detector's measurement noise on labelled frames: the tracker's default ``R``.

    Detections and labels within ``max_range_m`` (m, horizontal) are paired per frame as in the
    paper's protocol (linear assignment on the centre distance, at most ``match_distance_m``);
    for each of ``x`` (forward), ``y`` (left) and the diameter the standard deviation of the
    signed errors ``detection - label`` is estimated robustly as ``1.4826 * median(|error|)``
    (a bias counts as error, as the tracker cannot remove it), at least :data:`MIN_SD_M`.

    Returns
    -------
    (sd_x_m, sd_y_m, sd_diameter_m) or None
        Metres; None with fewer than :data:`MIN_PAIRS_FOR_SD` pairs.
    """
    errors: list[list[float]] = []
    for frame, found in zip(frames, detections, strict=True):
        det = [
            [d.x_m, d.y_m, d.diameter_m] for d in found if math.hypot(d.x_m, d.y_m) <= max_range_m
        ]
        tru = [[t.x_m, t.y_m, t.diameter_m] for t in frame.trees
               if math.hypot(t.x_m, t.y_m) <= max_range_m]  # fmt: skip
        if not det or not tru:
            continue
        m = match_clusters(
            [r[:2] for r in det], [r[:2] for r in tru], max_distance_m=match_distance_m
        )
        for i, j in m.pairs:
            errors.append([det[i][k] - tru[j][k] for k in range(3)])
    if len(errors) < MIN_PAIRS_FOR_SD:
        return None
    sd = [max(MIN_SD_M, 1.4826 * float(np.median(np.abs(col)))) for col in np.asarray(errors).T]
    return (sd[0], sd[1], sd[2])


def calibrate_score_threshold(
    frames: Sequence[TrainingFrame],
    detections: Sequence[Sequence[TreeDetection]],
    *,
    floor: float = 0.0,
    max_range_m: float = 10.0,
    candidates: Sequence[float] = THRESHOLD_CANDIDATES,
) -> tuple[float, float]:
    """The score threshold that maximises the F1 of the detections on labelled frames.

    For each candidate threshold ``t >= floor`` (and ``floor`` itself) the detections with
    ``score >= t`` are scored by the paper's protocol; F1 is ``2 M / (2 M + FP + missed)`` over
    the bins within ``max_range_m`` (m). Ties go to the lower threshold.

    Returns
    -------
    (threshold, f1)
        ``f1`` is NaN when the frames hold no labels nor detections within range.
    """
    tries = sorted({float(floor), *(float(t) for t in candidates if t >= floor)})
    n_bins = max(1, math.ceil(max_range_m))
    best = (tries[0], -1.0)
    for t in tries:
        pairs = [
            FramePair.of(
                [[d.x_m, d.y_m, d.diameter_m] for d in found if d.score >= t],
                [[x.x_m, x.y_m, x.diameter_m] for x in frame.trees],
            )
            for frame, found in zip(frames, detections, strict=True)
        ]
        bins = evaluate_frames(pairs).bins[:n_bins]
        m = sum(b.matched for b in bins)
        denom = 2 * m + sum(b.false_positives + b.missed for b in bins)
        f1 = 2 * m / denom if denom else math.nan
        if not math.isnan(f1) and f1 > best[1]:
            best = (t, f1)
    return best if best[1] >= 0 else (tries[0], math.nan)


def fit_range_bias(
    frames: Sequence[TrainingFrame],
    detections: Sequence[Sequence[TreeDetection]],
    *,
    max_range_m: float = 10.0,
    match_distance_m: float = 1.0,
) -> float | None:
    """The detections' error along their viewing ray as ``k * r**2`` (least squares over the
    pairs within ``max_range_m``, paired as in the paper's protocol): ``k`` in 1/m.

    A stereo point's depth error grows with the square of the range, and a pseudo-lidar frame
    keeps the nearest of the pixels of each cell, so trunks appear nearer the camera the farther
    they are; :func:`remove_range_bias` moves detections back by ``k * r**2``. None with fewer
    than :data:`MIN_PAIRS_FOR_SD` pairs.
    """
    r2, err = [], []
    for frame, found in zip(frames, detections, strict=True):
        det = [d for d in found if math.hypot(d.x_m, d.y_m) <= max_range_m]
        tru = [t for t in frame.trees if math.hypot(t.x_m, t.y_m) <= max_range_m]
        if not det or not tru:
            continue
        m = match_clusters([[d.x_m, d.y_m] for d in det], [[t.x_m, t.y_m] for t in tru],
                           max_distance_m=match_distance_m)  # fmt: skip
        for i, j in m.pairs:
            r = math.hypot(det[i].x_m, det[i].y_m)
            if r <= 0:
                continue
            radial = ((det[i].x_m - tru[j].x_m) * det[i].x_m + (det[i].y_m - tru[j].y_m)
                      * det[i].y_m) / r  # fmt: skip
            r2.append(r * r)
            err.append(radial)
    if len(r2) < MIN_PAIRS_FOR_SD:
        return None
    a, e = np.asarray(r2), np.asarray(err)
    return float(a @ e / (a @ a))


def remove_range_bias(found: Sequence[TreeDetection], k_per_m: float) -> tuple[TreeDetection, ...]:
    """``found`` with each centre moved along its viewing ray by ``-k_per_m * r**2`` (m)."""
    out = []
    for d in found:
        r = math.hypot(d.x_m, d.y_m)
        scale = 1.0 - k_per_m * r if r > 0 else 1.0
        out.append(replace(d, x_m=d.x_m * scale, y_m=d.y_m * scale))
    return tuple(out)
