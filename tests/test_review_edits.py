"""Review edits on a tiny hand-made run: draw, fit box, merge, split; versions, races, roles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from sqlmodel import Session, select

from app.db.engine import session_scope
from app.models import AuditEvent, Cluster, ClusterSet, ClusterSource, ClusterStatus, Role
from app.runtime import Runtime
from app.services import review
from app.services.errors import Conflict, InvalidInput, PermissionDenied
from app.services.review import labels as review_labels
from app.services.storage import labels_key, labels_patch_key
from pipeline.geometry.boxes import Box3D
from tests.support.review import (
    A_IDX,
    B_IDX,
    D_IDX,
    FREE_POINT,
    FREE_TREE,
    GROUND_AT_8_2,
    ToyRun,
    toy_run,
)

ANN = Role.annotator
TREE_BOX = Box3D(8.0, 2.0, 1.0, 1.0, 1.0, 2.2)  # the free tree, ground point 21, B's stray 48


@pytest.fixture
def toy(runtime: Runtime, session: Session) -> ToyRun:
    return toy_run(session, runtime.settings.data_dir)


def _run(session: Session, toy: ToyRun) -> ClusterSet:
    run = session.get(ClusterSet, toy.run_id)
    assert run is not None
    session.refresh(run)
    return run


def test_draw_box_takes_exactly_the_free_non_ground_points(
    runtime: Runtime, session: Session, toy: ToyRun
) -> None:
    assert TREE_BOX.contains(toy.points)[[GROUND_AT_8_2, 48]].all()  # ground and B inside the box
    drawn = review.draw_cluster(
        session, data_dir=runtime.settings.data_dir, cluster_set_id=toy.run_id,
        box=TREE_BOX, actor_id=None, actor_role=ANN, labels_version=0,
    )  # fmt: skip
    assert (drawn.status, drawn.source, drawn.label, drawn.point_count) == (
        ClusterStatus.accepted, ClusterSource.manual, 3, 4,
    )  # fmt: skip
    assert drawn.box == review.public(drawn).box
    assert (drawn.box_cx, drawn.box_dz) == (8.0, 2.2)  # the drawn box is kept
    assert (drawn.height_m, drawn.base_z_m, drawn.trunk_x_m, drawn.trunk_y_m) == (
        2.0,
        0.0,
        8.0,
        2.0,
    )
    expected = toy.labels.copy()
    expected[FREE_TREE] = 3
    np.testing.assert_array_equal(toy.current_labels(session), expected)
    run = _run(session, toy)
    assert (run.labels_version, run.cluster_count) == (1, 4)
    np.testing.assert_array_equal(
        toy.store.read(labels_patch_key(toy.run_id, 1)),
        [[i, -1, 3] for i in FREE_TREE],
    )
    np.testing.assert_array_equal(toy.store.read(labels_key(toy.run_id, 0)), toy.labels)  # kept
    event = session.exec(select(AuditEvent).where(AuditEvent.action == "cluster.draw")).one()
    assert event.before == {"cluster_set_id": toy.run_id, "labels_version": 0,
                            "clusters": {str(drawn.id): None}}  # fmt: skip
    assert event.after is not None and event.after["clusters"][str(drawn.id)]["point_count"] == 4


def test_draw_with_yaw_and_refusals(runtime: Runtime, session: Session, toy: ToyRun) -> None:
    data_dir = runtime.settings.data_dir
    # A thin box 3 m long: along y when turned by 90 degrees (misses the point at x = 9) ...
    turned = Box3D(8.0, 2.0, 1.0, 3.0, 0.2, 2.2, yaw=math.pi / 2)
    first = review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                                box=turned, actor_id=None, actor_role=ANN)  # fmt: skip
    assert first.point_count == 4
    # ... and along x when not, where only the point at x = 9 is still free.
    along_x = Box3D(8.0, 2.0, 1.0, 3.0, 0.2, 2.2)
    second = review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                                 box=along_x, actor_id=None, actor_role=ANN)  # fmt: skip
    assert (second.point_count, second.label) == (1, 4)
    labels = toy.current_labels(session)
    assert labels[FREE_POINT] == 4 and set(labels[FREE_TREE]) == {3}
    before = labels.copy()
    with pytest.raises(InvalidInput, match="no free points"):  # all of A is taken
        review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                            box=Box3D(1, 1, 1.5, 1, 1, 4), actor_id=None, actor_role=ANN)  # fmt: skip
    with pytest.raises(InvalidInput, match="no map points"):
        review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                            box=Box3D(50, 50, 1, 1, 1, 1), actor_id=None, actor_role=ANN)  # fmt: skip
    with pytest.raises(Conflict, match="labels version 0, now 2") as stale:
        review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                            box=TREE_BOX, actor_id=None, actor_role=ANN, labels_version=0)  # fmt: skip
    assert stale.value.current == {"id": toy.run_id, "labels_version": 2}
    np.testing.assert_array_equal(toy.current_labels(session), before)
    assert _run(session, toy).labels_version == 2
    assert not toy.store.exists(labels_key(toy.run_id, 3))
    with pytest.raises(InvalidInput):
        review.box3d(review.public(first).box.model_copy(update={"dx": -1.0}))


def test_draw_from_point_indices(runtime: Runtime, session: Session, toy: ToyRun) -> None:
    data_dir = runtime.settings.data_dir
    picked = [44, 45, GROUND_AT_8_2, 48, FREE_POINT]
    drawn = review.draw_cluster_from_points(
        session, data_dir=data_dir, cluster_set_id=toy.run_id,
        point_indices=picked, actor_id=None, actor_role=ANN,
    )  # fmt: skip
    assert drawn.point_count == 3
    labels = toy.current_labels(session)
    assert list(np.flatnonzero(labels == drawn.label)) == [44, 45, FREE_POINT]
    # the box is fitted: x 8..9, y 2, z 0.5..1.0
    assert (drawn.box_cx, drawn.box_cy, drawn.box_cz) == (8.5, 2.0, 0.75)
    assert (drawn.box_dx, drawn.box_dy, drawn.box_dz, drawn.box_yaw) == (1.0, 0.0, 0.5, 0.0)
    for bad in ([], [50], [-1]):
        with pytest.raises(InvalidInput):
            review.draw_cluster_from_points(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                                            point_indices=bad, actor_id=None, actor_role=ANN)  # fmt: skip


def test_fit_box_and_stale_versions(runtime: Runtime, session: Session, toy: ToyRun) -> None:
    data_dir = runtime.settings.data_dir
    drawn = review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                                box=TREE_BOX, actor_id=None, actor_role=ANN)  # fmt: skip
    fitted = review.fit_box(session, data_dir=data_dir, cluster_id=drawn.id or 0, version=1,
                            actor_id=None, actor_role=ANN)  # fmt: skip
    assert fitted.version == 2
    assert (fitted.box_cx, fitted.box_cy, fitted.box_cz) == (8.0, 2.0, 1.25)
    assert (fitted.box_dx, fitted.box_dy, fitted.box_dz) == (0.0, 0.0, 1.5)
    assert fitted.point_count == 4
    with pytest.raises(Conflict, match="version 1, now 2") as stale:
        review.fit_box(session, data_dir=data_dir, cluster_id=drawn.id or 0, version=1,
                       actor_id=None, actor_role=ANN)  # fmt: skip
    assert stale.value.current is not None and stale.value.current["version"] == 2
    assert stale.value.current["box"]["dz"] == 1.5


def test_merge_relabels_and_remeasures(runtime: Runtime, session: Session, toy: ToyRun) -> None:
    data_dir = runtime.settings.data_dir
    with pytest.raises(Conflict, match="version 7, now 1"):
        review.merge_clusters(session, data_dir=data_dir, keep_id=toy.b, keep_version=1,
                              other_id=toy.a, other_version=7, actor_id=None, actor_role=ANN)  # fmt: skip
    with pytest.raises(InvalidInput, match="itself"):
        review.merge_clusters(session, data_dir=data_dir, keep_id=toy.b, keep_version=1,
                              other_id=toy.b, other_version=1, actor_id=None, actor_role=ANN)  # fmt: skip
    kept = review.merge_clusters(session, data_dir=data_dir, keep_id=toy.b, keep_version=1,
                                 other_id=toy.a, other_version=1, actor_id=None, actor_role=ANN)  # fmt: skip
    expected = toy.labels.copy()
    expected[A_IDX] = 1
    np.testing.assert_array_equal(toy.current_labels(session), expected)
    assert (kept.version, kept.point_count, kept.status) == (2, 13, ClusterStatus.proposed)
    # measured from the 13 points: x 1..8.25, y 1..5, z 0.5..3; ground at z = 0
    assert (kept.box_cx, kept.box_cy, kept.box_cz) == (4.625, 3.0, 1.75)
    assert (kept.box_dx, kept.box_dy, kept.box_dz) == (7.25, 4.0, 2.5)
    assert (kept.height_m, kept.base_z_m, kept.diameter_m) == (3.0, 0.0, None)
    other = review.get_cluster(session, cluster_id=toy.a)
    assert (other.status, other.point_count, other.version) == (ClusterStatus.deleted, 0, 2)
    assert other.note == f"merged into cluster {toy.b}"
    with pytest.raises(Conflict, match="no points of its own"):
        review.apply_action(session, cluster_id=toy.a, action=review.ReviewAction.restore,
                            version=2, actor_id=None, actor_role=ANN)  # fmt: skip
    with pytest.raises(Conflict, match="is deleted"):
        review.merge_clusters(session, data_dir=data_dir, keep_id=toy.d, keep_version=1,
                              other_id=toy.a, other_version=2, actor_id=None, actor_role=ANN)  # fmt: skip
    other_run = toy_run(session, data_dir, name="toy2")
    with pytest.raises(InvalidInput, match="different runs"):
        review.merge_clusters(session, data_dir=data_dir, keep_id=toy.d, keep_version=1,
                              other_id=other_run.a, other_version=1, actor_id=None,
                              actor_role=ANN)  # fmt: skip


def test_split_two_trunks(runtime: Runtime, session: Session, toy: ToyRun) -> None:
    data_dir = runtime.settings.data_dir
    with pytest.raises(InvalidInput, match="parts must be between 2 and 8"):
        review.split_cluster(session, data_dir=data_dir, cluster_id=toy.d, version=1, parts=1,
                             actor_id=None, actor_role=ANN)  # fmt: skip
    parts = review.split_cluster(session, data_dir=data_dir, cluster_id=toy.d, version=1,
                                 actor_id=None, actor_role=ANN)  # fmt: skip
    assert (parts[0].id, parts[0].label, parts[0].point_count) == (toy.d, 2, 4)
    new = parts[1]
    assert (new.label, new.point_count, new.source, new.status) == (
        3, 3, ClusterSource.manual, ClusterStatus.proposed,
    )  # fmt: skip
    assert new.note == f"split from cluster {toy.d}"
    labels = toy.current_labels(session)
    assert list(np.flatnonzero(labels == 2)) == [37, 38, 39, 43]  # first trunk and the foliage
    assert list(np.flatnonzero(labels == 3)) == [40, 41, 42]
    assert parts[0].version == 2 and (parts[0].box_cx, parts[0].box_dx) == (2.125, 0.25)
    assert (new.box_cx, new.box_dx, new.trunk_x_m) == (3.0, 0.0, 3.0)
    assert _run(session, toy).cluster_count == 4
    assert sorted(D_IDX) == list(np.flatnonzero((labels == 2) | (labels == 3)))


def test_viewers_cannot_edit(runtime: Runtime, session: Session, toy: ToyRun) -> None:
    data_dir, viewer = runtime.settings.data_dir, Role.viewer
    calls = [
        lambda: review.draw_cluster(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                                    box=TREE_BOX, actor_id=None, actor_role=viewer),
        lambda: review.draw_cluster_from_points(session, data_dir=data_dir,
                                                cluster_set_id=toy.run_id, point_indices=[44],
                                                actor_id=None, actor_role=viewer),
        lambda: review.fit_box(session, data_dir=data_dir, cluster_id=toy.a, version=1,
                               actor_id=None, actor_role=viewer),
        lambda: review.merge_clusters(session, data_dir=data_dir, keep_id=toy.a, keep_version=1,
                                      other_id=toy.b, other_version=1, actor_id=None,
                                      actor_role=viewer),
        lambda: review.split_cluster(session, data_dir=data_dir, cluster_id=toy.d, version=1,
                                     actor_id=None, actor_role=viewer),
        lambda: review.undo(session, data_dir=data_dir, user_id=1, sequence_id=toy.sequence_id,
                            actor_role=viewer),
        lambda: review.redo(session, data_dir=data_dir, user_id=1, sequence_id=toy.sequence_id,
                            actor_role=viewer),
        lambda: review.set_review_complete(session, sequence_id=toy.sequence_id, complete=True,
                                           actor_id=None, actor_role=viewer),
    ]  # fmt: skip
    for call in calls:
        with pytest.raises(PermissionDenied, match="annotator role"):
            call()
    np.testing.assert_array_equal(toy.current_labels(session), toy.labels)


def test_a_lost_labels_race_is_refused_and_keeps_the_winner(
    runtime: Runtime, session: Session, toy: ToyRun
) -> None:
    data_dir = runtime.settings.data_dir
    stale = review_labels.load_run(session, data_dir=data_dir, cluster_set_id=toy.run_id)
    with session_scope(runtime.engine) as other:  # someone else draws first
        review.draw_cluster(other, data_dir=data_dir, cluster_set_id=toy.run_id, box=TREE_BOX,
                            actor_id=None, actor_role=ANN)  # fmt: skip
    winner = toy.current_labels(session).copy()
    mine = stale.labels.copy()
    mine[FREE_POINT] = 9
    with pytest.raises(Conflict, match="edited by someone else") as lost:
        review_labels.commit_change(session, stale, mine, lambda _version: None)
    assert lost.value.current == {"id": toy.run_id, "labels_version": 1}
    np.testing.assert_array_equal(toy.store.read(labels_key(toy.run_id, 1)), winner)
    assert toy.current_labels(session)[FREE_POINT] == -1


def test_a_failed_commit_leaves_no_labels_behind(
    runtime: Runtime, session: Session, toy: ToyRun
) -> None:
    arrays = review_labels.load_run(
        session, data_dir=runtime.settings.data_dir, cluster_set_id=toy.run_id
    )
    new = arrays.labels.copy()
    new[FREE_POINT] = 5

    def boom(_version: int | None) -> None:
        raise RuntimeError("database went away")

    with pytest.raises(RuntimeError, match="went away"):
        review_labels.commit_change(session, arrays, new, boom)
    assert _run(session, toy).labels_version == 0
    assert not toy.store.exists(labels_key(toy.run_id, 1))
    assert not toy.store.exists(labels_patch_key(toy.run_id, 1))
    np.testing.assert_array_equal(toy.current_labels(session), toy.labels)


def test_old_label_versions_are_pruned_but_patches_kept(
    runtime: Runtime, session: Session, toy: ToyRun
) -> None:
    data_dir = runtime.settings.data_dir
    for index in (44, 45, 46, 47):
        review.draw_cluster_from_points(session, data_dir=data_dir, cluster_set_id=toy.run_id,
                                        point_indices=[index], actor_id=None, actor_role=ANN)  # fmt: skip
    keys = set(toy.store.keys(f"clustersets/{toy.run_id}/"))
    assert {labels_key(toy.run_id, v) for v in (0, 3, 4)} <= keys
    assert not keys & {labels_key(toy.run_id, v) for v in (1, 2)}
    assert {labels_patch_key(toy.run_id, v) for v in (1, 2, 3, 4)} <= keys
    assert list(toy.current_labels(session)[[44, 45, 46, 47]]) == [3, 4, 5, 6]
    assert set(B_IDX) == set(np.flatnonzero(toy.current_labels(session) == 1))


@pytest.mark.parametrize("ground", ["ransac", "terrain"])
def test_remeasuring_with_the_runs_ground_matches_the_pipeline(
    runtime: Runtime, session: Session, tmp_path: Path, ground: str
) -> None:
    """The measures of an edit (the run's ground, rebuilt) agree with the clustering's own."""
    from tests.support.pipeline import clustered, simulated_sequence

    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    run = clustered(runtime, session, sequence, min_cluster_points=300, ground=ground)
    arrays = review_labels.load_run(
        session, data_dir=runtime.settings.data_dir, cluster_set_id=run.id or 0
    )
    agreeing = 0
    with pytest.raises(InvalidInput, match="no map points"):  # e.g. a far tree's cluster
        arrays.measure(np.zeros(arrays.labels.shape, dtype=bool))
    for c in clustering_rows(session, run.id or 0):
        if not np.any(arrays.labels == c.label):
            continue  # a far tree: measured from the long-range map, it holds no map points
        geometry = arrays.measure(arrays.labels == c.label)
        assert geometry.point_count == c.point_count
        assert geometry.base_z_m == pytest.approx(c.base_z_m, abs=0.03)
        assert geometry.height_m == pytest.approx(c.height_m, abs=0.03)
        if geometry.dbh_m is not None and c.diameter_m is not None:
            agreeing += abs(geometry.dbh_m - c.diameter_m) < 0.01  # a few fits are fragile
    assert agreeing >= 2


def clustering_rows(session: Session, run_id: int) -> list[Cluster]:
    from app.services import clustering

    return clustering.list_clusters(session, cluster_set_id=run_id)
