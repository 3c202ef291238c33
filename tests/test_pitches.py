"""The critical tool pitches decide a position-only target at every pitch: checked against
the scalar closed form on a dense grid of pitches, an independent search."""

from __future__ import annotations

import contextlib
import math

import numpy as np

from twin.arm.ik import ik_closed_form, ik_numeric
from twin.arm.kinematics import tool_point
from twin.arm.pitches import base_sides, critical_pitches, pitch_scan
from twin.description import load_model
from twin.errors import Unreachable

MODEL = load_model()
#: every 0.1 degree
DENSE = np.radians(np.arange(-180.0, 180.0, 0.1))


def targets(count: int, seed: int) -> list[tuple[float, float, float]]:
    """Tool points of random configurations, within the limits or not, a third of their
    joints put on a limit and some arms stretched or folded: the edges where a band of
    pitches is narrow."""
    rng = np.random.default_rng(seed)
    lo, hi = MODEL.limits.lower, MODEL.limits.upper
    found = []
    for q in rng.uniform(-math.pi, math.pi, (count, 4)):
        snap = rng.random(4) < 0.33
        q = np.where(snap & (rng.random(4) < 0.5), lo, np.where(snap, hi, q))
        if rng.random() < 0.2:
            q[2:] = 0.0  # stretched
        found.append(tuple(tool_point(MODEL, q, check_limits=False)))
    return found


def decided(target: tuple[float, float, float]) -> np.ndarray | None:
    sides = base_sides(MODEL, target)
    if not sides.yaws:
        return None
    pitches = np.array(critical_pitches(MODEL, target, sides.radial))
    return pitch_scan(MODEL, target, sides, pitches, np.zeros(4))[0]


def reached_on_the_grid(target: tuple[float, float, float]) -> bool:
    for phi in DENSE:
        with contextlib.suppress(Unreachable):
            if ik_closed_form(MODEL, target, phi).success:
                return True
    return False


def test_the_critical_pitches_find_whatever_a_dense_grid_finds_and_more():
    """Every target the closed form reaches within the limits at some 0.1 degree of pitch
    is found at the critical pitches, with a solution within the limits that FK puts on the
    target; some are found there that the grid misses (their band of pitches is narrower
    than 0.1 degree); and whatever is not found is refused by the numeric IK too."""
    beyond_the_grid = 0
    for target in targets(150, seed=21):
        joints = decided(target)
        on_grid = reached_on_the_grid(target)
        if on_grid:
            assert joints is not None, target
        if joints is not None:
            assert MODEL.within_limits(joints[None])[0]
            assert np.linalg.norm(tool_point(MODEL, joints) - target) < 1e-9
            beyond_the_grid += not on_grid
        else:
            with contextlib.suppress(Unreachable):
                assert not ik_numeric(MODEL, target).success
    assert beyond_the_grid > 0


def test_a_target_on_the_limits_alone_is_found():
    """The arm stretched with j2 on its upper limit and the base straight ahead (turned
    around, the yaw is outside its limits): one configuration reaches the tool point, at a
    pitch no grid holds."""
    q = np.array([0.0, MODEL.limits.upper[1], 0.0, 0.0])
    target = tuple(tool_point(MODEL, q))
    assert len(base_sides(MODEL, target).yaws) == 1
    assert not reached_on_the_grid(target)
    joints = decided(target)
    assert joints is not None and np.allclose(joints, q, atol=1e-6)
    result = ik_numeric(MODEL, target, q0=[0.0, -1.0, 1.5, 0.5])
    assert result.success and np.allclose(tool_point(MODEL, result.joints), target, atol=1e-9)


def test_each_critical_pitch_has_a_joint_on_a_limit_or_the_wrist_at_full_stretch_or_fold():
    """The critical pitches are what they claim: at each, the closed form (limits not
    applied) has a solution with q2, q3 or q4 on a limit, or q3 at 0 or pi."""
    lo, hi = MODEL.limits.lower, MODEL.limits.upper
    marks = [*((k, v) for k in (1, 2, 3) for v in (lo[k], hi[k])), (2, 0.0), (2, math.pi),
             (2, -math.pi)]
    checked = 0
    for target in targets(60, seed=5):
        sides = base_sides(MODEL, target)
        found = critical_pitches(MODEL, target, sides.radial)
        for phi in found[:len(found) // 2]:  # (then the midpoints)
            with contextlib.suppress(Unreachable):
                result = ik_closed_form(MODEL, target, phi, within_limits=False)
                assert any(abs(s.joints[k] - v) < 1e-6 for s in result.solutions
                           for k, v in marks), (target, phi)
                checked += 1
    assert checked > 500
