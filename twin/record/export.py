"""The record as MCAP, the format Foxglove opens: `armtwin record export`.

Channels (each message at its row's time, wall clock; the rows of [since, until]):

    /joint_states  json      armtwin.JointState: the telemetry (10 Hz): joint names,
                             position, velocity and command (rad, rad/s), lifecycle, tool
                             point (m, base frame), vacuum (kPa), force (N)
    /tf            protobuf  foxglove.FrameTransforms: each URDF joint's parent -> child
                             transform at that sample (base_link .. tool), so Foxglove's 3D
                             panel moves the URDF (attached as armtwin.urdf) with the arm
    /log           protobuf  foxglove.Log: the record's events (INFO) and faults (raised and
                             repeated at their severity, acknowledged and reset INFO)
    /faults        json      armtwin.Fault: every fault row, whole
    /commands      json      armtwin.Command: who commanded what, and the answer
    /motions       json      armtwin.Motion: each motion's profile, duration and outcome

The record is read through a read-only connection (nothing in it changes), and the file is
written beside its name and renamed into place: an error leaves no half-written file.
"""

from __future__ import annotations

import contextlib
import heapq
import json
import math
import os
import sqlite3
from collections.abc import Callable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import trimesh.transformations as tf
import yourdfpy
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.writer import Writer
from mcap_protobuf.schema import build_file_descriptor_set

from ..errors import InvalidInput

#: the JSON channels' schemas (JSON Schema, as MCAP's "jsonschema" encoding has them)
STAMP = {"type": "object", "properties": {"sec": {"type": "integer"},
                                          "nsec": {"type": "integer"}}}
JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "armtwin.JointState": {"type": "object", "properties": {
        "timestamp": STAMP, "name": {"type": "array", "items": {"type": "string"}},
        "position": {"type": "array", "items": {"type": "number"}},
        "velocity": {"type": "array", "items": {"type": "number"}},
        "command": {"type": "array", "items": {"type": "number"}},
        "lifecycle": {"type": "string"},
        "tool": {"type": "array", "items": {"type": "number"}},
        "vacuum_kpa": {"type": "number"}, "force_n": {"type": "number"}}},
    "armtwin.Fault": {"type": "object", "properties": {
        "timestamp": STAMP, "fault_id": {"type": "integer"}, "code": {"type": "string"},
        "action": {"type": "string"}, "severity": {"type": "string"},
        "count": {"type": "integer"}, "message": {"type": "string"}, "data": {}}},
    "armtwin.Command": {"type": "object", "properties": {
        "timestamp": STAMP, "name": {"type": "string"}, "source": {"type": "string"},
        "params": {}, "result": {"type": "string"}}},
    "armtwin.Motion": {"type": "object", "properties": {
        "timestamp": STAMP, "motion_id": {"type": "integer"}, "profile": {"type": "string"},
        "duration": {"type": "number"}, "outcome": {"type": "string"},
        "reason": {"type": "string"}}},
}
#: the fault rows' severities as Foxglove's log levels
LEVELS = {"info": Log.INFO, "advisory": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR,
          "critical": Log.FATAL}
#: rows read from SQLite at a time
PAGE = 2000


def _ns(t: float) -> int:
    return round(t * 1e9)


def _stamp(t: float) -> dict[str, int]:
    ns = _ns(t)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


class Chain:
    """The URDF's joints, for each sample's transforms (yourdfpy reads the file)."""

    def __init__(self, urdf: Path) -> None:
        robot = yourdfpy.URDF.load(str(urdf), load_meshes=False, build_scene_graph=False)
        self.joints = [(j.name, j.type, j.parent, j.child,
                        np.asarray(j.origin if j.origin is not None else np.eye(4), float),
                        np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), float))
                       for j in robot.robot.joints]
        self.movable = [name for name, kind, *_ in self.joints if kind != "fixed"]

    def transforms(self, q: dict[str, float]) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
        """Each joint's (parent, child, translation (m), rotation quaternion x, y, z, w) at
        the joint angles `q` (rad, by name)."""
        out = []
        for name, kind, parent, child, origin, axis in self.joints:
            local = origin @ tf.rotation_matrix(q.get(name, 0.0), axis) if kind != "fixed" \
                else origin
            w, x, y, z = tf.quaternion_from_matrix(local)
            out.append((parent, child, local[:3, 3].copy(), np.array([x, y, z, w])))
        return out


def _rows(connection: sqlite3.Connection, table: str, since: float,
          until: float) -> Iterator[dict[str, Any]]:
    """`table`'s rows of [since, until], by time, a page at a time."""
    cursor = connection.execute(f"SELECT * FROM {table} WHERE t >= ? AND t <= ? ORDER BY t, id",
                                (since, until))
    names = [d[0] for d in cursor.description]
    while rows := cursor.fetchmany(PAGE):
        for row in rows:
            record = dict(zip(names, row, strict=True))
            for key in ("data", "params"):
                if key in record:
                    with contextlib.suppress(TypeError, ValueError):  # (kept as text)
                        record[key] = json.loads(record[key])
            yield record


def moment(text: str) -> float:
    """A time from the command line: epoch seconds, or ISO 8601 (local time unless it says
    its zone: 2026-12-24T14:00, 2026-12-24T13:00:00+00:00)."""
    try:
        return float(text)
    except ValueError:
        pass
    try:
        return datetime.fromisoformat(text).timestamp()
    except ValueError:
        raise InvalidInput(f"{text!r} is neither epoch seconds nor an ISO 8601 time") from None


