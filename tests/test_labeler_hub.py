"""The review hub: one viser server per sequence, the websocket ticket check (with a real websocket
client against the viser port), live sessions, and a clustered simulated sequence."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import viser
import websockets
from sqlmodel import Session
from websockets.asyncio.client import connect

from app.models import Cluster, ClusterSet, ClusterStatus, Role, SequenceCreate, User, UserUpdate
from app.runtime import Runtime
from app.services import review, users
from app.services import sequences as sequence_service
from app.services.errors import Conflict, NotFound
from app.services.storage import sequence_store
from labeler.hub import TICKET_HEADER, ReviewHub
from labeler.panel import ViserClientView
from labeler.scene import BOXES_NODE, MAP_NODE
from labeler.session import ReviewSession
from labeler.state import STATUS_COLORS
from labeler.tickets import TicketBook, TicketRejected
from labeler.viser_internals import raw_connection
from pipeline.geometry.boxes import axis_aligned_from_points
from pipeline.store.layout import MAP_POINTS_KEY, clusterset_ground_key, clusterset_labels_key
from tests.conftest import make_user
from tests.support.asyncrun import run_coroutine
from tests.support.review import ToyRun, toy_run

CAMERA = {
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 10.0],
    "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 480, "image_width": 640,
    "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0],
}  # fmt: skip


@dataclass
class Outcome:
    messages: int
    close_code: int | None  # None: still open when we stopped listening


async def _talk(port: int, headers: dict[str, str], *, listen_s: float = 1.5) -> Outcome:
    """Open a websocket as viser's browser client would, send a camera message, count what comes."""
    async with connect(
        f"ws://127.0.0.1:{port}",
        additional_headers=headers,
        subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
        max_size=None,
    ) as ws:
        messages = 0
        try:
            await ws.send(msgspec.msgpack.encode(CAMERA))
            deadline = time.monotonic() + listen_s
            while (left := deadline - time.monotonic()) > 0:
                await asyncio.wait_for(ws.recv(), left)
                messages += 1
        except TimeoutError:
            return Outcome(messages, None)
        except websockets.ConnectionClosed as exc:
            return Outcome(messages, exc.rcvd.code if exc.rcvd else None)
        return Outcome(messages, None)


def talk(port: int, headers: dict[str, str], **kwargs: Any) -> Outcome:
    return run_coroutine(_talk(port, headers, **kwargs))


@pytest.fixture
def toy(runtime: Runtime, session: Session) -> ToyRun:
    return toy_run(session, runtime.settings.data_dir)


@pytest.fixture
def ann(session: Session) -> User:
    return make_user(session, "ann", Role.annotator)


@pytest.fixture
def hub(runtime: Runtime) -> Iterator[ReviewHub]:
    hub = ReviewHub(engine=runtime.engine, settings=runtime.settings)
    yield hub
    hub.close()


def _wait_for_session(hub: ReviewHub, sequence_id: int, timeout_s: float = 10.0) -> ReviewSession:
    running = hub.running(sequence_id)
    assert running is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with running.lock:
            if running.sessions:
                return next(iter(running.sessions.values()))
        time.sleep(0.05)
    raise AssertionError("no review session was attached")


def test_ensure_starts_one_server_per_sequence_and_checks_the_sequence(
    hub: ReviewHub, runtime: Runtime, session: Session, toy: ToyRun
) -> None:
    with pytest.raises(NotFound):
        hub.ensure(9999)
    bare = sequence_service.create_sequence(
        session, data=SequenceCreate(name="bare"), data_dir=runtime.settings.data_dir, actor_id=None
    )
    with pytest.raises(Conflict, match="no clustering run"):
        hub.ensure(bare.id or 0)
    port = hub.ensure(toy.sequence_id)
    assert hub.ensure(toy.sequence_id) == port
    running = hub.running(toy.sequence_id)
    assert running is not None and running.server.get_host() == "127.0.0.1"
    assert running.scene.server is running.server


