"""``arborist jobs``: inspect and cancel background jobs."""

from __future__ import annotations

from typing import Annotated

import typer

from app.cli.common import fail, open_runtime
from app.db.engine import session_scope
from app.models import JobStatus
from app.services import jobs as job_service
from app.services.errors import DomainError

app = typer.Typer(help="Background jobs.", no_args_is_help=True)


@app.command("list")
def list_jobs(
    status: Annotated[JobStatus | None, typer.Option(help="Only jobs in this state.")] = None,
    limit: Annotated[int, typer.Option(min=1)] = 50,
) -> None:
    """List recent jobs, newest first."""
    runtime = open_runtime()
    try:
        with session_scope(runtime.engine) as session:
            for job in job_service.list_jobs(session, status=status, limit=limit):
                typer.echo(
                    f"{job.id:>5}  {job.kind:<20} {job.status:<10} {job.progress * 100:5.1f}%  "
                    f"{job.message}"
                )
    finally:
        runtime.close()


@app.command("cancel")
def cancel(job_id: Annotated[int, typer.Argument()]) -> None:
    """Cancel a queued job, or ask the worker of a running one to stop."""
    runtime = open_runtime()
    try:
        with session_scope(runtime.engine) as session:
            job = job_service.request_cancel(session, job_id=job_id, actor_id=None)
            typer.echo(f"job {job.id}: {job.status} ({job.message})")
    except DomainError as exc:
        fail(exc.detail)
    finally:
        runtime.close()
