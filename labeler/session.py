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
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import numpy as np
import numpy.typing as npt
from sqlmodel import Session

from app.db.engine import session_scope
from app.services import review
from app.services.errors import Conflict, DomainError
from labeler.display import DisplayExtras
from labeler.drawing import DrawTool
from labeler.geometry import CameraView, pick_box
from labeler.history import history_lines
from labeler.scene import SequenceScene
from labeler.state import ClusterInfo, RunState
from labeler.view import NO_SELECTION, Actor, Mode, PanelState, SessionView
from pipeline.geometry.boxes import Box3D

T = TypeVar("T")
STALE_TITLE = "Changed by someone else"


@dataclass
class _Extras:
    merge_keep: int | None = None
    split_parts: int = 2


class ReviewSession:
    """State and actions of one client; thread-safe (viser runs callbacks on a thread pool)."""

    def __init__(self, *, scene: SequenceScene, actor: Actor, view: SessionView) -> None:
        self.scene = scene
        self.actor = actor
        self.view = view
        self.lock = threading.RLock()
        """Serialises this client's actions (viser calls handlers on a thread pool)."""
        self.selected: int | None = None
        self.mode = Mode.browse
        self._x = _Extras()
        self.drawing = DrawTool(self)
        self.display = DisplayExtras(self)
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
            total = p.reviewed + p.remaining
            text = f"reviewed {p.reviewed} / total {total}"
            if p.candidate:
                text += f" ({p.candidate} candidates)"
            history = [] if info is None else history_lines(self.scene.engine, cluster_id=info.id)
            return PanelState(
                selected=info,
                mode=self.mode,
                merge_keep=self._x.merge_keep,
                options=[NO_SELECTION, *(c.describe() for c in state.clusters.values())],
                progress_text=text,
                review_complete=p.review_complete,
                history=history,
                draw_box=self.drawing.box,
                rect_points=0 if self.drawing.rect is None else len(self.drawing.rect),
            )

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
                self.display.refresh(state)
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
        with self.lock:
            info = self._need_selection(str(action))
            if info is None:
                return False
            return self.commit(
                f"{done} cluster {info.id}",
                lambda s: review.apply_action(
                    s, cluster_id=info.id, action=action, version=info.version,
                    actor_id=self.actor.user_id, actor_role=self.actor.role,
                ),
                seen={info.id: info.version},
            ) is not None  # fmt: skip

    def fit_box(self) -> bool:
        with self.lock:
            info = self._need_selection("fit a box")
            if info is None:
                return False
            return self.commit(
                f"Fitted the box of cluster {info.id}",
                lambda s: review.fit_box(
                    s, data_dir=self.scene.settings.data_dir, cluster_id=info.id,
                    version=info.version, actor_id=self.actor.user_id, actor_role=self.actor.role,
                ),
                seen={info.id: info.version},
            ) is not None  # fmt: skip

    def merge(self) -> bool:
        """Start a merge (the next picked cluster joins the selected one); again: cancel it."""
        with self.lock:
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
        return self.commit(
            f"Merged cluster {other_id} into {keep_id}",
            lambda s: review.merge_clusters(
                s, data_dir=self.scene.settings.data_dir, keep_id=keep_id,
                keep_version=keep.version, other_id=other_id, other_version=other.version,
                actor_id=self.actor.user_id, actor_role=self.actor.role,
            ),
            seen={keep_id: keep.version, other_id: other.version},
        ) is not None  # fmt: skip

    def split(self, parts: int | None = None) -> bool:
        with self.lock:
            info = self._need_selection("split")
            if info is None:
                return False
            k = self._x.split_parts if parts is None else parts
            result = self.commit(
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
        with self.lock:
            self._x.split_parts = int(parts)

    def undo(self) -> bool:
        return self._history("undo")

    def redo(self) -> bool:
        return self._history("redo")

    def _history(self, verb: Literal["undo", "redo"]) -> bool:
        fn = review.undo if verb == "undo" else review.redo
        with self.lock:
            step = self.commit(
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
        with self.lock:
            return self.commit(
                "Review marked complete",
                lambda s: review.set_review_complete(
                    s, sequence_id=self.scene.sequence_id, complete=True,
                    actor_id=self.actor.user_id, actor_role=self.actor.role,
                ),
                seen={},
            ) is not None  # fmt: skip

    # -- drawing (the buttons' handlers; the work is in labeler.drawing) -----------------------------

    def start_draw(self) -> Box3D:
        return self.drawing.start()

    def set_draw_box(self, **values: float) -> Box3D | None:
        return self.drawing.set(**values)

    def move_draw_box(self, position_view: Any) -> Box3D | None:
        return self.drawing.move(position_view)

    def cancel_draw(self) -> None:
        self.drawing.cancel()

    def add_tree_from_box(self) -> int | None:
        return self.drawing.add_tree_from_box()

    def select_rectangle(
        self, camera: CameraView, lo: tuple[float, float], hi: tuple[float, float]
    ) -> int:
        return self.drawing.select_rectangle(camera, lo, hi)

    def add_tree_from_selection(self) -> int | None:
        return self.drawing.add_tree_from_selection()

    # -- display toggles ----------------------------------------------------------------------------

    def toggle_ground(self) -> bool:
        return self.display.toggle_ground()

    def full_detail(self) -> bool:
        return self.display.toggle_detail()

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
        self.drawing.reset()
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
        self.display.refresh(state)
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