def test_a_websocket_without_a_valid_ticket_gets_nothing(
    hub: ReviewHub, runtime: Runtime, session: Session, toy: ToyRun, ann: User
) -> None:
    port = hub.ensure(toy.sequence_id)
    refused = Outcome(messages=0, close_code=1008)
    assert talk(port, {}) == refused
    assert talk(port, {TICKET_HEADER: "made-up"}) == refused
    # used: the first connection takes it
    ticket = hub.issue_ticket(toy.sequence_id, user_id=ann.id or 0)
    first = talk(port, {TICKET_HEADER: ticket}, listen_s=1.0)
    assert first.close_code is None and first.messages > 0
    assert talk(port, {TICKET_HEADER: ticket}) == refused
    # expired: 60 s after issue
    ticket = hub.issue_ticket(toy.sequence_id, user_id=ann.id or 0)
    now = time.monotonic()
    hub.tickets.clock = lambda: now + 61.0
    assert talk(port, {TICKET_HEADER: ticket}) == refused
    hub.tickets.clock = time.monotonic
    # for another sequence
    other = toy_run(session, runtime.settings.data_dir, name="other")
    ticket = hub.issue_ticket(other.sequence_id, user_id=ann.id or 0)
    assert talk(port, {TICKET_HEADER: ticket}) == refused
    # of a user deactivated since
    ticket = hub.issue_ticket(toy.sequence_id, user_id=ann.id or 0)
    users.update_user(session, user_id=ann.id or 0, data=UserUpdate(is_active=False))
    assert talk(port, {TICKET_HEADER: ticket}) == refused
    running = hub.running(toy.sequence_id)
    assert running is not None and running.pending == {}


def test_ticket_book_rules() -> None:
    now = [100.0]
    book = TicketBook(ttl_s=60.0, clock=lambda: now[0])
    ticket = book.issue(sequence_id=1, user_id=7)
    assert book.issue(sequence_id=1, user_id=7) != ticket
    assert book.redeem(ticket, sequence_id=1).user_id == 7
    with pytest.raises(TicketRejected, match="already used"):
        book.redeem(ticket, sequence_id=1)
    with pytest.raises(TicketRejected, match="no X-Arborist-Ticket"):
        book.redeem(None, sequence_id=1)
    late = book.issue(sequence_id=1, user_id=7)
    now[0] += 60.5
    with pytest.raises(TicketRejected, match="expired"):
        book.redeem(late, sequence_id=1)
    with pytest.raises(ValueError, match="positive"):
        TicketBook(ttl_s=0)


def test_viser_internals_the_ticket_check_relies_on(hub: ReviewHub, toy: ToyRun, ann: User) -> None:
    """Fails when a viser upgrade moves the private pieces (see labeler/viser_internals.py)."""
    port = hub.ensure(toy.sequence_id)
    running = hub.running(toy.sequence_id)
    assert running is not None
    seen: dict[str, str] = {}

    @running.server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        _connection, headers = raw_connection(running.server, client.client_id)
        seen.update(headers)

    ticket = hub.issue_ticket(toy.sequence_id, user_id=ann.id or 0)
    talk(port, {TICKET_HEADER: ticket}, listen_s=1.0)
    assert seen.get(TICKET_HEADER.lower()) == ticket


