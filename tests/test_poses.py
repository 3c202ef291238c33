"""Taught poses in a real SQLite file: taught, replaced, kept across a reopening, forgotten;
bad names, the model's own names, joints outside the limits and a full store refused with
nothing changed."""

from __future__ import annotations

import numpy as np
import pytest

import server.poses as poses_module
from server.poses import PoseStore
from twin.errors import Conflict, InvalidInput, JointLimitError


def test_a_taught_pose_is_kept_replaced_and_forgotten(tmp_path, model):
    store = PoseStore(tmp_path / "poses.db", model)
    taught = store.teach("over-belt", (0.1, 0.9, -1.4, -1.1), "operator-1")
    assert (taught.source, taught.taught_by) == ("taught", "operator-1")
    store.teach("over-belt", (0.2, 0.9, -1.4, -1.1), "operator-2")  # taught again: replaced
    store.close()
    again = PoseStore(tmp_path / "poses.db", model)  # a restart keeps it
    names = [(p.name, p.source) for p in again.all()]
    assert names == [("home", "model"), ("zero", "model"), ("over-belt", "taught")]
    assert np.allclose(again.joints("over-belt"), (0.2, 0.9, -1.4, -1.1))
    assert np.allclose(again.joints("home"), model.pose("home"))  # the model's, alike
    assert again.all()[-1].taught_by == "operator-2"
    again.forget("over-belt")
    with pytest.raises(InvalidInput, match="unknown pose 'over-belt'; known poses: home, zero"):
        again.joints("over-belt")
    again.close()


def test_bad_poses_are_refused_and_change_nothing(tmp_path, model, monkeypatch):
    store = PoseStore(tmp_path / "poses.db", model)
    store.teach("a", (0.0, 0.9, -1.4, -1.1), "op")
    for name in ("", "has space", "x" * 41, "semi;colon"):
        with pytest.raises(InvalidInput, match="a pose's name"):
            store.teach(name, (0.0, 0.9, -1.4, -1.1), "op")
    with pytest.raises(Conflict, match="the model's own pose"):
        store.teach("home", (0.0, 0.9, -1.4, -1.1), "op")
    with pytest.raises(Conflict, match="cannot be removed"):
        store.forget("home")
    with pytest.raises(JointLimitError):
        store.teach("a", (9.0, 0.9, -1.4, -1.1), "op")
    with pytest.raises(InvalidInput):
        store.teach("b", (float("nan"), 0.9, -1.4, -1.1), "op")
    with pytest.raises(LookupError, match="no taught pose 'c'"):  # (404 over REST)
        store.forget("c")
    monkeypatch.setattr(poses_module, "MAX_POSES", 1)
    with pytest.raises(Conflict, match="1 poses are taught already"):
        store.teach("b", (0.0, 0.9, -1.4, -1.1), "op")
    store.teach("a", (0.5, 0.9, -1.4, -1.1), "op")  # replacing one is no new pose
    assert [p.name for p in store.all() if p.source == "taught"] == ["a"]
    assert np.allclose(store.joints("a"), (0.5, 0.9, -1.4, -1.1))
    store.close()
