"""The databases' schema steps (twin/record/database.py) on real SQLite files: a database
from before versioning brought up to date, one from a newer armtwin refused untouched, a
failing step rolled back whole."""

from __future__ import annotations

import sqlite3

import pytest

from twin.cell.ledger import _SCHEMA as LEDGER_STEPS
from twin.cell.ledger import Ledger
from twin.errors import StorageError
from twin.record.database import add_column, migrate, open_database


def columns(path, table: str) -> set[str]:
    with sqlite3.connect(path) as db:
        return {row[1] for row in db.execute(f"PRAGMA table_info({table})")}


def version(path) -> int:
    with sqlite3.connect(path) as db:
        return int(db.execute("PRAGMA user_version").fetchone()[0])


def test_a_ledger_from_before_versioning_gains_its_columns_and_keeps_its_rows(tmp_path):
    path = tmp_path / "cell.db"
    with sqlite3.connect(path) as db:  # the first ledger: jobs without at_end and count
        db.execute("CREATE TABLE jobs (id TEXT PRIMARY KEY, created REAL NOT NULL, "
                   "pieces TEXT NOT NULL)")
        db.execute("INSERT INTO jobs VALUES ('J1', 1.0, '[]')")
    Ledger(path).close()
    assert {"at_end", "count"} <= columns(path, "jobs") and version(path) == len(LEDGER_STEPS)
    with sqlite3.connect(path) as db:
        assert db.execute("SELECT id, at_end, count FROM jobs").fetchall() == [
            ("J1", "run_on", None)]
    Ledger(path).close()  # opened again: nothing left to do
    assert version(path) == len(LEDGER_STEPS)


def test_a_database_made_before_versioning_with_every_column_is_adopted(tmp_path):
    path = tmp_path / "cell.db"
    with sqlite3.connect(path) as db:  # the ledger as the unversioned code last made it
        db.execute("CREATE TABLE jobs (id TEXT PRIMARY KEY, created REAL NOT NULL, pieces "
                   "TEXT NOT NULL, at_end TEXT NOT NULL DEFAULT 'run_on', count INTEGER)")
    Ledger(path).close()
    assert version(path) == len(LEDGER_STEPS)


def test_a_newer_database_is_refused_and_left_alone(tmp_path):
    path = tmp_path / "twin.db"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE future (x)")
        db.execute("PRAGMA user_version=9")
    with pytest.raises(StorageError, match="schema version 9, newer than this armtwin's 1"):
        open_database(path, ("CREATE TABLE IF NOT EXISTS t (x)",))
    assert version(path) == 9 and columns(path, "t") == set()


def test_a_failing_step_is_rolled_back_whole(tmp_path):
    path = tmp_path / "x.db"
    db = open_database(path, ("CREATE TABLE a (x)",))
    steps = ("CREATE TABLE a (x)", "CREATE TABLE b (y); INSERT INTO a VALUES (1)",
             "CREATE TABLE c (z); CREATE TABLE a (z)")  # the third fails half way: a exists
    with pytest.raises(sqlite3.OperationalError, match="already exists"):
        migrate(db, steps)
    assert int(db.execute("PRAGMA user_version").fetchone()[0]) == 2  # the second landed
    migrate(db, steps[:2])  # nothing to do at version 2
    assert db.execute("SELECT x FROM a").fetchall() == [(1,)]
    tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master")}
    assert tables == {"a", "b"}  # no c: the failed step left nothing
    db.close()


def test_add_column_only_adds_what_is_missing(tmp_path):
    db = open_database(tmp_path / "y.db", ("CREATE TABLE t (x)", add_column("t", "y", "INTEGER"),
                                           add_column("t", "y", "INTEGER")))
    assert [row[1] for row in db.execute("PRAGMA table_info(t)")] == ["x", "y"]
    db.close()
