"""The review view's authenticated reverse proxy (app/api/routes/review_proxy.py).

The upstream is a stub websocket + HTTP server (recording the handshake) or a real ``viser.ViserServer``,
behind a stand-in hub with the ``labeler.hub.ReviewHub`` interface; the last test goes through the
app's own hub (``labeler.hub``) to a tiny hand-made cluster run.
"""

from __future__ import annotations

import asyncio
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any

import msgspec
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from app.api.routes.review_proxy import TICKET_HEADER, LazyReviewHub
from app.db.engine import session_scope
from app.models import Role, User
from app.services.errors import Conflict, NotFound
from tests.conftest import PASSWORD

PROTOCOL = "viser-v1.1.1"
STUB_PAGE = "<!doctype html><html><head><title>Viser</title></head><body>stub viewer</body></html>"


@dataclass
class StubUpstream:
    """A websocket server on 127.0.0.1 that records handshakes and echoes with a prefix."""

    port: int = 0
    handshakes: list[dict[str, Any]] = field(default_factory=list)
    received: list[bytes | str] = field(default_factory=list)
    disconnected: threading.Event = field(default_factory=threading.Event)
    close_after: int | None = None  # close (code 4000) after this many messages
    _loop: asyncio.AbstractEventLoop | None = None
    _stop: asyncio.Event | None = None
    _thread: threading.Thread | None = None

    def _http(self, _conn: ServerConnection, request: Request) -> Response | None:
        if request.headers.get("Upgrade", "").lower() == "websocket":
            return None
        if request.path in ("/", "/index.html"):
            body, kind = STUB_PAGE.encode(), "text/html; charset=utf-8"
        elif request.path == "/asset.js":
            body, kind = b"console.log('asset');", "application/javascript"
        else:
            return Response(HTTPStatus.NOT_FOUND, "NOT FOUND", Headers(), b"nope")
        headers = Headers({"Content-Type": kind, "Content-Length": str(len(body))})
        return Response(HTTPStatus.OK, "OK", headers, body)

    async def _handler(self, conn: ServerConnection) -> None:
        assert conn.request is not None
        self.handshakes.append(
            {"headers": dict(conn.request.headers.raw_items()), "subprotocol": conn.subprotocol}
        )
        await conn.send(b"\x00hello-binary")
        try:
            async for message in conn:
                self.received.append(message)
                await conn.send(
                    b"echo:" + message if isinstance(message, bytes) else f"echo:{message}"
                )
                if self.close_after is not None and len(self.received) >= self.close_after:
                    await conn.close(4000, "stub done")
        finally:
            self.disconnected.set()

    def start(self) -> None:
        ready = threading.Event()

        async def main() -> None:
            self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
            async with serve(
                self._handler,
                "127.0.0.1",
                0,
                process_request=self._http,
                select_subprotocol=lambda _conn, offered: next(
                    (p for p in offered if p.startswith("viser-v")), None
                ),
            ) as server:
                self.port = next(iter(server.sockets)).getsockname()[1]
                ready.set()
                await self._stop.wait()

        self._thread = threading.Thread(target=lambda: asyncio.run(main()), daemon=True)
        self._thread.start()
        assert ready.wait(10)

    def stop(self) -> None:
        if self._thread is None:
            return
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)
        assert not self._thread.is_alive()
        self._thread = None


class FakeHub:
    def __init__(self, port: int) -> None:
        self.port = port
        self.tickets: list[tuple[int, int, str]] = []
        self.closed = False

    def ensure(self, sequence_id: int) -> int:
        if sequence_id == 404:
            raise NotFound("sequence 404 not found")
        if sequence_id == 409:
            raise Conflict("sequence 409 has not been clustered yet")
        if sequence_id == 500:
            raise RuntimeError("boom")
        return self.port

    def issue_ticket(self, sequence_id: int, *, user_id: int) -> str:
        ticket = f"ticket-{sequence_id}-{user_id}-{len(self.tickets)}"
        self.tickets.append((sequence_id, user_id, ticket))
        return ticket

    def close(self) -> None:
        self.closed = True


@pytest.fixture
def upstream() -> Iterator[StubUpstream]:
    stub = StubUpstream()
    stub.start()
    yield stub
    stub.stop()


@pytest.fixture
def hub(client: TestClient, upstream: StubUpstream) -> FakeHub:
    fake = FakeHub(upstream.port)
    client.app.state.review_hub = LazyReviewHub(lambda: fake)  # type: ignore[attr-defined]
    return fake


def login(client: TestClient, username: str) -> dict[str, str]:
    response = client.post("/api/auth/login", json={"username": username, "password": PASSWORD})
    assert response.status_code == 200, response.text
    return {"Authorization": f"Bearer {response.json()['token']}"}


