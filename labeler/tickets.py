"""Single-use connection tickets: how the authenticated proxy vouches for a websocket.

The app's reverse proxy checks the user's session, asks :meth:`TicketBook.issue` for a ticket and opens
the upstream websocket to the sequence's viser server with the header ``X-Arborist-Ticket: <ticket>``.
The viser server redeems the ticket once, within :data:`TICKET_TTL_S` of its issue, for the same
sequence; anything else (no header, an unknown, used, expired or other sequence's ticket) is refused.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

TICKET_HEADER = "X-Arborist-Ticket"
"""Header carrying the single-use ticket on the upstream websocket handshake (the one definition:
the proxy in ``app.api.routes.review_proxy`` imports it; this module imports nothing heavy)."""
TICKET_TTL_S = 60.0


class TicketRejected(Exception):
    """A websocket presented no valid ticket; ``reason`` says why (logged, never sent to the client)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Ticket:
    sequence_id: int
    user_id: int
    expires_at: float


class TicketBook:
    """Issued, not yet redeemed tickets (thread-safe; in memory: the proxy runs in this process)."""

    def __init__(
        self, *, ttl_s: float = TICKET_TTL_S, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if ttl_s <= 0:
            raise ValueError(f"ticket lifetime must be positive, got {ttl_s}")
        self._ttl_s = ttl_s
        self.clock = clock
        """Monotonic seconds (replaceable in tests)."""
        self._lock = threading.Lock()
        self._open: dict[str, Ticket] = {}

    def issue(self, *, sequence_id: int, user_id: int) -> str:
        """A new random ticket for one connection of ``user_id`` to ``sequence_id``."""
        token = secrets.token_urlsafe(32)
        now = self.clock()
        with self._lock:
            self._prune(now)
            self._open[token] = Ticket(sequence_id, user_id, now + self._ttl_s)
        return token

    def redeem(self, token: str | None, *, sequence_id: int) -> Ticket:
        """Use up ``token`` for a connection to ``sequence_id``; :class:`TicketRejected` otherwise."""
        if not token:
            raise TicketRejected(f"no {TICKET_HEADER} header")
        now = self.clock()
        with self._lock:
            ticket = self._open.pop(token, None)
            self._prune(now)
        if ticket is None:
            raise TicketRejected("unknown or already used ticket")
        if ticket.expires_at < now:
            raise TicketRejected("expired ticket")
        if ticket.sequence_id != sequence_id:
            raise TicketRejected(f"ticket is for sequence {ticket.sequence_id}, not {sequence_id}")
        return ticket

    def _prune(self, now: float) -> None:
        for token in [t for t, ticket in self._open.items() if ticket.expires_at < now]:
            del self._open[token]
