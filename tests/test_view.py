"""The viser 3D view on a real twin (emulator on a pty, the control loop) and a real viser
server on loopback: the plan preview and its scrubber, the draggable target's live IK, a plan
to the target, the station's piece, the arm drawn red while a fault is active, the live
trace and the replay arm."""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest

from server.view import View
from server.view_guard import SECRET_HEADER
from twin.arm.trajectory import plan_joint
from twin.emulator.process import EmulatorProcess
from twin.layout import load_layout
from twin.link.transport import SerialLink
from twin.sync.lifecycle import Lifecycle
from twin.sync.loop import SyncLoop

from .served import free_port


@pytest.fixture
def view(tmp_path, model):
    emulator = EmulatorProcess(tmp_path, "--part", "0", "0.9")  # a piece at the station
    link = SerialLink(str(emulator.link))
    link.start()
    loop = SyncLoop(model, link)
    loop.start()
    loop.wait_for(lambda s: s.lifecycle == Lifecycle.CONNECTED and s.controller == "IDLE", 10)
    stored: list[object] = []

    def store(trajectory) -> int:
        stored.append(trajectory)
        return len(stored)

    shown = View(free_port(), loop, model, load_layout(), store, plans=loop.ran.get)
    yield shown, loop, stored
    shown.stop()
    loop.stop()
    link.close()
    emulator.close()


def test_preview_target_and_fault_colour(view, model):
    shown, loop, stored = view
    viser = f"http://127.0.0.1:{shown.port}/"
    assert httpx.get(viser, timeout=10).status_code == 403  # only the proxy knows the secret
    assert httpx.get(viser, headers={SECRET_HEADER: shown.secret}, timeout=10).status_code == 200
    start = np.array(loop.snapshot().q)
    plan = plan_joint(model, start, start + np.array([0.6, -0.2, 0.3, 0.0]), "quintic", 2.0)
    shown.preview(plan)
    assert shown.time.max == pytest.approx(2.0) and not shown.time.disabled
    assert shown.frames["ghost"].visible
    shown.time.value = 1.0  # scrub: the ghost follows the plan's middle
    middle = plan.evaluate(np.array([1.0]))[0][0]
    deadline = time.monotonic() + 5
    while shown.ghost_q is None or np.max(np.abs(shown.ghost_q - middle)) > 0.02:
        assert time.monotonic() < deadline, (shown.ghost_q, middle)
        time.sleep(0.02)

    shown.target.position = (0.3, 0.7, 0.2)
    shown.show_target()
    assert "q = (" in shown.ik_text.content
    shown.target.position = (2.0, 0.0, 0.0)  # beyond the arm's reach
    shown.show_target()
    assert "q = (" not in shown.ik_text.content and "**" in shown.ik_text.content
    assert shown.plan_to_target() is None and stored == []
    shown.target.position = (0.3, 0.7, 0.2)
    assert shown.plan_to_target() == 1
    goal = stored[0].evaluate(np.array([stored[0].duration]))[0][0]
    assert np.linalg.norm(goal - start) > 0.1 and "#1" in shown.ik_text.content

    deadline = time.monotonic() + 3
    while shown.piece_shown is None:  # the vision's report of the piece at the station
        assert time.monotonic() < deadline, "the station's piece is not drawn"
        time.sleep(0.05)

    assert not shown.faulted
    loop.estop("test")
    deadline = time.monotonic() + 2
    while not shown.faulted:
        assert time.monotonic() < deadline, "the arm was not drawn as faulted"
        time.sleep(0.05)
    loop.acknowledge().result(2)
    loop.reset().result(5)
    deadline = time.monotonic() + 2
    while shown.faulted:
        assert time.monotonic() < deadline, "the fault colour stayed after the reset"
        time.sleep(0.05)


def test_a_new_page_starts_framed_on_the_cell(view):
    """The initial camera sees every corner of every box of the cell (belts, racks, the
    fence post) inside its vertical field of view (the narrower one on a wide page), and
    the arm's base in the middle third of it."""
    shown, _, _ = view
    camera = shown.server.initial_camera
    layout = load_layout()
    position, look = np.array(camera.position), np.array(camera.look_at)
    axis = (look - position) / np.linalg.norm(look - position)
    boxes = [layout.input.box, layout.output.box, *(r.box for r in layout.racks),
             *layout.obstacles]
    for box in boxes:
        for signs in np.array(np.meshgrid(*[[-1, 1]] * 3)).T.reshape(-1, 3):
            corner = np.array(box.center) + np.array(box.half_extents) * signs
            ray = (corner - position) / np.linalg.norm(corner - position)
            assert np.degrees(np.arccos(ray @ axis)) < np.degrees(camera.fov) / 2, corner
    base = -position / np.linalg.norm(position)
    assert np.degrees(np.arccos(base @ axis)) < np.degrees(camera.fov) / 6
    assert 1.0 < np.linalg.norm(position - look) < 6.0  # neither inside the cell nor a dot


