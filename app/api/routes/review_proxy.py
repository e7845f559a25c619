"""The 3-D review view: viser's page and websocket, proxied behind the app's login.

Each clustered sequence has its own viser server on 127.0.0.1 (started by the review hub,
``labeler.hub``). The browser never talks to it directly: ``GET /sequences/{id}/review`` serves
viser's page (with the keyboard script injected) for a signed-in user and sends anyone else to the
login page; the websocket the viser client opens on the same path (viser derives it from
``window.location``) is relayed to ``ws://127.0.0.1:{port}`` with a single-use ticket for the
signed-in user in the ``X-Arborist-Ticket`` header, and viser's ``viser-v<version>`` subprotocol.
The hub resolves the ticket to the user, whose role decides whether the view may edit.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Callable
from typing import Annotated, Protocol
from urllib.parse import quote, urlsplit

import httpx
import websockets
from fastapi import APIRouter, Depends, WebSocket
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from starlette.exceptions import HTTPException
from starlette.requests import HTTPConnection
from starlette.websockets import WebSocketDisconnect, WebSocketState
from websockets.asyncio.client import ClientConnection
from websockets.typing import Subprotocol

from app.api.deps import OptionalUser, connection_user
from app.api.params import IdPath
from app.services.errors import Conflict, DomainError, NotFound, PermissionDenied
from labeler.page import REVIEW_PAGE_HEAD  # plain strings: loading overlay, no dev panel
from labeler.tickets import TICKET_HEADER  # the hub's ticket header: one definition, light

log = logging.getLogger(__name__)

router = APIRouter(tags=["review view"])

SUBPROTOCOL_PREFIX = "viser-v"
KEYS_SCRIPT = REVIEW_PAGE_HEAD + '<script src="/static/js/review-keys.js" defer></script>'
UPSTREAM_TIMEOUT_S = 30.0

CLOSE_NOT_AUTHENTICATED = 4401
CLOSE_FORBIDDEN = 4403
CLOSE_NOT_FOUND = 4404
CLOSE_CONFLICT = 4409
CLOSE_POLICY = 1008  # a handshake from another origin
CLOSE_UPSTREAM_DOWN = 1011
_UNSENDABLE = {1005, 1006, 1015}  # reserved codes: reported, never sent


class ReviewHubPort(Protocol):
    """What the proxy needs of ``labeler.hub.ReviewHub``."""

    def ensure(self, sequence_id: int) -> int: ...

    def issue_ticket(self, sequence_id: int, *, user_id: int) -> str: ...

    def close(self) -> None: ...


class LazyReviewHub:
    """Builds the hub on first use (importing viser is slow), closes it with the app."""

    def __init__(self, factory: Callable[[], ReviewHubPort]) -> None:
        self._factory = factory
        self._hub: ReviewHubPort | None = None
        self._lock = threading.Lock()
        self._closed = False

    def get(self) -> ReviewHubPort:
        with self._lock:
            if self._closed:
                raise RuntimeError("the review hub is closed")
            if self._hub is None:
                self._hub = self._factory()
            return self._hub

    def close(self) -> None:
        with self._lock:
            hub, self._hub, self._closed = self._hub, None, True
        if hub is not None:
            hub.close()


def get_review_hub(conn: HTTPConnection) -> LazyReviewHub:
    hub: LazyReviewHub | None = getattr(conn.app.state, "review_hub", None)
    if hub is None:
        raise HTTPException(503, "the review viewer is not available on this server")
    return hub


ReviewHubDep = Annotated[LazyReviewHub, Depends(get_review_hub)]


def _review_path(sequence_id: int) -> str:
    return f"/sequences/{sequence_id}/review"


def _login_redirect(conn: HTTPConnection) -> RedirectResponse:
    target = conn.url.path + (f"?{conn.url.query}" if conn.url.query else "")
    return RedirectResponse(f"/login?next={quote(target, safe='/')}", status_code=303)


async def _port(hub: LazyReviewHub, sequence_id: int) -> int:
    """The port of the sequence's viser server (the hub starts it, off the event loop)."""

    def ensure() -> int:
        return hub.get().ensure(sequence_id)

    return await run_in_threadpool(ensure)


def _inject_keys(html: str, sequence_id: int) -> str:
    title = f"<title>Review · sequence {sequence_id} · Arborist</title>"
    html = html.replace("<title>Viser</title>", title, 1)
    marker = html.find("</head>")
    if marker < 0:
        return KEYS_SCRIPT + html
    return html[:marker] + KEYS_SCRIPT + html[marker:]


async def _fetch_upstream(port: int, path: str, query: str) -> httpx.Response:
    url = f"http://127.0.0.1:{port}/{path}" + (f"?{query}" if query else "")
    async with httpx.AsyncClient(timeout=UPSTREAM_TIMEOUT_S) as client:
        try:
            return await client.get(url)
        except httpx.HTTPError as exc:
            raise HTTPException(502, f"the review viewer did not answer ({exc})") from exc


@router.get("/sequences/{sequence_id}/review", include_in_schema=False, response_model=None)
async def review_page(
    sequence_id: IdPath, conn: HTTPConnection, user: OptionalUser, hub: ReviewHubDep
) -> Response:
    """viser's page for the sequence; anonymous visitors go to the login page first."""
    if user is None:
        return _login_redirect(conn)
    port = await _port(hub, sequence_id)
    upstream = await _fetch_upstream(port, "", "")
    if upstream.status_code != 200:
        raise HTTPException(502, f"the review viewer answered {upstream.status_code}")
    return HTMLResponse(
        _inject_keys(upstream.text, sequence_id),
        headers={"Cache-Control": "no-store", "X-Frame-Options": "DENY"},
    )


