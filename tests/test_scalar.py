"""The compiled kinematics (twin/arm/_scalar.c) at its boundary: every call the kinematics
and both IKs make equals, bit for bit, the same algorithms written in plain Python
(tests/scalar_reference.py, the C's specification); the tool point and the Jacobian against
numpy's batch functions, which share no code with it; what it returns is a fresh array each
time; bad arguments are a TypeError (never a crash); and no call, failed or not, leaks a
reference or an allocation. (The maths themselves: tests/test_kinematics.py, tests/test_ik.py
and, for the critical pitches and the scan, tests/test_pitches.py against a dense grid of
pitches.)"""

from __future__ import annotations

import contextlib
import copy
import math
import sys
import tracemalloc
from typing import Any

import numpy as np
import pytest

from tests import scalar_reference
from twin.arm import _scalar, ik, kinematics, pitches
from twin.arm.ik import BRANCHES, ik_closed_form, ik_closed_form_batch, ik_numeric
from twin.arm.kinematics import jacobian_task_batch, tool_points_batch
from twin.arm.model import LIMIT_ROUNDING
from twin.errors import Unreachable

#: where the library holds each compiled function: (module, its name there, _scalar's name)
CALLERS = ((kinematics, "planar", "planar"), (kinematics, "point_of", "tool_point"),
           (kinematics, "jacobian_of", "jacobian"), (ik, "closed_form", "closed_form"),
           (ik, "dls", "dls"), (pitches, "critical", "critical"), (pitches, "scan", "scan"),
           (ik, "branches", "branches"))


