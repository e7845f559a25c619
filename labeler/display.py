"""Per-client display extras of the review view: the ground on a toggle, and full detail.

Plain state of one session plus the pure choices behind it; the session shows the clouds. Both
are client-scoped point clouds. Full detail uses the *same* node name as the shared LOD cloud, so
viser shows it instead of the shared one for this client only ("shadowing"); removing it brings
the shared cloud back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.types import FloatArray, IntArray, UInt8Array


def detail_centre(
    selected_centre_view: npt.ArrayLike | None, look_at_view: npt.ArrayLike | None
) -> FloatArray | None:
    """Where full detail is centred (view coordinates, (3,)): the selected cluster's box centre,
    else the camera's look-at point, else None (the whole map, within the budget)."""
    if selected_centre_view is not None:
        return np.asarray(selected_centre_view, dtype=np.float64)
    if look_at_view is not None:
        return np.asarray(look_at_view, dtype=np.float64)
    return None


@dataclass
class DisplayExtras:
    """Ground and full-detail state of one session (plain state, guarded by the session's lock).

    Attributes
    ----------
    ground : bool
        The ground cloud is shown.
    detail : ndarray of shape (K,), int64, or None
        Map indices shown at full resolution, or None (the shared LOD cloud).
    detail_colors : ndarray of shape (K, 3), uint8, or None
        The colours last sent for the detail cloud.
    """

    ground: bool = False
    detail: IntArray | None = None
    detail_colors: UInt8Array | None = None

    def toggle_ground(self) -> bool:
        """Flip the ground toggle; returns whether the ground is now shown."""
        self.ground = not self.ground
        return self.ground

    def show_detail(self, indices: IntArray) -> None:
        """Full detail of ``indices`` from now on (no colours sent yet)."""
        self.detail, self.detail_colors = indices, None

    def hide_detail(self) -> None:
        self.detail, self.detail_colors = None, None

    def colors_changed(self, colors: UInt8Array) -> bool:
        """True (and ``colors`` remembered) when the detail cloud's colours differ from those sent.

        The detail cloud can be millions of points: it is re-sent only when this says so.
        """
        if self.detail_colors is not None and np.array_equal(colors, self.detail_colors):
            return False
        self.detail_colors = colors
        return True

    def reset(self) -> None:
        """The map changed (a new clustering run): drop both."""
        self.ground, self.detail, self.detail_colors = False, None, None
