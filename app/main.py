"""The app factory. Nothing happens at import time: ``create_app()`` builds, the lifespan starts."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from app import __version__
from app.api.errors import install_error_handlers
from app.api.routes import (
    audit,
    auth,
    clusters,
    datasets,
    evaluations,
    health,
    inventory,
    jobs,
    models,
    review,
    review_proxy,
    sequence_status,
    sequences,
    tasks,
    users,
)
from app.api.routes.pages import LOGIN_PATHS, install_pages
from app.api.routes.review_proxy import LazyReviewHub, ReviewHubPort
from app.api.security import SecurityHeadersMiddleware, document_error_bodies
from app.runtime import Runtime
from app.services.auth import LoginThrottle
from app.services.storage import sweep_orphans
from app.settings import Settings, get_settings

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"

PUBLIC_PATHS = frozenset({"/api/health", "/api/auth/login", "/", "/login", "/favicon.ico"})
"""Routes that answer without a user (besides ``/static`` and the API docs)."""

LOGIN_PAGES = frozenset(
    {"/sequences/{sequence_id}/review", "/sequences/{sequence_id}/review/{path:path}", *LOGIN_PATHS}
)
"""Pages that send anonymous visitors to ``/login?next=...`` (the review view's websocket closes
with 4401)."""


def create_app(settings: Settings | None = None, *, start_worker: bool | None = None) -> FastAPI:
    """Build the FastAPI application.

    Parameters
    ----------
    settings : Settings, optional
        Defaults to the settings from the environment.
    start_worker : bool, optional
        Run a job worker thread inside the server; defaults to ``settings.worker_in_process``.
    """
    resolved = settings or get_settings()
    run_worker = resolved.worker_in_process if start_worker is None else start_worker

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        runtime = Runtime.open(resolved)
        app.state.runtime = runtime
        # Staging folders of ingests and exports that a killed process left behind.
        sweep_orphans(
            sequences_dir=resolved.sequences_dir,
            export_roots=resolved.allowed_export_roots,
            older_than_s=resolved.orphan_grace_s,
        )
        if run_worker:
            runtime.start_worker()
        # The review hub (viser servers of the 3-D review view) is built on first use.
        app.state.review_hub = LazyReviewHub(lambda: _review_hub(runtime))
        try:
            yield
        finally:
            app.state.review_hub.close()
            runtime.close()

    app = FastAPI(
        title="Arborist",
        version=__version__,
        description="Stereo-camera forest recordings to labeled 3-D training sets and tree maps.",
        lifespan=lifespan,
        docs_url=None,  # /docs and /redoc come from install_pages, with vendored assets
        redoc_url=None,
    )
    install_error_handlers(app)
    document_error_bodies(app)
    app.add_middleware(SecurityHeadersMiddleware)
    app.state.login_throttle = LoginThrottle(
        max_per_user=resolved.login_max_failures_per_user,
        max_per_address=resolved.login_max_failures_per_address,
        window_s=resolved.login_window_s,
    )
    for module in (
        health, auth, users, sequence_status, sequences, clusters, review, review_proxy, datasets,
        jobs, audit, models, evaluations, tasks, inventory,
    ):  # fmt: skip
        app.include_router(module.router)
    _mount_dashboard(app)
    install_pages(app)
    return app


def _review_hub(runtime: Runtime) -> ReviewHubPort:
    from labeler.hub import ReviewHub  # imports viser: only when a review view is first opened

    return ReviewHub(engine=runtime.engine, settings=runtime.settings)


def _mount_dashboard(app: FastAPI) -> None:
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    @app.get("/login", include_in_schema=False)
    def login_page() -> FileResponse:
        return FileResponse(STATIC_DIR / "login.html", headers={"Cache-Control": "no-cache"})

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> RedirectResponse:
        return RedirectResponse("/static/favicon.svg")
