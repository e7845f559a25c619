"""Every registered route but health, login and static assets refuses anonymous callers."""

from __future__ import annotations

import re
from typing import Any

from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from app.main import PUBLIC_PATHS

DOCS = {"/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json"}


def _concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "1", path)


def _walk(routes: list[Any]) -> list[tuple[str, set[str], bool]]:
    """(path, methods, is_api_route) of every route, inside included routers too."""
    found: list[tuple[str, set[str], bool]] = []
    for route in routes:
        inner = getattr(route, "original_router", None)  # FastAPI >= 0.16x wraps included routers
        if inner is not None:
            found.extend(_walk(inner.routes))
        elif hasattr(route, "path"):
            methods = set(getattr(route, "methods", None) or {"GET"})
            found.append((route.path, methods, isinstance(route, APIRoute)))
    return found


def test_walk_sees_every_documented_route(client: TestClient) -> None:
    walked = {path for path, _, api in _walk(client.app.routes) if api}  # type: ignore[attr-defined]
    documented = set(client.get("/openapi.json").json()["paths"])
    assert documented <= walked


def test_every_api_route_needs_a_user(client: TestClient) -> None:
    checked = 0
    for path, methods, api in _walk(client.app.routes):  # type: ignore[attr-defined]
        if not api or path in PUBLIC_PATHS:
            continue
        for method in sorted(methods - {"HEAD", "OPTIONS"}):
            response = client.request(method, _concrete(path), json={})
            assert response.status_code == 401, f"{method} {path} -> {response.status_code}"
            assert response.json()["detail"] == "not authenticated"
            checked += 1
    assert checked >= 15


def test_public_routes_are_only_the_expected_ones(client: TestClient) -> None:
    public = set()
    for path, methods, _ in _walk(client.app.routes):  # type: ignore[attr-defined]
        if path in DOCS or path.startswith("/static"):
            continue
        for method in sorted(methods - {"HEAD", "OPTIONS"}):
            response = client.request(method, _concrete(path), json={})
            if response.status_code != 401:
                public.add(path)
    assert public == {"/api/health", "/api/auth/login", "/", "/login", "/favicon.ico"}


def test_bearer_garbage_and_bad_cookie_are_401(client: TestClient) -> None:
    assert client.get("/api/jobs", headers={"Authorization": "Bearer x"}).status_code == 401
    client.cookies.set("arborist_session", "forged")
    assert client.get("/api/sequences").status_code == 401
