"""Moved to :mod:`app.services.review.view`; this re-export goes in a later release (ADR 0009)."""

from app.services.review.view import (
    ViewStamp,
    trajectory_positions,
    view_run,
    view_stamp,
)

__all__ = [
    "ViewStamp",
    "trajectory_positions",
    "view_run",
    "view_stamp",
]