@router.get(
    "/sequences/{sequence_id}/review/{path:path}", include_in_schema=False, response_model=None
)
async def review_asset(
    sequence_id: IdPath, path: str, conn: HTTPConnection, user: OptionalUser, hub: ReviewHubDep
) -> Response:
    """Any other file viser serves, under the review path (the page itself at ``.../review/``)."""
    if user is None:
        return _login_redirect(conn)
    if path in ("", "index.html"):
        return RedirectResponse(_review_path(sequence_id), status_code=307)
    port = await _port(hub, sequence_id)
    upstream = await _fetch_upstream(port, path, conn.url.query)
    headers = {"Cache-Control": "no-cache"}
    content_type = upstream.headers.get("content-type")
    if content_type:
        headers["Content-Type"] = content_type
    return Response(upstream.content, status_code=upstream.status_code, headers=headers)


def _same_origin(websocket: WebSocket) -> bool:
    """Browsers send Origin on websocket handshakes; another site's page must not ride the cookie."""
    origin = websocket.headers.get("origin")
    if origin is None:
        return True  # not a browser (tests, scripts): the session still has to be valid
    return urlsplit(origin).netloc == websocket.headers.get("host", "")


def _close_code_for(exc: DomainError) -> int:
    if isinstance(exc, NotFound):
        return CLOSE_NOT_FOUND
    if isinstance(exc, PermissionDenied):
        return CLOSE_FORBIDDEN
    if isinstance(exc, Conflict):
        return CLOSE_CONFLICT
    return CLOSE_UPSTREAM_DOWN


async def _refuse(websocket: WebSocket, subprotocol: str | None, code: int, reason: str) -> None:
    """Accept (echoing the subprotocol, which browsers require) and close with a readable code."""
    await websocket.accept(subprotocol=subprotocol)
    await websocket.close(code=code, reason=reason[:120])


@router.websocket("/sequences/{sequence_id}/review")
async def review_socket(websocket: WebSocket, sequence_id: IdPath, hub: ReviewHubDep) -> None:
    """Relay the viser client's websocket to the sequence's viser server, for a signed-in user."""
    offered = websocket.scope.get("subprotocols") or []
    viser_protocols = [p for p in offered if p.startswith(SUBPROTOCOL_PREFIX)]
    subprotocol = viser_protocols[0] if viser_protocols else None
    if not _same_origin(websocket):
        await _refuse(websocket, subprotocol, CLOSE_POLICY, "cross-origin websocket refused")
        return
    user = await run_in_threadpool(connection_user, websocket)
    if user is None or user.id is None:
        await _refuse(websocket, subprotocol, CLOSE_NOT_AUTHENTICATED, "not authenticated")
        return
    user_id = user.id

    def ticket_for_port() -> tuple[int, str]:
        review_hub = hub.get()
        port = review_hub.ensure(sequence_id)
        return port, review_hub.issue_ticket(sequence_id, user_id=user_id)

    try:
        port, ticket = await run_in_threadpool(ticket_for_port)
    except DomainError as exc:
        await _refuse(websocket, subprotocol, _close_code_for(exc), exc.detail)
        return
    except Exception:
        log.exception("review viewer of sequence %s could not be started", sequence_id)
        await _refuse(websocket, subprotocol, CLOSE_UPSTREAM_DOWN, "review viewer failed to start")
        return
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=[Subprotocol(p) for p in viser_protocols] or None,
            additional_headers={TICKET_HEADER: ticket},
            max_size=None,  # whole point clouds come in one message
            compression=None,
            open_timeout=UPSTREAM_TIMEOUT_S,
            # A loopback hop that lives as long as the browser's socket (which uvicorn keeps alive
            # with pings): no keepalive of its own to time out while viser's loop is busy.
            ping_interval=None,
        )
    except (OSError, TimeoutError, websockets.InvalidHandshake) as exc:
        log.warning("review viewer of sequence %s unreachable: %s", sequence_id, exc)
        await _refuse(websocket, subprotocol, CLOSE_UPSTREAM_DOWN, "review viewer unreachable")
        return
    async with upstream:
        await websocket.accept(subprotocol=upstream.subprotocol)
        await _relay(websocket, upstream)


async def _client_to_upstream(websocket: WebSocket, upstream: ClientConnection) -> None:
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return
        data = message.get("bytes")
        if data is not None:
            await upstream.send(data)
        elif message.get("text") is not None:
            await upstream.send(message["text"])


async def _upstream_to_client(websocket: WebSocket, upstream: ClientConnection) -> None:
    async for data in upstream:
        if isinstance(data, bytes):
            await websocket.send_bytes(data)
        else:
            await websocket.send_text(data)


async def _relay(websocket: WebSocket, upstream: ClientConnection) -> None:
    """Pump both ways until either side closes; then close the other side and end both tasks."""
    tasks = [
        asyncio.create_task(_client_to_upstream(websocket, upstream)),
        asyncio.create_task(_upstream_to_client(websocket, upstream)),
    ]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        results = await asyncio.gather(*tasks, return_exceptions=True)
    for result in results:
        if isinstance(result, Exception) and not isinstance(
            result, (WebSocketDisconnect, websockets.ConnectionClosed, asyncio.CancelledError)
        ):
            log.warning("review websocket relay ended with %r", result)
    if websocket.client_state == WebSocketState.CONNECTED:
        code = upstream.close_code
        if code is None or code in _UNSENDABLE:
            code = CLOSE_UPSTREAM_DOWN if code is not None else 1000
        with contextlib.suppress(RuntimeError):  # the client went away at the same moment
            await websocket.close(code=code, reason=(upstream.close_reason or "")[:120])
    await upstream.close()