def test_the_racks_stacks_are_drawn_to_their_height(tmp_path, model):
    """What the cell's record says lies in the racks is drawn there, each stack a column of
    its height on its slot; an emptied slot's column goes; the reject chute's label counts
    the pieces flushed into it."""
    emulator = EmulatorProcess(tmp_path)
    link = SerialLink(str(emulator.link))
    link.start()
    loop = SyncLoop(model, link)
    loop.start()
    stacks = {("scrap-A", 1): (3, 0.036)}
    flushed = [2]
    layout = load_layout()
    shown = View(free_port(), loop, model, layout, stacks=lambda: dict(stacks),
                 flushed=lambda: flushed[0])
    try:
        deadline = time.monotonic() + 10
        while ("scrap-A", 1) not in shown.stacks_shown:
            assert time.monotonic() < deadline, "the stack is not drawn"
            time.sleep(0.05)
        height, handle = shown.stacks_shown[("scrap-A", 1)]
        rack = layout.racks[0]
        assert height == 0.036 and list(shown.stacks_shown) == [("scrap-A", 1)]
        assert np.allclose(handle.position, (*rack.slots[1], rack.box.top + 0.018))
        assert np.allclose(handle.dimensions, (0.08, 0.08, 0.036))
        assert shown.chute_label.text == "reject chute: 2 pieces"  # the chute's count
        belt = layout.input.box
        assert np.allclose(shown.chute_label.position, (belt.center[0] + belt.half_extents[0],
                                                        belt.center[1], belt.top + 0.05))
        flushed[0] = 3
        stacks.clear()  # emptied
        deadline = time.monotonic() + 10
        while shown.stacks_shown:
            assert time.monotonic() < deadline, "the emptied stack is still drawn"
            time.sleep(0.05)
        assert shown.chute_label.text == "reject chute: 3 pieces"
    finally:
        shown.stop()
        loop.stop()
        link.close()
        emulator.close()


def test_the_motion_path_the_live_trace_and_the_replay_arm(view, model, monkeypatch):
    """The executing motion's planned tool path, drawn while it runs. The trace: the tool's
    recent path, each point on the executed plan's tool path (FK of its samples), from its
    start to its end. The replay arm: posed and labelled with the
    replayed time, taken away on request, and gone by itself once no pose renews it."""
    shown, loop, _ = view
    assert loop.enable().result(5) == "enabled"
    start = np.array(loop.snapshot().q)
    plan = plan_joint(model, start, start + np.array([0.5, 0.2, -0.2, 0.0]), "quintic", 2.0)
    motion_id = loop.execute(plan).result(5)
    deadline = time.monotonic() + 2
    while shown.path_of != motion_id:  # the running motion's planned tool path is drawn
        assert time.monotonic() < deadline, "the executing motion's path is not drawn"
        time.sleep(0.05)
    motion = loop.wait_motion(motion_id, 10)
    assert motion.outcome == "succeeded", motion
    deadline = time.monotonic() + 2  # (the view's loop runs at 2 Hz with no page open)
    while shown.path_of is not None:  # it draws the end and takes the path away
        assert time.monotonic() < deadline, "the finished motion's path stayed"
        time.sleep(0.05)
    trace, path = shown.trace, plan.sample(0.002).tool
    assert len(trace) >= 4, trace
    off_path = [float(np.min(np.linalg.norm(path - point, axis=1))) for point in trace]
    assert max(off_path) < 5e-3, off_path  # the drives follow within a few mrad
    assert np.linalg.norm(trace[-1] - path[-1]) < 3e-3
    assert np.linalg.norm(trace[0] - path[0]) < 3e-3  # still at rest before the move

    q = np.array([0.4, 1.1, -1.5, -1.2])
    when = time.mktime((2026, 12, 15, 9, 30, 5, 0, 0, -1)) + 0.25
    shown.show_replay(q, when)
    assert shown.frames["replay"].visible and np.allclose(shown.replay_q, q)
    assert shown.replay_label.text == "replay 09:30:05.2" and shown.replay_time == when
    shown.end_replay()
    assert not shown.frames["replay"].visible and shown.replay_q is None
    monkeypatch.setattr("server.view.REPLAY_HOLD_S", 0.3)
    shown.show_replay(q, when)
    deadline = time.monotonic() + 3
    while shown.frames["replay"].visible:  # a page that stopped posing it: it goes
        assert time.monotonic() < deadline, "the replay arm stays without new poses"
        time.sleep(0.05)
    assert shown.replay_q is None
