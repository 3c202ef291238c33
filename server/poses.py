"""Poses the operators teach: named joint positions (rad), taken from where the arm holds or
given, kept in SQLite (data/poses.db) beside the model's own named poses (urdf/armtwin.toml),
which a taught pose can neither replace nor remove. Plans name either kind alike."""

from __future__ import annotations

import json
import re
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin.arm.model import ArmModel
from twin.errors import Conflict, InvalidInput, StorageError
from twin.record.database import open_database

_SCHEMA = ("CREATE TABLE poses (name TEXT PRIMARY KEY, joints TEXT NOT NULL, "
           "taught REAL NOT NULL, taught_by TEXT NOT NULL)",)
#: a pose's name: what an operator types and a plan names
NAME = re.compile(r"^[A-Za-z0-9_.-]{1,40}$")
#: the most taught poses kept (a name taught again replaces its pose)
MAX_POSES = 200


@dataclass(frozen=True)
class Pose:
    """A named pose: its joints (rad, j1..j4), whether the model declares it or an operator
    taught it, and by whom and when (epoch s) for a taught one."""

    name: str
    joints: tuple[float, ...]
    source: str  # "model" or "taught"
    taught_by: str | None = None
    taught: float | None = None


class PoseStore:
    """The model's named poses and the taught ones; thread-safe."""

    def __init__(self, path: Path | str, model: ArmModel) -> None:
        self.model = model
        self._lock = threading.Lock()
        self._db = open_database(path, _SCHEMA, isolation_level=None)

    def all(self) -> list[Pose]:
        """The model's poses, then the taught ones by name."""
        with self._lock:
            rows = self._db.execute(
                "SELECT name, joints, taught_by, taught FROM poses ORDER BY name").fetchall()
        return [Pose(name, tuple(float(v) for v in q), "model")
                for name, q in self.model.named_poses.items()] + [
            Pose(name, tuple(json.loads(q)), "taught", by, float(t)) for name, q, by, t in rows]

    def joints(self, name: str) -> np.ndarray:
        """A pose's joints by name (the model's first); InvalidInput naming the known ones."""
        if name in self.model.named_poses:
            return self.model.pose(name)
        with self._lock:
            row = self._db.execute("SELECT joints FROM poses WHERE name = ?", (name,)).fetchone()
        if row is None:
            known = ", ".join(p.name for p in self.all()) or "none"
            raise InvalidInput(f"unknown pose {name!r}; known poses: {known}")
        return np.array(json.loads(row[0]))

    def teach(self, name: str, joints: np.ndarray | tuple[float, ...], by: str) -> Pose:
        """Keep `joints` (rad, within the limits) under `name`, replacing a taught pose of
        that name; InvalidInput for a bad name or joints, Conflict for a model pose's name
        or a full store, StorageError when the disk refuses it. Nothing changes on error."""
        if not NAME.match(name):
            raise InvalidInput(f"a pose's name is 1-40 letters, digits, '_', '.' or '-', "
                               f"not {name!r}")
        if name in self.model.named_poses:
            raise Conflict(f"{name!r} is the model's own pose: choose another name",
                           state="model pose")
        q = self.model.check_joints(joints, what=f"pose {name!r}")
        now = time.time()
        with self._lock:
            count = self._db.execute("SELECT COUNT(*) FROM poses WHERE name != ?",
                                     (name,)).fetchone()[0]
            if count >= MAX_POSES:
                raise Conflict(f"{MAX_POSES} poses are taught already: forget one first",
                               state="full")
            try:
                self._db.execute("INSERT OR REPLACE INTO poses VALUES (?, ?, ?, ?)",
                                 (name, json.dumps(q.tolist()), now, by))
            except sqlite3.Error as exc:
                raise StorageError(f"the pose cannot be written: {exc}", reason=str(exc)) \
                    from None
        return Pose(name, tuple(float(v) for v in q), "taught", by, now)

    def forget(self, name: str) -> None:
        """Remove a taught pose; LookupError for one not taught, Conflict for the model's."""
        if name in self.model.named_poses:
            raise Conflict(f"{name!r} is the model's own pose: it cannot be removed",
                           state="model pose")
        with self._lock:
            try:
                removed = self._db.execute("DELETE FROM poses WHERE name = ?", (name,)).rowcount
            except sqlite3.Error as exc:
                raise StorageError(f"the pose cannot be removed: {exc}", reason=str(exc)) \
                    from None
        if not removed:
            raise LookupError(f"no taught pose {name!r}")

    def close(self) -> None:
        with self._lock:
            self._db.close()
