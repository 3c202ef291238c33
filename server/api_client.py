"""The server's REST API as a gateway process calls it (server/sidecar.py): urllib in a
thread, so a slow answer holds up nothing else of the gateway's."""

from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.request
from typing import Any

#: a REST call's time limit, s
REST_TIMEOUT_S = 10.0


class Rest:
    """The server's REST API under `base` (/api/v1), called off the event loop."""

    def __init__(self, base: str) -> None:
        self.base = base.rstrip("/")

    def _call(self, method: str, path: str, token: str, body: Any = None,
              headers: dict[str, str] | None = None) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(
            f"{self.base}{path}", data=data, method=method,
            headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json",
                     **(headers or {})})
        try:
            with urllib.request.urlopen(request, timeout=REST_TIMEOUT_S) as answer:
                raw = answer.read()
                return answer.status, json.loads(raw) if raw else None
        except urllib.error.HTTPError as error:
            raw = error.read()
            try:
                return error.code, json.loads(raw) if raw else None
            except ValueError:
                return error.code, None

    async def call(self, method: str, path: str, token: str, body: Any = None,
                   headers: dict[str, str] | None = None) -> tuple[int, Any]:
        return await asyncio.to_thread(self._call, method, path, token, body, headers)

