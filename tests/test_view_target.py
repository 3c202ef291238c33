"""The 3D view's planning (server/view_target.py), without viser: the target's cup-down IK
solution against forward kinematics, the branch nearest the arm, the refusal's text, and the
plan from the hold point."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from server.view_target import plan_to, target_solution
from twin.arm.ik import ik_closed_form
from twin.arm.kinematics import tool_pitch, tool_point


def test_the_target_s_solution_reaches_it_cup_down_on_the_branch_nearest_the_arm(model):
    point = np.array([0.3, 0.7, 0.2])
    every = ik_closed_form(model, point, -math.pi / 2).solutions
    assert len(every) >= 2
    for branch in every:  # the arm near each branch in turn: that one is the target's
        q_now = branch.joints + 0.05
        q, text = target_solution(model, SimpleNamespace(q=tuple(q_now)), point)
        assert q is not None and "q = (" in text
        assert np.allclose(tool_point(model, q), point, atol=1e-9)
        assert math.isclose(tool_pitch(model, q), -math.pi / 2, abs_tol=1e-9)
        assert np.allclose(q, branch.joints)
    q, text = target_solution(model, None, np.array([2.0, 0.0, 0.0]))  # before any snapshot
    assert q is None and "**" in text and "outside" in text


def test_the_plan_runs_from_the_hold_point_to_the_target(model):
    q, _ = target_solution(model, None, np.array([0.3, 0.7, 0.2]))
    hold = model.pose("home") + np.array([0.1, 0.0, 0.0, 0.0])
    plan = plan_to(model, SimpleNamespace(q_command=tuple(hold)), q)
    ends = plan.evaluate(np.array([0.0, plan.duration]))[0]
    assert np.allclose(ends[0], hold) and np.allclose(ends[1], q)
