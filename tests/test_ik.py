"""Inverse kinematics: every closed-form solution reproduces the target, numeric IK converges,
unreachable targets are typed errors, bad input changes nothing."""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from twin.arm.ik import (
    BRANCHES,
    ik_closed_form,
    ik_closed_form_batch,
    ik_numeric,
)
from twin.arm.kinematics import tool_pitch, tool_point, tool_points_batch
from twin.arm.pitches import base_sides, pitch_scan
from twin.description import load_model
from twin.errors import InvalidInput, Unreachable

MODEL = load_model()
joint = st.tuples(*(st.floats(float(lo), float(hi)) for lo, hi in
                    zip(MODEL.limits.lower, MODEL.limits.upper, strict=True)))


@settings(max_examples=300, deadline=None)
@given(joint)
def test_closed_form_reproduces_fk_on_every_branch(q):
    target, pitch = tool_point(MODEL, q), tool_pitch(MODEL, q)
    result = ik_closed_form(MODEL, target, pitch, near=q)
    assert result.success
    for solution in result.solutions:
        assert solution.residual < 1e-9
        assert np.allclose(tool_point(MODEL, solution.joints), target, atol=1e-9)
        assert math.isclose(math.cos(tool_pitch(MODEL, solution.joints) - pitch), 1.0)
    # the original configuration is among the solutions, and the nearest one
    assert np.allclose(result.solutions[0].joints, q, atol=1e-6)
    distances = [s.distance for s in result.solutions]
    assert distances == sorted(distances)


@settings(max_examples=200, deadline=None)
@given(joint)
@example((0.0, -1.5708, -1.0, 0.0))  # j2 on its limit: needs the active set (found in CI)
@example((0.0, 1.0, 0.0, 0.0))  # full stretch: its one pitch found though k = 1 + round-off
def test_numeric_reproduces_fk(q):
    target = tool_point(MODEL, q)
    for pitch in (None, tool_pitch(MODEL, q)):
        result = ik_numeric(MODEL, target, pitch)
        assert result.success, result.reason
        assert result.residual < 1e-9
        found = result.joints
        assert np.all(found >= MODEL.limits.lower) and np.all(found <= MODEL.limits.upper)
        assert np.allclose(tool_point(MODEL, found), target, atol=1e-9)
        if pitch is not None:
            assert abs(math.remainder(tool_pitch(MODEL, found) - pitch, 2 * math.pi)) < 1e-9


def test_seed_points_give_both_elbows(model):
    result = ik_closed_form(model, (0.0, 0.9, 0.3), -math.pi / 2, near=model.pose("home"))
    assert [s.branch for s in result.solutions] == ["front/elbow-up", "front/elbow-down"]
    up = result.solutions[0].joints
    # c3 = (0.8^2 + 0.4^2 - 0.5) / 0.5 = 0.6 exactly: q3 = -acos(0.6), q2 = -q3, q4 = -pi/2
    assert np.allclose(up, [math.pi / 2, math.acos(0.6), -math.acos(0.6), -math.pi / 2],
                       atol=1e-15)


def test_solutions_outside_limits_are_filtered_and_explained(model):
    # reaching backwards over the base needs j2 beyond its upper limit on one elbow
    all_solutions = ik_closed_form(model, (-0.3, 0.0, 0.2), 0.0, within_limits=False)
    inside = ik_closed_form(model, (-0.3, 0.0, 0.2), 0.0)
    assert len(inside.solutions) < len(all_solutions.solutions)
    for s in inside.solutions:
        assert np.all(s.joints >= model.limits.lower) and np.all(s.joints <= model.limits.upper)
    # close under the shoulder: geometrically fine, every solution out of limits
    result = ik_closed_form(model, (0.123, 0.157, -0.612), 0.156)
    assert not result.success and "joint limits" in result.reason and result.solutions == ()
    with pytest.raises(InvalidInput, match="no IK solution"):
        _ = result.joints


