"""The "Layers" and "Replay" folders of one viser client: model detections and a frame replay.

GUI labels (the browser test uses them): the dropdown "Detection run", the checkbox "Show
detections", the slider "Frame", the buttons "Play" and "Pause", the checkbox "Show replay".

Everything drawn here is client-scoped (each reviewer picks a run and a frame of their own), in
view coordinates (``MapView.frame``), one line-segments primitive per layer:

* ``/layers/detections``: every detection of the chosen run (violet upright cylinders);
* ``/replay/points``: the frame's stored points, thinned to :data:`REPLAY_POINT_BUDGET`;
* ``/replay/detections``: that frame's detections; ``/replay/tracks``: its confirmed tracks,
  coloured by id (when the run was tracked); ``/replay/camera``: the camera's frustum;
  ``/replay/tree_map``: the confirmed tree map (cylinders of the mapped diameters).

Play advances the slider every :data:`PLAY_PERIOD_S` on a thread of this client (from the first
frame when it stands at the last), stopped by "Pause", at the last frame, and when the client
leaves (:meth:`LayerControls.close`).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import viser

from app.services.errors import DomainError
from labeler.layers import (
    CAMERA_COLOR,
    CYLINDER_SIDES,
    CYLINDER_VERTICALS,
    DETECTION_COLOR,
    TREE_MAP_COLOR,
    cylinder_segments,
    frustum_segments,
    segment_colors,
    track_colors,
)
from labeler.replay import (
    DetectionRunOption,
    Replay,
    detection_run_options,
    frame_points,
    load_replay,
    option_run_id,
)
from labeler.scene import SequenceScene
from labeler.state import RunState

log = logging.getLogger(__name__)

NO_RUNS = "(no detection runs)"
DETECTIONS_NODE = "/layers/detections"
REPLAY_NODES = {
    "points": "/replay/points",
    "detections": "/replay/detections",
    "tracks": "/replay/tracks",
    "camera": "/replay/camera",
    "tree_map": "/replay/tree_map",
}
REPLAY_POINT_BUDGET = 20_000
PLAY_PERIOD_S = 0.5
LINE_PX = 2.0
REPLAY_POINT_SIZE_M = 0.03
REPLAY_POINT_COLOR = (90, 90, 90)
SEGMENTS_PER_TRUNK = 2 * CYLINDER_SIDES + CYLINDER_VERTICALS


def layers_legend_html() -> str:
    """Legend entries of the detection and tree-map layers."""
    items = "".join(
        f'<span style="display:inline-block;width:0.8em;height:0.8em;margin:0 0.3em 0 0.8em;'
        f'background:rgb{color}"></span>{name}'
        for name, color in (("model detections", DETECTION_COLOR), ("tree map", TREE_MAP_COLOR))
    )
    return f'<div style="font-size:0.85em">{items}; tracks coloured by id</div>'


def trunk_lines(
    rows: npt.NDArray[np.float64], colors: Any, offset: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]:
    """Cylinders of world trunk rows ``x y z_bottom diameter height ...`` in view coordinates
    (``world - offset``) and their per-vertex colours (one RGB, or one per row)."""
    view = np.array(rows, dtype=np.float64).reshape(len(rows), -1)
    if len(view):
        view[:, 0:3] -= offset
    return cylinder_segments(view), segment_colors(colors, len(view), SEGMENTS_PER_TRUNK)


class LayerControls:
    """The detections layer and the replay of one client (thread-safe: viser's pool calls it)."""

    def __init__(self, client: viser.ClientHandle, scene: SequenceScene) -> None:
        self.client = client
        self.scene = scene
        self.lock = threading.RLock()
        self.replay: Replay | None = None
        self.frame = 0
        self.show_detections = False
        self.show_replay = False
        self._stop = threading.Event()
        self._player: threading.Thread | None = None
        self._closed = False

    # -- building -----------------------------------------------------------------------------------

    def build(self, guard: Callable[[Callable[[Any], Any]], Callable[[Any], None]]) -> None:
        """Add the two folders (``guard`` wraps each handler: errors become notifications)."""
        gui = self.client.gui
        options = detection_run_options(self.scene.engine, sequence_id=self.scene.sequence_id)
        try:
            self.replay = self._load(options[0].run_id if options else None)
        except DomainError as exc:  # e.g. a run with frames that have no pose: the rest still works
            self.replay = self._load(None)
            self.client.add_notification(
                "Detection run not shown", str(exc), color="red", auto_close_seconds=10.0
            )
        labels = run_options(options)
        with gui.add_folder("Layers"):
            gui.add_html(layers_legend_html())
            self._runs = gui.add_dropdown("Detection run", labels, disabled=not options)
            self._runs.on_update(guard(self._on_run))
            self._toggle = gui.add_checkbox("Show detections", False, disabled=not options)
            self._toggle.on_update(guard(self._on_toggle))
            self._layer_status = gui.add_markdown(self._layer_text())
        last = max(self.replay.frame_count - 1, 0)
        with gui.add_folder("Replay"):
            self._slider = gui.add_slider(
                "Frame", min=0, max=max(last, 1), step=1, initial_value=0, disabled=last == 0
            )
            self._slider.on_update(guard(self._on_slider))
            self._replay_box = gui.add_checkbox("Show replay", False)
            self._replay_box.on_update(guard(self._on_replay_box))
            gui.add_button("Play").on_click(guard(lambda _e: self.play()))
            gui.add_button("Pause").on_click(guard(lambda _e: self.pause()))
            self._status = gui.add_markdown(self._status_text())
        self.scene.add_listener(self)

    def _load(self, run_id: int | None) -> Replay:
        return load_replay(
            self.scene.engine,
            self.scene.settings.data_dir,
            sequence_id=self.scene.sequence_id,
            run_id=run_id,
        )

    # -- actions (the GUI handlers call them) ----------------------------------------------------------

    def choose_run(self, run_id: int | None) -> None:
        """Show detection run ``run_id`` (and its track run) from now on."""
        with self.lock:
            self.replay = self._load(run_id)
            self._draw_detections()
            self._draw_replay()

    def set_detections(self, on: bool) -> None:
        with self.lock:
            self.show_detections = bool(on)
            self._draw_detections()

    def set_frame(self, index: int) -> None:
        """Show frame ``index`` (clipped to the sequence); turns the replay on."""
        with self.lock:
            assert self.replay is not None
            self.frame = int(np.clip(index, 0, max(self.replay.frame_count - 1, 0)))
            self.show_replay = True
            if self._replay_box.value is not True:
                self._replay_box.value = True  # type: ignore[misc]  # its callback draws
            else:
                self._draw_replay()

    def set_replay(self, on: bool) -> None:
        with self.lock:
            self.show_replay = bool(on)
            self._draw_replay()

    def play(self) -> None:
        with self.lock:
            if self._closed or (self._player is not None and self._player.is_alive()):
                return
            self._stop.clear()
            self._player = threading.Thread(
                target=self._play, name=f"replay-{self.client.client_id}", daemon=True
            )
            self._player.start()

    def pause(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """The client left: stop playing and taking scene changes."""
        with self.lock:
            self._closed = True
        self._stop.set()
        self.scene.remove_listener(self)

    def scene_changed(self, state: RunState, *, map_changed: bool) -> None:
        """A new clustering run moves the view's origin: redraw the layers in the new frame."""
        if not map_changed:
            return
        with self.lock:
            if self._closed:
                return
            self._draw_detections()
            self._draw_replay()

    # -- GUI events ---------------------------------------------------------------------------------

    def _on_run(self, event: Any) -> None:
        if event.client is not None:
            self.choose_run(option_run_id(str(self._runs.value)))

    def _on_toggle(self, _event: Any) -> None:
        self.set_detections(bool(self._toggle.value))

    def _on_slider(self, _event: Any) -> None:
        if int(self._slider.value) != self.frame or not self.show_replay:
            self.set_frame(int(self._slider.value))

    def _on_replay_box(self, _event: Any) -> None:
        self.set_replay(bool(self._replay_box.value))

    def _play(self) -> None:
        with self.lock:
            restart = self.replay is not None and self.frame >= self.replay.frame_count - 1
        if restart:  # Play at the last frame starts over
            self._slider.value = 0  # type: ignore[misc]
        while not self._stop.wait(PLAY_PERIOD_S):
            with self.lock:
                if self._closed or self.replay is None:
                    return
                if self.frame >= self.replay.frame_count - 1:
                    return
                nxt = self.frame + 1
            try:
                self._slider.value = nxt  # type: ignore[misc]  # its callback shows the frame
            except Exception:
                log.exception("replay: showing frame %s failed", nxt)
                return

    # -- drawing ------------------------------------------------------------------------------------

    def _offset(self) -> npt.NDArray[np.float64]:
        return self.scene.map.frame.offset

    def _lines(self, name: str, rows: npt.NDArray[np.float64], colors: Any) -> None:
        scene = self.client.scene
        if len(rows) == 0:
            scene.remove_by_name(name)
            return
        segments, vertex_colors = trunk_lines(rows, colors, self._offset())
        scene.add_line_segments(
            name, points=segments, colors=vertex_colors, thickness=LINE_PX,
            thickness_units="screen",
        )  # fmt: skip

    def _draw_detections(self) -> None:
        rows = np.zeros((0, 6))
        if self.show_detections and self.replay is not None:
            rows = self.replay.all_detections()
        self._lines(DETECTIONS_NODE, rows, DETECTION_COLOR)
        text = self._layer_text()
        if self._layer_status.content != text:
            self._layer_status.content = text

    def _layer_text(self) -> str:
        r = self.replay
        if r is None or r.run_id is None:
            return "No detection run to show."
        if not self.show_detections:
            return f"Detections of run #{r.run_id} hidden."
        count = len(r.all_detections())
        return f"Showing {count} detections of run #{r.run_id} in {len(r.detections)} frames."

    def _draw_replay(self) -> None:
        scene, replay = self.client.scene, self.replay
        if not self.show_replay or replay is None or replay.frame_count == 0:
            for name in REPLAY_NODES.values():
                scene.remove_by_name(name)
            self._set_status()
            return
        i, offset = self.frame, self._offset()
        pose = replay.poses[i]
        if not np.all(np.isfinite(pose)):
            for name in REPLAY_NODES.values():
                scene.remove_by_name(name)
            self._status.content = f"Frame {i} has no camera pose."
            return
        points = frame_points(
            self.scene.engine, self.scene.settings.data_dir, sequence_id=self.scene.sequence_id,
            index=i, pose=pose, budget=REPLAY_POINT_BUDGET,
        )  # fmt: skip
        with self.client.atomic():
            scene.add_point_cloud(
                REPLAY_NODES["points"], points=(points - offset).astype(np.float32),
                colors=REPLAY_POINT_COLOR, point_size=REPLAY_POINT_SIZE_M, precision="float32",
                point_shading="flat",
            )  # fmt: skip
            self._lines(REPLAY_NODES["detections"], replay.detections.get(i, np.zeros((0, 6))),
                        DETECTION_COLOR)  # fmt: skip
            tracks = replay.tracks.get(i, np.zeros((0, 7)))
            self._lines(REPLAY_NODES["tracks"], tracks[:, 1:], track_colors(tracks[:, 0]))
            self._lines(REPLAY_NODES["tree_map"], replay.tree_map[:, 1:], TREE_MAP_COLOR)
            scene.add_line_segments(
                REPLAY_NODES["camera"],
                points=(frustum_segments(pose) - offset).astype(np.float32),
                colors=CAMERA_COLOR, thickness=LINE_PX, thickness_units="screen",
            )  # fmt: skip
        self._set_status()

    def _status_text(self) -> str:
        r = self.replay
        if r is None:
            return ""
        dets = len(r.detections.get(self.frame, ())) if r.run_id is not None else 0
        tracks = len(r.tracks.get(self.frame, ()))
        tracked = (
            f"track run #{r.track_run_id}: {tracks} tracks, {len(r.tree_map)} mapped trees"
            if r.track_run_id is not None
            else "not tracked"
        )
        run = "no detection run" if r.run_id is None else f"{dets} detections"
        return f"Frame {self.frame} / {max(r.frame_count - 1, 0)} · {run} · {tracked}"

    def _set_status(self) -> None:
        text = self._status_text()
        if self._status.content != text:
            self._status.content = text


def run_options(options: list[DetectionRunOption]) -> list[str]:
    """Dropdown entries of ``options`` (a placeholder when there is none)."""
    return [o.describe() for o in options] or [NO_RUNS]
