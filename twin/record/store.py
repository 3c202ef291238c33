"""The recorder: what the twin saw and did, in SQLite (the embedded default).

Tables: events, faults, commands, motions (plan and outcome), telemetry (down-sampled to
`telemetry_hz`, kept for `retention_s`) and health (each asset's samples, twin/health/: kept,
as the trends they show outlive the telemetry). One writer thread owns the connection and commits in
batches; every `record` call returns a Receipt whose `wait()` is true once the row is
committed. The database runs in WAL mode with synchronous=NORMAL: a process crash (kill -9)
loses nothing that was committed (power loss may lose the last batch; `durable=True` uses
synchronous=FULL for that). Readers use their own connections, never blocking the writer.

Storage trouble never ends the writer: a batch that SQLite refuses (a full disk, an I/O
error) is rolled back and counted as lost, `failure` says why until a batch commits again,
and the queue is bounded (MAX_QUEUED rows; what does not fit is counted as dropped). What
was committed before stays.
"""

from __future__ import annotations

import json
import queue
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..clock import REAL, Clock
from ..errors import InvalidInput
from .database import open_database

#: the record's schema, step by step (twin/record/database.py)
SCHEMA = ("""
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, kind TEXT NOT NULL, source TEXT NOT NULL,
    message TEXT NOT NULL, data TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS faults (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, fault_id INTEGER NOT NULL, code TEXT NOT NULL,
    action TEXT NOT NULL, severity TEXT NOT NULL, count INTEGER NOT NULL,
    message TEXT NOT NULL, data TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS commands (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, name TEXT NOT NULL, source TEXT NOT NULL,
    params TEXT NOT NULL, result TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS motions (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, motion_id INTEGER NOT NULL,
    profile TEXT NOT NULL, duration REAL NOT NULL, outcome TEXT NOT NULL,
    reason TEXT NOT NULL, plan TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS telemetry (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, data TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS events_t ON events (t);
CREATE INDEX IF NOT EXISTS faults_t ON faults (t);
CREATE INDEX IF NOT EXISTS commands_t ON commands (t);
CREATE INDEX IF NOT EXISTS motions_t ON motions (t);
CREATE INDEX IF NOT EXISTS telemetry_t ON telemetry (t);
""", """
CREATE TABLE health (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, asset TEXT NOT NULL, n INTEGER NOT NULL,
    data TEXT NOT NULL);
CREATE INDEX health_asset ON health (asset, id);
""")
TABLES = ("events", "faults", "commands", "motions", "telemetry", "health")
#: rows committed per transaction at most
BATCH = 512
#: rows waiting for the writer at most (beyond, new rows are dropped and counted)
MAX_QUEUED = 20_000


@dataclass
class Receipt:
    """Set once the row is committed; `id` is its rowid."""

    _done: threading.Event = field(default_factory=threading.Event)
    id: int | None = None
    error: str = ""  # why the row was not written (set, and done, when it was lost)

    def wait(self, timeout: float | None = None) -> bool:
        """True once the row is committed; False if it was lost or `timeout` passed."""
        return self._done.wait(timeout) and not self.error


