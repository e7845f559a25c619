"""The review hub: one in-process viser server per sequence, behind the app's authenticated proxy.

The app (``app.main``) owns one :class:`ReviewHub`. For a browser that opens a sequence's review view,
its proxy calls :meth:`ReviewHub.ensure` (the port of the sequence's viser server, started on first
use, bound to 127.0.0.1 on a free port), then :meth:`ReviewHub.issue_ticket` for the logged-in user,
and opens the upstream websocket with the header ``X-Arborist-Ticket: <ticket>``.

viser has no authentication; the ticket check here is defence in depth behind the proxy. On every new
websocket, before viser sends it anything, the server reads the handshake headers
(:mod:`labeler.viser_internals`), redeems the ticket (single use, 60 s, this sequence only) and resolves
the user through ``app.services.users``; a connection without a valid ticket is closed at once
(code 1008) and receives nothing. An accepted client gets its own :class:`ReviewSession` and GUI.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from dataclasses import dataclass, field

import viser
from sqlalchemy.engine import Engine

from app.db.engine import session_scope
from app.services import sequences, users
from app.services.errors import NotFound
from app.services.review import view as review_view
from app.settings import Settings
from labeler.chrome import configure_server
from labeler.panel import ViserClientView
from labeler.scene import SequenceScene
from labeler.session import Actor, ReviewSession
from labeler.tickets import TICKET_HEADER, TICKET_TTL_S, TicketBook, TicketRejected
from labeler.viser_internals import live_client_ids, on_raw_connect, raw_connection

__all__ = ["TICKET_HEADER", "ReviewHub", "SequenceServer"]

log = logging.getLogger(__name__)

POLICY_VIOLATION = 1008


@dataclass
class SequenceServer:
    """A running viser server of one sequence with its shared scene and client sessions."""

    sequence_id: int
    server: viser.ViserServer
    scene: SequenceScene
    port: int
    pending: dict[int, Actor] = field(default_factory=dict)
    """Clients whose ticket was accepted, waiting for viser's connect callback."""
    sessions: dict[int, ReviewSession] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def stop(self) -> None:
        self.scene.stop()
        with self.lock:
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for session in sessions:
            _close_session(session)
        self.server.stop()


def _close_session(session: ReviewSession) -> None:
    session.close()
    if isinstance(session.view, ViserClientView):
        session.view.close()


