"""The ``arborist`` command line. Each command opens the runtime it needs; nothing at import time.

The command modules import the services, the pipeline and the database inside their commands,
so ``arborist --help`` loads only typer (no SQLAlchemy, SciPy, Open3D or PyTorch). Help is
plain text (no rich boxes): flags show no ``<bool>``, choices show as ``<a|b>``. :func:`main`
prints every usage error, and any parameter validation error that escapes a command, as one
``error: ...`` sentence.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from typing import Annotated, Any

import typer

from app import __version__
from app.cli import (
    db_cmd,
    ingest_cmd,
    inventory_cmd,
    jobs_cmd,
    model_cmd,
    pipeline_cmd,
    simulate_cmd,
    storage_cmd,
    task_cmd,
    treemap_cmd,
    user_cmd,
)
from app.cli.common import (
    env_name,
    error_sentence,
    fail,
    open_runtime,
    plain,
    should_sentence,
)
from app.cli.stage_cmd import add_stage_commands
from pipeline.stages import STAGES

app = typer.Typer(
    name="arborist",
    help="Arborist: stereo-camera forest recordings to labeled 3-D training sets and tree maps.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
app.add_typer(db_cmd.app, name="db")
app.add_typer(user_cmd.app, name="user")
app.add_typer(jobs_cmd.app, name="jobs")
app.add_typer(storage_cmd.app, name="storage")
app.add_typer(inventory_cmd.app, name="inventory")
app.add_typer(task_cmd.app, name="task")
BESPOKE_COMMANDS: dict[str, Callable[..., Any]] = {
    "ingest": ingest_cmd.ingest,
    "fuse": pipeline_cmd.fuse,
    "cluster": pipeline_cmd.cluster,
    "labels": pipeline_cmd.labels,
    "sparsify": pipeline_cmd.sparsify,
    "export": pipeline_cmd.export,
    "baseline": pipeline_cmd.baseline,
    "train": model_cmd.train,
    "detect": model_cmd.detect,
    "track": model_cmd.track,
    "evaluate": model_cmd.evaluate,
}
"""The stages' own commands (their services' options); any other declared stage gets a generated one."""

add_stage_commands(
    app,
    STAGES,
    BESPOKE_COMMANDS,
    after={
        "ingest": [("simulate", simulate_cmd.simulate)],
        "cluster": [("review", pipeline_cmd.review)],
        "evaluate": [("treemap", treemap_cmd.treemap)],
    },
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"arborist {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log debug messages.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Show the version.")
    ] = False,
) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not verbose:
        logging.getLogger("alembic").setLevel(logging.WARNING)


@app.command()
def serve(
    host: Annotated[str | None, typer.Option(help="Bind address (ARBORIST_HOST).")] = None,
    port: Annotated[int | None, typer.Option(help="Port (ARBORIST_PORT).")] = None,
    worker: Annotated[
        bool, typer.Option("--worker/--no-worker", help="Run a job worker in the server process.")
    ] = True,
    access_log: Annotated[
        bool,
        typer.Option(
            "--access-log/--no-access-log",
            help="Log every HTTP request (off by default: it costs a tenth of a request's time).",
        ),
    ] = False,
) -> None:
    """Run the web server (dashboard and API), with an in-process job worker by default."""
    import uvicorn

    from app.main import create_app

    runtime = open_runtime()  # check the schema before binding, for a clear message
    settings = runtime.settings
    runtime.close()
    application = create_app(settings, start_worker=worker and settings.worker_in_process)
    bind_host = host or settings.host
    bind_port = port or settings.port
    typer.echo(
        f"Arborist {__version__} on http://{bind_host}:{bind_port}/  (data: {settings.data_dir})"
    )
    # Idle keep-alive connections are kept 30 s (uvicorn's default 5 s races with clients that reuse
    # a connection after a pause: "server disconnected without sending a response").
    uvicorn.run(
        application, host=bind_host, port=bind_port, log_level="info", access_log=access_log,
        timeout_keep_alive=30,
    )  # fmt: skip


@app.command("worker")
def worker_command(
    once: Annotated[bool, typer.Option(help="Run at most one job, then exit.")] = False,
) -> None:
    """Run a standalone job worker; several may share one database."""
    from app.jobs.worker import Worker

    runtime = open_runtime()
    worker = Worker(engine=runtime.engine, settings=runtime.settings)
    typer.echo(f"worker {worker.worker_id} on {runtime.settings.resolved_database_url}")
    try:
        if once:
            job = worker.run_once()
            typer.echo(f"ran job {job.id}" if job else "no job queued")
        else:
            import signal

            signal.signal(signal.SIGTERM, lambda *_: worker.stop())
            worker.run_forever()
    except KeyboardInterrupt:
        worker.stop()
    finally:
        runtime.close()


@app.command()
def demo(
    host: Annotated[str | None, typer.Option(help="Bind address.")] = None,
    port: Annotated[int | None, typer.Option(help="Port.")] = None,
) -> None:
    """Simulate a plot (first run), ingest, fuse and cluster it; serve it with a fresh admin."""
    from app.cli.demo import PortInUse, prepare_demo

    try:
        username, password = prepare_demo(typer.echo, host=host, port=port)
    except PortInUse as exc:
        fail(str(exc))
    typer.echo("")
    typer.echo("  Arborist demo")
    typer.echo(f"  user:     {username}")
    typer.echo(f"  password: {password}   (shown only now)")
    typer.echo("")
    serve(host=host, port=port, worker=True)


def _click_exception() -> type[Exception]:
    """The base class of the usage errors typer raises (typer vendors click since 0.2x)."""
    try:
        from typer._click.exceptions import ClickException
    except ImportError:  # pragma: no cover - typer that still uses the click package
        from click.exceptions import ClickException  # type: ignore[assignment,no-redef,unused-ignore]
    return ClickException


def usage_sentence(exc: Exception) -> str:
    """Click's message of a usage error (``Invalid value for '--ground': ...``), made plain;
    a type error reads ``'--eps-m' should be a valid number, ...``."""
    param = getattr(exc, "param", None)
    message = getattr(exc, "message", None)
    if param is not None and isinstance(message, str):
        names = getattr(param, "opts", None) or [getattr(param, "name", "the value")]
        sentence = should_sentence(f"'{names[0]}'", message)
        if sentence is not None:
            return sentence
    format_message = getattr(exc, "format_message", None)
    text = format_message() if callable(format_message) else str(exc)
    return plain(str(text))


def main(argv: list[str] | None = None) -> None:
    """Run the command line; exit with its status (2 for a usage or parameter error)."""
    usage_error = _click_exception()
    try:
        code = app(args=argv, prog_name="arborist", standalone_mode=False)
    except KeyboardInterrupt:
        sys.exit(130)
    except usage_error as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # `arborist`, `arborist jobs`: the help
            typer.echo(exc.format_message())  # type: ignore[attr-defined]
            sys.exit(int(getattr(exc, "exit_code", 2)))
        typer.secho(f"error: {usage_sentence(exc)}", fg=typer.colors.RED, err=True)
        ctx = getattr(exc, "ctx", None)
        if ctx is not None:
            typer.echo(f"Try '{ctx.command_path} --help' for help.", err=True)
        sys.exit(int(getattr(exc, "exit_code", 2)))
    except typer.Abort:
        typer.echo("Aborted.", err=True)
        sys.exit(1)
    except ValueError as exc:
        if type(exc).__name__ != "ValidationError":
            raise
        settings = getattr(exc, "title", "") == "Settings"  # from the environment
        sentence = error_sentence(exc, env_name if settings else None)
        typer.secho(f"error: {sentence}", fg=typer.colors.RED, err=True)
        sys.exit(2)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":  # pragma: no cover
    main()


__all__ = ["app", "fail", "main", "usage_sentence"]
