"""Joint-space trajectories: the seed's quintic, minimum time within limits, ruckig, splines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.arm.names import PROFILES
from twin.arm.timing import TimeLaw
from twin.arm.trajectory import plan_joint, plan_waypoints, sample_times
from twin.errors import InvalidInput, JointLimitError, TrajectoryRefused

# the seed's printed joint polynomials: q = a5 t^5 + a4 t^4 + a3 t^3 + a0, T = 5 s
SEED = np.array([
    [-0.0334416864159532, 0.128339041056868, -0.0385017123170604, 0.00308013698536483],
    [0.0152213360253963, -0.00722551520565602, 0.00216765456169681, -0.000173412364935744],
    [-0.257649789992278, 0.0671411060342458, -0.0201423318102737, 0.0016113865448219],
    [1.25254767574043, -0.20909610586332, 0.0627288317589958, -0.00501830654071967],
])  # columns a0, a3, a4, a5


def seed_q(t: float) -> np.ndarray:
    a0, a3, a4, a5 = SEED.T
    return a0 + a3 * t**3 + a4 * t**4 + a5 * t**5


def test_quintic_reproduces_the_seed_coefficients(model):
    plan = plan_joint(model, seed_q(0.0), seed_q(5.0), "quintic", 5.0)
    c = plan.coefficients
    assert c.shape == (4, 6)
    assert np.allclose(c[:, [0, 3, 4, 5]], SEED, rtol=0, atol=1e-12)
    assert np.allclose(c[:, [1, 2]], 0.0, atol=1e-15)
    samples = plan.sample(0.1)
    assert len(samples.t) == 51
    assert np.allclose(samples.q, [seed_q(t) for t in samples.t], atol=1e-12)
    assert np.allclose(samples.qd[[0, -1]], 0) and np.allclose(samples.qdd[[0, -1]], 0)


def numeric_rates(plan, dt=1e-4):
    s = plan.sample(dt)
    return s, np.gradient(s.q, s.t, axis=0), np.gradient(s.qd, s.t, axis=0)


@pytest.mark.parametrize("profile", PROFILES)
def test_minimum_time_moves_touch_a_limit_and_never_pass_it(model, profile):
    start, goal = model.pose("home"), np.array([1.2, 0.4, 0.6, -1.0])
    plan = plan_joint(model, start, goal, profile)
    s, qd_fd, _ = numeric_rates(plan)
    assert np.allclose(s.q[0], start) and np.allclose(s.q[-1], goal, atol=1e-12)
    assert np.allclose(s.qd[[0, -1]], 0, atol=1e-9)
    assert np.allclose(s.qd[1:-1], qd_fd[1:-1], atol=2e-3)  # the rates are the derivatives
    v = np.max(np.abs(s.qd) / model.limits.velocity)
    a = np.max(np.abs(s.qdd) / model.limits.acceleration)
    assert v <= 1 + 1e-9 and a <= 1 + 1e-9
    assert max(v, a) > 0.999  # time-optimal: some limit is reached


def test_point_to_point_moves_on_a_straight_joint_line(model):
    start, goal = model.pose("home"), np.array([1.2, 0.4, 0.6, -1.0])
    for profile in ("quintic", "cubic", "trapezoid"):
        s = plan_joint(model, start, goal, profile).sample(0.01)
        fraction = (s.q - start) / (goal - start)
        assert np.allclose(fraction, fraction[:, :1], atol=1e-12)


def test_trapezoid_minimum_time_is_the_closed_form(model):
    # one joint moving 2 rad at 2 rad/s, 5 rad/s^2: T = 2/2 + 2/5 = 1.4 s
    plan = plan_joint(model, [0, 0, 0, 0], [2.0, 0, 0, 0], "trapezoid")
    assert plan.duration == pytest.approx(1.4, abs=1e-12)
    assert plan_joint(model, [0, 0, 0, 0], [0.1, 0, 0, 0], "trapezoid").duration == \
        pytest.approx(2 * math.sqrt(0.1 / 5.0))
    assert plan_joint(model, [0, 0, 0, 0], [2.0, 0, 0, 0], "quintic").duration == \
        pytest.approx(max(1.875 * 2 / 2.0, math.sqrt(10 / math.sqrt(3) * 2 / 5.0)))


def test_a_given_duration_is_kept_or_refused_with_the_minimum(model):
    start, goal = [0, 0, 0, 0], [2.0, 0, 0, 0]
    for profile in PROFILES:
        plan = plan_joint(model, start, goal, profile, 4.0)
        assert plan.duration == pytest.approx(4.0)
        s = plan.sample(0.001)
        assert np.allclose(s.q[-1], goal, atol=1e-9)
        assert np.max(np.abs(s.qdd[:, 0])) <= model.limits.acceleration[0] + 1e-9
        with pytest.raises(TrajectoryRefused, match="shortest is"):
            plan_joint(model, start, goal, profile, 0.5)


def test_jerk_profile_respects_jerk_limits(model):
    plan = plan_joint(model, model.pose("home"), [1.2, 0.4, 0.6, -1.0], "jerk")
    s = plan.sample(1e-3)
    jerk = np.diff(s.qdd, axis=0) / np.diff(s.t)[:, None]
    assert np.all(np.abs(jerk) <= model.limits.jerk * (1 + 1e-6))
    assert np.all(np.abs(s.qd) <= model.limits.velocity * (1 + 1e-9))
    assert plan.duration > plan_joint(model, model.pose("home"), [1.2, 0.4, 0.6, -1.0],
                                      "trapezoid").duration


def test_jerk_profile_on_ruckigs_boundary_case(model):
    # j3 moving 2 amax^3 / jmax^2 = 0.1 rad from -1.6 is a case ruckig 0.19 alone rejects
    start = np.array([0.0, 1.2, -1.6, -1.17])
    plan = plan_joint(model, start, start + np.array([0.0, 0.0, 0.1, 0.0]), "jerk")
    s = plan.sample(1e-3)
    assert np.allclose(s.q[-1], start + np.array([0.0, 0.0, 0.1, 0.0]), atol=1e-9)
    assert np.all(np.abs(s.qdd) <= model.limits.acceleration * (1 + 1e-9))


def test_spline_through_waypoints_is_c2_and_within_limits(model):
    points = np.array([model.pose("home"), [0.5, 0.8, -0.5, -0.5], [1.0, 0.5, 0.5, -1.0],
                       [0.2, 1.0, -1.2, 0.3]])
    plan = plan_waypoints(model, points)
    s = plan.sample(1e-4)
    for knot, point in zip(plan.knots, points, strict=True):
        q, qd, qdd = plan.evaluate(np.array([knot - 1e-9, knot + 1e-9]))
        assert np.allclose(q, point, atol=1e-7)
        assert np.allclose(qd[0], qd[1], atol=1e-6) and np.allclose(qdd[0], qdd[1], atol=1e-5)
    assert np.allclose(s.qd[[0, -1]], 0, atol=1e-12)
    ratio = max(np.max(np.abs(s.qd) / model.limits.velocity),
                math.sqrt(np.max(np.abs(s.qdd) / model.limits.acceleration)))
    assert ratio == pytest.approx(1.0, abs=1e-3)  # scaled to the shortest timing
    with pytest.raises(TrajectoryRefused, match="limit"):
        plan_waypoints(model, points, times=np.array([0.0, 0.1, 0.2, 0.3]))
    slow = plan_waypoints(model, points, times=np.array([0.0, 2.0, 4.0, 6.0]))
    assert slow.duration == 6.0


def test_sample_times_end_at_the_duration():
    assert np.allclose(sample_times(3.0, 0.1), np.arange(31) * 0.1)
    t = sample_times(1.05, 0.1)
    assert t[-1] == 1.05 and len(t) == 12
    with pytest.raises(InvalidInput):
        sample_times(1.0, 0.0)


def test_csv_has_a_row_per_sample(model):
    text = plan_joint(model, [0, 0, 0, 0], [1.0, 0, 0, 0]).sample(0.1).to_csv()
    lines = text.strip().splitlines()
    assert lines[0].startswith("t,q1,q2,q3,q4,qd1")
    assert float(lines[-1].split(",")[1]) == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [
    dict(profile="septic"), dict(duration=-1.0), dict(duration=math.nan),
    dict(goal=[0, 0, 0]), dict(goal=[0, 0, 9.0, 0]), dict(start=[math.inf, 0, 0, 0])])
def test_bad_plans_are_clear_errors(model, bad):
    args = dict(start=[0, 0, 0, 0], goal=[1.0, 0, 0, 0], profile="quintic", duration=None)
    args.update(bad)
    with pytest.raises(InvalidInput):
        plan_joint(model, args["start"], args["goal"], args["profile"], args["duration"])
    assert JointLimitError.__mro__[1] is InvalidInput


def test_time_laws_validate_and_rise_from_zero_to_one():
    for kind in ("quintic", "cubic", "trapezoid", "constant"):
        s, _, _ = TimeLaw(kind).evaluate(np.array([0.0, 1.0]))
        assert s.tolist() == [0.0, 1.0]
    with pytest.raises(InvalidInput):
        TimeLaw("linear")
    with pytest.raises(InvalidInput):
        TimeLaw("trapezoid", 0.7)


def test_the_benchmarks_rest_to_rest_bound_is_ruckigs_time_optimum():
    """bench_cell judges the cell's moves by a closed-form seven-segment bound written apart
    from the planner; it equals ruckig's time-optimal one-joint duration."""
    from ruckig import InputParameter, Ruckig, Trajectory

    from .bench.bench_cell import rest_to_rest

    rng = np.random.default_rng(1)
    for _ in range(200):
        distance = float(rng.uniform(1e-3, 4.0))
        v, a, j = (float(rng.uniform(*r)) for r in ((0.5, 3.0), (2.0, 8.0), (20.0, 80.0)))
        given = InputParameter(1)
        given.current_position, given.target_position = [0.0], [distance]
        given.max_velocity, given.max_acceleration, given.max_jerk = [v], [a], [j]
        optimum = Trajectory(1)
        Ruckig(1).calculate(given, optimum)
        assert rest_to_rest(distance, v, a, j) == pytest.approx(optimum.duration, abs=1e-9)


