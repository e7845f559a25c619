"""The types between a review session and what shows it: the user, the panel state, the view port."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

from app.models import Role
from labeler.geometry import CameraView
from labeler.state import ClusterInfo
from pipeline.geometry.boxes import Box3D

NoticeKind = Literal["ok", "error", "info"]
NO_SELECTION = "(no cluster selected)"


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
    list_text: str = ""
    """How many clusters the (filtered) list offers."""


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


def info_markdown(panel: PanelState) -> str:
    """The panel's selected-cluster table, merge hint and rectangle count (markdown)."""
    lines: list[str] = []
    if panel.mode == "merge":
        lines.append(f"**Merging into cluster {panel.merge_keep}: pick the other cluster.**\n")
    info = panel.selected
    if info is None:
        lines.append("No cluster selected.")
    else:
        b = info.box
        dbh = "—" if info.diameter_m is None else f"{info.diameter_m * 100:.1f} cm"
        height = "—" if info.height_m is None else f"{info.height_m:.2f} m"
        lines += [
            f"**Cluster {info.id}** ({info.source})",
            "",
            "| | |",
            "|---|---|",
            f"| status | {info.status} |",
            f"| version | {info.version} |",
            f"| points | {info.point_count} |",
            f"| size (dx dy dz) | {b.dx:.2f} {b.dy:.2f} {b.dz:.2f} m |",
            f"| trunk diameter | {dbh} |",
            f"| height | {height} |",
        ]
        if info.note:
            lines.append(f"| note | {info.note} |")
        lines += ["", "**History**", ""]
        lines += [f"- {line}" for line in panel.history] or ["- (no edits yet)"]
    if panel.rect_points:
        lines.append(f"\n{panel.rect_points} points selected.")
    return "\n".join(lines)
