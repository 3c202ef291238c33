"""The compiled scalar kinematics (twin/arm/_scalar.c) at its boundary: its results against
numpy's batch functions, which share no code with it; what it returns is a fresh array each
time; bad arguments are a TypeError (never a crash); and no call, failed or not, leaks a
reference. (The maths themselves: tests/test_kinematics.py, tests/test_ik.py and, for the
critical pitches and the scan, tests/test_pitches.py against a dense grid of pitches.)"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from twin.arm import _scalar
from twin.arm.ik import BRANCHES, ik_closed_form_batch
from twin.arm.kinematics import jacobian_task_batch, tool_points_batch
from twin.arm.model import LIMIT_ROUNDING


def test_the_chain_agrees_with_the_batch_functions(model, random_q):
    Q = random_q(2000, seed=11)
    L = model.lengths
    points = np.array([_scalar.tool_point(L, *q) for q in Q.tolist()])
    np.testing.assert_allclose(points, tool_points_batch(model, Q), rtol=0, atol=1e-15)
    J = np.array([_scalar.jacobian(L, *q) for q in Q.tolist()])
    np.testing.assert_allclose(J[:, :3], jacobian_task_batch(model, Q)[:, :3], rtol=0,
                               atol=1e-15)
    r = np.hypot(points[:, 0], points[:, 1])
    planar = np.array([_scalar.planar(L, *q[1:]) for q in Q.tolist()])
    # (r < 0: the arm reaching back over the base)
    np.testing.assert_allclose(np.abs(planar[:, 0]), r, rtol=0, atol=1e-15)
    np.testing.assert_allclose(planar[:, 1], points[:, 2], rtol=0, atol=1e-15)


def test_the_closed_form_agrees_with_the_batch_on_every_branch(model, random_q):
    """Targets from configurations inside and outside the limits, at their own pitch and at
    random ones: the same branches kept, the same joints, the same rejections."""
    rng = np.random.default_rng(5)
    Q = np.vstack([random_q(500, seed=12), rng.uniform(-math.pi, math.pi, (500, 4))])
    P = tool_points_batch(model, Q, check_limits=False)
    pitch = np.concatenate([Q[:700, 1:].sum(axis=1), rng.uniform(-4.0, 4.0, 300)])
    lo, hi = model.limits.lower_floats, model.limits.upper_floats
    kept_total = 0
    for k, branch in enumerate(BRANCHES):
        batch = ik_closed_form_batch(model, P, pitch, branch=k)
        for (x, y, z), phi, ok, joints in zip(P.tolist(), pitch.tolist(), batch.success,
                                              batch.joints, strict=True):
            reachable, kept, rejected = _scalar.closed_form(
                model.lengths, lo, hi, x, y, z, math.hypot(x, y), phi, True, LIMIT_ROUNDING,
                BRANCHES, None)
            mine = {name: (q, residual) for q, residual, name, _ in kept}
            assert (branch in mine) == bool(ok), (x, y, z, phi, branch)
            if branch in mine:
                q, residual = mine[branch]
                np.testing.assert_allclose(q, joints, rtol=0, atol=1e-12)
                assert residual < 1e-12
                kept_total += 1
            elif reachable and branch in rejected:
                assert not model.within_limits(joints[None], LIMIT_ROUNDING)[0]
    assert kept_total > 1000  # (the comparison compared something)


def test_every_array_is_a_fresh_writable_float64_array(model):
    L, q = model.lengths, (0.1, 0.4, -0.8, 0.2)
    first, second = _scalar.tool_point(L, *q), _scalar.tool_point(L, *q)
    first[0] = 99.0
    assert second[0] != 99.0 and first.base is None and first.flags.writeable
    J = _scalar.jacobian(L, *q)
    assert J.shape == (6, 4) and J.dtype == np.float64 and J.flags.c_contiguous
    J[:] = 0.0
    assert _scalar.jacobian(L, *q)[5, 0] == 1.0


@pytest.mark.parametrize(("call", "args"), [
    ("planar", ((0.1, 0.2, 0.3), 0.0, 0.0, 0.0)),  # three lengths
    ("planar", ([0.1, 0.2, 0.3, 0.4], 0.0, 0.0, 0.0)),  # a list, not the model's tuple
    ("planar", ((0.1, 0.2, 0.3, "0.4"), 0.0, 0.0, 0.0)),
    ("planar", ((0.1, 0.2, 0.3, 0.4), 0.0, 0.0)),  # too few
    ("tool_point", ((0.1, 0.2, 0.3, 0.4), 0.0, None, 0.0, 0.0)),
    ("jacobian", ((0.1, 0.2, 0.3, 0.4), 0.0, 0.0, 0.0, 0.0, 0.0)),  # too many
    ("closed_form", ((0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (1.0,) * 4, 0.3, 0.0, 0.1, 0.3, -1.5,
                     True, 1e-9, ("a", "b"), None)),  # two names
    ("closed_form", ((0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (1.0,) * 4, 0.3, 0.0, 0.1, 0.3, -1.5,
                     True, 1e-9, ("a", "b", "c", "d"), [0.0] * 4)),  # near as a list
    ("dls", ((0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (1.0,) * 4, (0.3, 0.0), None, [0.0] * 4,
             1e-9, 10, math.inf, 0.1, 1e-9)),  # a 2-d target
    ("dls", ((0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (1.0,) * 4, (0.3, 0.0, 0.1), "up", [0.0] * 4,
             1e-9, 10, math.inf, 0.1, 1e-9)),  # a pitch that is not a number
    ("dls", ((0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (1.0,) * 4, (0.3, 0.0, 0.1), None, [0.0] * 4,
             1e-9, 10.5, math.inf, 0.1, 1e-9)),  # iterations not an integer
    ("critical", ((0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (1.0,) * 4, 0.1, [0.2, 0.3, 0.4])),
    ("scan", ((0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (1.0,) * 4, 0.1, [0.0], [0.2, 0.3], [0.5],
              [0.0] * 4, 1, 1e-9)),  # two radials for one yaw
    ("scan", ((0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (1.0,) * 4, 0.1, [0.0], [0.2], (0.5,),
              [0.0] * 4, 1, 1e-9)),  # the pitches a tuple
    ("scan", ((0.1, 0.2, 0.3, 0.4), (0.0,) * 4, (1.0,) * 4, 0.1, [0.0], [0.2], [0.5, None],
              [0.0] * 4, 1, 1e-9)),
])
def test_bad_arguments_are_a_type_error(call, args):
    with pytest.raises(TypeError):
        getattr(_scalar, call)(*args)


def test_no_call_leaks_a_reference(model):
    """The objects the module is handed or hands back borrowed (the lengths, the limits, the
    branch names) have the same reference counts after many calls, good and bad ones."""
    L, lo, hi = model.lengths, model.limits.lower_floats, model.limits.upper_floats
    watched = (L, lo, hi, *BRANCHES, True, False, None)
    before = [sys.getrefcount(obj) for obj in watched]
    for _ in range(2000):
        _scalar.planar(L, 0.1, 0.2, 0.3)
        _scalar.tool_point(L, 0.0, 0.1, 0.2, 0.3)
        _scalar.jacobian(L, 0.0, 0.1, 0.2, 0.3)
        for phi in (-1.5, 0.4, 3.0):  # kept, rejected and unreachable branches
            for near in (None, (0.3, 0.5, -0.5, 0.0)):
                _scalar.closed_form(L, lo, hi, 0.3, 0.1, 0.2, math.hypot(0.3, 0.1), phi, True,
                                    LIMIT_ROUNDING, BRANCHES, near)
        _scalar.dls(L, lo, hi, (0.3, 0.1, 0.2), None, [0.0, 0.5, -0.5, 0.0], 1e-9, 50,
                    math.inf, 0.1, 1e-9)
        _scalar.dls(L, lo, hi, (0.3, 0.1, 0.2), -1.5, [0.0, 0.5, -0.5, 0.0], 1e-9, 50,
                    math.inf, 0.1, 1e-9)
        for z in (0.2, 5.0):  # a scan with solutions, and one refused
            radial = [0.3 - L[0], -0.3 - L[0]]
            _scalar.scan(L, lo, hi, z, [0.0, -math.pi], radial,
                         _scalar.critical(L, lo, hi, z, radial), [0.0, 0.5, -0.5, 0.0], 1,
                         LIMIT_ROUNDING)
        try:  # (not pytest.raises: its traceback would hold the locals)
            _scalar.closed_form(L, lo, hi, 0.3, 0.1, 0.2, 0.3, -1.5, True, 1e-9, BRANCHES[:2],
                                None)
        except TypeError:
            pass
        else:
            raise AssertionError("two names were taken")
    assert [sys.getrefcount(obj) for obj in watched] == before