class Recorder:
    """Asynchronous, batched SQLite writer with a small query API."""

    def __init__(self, path: Path | str, *, telemetry_hz: float = 10.0,
                 retention_s: float = 7 * 24 * 3600.0, durable: bool = False,
                 clock: Clock = REAL) -> None:
        if not telemetry_hz > 0 or not retention_s > 0:
            raise InvalidInput("telemetry_hz and retention_s must be positive")
        self.path = Path(path)
        self.telemetry_hz = telemetry_hz
        self.retention_s = retention_s
        self.clock = clock
        self._last_telemetry = -float("inf")
        self._queue: queue.Queue[tuple[str, tuple[Any, ...], Receipt] | None] = \
            queue.Queue(MAX_QUEUED)
        self.failure = ""  # why the last batch failed; empty once one commits again
        self.lost = 0  # rows SQLite refused
        self.dropped = 0  # rows that found the queue full
        self._writer = open_database(self.path, SCHEMA,
                                     synchronous="FULL" if durable else "NORMAL")
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _connect(self) -> sqlite3.Connection:
        connection = sqlite3.connect(self.path, timeout=10.0, check_same_thread=False)
        connection.execute("PRAGMA journal_mode=WAL")
        return connection

    # -- writing ------------------------------------------------------------------------------

    def _put(self, table: str, row: tuple[Any, ...]) -> Receipt:
        receipt = Receipt()
        try:
            self._queue.put_nowait((table, row, receipt))
        except queue.Full:
            self.dropped += 1
            receipt.error = "the recorder's queue is full"
            receipt._done.set()
        return receipt

    def event(self, kind: str, source: str, message: str, /, **data: Any) -> Receipt:
        """An event; `data` may use any key (the parameters are positional only)."""
        return self._put("events", (self.clock.wall(), kind, source, message, json.dumps(data)))

    def fault(self, fault_id: int, code: str, action: str, severity: str, count: int,
              message: str, /, **data: Any) -> Receipt:
        """action: "raised", "repeated", "acknowledged", "reset"; the fault's details in
        `data` may use any key, "fault" and "code" included (positional parameters)."""
        return self._put("faults", (self.clock.wall(), fault_id, code, action, severity, count,
                                    message, json.dumps(data)))

    def command(self, name: str, source: str, params: dict[str, Any], result: str) -> Receipt:
        return self._put("commands", (self.clock.wall(), name, source, json.dumps(params), result))

    def motion(self, motion_id: int, profile: str, duration: float, outcome: str, reason: str,
               plan: dict[str, Any]) -> Receipt:
        """outcome: "succeeded", "aborted", "preempted", "cancelled"; plan: a summary."""
        return self._put("motions", (self.clock.wall(), motion_id, profile, duration, outcome,
                                     reason, json.dumps(plan)))

    def telemetry(self, t: float, data: dict[str, Any]) -> Receipt | None:
        """Record one telemetry sample taken at `t` (the recorder's clock: wall, epoch s, as
        every table's t) unless it comes sooner than 1 / telemetry_hz after the last one (then
        None: down-sampled away)."""
        if t - self._last_telemetry < 1.0 / self.telemetry_hz:
            return None
        self._last_telemetry = t
        return self._put("telemetry", (t, json.dumps(data)))

    def health(self, asset: str, n: int, data: dict[str, Any]) -> Receipt:
        """An asset's `n`th sample since its maintenance (n = 0: the maintenance itself), its
        metrics and counters in `data` (twin/health/monitor.py)."""
        return self._put("health", (self.clock.wall(), asset, n, json.dumps(data)))

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until everything queued so far is committed."""
        return self._put("flush", ()).wait(timeout)

    def close(self) -> None:
        self._queue.put(None)  # waits for room: close() comes after the producers stop
        self._thread.join(timeout=10.0)
        self._writer.close()

    def _run(self) -> None:
        columns = {
            "events": "t, kind, source, message, data",
            "faults": "t, fault_id, code, action, severity, count, message, data",
            "commands": "t, name, source, params, result",
            "motions": "t, motion_id, profile, duration, outcome, reason, plan",
            "telemetry": "t, data",
            "health": "t, asset, n, data",
        }
        last_prune = -float("inf")  # the first batch with telemetry prunes
        stopping = False
        while not stopping:
            items = [self._queue.get()]
            while len(items) < BATCH:
                try:
                    items.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            stopping = None in items  # close() queues None last
            batch = [item for item in items if item is not None]
            try:
                with self._writer:  # one transaction: committed whole, or rolled back
                    for table, row, receipt in batch:
                        if table == "flush":
                            continue
                        marks = ", ".join("?" * len(row))
                        cursor = self._writer.execute(
                            f"INSERT INTO {table} ({columns[table]}) VALUES ({marks})", row)
                        receipt.id = cursor.lastrowid
                    now = self.clock.now()
                    # the retention bounds what this recorder writes: one that only reads
                    # (a scenario's record opened afterwards, on the wall clock, its rows
                    # dated from the virtual epoch) deletes nothing
                    if now - last_prune > 60.0 and any(t == "telemetry" for t, _, _ in batch):
                        last_prune = now
                        self._writer.execute("DELETE FROM telemetry WHERE t < ?",
                                             (self.clock.wall() - self.retention_s,))
                self.failure = ""
            except sqlite3.Error as exc:
                self.failure = f"{type(exc).__name__}: {exc}"
                rows = [r for t, _, r in batch if t != "flush"]
                self.lost += len(rows)
                for receipt in rows:
                    receipt.error, receipt.id = self.failure, None
                if not stopping:
                    self.clock.sleep(0.05)  # a full disk stays full for a while: do not spin
            for _, _, receipt in batch:
                receipt._done.set()

    # -- reading ------------------------------------------------------------------------------

    def latest(self, table: str, n: int = 100, offset: int = 0,
               before_id: int | None = None) -> list[dict[str, Any]]:
        """The newest n rows of a table, newest first, after skipping `offset`; with
        `before_id`, only rows older than that id (keyset paging: the next page starts
        before the last id of this one, at the cost of one index seek)."""
        if before_id is None:
            return self._query(table, "ORDER BY id DESC LIMIT ? OFFSET ?", (n, offset))
        return self._query(table, "WHERE id < ? ORDER BY id DESC LIMIT ? OFFSET ?",
                           (before_id, n, offset))

    def since(self, table: str, after_id: int, limit: int = 1000) -> list[dict[str, Any]]:
        """The rows newer than `after_id`, oldest first, at most `limit` (a follower's
        read: none is skipped however fast they come)."""
        return self._query(table, "WHERE id > ? ORDER BY id LIMIT ?", (after_id, limit))

    def between(self, table: str, t0: float, t1: float, limit: int = 10_000,
                offset: int = 0, after_id: int | None = None) -> list[dict[str, Any]]:
        """Rows with t0 <= t <= t1, oldest first, paged by limit and offset, and with
        `after_id` only rows newer than that id (keyset paging)."""
        return self._query(table, "WHERE t BETWEEN ? AND ? AND id > ? ORDER BY id "
                           "LIMIT ? OFFSET ?", (t0, t1, 0 if after_id is None else after_id,
                                                limit, offset))

    def health_history(self, asset: str, first: int, last: int
                       ) -> tuple[dict[str, Any] | None, list[dict[str, Any]],
                                  list[dict[str, Any]]]:
        """An asset's record since its last maintenance: that row (None if none), its first
        `first` samples and its last `last`, oldest first."""
        mark = self._query("health", "WHERE asset = ? AND n = 0 ORDER BY id DESC LIMIT 1",
                           (asset,))
        after = mark[0]["id"] if mark else 0
        head = self._query("health", "WHERE asset = ? AND id > ? ORDER BY id LIMIT ?",
                           (asset, after, first))
        tail = self._query("health", "WHERE asset = ? AND id > ? ORDER BY id DESC LIMIT ?",
                           (asset, after, last))
        return (mark[0] if mark else None), head, tail[::-1]

    def _query(self, table: str, clause: str, args: tuple[Any, ...]) -> list[dict[str, Any]]:
        if table not in TABLES:
            raise InvalidInput(f"unknown table {table!r}; choose one of {', '.join(TABLES)}")
        if any(isinstance(a, int) and not 0 <= a < 2**63 for a in args):
            raise InvalidInput("limits and offsets must be in [0, 2^63)")
        connection = self._connect()
        try:
            connection.row_factory = sqlite3.Row
            rows = connection.execute(f"SELECT * FROM {table} {clause}", args).fetchall()
        finally:
            connection.close()
        out = []
        for row in rows:
            record = dict(row)
            for key in ("data", "params", "plan"):
                if key in record:
                    record[key] = json.loads(record[key])
            out.append(record)
        return out
