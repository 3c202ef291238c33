"""The server as a gateway process (server/sidecar.py) reads it: its REST API (urllib in a
thread, so a slow answer holds up nothing else of the gateway's), its telemetry followed
with the REST reads beside it, and the end of the server that started the process."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import sys
import threading
import urllib.error
import urllib.request
from collections.abc import Awaitable, Callable, Coroutine, Sequence
from typing import Any

from websockets.asyncio.client import connect
from websockets.exceptions import WebSocketException

LOG = logging.getLogger("armtwin.gateway")
#: a REST call's time limit, s; how often `follow` reads REST, s; its longest retry wait, s
REST_TIMEOUT_S, POLL_S, BACKOFF_MAX_S = 10.0, 0.5, 5.0
#: the telemetry's longest silence, s, before `follow` calls it lost: the state topic comes at
#: 10-20 Hz, so a server that stops answering (hung, stopped, swapped out) is not shown live
#: for the socket's keepalive (20 s ping, 20 s to answer)
SILENT_S = 3.0
#: what ends one session of `follow` (a lost socket, a bad message, a failed REST read)
FEED_ERRORS = (OSError, WebSocketException, ValueError, KeyError, TypeError, IndexError)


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


    async def read(self, path: str, token: str) -> Any:
        """GET `path`'s JSON; anything but 200 is a ConnectionError (the feed is lost)."""
        status, answer = await self.call("GET", path, token)
        if status != 200:
            raise ConnectionError(f"GET {path}: {status}")
        return answer


async def follow(telemetry: str, token: str, topics: Sequence[str], rate_hz: float,
                 poll: Callable[[], Awaitable[None]],
                 take: Callable[[str, Any], Awaitable[None]],
                 lost: Callable[[], Awaitable[None]], name: str) -> None:
    """Keep a gateway's values from the server; never returns. Each telemetry message's
    (topic, data) goes to `take`, `poll` (the gateway's REST reads) runs every POLL_S beside
    it; when either fails, the socket ends or nothing comes for SILENT_S, `lost()`, and
    again after a backoff (0.2 s, doubling to BACKOFF_MAX_S)."""
    wait = 0.2
    while True:
        try:
            await _follow_once(telemetry, token, topics, rate_hz, poll, take)
            wait = 0.2
        except FEED_ERRORS as error:
            LOG.warning("%s: the server's telemetry is lost (%r); retrying", name, error)
        await lost()
        await asyncio.sleep(wait)
        wait = min(2 * wait, BACKOFF_MAX_S)


async def _follow_once(telemetry: str, token: str, topics: Sequence[str], rate_hz: float,
                       poll: Callable[[], Awaitable[None]],
                       take: Callable[[str, Any], Awaitable[None]]) -> None:
    async def polling() -> None:
        while True:
            await poll()
            await asyncio.sleep(POLL_S)

    async with connect(telemetry, additional_headers={"Authorization": f"Bearer {token}"},
                       open_timeout=10, close_timeout=1) as socket:  # (a hung server's close)
        await socket.send(json.dumps({"subscribe": list(topics), "rate_hz": rate_hz}))
        poller = asyncio.create_task(polling())
        try:
            while True:  # (a silence's TimeoutError, a closed socket's error: FEED_ERRORS)
                raw = await asyncio.wait_for(socket.recv(), SILENT_S)
                if poller.done():
                    poller.result()  # (its error ends this session)
                message = json.loads(raw)
                if message.get("topic") in topics:
                    await take(message["topic"], message["data"])
        finally:
            poller.cancel()


async def parent_gone() -> None:
    """Until the server that started this process closes its stdin (or dies). (Read in a
    daemon thread: a process that ends otherwise does not wait for the read.)"""
    loop = asyncio.get_running_loop()
    gone = loop.create_future()

    def settle() -> None:
        if not gone.done():
            gone.set_result(None)

    def read() -> None:
        sys.stdin.readline()
        with contextlib.suppress(RuntimeError):  # (the loop closed: the process is ending)
            loop.call_soon_threadsafe(settle)

    threading.Thread(target=read, name="parent-gone", daemon=True).start()
    await gone


async def fed_until_parent_gone(feed: Coroutine[Any, Any, None]) -> None:
    """Run a gateway's `feed` (its values from the server, never returning) until the server
    that started it is gone. An error the feed did not expect ends the process with it (its
    traceback in the gateway's log, and the server records that the gateway ended): never a
    gateway serving values nothing feeds any more."""
    fed, gone = asyncio.create_task(feed), asyncio.create_task(parent_gone())
    await asyncio.wait({fed, gone}, return_when=asyncio.FIRST_COMPLETED)
    if fed.done():
        gone.cancel()
        fed.result()  # (raises what ended it)
        raise RuntimeError("the feed ended")
    fed.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await fed