@pytest.mark.parametrize("solver", ["closed", "numeric"])
def test_unreachable_says_how_far_outside(model, solver):
    target = (model.reach + 0.5, 0.0, 0.0)
    with pytest.raises(Unreachable) as info:
        if solver == "closed":
            ik_closed_form(model, target, 0.0)
        else:
            ik_numeric(model, target)
    assert info.value.distance == pytest.approx(0.5, abs=1e-12)
    assert "0.5 m outside" in str(info.value)


def test_closed_form_outside_workspace_at_that_pitch(model):
    # 1.1 m out at the shoulder height is reachable horizontally, not with the cup down
    ik_closed_form(model, (1.1, 0.0, 0.0), 0.0)
    with pytest.raises(Unreachable) as info:
        ik_closed_form(model, (1.1, 0.0, 0.0), -math.pi / 2)
    wrist = math.hypot(1.1 - model.L1, model.L4)
    assert info.value.distance == pytest.approx(wrist - (model.L2 + model.L3))


def test_batch_matches_single(model, random_q):
    Q = random_q(500, seed=11)
    P = tool_points_batch(model, Q)
    pitch = Q[:, 1:].sum(axis=1)
    batch = ik_closed_form_batch(model, P, pitch, near=Q)
    assert batch.success.all()
    assert np.allclose(batch.joints, Q, atol=1e-6)
    for k in range(0, 500, 50):
        single = ik_closed_form(model, P[k], pitch[k], near=Q[k])
        assert np.allclose(single.joints, batch.joints[k], atol=1e-12)
        assert BRANCHES[batch.branch[k]] == single.solutions[0].branch
    # a fixed branch: the front, elbow-up solution of a cup-down target, checked by FK
    target = np.array([[0.0, 0.9, 0.3], [0.6, 0.2, 0.1]])
    fixed = ik_closed_form_batch(model, target, np.full(2, -math.pi / 2), branch=0)
    assert fixed.success.all() and (fixed.branch == 0).all()
    assert np.allclose(tool_points_batch(model, fixed.joints), target, atol=1e-12)
    assert np.allclose(fixed.joints[:, 1:].sum(axis=1), -math.pi / 2, atol=1e-12)
    single = ik_closed_form(model, target[0], -math.pi / 2, near=fixed.joints[0])
    assert single.solutions[0].branch == BRANCHES[0]


def test_each_branch_alone_is_the_scalar_closed_forms_branch(model, random_q):
    """The batch asked for one branch (one base side's work only) at one pitch for every
    target (its sine and cosine taken once) gives what the scalar closed form gives for
    that branch, and what the batch gives with the pitch as an array."""
    Q = random_q(200, seed=21)
    P = tool_points_batch(model, Q)
    for k, name in enumerate(BRANCHES):
        alone = ik_closed_form_batch(model, P, -1.2, branch=k, within_limits=False)
        spread = ik_closed_form_batch(model, P, np.full(len(P), -1.2), branch=k,
                                      within_limits=False)
        assert np.array_equal(alone.success, spread.success)
        assert np.allclose(alone.joints[alone.success], spread.joints[alone.success],
                           atol=1e-15, rtol=0.0)
        for i in np.flatnonzero(alone.success)[:20]:
            single = {s.branch: s.joints for s in ik_closed_form(
                model, P[i], -1.2, within_limits=False).solutions}
            assert np.allclose(alone.joints[i], single[name], atol=1e-12), (name, i)


def test_batch_marks_unreachable_targets_without_raising(model):
    P = np.array([[0.0, 0.9, 0.3], [5.0, 0.0, 0.0]])
    batch = ik_closed_form_batch(model, P, -math.pi / 2)
    assert batch.success.tolist() == [True, False]
    assert np.isnan(batch.joints[1]).all() and batch.branch[1] == -1


@pytest.mark.parametrize("bad", [(0.0, math.nan, 0.3), (0.0, 0.9), (0, 0.9, 0.3, 1), "xyz",
                                 (0.0, math.inf, 0.0), (-1.8e308, -1.8e308, 0.0), (0.0, 0.0, 1e7)])
