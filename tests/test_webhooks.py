"""Webhooks for the MES against a real HTTP receiver on loopback (the standard library's
server in a thread): signed, retried with backoff, given up and recorded, never holding the
cell; the ledger's piece-done and job-complete announcements through them; the settings
that refuse a webhook without a secret, a URL that is not http(s), and the secret as a flag.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import itertools
import json
import sqlite3
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from server.settings import Settings
from server.webhooks import Webhooks, announce
from twin.cell.ledger import Ledger
from twin.errors import InvalidInput
from twin.record.store import Recorder

from .served import free_port

SECRET = "a-webhook-secret-of-the-mes"


class Receiver:
    """An HTTP server that keeps each POST (its arrival time, headers, body) and answers
    the status codes `answers` gives in turn (then 204)."""

    def __init__(self, answers: list[int] | None = None) -> None:
        self.calls: list[tuple[float, dict[str, str], bytes]] = []
        self.answers = list(answers or [])
        self.arrived = threading.Condition()
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # (the standard library's name)
                body = self.rfile.read(int(self.headers["Content-Length"]))
                status = receiver.answers.pop(0) if receiver.answers else 204
                with receiver.arrived:  # (before the answer: the sender's next post waits
                    # for it, so the calls are kept in the order they were sent)
                    receiver.calls.append((time.monotonic(), dict(self.headers), body))
                    receiver.arrived.notify_all()
                self.send_response(status)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *_: object) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_port}/hook"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def wait(self, count: int, timeout: float = 20.0) -> list[tuple[float, dict[str, str], bytes]]:
        with self.arrived:
            assert self.arrived.wait_for(lambda: len(self.calls) >= count, timeout), self.calls
            return list(self.calls)

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver():
    server = Receiver()
    yield server
    server.close()


def until(predicate, timeout: float = 10.0) -> bool:
    """Wait for the sender's own count (it counts once the answer is read: after the
    receiver has the call)."""
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)
    return predicate()


def verified(headers: dict[str, str], body: bytes, secret: str = SECRET) -> bool:
    """The receiver's check, written from docs/server.md: HMAC-SHA256 of "t.body"."""
    fields = dict(part.split("=", 1) for part in headers["X-Armtwin-Signature"].split(","))
    expected = hmac.new(secret.encode(), fields["t"].encode() + b"." + body,
                        hashlib.sha256).hexdigest()
    return hmac.compare_digest(expected, fields["v1"]) and \
        abs(time.time() - int(fields["t"])) < 300


def test_an_event_is_posted_signed_to_every_url(receiver):
    other = Receiver()
    said: list[str] = []
    hooks = Webhooks((receiver.url, other.url), SECRET, said.append)
    try:
        hooks.send("piece.done", {"id": 1001, "status": "placed"})
        for server in (receiver, other):
            ((_, headers, body),) = server.wait(1)
            sent = json.loads(body)
            assert (sent["event"], sent["data"]) == ("piece.done", {"id": 1001,
                                                                    "status": "placed"})
            assert headers["X-Armtwin-Event"] == "piece.done"
            assert headers["X-Armtwin-Delivery"] == sent["id"]
            assert headers["Content-Type"] == "application/json"
            assert verified(headers, body)
            assert not verified(headers, body, secret="another-secret-entirely")
            assert not verified(headers, body.replace(b"placed", b"failed"))  # tampered
        assert until(lambda: hooks.delivered == 2) and not said
    finally:
        hooks.close()
        other.close()


def test_a_failing_receiver_is_retried_with_backoff_under_one_delivery_id():
    receiver = Receiver([500, 503])
    hooks = Webhooks((receiver.url,), SECRET, [].append, first_delay=0.2)
    try:
        hooks.send("job.completed", {"id": "MES-1"})
        calls = receiver.wait(3)
        assert len({headers["X-Armtwin-Delivery"] for _, headers, _ in calls}) == 1
        gaps = [b[0] - a[0] for a, b in itertools.pairwise(calls)]
        assert gaps[0] >= 0.2 and gaps[1] >= 0.4, gaps  # doubled after each failure
        assert all(verified(h, b) for _, h, b in calls)  # signed afresh, still valid
        assert until(lambda: hooks.delivered == 1)
        assert (hooks.retried, hooks.failed) == (2, 0)
    finally:
        hooks.close()
        receiver.close()