def same(a: Any, b: Any) -> bool:
    """Bit for bit: floats by their bits (0.0 is not -0.0), arrays by dtype, shape and bytes."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and a.tobytes() == b.tobytes())
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and a.hex() == b.hex()
    if isinstance(a, tuple | list):
        return (type(a) is type(b) and len(a) == len(b)
                and all(same(x, y) for x, y in zip(a, b, strict=True)))
    return type(a) is type(b) and a == b


def test_every_call_equals_the_python_reference_bit_for_bit(model, random_q, monkeypatch):
    """The calls the library makes (the tool point, the Jacobian, the closed form with and
    without near, the numeric IK with its restarts, critical pitches and scans, its active set
    on the limits) recorded, then each made again on the reference: the same bits."""
    calls: list[tuple[str, tuple[Any, ...], Any]] = []
    for module, held, name in CALLERS:
        compiled = getattr(_scalar, name)

        def record(*args: Any, _name: str = name, _compiled: Any = compiled) -> Any:
            result = _compiled(*args)
            calls.append((_name, args, copy.deepcopy(result)))  # (the batch's, changed after)
            return result

        monkeypatch.setattr(module, held, record)
    rng = np.random.default_rng(29)
    Q = random_q(150, seed=29)
    for q in Q:
        kinematics.tool_point(model, q)
        kinematics.jacobian(model, q)
        kinematics.jacobian_position(model, q)
    # targets the arm reaches, some only with a joint on its limit, and some it cannot
    wide = rng.uniform(-math.pi, math.pi, (150, 4))
    P = np.vstack([tool_points_batch(model, Q), tool_points_batch(model, wide, check_limits=False)])
    for k, p in enumerate(P.tolist()):
        near = Q[(k + 1) % len(Q)]
        for pitch in (-math.pi / 2, float(rng.uniform(-3, 3))):
            for keyword in ({}, {"near": near}):
                with contextlib.suppress(Unreachable):  # (refused before or in the call)
                    ik_closed_form(model, p, pitch, **keyword)
        starts = (near if k % 2 else None, model.limits.lower, model.limits.upper)
        if k % 3 == 0:  # the batch: every branch, and one, on a stretch of the targets
            ik_closed_form_batch(model, P[k:k + 10], float(rng.uniform(-3, 3)), near=near)
            ik_closed_form_batch(model, P[k:k + 10], P[k:k + 10, 2], branch=k % 4,
                                 within_limits=False)
        for pitch, q0 in ((None, starts[0]), (-math.pi / 2, starts[0]), (None, starts[1]),
                          (None, starts[2])):  # (from a limit: stuck there, restarted)
            with contextlib.suppress(Unreachable):
                ik_numeric(model, p, pitch, q0=q0)
    counted = {name: sum(1 for c in calls if c[0] == name) for _, _, name in CALLERS}
    assert min(counted.values()) >= 100, str(counted)  # (each was exercised)
    differ = [(name, args) for name, args, result in calls
              if not same(getattr(scalar_reference, name)(*args), result)]
    assert not differ, f"{len(differ)} of {len(calls)} differ, the first: {differ[0]}"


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
    ("branches", ((0.1, 0.2, 0.3, 0.4), *[np.zeros(2)] * 4, [0, 1])),  # indices a list
    ("branches", ((0.1, 0.2, 0.3, 0.4), *[np.zeros(2)] * 4, ())),  # no branch
    ("branches", ((0.1, 0.2, 0.3, 0.4), *[np.zeros(2)] * 3, [{}, {}], (0,))),
])
def test_bad_arguments_are_a_type_error(call, args):
    with pytest.raises(TypeError):
        getattr(_scalar, call)(*args)


def every_kind_of_call(model: Any) -> None:
    """Each compiled function once or more, with good arguments and bad."""
    L, lo, hi = model.lengths, model.limits.lower_floats, model.limits.upper_floats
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
    _scalar.dls(L, lo, hi, (5.0, 0.1, 0.2), None, [0.0, 0.5, -0.5, 0.0], 1e-9, 5,
                math.inf, 0.1, 1e-9)  # (not converged)
    for z in (0.2, 5.0):  # a scan with solutions, and one refused
        radial = [0.3 - L[0], -0.3 - L[0]]
        _scalar.scan(L, lo, hi, z, [0.0, -math.pi], radial,
                     _scalar.critical(L, lo, hi, z, radial), [0.0, 0.5, -0.5, 0.0], 1,
                     LIMIT_ROUNDING)
    xyz = np.array([[0.3, 0.1, 0.2], [5.0, 0.0, 0.1], [0.0, 0.0, 0.3]])  # (reached or not)
    for indices in ((0, 1, 2, 3), (3,)):
        _scalar.branches(L, xyz[:, 0], xyz[:, 1], xyz[:, 2], np.array([-1.5, 0.4, 3.0]),
                         indices)
    for bad in ((np.zeros(3), (0, 4)), (np.zeros(2), (0,))):  # a branch 4, lengths apart
        try:
            _scalar.branches(L, xyz[:, 0], xyz[:, 1], xyz[:, 2], *bad)
        except ValueError:
            pass
        else:
            raise AssertionError(f"branches took {bad}")
    try:  # (not pytest.raises: its traceback would hold the locals)
        _scalar.closed_form(L, lo, hi, 0.3, 0.1, 0.2, 0.3, -1.5, True, 1e-9, BRANCHES[:2],
                            None)
    except TypeError:
        pass
    else:
        raise AssertionError("two names were taken")


def test_no_call_leaks_a_reference(model):
    """The objects the module is handed or hands back borrowed (the lengths, the limits, the
    branch names) have the same reference counts after many calls, good and bad ones; True,
    False and None within a few (any other thread of the process, a server a test left
    running, takes and drops them meanwhile: a reference leaked or lost per call would be
    2,000)."""
    L, lo, hi = model.lengths, model.limits.lower_floats, model.limits.upper_floats
    watched, shared = (L, lo, hi, *BRANCHES), (True, False, None)
    before = [sys.getrefcount(obj) for obj in (*watched, *shared)]
    for _ in range(2000):
        every_kind_of_call(model)
    after = [sys.getrefcount(obj) for obj in (*watched, *shared)]
    assert after[:len(watched)] == before[:len(watched)]
    assert all(abs(a - b) < 200 for a, b in zip(after[len(watched):], before[len(watched):],
                                                 strict=True)), (before, after)


def test_no_call_leaks_an_allocation(model):
    """What the calls allocate (their arrays, tuples, floats, lists, the scan's buffers) is
    all freed: the memory tracemalloc traces (Python's allocators and numpy's array data)
    and the count of Python's allocated blocks are where they were after 2,000 rounds. (An
    array leaked per search would be ~0.4 MB and 6,000 blocks here.)"""
    for _ in range(200):  # (caches and free lists warmed up)
        every_kind_of_call(model)
    tracemalloc.start()
    try:
        memory, blocks = tracemalloc.get_traced_memory()[0], sys.getallocatedblocks()
        for _ in range(2000):
            every_kind_of_call(model)
        grown = tracemalloc.get_traced_memory()[0] - memory
        more_blocks = sys.getallocatedblocks() - blocks
    finally:
        tracemalloc.stop()
    assert grown < 16_000 and more_blocks < 200, (grown, more_blocks)
