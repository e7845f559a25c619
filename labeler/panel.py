"""The review GUI of one viser client, and its client-scoped scene nodes (a :class:`SessionView`).

Button labels are part of the interface (the proxy's keyboard script and the browser tests click them
by label): "Accept", "Delete", "Restore", "Promote", "Next unreviewed", "Previous unreviewed", "Undo",
"Redo", "Fit box", "Merge", "Split", "Draw box", "Add tree from box", "Toggle ground", "Full detail",
"Mark review complete" (which asks first: "Yes, mark complete" / "Cancel"); the dropdown
"Cluster" and its filter ("Show", "Min points", "Min diameter (cm)", "Max diameter (cm)"); the
"Layers" and "Replay" folders (:mod:`labeler.layer_view`); the number inputs "Box x (m)" ...
"Box dz (m)" (world coordinates, metres; shown while a box is being drawn). Hotkeys (viser's
command palette, no modifier): a d r p n b u y f g. Buttons are coloured by what they do: Accept and
Promote green, Delete red, Restore orange. The legend and the loading state: :mod:`labeler.chrome`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import viser

from app.models import Role
from labeler.chrome import LoadingState, my_tasks_text
from labeler.cluster_filter import STATUS_CHOICES
from labeler.drawing import RECT_NODE
from labeler.geometry import CameraView, box_segments
from labeler.layer_view import LayerControls
from labeler.scene import GROUND_NODE, MAP_NODE
from labeler.session import ReviewSession
from labeler.state import DRAW_COLOR, SELECTED_COLOR
from labeler.view import NO_SELECTION, NoticeKind, PanelState, info_markdown, option_id
from pipeline.geometry.boxes import Box3D

log = logging.getLogger(__name__)

SELECTION_NODE = "/selection/box"
DRAW_NODE = "/draw"
POINT_SIZES_M = {MAP_NODE: 0.025, GROUND_NODE: 0.04, RECT_NODE: 0.06}
"""Full detail is finer than the LOD cloud; a rectangle selection is drawn over it, larger."""
SELECTION_LINE_PX = 4.0
HOTKEYS: tuple[tuple[str, str, str], ...] = (
    ("A", "Accept cluster", "accept"),
    ("D", "Delete cluster", "delete"),
    ("R", "Restore cluster", "restore"),
    ("P", "Promote candidate", "promote"),
    ("N", "Next unreviewed cluster", "next_unreviewed"),
    ("B", "Previous unreviewed cluster", "previous_unreviewed"),
    ("U", "Undo my last edit", "undo"),
    ("Y", "Redo", "redo"),
    ("F", "Fit the box", "fit_box"),
    ("G", "Show or hide the ground", "toggle_ground"),
)
BOX_INPUTS = (("Box x (m)", "x"), ("Box y (m)", "y"), ("Box z (m)", "z"),
              ("Box dx (m)", "dx"), ("Box dy (m)", "dy"), ("Box dz (m)", "dz"))  # fmt: skip
_COLORS: dict[str, Literal["green", "red", "blue"]] = {
    "ok": "green",
    "error": "red",
    "info": "blue",
}
ButtonColor = Literal["green", "teal", "red", "orange", "gray", "blue", "cyan", "violet"]
BUTTON_COLORS: dict[str, ButtonColor] = {
    "Accept": "green",
    "Promote": "teal",
    "Delete": "red",
    "Restore": "orange",
    "Undo": "gray",
    "Redo": "gray",
    "Draw box": "cyan",
    "Add tree from box": "green",
    "Add tree from selection": "green",
    "Mark review complete": "violet",
}
"""Accept green, Delete red: what a button does shows before it is read."""
CONFIRM_LABEL = "Yes, mark complete"
CANCEL_LABEL = "Cancel"
FILTER_INPUTS = (("Min points", "min_points", 1), ("Min diameter (cm)", "min_diameter_cm", 0.5),
                 ("Max diameter (cm)", "max_diameter_cm", 0.5))  # fmt: skip


class ViserClientView:
    """Shows a :class:`ReviewSession` in one viser client and forwards its GUI events to it."""

    def __init__(self, client: viser.ClientHandle, *, title: str) -> None:
        self.client = client
        self.title = title
        self.session: ReviewSession | None = None
        self.layers: LayerControls | None = None
        self._gizmo: viser.TransformControlsHandle | None = None
        self._box_inputs: dict[str, viser.GuiNumberHandle[float]] = {}
        # What each Box input last showed (typed by the user or written by a render): a render writes
        # only the values that differ, so it never reverts a user's change still in flight.
        self._box_known: dict[str, float] = {}

    # -- building -----------------------------------------------------------------------------------

    def bind(self, session: ReviewSession) -> None:
        """Build the GUI for ``session`` and register scene events."""
        self.session = session
        gui = self.client.gui
        loading = LoadingState(self.client, points=len(session.scene.map.lod))
        actor = session.actor
        read_only = "" if Role(actor.role).at_least(Role.annotator) else " — read only"
        gui.add_markdown(f"**{self.title}** · {actor.username} ({actor.role}){read_only}")
        tasks = my_tasks_text(
            session.scene.engine,
            user_id=actor.user_id,
            role=actor.role,
            sequence_id=session.scene.sequence_id,
        )
        if tasks:
            gui.add_markdown(tasks)
        self._progress = gui.add_markdown("")
        self._dropdown = gui.add_dropdown("Cluster", [NO_SELECTION])
        self._dropdown.on_update(self._guard(self._on_dropdown))
        self._list_text = gui.add_markdown("")
        self._build_filter(session)
        loading.step(30.0, "building the panel")
        with gui.add_folder("Review"):
            for label, method in (
                ("Accept", session.accept), ("Delete", session.delete),
                ("Restore", session.restore), ("Promote", session.promote),
            ):  # fmt: skip
                self._button(label, method)
            self._button("Next unreviewed", session.next_unreviewed, edits=False)
            self._button("Previous unreviewed", session.previous_unreviewed, edits=False)
            self._button("Undo", session.undo)
            self._button("Redo", session.redo)
        with gui.add_folder("Edit"):
            self._button("Fit box", session.fit_box)
            self._button("Merge", session.merge)
            self._button("Split", session.split)
            parts = gui.add_number("Split parts", 2, min=2, max=8, step=1)

            def parts_changed(event: Any) -> None:
                if event.client is not None:
                    session.set_split_parts(int(parts.value))

            parts.on_update(self._guard(parts_changed))
        with gui.add_folder("Draw"):
            self._button("Draw box", session.start_draw)
            self._draw_hint = gui.add_markdown("Draw box places a box to edit here (metres).")
            for label, key in BOX_INPUTS:
                handle = gui.add_number(label, 0.0, step=0.001, visible=False)
                handle.on_update(self._guard(self._box_input(key, handle)))
                self._box_inputs[key] = handle
            self._button("Add tree from box", session.add_tree_from_box)
            gui.add_markdown("Shift-drag in the view to select free points:")
            self._button("Add tree from selection", session.add_tree_from_selection)
        with gui.add_folder("View"):
            self._button("Toggle ground", session.toggle_ground, edits=False)
            self._button("Full detail", session.full_detail, edits=False)
        self.layers = LayerControls(self.client, session.scene)
        self.layers.build(self._guard)
        self._info = gui.add_markdown("")
        self._button("Mark review complete", self._confirm_complete)
        for key, label, name in HOTKEYS:
            command = gui.add_command(label, hotkey=key)  # type: ignore[arg-type]
            command.on_trigger(self._guard(_call(getattr(session, name))))
        self.client.scene.on_click()(self._guard(self._on_click))
        self.client.scene.on_rect_select(modifier="shift")(self._guard(self._on_rect))
        session.render()
        loading.wait_for_map()

    def _build_filter(self, session: ReviewSession) -> None:
        """The "Find clusters" folder: which clusters the "Cluster" list offers."""
        gui = self.client.gui
        with gui.add_folder("Find clusters", expand_by_default=False):
            show = gui.add_dropdown("Show", list(STATUS_CHOICES), initial_value=STATUS_CHOICES[0])

            def status_changed(event: Any) -> None:
                if event.client is not None:
                    session.set_filter(status=str(show.value))

            show.on_update(self._guard(status_changed))
            for label, key, step in FILTER_INPUTS:
                handle = gui.add_number(label, 0, min=0, step=step, hint="0: no limit")
                handle.on_update(self._guard(self._filter_input(session, key, handle)))

    def _filter_input(
        self, session: ReviewSession, key: str, handle: viser.GuiNumberHandle[Any]
    ) -> Callable[[Any], None]:
        def changed(event: Any) -> None:
            if event.client is not None:
                value = handle.value
                session.set_filter(**{key: int(value) if key == "min_points" else float(value)})

        return changed

    def _confirm_complete(self) -> None:
        """Ask before marking the review complete (it ends the review of the sequence)."""
        session = self.session
        assert session is not None
        gui = self.client.gui
        with gui.add_modal("Mark the review complete?") as modal:
            gui.add_markdown(
                f"{session.panel().progress_text}.\n\nLabels and exports treat a complete review "
                "as final; a lead can send it back for a second review."
            )
            yes = gui.add_button(CONFIRM_LABEL, color="violet")
            no = gui.add_button(CANCEL_LABEL, color="gray")

        def confirm(_event: Any) -> None:
            modal.close()
            session.mark_review_complete()

        yes.on_click(self._guard(confirm))
        no.on_click(self._guard(lambda _event: modal.close()))

    def close(self) -> None:
        """The client left: stop its replay."""
        if self.layers is not None:
            self.layers.close()

    def _button(self, label: str, action: Callable[[], Any], *, edits: bool = True) -> None:
        """A button; editing ones are disabled for users below the annotator role."""
        assert self.session is not None
        read_only = not Role(self.session.actor.role).at_least(Role.annotator)
        button = self.client.gui.add_button(
            label, disabled=edits and read_only, color=BUTTON_COLORS.get(label)
        )
        button.on_click(self._guard(_call(action)))

    def _guard(self, fn: Callable[[Any], Any]) -> Callable[[Any], None]:
        def run(event: Any) -> None:
            try:
                fn(event)
            except Exception as exc:  # an unexpected failure: tell the user, keep the session
                log.exception("review view: handler failed")
                self.notify("Error", f"{type(exc).__name__}: {exc}", kind="error")

        return run

    # -- GUI events ---------------------------------------------------------------------------------

    def _on_dropdown(self, event: Any) -> None:
        if event.client is None or self.session is None:
            return
        cid = option_id(str(self._dropdown.value))
        if cid != self.session.selected:
            self.session.select(cid, fly=cid is not None)

    def _box_input(self, key: str, handle: viser.GuiNumberHandle[float]) -> Callable[[Any], None]:
        def changed(event: Any) -> None:
            if event.client is None or self.session is None:
                return
            value = float(handle.value)
            self._box_known[key] = round(value, 4)
            self.session.set_draw_box(**{key: value})

        return changed

    def _on_click(self, event: viser.SceneClickEvent) -> None:
        if self.session is not None:
            self.session.click(event.ray_origin, event.ray_direction)

    def _on_rect(self, event: viser.SceneRectSelectEvent) -> None:
        camera = self.camera()
        if self.session is not None and camera is not None:
            self.session.select_rectangle(camera, event.screen_min, event.screen_max)

    def _on_gizmo(self, event: viser.TransformControlsEvent) -> None:
        if self.session is not None and self._gizmo is not None and event.phase == "end":
            self.session.move_draw_box(np.asarray(self._gizmo.position, dtype=np.float64))

    # -- SessionView ---------------------------------------------------------------------------------

    def notify(self, title: str, body: str, *, kind: NoticeKind) -> None:
        self.client.add_notification(
            title, body, color=_COLORS[kind], auto_close_seconds=10.0 if kind == "error" else 4.0
        )

    def render(self, panel: PanelState) -> None:
        """Update the GUI; only what changed is sent (the cluster list can be long)."""
        progress = f"**Progress:** {panel.progress_text}" + (
            " — review complete" if panel.review_complete else ""
        )
        if self._progress.content != progress:
            self._progress.content = progress
        options = tuple(panel.options)
        if tuple(self._dropdown.options) != options:
            self._dropdown.options = options
        selected = panel.selected.describe() if panel.selected else NO_SELECTION
        if selected in options and self._dropdown.value != selected:
            self._dropdown.value = selected  # type: ignore[misc]
        if self._list_text.content != panel.list_text:
            self._list_text.content = panel.list_text
        info = info_markdown(panel)
        if self._info.content != info:
            self._info.content = info
        drawing = panel.draw_box is not None
        if self._draw_hint.visible == drawing:
            self._draw_hint.visible = not drawing
            for handle in self._box_inputs.values():
                handle.visible = drawing
        if panel.draw_box is not None:
            box = panel.draw_box
            for key, value in zip(
                ("x", "y", "z", "dx", "dy", "dz"),
                (box.x, box.y, box.z, box.dx, box.dy, box.dz),
                strict=True,
            ):
                shown = round(float(value), 4)
                if self._box_known.get(key) != shown:
                    self._box_known[key] = shown
                    self._box_inputs[key].value = shown  # type: ignore[misc]

    def show_selection(self, box_view: Box3D | None) -> None:
        if box_view is None:
            self.client.scene.remove_by_name(SELECTION_NODE)
            return
        self.client.scene.add_line_segments(
            SELECTION_NODE,
            points=box_segments(box_view.as_array()),
            colors=SELECTED_COLOR,
            thickness=SELECTION_LINE_PX,
            thickness_units="screen",
        )

    def show_draw_box(self, box_view: Box3D | None) -> None:
        scene = self.client.scene
        if box_view is None:
            scene.remove_by_name(DRAW_NODE)
            self._gizmo = None
            return
        if self._gizmo is None:
            self._gizmo = scene.add_transform_controls(
                DRAW_NODE, scale=1.5, disable_rotations=True, depth_test=False
            )
            self._gizmo.on_update(self._guard(self._on_gizmo))
        self._gizmo.position = (box_view.x, box_view.y, box_view.z)
        scene.add_box(
            f"{DRAW_NODE}/box",
            color=DRAW_COLOR,
            dimensions=(box_view.dx, box_view.dy, box_view.dz),
            opacity=0.35,
        )

    def show_cloud(
        self, name: str, points: npt.NDArray[np.float32] | None, colors: Any = None
    ) -> None:
        if points is None:
            self.client.scene.remove_by_name(name)
            return
        self.client.scene.add_point_cloud(
            name,
            points=np.ascontiguousarray(points, dtype=np.float32),
            colors=colors if colors is not None else (200, 200, 200),
            point_size=POINT_SIZES_M.get(name, 0.04),
            precision="float32",
            point_shading="flat",
        )

    def fly_to(self, target_view: npt.NDArray[np.float64], distance_m: float) -> None:
        camera = self.client.camera
        target = np.asarray(target_view, dtype=np.float64)
        try:
            direction = np.asarray(camera.position) - np.asarray(camera.look_at)
        except AssertionError:  # no camera message yet
            direction = np.array([-1.0, -1.0, 0.8])
        norm = np.linalg.norm(direction)
        direction = direction / norm if norm > 1e-9 else np.array([-0.62, -0.62, 0.48])
        with self.client.atomic():  # position first: viser moves look_at along with it
            camera.position = target + direction * distance_m
            camera.look_at = target

    def camera(self) -> CameraView | None:
        camera = self.client.camera
        try:
            return CameraView(
                wxyz=tuple(float(v) for v in camera.wxyz),  # type: ignore[arg-type]
                position=tuple(float(v) for v in camera.position),  # type: ignore[arg-type]
                fov_y=float(camera.fov),
                aspect=float(camera.aspect),
                look_at=tuple(float(v) for v in camera.look_at),  # type: ignore[arg-type]
            )
        except AssertionError:  # the client has not reported its camera yet
            return None


def _call(action: Callable[[], Any]) -> Callable[[Any], None]:
    def run(_event: Any) -> None:
        action()

    return run
