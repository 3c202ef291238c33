"""The exclusive control lease: only its holder may command motion.

Acquired, renewed and released through the API; it expires when not renewed within the
lease time; an admin may take it over (the takeover is logged). Stopping needs no lease.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from twin.errors import Conflict

from .auth import Principal, Role


@dataclass(frozen=True)
class Lease:
    id: str
    holder: str
    token_id: int
    expires: float  # on the lease's clock (monotonic s)


class ControlLease:
    def __init__(self, seconds: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.seconds = seconds
        self.clock = clock
        self._lease: Lease | None = None
        self._lock = threading.Lock()
        self.expired: list[str] = []  # holders whose lease ran out unrenewed, not yet told

    def current(self) -> Lease | None:
        with self._lock:
            if self._lease is not None and self._lease.expires < self.clock():
                self.expired.append(self._lease.holder)
                self._lease = None
            return self._lease

    def lapsed(self) -> list[str]:
        """The holders whose leases expired since the last call (for the record)."""
        self.current()
        with self._lock:
            gone, self.expired = self.expired, []
        return gone

    def acquire(self, principal: Principal, takeover: bool = False) -> tuple[Lease, str | None]:
        """The lease for `principal`; returns (lease, previous holder taken over or None).
        Conflict when another holds it, unless an admin takes it over."""
        current = self.current()
        with self._lock:
            previous = None
            if current is not None and current.token_id != principal.token_id:
                if not (takeover and principal.role >= Role.ADMIN):
                    left = current.expires - self.clock()
                    raise Conflict(f"the control lease is held by {current.holder!r} "
                                   f"for {left:.1f} s more", state="leased")
                previous = current.holder
            self._lease = Lease(secrets.token_urlsafe(12), principal.name, principal.token_id,
                                self.clock() + self.seconds)
            return self._lease, previous

    def renew(self, lease_id: str, principal: Principal) -> Lease:
        current = self.current()
        with self._lock:
            if current is None or current.id != lease_id or \
                    current.token_id != principal.token_id:
                raise Conflict("no such lease of yours (expired or taken over)", state="leased")
            self._lease = Lease(current.id, current.holder, current.token_id,
                                self.clock() + self.seconds)
            return self._lease

    def release(self, lease_id: str, principal: Principal) -> None:
        current = self.current()
        with self._lock:
            if current is not None and current.id == lease_id and \
                    current.token_id == principal.token_id:
                self._lease = None

    def end_for(self, token_id: int) -> str | None:
        """End the lease a token holds (it was revoked); the holder's name, or None."""
        current = self.current()
        with self._lock:
            if current is None or current.token_id != token_id:
                return None
            self._lease = None
            return current.holder

    def require(self, principal: Principal, lease_id: str | None) -> None:
        """Conflict unless `principal` holds the lease `lease_id` (X-Lease header)."""
        current = self.current()
        if current is None:
            raise Conflict("acquire the control lease first (POST /api/v1/lease)",
                           state="no lease")
        if current.token_id != principal.token_id or current.id != lease_id:
            raise Conflict(f"the control lease is held by {current.holder!r}", state="leased")


class ReleasedHolds:
    """The hold-to-run jogs a stop has ended, by the client's hold id (the newest `size`):
    a renewal of one is refused, and a renewal that raced the stop past its check is
    stopped again after it is sent, so a stop always wins over the renewals of its hold.
    Lock-free: the check, the send and the re-check of a renewal and the mark and the send
    of a stop interleave safely in any order."""

    def __init__(self, size: int = 1024) -> None:
        self._order: deque[str] = deque()
        self._ids: set[str] = set()
        self.size = size

    def release(self, hold: str) -> None:
        if hold in self._ids:
            return
        self._order.append(hold)
        self._ids.add(hold)
        while len(self._order) > self.size:
            self._ids.discard(self._order.popleft())

    def released(self, hold: str | None) -> bool:
        return hold is not None and hold in self._ids
