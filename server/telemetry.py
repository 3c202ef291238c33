"""WebSocket telemetry at /api/v1/telemetry.

A client connects with its token (offered as the subprotocol "armtwin.token.<base64url>"
beside "armtwin", as the dashboard does; or an Authorization header; or ?token=), then
sends {"subscribe": ["state", "faults", "events", "motion", "link", "cell"], "rate_hz": 20}.
Every message is {"topic", "seq" (per connection, monotonic), "time" (s, server clock),
"session", "data"}; a "hello" answers the subscription and tells the session id, so a
client notices a server restart.

Each client has its own bounded queue of data frames. The topics that say what is now
(LATEST: state, faults, motion, link) keep at most one unsent frame each: a newer one
supersedes it, so a client the server (or its machine) falls behind on gets the newest state
late by one send, never a backlog of old ones. When the queue is full (or a frame is older
than MAX_AGE) the oldest frames are dropped; superseded and dropped frames are counted to the
client in a "dropped" control message, at most every DROPPED_PERIOD (a client that falls
behind is not sent twice the messages). Below the queue, the socket's buffers hold only a few
frames (server/connections.py BoundedWebSockets), so the queue is where a backlog waits.
Control messages (hello, dropped, error) are never dropped. One broadcaster task reads the
twin's snapshots; a slow client never slows it or the other clients.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from fastapi import WebSocket, WebSocketDisconnect
from starlette.exceptions import HTTPException

from .context import SUBPROTOCOL, Context, origin_allowed, websocket_principal
from .models import RecordRow
from .problems import http_problem
from .serialize import fault_json, snapshot_json
from .shapes import as_json

TOPICS = ("state", "faults", "events", "motion", "link", "cell")
#: how often (s) the cell's state is looked at; it is sent when it changed
CELL_PERIOD = 0.25
MAX_RATE = 100.0
MAX_AGE = 1.0  # s: a data frame older than this is dropped rather than sent
#: how long a new connection may take to send its subscription, s
SUBSCRIBE_WAIT = 5.0
#: the shortest time between two "dropped" messages to a client, s (the count sums them)
DROPPED_PERIOD = 1.0
#: topics whose newest message supersedes an unsent older one (each tells what is now; the
#: events and the cell's changes are a history: every one is sent)
LATEST = frozenset({"state", "faults", "motion", "link"})
#: the most events one poll (every 0.5 s) sends: a burst beyond it follows in the next ones
EVENTS_PER_POLL = 1000


@dataclass(eq=False)  # clients are kept in a set by identity
class Client:
    topics: set[str]
    rate_hz: float
    capacity: int
    token_id: int = 0  # whose token opened it (a revoked token closes it)
    frames: deque[tuple[float, str, str]] = field(default_factory=deque)  # (s, topic, JSON)
    control: deque[str] = field(default_factory=deque)
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    seq: int = 0
    dropped: int = 0  # frames superseded or dropped since the last "dropped" message
    dropped_told: float = -DROPPED_PERIOD  # when that was sent (s, monotonic)
    next_state: float = 0.0  # when the next state frame is due (s, monotonic)
    closed: bool = False  # the client went away (its sender stops)
    revoked: bool = False  # its token was revoked: the server closes it

    def offer(self, topic: str, message: str, now: float) -> None:
        """Queue a data frame made at `now` (s, monotonic)."""
        if topic in LATEST:
            for i, (_, queued, _) in enumerate(self.frames):
                if queued == topic:  # not sent yet: the newer one takes its turn at the end
                    del self.frames[i]
                    self.dropped += 1
                    break
        self.frames.append((now, topic, message))
        while len(self.frames) > self.capacity or (self.frames and
                                                   now - self.frames[0][0] > MAX_AGE):
            self.frames.popleft()
            self.dropped += 1
        self.wake.set()


class Broadcaster:
    """Fans the twin's snapshots, faults, events and motions out to the clients."""

    def __init__(self, ctx: Context) -> None:
        self.ctx = ctx
        self.clients: set[Client] = set()
        self._last_seq = -1
        self._last_faults: Any = None
        self._last_motion: Any = None
        self._last_event = 0
        self._last_link = 0.0
        self._last_events_poll = 0.0
        self._last_cell: Any = None
        self._last_cell_poll = 0.0

    def revoke(self, token_id: int) -> int:
        """Close every client whose token was revoked; how many there were."""
        gone = [c for c in self.clients if c.token_id == token_id]
        for client in gone:
            client.revoked = client.closed = True
            client.wake.set()
        return len(gone)

    def message(self, topic: str, data: Any) -> str:
        """A message as JSON text without its seq (added per client by `stamp`)."""
        return json.dumps({"topic": topic, "time": time.time(), "session": self.ctx.session,
                           "data": data}, separators=(",", ":"))

    async def run(self) -> None:
        """Wake on every new snapshot (the twin's reader thread signals this loop), at least
        every 0.5 s for the slower topics."""
        loop = asyncio.get_running_loop()
        fresh = asyncio.Event()

        def wake() -> None:
            loop.call_soon_threadsafe(fresh.set)

        def cell_changed(status: Any) -> None:  # from the cell's thread: every change, so a
            loop.call_soon_threadsafe(self.offer_cell, status)  # short phase is seen too

        self.ctx.twin.on_snapshot(wake)
        self.ctx.cell.on_change(cell_changed)
        while True:
            # asyncio.timeout, not wait_for: in Python 3.11 wait_for may swallow a
            # cancellation that arrives as the event is set (100 times a second here), and
            # the server then hung at shutdown waiting for this task
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.5):
                    await fresh.wait()
            fresh.clear()
            with contextlib.suppress(Exception):  # one bad tick must not end the fan-out
                self.tick(time.monotonic())

    @staticmethod
    def cell_data(status: Any) -> dict[str, Any]:
        """The cell's status as the `cell` topic's data (without its timestamp, so equal
        states compare equal)."""
        cell: dict[str, Any] = as_json(status)
        cell.pop("time")
        return cell

    def offer_cell(self, status: Any) -> None:
        """Send the cell's status to its subscribers if it changed."""
        cell = self.cell_data(status)
        if cell == self._last_cell:
            return
        self._last_cell = cell
        message, now = self.message("cell", cell), time.monotonic()
        for client in list(self.clients):
            if "cell" in client.topics:
                client.offer("cell", message, now)

    def tick(self, now: float) -> None:
        snapshot = self.ctx.twin.snapshot()
        if snapshot is None or not self.clients:
            return
        messages: dict[str, str] = {}
        fresh = snapshot.seq != self._last_seq
        if fresh and any("state" in c.topics and now >= c.next_state for c in self.clients):
            self._last_seq = snapshot.seq  # serialised only when some client is due for it
            messages["state"] = self.message("state", snapshot_json(snapshot))
        faults = snapshot.faults
        if faults != self._last_faults:
            self._last_faults = faults
            messages["faults"] = self.message("faults", [fault_json(f) for f in faults])
        if snapshot.motion != self._last_motion:
            self._last_motion = snapshot.motion
            messages["motion"] = self.message("motion", as_json(snapshot.motion))
        if now - self._last_link >= 1.0:
            self._last_link = now
            messages["link"] = self.message("link", as_json(snapshot.link))
        if now - self._last_events_poll >= 0.5:
            self._last_events_poll = now
            # every event since the last poll (a burst is sent whole, up to EVENTS_PER_POLL
            # a poll); the first poll sends the latest few as a start
            rows = self.ctx.recorder.since("events", self._last_event, EVENTS_PER_POLL) \
                if self._last_event else sorted(self.ctx.recorder.latest("events", 50),
                                                key=lambda r: r["id"])
            if rows:
                self._last_event = rows[-1]["id"]
                messages["events"] = self.message("events", [
                    RecordRow.model_validate(r).model_dump(mode="json") for r in rows])
        if now - self._last_cell_poll >= CELL_PERIOD and any(
                "cell" in c.topics for c in self.clients):
            self._last_cell_poll = now  # what changes without a notice (the record's metrics)
            self.offer_cell(self.ctx.cell.status())
        for client in list(self.clients):
            for topic, message in messages.items():
                if topic not in client.topics:
                    continue
                if topic == "state":  # on a schedule, so the rate is exact on average
                    if now < client.next_state:
                        continue
                    period = 1.0 / client.rate_hz
                    client.next_state = max(client.next_state + period, now - period / 2)
                client.offer(topic, message, now)