def test_bad_targets_are_a_clear_error(model, bad):
    with pytest.raises(InvalidInput):
        ik_closed_form(model, bad, 0.0)
    with pytest.raises(InvalidInput):
        ik_numeric(model, bad)


def test_bad_pitch_and_options_are_errors(model):
    with pytest.raises(InvalidInput, match="pitch"):
        ik_closed_form(model, (0.0, 0.9, 0.3), math.nan)
    with pytest.raises(InvalidInput):
        ik_numeric(model, (0.0, 0.9, 0.3), max_iterations=0)
    with pytest.raises(InvalidInput):
        ik_closed_form_batch(model, np.zeros((2, 3)), 0.0, branch=7)


def _refusable_targets(model, count: int):
    """Tool points of configurations outside the joint limits that numeric IK refuses."""
    rng = np.random.default_rng(11)
    found = []
    for q in rng.uniform(-math.pi, math.pi, (4000, 4)):
        if model.within_limits(q[None])[0]:
            continue
        point = tool_point(model, q, check_limits=False)
        result = ik_numeric(model, point)
        if not result.success:
            found.append((point, result))
        if len(found) == count:
            return found
    raise AssertionError("too few refusals to test")


def test_numeric_ik_refuses_only_what_no_configuration_within_the_limits_reaches(model):
    """A refusal is checked against the closed form at every 0.1 degree of tool pitch (an
    independent, dense search): none of its solutions is within the limits."""
    for point, result in _refusable_targets(model, 12):
        assert "within the joint limits" in result.reason and result.searches == 2
        for phi in np.radians(np.arange(-180.0, 180.0, 0.1)):
            with contextlib.suppress(Unreachable):
                assert not ik_closed_form(model, point, phi).success, (point, phi)


def test_numeric_ik_finds_a_target_reached_at_one_pitch_only(model):
    """At full stretch (the workspace's edge) one tool pitch reaches the target: the search
    finds it from the workspace's edge pitches, where a grid would miss it."""
    q = np.array([0.3, 0.7, 0.0, 0.0])
    target = tool_point(model, q)
    start = np.array([0.3, -1.0, 1.5, 0.5])  # far from it: the first search fails
    every_degree = np.radians(np.arange(-180.0, 180.0))
    assert pitch_scan(model, tuple(target), base_sides(model, tuple(target)), every_degree,
                      start)[0] is None
    result = ik_numeric(model, target, q0=start)
    assert result.success and result.residual < 1e-9 and result.searches == 2
    assert np.allclose(tool_point(model, result.joints), target, atol=1e-9)
    assert tool_pitch(model, result.joints) == pytest.approx(0.7, abs=1e-4)


def test_a_search_to_a_target_on_a_joint_limit_takes_the_joint_out_and_converges(model):
    """The active set: targets whose configuration has a pitch joint exactly on a limit,
    searched from 0.3 rad around it (one search, no restart). The step pushes that joint
    outwards, so the search takes it out of the system and solves the task with the other
    two: every search converges (without the active set 122 of these 800 did not, stuck on
    the limit, and the rest took 2.3x the iterations)."""
    rng = np.random.default_rng(3)
    lo, hi = model.limits.lower, model.limits.upper
    Q = rng.uniform(lo, hi, (400, 4))
    for i, q in enumerate(Q):
        q[1 + i % 3] = lo[1 + i % 3] if i % 2 else hi[1 + i % 3]
    failed, iterations = [], 0
    for p, q in zip(tool_points_batch(model, Q), Q, strict=True):
        for pitch in (None, float(q[1:].sum())):
            start = np.clip(q + rng.normal(0, 0.3, 4), lo, hi)
            result = ik_numeric(model, p, pitch, q0=start, restart=False)
            iterations += result.iterations
            if not result.success:
                failed.append((p.tolist(), pitch, start.tolist()))
    assert not failed, f"{len(failed)} of 800 did not converge, the first {failed[0]}"
    assert iterations < 5000  # (3,565 here)
