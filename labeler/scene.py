"""The scene of one sequence, shared by every client of its viser server, kept live from the database.

Shared nodes (server scope, sent once to each client): the ground-removed map at the LOD budget,
coloured by cluster status; all cluster boxes as *one* line-segments primitive (12 edges per box,
recoloured and rebuilt in one message per change, so hundreds of clusters stay smooth); the camera
trajectory. Per-client extras (selection, ground, full detail, drawing) are client-scoped nodes made
by each :class:`labeler.session.ReviewSession`'s view.

A watcher thread polls :func:`app.services.review.view.view_stamp` every ``viewer_poll_s`` seconds and,
when anything committed changed it (another client, the REST API, a script), reloads the run's state,
updates the shared nodes and tells every listener (the client sessions).
"""

from __future__ import annotations

import logging
import threading
from typing import Protocol

import numpy as np
import numpy.typing as npt
import viser
from sqlalchemy.engine import Engine

from app.db.engine import session_scope
from app.services.review import view as review_view
from app.settings import Settings
from labeler.geometry import box_segments
from labeler.state import (
    STATUS_COLORS,
    TRAJECTORY_COLOR,
    MapView,
    RunState,
    load_map,
    load_state,
)

log = logging.getLogger(__name__)

MAP_NODE = "/map/trees"
GROUND_NODE = "/map/ground"
BOXES_NODE = "/clusters/boxes"
TRAJECTORY_NODE = "/trajectory"
POINT_SIZE_M = 0.04
BOX_LINE_PX = 2.0


class SceneListener(Protocol):
    def scene_changed(self, state: RunState, *, map_changed: bool) -> None: ...


class SequenceScene:
    """Map, clusters and trajectory of one sequence; ``server`` None: data only (tests)."""

    def __init__(
        self,
        *,
        engine: Engine,
        settings: Settings,
        sequence_id: int,
        server: viser.ViserServer | None = None,
    ) -> None:
        self.engine = engine
        self.settings = settings
        self.sequence_id = sequence_id
        self.server = server
        self._lock = threading.RLock()
        self._listeners: list[SceneListener] = []
        self.map: MapView = self._load_map()
        self._state: RunState = load_state(engine, settings.data_dir, sequence_id=sequence_id)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending_notify = False
        self._pending_map = False
        self._thread: threading.Thread | None = None
        if server is not None:
            self.attach(server)

    def attach(self, server: viser.ViserServer) -> None:
        """Draw the shared nodes on ``server`` (and keep them up to date from now on)."""
        with self._lock:
            self.server = server
            self._draw_map()
            self._draw_clusters()

    # -- state ------------------------------------------------------------------------------------

    @property
    def state(self) -> RunState:
        with self._lock:
            return self._state

    def refresh(self, *, notify: bool = True) -> RunState:
        """Reload the run's state now (after a commit, or a conflict) and redraw the shared nodes.

        Listeners are told by the watcher thread (never on the caller's thread, so that a session
        holding its own lock can call this without lock-order trouble).
        """
        with self._lock:
            state = load_state(self.engine, self.settings.data_dir, sequence_id=self.sequence_id)
            map_changed = state.run_id != self.map.run_id
            if map_changed:
                self.map = self._load_map()
            changed = map_changed or state.stamp != self._state.stamp
            self._state = state
            if changed and self.server is not None:
                if map_changed:
                    self._draw_map()
                self._draw_clusters()
            if changed and notify:
                self._pending_notify = True
                self._pending_map = self._pending_map or map_changed
                self._wake.set()
            return state

    def add_listener(self, listener: SceneListener) -> None:
        with self._lock:
            self._listeners.append(listener)

    def remove_listener(self, listener: SceneListener) -> None:
        with self._lock:
            if listener in self._listeners:
                self._listeners.remove(listener)

    # -- watcher ------------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._watch, name=f"review-watch-{self.sequence_id}", daemon=True
            )
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def poll_once(self) -> bool:
        """Check the database once; reload when something changed. True when listeners were told."""
        with session_scope(self.engine) as session:
            stamp = review_view.view_stamp(session, sequence_id=self.sequence_id)
        with self._lock:
            if stamp != self._state.stamp:
                self.refresh(notify=True)
            pending, self._pending_notify = self._pending_notify, False
            map_changed, self._pending_map = self._pending_map, False
            listeners = list(self._listeners)
            state = self._state
        if pending:
            for listener in listeners:
                try:
                    listener.scene_changed(state, map_changed=map_changed)
                except Exception:
                    log.exception("review view: a client failed to take a scene change")
        return pending

    def _watch(self) -> None:
        failure: str | None = None
        while not self._stop.is_set():
            self._wake.wait(self.settings.viewer_poll_s)
            self._wake.clear()
            if self._stop.is_set():
                return
            try:
                self.poll_once()
                failure = None
            except Exception as exc:  # e.g. the database is busy, or the sequence was deleted
                if repr(exc) != failure:  # log each new failure once, not every second
                    log.exception("review view of sequence %s: polling failed", self.sequence_id)
                failure = repr(exc)

    # -- drawing (server scope) ---------------------------------------------------------------------

    def _load_map(self) -> MapView:
        return load_map(
            self.engine,
            self.settings.data_dir,
            sequence_id=self.sequence_id,
            lod_points=self.settings.viewer_lod_points,
        )

    def _draw_map(self) -> None:
        assert self.server is not None
        scene, m = self.server.scene, self.map
        scene.add_point_cloud(
            MAP_NODE,
            points=m.points[m.lod],
            colors=self._state.colors(m.lod),
            point_size=POINT_SIZE_M,
            precision="float32",
            point_shading="flat",
        )
        if len(m.trajectory) >= 2:
            segments = np.stack([m.trajectory[:-1], m.trajectory[1:]], axis=1)
            scene.add_line_segments(
                TRAJECTORY_NODE,
                points=segments,
                colors=TRAJECTORY_COLOR,
                thickness=BOX_LINE_PX,
                thickness_units="screen",
            )
        extent = float(np.max(np.ptp(m.points[m.lod], axis=0))) if len(m.lod) else 10.0
        camera = self.server.initial_camera
        camera.look_at = (0.0, 0.0, 0.0)
        camera.position = (-0.6 * extent, -0.6 * extent, 0.5 * extent)

    def _draw_clusters(self) -> None:
        assert self.server is not None
        segments, colors = self.box_lines(self._state)
        with self.server.atomic():
            handle = self.server.scene.get_handle_by_name(MAP_NODE)
            if isinstance(handle, viser.PointCloudHandle):
                point_colors = self._state.colors(self.map.lod)
                if not np.array_equal(handle.colors, point_colors):  # a decision changed points
                    handle.colors = point_colors
            if len(segments) == 0:
                self.server.scene.remove_by_name(BOXES_NODE)
                return
            self.server.scene.add_line_segments(
                BOXES_NODE,
                points=segments,
                colors=colors,
                thickness=BOX_LINE_PX,
                thickness_units="screen",
            )

    def box_lines(self, state: RunState) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]:
        """All boxes as (12 K, 2, 3) view-frame segments and their per-vertex status colours."""
        ids, boxes = state.boxes()
        boxes[:, 0:3] = self.map.frame.to_view(boxes[:, 0:3]) if len(boxes) else boxes[:, 0:3]
        segments = box_segments(boxes)
        per_box = np.array(
            [STATUS_COLORS[state.clusters[i].status] for i in ids], dtype=np.uint8
        ).reshape(-1, 3)
        colors = np.repeat(per_box, 12 * 2, axis=0).reshape(-1, 2, 3)
        return segments, colors
