"""The shadow world: the same tool pose as the DH model, clearances, plan checks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from twin.arm.ik import ik_closed_form
from twin.arm.kinematics import tool_pose
from twin.arm.line import plan_line
from twin.arm.trajectory import plan_joint
from twin.errors import TrajectoryRefused
from twin.layout import Box, load_layout
from twin.sim.shadow import Shadow

DOWN = -math.pi / 2


@pytest.fixture
def shadow(model):
    world = Shadow(model)
    yield world
    world.close()


def test_tool_pose_matches_the_dh_model(shadow, model, random_q):
    for q in random_q(100, seed=21):
        shadow.set_joints(q)
        assert np.allclose(shadow.tool_pose(), tool_pose(model, q), atol=1e-6)


def test_clearance_to_the_belt_is_the_cup_height(shadow, model):
    q = ik_closed_form(model, (0.0, 0.9, 0.05), DOWN, near=model.pose("home")).joints
    shadow.set_joints(q)
    clearance = shadow.clearance()
    # the bellows' lip is 50 mm above the part height, 60 mm above the belt's top (-10 mm);
    # the soft bellows does not collide, its rigid holder starts 12 mm above the lip (less
    # pybullet's collision margin, ~1 mm)
    assert clearance.cell_link == "tool"
    assert clearance.cell_m == pytest.approx(0.06 + 0.012, abs=2e-3)
    assert clearance.self_m > 0.05


def test_the_seed_line_is_clear(shadow, model):
    line = plan_line(model, (0, 0.9, 0.3), (0, 0.9, 0.0), DOWN, "constant", 3.0)
    s = line.sample(0.05)
    shadow.check_plan(s.t, s.q)


def test_a_line_into_the_belt_is_refused_at_the_first_contact(shadow, model):
    line = plan_line(model, (0, 0.9, 0.1), (0, 0.9, -0.03), DOWN, "constant", 1.3)
    s = line.sample(0.01)
    with pytest.raises(TrajectoryRefused) as info:
        shadow.check_plan(s.t, s.q)
    assert info.value.reason == "collision" and "tool" in str(info.value)
    # the lip runs z = 0.1 - 0.1 t; the cup's rigid holder, 12 mm above it, comes within the
    # 3 mm margin (+ ~1 mm collision margin) of the belt's top (z = -0.01) at t ~ 1.18 s
    assert info.value.time == pytest.approx(1.18, abs=0.02)


def test_self_collision_is_refused(shadow, model):
    # the forearm folded into the pedestal, facing away from the cell's objects (towards
    # +x the way passes the fence post, and the first problem would be that collision)
    folded = np.array([2.9, -0.44, -2.4, -2.53])
    shadow.set_joints(folded)
    assert shadow.clearance().self_m < 0
    plan = plan_joint(model, model.pose("home"), folded, "quintic")
    s = plan.sample(0.02)
    with pytest.raises(TrajectoryRefused) as info:
        shadow.check_plan(s.t, s.q)
    assert info.value.reason == "self_collision" and "base_link and link3" in str(info.value)
    assert 0 < info.value.sample < len(s.t) - 1


def test_workspace_box_and_joint_limits(model):
    box = Box((0.0, 0.0, 0.3), (0.9, 0.9, 0.45))
    small = Shadow(model, dataclasses.replace(load_layout(), workspace=box))
    try:
        line = plan_line(model, (0.5, 0.0, 0.3), (0.5, 0.0, 0.8), 0.0, "quintic", 2.0)
        s = line.sample(0.02)
        with pytest.raises(TrajectoryRefused) as info:
            small.check_plan(s.t, s.q)
        assert info.value.reason == "workspace"
        with pytest.raises(TrajectoryRefused, match="j3") as info:
            small.check_plan(np.array([0.0]), np.array([[0.0, 1.0, 3.0, 0.0]]))
        assert info.value.reason == "joint_limit"
    finally:
        small.close()
