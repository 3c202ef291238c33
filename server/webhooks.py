"""Webhooks: the MES is told when a piece is done and when a job is complete, without polling.

Each event is POSTed as JSON to every configured URL:
`{"id", "event", "time", "data"}` where event is `piece.done` (data: the piece's record, as
`GET /cell/parts` gives it) or `job.completed` (data: the job, as `GET /cell/jobs/{id}`).
Signed with the shared secret (HMAC-SHA256) over the timestamp and the body, as
`X-Armtwin-Signature: t=<epoch s>,v1=<hex>` of `f"{t}.{body}"`, so a receiver checks who sent
it and refuses a replay of an old one; `X-Armtwin-Event` and `X-Armtwin-Delivery` (the
event's id, the same on every retry: a receiver drops a duplicate) name it.

A delivery is done on any 2xx answer. Otherwise (an error status, a refused connection, no
answer in `timeout` s) it is tried again after 1, 2, 4, ... s (`first_delay` doubled, at most
`max_delay`), up to `attempts` times, then given up; each give-up is recorded as a `webhook`
event. One sender thread posts them one at a time, in order of their due time (a delivery
waiting out its backoff lets later ones go first: the body's `time` orders them); the cell
never waits for it: at most `queue` deliveries wait, the oldest dropped (and recorded)
beyond that.
"""

from __future__ import annotations

import hashlib
import hmac
import itertools
import json
import threading
import time
import urllib.error
import urllib.request
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from twin.cell.job import Job
from twin.cell.ledger import Ledger
from twin.cell.piece import Piece
from twin.record.store import Recorder

from .shapes import as_json

#: records a delivery given up or dropped (the message; the server's recorder)
Say = Callable[[str], object]


def signature(secret: str, timestamp: int, body: bytes) -> str:
    """The X-Armtwin-Signature header's value for `body` sent at `timestamp` (epoch s)."""
    mac = hmac.new(secret.encode(), f"{timestamp}.".encode() + body, hashlib.sha256)
    return f"t={timestamp},v1={mac.hexdigest()}"


@dataclass
class _Delivery:
    url: str
    event: str
    id: str
    body: bytes
    attempt: int = 0
    due: float = 0.0  # monotonic s
    last_error: str = ""


class Webhooks:
    """Posts events to `urls` from one thread of its own; `say` records a give-up or a
    drop (the recorder's event)."""

    def __init__(self, urls: tuple[str, ...], secret: str, say: Say, *, attempts: int = 6,
                 first_delay: float = 1.0, max_delay: float = 30.0, timeout: float = 5.0,
                 queue: int = 1000) -> None:
        self.urls, self.secret, self.say = urls, secret, say
        self.attempts, self.first_delay, self.max_delay = attempts, first_delay, max_delay
        self.timeout, self.limit = timeout, queue
        self.delivered = 0  # counters for /metrics
        self.retried = 0
        self.failed = 0
        self._queue: deque[_Delivery] = deque()
        self._wake = threading.Condition()
        self._closing = False
        self._ids = itertools.count(1)
        self._thread = threading.Thread(target=self._run, name="webhooks", daemon=True)
        self._thread.start()

    def send(self, event: str, data: dict[str, Any]) -> None:
        """Queue `event` for every URL (never blocks, never raises for the network)."""
        delivery_id = f"{uuid.uuid4().hex[:16]}-{next(self._ids)}"
        body = json.dumps({"id": delivery_id, "event": event, "time": time.time(),
                           "data": data}, separators=(",", ":")).encode()
        dropped = []
        with self._wake:
            for url in self.urls:
                self._queue.append(_Delivery(url, event, delivery_id, body))
                while len(self._queue) > self.limit:
                    dropped.append(self._queue.popleft())
            self.failed += len(dropped)  # (counted under the lock: the sender counts too)
            self._wake.notify()
        for old in dropped:
            self.say(f"{old.event} {old.id} to {old.url} dropped: more than {self.limit} "
                     f"deliveries waiting")

    def close(self, timeout: float = 2.0) -> None:
        """Stop the sender (what waits is not sent)."""
        with self._wake:
            self._closing = True
            self._wake.notify()
        self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            with self._wake:
                while not self._closing:
                    now = time.monotonic()
                    due = [d for d in self._queue if d.due <= now]
                    if due:
                        break
                    wait = min((d.due for d in self._queue), default=now + 60) - now
                    self._wake.wait(max(wait, 0.001))
                if self._closing:
                    return
                delivery = min(due, key=lambda d: d.due)
                self._queue.remove(delivery)
            self._post(delivery)

    def _post(self, delivery: _Delivery) -> None:
        delivery.attempt += 1
        request = urllib.request.Request(delivery.url, data=delivery.body, method="POST",
                                         headers={
            "Content-Type": "application/json", "User-Agent": "armtwin-webhooks",
            "X-Armtwin-Event": delivery.event, "X-Armtwin-Delivery": delivery.id,
            "X-Armtwin-Signature": signature(self.secret, int(time.time()), delivery.body)})
        try:
            with urllib.request.urlopen(request, timeout=self.timeout) as answer:
                if 200 <= answer.status < 300:
                    self.delivered += 1
                    return
                delivery.last_error = f"HTTP {answer.status}"
        except urllib.error.HTTPError as exc:
            delivery.last_error = f"HTTP {exc.code}"
        except (OSError, ValueError) as exc:  # refused, unreachable, timed out, bad answer
            delivery.last_error = str(getattr(exc, "reason", exc))
        if delivery.attempt >= self.attempts:
            with self._wake:
                self.failed += 1
            self.say(f"{delivery.event} {delivery.id} to {delivery.url} given up after "
                     f"{delivery.attempt} attempts: {delivery.last_error}")
            return
        self.retried += 1
        delivery.due = time.monotonic() + min(self.first_delay * 2.0 ** (delivery.attempt - 1),
                                              self.max_delay)
        with self._wake:
            self._queue.append(delivery)


def announce(ledger: Ledger, recorder: Recorder, hooks: Webhooks | None) -> None:
    """Record each job's completion as a `job` event, and post both kinds of event to the
    webhooks (if any) as the API shows them."""

    def piece_done(piece: Piece) -> None:
        if hooks is not None:
            hooks.send("piece.done", as_json(piece))

    def job_completed(job: Job) -> None:
        recorder.event("job", "cell", f"job {job.id!r} complete: {job.wanted} pieces done",
                       job=job.id)
        if hooks is not None:
            hooks.send("job.completed", as_json(job))

    ledger.on_done(piece_done, job_completed)