def test_anonymous_page_redirects_to_login(client: TestClient, hub: FakeHub) -> None:
    for path in ("/sequences/3/review", "/sequences/3/review/asset.js"):
        response = client.get(path, follow_redirects=False)
        assert response.status_code == 303
        assert response.headers["location"] == f"/login?next={path}"
    client.cookies.set("arborist_session", "forged")
    response = client.get("/sequences/3/review", follow_redirects=False)
    assert response.headers["location"] == "/login?next=/sequences/3/review"
    assert hub.tickets == []


def test_anonymous_websocket_is_refused(
    client: TestClient, hub: FakeHub, upstream: StubUpstream
) -> None:
    for headers in ({}, {"Authorization": "Bearer forged"}):
        with (
            pytest.raises(WebSocketDisconnect) as refused,
            client.websocket_connect(
                "/sequences/3/review", subprotocols=[PROTOCOL], headers=headers
            ) as ws,
        ):
            ws.receive_bytes()
        assert refused.value.code == 4401
    assert hub.tickets == [] and upstream.handshakes == []


def test_signed_in_page_is_viser_with_the_keyboard_script(
    client: TestClient, users: dict[Role, User], hub: FakeHub
) -> None:
    login(client, "viewer")  # the cookie of the login response signs the page request in
    response = client.get("/sequences/3/review")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    assert response.headers["cache-control"] == "no-store"
    assert "stub viewer" in response.text
    assert '<script src="/static/js/review-keys.js" defer></script></head>' in response.text
    assert "<title>Review · sequence 3 · Arborist</title>" in response.text
    assert client.get("/static/js/review-keys.js").status_code == 200

    asset = client.get("/sequences/3/review/asset.js")
    assert asset.status_code == 200 and asset.text == "console.log('asset');"
    assert client.get("/sequences/3/review/missing.js").status_code == 404
    slash = client.get("/sequences/3/review/", follow_redirects=False)
    assert slash.status_code == 307 and slash.headers["location"] == "/sequences/3/review"


def test_page_of_unknown_or_unclustered_sequence(
    client: TestClient, users: dict[Role, User], hub: FakeHub
) -> None:
    login(client, "viewer")
    assert client.get("/sequences/404/review").status_code == 404
    response = client.get("/sequences/409/review")
    assert response.status_code == 409
    assert "not been clustered" in response.json()["detail"]


def test_websocket_relays_both_ways_with_ticket_and_subprotocol(
    client: TestClient, users: dict[Role, User], hub: FakeHub, upstream: StubUpstream
) -> None:
    headers = login(client, "annotator")
    with client.websocket_connect(
        "/sequences/3/review", subprotocols=[PROTOCOL], headers=headers
    ) as ws:
        assert ws.accepted_subprotocol == PROTOCOL
        assert ws.receive_bytes() == b"\x00hello-binary"
        ws.send_bytes(b"\x01\x02binary")
        assert ws.receive_bytes() == b"echo:\x01\x02binary"
        ws.send_text("text frame")
        assert ws.receive_text() == "echo:text frame"
    assert upstream.disconnected.wait(5), "closing the client must close the upstream"
    assert upstream.received == [b"\x01\x02binary", "text frame"]

    ((sequence_id, user_id, ticket),) = hub.tickets
    assert (sequence_id, user_id) == (3, users[Role.annotator].id)
    (handshake,) = upstream.handshakes
    assert handshake["headers"][TICKET_HEADER] == ticket
    assert handshake["subprotocol"] == PROTOCOL
    assert "Authorization" not in handshake["headers"]  # the session never reaches viser


def test_viewer_gets_a_ticket_of_their_own(
    client: TestClient, users: dict[Role, User], hub: FakeHub
) -> None:
    """The hub resolves the ticket's user, whose role decides read-only or editing."""
    headers = login(client, "viewer")
    with client.websocket_connect(
        "/sequences/5/review", subprotocols=[PROTOCOL], headers=headers
    ) as ws:
        assert ws.receive_bytes() == b"\x00hello-binary"
    assert [(s, u) for s, u, _ in hub.tickets] == [(5, users[Role.viewer].id)]


def test_upstream_close_reaches_the_client(
    client: TestClient, users: dict[Role, User], hub: FakeHub, upstream: StubUpstream
) -> None:
    upstream.close_after = 1
    headers = login(client, "annotator")
    with client.websocket_connect(
        "/sequences/3/review", subprotocols=[PROTOCOL], headers=headers
    ) as ws:
        assert ws.receive_bytes() == b"\x00hello-binary"
        ws.send_bytes(b"last")
        assert ws.receive_bytes() == b"echo:last"
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_bytes()
    assert closed.value.code == 4000
    assert closed.value.reason == "stub done"


