"""Moved to :mod:`app.services.review.history`; this re-export goes in a later release (ADR 0009)."""

from app.services.review.history import (
    HistoryStep,
    cluster_history,
    redo,
    touched,
    undo,
)

__all__ = [
    "HistoryStep",
    "cluster_history",
    "redo",
    "touched",
    "undo",
]
