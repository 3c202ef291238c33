"""`armtwin record export`: the record (a real Recorder's SQLite) as MCAP, read back by the
mcap library's reader with Foxglove's protobuf schemas; the arm's frames composed from the
exported transforms against the DH table's forward kinematics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from twin.arm.kinematics import frames
from twin.cli import main
from twin.description import DEFAULT_URDF
from twin.errors import InvalidInput
from twin.record.export import export, moment
from twin.record.store import Recorder

T0 = 1_800_000_000.0  # the telemetry's first sample (epoch s; the events are dated now)


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    """A record: 20 telemetry samples at 10 Hz (seeded joint angles), an event, a fault
    raised and acknowledged, a command, a motion."""
    folder = tmp_path_factory.mktemp("record")
    recorder = Recorder(folder / "twin.db", telemetry_hz=100.0)  # (keeps every 10 Hz sample)
    rng = np.random.default_rng(5)
    qs = rng.uniform(-1.2, 1.2, size=(20, 4))
    for i, q in enumerate(qs):
        recorder.telemetry(T0 + 0.1 * i, {"lifecycle": "moving", "q": q.tolist(),
                                          "qd": [0.1] * 4, "q_command": q.tolist(),
                                          "tool": [0.5, 0.0, 0.2], "vacuum_kpa": 0.0,
                                          "force_n": 0.0, "stale": False})
    recorder.event("lifecycle", "sync", "enabled -> moving: motion 3")
    # (as the supervisor records a fault: its severity's name, Severity.CRITICAL.name)
    recorder.fault(1, "ESTOP", "raised", "CRITICAL", 1, "emergency stop: button")
    recorder.fault(1, "ESTOP", "acknowledged", "CRITICAL", 1, "emergency stop: button",
                   by="operator-1")
    recorder.command("estop", "operator-1", {"origin": "button"}, "estop")
    recorder.motion(3, "quintic", 2.5, "aborted", "estop", {"kind": "joint"})
    assert recorder.flush()
    recorder.close()
    return folder, qs


class JsonDecoders(McapDecoderFactory):
    """The JSON channels' messages, as any MCAP reader decodes them."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def read(path):
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory(), JsonDecoders()])
        messages = [(channel.topic, message.log_time, decoded)
                    for _, channel, message, decoded in reader.iter_decoded_messages(
                        log_time_order=False)]  # in the file's order
        stream.seek(0)
        attachments = list(make_reader(stream).iter_attachments())
        stream.seek(0)
        metadata = list(make_reader(stream).iter_metadata())
    return messages, attachments, metadata


def test_the_record_is_mcap_foxglove_reads_and_the_frames_are_the_arm_s(record, tmp_path,
                                                                        model):
    folder, qs = record
    out = tmp_path / "shift.mcap"
    counts = export(folder / "twin.db", out, DEFAULT_URDF)
    assert counts == {"/joint_states": 20, "/faults": 2, "/commands": 1, "/motions": 1,
                      "/tf": 20, "/log": 3}
    messages, attachments, metadata = read(out)
    assert [t for _, t, _ in messages] == sorted(t for _, t, _ in messages)  # in time order
    states = [m for topic, _, m in messages if topic == "/joint_states"]
    assert [s["name"] for s in states[:1]] == [["j1", "j2", "j3", "j4"]]
    assert np.allclose([s["position"] for s in states], qs, rtol=0, atol=0)
    assert [t for topic, t, _ in messages if topic == "/joint_states"][3] == \
        round((T0 + 0.3) * 1e9)
    for q, (_, _, tf) in zip(qs, [m for m in messages if m[0] == "/tf"], strict=True):
        # compose base_link -> ... -> tool from the transforms (quaternion -> matrix here)
        pose = np.eye(4)
        chain = {t.parent_frame_id: t for t in tf.transforms}
        frame = "base_link"
        while frame in chain:
            t = chain[frame]
            x, y, z, w = t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w
            rotation = np.array([
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
            local = np.eye(4)
            local[:3, :3] = rotation
            local[:3, 3] = t.translation.x, t.translation.y, t.translation.z
            pose, frame = pose @ local, t.child_frame_id
        assert frame == "tool"
        assert np.allclose(pose[:3, 3], frames(model, q, False)[4][:3, 3], atol=1e-12)
    logs = [(m.level, m.message, m.name) for topic, _, m in messages if topic == "/log"]
    assert logs == [(Log.INFO, "lifecycle: enabled -> moving: motion 3", "sync"),
                    (Log.FATAL, "ESTOP raised: emergency stop: button", "faults"),  # critical
                    (Log.INFO, "ESTOP acknowledged: emergency stop: button", "faults")]
    fault = next(m for topic, _, m in messages if topic == "/faults")
    assert (fault["code"], fault["action"], fault["severity"]) == ("ESTOP", "raised",
                                                                   "CRITICAL")
    command = next(m for topic, _, m in messages if topic == "/commands")
    assert command["params"] == {"origin": "button"} and command["source"] == "operator-1"
    assert next(m for topic, _, m in messages if topic == "/motions")["outcome"] == "aborted"
    assert [(a.name, a.media_type, a.data) for a in attachments] == [
        ("armtwin.urdf", "application/xml", DEFAULT_URDF.read_bytes())]
    assert metadata[0].name == "armtwin"


def test_since_and_until_bound_what_is_written(record, tmp_path):
    folder, qs = record
    out = tmp_path / "part.mcap"
    counts = export(folder / "twin.db", out, DEFAULT_URDF, T0 + 0.45, T0 + 1.05)
    assert counts["/joint_states"] == 6 and counts["/log"] == 0  # samples 5..10
    messages, _, _ = read(out)
    positions = [m["position"] for topic, _, m in messages if topic == "/joint_states"]
    assert np.allclose(positions, qs[5:11], rtol=0, atol=0)


def test_bad_input_is_refused_and_writes_nothing(record, tmp_path):
    folder, _ = record
    database = folder / "twin.db"
    before = database.read_bytes()
    out = tmp_path / "never.mcap"
    cases = [((database, out, DEFAULT_URDF, T0 + 1, T0), "must not be after"),
             ((database, out, DEFAULT_URDF, math.nan, T0), "must not be after"),
             ((tmp_path / "none.db", out, DEFAULT_URDF), "no record at"),
             ((database, tmp_path / "no" / "x.mcap", DEFAULT_URDF), "no folder")]
    (tmp_path / "text.db").write_text("not a database")
    cases.append(((tmp_path / "text.db", out, DEFAULT_URDF), "is not armtwin's record"))
    for args, message in cases:
        with pytest.raises(InvalidInput, match=message):
            export(*args)
    assert not out.exists() and not any(tmp_path.glob(".*partial"))
    assert database.read_bytes() == before  # read only
    with pytest.raises(InvalidInput, match="ISO 8601"):
        moment("yesterday")
    assert moment("2026-12-24T13:00:00+00:00") == 1798117200.0
    assert moment("1798117200.5") == 1798117200.5


def test_the_command_line_exports_and_says_what_it_wrote(record, tmp_path, capsys):
    folder, _ = record
    out = tmp_path / "cli.mcap"
    assert main(["record", "export", str(out), "--data-dir", str(folder), "--until",
                 str(T0 + 0.95)]) == 0
    said = json.loads(capsys.readouterr().out)
    assert said["messages"]["/joint_states"] == 10 and out.is_file()
    assert main(["record", "export", str(out), "--data-dir", str(folder), "--since",
                 "yesterday"]) == 2
    assert "neither epoch seconds nor an ISO 8601 time" in capsys.readouterr().err
