"""Reads for the 3-D review view (``labeler``): the run it shows, a cheap change stamp, the trajectory.

The view polls :func:`view_stamp` about once a second per sequence to push changes made by other
clients, the REST API or scripts; it is two small aggregate queries.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
from sqlmodel import Session, col, func, select

from app.models import Cluster, ClusterSet, Frame
from app.services.clustering import latest_cluster_set
from app.services.errors import Conflict
from app.services.sequences import get_sequence
from app.services.storage import sequence_store, storage_errors
from pipeline.store.layout import POSES_KEY, POSES_REFINED_KEY


@dataclass(frozen=True)
class ViewStamp:
    """Changes whenever a committed edit changes what the review view shows."""

    cluster_set_id: int | None
    labels_version: int
    cluster_rows: int
    version_sum: int
    review_complete: bool


def view_run(session: Session, *, sequence_id: int) -> ClusterSet:
    """The run the view reviews: the sequence's latest. NotFound / Conflict (no run yet)."""
    sequence = get_sequence(session, sequence_id=sequence_id)
    run = latest_cluster_set(session, sequence_id=sequence_id)
    if run is None:
        raise Conflict(
            f"sequence {sequence.name!r} has no clustering run yet; cluster it before reviewing"
        )
    session.refresh(run)
    return run


def view_stamp(session: Session, *, sequence_id: int) -> ViewStamp:
    sequence = get_sequence(session, sequence_id=sequence_id)
    session.refresh(sequence)
    run = latest_cluster_set(session, sequence_id=sequence_id)
    if run is None or run.id is None:
        return ViewStamp(None, 0, 0, 0, sequence.review_complete)
    session.refresh(run)
    rows, versions = session.exec(
        select(func.count(), func.coalesce(func.sum(Cluster.version), 0)).where(
            col(Cluster.cluster_set_id) == run.id
        )
    ).one()
    return ViewStamp(run.id, run.labels_version, int(rows), int(versions), sequence.review_complete)


def trajectory_positions(
    session: Session, *, data_dir: Path, sequence_id: int
) -> npt.NDArray[np.float64]:
    """World positions (N, 3) of the camera per frame: the refined poses when the map used them."""
    sequence = get_sequence(session, sequence_id=sequence_id)
    if sequence.storage_dir:
        store = sequence_store(data_dir, sequence)
        for key in (POSES_REFINED_KEY, POSES_KEY):
            if store.exists(key):
                with storage_errors():
                    poses = np.asarray(store.read(key), dtype=np.float64)
                if poses.ndim == 3 and poses.shape[1:] == (4, 4):
                    return poses[:, :3, 3].copy()
    frames = session.exec(
        select(Frame.pose).where(Frame.sequence_id == sequence_id).order_by(col(Frame.index))
    ).all()
    if not frames:
        return np.zeros((0, 3))
    return np.array([[p[3], p[7], p[11]] for p in frames], dtype=np.float64)
