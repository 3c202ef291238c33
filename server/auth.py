"""Bearer tokens with roles, stored hashed in SQLite.

Roles are ordered: viewer (read) < operator (motion) < admin (tokens, settings, lease
takeover). A MES/PLC gateway gets an operator or viewer token of its own. Tokens are 32
random bytes (url-safe base64); only their SHA-256 is stored: they are high-entropy secrets,
not passwords, so a slow hash adds nothing.
"""

from __future__ import annotations

import hashlib
import logging
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

from twin.errors import InvalidInput
from twin.record.database import open_database

LOG = logging.getLogger("armtwin.auth")


class Role(IntEnum):
    VIEWER = 1
    OPERATOR = 2
    ADMIN = 3


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's id, name and role."""

    token_id: int
    name: str
    role: Role


@dataclass(frozen=True)
class TokenInfo:
    """A stored token as the admin sees it (never its secret): created, epoch s."""

    id: int
    name: str
    role: str
    created: float


def _digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


#: the tokens' schema, step by step (twin/record/database.py). A revoked token keeps its row,
#: marked (epoch s): SQLite hands a deleted largest id to the next row, and a new token must
#: never inherit an old one's id (the lease, the record and the telemetry know tokens by it)
SCHEMA = ("""CREATE TABLE IF NOT EXISTS tokens (
    id INTEGER PRIMARY KEY, name TEXT NOT NULL, role TEXT NOT NULL,
    digest TEXT NOT NULL UNIQUE, created REAL NOT NULL)""",
          "ALTER TABLE tokens ADD COLUMN revoked REAL")


class TokenStore:
    """Tokens in `path` (SQLite); thread-safe."""

    def __init__(self, path: Path) -> None:
        self._db = open_database(path, SCHEMA)
        self._lock = threading.Lock()
        # every request checks a token: keep the digests in memory (a digest it does not know
        # is looked up in the table: `armtwin token create` may have added it)
        self._known: dict[str, Principal] = {
            digest: Principal(token_id, name, Role[role.upper()]) for token_id, name, role, digest
            in self._db.execute("SELECT id, name, role, digest FROM tokens "
                                "WHERE revoked IS NULL")}

    def close(self) -> None:
        self._db.close()

    def count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM tokens WHERE revoked IS NULL")
                       .fetchone()[0])

    def add(self, name: str, role: Role, token: str | None = None) -> tuple[str, Principal]:
        """Store a token (a new random one unless given); returns it and its principal. A
        given token that was revoked is live again, under its old id."""
        if not name or len(name) > 100:
            raise InvalidInput("a token needs a name of 1 to 100 characters")
        token = token or secrets.token_urlsafe(32)
        with self._lock, self._db:
            cursor = self._db.execute(
                "INSERT OR IGNORE INTO tokens (name, role, digest, created) VALUES (?, ?, ?, ?)",
                (name, role.name.lower(), _digest(token), time.time()))
            token_id = cursor.lastrowid if cursor.rowcount else self._db.execute(
                "UPDATE tokens SET revoked = NULL, name = ?, role = ? WHERE digest = ? "
                "RETURNING id", (name, role.name.lower(), _digest(token))).fetchone()[0]
            principal = self._known.setdefault(_digest(token),
                                               Principal(int(token_id or 0), name, role))
        return token, principal

    def verify(self, token: str) -> Principal | None:
        """The token's principal, or None. A token another process added (`armtwin token
        create` while the server runs) is found in the table and remembered."""
        digest = _digest(token)
        known = self._known.get(digest)
        if known is not None:
            return known
        with self._lock:
            row = self._db.execute("SELECT id, name, role FROM tokens WHERE digest = ? AND "
                                   "revoked IS NULL", (digest,)).fetchone()
        if row is None:
            return None
        principal = self._known.setdefault(digest, Principal(row[0], row[1],
                                                             Role[row[2].upper()]))
        return principal

    def replace_named(self, name: str, role: Role, token: str) -> tuple[str, Principal]:
        """Store `token` under `name`, revoking every other token of that name (the admin
        token from the environment: a new one ends the old)."""
        with self._lock, self._db:
            old = [r[0] for r in self._db.execute(
                "SELECT id FROM tokens WHERE name = ? AND digest != ? AND revoked IS NULL",
                (name, _digest(token)))]
        for token_id in old:
            self.revoke(token_id)
        return self.add(name, role, token)

    def list(self) -> list[TokenInfo]:
        with self._lock:
            rows = self._db.execute("SELECT id, name, role, created FROM tokens "
                                    "WHERE revoked IS NULL ORDER BY id")
            return [TokenInfo(*r) for r in rows]

    def revoke(self, token_id: int) -> bool:
        """Revoke a live token (its row stays, marked: its id is never given again)."""
        with self._lock, self._db:
            gone = self._db.execute("UPDATE tokens SET revoked = ? WHERE id = ? AND revoked IS "
                                    "NULL", (time.time(), token_id)).rowcount > 0
            self._known = {d: p for d, p in self._known.items() if p.token_id != token_id}
            return gone


class AuthThrottle:
    """Failed authentications per client address: after MAX_FAILURES within WINDOW_S the
    address's wrong tokens get 429 (with Retry-After, unchecked and unlogged) until its
    failures age out (a valid token always passes); each failure is logged,
    at most once a second per address. Guessing a 256-bit token is hopeless anyway; this keeps
    a scanner from filling the log and the CPU."""

    MAX_FAILURES = 20
    WINDOW_S = 10.0

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._failures: dict[str, deque[float]] = {}
        self._logged: dict[str, float] = {}
        self._lock = threading.Lock()

    def retry_after(self, address: str) -> float:
        """Seconds until `address` may try again (0: now)."""
        with self._lock:
            times = self._failures.get(address)
            if not times:
                return 0.0
            now = self.clock()
            while times and now - times[0] > self.WINDOW_S:
                times.popleft()
            if len(times) < self.MAX_FAILURES:
                return 0.0
            return times[0] + self.WINDOW_S - now

    def failed(self, address: str, why: str) -> None:
        now = self.clock()
        with self._lock:
            if len(self._failures) > 10_000:  # many addresses: forget the quiet ones
                self._failures = {a: t for a, t in self._failures.items()
                                  if t and now - t[-1] < self.WINDOW_S}
            times = self._failures.setdefault(address, deque(maxlen=self.MAX_FAILURES))
            times.append(now)
            count = len(times)
            log = now - self._logged.get(address, -1e9) >= 1.0
            if log:
                self._logged[address] = now
        if log:
            LOG.warning("failed authentication from %s (%s; %d in %.0f s)", address, why, count,
                        self.WINDOW_S)