def test_websocket_errors_close_with_readable_codes(
    client: TestClient, users: dict[Role, User], hub: FakeHub, upstream: StubUpstream
) -> None:
    headers = login(client, "annotator")
    cases = [
        ("/sequences/404/review", {}, 4404),
        ("/sequences/409/review", {}, 4409),
        ("/sequences/500/review", {}, 1011),
        ("/sequences/3/review", {"Origin": "http://evil.example"}, 1008),
    ]
    for path, extra, code in cases:
        with (
            pytest.raises(WebSocketDisconnect) as refused,
            client.websocket_connect(
                path, subprotocols=[PROTOCOL], headers={**headers, **extra}
            ) as ws,
        ):
            ws.receive_bytes()
        assert refused.value.code == code, path
    same_origin = {**headers, "Origin": "http://testserver"}
    with client.websocket_connect(
        "/sequences/3/review", subprotocols=[PROTOCOL], headers=same_origin
    ) as ws:
        assert ws.receive_bytes() == b"\x00hello-binary"

    upstream.stop()  # nothing listens on the port any more
    with (
        pytest.raises(WebSocketDisconnect) as down,
        client.websocket_connect(
            "/sequences/3/review", subprotocols=[PROTOCOL], headers=headers
        ) as ws,
    ):
        ws.receive_bytes()
    assert down.value.code == 1011
    assert client.get("/sequences/3/review", headers=headers).status_code == 502


def test_lazy_hub_is_built_once_and_closed_with_the_app(settings: Any) -> None:
    from app.main import create_app

    built: list[FakeHub] = []

    def factory() -> FakeHub:
        built.append(FakeHub(1))
        return built[-1]

    app = create_app(settings, start_worker=False)
    with TestClient(app):
        app.state.review_hub = lazy = LazyReviewHub(factory)
        assert lazy.get() is lazy.get()
    assert len(built) == 1 and built[0].closed
    with pytest.raises(RuntimeError):
        lazy.get()


def test_real_viser_server_through_the_proxy(client: TestClient, users: dict[Role, User]) -> None:
    """viser accepts the relayed handshake (its viser-v<version> check) and streams its scene."""
    viser = pytest.importorskip("viser")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        server.gui.add_button("Accept")
        client.app.state.review_hub = LazyReviewHub(  # type: ignore[attr-defined]
            lambda: FakeHub(server.get_port())
        )
        headers = login(client, "annotator")
        page = client.get("/sequences/1/review", headers=headers)
        assert page.status_code == 200 and "/static/js/review-keys.js" in page.text
        protocol = f"viser-v{viser.__version__}"
        with client.websocket_connect(
            "/sequences/1/review", subprotocols=[protocol], headers=headers
        ) as ws:
            assert ws.accepted_subprotocol == protocol
            first = ws.receive_bytes()
            assert len(first) > 0
    finally:
        server.stop()


CAMERA = {
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 10.0],
    "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 480, "image_width": 640,
    "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0],
}  # fmt: skip


def viser_payload(message: bytes) -> bytes:
    """The msgpack part of a viser message: [u64 size][u64 zstd size][zstd msgpack][raw buffers]."""
    import zstandard

    size, packed = struct.unpack_from("<QQ", message)
    return zstandard.ZstdDecompressor().decompress(message[16 : 16 + packed], max_output_size=size)


@pytest.mark.timeout(120)
def test_real_hub_through_the_proxy(client: TestClient, users: dict[Role, User]) -> None:
    """The app's own hub (built on first use) accepts the proxy's tickets: each user gets a session."""
    viser = pytest.importorskip("viser")
    from tests.support.review import toy_run

    runtime = client.app.state.runtime  # type: ignore[attr-defined]
    with session_scope(runtime.engine) as session:
        toy = toy_run(session, runtime.settings.data_dir)
    protocol = f"viser-v{viser.__version__}"
    for role in (Role.viewer, Role.annotator):
        headers = login(client, role.value)
        page = client.get(f"/sequences/{toy.sequence_id}/review", headers=headers)
        assert page.status_code == 200, page.text
        panel = f"{role.value} ({role.value})".encode()  # the GUI header names user and role
        with client.websocket_connect(
            f"/sequences/{toy.sequence_id}/review", subprotocols=[protocol], headers=headers
        ) as ws:
            assert ws.accepted_subprotocol == protocol
            ws.send_bytes(msgspec.msgpack.encode(CAMERA))  # what a browser sends first
            for _ in range(500):
                if panel in viser_payload(ws.receive_bytes()):
                    break
            else:
                pytest.fail(f"no review panel for {role.value}")
