"""The cell's accounting in SQLite: every piece that entered the cell and what became of it,
one record each (a line's id may come again: its numbering restarts with the line, and the
newest record with an id is that piece's), the MES jobs, and what lies in the scrap racks.
It survives a restart (WAL, one commit per change), so counts and rack contents carry over.
A write that fails (a full disk) raises StorageError and is kept in memory, in order, until
`retry()` writes it: nothing already committed is lost, and the piece's final status is
written once space returns. A piece's record and its statuses: twin/cell/piece.py.
"""

from __future__ import annotations

import dataclasses
import json
import sqlite3
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..clock import REAL, Clock
from ..errors import Conflict, InvalidInput, StorageError
from ..record.database import add_column, open_database
from .job import AT_END, AT_END_DEFAULT, KINDS, Job, JobPiece
from .piece import STATUSES, Metrics, Piece

#: the pieces table's columns before each piece had a record of its own
_OLD_COLUMNS = ("id, entered, finished, status, reported, expected, sorted_as, flags, reason, "
                "destination, rack, slot, emptied, size, thickness, attempts, retries, "
                "peak_force, cycle_time")
#: the ledger's schema, step by step (twin/record/database.py): the first as it began, then what
#: was added since
_SCHEMA = (
    """CREATE TABLE IF NOT EXISTS pieces (
        id INTEGER PRIMARY KEY, entered REAL NOT NULL, finished REAL, status TEXT NOT NULL,
        reported TEXT NOT NULL, expected TEXT, sorted_as TEXT, flags TEXT NOT NULL DEFAULT '',
        reason TEXT NOT NULL DEFAULT '', destination TEXT NOT NULL DEFAULT '',
        rack TEXT, slot INTEGER, emptied INTEGER NOT NULL DEFAULT 0, size REAL,
        thickness REAL, attempts INTEGER NOT NULL DEFAULT 0,
        retries INTEGER NOT NULL DEFAULT 0, peak_force REAL, cycle_time REAL);
    CREATE TABLE IF NOT EXISTS jobs (
        id TEXT PRIMARY KEY, created REAL NOT NULL, pieces TEXT NOT NULL);
    CREATE TABLE IF NOT EXISTS job_pieces (
        job TEXT NOT NULL, piece INTEGER NOT NULL, kind TEXT NOT NULL,
        PRIMARY KEY (job, piece));
    CREATE INDEX IF NOT EXISTS job_pieces_piece ON job_pieces (piece)""",
    add_column("jobs", "at_end", "TEXT NOT NULL DEFAULT 'run_on'"),  # what a job's end does
    add_column("jobs", "count", "INTEGER"),  # a job that takes the next N pieces
    # a record of its own per piece: a line's id may come again (a restarted line)
    f"""CREATE TABLE pieces_by_record (
        record INTEGER PRIMARY KEY AUTOINCREMENT, id INTEGER NOT NULL, entered REAL NOT NULL,
        finished REAL, status TEXT NOT NULL, reported TEXT NOT NULL, expected TEXT,
        sorted_as TEXT, flags TEXT NOT NULL DEFAULT '', reason TEXT NOT NULL DEFAULT '',
        destination TEXT NOT NULL DEFAULT '', rack TEXT, slot INTEGER,
        emptied INTEGER NOT NULL DEFAULT 0, size REAL, thickness REAL,
        attempts INTEGER NOT NULL DEFAULT 0, retries INTEGER NOT NULL DEFAULT 0,
        peak_force REAL, cycle_time REAL);
    INSERT INTO pieces_by_record ({_OLD_COLUMNS}) SELECT {_OLD_COLUMNS} FROM pieces
        ORDER BY entered, id;
    DROP TABLE pieces;
    ALTER TABLE pieces_by_record RENAME TO pieces;
    CREATE INDEX pieces_id ON pieces (id, record)""",
    add_column("jobs", "cancelled", "REAL"),  # when the MES cancelled it (epoch s)
    add_column("jobs", "cancelled_by", "TEXT NOT NULL DEFAULT ''"),
    add_column("jobs", "completed", "REAL"),  # when its last piece was done (epoch s)
)
#: the newest record with a line's id (an SQL condition on one parameter: the id)
_NEWEST = "record = (SELECT MAX(record) FROM pieces WHERE id = ?)"

