"""The review of cluster runs: decisions, geometric edits, undo and redo, progress.

One import for callers (routes, CLI, jobs, the 3-D view); the work lives in

* :mod:`app.services.review.actions`: accept, delete, restore, promote (with versions);
* :mod:`app.services.review.edits`: draw, fit box, merge, split;
* :mod:`app.services.review.history`: undo and redo per user, a cluster's history;
* :mod:`app.services.review.progress`: progress counts, marking a review complete;
* :mod:`app.services.review.labels`: how an edit of point labels is committed (durability);
* :mod:`app.services.review.common`: permissions, snapshots, compare-and-set updates.
"""

from __future__ import annotations

from app.services.review.actions import ReviewAction, accept_all_proposed, apply_action
from app.services.review.common import EDIT_ACTIONS, get_cluster, public
from app.services.review.edits import (
    MAX_PARTS,
    box3d,
    draw_cluster,
    draw_cluster_from_points,
    fit_box,
    merge_clusters,
    split_cluster,
)
from app.services.review.history import HistoryStep, cluster_history, redo, undo
from app.services.review.labels import RunArrays, load_run
from app.services.review.progress import review_progress, set_review_complete

__all__ = [
    "EDIT_ACTIONS",
    "MAX_PARTS",
    "HistoryStep",
    "ReviewAction",
    "RunArrays",
    "accept_all_proposed",
    "apply_action",
    "box3d",
    "cluster_history",
    "draw_cluster",
    "draw_cluster_from_points",
    "fit_box",
    "get_cluster",
    "load_run",
    "merge_clusters",
    "public",
    "redo",
    "review_progress",
    "set_review_complete",
    "split_cluster",
    "undo",
]