def test_an_accepted_client_gets_a_live_review_session(
    hub: ReviewHub, session: Session, toy: ToyRun, ann: User
) -> None:
    port = hub.ensure(toy.sequence_id)
    ticket = hub.issue_ticket(toy.sequence_id, user_id=ann.id or 0)

    async def review_while_connected() -> None:
        async with connect(
            f"ws://127.0.0.1:{port}",
            additional_headers={TICKET_HEADER: ticket},
            subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
            max_size=None,
        ) as ws:
            await ws.send(msgspec.msgpack.encode(CAMERA))
            first = await asyncio.wait_for(ws.recv(), 10)
            assert isinstance(first, bytes) and len(first) > 0
            s = await asyncio.to_thread(_wait_for_session, hub, toy.sequence_id)
            assert (s.actor.user_id, s.actor.username, s.actor.role) == (
                ann.id, "ann", Role.annotator)  # fmt: skip
            assert isinstance(s.view, ViserClientView)
            assert s.view.camera() is not None  # the camera message arrived
            # a button handler, as a click would call it
            s.select(toy.a)
            assert await asyncio.to_thread(s.accept)
            # a change from elsewhere (a script) is pushed within the poll interval
            review.apply_action(session, cluster_id=toy.b, action=review.ReviewAction.delete,
                                version=1, actor_id=None, actor_role=None)  # fmt: skip
            deadline = time.monotonic() + 5
            while s.state.clusters[toy.b].status != ClusterStatus.deleted:
                assert time.monotonic() < deadline, "the change was not pushed"
                await asyncio.sleep(0.1)

    run_coroutine(review_while_connected())
    a = review.get_cluster(session, cluster_id=toy.a)
    session.refresh(a)
    assert (a.status, a.reviewed_by_id) == (ClusterStatus.accepted, ann.id)
    running = hub.running(toy.sequence_id)
    assert running is not None
    deadline = time.monotonic() + 5
    while running.sessions:  # the disconnect detaches the session
        assert time.monotonic() < deadline
        time.sleep(0.05)


def test_shared_nodes_follow_committed_changes(
    hub: ReviewHub, session: Session, toy: ToyRun
) -> None:
    hub.ensure(toy.sequence_id)
    running = hub.running(toy.sequence_id)
    assert running is not None
    scene, shared = running.scene, running.server.scene
    cloud = shared.get_handle_by_name(MAP_NODE)
    boxes = shared.get_handle_by_name(BOXES_NODE)
    assert isinstance(cloud, viser.PointCloudHandle)
    assert isinstance(boxes, viser.LineSegmentsHandle)
    lod = scene.map.lod
    assert len(cloud.points) == len(lod) == 25  # the non-ground points, re-centred
    np.testing.assert_allclose(cloud.points, scene.map.frame.to_view(toy.points[lod]), atol=1e-6)
    a_points = toy.labels[lod] == 0
    proposed, accepted = (
        STATUS_COLORS[ClusterStatus.proposed],
        STATUS_COLORS[ClusterStatus.accepted],
    )
    assert (cloud.colors[a_points] == proposed).all()
    assert boxes.points.shape == (36, 2, 3)
    review.apply_action(session, cluster_id=toy.a, action=review.ReviewAction.accept, version=1,
                        actor_id=None, actor_role=None)  # fmt: skip
    scene.refresh()
    assert (cloud.colors[a_points] == accepted).all()
    assert (cloud.colors[~a_points] != accepted).all()
    boxes = shared.get_handle_by_name(BOXES_NODE)  # rebuilt as one new primitive
    assert isinstance(boxes, viser.LineSegmentsHandle)
    ids = list(scene.state.clusters)
    first = 12 * ids.index(toy.a)
    assert (boxes.colors[first : first + 12] == accepted).all()
    assert (np.delete(boxes.colors, np.s_[first : first + 12], axis=0) == proposed).all()


