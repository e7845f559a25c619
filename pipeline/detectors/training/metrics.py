"""Per-epoch metrics: loss terms, validation loss, and the paper's per-range-bin scores."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.family import TrainingFrame
from pipeline.evaluation.range_bins import FramePair, RangeBinConfig, evaluate_frames

__all__ = ["BinMetrics", "EpochMetrics", "range_bin_metrics"]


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
    """

    epoch: int
    seconds: float
    elapsed_s: float
    learning_rate: float
    train_losses: Mapping[str, float]
    val_losses: Mapping[str, float]
    bins: tuple[BinMetrics, ...]
    best: bool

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
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EpochMetrics:
        return cls(
            epoch=int(d["epoch"]), seconds=float(d["seconds"]), elapsed_s=float(d["elapsed_s"]),
            learning_rate=float(d["learning_rate"]),
            train_losses={k: _number(v) for k, v in d["train_losses"].items()},
            val_losses={k: _number(v) for k, v in d["val_losses"].items()},
            bins=tuple(_bin_from_dict(b) for b in d["bins"]),
            best=bool(d["best"]),
        )  # fmt: skip


def _bin_from_dict(b: Mapping[str, Any]) -> BinMetrics:
    return BinMetrics(
        lo_m=float(b["lo_m"]), hi_m=float(b["hi_m"]), matched=int(b["matched"]),
        false_positives=int(b["false_positives"]), missed=int(b["missed"]),
        recall=_number(b["recall"]), precision=_number(b["precision"]),
        median_diameter_error_m=_number(b["median_diameter_error_m"]),
    )  # fmt: skip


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
