"""One browser client of the review view: its selection, mode and extras, and how it commits.

:class:`ClientSession` is the core that :class:`labeler.session.ReviewSession` (every review
action) builds on: what the client has selected and is shown (the panel, the selection box, the
draw box and the display extras, plain state from :mod:`labeler.drawing` and
:mod:`labeler.display`), and :meth:`ClientSession.commit`, the one way a change goes to the
services. A commit runs one service call with the versions this client was shown and reports
back through the client's :class:`SessionView` only after the service committed (a stale version
refreshes the scene and says "changed by someone else"). Coordinates: the scene is drawn in view
coordinates (``MapView.frame``); the draw box is kept, shown in the number inputs and stored in
world coordinates.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
from sqlmodel import Session

from app.db.engine import session_scope
from app.models import Role
from app.services import auth as auth_service
from app.services import review
from app.services.errors import Conflict, DomainError
from labeler.cluster_filter import ClusterFilter
from labeler.display import DisplayExtras
from labeler.drawing import RECT_NODE, DrawTool
from labeler.geometry import pick_box
from labeler.history import history_lines
from labeler.scene import GROUND_NODE, MAP_NODE, SequenceScene
from labeler.state import ClusterInfo, RunState
from labeler.view import NO_SELECTION, Actor, Mode, PanelState, SessionView
from pipeline.geometry.boxes import Box3D

T = TypeVar("T")
STALE_TITLE = "Changed by someone else"


@dataclass
class _Extras:
    merge_keep: int | None = None
    split_parts: int = 2


class ClientSession:
    """Selection, mode, extras and commits of one client; thread-safe (viser runs callbacks on a
    thread pool)."""

    def __init__(self, *, scene: SequenceScene, actor: Actor, view: SessionView) -> None:
        self.scene = scene
        self.actor = actor
        self.view = view
        self.lock = threading.RLock()
        """Serialises this client's actions (viser calls handlers on a thread pool)."""
        self.selected: int | None = None
        self.mode = Mode.browse
        self._x = _Extras()
        self.drawing = DrawTool()
        self.display = DisplayExtras()
        self.cluster_filter = ClusterFilter()
        """Which clusters the "Cluster" list offers (:mod:`labeler.cluster_filter`)."""
        self._closed = False

    # -- reading ------------------------------------------------------------------------------------

    @property
    def state(self) -> RunState:
        return self.scene.state

    @property
    def draw_box(self) -> Box3D | None:
        """The box being drawn, world coordinates."""
        return self.drawing.box

    @property
    def rect_selection(self) -> npt.NDArray[np.int64] | None:
        return self.drawing.rect

    def selected_info(self) -> ClusterInfo | None:
        return None if self.selected is None else self.state.clusters.get(self.selected)

    def panel(self) -> PanelState:
        with self.lock:
            state = self.state
            info = self.selected_info()
            p = state.progress
            text = p.summary  # the one count: the dashboard and the demo say the same
            history = [] if info is None else history_lines(self.scene.engine, cluster_id=info.id)
            listed = self.cluster_filter.apply(state.clusters.values(), keep=self.selected)
            matching = sum(1 for c in state.clusters.values() if self.cluster_filter.accepts(c))
            list_text = (
                f"List: {matching} of {len(state.clusters)} clusters match the filter"
                if self.cluster_filter.active
                else f"List: all {len(state.clusters)} clusters"
            )
            return PanelState(
                selected=info,
                mode=self.mode,
                merge_keep=self._x.merge_keep,
                options=[NO_SELECTION, *(c.describe() for c in listed)],
                list_text=list_text,
                progress_text=text,
                review_complete=p.review_complete,
                history=history,
                draw_box=self.drawing.box,
                rect_points=0 if self.drawing.rect is None else len(self.drawing.rect),
            )

    def set_filter(self, **changes: Any) -> bool:
        """Change the cluster list filter (``status``, ``min_points``, ``min_diameter_cm``,
        ``max_diameter_cm``); a bad value is reported and changes nothing."""
        with self.lock:
            try:
                self.cluster_filter = replace(self.cluster_filter, **changes)
            except ValueError as exc:
                self.view.notify("Filter not changed", str(exc), kind="error")
                return False
            self.render()
            return True

    def render(self) -> None:
        """Show the current state (panel, selection box)."""
        with self.lock:
            self.view.render(self.panel())
            info = self.selected_info()
            self.view.show_selection(
                None if info is None else self.scene.map.frame.box_to_view(info.box)
            )

    def scene_changed(self, state: RunState, *, map_changed: bool) -> None:
        """A committed change (from anyone) reached the scene: re-show what this client sees."""
        with self.lock:
            if self._closed:
                return
            if map_changed:
                self._reset_extras()
            else:
                self._refresh_detail(state)
            if self.selected is not None and self.selected not in state.clusters:
                self.selected = None
            self.render()

    # -- selection ----------------------------------------------------------------------------------

    def select(self, cluster_id: int | None, *, fly: bool = False) -> bool:
        """Select a cluster (or none). In merge mode, picking a second cluster merges it."""
        with self.lock:
            if cluster_id is not None and cluster_id not in self.state.clusters:
                self.view.notify(
                    "No such cluster", f"cluster {cluster_id} is not shown", kind="error"
                )
                return False
            if self.mode == Mode.merge and cluster_id is not None:
                keep = self._x.merge_keep
                if keep is not None and cluster_id != keep:
                    return self._merge_into(keep, cluster_id)
            self.selected = cluster_id
            info = self.selected_info()
            if fly and info is not None:
                self._fly(info)
            self.render()
            return True

    def click(self, ray_origin: Any, ray_direction: Any) -> int | None:
        """Select the cluster whose box the click's ray (view frame) hits first."""
        with self.lock:
            ids, boxes = self.state.boxes()
            if not ids:
                return None
            boxes[:, 0:3] = self.scene.map.frame.to_view(boxes[:, 0:3])
            row = pick_box(boxes, ray_origin, ray_direction)
            if row is None:
                return None
            self.select(ids[row])
            return ids[row]

    def next_unreviewed(self) -> int | None:
        return self._step_unreviewed(+1)

    def previous_unreviewed(self) -> int | None:
        return self._step_unreviewed(-1)

    def _step_unreviewed(self, step: int) -> int | None:
        with self.lock:
            ids = self.state.unreviewed()
            if not ids:
                self.view.notify("All reviewed", "no proposed clusters are left", kind="info")
                return None
            current = self.selected if self.selected is not None else (-1 if step > 0 else 1 << 62)
            after = [i for i in ids if (i > current if step > 0 else i < current)]
            target = (
                (after[0] if step > 0 else after[-1])
                if after
                else (ids[0] if step > 0 else ids[-1])
            )
            self.select(target, fly=True)
            return target

    def _fly(self, info: ClusterInfo) -> None:
        centre = self.scene.map.frame.to_view(info.box.center)
        size = float(np.linalg.norm(info.box.size))
        self.view.fly_to(centre, max(4.0, 2.5 * size))

    def _merge_into(self, keep_id: int, other_id: int) -> bool:
        keep, other = self.state.clusters[keep_id], self.state.clusters[other_id]
        self.mode, self._x.merge_keep = Mode.browse, None
        self.selected = keep_id
        return self.commit(
            f"Merged cluster {other_id} into {keep_id}",
            lambda s: review.merge_clusters(
                s, data_dir=self.scene.settings.data_dir, keep_id=keep_id,
                keep_version=keep.version, other_id=other_id, other_version=other.version,
                actor_id=self.actor.user_id, actor_role=self.actor.role,
            ),
            seen={keep_id: keep.version, other_id: other.version},
        ) is not None  # fmt: skip

    def _refresh_detail(self, state: RunState) -> None:
        """Re-send the full-detail cloud when its colours changed (it can be millions of points)."""
        idx = self.display.detail
        if idx is not None and self.display.colors_changed(state.colors(idx)):
            self.view.show_cloud(MAP_NODE, self.scene.map.points[idx], self.display.detail_colors)

    def close(self) -> None:
        """The client left: stop taking scene changes."""
        with self.lock:
            self._closed = True
        self.scene.remove_listener(self)

    # -- internals ----------------------------------------------------------------------------------

    def _need_selection(self, what: str) -> ClusterInfo | None:
        info = self.selected_info()
        if info is None:
            self.view.notify("No cluster selected", f"select a cluster to {what}", kind="error")
        return info

    def _reset_extras(self) -> None:
        self.display.reset()
        for name in (MAP_NODE, GROUND_NODE):
            self.view.show_cloud(name, None)
        self.drawing.reset()
        self.view.show_draw_box(None)
        self.view.show_cloud(RECT_NODE, None)
        split = self._x.split_parts
        self._x = _Extras(split_parts=split)
        self.mode = Mode.browse

    def commit(
        self,
        done: str,
        call: Callable[[Session], T],
        *,
        seen: dict[int, int],
        labels_version: int | None = None,
        body: Callable[[T], str] | None = None,
    ) -> T | None:
        """Run one service call; acknowledge only after it committed. None when it was refused.

        The user is checked again first (still active, still signed in) and acts with the role
        they have now, not the one they had when the view connected.
        """
        try:
            with session_scope(self.scene.engine) as session:
                user = auth_service.signed_in_user(session, user_id=self.actor.user_id)
                if user.role != self.actor.role:
                    self.actor = Actor(self.actor.user_id, self.actor.username, Role(user.role))
                result = call(session)
        except Conflict as exc:
            before = self.state
            state = self.scene.refresh()
            stale = _is_stale(exc, seen, labels_version, before, state)
            if stale:
                self.view.notify(
                    STALE_TITLE,
                    f"{exc.detail} (changed by someone else; the view now shows the current state)",
                    kind="error",
                )
            else:
                self.view.notify("Not possible", exc.detail, kind="error")
            self._after_change(state)
            return None
        except DomainError as exc:
            self.view.notify("Not possible", exc.detail, kind="error")
            return None
        state = self.scene.refresh()
        self._after_change(state)
        self.view.notify(done, "" if body is None else body(result), kind="ok")
        return result

    def _after_change(self, state: RunState) -> None:
        if self.selected is not None and self.selected not in state.clusters:
            self.selected = None
        self._refresh_detail(state)
        self.render()


def _is_stale(
    exc: Conflict,
    seen: dict[int, int],
    labels_version: int | None,
    before: RunState,
    after: RunState,
) -> bool:
    """True when the conflict is someone else's committed change (not an impossible action)."""
    current = exc.current or {}
    cid, version = current.get("id"), current.get("version")
    if isinstance(cid, int) and cid in seen and version is not None and version != seen[cid]:
        return True
    if labels_version is not None and current.get("labels_version") not in (None, labels_version):
        return True
    if "by someone else" in exc.detail or "meanwhile" in exc.detail:
        return True
    return any(
        i in before.clusters and (i not in after.clusters or after.clusters[i].version != v)
        for i, v in seen.items()
    )