class ReviewHub:
    """Starts (or reuses) one viser server per sequence; checks each websocket's ticket."""

    def __init__(self, *, engine: Engine, settings: Settings) -> None:
        self._engine = engine
        self._settings = settings
        self._tickets = TicketBook(ttl_s=TICKET_TTL_S)
        self._lock = threading.Lock()
        self._starting: dict[int, threading.Lock] = {}
        self._servers: dict[int, SequenceServer] = {}
        self._closed = False

    # -- public API (the proxy in app/api relies on it) ---------------------------------------------

    def ensure(self, sequence_id: int) -> int:
        """Port of the sequence's viser server, started if needed.

        NotFound for an unknown sequence, Conflict when it has no clustering run yet.
        """
        with self._lock:
            self._check_open()
            running = self._servers.get(sequence_id)
            if running is not None:
                return running.port
            start_lock = self._starting.setdefault(sequence_id, threading.Lock())
        with start_lock:
            with self._lock:
                self._check_open()
                running = self._servers.get(sequence_id)
                if running is not None:
                    return running.port
            started = self._start(sequence_id)
            with self._lock:
                if self._closed:
                    started.stop()
                    self._check_open()
                self._servers[sequence_id] = started
            return started.port

    def issue_ticket(self, sequence_id: int, *, user_id: int) -> str:
        """A single-use ticket (valid 60 s) for one websocket of ``user_id`` to the sequence."""
        self._check_open()
        return self._tickets.issue(sequence_id=sequence_id, user_id=user_id)

    def close(self) -> None:
        """Stop every server (idempotent)."""
        with self._lock:
            self._closed = True
            servers = list(self._servers.values())
            self._servers.clear()
        for running in servers:
            try:
                running.stop()
            except Exception:
                log.exception(
                    "review hub: stopping the server of sequence %s failed", running.sequence_id
                )

    # -- extras for the app and tests ---------------------------------------------------------------

    @property
    def tickets(self) -> TicketBook:
        return self._tickets

    def running(self, sequence_id: int) -> SequenceServer | None:
        with self._lock:
            return self._servers.get(sequence_id)

    # -- internals ----------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the review hub is closed")

    def _start(self, sequence_id: int) -> SequenceServer:
        with session_scope(self._engine) as session:
            sequence = sequences.get_sequence(session, sequence_id=sequence_id)
            review_view.view_run(session, sequence_id=sequence_id)  # Conflict without a run
            title = sequence.name
        scene = SequenceScene(engine=self._engine, settings=self._settings, sequence_id=sequence_id)
        server = viser.ViserServer(host="127.0.0.1", port=0, label=f"Review {title}", verbose=False)
        try:
            running = SequenceServer(sequence_id, server, scene, server.get_port())
            on_raw_connect(server, lambda client_id: self._check_ticket(running, client_id))
            configure_server(server)  # theme and legend first: ahead of the map in every client
            scene.attach(server)

            @server.on_client_connect
            def _connect(client: viser.ClientHandle) -> None:
                self._attach(running, client, title)

            @server.on_client_disconnect
            def _disconnect(client: viser.ClientHandle) -> None:
                with running.lock:
                    running.pending.pop(client.client_id, None)
                    session = running.sessions.pop(client.client_id, None)
                if session is not None:
                    _close_session(session)

            scene.start()
        except BaseException:
            scene.stop()
            server.stop()
            raise
        log.info("review view of sequence %s on 127.0.0.1:%s", sequence_id, running.port)
        return running

    async def _check_ticket(self, running: SequenceServer, client_id: int) -> None:
        """On viser's event loop, before anything is sent: accept the client or close it."""
        try:
            connection, headers = raw_connection(running.server, client_id)
        except Exception:
            log.exception("review view: cannot read the handshake of client %s", client_id)
            raise
        try:
            ticket = self._tickets.redeem(
                headers.get(TICKET_HEADER.lower()), sequence_id=running.sequence_id
            )
            loop = asyncio.get_running_loop()
            actor = await loop.run_in_executor(None, self._actor, ticket.user_id)
        except TicketRejected as exc:
            log.warning("review view: refused websocket %s: %s", client_id, exc.reason)
            await connection.close(POLICY_VIOLATION, "a valid review ticket is required")
            return
        except Exception:
            log.exception("review view: ticket check failed for client %s", client_id)
            await connection.close(POLICY_VIOLATION, "a valid review ticket is required")
            return
        live = live_client_ids(running.server)
        with running.lock:
            # forget accepted clients that left before viser's connect callback (no camera message)
            for gone in [cid for cid in running.pending if cid not in live]:
                del running.pending[gone]
            running.pending[client_id] = actor

    def _actor(self, user_id: int) -> Actor:
        with session_scope(self._engine) as session:
            try:
                user = users.get_user(session, user_id=user_id)
            except NotFound:
                raise TicketRejected(f"user {user_id} no longer exists") from None
            if not user.is_active:
                raise TicketRejected(f"user {user.username!r} is deactivated")
            return Actor(user_id=user_id, username=user.username, role=user.role)

    def _attach(self, running: SequenceServer, client: viser.ClientHandle, title: str) -> None:
        with running.lock:
            actor = running.pending.pop(client.client_id, None)
        if actor is None:  # never accepted by the ticket check: should not happen; refuse anyway
            log.error("review view: client %s has no accepted ticket; closing it", client.client_id)
            connection, _ = raw_connection(running.server, client.client_id)
            asyncio.run_coroutine_threadsafe(
                connection.close(POLICY_VIOLATION, "a valid review ticket is required"),
                running.server.get_event_loop(),
            )
            return
        view = ViserClientView(client, title=title)
        session = ReviewSession(scene=running.scene, actor=actor, view=view)
        view.bind(session)
        with running.lock:
            running.sessions[client.client_id] = session
        running.scene.add_listener(session)