#: the record's columns (the derived fields are not columns)
_FIELDS = tuple(f.name for f in dataclasses.fields(Piece) if f.init)


#: what the newest job that lists a piece (the parameter: its id), not cancelled, says it is
_EXPECTED = ("SELECT p.kind FROM job_pieces p JOIN jobs j ON j.id = p.job WHERE p.piece = ? AND "
             "p.kind != 'marked' AND j.cancelled IS NULL ORDER BY p.rowid DESC LIMIT 1")
#: a new piece claimed by the oldest job that takes the next N pieces and has room ({new}:
#: whether the piece's record was new)
_CLAIM = ("INSERT OR IGNORE INTO job_pieces (job, piece, kind) SELECT j.id, ?, 'marked' FROM "
          "jobs j WHERE {new} AND j.count IS NOT NULL AND j.cancelled IS NULL AND "
          "(SELECT COUNT(*) FROM job_pieces p "
          "WHERE p.job = j.id) < j.count ORDER BY j.created, j.rowid LIMIT 1")


class Ledger:
    """The accounting database (thread-safe: the sequencer writes, the API reads)."""

    def __init__(self, path: Path, clock: Clock = REAL) -> None:
        """clock: dates the record (its wall time)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        self.clock = clock
        self._lock = threading.Lock()
        self._db = open_database(path, _SCHEMA, isolation_level=None)
        self._pending: list[tuple[str, tuple[Any, ...]]] = []  # writes not yet committed
        self._on_done: list[Callable[[Piece], None]] = []
        self._on_complete: list[Callable[[Job], None]] = []

    def on_done(self, piece: Callable[[Piece], None], job: Callable[[Job], None]) -> None:
        """Call `piece` with each piece's record when it gets its final status, and `job`
        with each job when its last piece is done (once: the job's `completed` is stamped);
        in the writer's thread, after the write (a write that waits for disk space says
        nothing when it lands)."""
        self._on_done.append(piece)
        self._on_complete.append(job)

    @property
    def pending(self) -> int:
        """Writes that failed and wait for `retry()`."""
        return len(self._pending)

    def retry(self) -> None:
        """Write what failed before, in order; StorageError if the disk still refuses."""
        with self._lock:
            self._flush()

    def _flush(self) -> int:
        """Write the pending writes in order; the last one's row count (0 for none)."""
        count = 0
        while self._pending:
            sql, args = self._pending[0]
            try:
                count = self._db.execute(sql, args).rowcount
            except sqlite3.OperationalError as exc:
                raise StorageError(f"the cell's record cannot be written ({exc}); "
                                   f"{len(self._pending)} changes wait", reason=str(exc)
                                   ) from None
            self._pending.pop(0)
        return count

    def _write(self, sql: str, args: tuple[Any, ...]) -> int:
        """One write after every pending one (call with the lock); its row count. On a
        failure the write joins the pending ones and StorageError is raised."""
        if not self._pending:
            try:
                return self._db.execute(sql, args).rowcount
            except sqlite3.OperationalError:
                pass
        self._pending.append((sql, args))
        return self._flush()  # raises the StorageError, or writes everything if space came

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # -- pieces ----------------------------------------------------------------------------------

    def enter(self, piece_id: int, reported: str, size: float) -> Piece:
        """A piece seen at the station; an id seen before keeps its record (the same piece
        again: see `enter_again` for a new one with that id). A new piece is claimed by the
        oldest job that takes the next N pieces and has room."""
        return self._enter(piece_id, reported, size, "", again=False)

    def enter_again(self, piece_id: int, reported: str, size: float, note: str) -> Piece:
        """A new piece with an id recorded before (the operator says so): a record of its
        own, `note` its reason, and the earlier piece's record stays as it was."""
        return self._enter(piece_id, reported, size, note, again=True)

    def _enter(self, piece_id: int, reported: str, size: float, note: str, again: bool
               ) -> Piece:
        with self._lock:
            try:
                new = self._write(
                    "INSERT INTO pieces (id, entered, status, reported, size, reason, "
                    f"expected) SELECT ?, ?, 'in_cell', ?, ?, ?, ({_EXPECTED}) WHERE "
                    "? OR NOT EXISTS (SELECT 1 FROM pieces WHERE id = ?)",
                    (piece_id, self.clock.wall(), reported, size, note, piece_id, again,
                     piece_id))
            except StorageError:  # the insert waits for space: its claim waits right behind
                # it, on its row count then (SQLite's changes(): the last completed write's)
                self._pending.append((_CLAIM.format(new="changes() > 0"), (piece_id,)))
                raise
            if new:
                self._write(_CLAIM.format(new="1"), (piece_id,))
        return self.piece(piece_id)

    def update(self, piece_id: int, **fields: Any) -> Piece:
        """Change a piece's fields (status, reason, destination, ...); a final status stamps
        the finish time."""
        unknown = set(fields) - set(_FIELDS)
        if unknown:
            raise InvalidInput(f"unknown piece fields {sorted(unknown)}")
        if "status" in fields and fields["status"] not in STATUSES:
            raise InvalidInput(f"status must be one of {STATUSES}")
        if fields.get("status") in ("placed", "scrapped", "failed"):
            fields.setdefault("finished", self.clock.wall())
        columns = ", ".join(f"{k} = ?" for k in fields)
        with self._lock:
            self._write(f"UPDATE pieces SET {columns} WHERE {_NEWEST}",
                        (*fields.values(), piece_id))
        record = self.piece(piece_id)
        if "finished" in fields:
            for call in self._on_done:
                call(record)
            self._complete(piece_id)
        return record

    def _complete(self, piece_id: int) -> None:
        """Stamp and announce the jobs that list the piece and are complete now."""
        with self._lock:
            listing = [r[0] for r in self._db.execute(
                "SELECT DISTINCT j.id FROM jobs j JOIN job_pieces p ON p.job = j.id WHERE "
                "p.piece = ? AND j.cancelled IS NULL AND j.completed IS NULL", (piece_id,))]
        for job_id in listing:
            job = self.job(job_id)
            if not job.complete:
                continue
            stamp = self.clock.wall()
            with self._lock:
                if not self._write("UPDATE jobs SET completed = ? WHERE id = ? AND completed "
                                   "IS NULL", (stamp, job_id)):
                    continue
            for call in self._on_complete:
                call(dataclasses.replace(job, completed=stamp))

    def piece(self, piece_id: int) -> Piece:
        with self._lock:
            row = self._db.execute(f"SELECT {', '.join(_FIELDS)} FROM pieces WHERE {_NEWEST}",
                                   (piece_id,)).fetchone()
        if row is None:
            raise InvalidInput(f"no piece {piece_id} in the cell's record")
        return Piece(*row)

    def history(self, limit: int = 100, offset: int = 0,
                status: str | None = None) -> list[Piece]:
        """Records, newest first."""
        if status is not None and status not in STATUSES:
            raise InvalidInput(f"status must be one of {STATUSES}")
        if not (0 < limit <= 100_000 and 0 <= offset < 2**62):
            raise InvalidInput("limit must be in 1..100000 and offset in 0..2^62")
        where, args = ("WHERE status = ?", [status]) if status else ("", [])
        with self._lock:
            rows = self._db.execute(
                f"SELECT {', '.join(_FIELDS)} FROM pieces {where} ORDER BY entered DESC, "
                f"record DESC LIMIT ? OFFSET ?", (*args, limit, offset)).fetchall()
        return [Piece(*row) for row in rows]

    def counts(self) -> dict[str, int]:
        with self._lock:
            rows = self._db.execute("SELECT status, COUNT(*) FROM pieces GROUP BY status")
            found = dict(rows.fetchall())
        return {status: int(found.get(status, 0)) for status in STATUSES}

    def counts_between(self, since: float, until: float | None = None) -> dict[str, int]:
        """The pieces finished in [since, until) (epoch s; until None: now), by status."""
        with self._lock:
            rows = self._db.execute(
                "SELECT status, COUNT(*) FROM pieces WHERE finished >= ? AND finished < ? "
                "GROUP BY status", (since, float("inf") if until is None else until))
            found = dict(rows.fetchall())
        return {status: int(found.get(status, 0)) for status in STATUSES}

    # -- racks -----------------------------------------------------------------------------------

    def rack_stacks(self) -> dict[tuple[str, int], tuple[int, float]]:
        """(rack, slot) -> (pieces, stack height m) of the scrap lying in the racks."""
        with self._lock:
            rows = self._db.execute(
                "SELECT rack, slot, COUNT(*), SUM(thickness) FROM pieces WHERE rack IS NOT "
                "NULL AND emptied = 0 GROUP BY rack, slot").fetchall()
        return {(rack, int(slot)): (int(n), float(height or 0.0))
                for rack, slot, n, height in rows}

    def flushed(self) -> int:
        """How many pieces went into the reject chute."""
        with self._lock:
            row = self._db.execute("SELECT COUNT(*) FROM pieces WHERE destination = "
                                   "'reject chute'").fetchone()
        return int(row[0])

    def empty_racks(self, names: list[str] | None = None) -> int:
        """The operator emptied racks (all with None); returns how many pieces left them."""
        with self._lock:
            if names is None:
                return self._write("UPDATE pieces SET emptied = 1 WHERE rack IS NOT NULL AND "
                                   "emptied = 0", ())
            marks = ", ".join("?" * len(names))
            return self._write(f"UPDATE pieces SET emptied = 1 WHERE rack IN ({marks}) AND "
                               f"emptied = 0", tuple(names))

    # -- jobs ------------------------------------------------------------------------------------

    def submit_job(self, job_id: str, pieces: list[tuple[int, str]],
                   at_end: str = AT_END_DEFAULT, count: int | None = None) -> Job:
        """An MES job: the pieces it expects, (id, "blank" | "scrap"), or (with `count` and
        no pieces) the next `count` new pieces the line brings, sorted by their marking; and
        what the cell does once they are all done (at_end: "stop" or "run_on"). Conflict if
        the id is taken, InvalidInput for a bad job (nothing is stored then)."""
        if at_end not in AT_END:
            raise InvalidInput(f"at_end must be one of {AT_END}")
        if not job_id or len(job_id) > 64:
            raise InvalidInput("a job id is 1..64 characters")
        if count is not None and (pieces or not 1 <= count <= 10_000):
            raise InvalidInput("a job takes either its pieces' ids or the next 1..10000 pieces")
        if not pieces and count is None:
            raise InvalidInput("a job lists at least one piece")
        ids = [p for p, _ in pieces]
        if len(set(ids)) != len(ids):
            raise InvalidInput("a job lists each piece once")
        for piece_id, kind in pieces:
            if kind not in KINDS or not 0 <= piece_id < 2**32:
                raise InvalidInput(f"piece {piece_id}: kind must be one of {KINDS} and the id "
                                   f"a u32")
        with self._lock:
            self._flush()  # the pieces' own changes first
            try:
                self._db.execute("BEGIN")
                self._db.execute("INSERT INTO jobs (id, created, pieces, at_end, count) VALUES "
                                 "(?, ?, ?, ?, ?)", (job_id, self.clock.wall(), json.dumps(pieces),
                                                     at_end, count))
                self._db.executemany("INSERT INTO job_pieces VALUES (?, ?, ?)",
                                     [(job_id, p, k) for p, k in pieces])
                # pieces already seen learn what the job expects of them
                self._db.executemany(f"UPDATE pieces SET expected = ? WHERE {_NEWEST} AND "
                                     "status = 'in_cell'", [(k, p) for p, k in pieces])
                self._db.execute("COMMIT")
            except sqlite3.IntegrityError:
                self._db.execute("ROLLBACK")
                raise Conflict(f"job {job_id!r} exists already", state="job") from None
            except sqlite3.OperationalError as exc:  # the job is not stored: resubmit it
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise StorageError(f"job {job_id!r} could not be stored ({exc})",
                                   reason=str(exc)) from None
        return self.job(job_id)

    def expected(self, piece_id: int) -> str | None:
        """What the newest job that lists the piece, not cancelled, says it is."""
        with self._lock:
            row = self._db.execute(_EXPECTED, (piece_id,)).fetchone()
        return row[0] if row else None

    def cancel_job(self, job_id: str, by: str) -> Job:
        """Cancel a job that is not complete: it claims no more pieces, its pieces are no
        longer expected to be what it said (a piece in the cell falls back on an older job's
        word, or on its marking), it stops nothing at its end; kept, with when and by whom.
        LookupError for no such job, Conflict for one complete or cancelled already."""
        job = self.job(job_id, missing=LookupError)
        if job.cancelled is not None:
            raise Conflict(f"job {job_id!r} was cancelled already", state="cancelled")
        if job.complete:
            raise Conflict(f"job {job_id!r} is complete", state="complete")
        with self._lock:
            self._flush()
            try:
                self._db.execute("BEGIN")
                self._db.execute("UPDATE jobs SET cancelled = ?, cancelled_by = ? WHERE id = ?",
                                 (self.clock.wall(), by, job_id))
                self._db.execute(
                    f"UPDATE pieces SET expected = ({_EXPECTED.replace('?', 'pieces.id')}) "
                    "WHERE status = 'in_cell' AND id IN (SELECT piece FROM job_pieces WHERE "
                    "job = ?)", (job_id,))
                self._db.execute("COMMIT")
            except sqlite3.OperationalError as exc:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise StorageError(f"job {job_id!r} could not be cancelled ({exc})",
                                   reason=str(exc)) from None
        return self.job(job_id)

    def job(self, job_id: str, missing: type[Exception] = InvalidInput) -> Job:
        """A job with each piece's status: the newest record with its id that had not
        finished when the job came ("pending" until there is one: a piece done before the
        job is not the job's, though its id be the same); `missing` raised for no such job."""
        with self._lock:
            job = self._db.execute("SELECT id, created, at_end, count, cancelled, cancelled_by, "
                                   "completed FROM jobs WHERE id = ?", (job_id,)).fetchone()
            if job is None:
                raise missing(f"no job {job_id!r}")
            rows = self._db.execute(
                "SELECT j.piece, j.kind, p.status, p.sorted_as, p.destination, p.reason, "
                "p.record, p.rack, p.slot FROM "
                "job_pieces j LEFT JOIN pieces p ON p.record = (SELECT MAX(record) FROM pieces "
                "WHERE id = j.piece AND (finished IS NULL OR finished >= ?)) WHERE j.job = ? "
                "ORDER BY j.rowid", (job[1], job_id)).fetchall()
        pieces = tuple(JobPiece(p, k, s or "pending", n, a, d or "", r or "", rack, slot)
                       for p, k, s, a, d, r, n, rack, slot in rows)
        return Job(job[0], job[1], job[2], job[3], pieces, job[4], job[5], job[6])

    def stopping_jobs(self, piece_id: int) -> list[str]:
        """The jobs that list `piece_id`, say "stop" at their end, and are now complete."""
        with self._lock:
            ids = [r[0] for r in self._db.execute(
                "SELECT DISTINCT j.id FROM jobs j JOIN job_pieces p ON p.job = j.id WHERE "
                "p.piece = ? AND j.at_end = 'stop' AND j.cancelled IS NULL", (piece_id,))]
        return [job for job in ids if self.job(job).complete]

    def jobs(self) -> list[str]:
        with self._lock:
            return [r[0] for r in self._db.execute("SELECT id FROM jobs ORDER BY created")]

    # -- metrics ---------------------------------------------------------------------------------

    def metrics(self, window: int = 20) -> Metrics:
        with self._lock:
            cycles = [r[0] for r in self._db.execute(
                "SELECT cycle_time FROM pieces WHERE cycle_time IS NOT NULL ORDER BY finished")]
            finished = [r[0] for r in self._db.execute(
                "SELECT finished FROM pieces WHERE status IN ('placed', 'scrapped') AND "
                "cycle_time IS NOT NULL ORDER BY finished DESC LIMIT ?", (window + 1,))]
            picks = self._db.execute(
                "SELECT COUNT(*), SUM(attempts = 1), SUM(retries) FROM pieces WHERE "
                "attempts > 0").fetchone()
        median = sorted(cycles)[len(cycles) // 2] if cycles else None
        rate = None
        if len(finished) >= 2 and finished[0] > finished[-1]:
            rate = 60.0 * (len(finished) - 1) / (finished[0] - finished[-1])
        first = picks[1] / picks[0] if picks[0] else None
        return Metrics(self.counts(), median, cycles[-1] if cycles else None, rate, first,
                       int(picks[2] or 0))