def _forest(
    session: Session, data_dir: Path, *, trees: int, points_per_tree: int
) -> tuple[int, int]:
    """A synthetic run far from the origin: ``trees`` clusters on a grid, plus ground (ids)."""
    sequence = sequence_service.create_sequence(
        session, data=SequenceCreate(name="forest"), data_dir=data_dir, actor_id=None
    )
    rng = np.random.default_rng(0)
    side = int(np.ceil(np.sqrt(trees)))
    centres = np.array([(3.0 * (i % side), 3.0 * (i // side)) for i in range(trees)])
    offset = np.array([612_000.0, 5_100_000.0, 240.0])  # UTM-like
    parts = [c + rng.normal(0, 0.15, size=(points_per_tree, 2)) for c in centres]
    trunks = np.column_stack(
        [np.concatenate(parts), rng.uniform(0.1, 4.0, trees * points_per_tree)]
    )
    ground = np.column_stack(
        [rng.uniform(-2, 3 * side, size=(trees * 50, 2)), np.zeros(trees * 50)]
    )
    points = (np.vstack([trunks, ground]) + offset).astype(np.float32)
    labels = np.concatenate(
        [np.repeat(np.arange(trees), points_per_tree), np.full(len(ground), -1)]
    )
    is_ground = np.arange(len(points)) >= len(trunks)
    sequence.map_point_count = len(points)
    run = ClusterSet(
        sequence_id=sequence.id or 0, params={"min_cluster_points": 5}, cluster_count=trees
    )
    session.add(run)
    session.flush()
    assert run.id is not None
    store = sequence_store(data_dir, sequence)
    store.write(MAP_POINTS_KEY, points)
    store.write(clusterset_labels_key(run.id), labels.astype(np.int32))
    store.write(clusterset_ground_key(run.id), is_ground)
    for label in range(trees):
        box = axis_aligned_from_points(points[labels == label].astype(np.float64))
        session.add(Cluster(
            cluster_set_id=run.id, label=label, point_count=points_per_tree,
            box_cx=box.x, box_cy=box.y, box_cz=box.z, box_dx=box.dx, box_dy=box.dy, box_dz=box.dz,
        ))  # fmt: skip
    session.commit()
    return sequence.id or 0, run.id


def test_hundreds_of_clusters_are_one_box_primitive_and_refresh_quickly(
    hub: ReviewHub, runtime: Runtime, session: Session
) -> None:
    sequence_id, _run = _forest(session, runtime.settings.data_dir, trees=600, points_per_tree=400)
    runtime.settings.viewer_lod_points = 100_000
    started = time.perf_counter()
    hub.ensure(sequence_id)
    opened = time.perf_counter() - started
    running = hub.running(sequence_id)
    assert running is not None
    scene, shared = running.scene, running.server.scene
    boxes = shared.get_handle_by_name(BOXES_NODE)
    cloud = shared.get_handle_by_name(MAP_NODE)
    assert isinstance(boxes, viser.LineSegmentsHandle) and isinstance(cloud, viser.PointCloudHandle)
    assert boxes.points.shape == (600 * 12, 2, 3)
    assert len(cloud.points) <= 100_000
    assert np.abs(cloud.points).max() < 60  # re-centred although the map is at UTM coordinates
    first = next(iter(scene.state.clusters))
    review.apply_action(session, cluster_id=first, action=review.ReviewAction.accept, version=1,
                        actor_id=None, actor_role=None)  # fmt: skip
    started = time.perf_counter()
    scene.refresh()
    refreshed = time.perf_counter() - started
    assert scene.state.clusters[first].status == ClusterStatus.accepted
    assert opened < 20 and refreshed < 2.0, (opened, refreshed)


def test_close_stops_the_servers(runtime: Runtime, toy: ToyRun) -> None:
    hub = ReviewHub(engine=runtime.engine, settings=runtime.settings)
    port = hub.ensure(toy.sequence_id)
    hub.close()
    hub.close()
    with pytest.raises(ConnectionRefusedError):
        talk(port, {})
    with pytest.raises(RuntimeError, match="closed"):
        hub.ensure(toy.sequence_id)


@pytest.mark.slow
def test_a_clustered_simulated_sequence(
    runtime: Runtime, session: Session, tmp_path: Path, hub: ReviewHub
) -> None:
    from tests.support.pipeline import clustered, simulated_sequence

    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    run = clustered(runtime, session, sequence, min_cluster_points=200, min_candidate_points=50)
    runtime.settings.viewer_lod_points = 20_000
    hub.ensure(sequence.id or 0)
    running = hub.running(sequence.id or 0)
    assert running is not None
    scene = running.scene
    m = scene.map
    assert m.run_id == run.id
    assert 0 < len(m.lod) <= 20_000 and not m.ground[m.lod].any()
    assert len(m.trajectory) == sequence.frame_count
    # re-centred: the view coordinates are around the origin
    assert np.all(np.abs(np.median(m.points[m.lod], axis=0)) < 20)
    state = scene.state
    assert len(state.clusters) > 0
    segments, colors = scene.box_lines(state)
    assert segments.shape == (12 * len(state.clusters), 2, 3) and colors.shape == segments.shape