def export(database: Path, out: Path, urdf: Path, since: float = -math.inf,
           until: float = math.inf) -> dict[str, int]:
    """Write the record in `database` (a twin.db) between `since` and `until` (epoch s) to
    `out` as MCAP, `urdf` attached; the messages written per channel."""
    if not since <= until or math.isnan(since) or math.isnan(until):
        raise InvalidInput(f"since ({since}) must not be after until ({until})")
    if not database.is_file():
        raise InvalidInput(f"no record at {database} (the server's data dir holds twin.db)")
    if not out.parent.is_dir():
        raise InvalidInput(f"no folder {out.parent} to write {out.name} in")
    chain = Chain(urdf)
    try:
        connection = sqlite3.connect(f"file:{database}?mode=ro", uri=True)
        connection.execute("SELECT 1 FROM telemetry LIMIT 1")
    except sqlite3.Error as exc:
        raise InvalidInput(f"{database} is not armtwin's record: {exc}") from None
    partial = out.with_name(f".{out.name}.partial")
    try:
        with open(partial, "wb") as stream:
            counts = _write(Writer(stream), connection, chain, urdf, since, until)
        os.replace(partial, out)
    finally:
        connection.close()
        partial.unlink(missing_ok=True)
    return counts


def _write(writer: Writer, connection: sqlite3.Connection, chain: Chain, urdf: Path,
           since: float, until: float) -> dict[str, int]:
    writer.start(profile="", library="armtwin")
    channels: dict[str, int] = {}
    for topic, name in (("/joint_states", "armtwin.JointState"), ("/faults", "armtwin.Fault"),
                        ("/commands", "armtwin.Command"), ("/motions", "armtwin.Motion")):
        schema = writer.register_schema(name=name, encoding="jsonschema",
                                        data=json.dumps(JSON_SCHEMAS[name]).encode())
        channels[topic] = writer.register_channel(topic=topic, message_encoding="json",
                                                  schema_id=schema)
    for topic, message in (("/tf", FrameTransforms), ("/log", Log)):
        schema = writer.register_schema(
            name=message.DESCRIPTOR.full_name, encoding="protobuf",
            data=build_file_descriptor_set(message).SerializeToString())
        channels[topic] = writer.register_channel(topic=topic, message_encoding="protobuf",
                                                  schema_id=schema)
    counts = dict.fromkeys(channels, 0)
    tables = {"telemetry": _telemetry(chain), "events": _event, "faults": _fault,
              "commands": _command, "motions": _motion}
    streams = [_stream(_rows(connection, table, since, until), convert)
               for table, convert in tables.items()]
    for t, messages in heapq.merge(*streams, key=lambda item: item[0]):  # in time order
        for topic, data in messages:
            writer.add_message(channel_id=channels[topic], log_time=_ns(t),
                               publish_time=_ns(t), data=data)
            counts[topic] += 1
    writer.add_attachment(create_time=0, log_time=0, name=urdf.name,
                          media_type="application/xml", data=urdf.read_bytes())
    writer.add_metadata("armtwin", {"since": str(since), "until": str(until),
                                    "source": "twin.db"})
    writer.finish()
    return counts


Messages = list[tuple[str, bytes]]


def _stream(rows: Iterator[dict[str, Any]],
            convert: Callable[[dict[str, Any]], Messages]) -> Iterator[tuple[float, Messages]]:
    """Each row's time and its messages."""
    for row in rows:
        yield row["t"], convert(row)


def _telemetry(chain: Chain) -> Callable[[dict[str, Any]], Messages]:
    def convert(row: dict[str, Any]) -> Messages:
        data, t = row["data"], row["t"]
        q = [float(v) for v in data.get("q", [])]
        state = json.dumps({
            "timestamp": _stamp(t), "name": chain.movable, "position": q,
            "velocity": data.get("qd", []), "command": data.get("q_command", []),
            "lifecycle": data.get("lifecycle", ""), "tool": data.get("tool", []),
            "vacuum_kpa": data.get("vacuum_kpa"), "force_n": data.get("force_n")}).encode()
        frames = FrameTransforms()
        for parent, child, translation, rotation in chain.transforms(
                dict(zip(chain.movable, q, strict=False))):
            frame = frames.transforms.add()
            frame.timestamp.FromNanoseconds(_ns(t))
            frame.parent_frame_id, frame.child_frame_id = parent, child
            frame.translation.x, frame.translation.y, frame.translation.z = translation
            (frame.rotation.x, frame.rotation.y, frame.rotation.z,
             frame.rotation.w) = rotation
        return [("/joint_states", state), ("/tf", frames.SerializeToString())]
    return convert


def _json(row: dict[str, Any], keys: tuple[str, ...]) -> bytes:
    return json.dumps({"timestamp": _stamp(row["t"]), **{k: row[k] for k in keys}}).encode()


def _event(row: dict[str, Any]) -> Messages:
    return [("/log", _log(row["t"], Log.INFO, f"{row['kind']}: {row['message']}",
                          row["source"]))]


def _fault(row: dict[str, Any]) -> Messages:
    level = LEVELS.get(str(row["severity"]).lower(), Log.ERROR) \
        if row["action"] in ("raised", "repeated") else Log.INFO  # (recorded as its name)
    return [("/log", _log(row["t"], level, f"{row['code']} {row['action']}: {row['message']}",
                          "faults")),
            ("/faults", _json(row, ("fault_id", "code", "action", "severity", "count",
                                    "message", "data")))]


def _command(row: dict[str, Any]) -> Messages:
    return [("/commands", _json(row, ("name", "source", "params", "result")))]


def _motion(row: dict[str, Any]) -> Messages:
    return [("/motions", _json(row, ("motion_id", "profile", "duration", "outcome",
                                     "reason")))]


def _log(t: float, level: Any, message: str, name: str) -> bytes:
    log = Log(level=level, message=message, name=name)
    log.timestamp.FromNanoseconds(_ns(t))
    return log.SerializeToString()
