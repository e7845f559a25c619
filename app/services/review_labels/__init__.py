"""Moved to :mod:`app.services.review.labels`; this re-export goes in a later release (ADR 0009)."""

from app.services.review.labels import (
    GROUND_MARGIN_M,
    RunArrays,
    T,
    commit_change,
    load_run,
    read_patch,
)

__all__ = [
    "GROUND_MARGIN_M",
    "RunArrays",
    "T",
    "commit_change",
    "load_run",
    "read_patch",
]
