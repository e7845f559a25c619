"""One browser client's review session: its selection and mode, and every review action it can take.

Each button of the review GUI (and each hotkey) calls one public method here. A method takes the
session's lock, calls ``app.services`` with the versions this client was shown, and reports back
through its :class:`SessionView` only after the service committed (a stale version refreshes the
scene and says "changed by someone else"). Coordinates: the scene is drawn in view coordinates
(``MapView.frame``); the draw box is kept, shown in the number inputs and stored in world coordinates.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Literal, Protocol, TypeVar

import numpy as np
import numpy.typing as npt
from sqlmodel import Session

from app.db.engine import session_scope
from app.models import Role
from app.services import review
from app.services.errors import Conflict, DomainError
from labeler.geometry import CameraView, pick_box
from labeler.history import history_lines
from labeler.scene import GROUND_NODE, MAP_NODE, SequenceScene
from labeler.state import GROUND_COLOR, RECT_COLOR, ClusterInfo, RunState
from pipeline.geometry.boxes import Box3D

T = TypeVar("T")
RECT_NODE = "/selection/points"
STALE_TITLE = "Changed by someone else"
DEFAULT_DRAW_SIZE_M = (1.0, 1.0, 3.0)
NoticeKind = Literal["ok", "error", "info"]


@dataclass(frozen=True)
class Actor:
    """The user behind a client (from the connection's ticket)."""

    user_id: int
    username: str
    role: Role


class Mode(StrEnum):
    browse = "browse"
    merge = "merge"
    """The next cluster picked is merged into the selected one."""


@dataclass(frozen=True)
class PanelState:
    """What the GUI shows; built by :meth:`ReviewSession.panel`."""

    selected: ClusterInfo | None
    mode: Mode
    merge_keep: int | None
    options: list[str]
    progress_text: str
    review_complete: bool
    history: list[str]
    draw_box: Box3D | None
    rect_points: int


class SessionView(Protocol):
    """Where a session shows things (the viser client, or a recorder in tests)."""

    def notify(self, title: str, body: str, *, kind: NoticeKind) -> None: ...

    def render(self, panel: PanelState) -> None: ...

    def show_selection(self, box_view: Box3D | None) -> None: ...

    def show_draw_box(self, box_view: Box3D | None) -> None: ...

    def show_cloud(
        self, name: str, points: npt.NDArray[np.float32] | None, colors: Any = None
    ) -> None: ...

    def fly_to(self, target_view: npt.NDArray[np.float64], distance_m: float) -> None: ...

    def camera(self) -> CameraView | None: ...


def option_id(option: str) -> int | None:
    """The cluster id of a ``"#12 proposed 345 pts"`` dropdown entry (None for the placeholder)."""
    head = option.split(" ", 1)[0]
    return int(head[1:]) if head.startswith("#") and head[1:].isdigit() else None


NO_SELECTION = "(no cluster selected)"


@dataclass
class _Extras:
    ground: bool = False
    detail: npt.NDArray[np.int64] | None = None
    rect: npt.NDArray[np.int64] | None = None
    draw: Box3D | None = None  # world coordinates
    merge_keep: int | None = None
    split_parts: int = 2
    notes: list[str] = field(default_factory=list)


class ReviewSession:
    """State and actions of one client; thread-safe (viser runs callbacks on a thread pool)."""

    def __init__(self, *, scene: SequenceScene, actor: Actor, view: SessionView) -> None:
        self.scene = scene
        self.actor = actor
        self.view = view
        self._lock = threading.RLock()
        self.selected: int | None = None
        self.mode = Mode.browse
        self._x = _Extras()
        self._closed = False

    # -- reading ------------------------------------------------------------------------------------

    @property
    def state(self) -> RunState:
        return self.scene.state

    @property
    def draw_box(self) -> Box3D | None:
        """The box being drawn, world coordinates."""
        return self._x.draw

    @property
    def rect_selection(self) -> npt.NDArray[np.int64] | None:
        return self._x.rect

    def selected_info(self) -> ClusterInfo | None:
        return None if self.selected is None else self.state.clusters.get(self.selected)

    def panel(self) -> PanelState:
        with self._lock:
            state = self.state
            info = self.selected_info()
            p = state.progress
            total = p.reviewed + p.remaining
            text = f"reviewed {p.reviewed} / total {total}"
            if p.candidate:
                text += f" ({p.candidate} small candidates)"
            history = [] if info is None else history_lines(self.scene.engine, cluster_id=info.id)
            return PanelState(
                selected=info,
                mode=self.mode,
                merge_keep=self._x.merge_keep,
                options=[NO_SELECTION, *(c.describe() for c in state.clusters.values())],
                progress_text=text,
                review_complete=p.review_complete,
                history=history,
                draw_box=self._x.draw,
                rect_points=0 if self._x.rect is None else len(self._x.rect),
            )

    def render(self) -> None:
        """Show the current state (panel, selection box)."""
        with self._lock:
            self.view.render(self.panel())
            info = self.selected_info()
            self.view.show_selection(
                None if info is None else self.scene.map.frame.box_to_view(info.box)
            )

    def scene_changed(self, state: RunState, *, map_changed: bool) -> None:
        """A committed change (from anyone) reached the scene: re-show what this client sees."""
        with self._lock:
            if self._closed:
                return
            if map_changed:
                self._reset_extras()
            elif self._x.detail is not None:
                self.view.show_cloud(
                    MAP_NODE, self.scene.map.points[self._x.detail], state.colors(self._x.detail)
                )
            if self.selected is not None and self.selected not in state.clusters:
                self.selected = None
            self.render()

    # -- selection ----------------------------------------------------------------------------------

    def select(self, cluster_id: int | None, *, fly: bool = False) -> bool:
        """Select a cluster (or none). In merge mode, picking a second cluster merges it."""
        with self._lock:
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
        with self._lock:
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
        with self._lock:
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

    # -- decisions ----------------------------------------------------------------------------------

    def accept(self) -> bool:
        return self._decide(review.ReviewAction.accept, "Accepted")

    def delete(self) -> bool:
        return self._decide(review.ReviewAction.delete, "Deleted")

    def restore(self) -> bool:
        return self._decide(review.ReviewAction.restore, "Restored")

    def promote(self) -> bool:
        return self._decide(review.ReviewAction.promote, "Promoted")

    def _decide(self, action: review.ReviewAction, done: str) -> bool:
        with self._lock:
            info = self._need_selection(str(action))
            if info is None:
                return False
            return self._commit(
                f"{done} cluster {info.id}",
                lambda s: review.apply_action(
                    s, cluster_id=info.id, action=action, version=info.version,
                    actor_id=self.actor.user_id, actor_role=self.actor.role,
                ),
                seen={info.id: info.version},
            ) is not None  # fmt: skip

    def fit_box(self) -> bool:
        with self._lock:
            info = self._need_selection("fit a box")
            if info is None:
                return False
            return self._commit(
                f"Fitted the box of cluster {info.id}",
                lambda s: review.fit_box(
                    s, data_dir=self.scene.settings.data_dir, cluster_id=info.id,
                    version=info.version, actor_id=self.actor.user_id, actor_role=self.actor.role,
                ),
                seen={info.id: info.version},
            ) is not None  # fmt: skip

    def merge(self) -> bool:
        """Start a merge (the next picked cluster joins the selected one); again: cancel it."""
        with self._lock:
            if self.mode == Mode.merge:
                self.mode, self._x.merge_keep = Mode.browse, None
                self.view.notify("Merge cancelled", "nothing was changed", kind="info")
                self.render()
                return False
            info = self._need_selection("merge")
            if info is None:
                return False
            self.mode, self._x.merge_keep = Mode.merge, info.id
            self.view.notify(
                "Merge", f"pick the cluster to merge into cluster {info.id}", kind="info"
            )
            self.render()
            return True

    def _merge_into(self, keep_id: int, other_id: int) -> bool:
        keep, other = self.state.clusters[keep_id], self.state.clusters[other_id]
        self.mode, self._x.merge_keep = Mode.browse, None
        self.selected = keep_id
        return self._commit(
            f"Merged cluster {other_id} into {keep_id}",
            lambda s: review.merge_clusters(
                s, data_dir=self.scene.settings.data_dir, keep_id=keep_id,
                keep_version=keep.version, other_id=other_id, other_version=other.version,
                actor_id=self.actor.user_id, actor_role=self.actor.role,
            ),
            seen={keep_id: keep.version, other_id: other.version},
        ) is not None  # fmt: skip

    def split(self, parts: int | None = None) -> bool:
        with self._lock:
            info = self._need_selection("split")
            if info is None:
                return False
            k = self._x.split_parts if parts is None else parts
            result = self._commit(
                f"Split cluster {info.id} into {k}",
                lambda s: review.split_cluster(
                    s, data_dir=self.scene.settings.data_dir, cluster_id=info.id,
                    version=info.version, parts=k, actor_id=self.actor.user_id,
                    actor_role=self.actor.role,
                ),
                seen={info.id: info.version},
            )  # fmt: skip
            return result is not None

    def set_split_parts(self, parts: int) -> None:
        with self._lock:
            self._x.split_parts = int(parts)

    def undo(self) -> bool:
        return self._history("undo")

    def redo(self) -> bool:
        return self._history("redo")

    def _history(self, verb: Literal["undo", "redo"]) -> bool:
        fn = review.undo if verb == "undo" else review.redo
        with self._lock:
            step = self._commit(
                "Undone" if verb == "undo" else "Redone",
                lambda s: fn(
                    s, data_dir=self.scene.settings.data_dir, user_id=self.actor.user_id,
                    sequence_id=self.scene.sequence_id, actor_role=self.actor.role,
                ),
                seen={},
                body=lambda step: f"{step.target.action} (event {step.target.id})",
            )  # fmt: skip
            return step is not None

    def mark_review_complete(self) -> bool:
        with self._lock:
            return self._commit(
                "Review marked complete",
                lambda s: review.set_review_complete(
                    s, sequence_id=self.scene.sequence_id, complete=True,
                    actor_id=self.actor.user_id, actor_role=self.actor.role,
                ),
                seen={},
            ) is not None  # fmt: skip

    # -- drawing ------------------------------------------------------------------------------------

    def start_draw(self) -> Box3D:
        """Place a box to draw (world): at the view target, else the selection, else the map centre."""
        with self._lock:
            frame = self.scene.map.frame
            camera = self.view.camera()
            info = self.selected_info()
            if camera is not None and camera.look_at is not None:
                centre = frame.to_world(camera.look_at)
            elif info is not None:
                centre = info.box.center
            else:
                centre = frame.offset
            dx, dy, dz = DEFAULT_DRAW_SIZE_M
            self._x.draw = Box3D(float(centre[0]), float(centre[1]), float(centre[2]), dx, dy, dz)
            self._show_draw()
            self.view.notify(
                "Draw box",
                "move the gizmo or type Box x/y/z/dx/dy/dz, then 'Add tree from box'",
                kind="info",
            )
            return self._x.draw

    def set_draw_box(self, **values: float) -> Box3D | None:
        """Change the draw box from the number inputs (world; keys x y z dx dy dz)."""
        with self._lock:
            box = self._x.draw
            if box is None:
                box = self.start_draw()
            fields = {"x": box.x, "y": box.y, "z": box.z, "dx": box.dx, "dy": box.dy, "dz": box.dz}
            unknown = set(values) - set(fields)
            if unknown:
                raise ValueError(f"unknown box fields {sorted(unknown)}")
            fields.update({k: float(v) for k, v in values.items()})
            try:
                self._x.draw = Box3D(**fields, yaw=box.yaw)
            except ValueError as exc:
                self.view.notify("Invalid box", str(exc), kind="error")
                return None
            self._show_draw()
            return self._x.draw

    def move_draw_box(self, position_view: Any) -> Box3D | None:
        """The gizmo moved to ``position_view`` (view coordinates)."""
        with self._lock:
            if self._x.draw is None:
                return None
            x, y, z = self.scene.map.frame.to_world(position_view)
            box = self._x.draw
            self._x.draw = Box3D(float(x), float(y), float(z), box.dx, box.dy, box.dz, box.yaw)
            self.view.render(self.panel())
            return self._x.draw

    def cancel_draw(self) -> None:
        with self._lock:
            self._x.draw = None
            self.view.show_draw_box(None)
            self.render()

    def add_tree_from_box(self) -> int | None:
        """Create a cluster from the free non-ground points inside the draw box."""
        with self._lock:
            box = self._x.draw
            if box is None:
                self.view.notify("No box", "press 'Draw box' first", kind="error")
                return None
            version = self.state.labels_version
            row = self._commit(
                "Added a tree",
                lambda s: review.draw_cluster(
                    s, data_dir=self.scene.settings.data_dir, cluster_set_id=self.state.run_id,
                    box=box, actor_id=self.actor.user_id, actor_role=self.actor.role,
                    labels_version=version,
                ),
                seen={}, labels_version=version,
                body=lambda row: f"cluster {row.id} with {row.point_count} points",
            )  # fmt: skip
            if row is None:
                return None
            self._x.draw = None
            self.view.show_draw_box(None)
            self.select(row.id)
            return row.id

    def select_rectangle(
        self, camera: CameraView, lo: tuple[float, float], hi: tuple[float, float]
    ) -> int:
        """Select the free non-ground map points whose projection lies in the screen rectangle."""
        with self._lock:
            m, state = self.scene.map, self.state
            free = np.flatnonzero(~m.ground & (state.labels < 0))
            inside = free[camera.in_rectangle(m.points[free], lo, hi)]
            self._x.rect = inside if len(inside) else None
            if self._x.rect is None:
                self.view.show_cloud(RECT_NODE, None)
                self.view.notify(
                    "Nothing selected", "no free tree points in the rectangle", kind="info"
                )
            else:
                self.view.show_cloud(RECT_NODE, m.points[inside], RECT_COLOR)
                self.view.notify(
                    "Points selected",
                    f"{len(inside)} free points; 'Add tree from selection' makes a cluster of them",
                    kind="info",
                )
            self.view.render(self.panel())
            return len(inside)

    def add_tree_from_selection(self) -> int | None:
        with self._lock:
            idx = self._x.rect
            if idx is None:
                self.view.notify(
                    "No selection", "shift-drag a rectangle over points first", kind="error"
                )
                return None
            version = self.state.labels_version
            row = self._commit(
                "Added a tree",
                lambda s: review.draw_cluster_from_points(
                    s, data_dir=self.scene.settings.data_dir, cluster_set_id=self.state.run_id,
                    point_indices=idx, actor_id=self.actor.user_id, actor_role=self.actor.role,
                    labels_version=version,
                ),
                seen={}, labels_version=version,
                body=lambda row: f"cluster {row.id} with {row.point_count} points",
            )  # fmt: skip
            if row is None:
                return None
            self._x.rect = None
            self.view.show_cloud(RECT_NODE, None)
            self.select(row.id)
            return row.id

    # -- display toggles ----------------------------------------------------------------------------

    def toggle_ground(self) -> bool:
        with self._lock:
            m = self.scene.map
            self._x.ground = not self._x.ground
            if self._x.ground:
                self.view.show_cloud(GROUND_NODE, m.points[m.ground_lod], GROUND_COLOR)
            else:
                self.view.show_cloud(GROUND_NODE, None)
            return self._x.ground

    def full_detail(self) -> bool:
        """Toggle full resolution (around the selection, or the view target, on a large map)."""
        with self._lock:
            m = self.scene.map
            if self._x.detail is not None:
                self._x.detail = None
                self.view.show_cloud(MAP_NODE, None)
                return False
            info = self.selected_info()
            camera = self.view.camera()
            around = (
                m.frame.to_view(info.box.center)
                if info is not None
                else (
                    None if camera is None or camera.look_at is None else np.asarray(camera.look_at)
                )
            )
            self._x.detail = m.detail(self.scene.settings.viewer_detail_points, around)
            self.view.show_cloud(
                MAP_NODE, m.points[self._x.detail], self.state.colors(self._x.detail)
            )
            return True

    def close(self) -> None:
        """The client left: stop taking scene changes."""
        with self._lock:
            self._closed = True
        self.scene.remove_listener(self)

    # -- internals ----------------------------------------------------------------------------------

    def _need_selection(self, what: str) -> ClusterInfo | None:
        info = self.selected_info()
        if info is None:
            self.view.notify("No cluster selected", f"select a cluster to {what}", kind="error")
        return info

    def _show_draw(self) -> None:
        box = self._x.draw
        self.view.show_draw_box(None if box is None else self.scene.map.frame.box_to_view(box))
        self.view.render(self.panel())

    def _reset_extras(self) -> None:
        for name in (MAP_NODE, GROUND_NODE, RECT_NODE):
            self.view.show_cloud(name, None)
        self.view.show_draw_box(None)
        split = self._x.split_parts
        self._x = _Extras(split_parts=split)
        self.mode = Mode.browse

    def _commit(
        self,
        done: str,
        call: Callable[[Session], T],
        *,
        seen: dict[int, int],
        labels_version: int | None = None,
        body: Callable[[T], str] | None = None,
    ) -> T | None:
        """Run one service call; acknowledge only after it committed. None when it was refused."""
        try:
            with session_scope(self.scene.engine) as session:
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
        if self._x.detail is not None:
            self.view.show_cloud(
                MAP_NODE, self.scene.map.points[self._x.detail], state.colors(self._x.detail)
            )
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
