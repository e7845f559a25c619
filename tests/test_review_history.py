"""Undo and redo per user on the audit log; progress and review completion."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlmodel import Session

from app.db.engine import session_scope
from app.models import ClusterStatus, Role, User
from app.runtime import Runtime
from app.services import clustering, labeling, review
from app.services.errors import Conflict, InvalidInput
from app.services.review.common import snapshot
from pipeline.geometry.boxes import Box3D
from tests.conftest import make_user
from tests.support.review import A_IDX, FREE_TREE, ToyRun, toy_run

ANN = Role.annotator
TREE_BOX = Box3D(8.0, 2.0, 1.0, 1.0, 1.0, 2.2)
VERSIONLESS = ("version",)


@pytest.fixture
def toy(runtime: Runtime, session: Session) -> ToyRun:
    return toy_run(session, runtime.settings.data_dir)


@pytest.fixture
def ann(session: Session) -> User:
    return make_user(session, "ann", Role.annotator)


@pytest.fixture
def bob(session: Session) -> User:
    return make_user(session, "bob", Role.annotator)


def _states(session: Session, toy: ToyRun) -> dict[int, dict[str, Any]]:
    """Reviewable state of every cluster with points (versions aside)."""
    out = {}
    for c in clustering.list_clusters(session, cluster_set_id=toy.run_id):
        session.refresh(c)
        if c.point_count:
            out[c.id or 0] = {k: v for k, v in snapshot(c).items() if k not in VERSIONLESS}
    return out


def _undo(runtime: Runtime, session: Session, user: User, toy: ToyRun) -> review.HistoryStep:
    return review.undo(session, data_dir=runtime.settings.data_dir, user_id=user.id or 0,
                       sequence_id=toy.sequence_id, actor_role=ANN)  # fmt: skip


def _redo(runtime: Runtime, session: Session, user: User, toy: ToyRun) -> review.HistoryStep:
    return review.redo(session, data_dir=runtime.settings.data_dir, user_id=user.id or 0,
                       sequence_id=toy.sequence_id, actor_role=ANN)  # fmt: skip


def _accept(session: Session, cluster_id: int, user: User) -> None:
    c = review.get_cluster(session, cluster_id=cluster_id)
    session.refresh(c)
    review.apply_action(session, cluster_id=cluster_id, action=review.ReviewAction.accept,
                        version=c.version, actor_id=user.id, actor_role=ANN)  # fmt: skip


def test_undo_redo_of_draw_merge_split_is_exact(
    runtime: Runtime, session: Session, toy: ToyRun, ann: User
) -> None:
    data_dir = runtime.settings.data_dir
    start_labels, start_states = toy.current_labels(session).copy(), _states(session, toy)
    drawn = review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                                box=TREE_BOX, actor_id=ann.id, actor_role=ANN)  # fmt: skip
    review.merge_clusters(session, data_dir=data_dir, keep_id=toy.b, keep_version=1,
                          other_id=toy.a, other_version=1, actor_id=ann.id, actor_role=ANN)  # fmt: skip
    review.split_cluster(session, data_dir=data_dir, cluster_id=toy.d, version=1,
                         actor_id=ann.id, actor_role=ANN)  # fmt: skip
    end_labels, end_states = toy.current_labels(session).copy(), _states(session, toy)
    assert len(end_states) == 4  # B, D, the drawn tree and the split part (A merged away)

    steps = [_undo(runtime, session, ann, toy) for _ in range(3)]
    assert [s.target.action for s in steps] == ["cluster.split", "cluster.merge", "cluster.draw"]
    assert all(s.event.action == "review.undo" and s.event.undo_of_id == s.target.id for s in steps)
    assert all(s.target.undone_at is not None for s in steps)
    np.testing.assert_array_equal(toy.current_labels(session), start_labels)
    assert _states(session, toy) == start_states
    gone = review.get_cluster(session, cluster_id=drawn.id or 0)
    assert (gone.status, gone.point_count, gone.version) == (ClusterStatus.deleted, 0, 2)
    with pytest.raises(Conflict, match="nothing to undo"):
        _undo(runtime, session, ann, toy)

    with session_scope(runtime.engine) as reloaded:  # a page reload: only the database is read
        redone = [_redo(runtime, reloaded, ann, toy) for _ in range(3)]
        assert [s.target.action for s in redone] == ["cluster.draw", "cluster.merge",
                                                     "cluster.split"]  # fmt: skip
        assert all(s.target.undone_at is None for s in redone)
        np.testing.assert_array_equal(toy.current_labels(reloaded), end_labels)
        assert _states(reloaded, toy) == end_states
        with pytest.raises(Conflict, match="nothing to redo"):
            _redo(runtime, reloaded, ann, toy)
        # and back once more: undo after redo works too
        _undo(runtime, reloaded, ann, toy)
        assert review.get_cluster(reloaded, cluster_id=toy.d).point_count == 7


def test_undo_of_a_status_action_bumps_the_version(
    runtime: Runtime, session: Session, toy: ToyRun, ann: User
) -> None:
    _accept(session, toy.a, ann)
    step = _undo(runtime, session, ann, toy)
    a = review.get_cluster(session, cluster_id=toy.a)
    assert (a.status, a.version, step.labels_version) == (ClusterStatus.proposed, 3, None)
    assert [c.id for c in step.clusters] == [toy.a]
    _redo(runtime, session, ann, toy)
    session.refresh(a)
    assert (a.status, a.version) == (ClusterStatus.accepted, 4)


def test_undo_is_per_user_and_refused_after_another_users_edit(
    runtime: Runtime, session: Session, toy: ToyRun, ann: User, bob: User
) -> None:
    _accept(session, toy.a, ann)
    _accept(session, toy.b, bob)
    step = _undo(runtime, session, ann, toy)  # ann's own latest, not bob's later one
    assert step.target.object_id == toy.a
    assert review.get_cluster(session, cluster_id=toy.b).status == ClusterStatus.accepted
    # bob now deletes A: ann can no longer redo her accept of A
    a = review.get_cluster(session, cluster_id=toy.a)
    review.apply_action(session, cluster_id=toy.a, action=review.ReviewAction.delete,
                        version=a.version, actor_id=bob.id, actor_role=ANN)  # fmt: skip
    with pytest.raises(Conflict, match=r"cluster \d+ was changed by bob \(cluster.delete\)") as e:
        _redo(runtime, session, ann, toy)
    assert e.value.current is not None and e.value.current["status"] == "deleted"
    # and undo is refused the same way
    _accept(session, toy.d, ann)
    d = review.get_cluster(session, cluster_id=toy.d)
    review.apply_action(session, cluster_id=toy.d, action=review.ReviewAction.restore,
                        version=d.version, actor_id=bob.id, actor_role=ANN)  # fmt: skip
    with pytest.raises(Conflict, match=r"undo your cluster.accept: cluster \d+ was changed by bob"):
        _undo(runtime, session, ann, toy)


def test_redo_refused_when_the_points_were_taken(
    runtime: Runtime, session: Session, toy: ToyRun, ann: User, bob: User
) -> None:
    data_dir = runtime.settings.data_dir
    review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id, box=TREE_BOX,
                        actor_id=ann.id, actor_role=ANN)  # fmt: skip
    _undo(runtime, session, ann, toy)
    theirs = review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                                 box=TREE_BOX, actor_id=bob.id, actor_role=ANN)  # fmt: skip
    with pytest.raises(Conflict, match="its points were relabelled since"):
        _redo(runtime, session, ann, toy)
    assert set(toy.current_labels(session)[FREE_TREE]) == {theirs.label}


def test_a_new_edit_ends_the_redo_chain(
    runtime: Runtime, session: Session, toy: ToyRun, ann: User
) -> None:
    _accept(session, toy.a, ann)
    _undo(runtime, session, ann, toy)
    _accept(session, toy.b, ann)
    with pytest.raises(Conflict, match="new edit after your last undo"):
        _redo(runtime, session, ann, toy)


def test_cluster_history_includes_merges(
    runtime: Runtime, session: Session, toy: ToyRun, ann: User
) -> None:
    _accept(session, toy.a, ann)
    review.merge_clusters(session, data_dir=runtime.settings.data_dir, keep_id=toy.b,
                          keep_version=1, other_id=toy.a, other_version=2, actor_id=ann.id,
                          actor_role=ANN)  # fmt: skip
    _undo(runtime, session, ann, toy)
    history = review.cluster_history(session, cluster_id=toy.a)
    assert [e.action for e in history] == ["review.undo", "cluster.merge", "cluster.accept"]
    assert [e.action for e in review.cluster_history(session, cluster_id=toy.d)] == []


def test_progress_and_review_complete(
    runtime: Runtime, session: Session, toy: ToyRun, ann: User, tmp_path: Path
) -> None:
    progress = review.review_progress(session, sequence_id=toy.sequence_id)
    assert progress.model_dump(exclude={"sequence_id", "cluster_set_id"}) == {
        "review_complete": False, "proposed": 3, "accepted": 0, "deleted": 0, "candidate": 0,
        "reviewed": 0, "remaining": 3, "total": 3, "summary": "3 of 3 clusters not reviewed",
    }  # fmt: skip
    _accept(session, toy.a, ann)
    b = review.get_cluster(session, cluster_id=toy.b)
    review.apply_action(session, cluster_id=toy.b, action=review.ReviewAction.delete,
                        version=b.version, actor_id=ann.id, actor_role=ANN)  # fmt: skip
    progress = review.review_progress(session, sequence_id=toy.sequence_id)
    assert (progress.accepted, progress.deleted, progress.reviewed, progress.remaining) == (
        1, 1, 2, 1,
    )  # fmt: skip
    with pytest.raises(Conflict, match="1 of 3 clusters not reviewed in 'toy'") as refused:
        review.set_review_complete(session, sequence_id=toy.sequence_id, complete=True,
                                   actor_id=ann.id, actor_role=ANN)  # fmt: skip
    assert refused.value.current is not None and refused.value.current["remaining"] == 1
    done = review.set_review_complete(session, sequence_id=toy.sequence_id, complete=True,
                                      force=True, actor_id=ann.id, actor_role=ANN)  # fmt: skip
    assert done.review_complete
    assert review.review_progress(session, sequence_id=toy.sequence_id).review_complete
    undone = review.set_review_complete(session, sequence_id=toy.sequence_id, complete=False,
                                        actor_id=ann.id, actor_role=ANN)  # fmt: skip
    assert not undone.review_complete
    undone.frame_count = 2  # the toy has no frames; labels would refuse it for that first
    session.add(undone)
    session.commit()
    with pytest.raises(
        InvalidInput, match="review of 'toy' is incomplete: 1 of 3 clusters not reviewed; refused"
    ):
        labeling.generate_labels(session, data_dir=runtime.settings.data_dir,
                                 sequence_id=toy.sequence_id,
                                 params=labeling.LabelParams(require_review=True),
                                 actor_id=None)  # fmt: skip
    # merged-away clusters are not counted
    review.merge_clusters(session, data_dir=runtime.settings.data_dir, keep_id=toy.d,
                          keep_version=1, other_id=toy.a, other_version=2, actor_id=ann.id,
                          actor_role=ANN)  # fmt: skip
    progress = review.review_progress(session, sequence_id=toy.sequence_id)
    assert (progress.proposed, progress.accepted, progress.deleted) == (1, 0, 1)
    assert len(A_IDX) + 7 == review.get_cluster(session, cluster_id=toy.d).point_count


def test_merged_away_clusters_carry_nothing_to_a_new_run(
    runtime: Runtime, session: Session, tmp_path: Path, ann: User
) -> None:
    from tests.support.pipeline import clustered, simulated_sequence

    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    first = clustered(runtime, session, sequence, min_cluster_points=300)
    keep, other = [c for c in clustering.list_clusters(session, cluster_set_id=first.id or 0)
                   if c.status == ClusterStatus.proposed][:2]  # fmt: skip
    review.merge_clusters(session, data_dir=runtime.settings.data_dir, keep_id=keep.id or 0,
                          keep_version=keep.version, other_id=other.id or 0,
                          other_version=other.version, actor_id=ann.id, actor_role=ANN)  # fmt: skip
    second = clustered(runtime, session, sequence, min_cluster_points=300)
    new = clustering.list_clusters(session, cluster_set_id=second.id or 0)
    assert all(c.carried_from_id != other.id for c in new)
    assert all(c.status != ClusterStatus.deleted for c in new)