def test_an_unreachable_receiver_is_given_up_and_said_and_the_sender_goes_on(receiver):
    said: list[str] = []
    dead = f"http://127.0.0.1:{free_port()}/hook"  # nothing listens there
    hooks = Webhooks((dead,), SECRET, said.append, attempts=3, first_delay=0.05)
    try:
        hooks.send("piece.done", {"id": 7})
        assert until(lambda: bool(said))
        assert len(said) == 1 and "given up after 3 attempts" in said[0], said
        assert dead in said[0] and (hooks.failed, hooks.retried) == (1, 2)
        hooks.urls = (receiver.url,)  # the next event still goes
        hooks.send("piece.done", {"id": 8})
        assert json.loads(receiver.wait(1)[0][2])["data"] == {"id": 8}
    finally:
        hooks.close()


def test_beyond_its_queue_the_oldest_delivery_is_dropped_and_said():
    said: list[str] = []
    hooks = Webhooks((f"http://127.0.0.1:{free_port()}/hook",), SECRET, said.append,
                     queue=3, first_delay=60)
    try:
        for piece in range(6):
            hooks.send("piece.done", {"id": piece})
        drops = [s for s in said if "dropped" in s]
        assert len(drops) >= 2 and all("more than 3 deliveries waiting" in s for s in drops)
    finally:
        hooks.close()


def test_a_jobs_pieces_and_its_completion_are_announced_and_recorded(tmp_path, receiver):
    recorder = Recorder(tmp_path / "twin.db")
    ledger = Ledger(tmp_path / "cell.db")
    hooks = Webhooks((receiver.url,), SECRET, lambda s: recorder.event("webhook", "server", s))
    try:
        announce(ledger, recorder, hooks)
        ledger.submit_job("MES-7", [(1, "blank"), (2, "scrap")])
        for piece_id in (1, 2):
            ledger.enter(piece_id, "unknown", 0.1)
        ledger.update(1, status="placed", destination="output", cycle_time=5.0)
        ledger.update(1, peak_force=4.2)  # not a new final status: said nothing more
        ledger.update(2, status="scrapped", destination="scrap-A:0", rack="scrap-A", slot=0)
        calls = receiver.wait(3)
        events = [json.loads(body) for _, _, body in calls]
        assert [e["event"] for e in events] == ["piece.done", "piece.done", "job.completed"]
        assert [(e["data"]["id"], e["data"]["status"], e["data"]["destination_kind"])
                for e in events[:2]] == [(1, "placed", "output"), (2, "scrapped", "rack")]
        job = events[2]["data"]
        assert (job["id"], job["complete"], job["done"]) == ("MES-7", True, 2)
        assert job["completed"] is not None and ledger.job("MES-7").completed is not None
        ledger.update(2, status="scrapped", destination="scrap-A:0")  # finished again
        time.sleep(0.3)
        assert [json.loads(b)["event"] for _, _, b in receiver.calls].count(
            "job.completed") == 1  # a job completes once
        recorder.flush()
        with contextlib.closing(sqlite3.connect(tmp_path / "twin.db")) as db:
            said = [m for (m,) in db.execute("SELECT message FROM events WHERE kind = 'job'")]
        assert said == ["job 'MES-7' complete: 2 pieces done"]
    finally:
        hooks.close()
        ledger.close()
        recorder.close()


@pytest.mark.parametrize(("environ", "argv", "error"), [
    ({"ARMTWIN_WEBHOOKS": "http://mes.local/hook"}, [], "ARMTWIN_WEBHOOK_SECRET"),
    ({"ARMTWIN_WEBHOOKS": "http://mes.local/hook", "ARMTWIN_WEBHOOK_SECRET": "short"}, [],
     "16+ characters"),
    ({"ARMTWIN_WEBHOOK_SECRET": SECRET}, ["--webhooks", "file:///etc/passwd"],
     "not an http(s) URL"),
    ({}, ["--webhook-secret", SECRET], "would show the secret in `ps`"),
])
def test_bad_webhook_settings_are_refused(environ, argv, error):
    with pytest.raises(InvalidInput, match=error.replace("(", r"\(").replace(")", r"\)")
                       .replace("+", r"\+")):
        Settings.load(argv, environ)


def test_webhook_settings_are_read_from_flags_and_the_environment():
    settings = Settings.load(["--webhooks", "http://mes.local/a, https://plc.local/b"],
                             {"ARMTWIN_WEBHOOK_SECRET": SECRET})
    assert settings.webhooks == ("http://mes.local/a", "https://plc.local/b")
    assert settings.webhook_secret == SECRET
