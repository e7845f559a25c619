"""A cluster's edit history as short lines for the review panel (from the audit log)."""

from __future__ import annotations

from sqlalchemy.engine import Engine

from app.db.engine import session_scope
from app.services import review, users
from app.services.errors import NotFound

MAX_LINES = 12


def history_lines(engine: Engine, *, cluster_id: int, limit: int = MAX_LINES) -> list[str]:
    """Newest first: ``"2026-12-13 13:02 alice cluster.accept"`` (``undone`` when it was undone)."""
    with session_scope(engine) as session:
        try:
            events = review.cluster_history(session, cluster_id=cluster_id, limit=limit)
        except NotFound:
            return []
        names: dict[int, str] = {}
        lines = []
        for event in events:
            who = "script"
            if event.user_id is not None:
                if event.user_id not in names:
                    try:
                        names[event.user_id] = users.get_user(
                            session, user_id=event.user_id
                        ).username
                    except NotFound:
                        names[event.user_id] = f"user {event.user_id}"
                who = names[event.user_id]
            when = event.created_at.strftime("%Y-%m-%d %H:%M:%S")
            undone = " (undone)" if event.undone_at is not None else ""
            lines.append(f"{when} {who} {event.action}{undone}")
        return lines
