"""Moved to :mod:`app.services.review.progress`; this re-export goes in a later release (ADR 0009)."""

from app.services.review.progress import (
    CANDIDATE_NOTE,
    ReviewCounts,
    check_review,
    count_review,
    count_text,
    review_progress,
    review_shortfall,
    set_review_complete,
    task_clusters,
    task_counts,
)

__all__ = [
    "CANDIDATE_NOTE",
    "ReviewCounts",
    "check_review",
    "count_review",
    "count_text",
    "review_progress",
    "review_shortfall",
    "set_review_complete",
    "task_clusters",
    "task_counts",
]
