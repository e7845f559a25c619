"""Moved to :mod:`app.services.review.progress`; this re-export goes in a later release (ADR 0009)."""

from app.services.review.progress import (
    review_progress,
    set_review_complete,
)

__all__ = [
    "review_progress",
    "set_review_complete",
]
