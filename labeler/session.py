"""One browser client's review session: every review action it can take.

Each button of the review GUI (and each hotkey) calls one public method here. A method takes the
session's lock, calls ``app.services`` through :meth:`ClientSession.commit` (in
:mod:`labeler.client`, with the client's selection, panel and the stale-version handling), and
shows the result. Drawing a missed tree keeps its state and geometry in :mod:`labeler.drawing`,
the display toggles theirs in :mod:`labeler.display`; this module shows them and commits.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

from app.services import review
from labeler.client import STALE_TITLE, ClientSession
from labeler.display import detail_centre
from labeler.drawing import RECT_NODE, check_box_fields, free_points_in_rectangle
from labeler.geometry import CameraView
from labeler.scene import GROUND_NODE, MAP_NODE
from labeler.state import GROUND_COLOR, RECT_COLOR
from labeler.view import Actor, Mode
from pipeline.geometry.boxes import Box3D

__all__ = ["STALE_TITLE", "Actor", "ReviewSession"]


class ReviewSession(ClientSession):
    """State and actions of one client; thread-safe (viser runs callbacks on a thread pool)."""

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

    # -- drawing missed trees (state and geometry in labeler.drawing) --------------------------------

    def start_draw(self) -> Box3D:
        """Place a box to draw (world): at the view target, else the selection, else the map centre."""
        with self.lock:
            frame, camera, info = self.scene.map.frame, self.view.camera(), self.selected_info()
            if camera is not None and camera.look_at is not None:
                centre = frame.to_world(camera.look_at)
            elif info is not None:
                centre = info.box.center
            else:
                centre = frame.offset
            box = self.drawing.start(centre)
            self._show_draw_box()
            self.view.notify(
                "Draw box",
                "move the gizmo or type Box x/y/z/dx/dy/dz, then 'Add tree from box'",
                kind="info",
            )
            return box

    def set_draw_box(self, **values: float) -> Box3D | None:
        """Change the draw box from the number inputs (world; keys x y z dx dy dz)."""
        with self.lock:
            if self.drawing.box is None:
                self.start_draw()
            check_box_fields(values)
            numbers = {k: float(v) for k, v in values.items()}
            try:
                box = self.drawing.edit(numbers)
            except ValueError as exc:
                self.view.notify("Invalid box", str(exc), kind="error")
                return None
            self._show_draw_box()
            return box

    def move_draw_box(self, position_view: Any) -> Box3D | None:
        """The gizmo moved to ``position_view`` (view coordinates)."""
        with self.lock:
            if self.drawing.box is None:
                return None
            box = self.drawing.move(self.scene.map.frame.to_world(position_view))
            self.view.render(self.panel())
            return box

    def cancel_draw(self) -> None:
        with self.lock:
            self.drawing.box = None
            self.view.show_draw_box(None)
            self.render()

    def add_tree_from_box(self) -> int | None:
        """Create a cluster from the free non-ground points inside the draw box."""
        with self.lock:
            box = self.drawing.box
            if box is None:
                self.view.notify("No box", "press 'Draw box' first", kind="error")
                return None
            data_dir = self.scene.settings.data_dir
            row_id = self._add_tree(
                lambda s, **who: review.draw_cluster(s, data_dir=data_dir, box=box, **who)
            )
            if row_id is not None:
                self.drawing.box = None
                self.view.show_draw_box(None)
                self.select(row_id)
            return row_id

    def select_rectangle(
        self, camera: CameraView, lo: tuple[float, float], hi: tuple[float, float]
    ) -> int:
        """Select the free non-ground map points whose projection lies in the screen rectangle."""
        with self.lock:
            m = self.scene.map
            inside = free_points_in_rectangle(m.points, m.ground, self.state.labels, camera, lo, hi)
            if self.drawing.select(inside) is None:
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
        """Create a cluster from the points of the last rectangle selection."""
        with self.lock:
            idx = self.drawing.rect
            if idx is None:
                self.view.notify(
                    "No selection", "shift-drag a rectangle over points first", kind="error"
                )
                return None
            data_dir = self.scene.settings.data_dir
            row_id = self._add_tree(
                lambda s, **who: review.draw_cluster_from_points(
                    s, data_dir=data_dir, point_indices=idx, **who
                )
            )
            if row_id is not None:
                self.drawing.rect = None
                self.view.show_cloud(RECT_NODE, None)
                self.select(row_id)
            return row_id

    def _add_tree(self, call: Callable[..., Any]) -> int | None:
        """Commit ``call(session, cluster_set_id=, actor_id=, actor_role=, labels_version=)``
        (a service that makes a cluster) as "Added a tree"; the new cluster's id, None if the
        commit failed. The caller holds the lock."""
        version = self.state.labels_version
        who = {
            "cluster_set_id": self.state.run_id,
            "actor_id": self.actor.user_id,
            "actor_role": self.actor.role,
            "labels_version": version,
        }
        row = self.commit(
            "Added a tree",
            lambda s: call(s, **who),
            seen={},
            labels_version=version,
            body=lambda row: f"cluster {row.id} with {row.point_count} points",
        )
        return None if row is None else int(row.id)

    def _show_draw_box(self) -> None:
        box = self.drawing.box
        self.view.show_draw_box(None if box is None else self.scene.map.frame.box_to_view(box))
        self.view.render(self.panel())

    # -- display toggles (state in labeler.display) -------------------------------------------------

    def toggle_ground(self) -> bool:
        with self.lock:
            m = self.scene.map
            if self.display.toggle_ground():
                self.view.show_cloud(GROUND_NODE, m.points[m.ground_lod], GROUND_COLOR)
            else:
                self.view.show_cloud(GROUND_NODE, None)
            return self.display.ground

    def full_detail(self) -> bool:
        """Full resolution: everything within the budget, else around the selection / view target."""
        with self.lock:
            if self.display.detail is not None:
                self.display.hide_detail()
                self.view.show_cloud(MAP_NODE, None)
                return False
            info, camera, m = self.selected_info(), self.view.camera(), self.scene.map
            around = detail_centre(
                None if info is None else m.frame.to_view(info.box.center),
                None if camera is None else camera.look_at,
            )
            self.display.show_detail(m.detail(self.scene.settings.viewer_detail_points, around))
            self._refresh_detail(self.state)
            return True
