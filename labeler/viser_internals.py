"""The one place that reaches into viser's private internals (pinned: ``viser==1.1.1``).

viser has no authentication and no public way to read a websocket's handshake headers, so the ticket
check needs two private pieces: the infra-level connect hook (which runs *before* any scene or GUI
message is sent to the new connection, so a refused client gets nothing) and the raw
``websockets`` connection that viser keeps per client id. If a viser upgrade moves them, these
functions raise :class:`ViserInternalsChanged` naming what is missing (``tests/test_labeler_hub.py``
fails then), instead of letting clients in unchecked.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Any, Protocol

import viser


class ViserInternalsChanged(RuntimeError):
    """viser's private API that the ticket check relies on is not where it was."""


class RawConnection(Protocol):
    """What we use of a websocket connection that viser accepted (a ``websockets`` ServerConnection)."""

    async def close(self, code: int = ..., reason: str = ...) -> None: ...


def _websock_server(server: viser.ViserServer) -> Any:
    ws = getattr(server, "_websock_server", None)
    if ws is None or not hasattr(ws, "_live_connections") or not hasattr(ws, "on_client_connect"):
        raise ViserInternalsChanged(
            f"viser {viser.__version__}: ViserServer._websock_server._live_connections is gone; "
            "the ticket check of labeler/viser_internals.py must be ported"
        )
    return ws


def raw_connection(
    server: viser.ViserServer, client_id: int
) -> tuple[RawConnection, dict[str, str]]:
    """The raw connection of ``client_id`` and its handshake headers (names lower-cased)."""
    live = _websock_server(server)._live_connections
    connection = live.get(client_id)
    if connection is None:
        raise ViserInternalsChanged(f"viser has no live connection for client {client_id}")
    request = getattr(connection, "request", None)
    headers = getattr(request, "headers", None)
    if headers is None or not hasattr(headers, "raw_items"):
        raise ViserInternalsChanged(
            f"viser {viser.__version__}: the client connection has no request headers"
        )
    return connection, {str(k).lower(): str(v) for k, v in headers.raw_items()}


def live_client_ids(server: viser.ViserServer) -> set[int]:
    """Ids of the websockets viser holds open right now."""
    return set(_websock_server(server)._live_connections)


def on_raw_connect(server: viser.ViserServer, callback: Callable[[int], Awaitable[None]]) -> None:
    """Run ``callback(client_id)`` on viser's event loop for every new websocket, before viser sends
    it anything (the infra-level hook; viser's public ``on_client_connect`` fires only later, after
    the client's first camera message, when the scene has been sent already)."""
    ws = _websock_server(server)

    async def hook(conn: Any) -> None:
        client_id = getattr(conn, "client_id", None)
        if not isinstance(client_id, int):
            raise ViserInternalsChanged("viser's connection object has no integer client_id")
        await callback(client_id)

    ws.on_client_connect(hook)
