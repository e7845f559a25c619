"""``arborist jobs``: inspect and cancel background jobs."""

from __future__ import annotations

from typing import Annotated

import typer

from app.cli.common import domain_errors, open_runtime, table
from app.cli.options import JobState

app = typer.Typer(help="Background jobs.", no_args_is_help=True)

JOB_HEADERS = ["ID", "KIND", "STATUS", "PROGRESS", "MESSAGE"]


@app.command("list")
def list_jobs(
    status: Annotated[JobState | None, typer.Option(help="Only jobs in this state.")] = None,
    limit: Annotated[int, typer.Option(min=1, help="Most jobs shown.")] = 50,
) -> None:
    """List recent jobs, newest first, as a table."""
    from app.db.engine import session_scope
    from app.models import JobStatus
    from app.services import jobs as job_service

    runtime = open_runtime()
    try:
        with session_scope(runtime.engine) as session:
            wanted = JobStatus(status.value) if status is not None else None
            rows: list[list[object]] = [
                [job.id, job.kind, job.status, f"{job.progress * 100:.1f}%", job.message]
                for job in job_service.list_jobs(session, status=wanted, limit=limit)
            ]
    finally:
        runtime.close()
    if not rows:
        typer.echo("no jobs" if status is None else f"no {status.value} jobs")
        return
    typer.echo(table(JOB_HEADERS, rows, right={0, 3}))


@app.command("cancel")
def cancel(job_id: Annotated[int, typer.Argument(help="Job id (see jobs list).")]) -> None:
    """Cancel a queued job, or ask the worker of a running one to stop."""
    from app.db.engine import session_scope
    from app.services import jobs as job_service

    runtime = open_runtime()
    try:
        with domain_errors(), session_scope(runtime.engine) as session:
            job = job_service.request_cancel(session, job_id=job_id, actor_id=None)
            typer.echo(f"job {job.id}: {job.status} ({job.message})")
    finally:
        runtime.close()
