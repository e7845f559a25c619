"""What the review view shows around the review itself: viser's theme, the legend, the loading state.

* :func:`configure_server` runs once per sequence server, before the map is drawn: no viser logo or
  share button, and the legend as the first (server-wide) GUI element. viser shows its developer
  panel (websocket URL field, Dev Settings, Scene tree) while a client has no GUI at all; with the
  legend sent ahead of the map, a client has GUI from its first message on, so that panel is never
  shown (it stays reachable only behind viser's small "Configuration & diagnostics" icon).
* :class:`LoadingState` is one client's "Loading the map" line and progress bar: shown first, advanced
  as the client's GUI is built, and removed once the client has drawn the map (a tiny render request:
  viser handles a client's messages in order, so its answer comes after the map's points); the
  page's overlay (:mod:`labeler.page`) goes then too.
"""

from __future__ import annotations

import logging
import threading

import viser
from sqlalchemy.engine import Engine

from app.db.engine import session_scope
from app.models import ClusterStatus, Role, TaskStatus
from app.services import review_tasks
from labeler.page import READY_ID, SLOW_ID
from labeler.state import STATUS_COLORS

log = logging.getLogger(__name__)

MEANINGS: dict[ClusterStatus, str] = {
    ClusterStatus.proposed: "a tree found by the clustering, to review (Accept or Delete)",
    ClusterStatus.candidate: "a small cluster not proposed as a tree, not counted; Promote makes it "
    "an accepted tree",
    ClusterStatus.accepted: "reviewed: a tree (goes into the labels)",
    ClusterStatus.deleted: "reviewed: not a tree",
}
ACTIONS_TEXT = (
    "<b>Promote</b>: a candidate becomes an accepted tree. "
    "<b>Restore</b>: an accepted or deleted cluster goes back to what the clustering made of it "
    "(proposed or candidate), to be decided again."
)
LOADING_TITLE = "Loading the map"
RENDER_TIMEOUT_S = 180.0
"""How long the loading state waits for the client's first render (software WebGL is slow)."""


def legend_html() -> str:
    """The colours of the statuses, what each means, and what Promote and Restore do."""
    rows = "".join(
        f'<div style="margin:0.15em 0"><span style="display:inline-block;width:0.8em;height:0.8em;'
        f'margin-right:0.4em;background:rgb{STATUS_COLORS[status]}"></span><b>{status}</b>: '
        f"{MEANINGS[status]}</div>"
        for status in (
            ClusterStatus.proposed,
            ClusterStatus.candidate,
            ClusterStatus.accepted,
            ClusterStatus.deleted,
        )
    )
    return (
        f'<div id="arborist-legend" style="font-size:0.85em;line-height:1.3">{rows}'
        f'<div style="margin-top:0.3em">{ACTIONS_TEXT}</div></div>'
    )


def configure_server(server: viser.ViserServer) -> None:
    """Theme and legend of a new sequence server (call before anything is drawn on it)."""
    server.gui.configure_theme(
        control_width="large", show_logo=False, show_share_button=False, dark_mode=False
    )
    with server.gui.add_folder("Legend", expand_by_default=True):
        server.gui.add_html(legend_html())


class LoadingState:
    """One client's loading line and progress bar (call :meth:`wait_for_map` once the GUI is built)."""

    def __init__(self, client: viser.ClientHandle, *, points: int) -> None:
        self.client = client
        self._text = client.gui.add_markdown(f"**{LOADING_TITLE}…** {points:,} points: connecting")
        self._bar = client.gui.add_progress_bar(10.0, animated=True, color="blue")
        self._points = points
        client.flush()

    def step(self, percent: float, what: str) -> None:
        self._text.content = f"**{LOADING_TITLE}…** {self._points:,} points: {what}"
        self._bar.value = percent  # type: ignore[misc]

    def wait_for_map(self) -> threading.Thread:
        """In a background thread: wait for the client's first render, then remove the loading line."""
        self.step(60.0, "drawing them in your browser")

        def wait() -> None:
            try:
                self.client.get_render(8, 8, timeout=RENDER_TIMEOUT_S)
            except TimeoutError:  # connected, but no frame: say so instead of pretending
                self._text.content = (
                    f"**The map has not finished drawing after {RENDER_TIMEOUT_S:.0f} s**; reload "
                    "the page if the view stays empty (the browser needs WebGL)."
                )
                self._bar.remove()
                self.client.gui.add_html(f'<span id="{SLOW_ID}" hidden></span>')
                return
            except Exception as exc:  # the client left (RuntimeError): nothing to show it
                log.info("review view: no first render from client %s: %s", self.client, exc)
                return
            self._bar.remove()
            self._text.remove()
            self.client.gui.add_html(f'<span id="{READY_ID}" hidden></span>')

        thread = threading.Thread(target=wait, name="review-first-render", daemon=True)
        thread.start()
        return thread


def my_tasks_text(engine: Engine, *, user_id: int, role: Role, sequence_id: int) -> str:
    """The user's open review tasks of this sequence in one markdown line ("" when none)."""
    with session_scope(engine) as session:
        tasks = review_tasks.list_tasks(
            session, actor_id=user_id, actor_role=Role.annotator, status=TaskStatus.open
        )
        shown = [
            review_tasks.task_public(session, task=t) for t in tasks if t.sequence_id == sequence_id
        ]
    if Role(role).at_least(Role.lead) and not shown:
        return ""
    parts = []
    for t in shown:
        due = f", due {t.due_date}" + (" (overdue)" if t.overdue else "") if t.due_date else ""
        scope = "" if t.scope == "sequence" else f" ({t.scope})"
        again = f", review {t.round}" if t.round > 1 else ""
        parts.append(f"task {t.id}{scope}{again}{due}: {t.progress.text}")
    return "**Your task:** " + "; ".join(parts) if parts else ""
