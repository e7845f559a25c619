"""Every registered route but health, login and static assets refuses anonymous callers."""

from __future__ import annotations

import re
from typing import Any

import pytest
from fastapi.routing import APIRoute, APIWebSocketRoute
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.main import LOGIN_PAGES, PUBLIC_PATHS

DOCS = {"/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json"}


def _concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "1", path)


def _walk(routes: list[Any]) -> list[tuple[str, set[str], bool]]:
    """(path, methods, is_api_route) of every HTTP route, inside included routers too."""
    found: list[tuple[str, set[str], bool]] = []
    for route in routes:
        inner = getattr(route, "original_router", None)  # FastAPI >= 0.16x wraps included routers
        if inner is not None:
            found.extend(_walk(inner.routes))
        elif isinstance(route, APIWebSocketRoute):
            continue  # see test_every_websocket_needs_a_user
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
        if not api or path in PUBLIC_PATHS or path in LOGIN_PAGES:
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
        if path in DOCS or path.startswith("/static") or path in LOGIN_PAGES:
            continue
        for method in sorted(methods - {"HEAD", "OPTIONS"}):
            response = client.request(method, _concrete(path), json={})
            if response.status_code != 401:
                public.add(path)
    assert public == {"/api/health", "/api/auth/login", "/", "/login", "/favicon.ico"}


def test_pages_send_anonymous_visitors_to_login(client: TestClient) -> None:
    walked = {path for path, _, _ in _walk(client.app.routes)}  # type: ignore[attr-defined]
    assert walked >= LOGIN_PAGES
    for path in sorted(LOGIN_PAGES):
        concrete = _concrete(path)
        response = client.get(concrete, follow_redirects=False)
        assert response.status_code == 303, f"GET {path} -> {response.status_code}"
        assert response.headers["location"] == f"/login?next={concrete}"


def _websockets(routes: list[Any]) -> list[str]:
    found: list[str] = []
    for route in routes:
        inner = getattr(route, "original_router", None)
        if inner is not None:
            found.extend(_websockets(inner.routes))
        elif isinstance(route, APIWebSocketRoute):
            found.append(route.path)
    return found


def test_every_websocket_needs_a_user(client: TestClient) -> None:
    paths = _websockets(client.app.routes)  # type: ignore[attr-defined]
    assert paths == ["/sequences/{sequence_id}/review"]
    for path in paths:
        with (
            pytest.raises(WebSocketDisconnect) as refused,
            client.websocket_connect(_concrete(path), subprotocols=["viser-v1"]) as ws,
        ):
            ws.receive_bytes()
        assert refused.value.code == 4401, path


def test_bearer_garbage_and_bad_cookie_are_401(client: TestClient) -> None:
    assert client.get("/api/jobs", headers={"Authorization": "Bearer x"}).status_code == 401
    client.cookies.set("arborist_session", "forged")
    assert client.get("/api/sequences").status_code == 401
