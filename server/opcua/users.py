"""The gateway's users: armtwin's tokens as OPC UA user names and passwords (user name the
token's name, password the token; anonymous sessions are refused), and the rules that note
which user a method call runs as."""

from __future__ import annotations

import contextvars
import logging
from dataclasses import dataclass
from typing import Any

from asyncua.crypto.permission_rules import SimpleRoleRuleset, User, UserRole
from asyncua.server.user_managers import UserManager

from ..auth import TokenStore

LOG = logging.getLogger("armtwin.opcua")


@dataclass
class TokenUser(User):
    """An OPC UA session's user: an armtwin token (asyncua's role User: it may read, browse,
    subscribe and call; what a call may do is the server's to say)."""

    token: str = ""


class TokenUsers(UserManager):
    """asyncua's user manager over armtwin's tokens: user name and token must match."""

    def __init__(self, tokens: TokenStore) -> None:
        self.tokens = tokens
        self.refused = 0

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> User | None:
        principal = self.tokens.verify(password) if username and password else None
        if principal is None or principal.name != username:
            self.refused += 1
            LOG.warning("opcua: refused a session (%s)", "anonymous" if not username else
                        f"user {username!r}: no such token of that name")
            return None
        return TokenUser(role=UserRole.User, name=username, token=password or "")


class CallerRules(SimpleRoleRuleset):
    """asyncua's role rules, noting who calls: a method runs as its session's user."""

    def check_validity(self, user: Any, action_type_id: Any, body: Any) -> bool:
        if isinstance(user, TokenUser):
            CALLER.set(user)
        return bool(super().check_validity(user, action_type_id, body))



#: the session user of the request being served (set where asyncua checks its permission)
CALLER: contextvars.ContextVar[TokenUser | None] = contextvars.ContextVar("caller", default=None)
