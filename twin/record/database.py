"""SQLite as armtwin's databases open it (the record, the cell's ledger, the tokens): WAL
journal, so readers never block the writer, and the schema in numbered steps recorded in
`PRAGMA user_version`, so a database from an older armtwin is brought up to date on opening
and one from a newer armtwin is refused instead of misread."""

from __future__ import annotations

import sqlite3
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal

from ..errors import StorageError

#: one schema step: SQL statements, or a function for what SQL cannot say conditionally
Step = str | Callable[[sqlite3.Connection], None]


def open_database(path: Path | str, steps: Sequence[Step], *, synchronous: str = "NORMAL",
                  isolation_level: Literal["DEFERRED", "IMMEDIATE", "EXCLUSIVE"] | None =
                  "DEFERRED", timeout: float = 10.0) -> sqlite3.Connection:
    """A connection to `path` (shareable across threads; the caller serialises its use)
    with its schema brought to len(steps); isolation_level as sqlite3's (None:
    autocommit)."""
    connection = sqlite3.connect(path, timeout=timeout, check_same_thread=False,
                                 isolation_level=None)  # the steps manage their transactions
    connection.execute("PRAGMA journal_mode=WAL")
    connection.execute(f"PRAGMA synchronous={synchronous}")
    migrate(connection, steps)
    connection.isolation_level = isolation_level
    return connection


def migrate(connection: sqlite3.Connection, steps: Sequence[Step]) -> None:
    """Run the steps past the database's version, each with its version bump in one
    transaction; StorageError for a database newer than `steps`."""
    version = int(connection.execute("PRAGMA user_version").fetchone()[0])
    if version > len(steps):
        raise StorageError(f"the database is at schema version {version}, newer than this "
                           f"armtwin's {len(steps)}: use the armtwin that wrote it",
                           reason="schema version")
    for number, step in enumerate(steps[version:], start=version + 1):
        connection.execute("BEGIN")
        try:
            if isinstance(step, str):
                for statement in filter(str.strip, step.split(";")):
                    connection.execute(statement)
            else:
                step(connection)
            connection.execute(f"PRAGMA user_version={number}")
            connection.execute("COMMIT")
        except BaseException:
            connection.execute("ROLLBACK")
            raise


def add_column(table: str, column: str, declaration: str) -> Step:
    """A step adding `column` to `table` unless it is there (a database made before
    versioning may already have it)."""
    def step(connection: sqlite3.Connection) -> None:
        columns = {row[1] for row in connection.execute(f"PRAGMA table_info({table})")}
        if column not in columns:
            connection.execute(f"ALTER TABLE {table} ADD COLUMN {column} {declaration}")
    return step


def make_private(folder: Path) -> None:
    """A data folder for its owner only, whoever made it: the folder 0700, its databases
    (with SQLite's -wal and -shm beside them) 0600 (tokens' digests, the record)."""
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o700)
    for path in folder.glob("*.db*"):
        path.chmod(0o600)
