"""Per-client display extras of the review view: the ground on a toggle, and full detail.

Both are client-scoped point clouds. Full detail uses the *same* node name as the shared LOD cloud, so
viser shows it instead of the shared one for this client only ("shadowing"); removing it brings the
shared cloud back.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from labeler.scene import GROUND_NODE, MAP_NODE
from labeler.state import GROUND_COLOR, RunState

if TYPE_CHECKING:
    from labeler.session import ReviewSession


class DisplayExtras:
    """Ground and full-detail state of one session (guarded by the session's lock)."""

    def __init__(self, session: ReviewSession) -> None:
        self._s = session
        self.ground = False
        self.detail: npt.NDArray[np.int64] | None = None
        """Map indices shown at full resolution, or None (the shared LOD cloud)."""
        self._detail_colors: npt.NDArray[np.uint8] | None = None

    def toggle_ground(self) -> bool:
        with self._s.lock:
            m = self._s.scene.map
            self.ground = not self.ground
            if self.ground:
                self._s.view.show_cloud(GROUND_NODE, m.points[m.ground_lod], GROUND_COLOR)
            else:
                self._s.view.show_cloud(GROUND_NODE, None)
            return self.ground

    def toggle_detail(self) -> bool:
        """Full resolution: everything within the budget, else around the selection / view target."""
        with self._s.lock:
            m = self._s.scene.map
            if self.detail is not None:
                self.detail = self._detail_colors = None
                self._s.view.show_cloud(MAP_NODE, None)
                return False
            info = self._s.selected_info()
            camera = self._s.view.camera()
            around = None
            if info is not None:
                around = m.frame.to_view(info.box.center)
            elif camera is not None and camera.look_at is not None:
                around = np.asarray(camera.look_at, dtype=np.float64)
            self.detail = m.detail(self._s.scene.settings.viewer_detail_points, around)
            self._detail_colors = None
            self.refresh(self._s.state)
            return True

    def refresh(self, state: RunState) -> None:
        """Re-send the full-detail cloud when its colours changed (it can be millions of points)."""
        idx = self.detail
        if idx is None:
            return
        colors = state.colors(idx)
        if self._detail_colors is None or not np.array_equal(colors, self._detail_colors):
            self._detail_colors = colors
            self._s.view.show_cloud(MAP_NODE, self._s.scene.map.points[idx], colors)

    def reset(self) -> None:
        """The map changed (a new clustering run): drop both."""
        self.ground, self.detail, self._detail_colors = False, None, None
        for name in (MAP_NODE, GROUND_NODE):
            self._s.view.show_cloud(name, None)