def test_a_move_through_a_via_point_does_not_stop_there(model):
    """plan_via: through the via point exactly, with position, velocity and acceleration
    continuous there, at rest at both ends, every limit kept (sampled at 1 ms), faster than
    the C2 spline through the same points; it pickles (the loop's process gets it)."""
    import pickle

    from twin.arm.trajectory import plan_via

    start = np.array([1.5, 0.3, -1.1, -0.8])
    via = np.array([0.0, 0.8, -1.9, -0.5])
    goal = np.array([-1.4, 0.3, -1.0, -0.9])
    chain = plan_via(model, start, via, goal)
    first = chain.segments[0].duration
    q, qd, qdd = chain.evaluate(np.array([0.0, first - 1e-9, first, first + 1e-9,
                                          chain.duration]))
    assert np.allclose(q[0], start, atol=1e-12) and np.allclose(q[-1], goal, atol=1e-12)
    assert np.allclose(q[2], via, atol=1e-9)
    assert np.allclose(qd[[0, -1]], 0.0, atol=1e-12)
    assert abs(qd[2, 0]) > 1.0  # the yaw passes the via at speed
    assert np.allclose(qd[1], qd[3], atol=1e-6) and np.allclose(qdd[1], qdd[3], atol=1e-3)
    t = np.arange(0.0, chain.duration, 1e-3)
    q, qd, qdd = chain.evaluate(t)
    limits = model.limits
    assert np.all(np.abs(qd) <= limits.velocity * (1 + 1e-6))
    assert np.all(np.abs(qdd) <= limits.acceleration * (1 + 1e-6))
    jerk = np.diff(qdd, axis=0) / 1e-3
    assert np.all(np.abs(jerk) <= limits.jerk * 1.01)
    assert np.all(model.within_limits(q, 1e-9))
    spline = plan_waypoints(model, np.array([start, via, goal]))
    assert chain.duration < spline.duration
    again = pickle.loads(pickle.dumps(chain))
    assert np.allclose(again.evaluate(t)[0], q, atol=1e-12)