async def telemetry(websocket: WebSocket) -> None:
    """The WebSocket endpoint (the token and the origin are checked before the handshake
    completes)."""
    ctx: Context = websocket.app.state.context
    try:
        who = websocket_principal(websocket)
    except HTTPException as refused:  # the handshake answered as REST would: 401 or 429
        await websocket.send_denial_response(http_problem(refused))
        return
    if not origin_allowed(websocket, ctx.settings.cors_origins):
        await websocket.send_denial_response(http_problem(HTTPException(
            403, "a WebSocket from another site's page is refused (its Origin)")))
        return
    # a browser that offered subprotocols (the token among them) closes a socket whose
    # answer names none of them
    await websocket.accept(subprotocol=SUBPROTOCOL if SUBPROTOCOL in
                           websocket.scope.get("subprotocols", ()) else None)
    broadcaster: Broadcaster = websocket.app.state.broadcaster
    client = Client({"state"}, 10.0, ctx.settings.telemetry_queue, who.token_id)
    try:
        try:
            async with asyncio.timeout(SUBSCRIBE_WAIT):
                first = await websocket.receive()
        except TimeoutError:
            raise TimeoutError(f"no subscription within {SUBSCRIBE_WAIT:.0f} s: send "
                               f'{{"subscribe": [topics], "rate_hz": Hz}} first; the '
                               f"hello answers it") from None
        if first["type"] == "websocket.disconnect":
            return  # gone before subscribing: nothing to say
        if first.get("text") is None:
            raise ValueError("the subscription is a JSON text message, not binary")
        request = json.loads(first["text"])
        topics = set(request.get("subscribe", ["state"]))
        rate = float(request.get("rate_hz", 10.0))
        if not topics <= set(TOPICS) or not 0.1 <= rate <= MAX_RATE:
            raise ValueError(f"topics must be among {TOPICS}, rate_hz in [0.1, {MAX_RATE}]")
        client.topics, client.rate_hz = topics, rate
    except (TimeoutError, ValueError, TypeError, AttributeError) as exc:
        reason = str(exc) or type(exc).__name__
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):
            await websocket.send_text(stamp(broadcaster.message("error", reason), 0))
            # 1008 for the silence, 1003 for what was sent; a close reason is <= 123 bytes
            await websocket.close(code=1008 if isinstance(exc, TimeoutError) else 1003,
                                  reason=reason.encode()[:123].decode(errors="ignore"))
        return
    client.control.append(broadcaster.message("hello", {
        "session": ctx.session, "topics": sorted(topics), "rate_hz": rate}))
    snapshot = ctx.twin.snapshot()
    if "faults" in topics and snapshot is not None:  # the active list now, then each change
        client.offer("faults", broadcaster.message("faults", [
            fault_json(f) for f in snapshot.faults]), time.monotonic())
    if "cell" in topics:  # where the cell is now, then every change
        client.offer("cell", broadcaster.message("cell", broadcaster.cell_data(
            ctx.cell.status())), time.monotonic())
    broadcaster.clients.add(client)
    receiver = asyncio.create_task(_drain(websocket, client))
    try:
        while not client.closed:
            if not client.control and not client.frames:
                client.wake.clear()
                await client.wake.wait()
                continue
            if client.dropped and time.monotonic() - client.dropped_told >= DROPPED_PERIOD:
                client.control.append(broadcaster.message("dropped", {"frames": client.dropped}))
                client.dropped, client.dropped_told = 0, time.monotonic()
            message = client.control.popleft() if client.control else client.frames.popleft()[2]
            client.seq += 1
            await websocket.send_text(stamp(message, client.seq))
        if client.revoked:
            await websocket.close(code=1008, reason="token revoked")
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        broadcaster.clients.discard(client)
        receiver.cancel()


def stamp(message: str, seq: int) -> str:
    """The message's JSON with this connection's seq added as the first field."""
    return f'{{"seq":{seq},{message[1:]}'


async def _drain(websocket: WebSocket, client: Client) -> None:
    """Read (and ignore) what the client sends, to notice when it goes away; then wake its
    sender to end."""
    try:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):
            while True:
                await websocket.receive_text()
    finally:
        client.closed = True
        client.wake.set()
