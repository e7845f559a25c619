"""Evaluation of the pipeline against simulator ground truth (pure: arrays in, numbers out).

* :mod:`pipeline.evaluation.detection`: Hungarian matching of proposed clusters to trees,
  recall and false-cluster rate, DBH errors.
* :mod:`pipeline.evaluation.labels`: per-frame label boxes against ground-truth boxes of the seen
  trunk surface, per range bin.
"""

from pipeline.evaluation.detection import (
    DbhStats,
    DetectionMetrics,
    Matching,
    dbh_errors,
    detection_metrics,
    match_clusters,
)
from pipeline.evaluation.labels import (
    BinStats,
    LabelEvaluation,
    hull_vertices,
    label_errors,
    observable_trees,
)

__all__ = [
    "BinStats",
    "DbhStats",
    "DetectionMetrics",
    "LabelEvaluation",
    "Matching",
    "dbh_errors",
    "detection_metrics",
    "hull_vertices",
    "label_errors",
    "match_clusters",
    "observable_trees",
]
