"""Moved to :mod:`pipeline.evaluation.pipeline_run`; this re-export goes in a later release (ADR 0009)."""

from pipeline.evaluation.pipeline_run import (
    PipelineRun,
    QualityReport,
    evaluate_run,
    run_pipeline,
    tree_foot,
)

__all__ = [
    "PipelineRun",
    "QualityReport",
    "evaluate_run",
    "run_pipeline",
    "tree_foot",
]
