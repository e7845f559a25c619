"""Review sessions of the 3-D view, driven without a browser: the handlers the buttons call, checked
against the database (the tiny hand-made run of ``tests/support/review.py``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from sqlmodel import Session

from app.models import Cluster, ClusterSet, ClusterStatus, Role, Sequence, User
from app.runtime import Runtime
from app.services import review
from labeler.drawing import RECT_NODE
from labeler.geometry import CameraView
from labeler.scene import GROUND_NODE, MAP_NODE, SequenceScene
from labeler.session import STALE_TITLE, ReviewSession
from labeler.view import NO_SELECTION, Actor, Mode, PanelState, option_id
from pipeline.geometry.boxes import Box3D
from pipeline.store.layout import clusterset_ground_key, clusterset_labels_key
from tests.conftest import make_user
from tests.support.review import (
    A_IDX,
    B_IDX,
    D_IDX,
    FREE_POINT,
    FREE_TREE,
    ToyRun,
    toy_points,
    toy_run,
)

TREE_BOX = Box3D(8.0, 2.0, 1.0, 1.0, 1.0, 2.2)  # the free tree (+ ground point 21, B's stray 48)


@dataclass
class RecordingView:
    """A SessionView that records what the session shows."""

    notices: list[tuple[str, str, str]] = field(default_factory=list)
    panels: list[PanelState] = field(default_factory=list)
    clouds: dict[str, tuple[npt.NDArray[np.float32], Any]] = field(default_factory=dict)
    selection: Box3D | None = None
    draw: Box3D | None = None
    flights: list[tuple[npt.NDArray[np.float64], float]] = field(default_factory=list)
    cam: CameraView | None = None

    def notify(self, title: str, body: str, *, kind: str) -> None:
        self.notices.append((title, body, kind))

    def render(self, panel: PanelState) -> None:
        self.panels.append(panel)

    def show_selection(self, box_view: Box3D | None) -> None:
        self.selection = box_view

    def show_draw_box(self, box_view: Box3D | None) -> None:
        self.draw = box_view

    def show_cloud(self, name: str, points: Any, colors: Any = None) -> None:
        if points is None:
            self.clouds.pop(name, None)
        else:
            self.clouds[name] = (np.asarray(points), colors)

    def fly_to(self, target_view: npt.NDArray[np.float64], distance_m: float) -> None:
        self.flights.append((np.asarray(target_view), distance_m))

    def camera(self) -> CameraView | None:
        return self.cam

    @property
    def last(self) -> tuple[str, str, str]:
        return self.notices[-1]


@pytest.fixture
def toy(runtime: Runtime, session: Session) -> ToyRun:
    return toy_run(session, runtime.settings.data_dir)


@pytest.fixture
def ann(session: Session) -> User:
    return make_user(session, "ann", Role.annotator)


@pytest.fixture
def scene(runtime: Runtime, toy: ToyRun) -> SequenceScene:
    return SequenceScene(
        engine=runtime.engine, settings=runtime.settings, sequence_id=toy.sequence_id
    )


def _session(scene: SequenceScene, user: User) -> tuple[ReviewSession, RecordingView]:
    view = RecordingView()
    actor = Actor(user_id=user.id or 0, username=user.username, role=user.role)
    return ReviewSession(scene=scene, actor=actor, view=view), view


def _row(session: Session, cluster_id: int) -> Cluster:
    row = session.get(Cluster, cluster_id)
    assert row is not None
    session.refresh(row)
    return row


def test_decisions_go_through_the_services_with_versions(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    assert not s.accept()  # nothing selected
    assert view.last[0] == "No cluster selected"
    assert s.select(toy.a)
    assert view.selection is not None
    assert s.accept()
    assert view.last == (f"Accepted cluster {toy.a}", "", "ok")
    row = _row(session, toy.a)
    assert (row.status, row.version, row.reviewed_by_id) == (ClusterStatus.accepted, 2, ann.id)
    assert scene.state.clusters[toy.a].version == 2  # the scene was refreshed after the commit
    assert view.panels[-1].selected is not None and view.panels[-1].selected.version == 2
    assert not s.accept()  # accepted already: refused, not stale
    assert view.last[0] == "Not possible" and "cannot accept" in view.last[1]
    assert s.delete() and _row(session, toy.a).status == ClusterStatus.deleted
    assert s.restore() and _row(session, toy.a).status == ClusterStatus.proposed
    assert _row(session, toy.a).version == 4
    # promote: a small tree (4 points < min_cluster_points 5) restored becomes a candidate
    s.start_draw()
    s.set_draw_box(x=8.0, y=2.0, z=1.0, dx=1.0, dy=1.0, dz=2.2)
    drawn = s.add_tree_from_box()
    assert drawn is not None and s.selected == drawn
    assert s.delete() and s.restore()
    assert _row(session, drawn).status == ClusterStatus.candidate
    assert s.promote() and _row(session, drawn).status == ClusterStatus.accepted


def test_viewer_role_is_refused_by_the_service(
    session: Session, scene: SequenceScene, toy: ToyRun
) -> None:
    viewer = make_user(session, "vic", Role.viewer)
    s, view = _session(scene, viewer)
    s.select(toy.a)
    assert not s.accept()
    assert view.last[0] == "Not possible" and "annotator role" in view.last[1]
    assert _row(session, toy.a).status == ClusterStatus.proposed


def test_stale_version_refreshes_and_says_changed_by_someone_else(
    runtime: Runtime, session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    s.select(toy.b)
    assert scene.state.clusters[toy.b].version == 1
    # another user (or a script over the REST API) deletes B; this client has not seen it yet
    bob = make_user(session, "bob", Role.annotator)
    review.apply_action(session, cluster_id=toy.b, action=review.ReviewAction.delete, version=1,
                        actor_id=bob.id, actor_role=Role.annotator)  # fmt: skip
    assert scene.state.clusters[toy.b].version == 1  # stale view
    assert not s.accept()
    title, body, kind = view.last
    assert (title, kind) == (STALE_TITLE, "error")
    assert "changed by someone else" in body
    info = scene.state.clusters[toy.b]
    assert (info.status, info.version) == (ClusterStatus.deleted, 2)  # refreshed
    assert view.panels[-1].selected is not None and view.panels[-1].selected.version == 2
    assert _row(session, toy.b).status == ClusterStatus.deleted  # nothing overwritten
    # a stale labels version (someone drew meanwhile) is reported the same way
    s.start_draw()
    s.set_draw_box(x=8.0, y=2.0, z=1.0, dx=1.0, dy=1.0, dz=2.2)
    review.draw_cluster(session, data_dir=runtime.settings.data_dir, cluster_set_id=toy.run_id,
                        box=Box3D(9.0, 2.0, 1.0, 0.2, 0.2, 0.2), actor_id=bob.id,
                        actor_role=Role.annotator)  # fmt: skip
    assert s.add_tree_from_box() is None
    assert view.last[0] == STALE_TITLE
    assert scene.state.labels_version == 1
    assert s.add_tree_from_box() is not None  # the refreshed version works


def test_draw_box_creates_the_cluster_of_the_free_points_inside(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    view.cam = CameraView((1, 0, 0, 0), (0, 0, 10), 1.0, 1.5, look_at=(3.0, -2.0, -1.0))
    start = s.start_draw()
    # placed at the view target, converted to world
    assert (start.x, start.y, start.z) == tuple(scene.map.frame.to_world((3.0, -2.0, -1.0)))
    assert view.draw is not None and (view.draw.x, view.draw.y, view.draw.z) == (3.0, -2.0, -1.0)
    for key, value in zip(("x", "y", "z", "dx", "dy", "dz"), (8.0, 2.0, 1.0, 1.0, 1.0, 2.2),
                          strict=True):  # fmt: skip
        s.set_draw_box(**{key: value})
    assert s.draw_box == TREE_BOX
    assert view.panels[-1].draw_box == TREE_BOX
    new_id = s.add_tree_from_box()
    assert new_id is not None
    assert view.last == ("Added a tree", f"cluster {new_id} with 4 points", "ok")
    row = _row(session, new_id)
    assert (row.status, row.source, row.point_count, row.reviewed_by_id) == (
        ClusterStatus.accepted, "manual", 4, ann.id)  # fmt: skip
    labels = toy.current_labels(session)
    assert list(np.flatnonzero(labels == row.label)) == FREE_TREE
    assert s.draw_box is None and view.draw is None and s.selected == new_id
    assert new_id in scene.state.clusters
    # a box with no free points is refused with the service's message
    s.start_draw()
    s.set_draw_box(x=1.0, y=1.0, z=1.5, dx=1.0, dy=1.0, dz=4.0)
    assert s.add_tree_from_box() is None
    assert view.last[0] == "Not possible" and "no free points" in view.last[1]
    assert s.set_draw_box(dx=-1.0) is None and view.last[0] == "Invalid box"


def test_edits_in_view_coordinates_are_stored_in_world_coordinates(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    frame = scene.map.frame
    assert frame.origin != (0.0, 0.0, 0.0)  # the toy map is re-centred
    s, _view = _session(scene, ann)
    s.start_draw()
    s.set_draw_box(dx=1.0, dy=1.0, dz=2.2)
    # the gizmo reports its position in view coordinates
    target = np.array([8.0, 2.0, 1.0]) - frame.offset + np.array([1e-7, -2e-7, 3e-7])
    moved = s.move_draw_box(target)
    assert moved is not None
    new_id = s.add_tree_from_box()
    assert new_id is not None
    row = _row(session, new_id)
    np.testing.assert_allclose(
        [row.box_cx, row.box_cy, row.box_cz], [8.0 + 1e-7, 2.0 - 2e-7, 1.0 + 3e-7], atol=1e-9
    )
    assert abs(row.box_cx - 8.0) < 1e-6 and abs(row.box_dz - 2.2) < 1e-12


def test_rectangle_selection_adds_a_tree_from_free_points(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    frame = scene.map.frame
    # a camera 20 m above the free tree, looking straight down (OpenCV: z forward = world -z)
    above = frame.to_view([8.5, 2.0, 20.0])
    down = CameraView(wxyz=(0.0, 1.0, 0.0, 0.0), position=tuple(above), fov_y=0.5, aspect=1.0)
    assert s.select_rectangle(down, (0.4, 0.4), (0.6, 0.6)) == 5  # 44..47, 49; not 48 (B), 21
    assert s.rect_selection is not None
    assert sorted(s.rect_selection.tolist()) == [*FREE_TREE, FREE_POINT]
    assert RECT_NODE in view.clouds
    new_id = s.add_tree_from_selection()
    assert new_id is not None
    labels = toy.current_labels(session)
    assert list(np.flatnonzero(labels == _row(session, new_id).label)) == [*FREE_TREE, FREE_POINT]
    assert RECT_NODE not in view.clouds and s.rect_selection is None
    assert s.select_rectangle(down, (0.4, 0.4), (0.6, 0.6)) == 0  # nothing free is left
    assert view.last[0] == "Nothing selected"


def test_undo_redo_and_progress(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    assert s.panel().progress_text == "3 of 3 clusters not reviewed"
    assert not s.undo() and "nothing to undo" in view.last[1]
    s.select(toy.a)
    s.accept()
    assert s.panel().progress_text == "2 of 3 clusters not reviewed"
    assert s.undo()
    assert view.last == ("Undone", view.last[1], "ok") and "cluster.accept" in view.last[1]
    assert _row(session, toy.a).status == ClusterStatus.proposed
    assert s.panel().progress_text == "3 of 3 clusters not reviewed"
    assert s.redo() and _row(session, toy.a).status == ClusterStatus.accepted
    history = s.panel().history  # newest first, from the audit log
    assert [line.split(" ", 2)[2] for line in history] == [
        "ann review.redo", "ann review.undo", "ann cluster.accept"]  # fmt: skip
    assert not s.mark_review_complete()  # B and D are proposed still
    assert "2 of 3 clusters not reviewed in 'toy'" in view.last[1]
    for cid in (toy.b, toy.d):
        s.select(cid)
        s.delete()
    assert s.panel().progress_text == "all 3 clusters reviewed"
    assert s.mark_review_complete() and s.panel().review_complete
    seq = session.get(Sequence, toy.sequence_id)
    assert seq is not None
    session.refresh(seq)
    assert seq.review_complete


def test_next_and_previous_unreviewed_fly_to_the_cluster(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    assert s.next_unreviewed() == toy.a
    np.testing.assert_allclose(
        view.flights[-1][0], scene.map.frame.to_view(scene.state.clusters[toy.a].box.center)
    )
    assert s.next_unreviewed() == toy.b
    assert s.next_unreviewed() == toy.d
    assert s.next_unreviewed() == toy.a  # wraps
    assert s.previous_unreviewed() == toy.d
    s.select(toy.b)
    s.accept()
    assert s.previous_unreviewed() == toy.a  # B is reviewed now
    for cid in (toy.a, toy.d):
        s.select(cid)
        s.delete()
    assert s.next_unreviewed() is None and view.last[0] == "All reviewed"


def test_click_selects_the_box_the_ray_hits_and_the_dropdown(
    scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    frame = scene.map.frame
    origin = frame.to_view([6.0, 4.0, 30.0])  # inside B's box (its stray point widens it)
    assert s.click(origin, (0.0, 0.0, -1.0)) == toy.b
    assert s.click(frame.to_view([40.0, 40.0, 30.0]), (0.0, 0.0, -1.0)) is None
    assert s.selected == toy.b
    options = view.panels[-1].options
    assert options[0] == NO_SELECTION and [option_id(o) for o in options[1:]] == [
        toy.a,
        toy.b,
        toy.d,
    ]
    assert options[2] == f"#{toy.b} proposed {len(B_IDX)} pts"


def test_merge_picks_the_second_cluster_next_and_split(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    s.select(toy.a)
    assert s.merge() and s.mode == Mode.merge
    assert "pick the cluster" in view.last[1]
    s.select(toy.b)  # the second pick merges
    assert s.mode == Mode.browse and s.selected == toy.a
    assert view.last[0] == f"Merged cluster {toy.b} into {toy.a}"
    a, b = _row(session, toy.a), _row(session, toy.b)
    assert (a.point_count, b.point_count, b.status) == (
        len(A_IDX) + len(B_IDX), 0, ClusterStatus.deleted)  # fmt: skip
    assert toy.b not in scene.state.clusters  # merged away: not shown
    # merge cancelled by pressing Merge again
    s.select(toy.d)
    s.merge()
    assert not s.merge() and s.mode == Mode.browse
    # split D (two trunks) into 2
    s.set_split_parts(2)
    assert s.split()
    assert view.last[0] == f"Split cluster {toy.d} into 2"
    labels = toy.current_labels(session)
    assert len(set(labels[D_IDX].tolist())) == 2
    assert s.undo() and len(set(toy.current_labels(session)[D_IDX].tolist())) == 1
    # fit box
    s.select(toy.a)
    assert s.fit_box() and _row(session, toy.a).version == 3


def test_toggles_and_full_detail_use_client_scoped_clouds(
    runtime: Runtime, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    assert s.toggle_ground()
    pts, _ = view.clouds[GROUND_NODE]
    assert len(pts) == 25  # every ground point of the toy map
    assert not s.toggle_ground() and GROUND_NODE not in view.clouds
    assert s.full_detail()
    pts, colors = view.clouds[MAP_NODE]
    assert len(pts) == 25 and colors.shape == (25, 3)
    assert not s.full_detail() and MAP_NODE not in view.clouds
    # on a map larger than the budget, full detail is the region around the selection
    near_a = scene.map.detail(7, scene.map.frame.to_view(scene.state.clusters[toy.a].box.center))
    assert len(near_a) == 7 and set(A_IDX) <= set(near_a.tolist())
    runtime.settings.viewer_detail_points = 7  # (assignment is not validated; users set >= 1000)
    s.select(toy.a)
    assert s.full_detail()
    pts, _ = view.clouds[MAP_NODE]
    assert len(pts) == 7


def test_changes_from_elsewhere_reach_every_listener(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s1, v1 = _session(scene, ann)
    s2, v2 = _session(scene, ann)
    scene.add_listener(s1)
    scene.add_listener(s2)
    s2.select(toy.a)
    assert not scene.poll_once()  # nothing changed
    # a script (over the REST API) accepts A
    review.apply_action(session, cluster_id=toy.a, action=review.ReviewAction.accept, version=1,
                        actor_id=None, actor_role=None)  # fmt: skip
    assert scene.poll_once()
    assert scene.state.clusters[toy.a].status == ClusterStatus.accepted
    for view in (v1, v2):
        assert view.panels[-1].progress_text == "2 of 3 clusters not reviewed"
    assert v2.panels[-1].selected is not None and v2.panels[-1].selected.status == "accepted"
    # a commit by one client reaches the other through the watcher as well
    s1.select(toy.b)
    s1.delete()
    assert scene.poll_once()
    assert v2.panels[-1].progress_text == "1 of 3 clusters not reviewed"
    s1.close()
    s2.close()
    assert not scene.poll_once()


def test_a_new_clustering_run_replaces_the_map_and_resets_client_extras(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    s, view = _session(scene, ann)
    scene.add_listener(s)
    s.select(toy.a)
    s.toggle_ground()
    s.full_detail()
    assert {GROUND_NODE, MAP_NODE} <= set(view.clouds)
    # a new run of the same map (as `arborist cluster` makes it): one cluster, the free tree
    run = ClusterSet(sequence_id=toy.sequence_id, params={"min_cluster_points": 2}, cluster_count=1)
    session.add(run)
    session.flush()
    assert run.id is not None
    _points, labels, ground = toy_points()
    labels[:] = -1
    labels[FREE_TREE] = 0
    toy.store.write(clusterset_labels_key(run.id), labels)
    toy.store.write(clusterset_ground_key(run.id), ground)
    session.add(Cluster(cluster_set_id=run.id, label=0, point_count=4, box_cx=8.0, box_cy=2.0,
                        box_cz=1.25, box_dx=0.0, box_dy=0.0, box_dz=1.5))  # fmt: skip
    session.commit()
    assert scene.poll_once()
    assert scene.map.run_id == run.id and scene.state.run_id == run.id
    assert [c.point_count for c in scene.state.clusters.values()] == [4]
    assert s.selected is None  # cluster A belongs to the old run
    assert view.clouds == {}  # ground and full detail were dropped with the old map
    assert s.next_unreviewed() == next(iter(scene.state.clusters))


def test_cluster_list_filter_by_status_size_and_diameter(
    session: Session, scene: SequenceScene, toy: ToyRun, ann: User
) -> None:
    from labeler.cluster_filter import ClusterFilter

    s, view = _session(scene, ann)
    assert s.panel().list_text == "List: all 3 clusters"
    s.select(toy.a)
    s.accept()
    s.select(None)
    assert s.set_filter(status="proposed")
    assert [option_id(o) for o in s.panel().options] == [None, toy.b, toy.d]
    assert s.panel().list_text == "List: 2 of 3 clusters match the filter"
    assert s.set_filter(status="all", min_points=7)  # A has 6 points, B and D 7
    assert [option_id(o) for o in s.panel().options] == [None, toy.b, toy.d]
    s.select(toy.a)  # the selected cluster stays listed, though filtered out
    assert [option_id(o) for o in s.panel().options] == [None, toy.a, toy.b, toy.d]
    assert not s.set_filter(status="bogus") and view.last[0] == "Filter not changed"
    assert s.cluster_filter == ClusterFilter(min_points=7)
    # no toy cluster has a measured diameter: a diameter limit lists none of them
    s.select(None)
    assert s.set_filter(min_points=0, min_diameter_cm=10)
    assert s.panel().options == [NO_SELECTION]
    with pytest.raises(ValueError, match=r"zero \(no limit\) or positive"):
        ClusterFilter(max_diameter_cm=-1)