def test_a_move_through_several_vias_passes_each_and_keeps_the_limits(model):
    """plan_through: through each via exactly, continuous there, at rest at both ends and
    every limit kept (sampled at 1 ms); a joint that does not move on one side of a via
    passes it at rest (the yaw over a vertical leg: the lift before a sweep); one via is
    plan_via."""
    from twin.arm.trajectory import plan_through, plan_via

    start = np.array([1.5, 0.9, -1.6, -0.9])
    lifted = np.array([1.5, 0.8, -1.5, -0.9])  # a rise: the yaw stays
    middle = np.array([0.0, 0.7, -1.5, -0.8])
    low = np.array([-1.4, 0.9, -1.7, -0.8])
    chain = plan_through(model, start, [lifted, middle], low)
    ends = np.cumsum([seg.duration for seg in chain.segments])
    assert len(ends) == 3 and chain.duration == pytest.approx(ends[-1])
    q, qd, _ = chain.evaluate(np.concatenate([[0.0], ends[:-1], [chain.duration]]))
    assert np.allclose(q[1], lifted, atol=1e-9) and np.allclose(q[2], middle, atol=1e-9)
    assert np.allclose(q[-1], low, atol=1e-12) and np.allclose(qd[[0, -1]], 0.0, atol=1e-12)
    assert abs(qd[1, 0]) < 1e-9  # the yaw rests where the lift ends: it did not move there
    assert abs(qd[1, 1]) > 0.1 and abs(qd[2, 0]) > 1.0  # the rest pass at speed
    t = np.arange(0.0, chain.duration, 1e-3)
    q, qd, qdd = chain.evaluate(t)
    assert np.all(np.abs(qd) <= model.limits.velocity * (1 + 1e-6))
    assert np.all(np.abs(qdd) <= model.limits.acceleration * (1 + 1e-6))
    left, right = chain.evaluate(ends[:-1] - 1e-9), chain.evaluate(ends[:-1] + 1e-9)
    assert np.allclose(left[1], right[1], atol=1e-6)  # velocity continuous at the vias
    one = plan_via(model, start, middle, low)
    assert np.allclose(one.evaluate(t)[0], plan_through(model, start, [middle], low)
                       .evaluate(t)[0], atol=1e-12)
    with pytest.raises(JointLimitError, match="via 2"):
        plan_through(model, start, [lifted, np.array([9.0, 0, 0, 0])], low)
