"""The dashboard's HTML pages at pretty URLs, the HTML 404 page, and the offline API docs.

Every page is a static HTML file of ``static/`` whose module script draws it from the API; the
pages behind a login send anonymous visitors to ``/login?next=...``. An unknown path outside
``/api`` and ``/static`` answers ``static/404.html`` (with the navigation) and status 404; API
paths keep their JSON errors. ``/docs`` and ``/redoc`` load Swagger UI and ReDoc from
``static/vendor`` (see its README), never from a CDN.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from urllib.parse import quote

from fastapi import FastAPI, Request
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.deps import OptionalUser
from app.models import User

STATIC_DIR = Path(__file__).resolve().parents[3] / "static"

PAGES: dict[str, str] = {
    "/sequences": "sequences.html",
    "/sequences/{sequence_id:int}": "sequence.html",
    "/jobs": "jobs.html",
    "/jobs/{job_id:int}": "job.html",
    "/datasets": "datasets.html",
    "/users": "users.html",
    "/models": "models.html",
    "/evaluations": "evaluation.html",
    "/evaluations/{evaluation_id:int}": "evaluation.html",
}
"""Pretty URL -> page file. Anonymous visitors are sent to the login page first."""

REDIRECTS: dict[str, str] = {"/exports": "/datasets", "/dashboard": "/"}
"""Guessed names of pages, sent (308) to the page that has that content (after a login)."""

LOGIN_PATHS = frozenset({*PAGES, *REDIRECTS})
"""Every path here that sends anonymous visitors to the login page."""

JSON_PREFIXES = ("/api/", "/static/", "/openapi.json")
"""Paths whose 404 stays a JSON body."""

VENDOR = "/static/vendor"


def _page(name: str) -> FileResponse:
    return FileResponse(STATIC_DIR / name, headers={"Cache-Control": "no-cache"})


def _login_redirect(request: Request) -> RedirectResponse:
    target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
    return RedirectResponse(f"/login?next={quote(target, safe='/')}", status_code=303)


def _page_route(name: str) -> Callable[[Request, User | None], Response]:
    def page(request: Request, user: OptionalUser) -> Response:
        if user is None:
            return _login_redirect(request)
        return _page(name)

    page.__name__ = f"page_{name.removesuffix('.html').replace('-', '_')}"
    return page


def _redirect_route(target: str) -> Callable[[Request, User | None], RedirectResponse]:
    def redirect(request: Request, user: OptionalUser) -> RedirectResponse:
        if user is None:
            return _login_redirect(request)
        return RedirectResponse(target, status_code=308)

    return redirect


async def _not_found(request: Request, exc: Exception) -> Response:
    """HTML 404 (with the navigation) for pages; JSON ``{"detail": ...}`` for API paths."""
    detail = exc.detail if isinstance(exc, StarletteHTTPException) else "Not Found"
    headers = getattr(exc, "headers", None)
    if request.url.path.startswith(JSON_PREFIXES) or request.method not in ("GET", "HEAD"):
        return JSONResponse({"detail": detail}, status_code=404, headers=headers)
    return FileResponse(
        STATIC_DIR / "404.html", status_code=404, headers={"Cache-Control": "no-cache"}
    )


def install_pages(app: FastAPI) -> None:
    """Add the pages, the redirects of guessed names, the HTML 404 and the offline API docs."""
    for path, name in PAGES.items():
        app.add_api_route(
            path, _page_route(name), methods=["GET"], include_in_schema=False, response_model=None
        )
    for path, target in REDIRECTS.items():
        app.add_api_route(
            path, _redirect_route(target), methods=["GET"], include_in_schema=False,
            response_model=None,
        )  # fmt: skip
    app.add_exception_handler(404, _not_found)
    _install_docs(app)


def _install_docs(app: FastAPI) -> None:
    """``/docs`` (Swagger UI), its OAuth2 redirect, and ``/redoc``, from vendored assets."""
    openapi_url = app.openapi_url or "/openapi.json"
    oauth2_redirect = "/docs/oauth2-redirect"

    async def swagger(_request: Request) -> Response:
        return get_swagger_ui_html(
            openapi_url=openapi_url,
            title=f"{app.title} · API docs",
            oauth2_redirect_url=oauth2_redirect,
            swagger_js_url=f"{VENDOR}/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url=f"{VENDOR}/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/static/favicon.svg",
        )

    async def swagger_redirect(_request: Request) -> Response:
        return get_swagger_ui_oauth2_redirect_html()

    async def redoc(_request: Request) -> Response:
        return get_redoc_html(
            openapi_url=openapi_url,
            title=f"{app.title} · API reference",
            redoc_js_url=f"{VENDOR}/redoc/redoc.standalone.js",
            redoc_favicon_url="/static/favicon.svg",
            with_google_fonts=False,
        )

    app.add_route("/docs", swagger, include_in_schema=False)
    app.add_route(oauth2_redirect, swagger_redirect, include_in_schema=False)
    app.add_route("/redoc", redoc, include_in_schema=False)
