"""``arborist task``: review tasks (assign a sequence to an annotator, list, send back)."""

from __future__ import annotations

from datetime import date
from typing import Annotated

import typer

from app.cli.common import cli_session, fail, table

app = typer.Typer(help="Review tasks: who reviews which sequence, by when.", no_args_is_help=True)

TASK_HEADERS = ["ID", "SEQUENCE", "USER", "SCOPE", "STATUS", "ROUND", "LEFT", "DUE", "REVIEWED BY"]


def _due(value: str | None) -> date | None:
    if value is None:
        return None
    try:
        return date.fromisoformat(value)
    except ValueError:
        fail(f"--due: {value!r} is not a date (YYYY-MM-DD)", code=2)


def _region(value: str | None) -> tuple[float, float, float, float] | None:
    if value is None:
        return None
    parts = value.split(",")
    try:
        x0, y0, x1, y1 = (float(p) for p in parts)
    except ValueError:
        fail(f"--region: {value!r} is not X_MIN,Y_MIN,X_MAX,Y_MAX (metres, map frame)", code=2)
    return x0, y0, x1, y1


def _cluster_ids(value: str | None) -> list[int] | None:
    if value is None:
        return None
    try:
        ids = [int(p) for p in value.split(",") if p.strip()]
    except ValueError:
        fail(f"--clusters: {value!r} is not a comma-separated list of cluster ids", code=2)
    if not ids:
        fail("--clusters: give at least one cluster id", code=2)
    return ids


@app.command("assign")
def assign(
    sequence: Annotated[str, typer.Argument(help="Sequence name.")],
    user: Annotated[str, typer.Option("--user", help="The annotator's user name.")],
    due: Annotated[str | None, typer.Option("--due", help="Due date, YYYY-MM-DD.")] = None,
    region: Annotated[
        str | None,
        typer.Option("--region", help="Only clusters in X_MIN,Y_MIN,X_MAX,Y_MAX (metres, map)."),
    ] = None,
    clusters: Annotated[
        str | None, typer.Option("--clusters", help="Only these cluster ids (comma-separated).")
    ] = None,
    note: Annotated[str, typer.Option("--note", help="A note for the annotator.")] = "",
) -> None:
    """Assign the review of a sequence (or a region of it, or some clusters) to a user."""
    from app.models import ReviewTaskCreate, TaskRegion
    from app.services import review_tasks as task_service
    from app.services import sequences as sequence_service

    due_date, box, ids = _due(due), _region(region), _cluster_ids(clusters)
    if box is not None and ids is not None:
        fail("give --region or --clusters, not both", code=2)
    with cli_session() as (_runtime, session):
        seq = sequence_service.get_sequence_by_name(session, name=sequence)
        try:
            data = ReviewTaskCreate(
                sequence_id=seq.id or 0,
                assignee=user,
                due_date=due_date,
                region=None
                if box is None
                else TaskRegion(x_min_m=box[0], y_min_m=box[1], x_max_m=box[2], y_max_m=box[3]),
                cluster_ids=ids,
                note=note,
            )
        except ValueError as exc:
            fail(exc, code=2, flags={"assignee": "--user", "note": "--note"})
        task = task_service.create_task(session, data=data, actor_id=None, actor_role=None)
        shown = task_service.task_public(session, task=task)
    due_text = f", due {shown.due_date}" if shown.due_date else ""
    typer.echo(
        f"task {shown.id}: {shown.assignee} reviews {shown.sequence_name} ({shown.scope}"
        f"{due_text}): {shown.progress.text}"
    )


@app.command("list")
def list_tasks(
    user: Annotated[str | None, typer.Option("--user", help="Only this user's tasks.")] = None,
) -> None:
    """List review tasks (open first, by due date) as a table."""
    from app.services import review_tasks as task_service

    with cli_session() as (_runtime, session):
        tasks = task_service.list_tasks(session, actor_id=None, actor_role=None, username=user)
        shown = [task_service.task_public(session, task=t) for t in tasks]
    if not shown:
        typer.echo("no review tasks" if user is None else f"no review tasks for {user}")
        return
    rows: list[list[object]] = [
        [
            t.id,
            t.sequence_name,
            t.assignee,
            t.scope,
            f"{t.status}{' (overdue)' if t.overdue else ''}",
            t.round,
            f"{t.progress.remaining} of {t.progress.total}",
            t.due_date or "-",
            ", ".join(f"{r.username} ({r.clusters})" for r in t.reviewers) or "-",
        ]
        for t in shown
    ]
    typer.echo(table(TASK_HEADERS, rows, right={0, 5}))


@app.command("reopen")
def reopen(task_id: Annotated[int, typer.Argument(help="Task id (see task list).")]) -> None:
    """Send a task back for a second review: its decided clusters are proposed again."""
    from app.services import review_tasks as task_service

    with cli_session() as (_runtime, session):
        task = task_service.reopen_task(session, task_id=task_id, actor_id=None, actor_role=None)
        shown = task_service.task_public(session, task=task)
    typer.echo(f"task {shown.id} reopened for review round {shown.round}: {shown.progress.text}")
