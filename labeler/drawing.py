"""Drawing missed trees in the review view: the box being drawn and the rectangle selection.

The box lives in world coordinates (what the "Box x" ... "Box dz" inputs show and the service stores);
the gizmo reports view coordinates, converted back in float64 (:class:`labeler.geometry.ViewFrame`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from app.services import review
from labeler.geometry import CameraView
from labeler.state import RECT_COLOR
from pipeline.geometry.boxes import Box3D

if TYPE_CHECKING:
    from labeler.session import ReviewSession

RECT_NODE = "/selection/points"
DEFAULT_DRAW_SIZE_M = (1.0, 1.0, 3.0)


class DrawTool:
    """One session's draw box and rectangle selection (guarded by the session's lock)."""

    def __init__(self, session: ReviewSession) -> None:
        self._s = session
        self.box: Box3D | None = None
        """The box being drawn, world coordinates."""
        self.rect: npt.NDArray[np.int64] | None = None
        """Map indices of the free points of the last rectangle selection."""

    def start(self) -> Box3D:
        """Place a box to draw (world): at the view target, else the selection, else the map centre."""
        with self._s.lock:
            frame = self._s.scene.map.frame
            camera = self._s.view.camera()
            info = self._s.selected_info()
            if camera is not None and camera.look_at is not None:
                centre = frame.to_world(camera.look_at)
            elif info is not None:
                centre = info.box.center
            else:
                centre = frame.offset
            dx, dy, dz = DEFAULT_DRAW_SIZE_M
            self.box = Box3D(float(centre[0]), float(centre[1]), float(centre[2]), dx, dy, dz)
            self.show()
            self._s.view.notify(
                "Draw box",
                "move the gizmo or type Box x/y/z/dx/dy/dz, then 'Add tree from box'",
                kind="info",
            )
            return self.box

    def set(self, **values: float) -> Box3D | None:
        """Change the draw box from the number inputs (world; keys x y z dx dy dz)."""
        with self._s.lock:
            box = self.box
            if box is None:
                box = self.start()
            fields = {"x": box.x, "y": box.y, "z": box.z, "dx": box.dx, "dy": box.dy, "dz": box.dz}
            unknown = set(values) - set(fields)
            if unknown:
                raise ValueError(f"unknown box fields {sorted(unknown)}")
            fields.update({k: float(v) for k, v in values.items()})
            try:
                self.box = Box3D(**fields, yaw=box.yaw)
            except ValueError as exc:
                self._s.view.notify("Invalid box", str(exc), kind="error")
                return None
            self.show()
            return self.box

    def move(self, position_view: Any) -> Box3D | None:
        """The gizmo moved to ``position_view`` (view coordinates)."""
        with self._s.lock:
            if self.box is None:
                return None
            x, y, z = self._s.scene.map.frame.to_world(position_view)
            box = self.box
            self.box = Box3D(float(x), float(y), float(z), box.dx, box.dy, box.dz, box.yaw)
            self._s.view.render(self._s.panel())
            return self.box

    def cancel(self) -> None:
        with self._s.lock:
            self.box = None
            self._s.view.show_draw_box(None)
            self._s.render()

    def add_tree_from_box(self) -> int | None:
        """Create a cluster from the free non-ground points inside the draw box."""
        with self._s.lock:
            box = self.box
            if box is None:
                self._s.view.notify("No box", "press 'Draw box' first", kind="error")
                return None
            settings = self._s.scene.settings
            row_id = self._add_tree(
                lambda s, **who: review.draw_cluster(s, data_dir=settings.data_dir, box=box, **who)
            )
            if row_id is not None:
                self.box = None
                self._s.view.show_draw_box(None)
                self._s.select(row_id)
            return row_id

    def _add_tree(self, call: Callable[..., Any]) -> int | None:
        """Commit ``call(session, cluster_set_id=, actor_id=, actor_role=, labels_version=)``
        (a service that makes a cluster) as "Added a tree"; the new cluster's id, None if the
        commit failed. The caller holds the lock."""
        version = self._s.state.labels_version
        who = {
            "cluster_set_id": self._s.state.run_id,
            "actor_id": self._s.actor.user_id,
            "actor_role": self._s.actor.role,
            "labels_version": version,
        }
        row = self._s.commit(
            "Added a tree",
            lambda s: call(s, **who),
            seen={},
            labels_version=version,
            body=lambda row: f"cluster {row.id} with {row.point_count} points",
        )
        return None if row is None else int(row.id)

    def select_rectangle(
        self, camera: CameraView, lo: tuple[float, float], hi: tuple[float, float]
    ) -> int:
        """Select the free non-ground map points whose projection lies in the screen rectangle."""
        with self._s.lock:
            m, state = self._s.scene.map, self._s.state
            free = np.flatnonzero(~m.ground & (state.labels < 0))
            inside = free[camera.in_rectangle(m.points[free], lo, hi)]
            self.rect = inside if len(inside) else None
            if self.rect is None:
                self._s.view.show_cloud(RECT_NODE, None)
                self._s.view.notify(
                    "Nothing selected", "no free tree points in the rectangle", kind="info"
                )
            else:
                self._s.view.show_cloud(RECT_NODE, m.points[inside], RECT_COLOR)
                self._s.view.notify(
                    "Points selected",
                    f"{len(inside)} free points; 'Add tree from selection' makes a cluster of them",
                    kind="info",
                )
            self._s.view.render(self._s.panel())
            return len(inside)

    def add_tree_from_selection(self) -> int | None:
        """Create a cluster from the points of the last rectangle selection."""
        with self._s.lock:
            idx = self.rect
            if idx is None:
                self._s.view.notify(
                    "No selection", "shift-drag a rectangle over points first", kind="error"
                )
                return None
            settings = self._s.scene.settings
            row_id = self._add_tree(
                lambda s, **who: review.draw_cluster_from_points(
                    s, data_dir=settings.data_dir, point_indices=idx, **who
                )
            )
            if row_id is not None:
                self.rect = None
                self._s.view.show_cloud(RECT_NODE, None)
                self._s.select(row_id)
            return row_id

    def show(self) -> None:
        box = self.box
        self._s.view.show_draw_box(
            None if box is None else self._s.scene.map.frame.box_to_view(box)
        )
        self._s.view.render(self._s.panel())

    def reset(self) -> None:
        self.box, self.rect = None, None
        self._s.view.show_draw_box(None)
        self._s.view.show_cloud(RECT_NODE, None)
