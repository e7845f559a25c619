"""Undo and redo of a user's own review edits, built on the audit log.

They only read the database (and the run's stored label patches), so they work the same after a page
reload or a server restart.

* **undo** inverts the user's latest review edit on the sequence that is still in effect: each cluster it
  touched gets its state from before the edit back (with a version bump; a row the edit created is
  deleted and loses its points), and its label patch is reversed. The edit is marked ``undone_at`` and a
  ``review.undo`` event (``undo_of_id`` = the edit) is recorded.
* **redo** re-applies the edit undone most recently, unless the user made a new edit on the sequence
  since (which, as in any editor, ends the redo chain); it records ``review.redo``.

Both refuse (Conflict) when a later event of another user touched one of the clusters, when a cluster's
state is no longer what the edit (or the undo) left, or when the edit's points were relabelled since.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import update
from sqlalchemy.sql.elements import ColumnElement
from sqlmodel import Session, col, select

from app.models import AuditEvent, Cluster, ClusterSet, Role, User, utcnow
from app.services import audit
from app.services.errors import Conflict
from app.services.review.common import (
    EDIT_ACTIONS,
    REDO_ACTION,
    UNDO_ACTION,
    Snapshot,
    StaleWrite,
    cas_update,
    change_payload,
    cluster_values,
    current_json,
    get_cluster,
    require_editor,
    same_state,
    snapshot,
    void_state,
)
from app.services.review.labels import commit_change, load_run, read_patch
from app.services.sequences import get_sequence


@dataclass(frozen=True)
class HistoryStep:
    """The outcome of an undo or redo."""

    event: AuditEvent
    """The ``review.undo`` or ``review.redo`` event just recorded."""
    target: AuditEvent
    """The edit that was undone or redone."""
    clusters: list[Cluster]
    """The clusters it changed, as stored now."""
    labels_version: int | None
    """The run's labels version after it, when it changed point labels."""


def touched(event: AuditEvent) -> set[int]:
    """Ids of the clusters an event changed."""
    ids = {event.object_id} if event.object_type == "cluster" and event.object_id else set()
    for payload in (event.before, event.after):
        ids.update(int(k) for k in (payload or {}).get("clusters", {}))
    return ids


def _cluster_events(clusters: Any) -> ColumnElement[bool]:
    return (col(AuditEvent.object_type) == "cluster") & col(AuditEvent.object_id).in_(clusters)


def _in_sequence(sequence_id: int) -> ColumnElement[bool]:
    clusters = (
        select(Cluster.id)
        .join(ClusterSet, col(Cluster.cluster_set_id) == col(ClusterSet.id))
        .where(ClusterSet.sequence_id == sequence_id)
    )
    return _cluster_events(clusters)


def _in_run(cluster_set_id: int) -> ColumnElement[bool]:
    return _cluster_events(select(Cluster.id).where(Cluster.cluster_set_id == cluster_set_id))


def undo(
    session: Session,
    *,
    data_dir: Path,
    user_id: int,
    sequence_id: int,
    actor_role: Role | None = None,
) -> HistoryStep:
    """Undo the user's latest review edit on the sequence that is still in effect. Commits."""
    require_editor(actor_role, "undoing review edits")
    get_sequence(session, sequence_id=sequence_id)
    target = session.exec(
        select(AuditEvent)
        .where(
            AuditEvent.user_id == user_id,
            col(AuditEvent.action).in_(EDIT_ACTIONS),
            col(AuditEvent.undone_at).is_(None),
            _in_sequence(sequence_id),
        )
        .order_by(col(AuditEvent.id).desc())
        .limit(1)
    ).first()
    if target is None:
        raise Conflict(
            f"nothing to undo: you have no review edits in effect on sequence {sequence_id}"
        )
    return _invert(session, data_dir=data_dir, target=target, user_id=user_id, undo_event=None)


def redo(
    session: Session,
    *,
    data_dir: Path,
    user_id: int,
    sequence_id: int,
    actor_role: Role | None = None,
) -> HistoryStep:
    """Re-apply the review edit the user undid most recently on the sequence. Commits."""
    require_editor(actor_role, "redoing review edits")
    get_sequence(session, sequence_id=sequence_id)
    mine = (col(AuditEvent.user_id) == user_id) & _in_sequence(sequence_id)
    undo_event, target = _last_undo(session, mine)
    if undo_event is None or target is None:
        raise Conflict(f"nothing to redo on sequence {sequence_id}")
    newer = session.exec(
        select(AuditEvent.id)
        .where(mine, col(AuditEvent.action).in_(EDIT_ACTIONS), col(AuditEvent.id) > undo_event.id)
        .limit(1)
    ).first()
    if newer is not None:
        raise Conflict("nothing to redo: you made a new edit after your last undo")
    return _invert(
        session, data_dir=data_dir, target=target, user_id=user_id, undo_event=undo_event
    )


def _last_undo(
    session: Session, mine: ColumnElement[bool]
) -> tuple[AuditEvent | None, AuditEvent | None]:
    """The user's latest undo event whose edit is still undone, and that edit."""
    undos = session.exec(
        select(AuditEvent)
        .where(mine, AuditEvent.action == UNDO_ACTION)
        .order_by(col(AuditEvent.id).desc())
    )
    for undo_event in undos:
        target = session.get(AuditEvent, undo_event.undo_of_id) if undo_event.undo_of_id else None
        if target is not None and target.undone_at is not None:
            return undo_event, target
    return None, None


