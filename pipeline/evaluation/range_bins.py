"""The paper's single-frame protocol: per-frame matching, counts and errors per range bin.

For each frame, detections and ground-truth trees (both in that frame's camera coordinates:
x forward, y left, metres) farther than ``eval_range_m`` from the camera are dropped; the rest are
paired one to one by linear assignment on the 2-D centre distance, pairs farther apart than
``match_distance_m`` not allowed (:func:`pipeline.evaluation.detection.match_clusters`). A pair is
*matched* and binned by the tree's range; an unpaired detection is a *false positive*, binned by
its own range; an unpaired tree is *missed*, binned by its range. Bins are ``[k * bin_m,
(k + 1) * bin_m)``. Errors are absolute: ``|dx|``, ``|dy|``, the 2-D position error and
``|d_diameter|`` of each matched pair.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.evaluation.detection import match_clusters

__all__ = ["BinStats", "FramePair", "RangeBinConfig", "RangeBinReport", "evaluate_frames"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RangeBinConfig:
    """Parameters of the protocol (defaults: the paper's).

    Parameters
    ----------
    bin_m : float, default=1.0
        Width of a range bin, metres, > 0.
    eval_range_m : float, default=15.0
        Detections and trees farther from the camera (horizontally) are ignored, metres, > 0.
    match_distance_m : float, default=1.0
        Largest centre distance of a matched pair, metres, > 0.
    """

    bin_m: float = 1.0
    eval_range_m: float = 15.0
    match_distance_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("bin_m", "eval_range_m", "match_distance_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"RangeBinConfig: {name} must be a number > 0, got {value!r}")

    @property
    def n_bins(self) -> int:
        return max(1, math.ceil(self.eval_range_m / self.bin_m - 1e-9))


@dataclass(frozen=True, eq=False)
class FramePair:
    """One frame's detections and truth, rows ``[x_m, y_m, diameter_m]`` in the camera frame."""

    detections: FloatArray
    truth: FloatArray

    @classmethod
    def of(cls, detections: npt.ArrayLike, truth: npt.ArrayLike) -> FramePair:
        return cls(_rows(detections, "detections"), _rows(truth, "truth"))


def _rows(values: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) (x_m, y_m, diameter_m), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


@dataclass(frozen=True)
class BinStats:
    """Counts and absolute errors of one range bin ``[lo_m, hi_m)``.

    The error fields are ``(median, 25th percentile, 75th percentile)`` in metres over the
    bin's matched pairs, or NaNs when it has none.
    """

    lo_m: float
    hi_m: float
    matched: int
    false_positives: int
    missed: int
    x_error_m: tuple[float, float, float]
    y_error_m: tuple[float, float, float]
    position_error_m: tuple[float, float, float]
    diameter_error_m: tuple[float, float, float]

    @property
    def recall(self) -> float:
        total = self.matched + self.missed
        return self.matched / total if total else math.nan

    @property
    def precision(self) -> float:
        total = self.matched + self.false_positives
        return self.matched / total if total else math.nan

    @property
    def false_positive_rate(self) -> float:
        """False positives among this bin's detections (``1 - precision``)."""
        total = self.matched + self.false_positives
        return self.false_positives / total if total else math.nan

    @property
    def f1(self) -> float:
        denom = 2 * self.matched + self.false_positives + self.missed
        return 2 * self.matched / denom if denom else math.nan

    def as_dict(self) -> dict[str, float | int]:
        return {
            "lo_m": self.lo_m, "hi_m": self.hi_m, "matched": self.matched,
            "false_positives": self.false_positives, "missed": self.missed,
            "recall": self.recall, "precision": self.precision, "f1": self.f1,
            "median_x_error_m": self.x_error_m[0], "median_y_error_m": self.y_error_m[0],
            "median_position_error_m": self.position_error_m[0],
            "median_diameter_error_m": self.diameter_error_m[0],
            "p25_diameter_error_m": self.diameter_error_m[1],
            "p75_diameter_error_m": self.diameter_error_m[2],
        }  # fmt: skip


@dataclass(frozen=True)
class RangeBinReport:
    """Per-bin statistics of a set of frames, bins from the camera outwards."""

    config: RangeBinConfig
    frames: int
    bins: tuple[BinStats, ...]

    def totals(self) -> dict[str, int]:
        return {
            "matched": sum(b.matched for b in self.bins),
            "false_positives": sum(b.false_positives for b in self.bins),
            "missed": sum(b.missed for b in self.bins),
        }


def _spread(values: list[float]) -> tuple[float, float, float]:
    if not values:
        return (math.nan, math.nan, math.nan)
    q = np.percentile(np.asarray(values), [50, 25, 75])
    return (float(q[0]), float(q[1]), float(q[2]))


def evaluate_frames(
    frames: Iterable[FramePair], config: RangeBinConfig | None = None
) -> RangeBinReport:
    """Score detections against truth frame by frame (module docstring)."""
    cfg = config or RangeBinConfig()
    n = cfg.n_bins
    matched, fps, missed = np.zeros(n, int), np.zeros(n, int), np.zeros(n, int)
    errs: list[dict[str, list[float]]] = [{"x": [], "y": [], "pos": [], "d": []} for _ in range(n)]

    def bin_of(xy: FloatArray) -> npt.NDArray[np.intp]:
        r = np.hypot(xy[:, 0], xy[:, 1])
        return np.minimum((r / cfg.bin_m).astype(np.intp), n - 1)

    count = 0
    for pair in frames:
        count += 1
        det, tru = pair.detections, pair.truth
        det = det[np.hypot(det[:, 0], det[:, 1]) <= cfg.eval_range_m]
        tru = tru[np.hypot(tru[:, 0], tru[:, 1]) <= cfg.eval_range_m]
        m = match_clusters(det[:, :2], tru[:, :2], max_distance_m=cfg.match_distance_m)
        if len(m.false_positives):
            np.add.at(fps, bin_of(det[m.false_positives]), 1)
        if len(m.misses):
            np.add.at(missed, bin_of(tru[m.misses]), 1)
        if len(m.pairs):
            d, t = det[m.pairs[:, 0]], tru[m.pairs[:, 1]]
            bins = bin_of(t)
            np.add.at(matched, bins, 1)
            for k, dd, tt in zip(bins, d, t, strict=True):
                errs[k]["x"].append(abs(dd[0] - tt[0]))
                errs[k]["y"].append(abs(dd[1] - tt[1]))
                errs[k]["pos"].append(math.hypot(dd[0] - tt[0], dd[1] - tt[1]))
                errs[k]["d"].append(abs(dd[2] - tt[2]))
    bins_out = tuple(
        BinStats(
            lo_m=k * cfg.bin_m,
            hi_m=min((k + 1) * cfg.bin_m, cfg.eval_range_m),
            matched=int(matched[k]),
            false_positives=int(fps[k]),
            missed=int(missed[k]),
            x_error_m=_spread(errs[k]["x"]),
            y_error_m=_spread(errs[k]["y"]),
            position_error_m=_spread(errs[k]["pos"]),
            diameter_error_m=_spread(errs[k]["d"]),
        )
        for k in range(n)
    )
    return RangeBinReport(config=cfg, frames=count, bins=bins_out)