def _invert(
    session: Session,
    *,
    data_dir: Path,
    target: AuditEvent,
    user_id: int,
    undo_event: AuditEvent | None,
) -> HistoryStep:
    """Undo ``target`` (``undo_event`` None) or redo it (``undo_event``: its latest undo)."""
    verb = "undo" if undo_event is None else "redo"
    before, after = target.before or {}, target.after or {}
    if "clusters" not in before or "clusters" not in after:
        raise Conflict(
            f"cannot {verb} event {target.id} ({target.action}): it was recorded before undo existed"
        )
    if undo_event is None:
        expected, wanted, since = after["clusters"], before["clusters"], target.id or 0
    else:
        expected, wanted, since = (
            (undo_event.after or {})["clusters"],
            after["clusters"],
            undo_event.id or 0,
        )
    run_id = int(after["cluster_set_id"])
    ids = sorted(int(k) for k in after["clusters"])
    _refuse_others(session, run_id=run_id, ids=set(ids), since_id=since, user_id=user_id,
                   what=f"{verb} your {target.action}")  # fmt: skip
    clusters: dict[int, Cluster] = {}
    for cid in ids:
        cluster = get_cluster(session, cluster_id=cid)
        session.refresh(cluster)
        if not same_state(cluster, expected[str(cid)]):
            raise Conflict(
                f"cannot {verb} your {target.action}: cluster {cid} changed since (now version "
                f"{cluster.version}, {cluster.status})",
                current=current_json(cluster),
            )
        clusters[cid] = cluster
    arrays, new_labels = None, None
    if "labels_version" in after:
        arrays = load_run(session, data_dir=data_dir, cluster_set_id=run_id)
        patch = read_patch(arrays.store, run_id, int(after["labels_version"]))
        idx, old, new = patch[:, 0], patch[:, 1], patch[:, 2]
        src, dst = (new, old) if undo_event is None else (old, new)
        if idx.size and (
            idx.max() >= len(arrays.labels) or not np.array_equal(arrays.labels[idx], src)
        ):
            raise Conflict(f"cannot {verb} your {target.action}: its points were relabelled since")
        new_labels = arrays.labels.copy()
        new_labels[idx] = dst.astype(np.int32)

    def write(labels_version: int | None) -> AuditEvent:
        now = utcnow()
        befores: dict[str, Snapshot | None] = {}
        afters: dict[str, Snapshot | None] = {}
        for cid, cluster in clusters.items():
            state = wanted[str(cid)] or void_state(cluster, f"removed by undo of event {target.id}")
            befores[str(cid)] = snapshot(cluster)
            new_version = cas_update(session, cluster_id=cid, version=cluster.version,
                                     values=cluster_values(state), actor_id=user_id, now=now)  # fmt: skip
            afters[str(cid)] = {**state, "version": new_version}
        done = col(AuditEvent.undone_at).is_(None) if undo_event is None else (
            col(AuditEvent.undone_at).is_not(None)
        )  # fmt: skip
        marked = session.exec(
            update(AuditEvent)
            .where(col(AuditEvent.id) == target.id, done)
            .values(undone_at=now if undo_event is None else None)
        )
        if marked.rowcount != 1:
            raise StaleWrite(f"event {target.id} was {verb}ne meanwhile")
        return audit.record(
            session,
            user_id=user_id,
            action=UNDO_ACTION if undo_event is None else REDO_ACTION,
            object_type="cluster",
            object_id=target.object_id,
            before=change_payload(run_id, befores, None if arrays is None else arrays.version),
            after=change_payload(run_id, afters, labels_version),
            undo_of_id=target.id,
        )

    event = commit_change(session, arrays, new_labels, write)
    for row in (event, target, *clusters.values()):
        session.refresh(row)
    labels_version = None if arrays is None else arrays.version + 1
    return HistoryStep(event, target, list(clusters.values()), labels_version)


def _refuse_others(
    session: Session, *, run_id: int, ids: set[int], since_id: int, user_id: int, what: str
) -> None:
    """Conflict when an event after ``since_id`` by someone else touched one of ``ids``."""
    later = session.exec(
        select(AuditEvent)
        .where(col(AuditEvent.id) > since_id, _in_run(run_id))
        .order_by(col(AuditEvent.id))
    )
    for event in later:
        hit = touched(event) & ids
        if event.user_id == user_id or not hit:
            continue
        user = session.get(User, event.user_id) if event.user_id is not None else None
        who = user.username if user is not None else "a script"
        cid = min(hit)
        raise Conflict(
            f"cannot {what}: cluster {cid} was changed by {who} ({event.action}) after it",
            current=current_json(get_cluster(session, cluster_id=cid)),
        )


def cluster_history(session: Session, *, cluster_id: int, limit: int = 500) -> list[AuditEvent]:
    """The review events that touched a cluster, newest first (merges and splits included)."""
    cluster = get_cluster(session, cluster_id=cluster_id)
    events = session.exec(
        select(AuditEvent)
        .where(_in_run(cluster.cluster_set_id))
        .order_by(col(AuditEvent.id).desc())
    )
    return [e for e in events if cluster_id in touched(e)][:limit]
