"""Benchmark of the pure core: kinematics, IK and line planning, with peers in the same run.

Run: `make bench` (or `.venv/bin/python tests/bench/bench_core.py [--quick]`). Prints one
table; every row is measured now, on this machine. Times are medians of repeated runs (the
machine is shared and noisy); "target" is the issue's goal for the row.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table
from twin.arm.ik import ik_closed_form, ik_closed_form_batch, ik_numeric
from twin.arm.kinematics import jacobian, tool_point, tool_points_batch
from twin.arm.line import plan_line
from twin.arm.trajectory import plan_joint
from twin.description import DEFAULT_URDF, load_model
from twin.sim.pybullet_arm import load_arm

MODEL = load_model()


def per_call(fn, calls: int, repeats: int = 7) -> float:
    """Median seconds per call of fn() over `repeats` runs of `calls` calls."""
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        runs.append((time.perf_counter() - start) / calls)
    return statistics.median(runs)


def each(fn, items) -> list[float]:
    times = []
    for item in items:
        start = time.perf_counter()
        fn(item)
        times.append(time.perf_counter() - start)
    return times


def pybullet_fk_peer(Q: np.ndarray) -> float:
    import pybullet

    client = pybullet.connect(pybullet.DIRECT)
    arm = load_arm(client)
    body, joints, tool = arm.body, list(arm.joints), arm.tool
    q = [[v] for v in Q[0]]

    def call() -> None:
        pybullet.resetJointStatesMultiDof(body, joints, q, physicsClientId=client)
        pybullet.getLinkState(body, tool, computeForwardKinematics=1, physicsClientId=client)

    seconds = per_call(call, 20000)
    pybullet.disconnect(client)
    return seconds


def jtraj_peer(start: np.ndarray, goal: np.ndarray) -> float | None:
    """roboticstoolbox's jtraj (the textbook quintic, q, qd and qdd of every joint) over the
    same 5 s move at the same 0.1 s times, s per call; its samples checked against armtwin's
    to 1e-12 first; None when the peer is not installed."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import roboticstoolbox as rtb
    except ImportError:
        return None
    times = np.arange(51) * 0.1
    ours = plan_joint(MODEL, start, goal, "quintic", 5.0).sample(0.1)
    theirs = rtb.jtraj(start, goal, times)
    for mine, peer in ((ours.q, theirs.q), (ours.qd, theirs.qd), (ours.qdd, theirs.qdd)):
        assert np.allclose(mine, peer, rtol=0.0, atol=1e-12), np.abs(mine - peer).max()
    return per_call(lambda: rtb.jtraj(start, goal, times), 2000)


def ikpy_peer(targets: np.ndarray) -> tuple[list[float], list[np.ndarray]]:
    """ikpy's position IK of each target from `home`: (seconds per call, joints found)."""
    from ikpy.chain import Chain

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        chain = Chain.from_urdf_file(str(DEFAULT_URDF), base_elements=["base_link"],
                                     active_links_mask=[False, True, True, True, True, False])
    home = [0.0, *MODEL.named_poses["home"], 0.0]
    times, found = [], []
    for p in targets:
        start = time.perf_counter()
        q = chain.inverse_kinematics(target_position=p, initial_position=home)
        times.append(time.perf_counter() - start)
        found.append(np.asarray(q[1:5]))
    return times, found


class Judge:
    """One independent check for every solver: pybullet's forward kinematics of the joints
    found (not the solver's own residual), within the joint limits, residual < 1e-6 m."""

    def __init__(self) -> None:
        import pybullet

        self.pb = pybullet
        self.client = pybullet.connect(pybullet.DIRECT)
        self.arm = load_arm(self.client)

    def ok(self, q: np.ndarray | None, target: np.ndarray) -> bool:
        if q is None or not MODEL.within_limits(np.asarray(q)[None], 1e-9)[0]:
            return False
        pb, arm = self.pb, self.arm
        pb.resetJointStatesMultiDof(arm.body, list(arm.joints), [[v] for v in q],
                                    physicsClientId=self.client)
        state = pb.getLinkState(arm.body, arm.tool, computeForwardKinematics=1,
                                physicsClientId=self.client)
        return float(np.linalg.norm(np.array(state[4]) - target)) < 1e-6

    def rate(self, found, targets) -> str:
        good = sum(self.ok(q, t) for q, t in zip(found, targets, strict=True))
        return f"{100 * good / len(targets):.1f} % ok"


def timed(solve, targets) -> tuple[list[float], list[np.ndarray | None]]:
    times, found = [], []
    for target in targets:
        start = time.perf_counter()
        result = solve(target)
        times.append(time.perf_counter() - start)
        found.append(result.joints if result.success else None)
    return times, found


def spread(times: list[float]) -> str:
    return (f"median {statistics.median(times) * 1e6:.1f} us, p99 "
            f"{np.percentile(times, 99) * 1e6:.0f} us")


def outside_the_limits(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    """Targets inside the workspace that no configuration within the joint limits reaches:
    tool points of configurations outside the limits, refused (and so checked) by the closed
    form at every 0.5 degree of tool pitch."""
    found: list[np.ndarray] = []
    for q in rng.uniform(-math.pi, math.pi, (200 * count, 4)):
        if MODEL.within_limits(q[None])[0]:
            continue
        point = tool_point(MODEL, q, check_limits=False)
        pitches = np.radians(np.arange(-180.0, 180.0, 0.5))
        batch = ik_closed_form_batch(MODEL, np.repeat(point[None], len(pitches), 0), pitches)
        if not batch.success.any():
            found.append(point)
            if len(found) == count:
                break
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer targets (a smoke run)")
    args = parser.parse_args()
    n_ik = 1000 if args.quick else 10_000
    n_ikpy = 50 if args.quick else 300
    rng = np.random.default_rng(2026)
    Q = rng.uniform(MODEL.limits.lower, MODEL.limits.upper, (1_000_000, 4))
    q = Q[0].tolist()
    rows: list[tuple[str, str, str]] = []

    fk = per_call(lambda: tool_point(MODEL, q), 100_000)
    rows.append(("FK, one configuration (tool_point)", f"{fk * 1e6:.2f} us/call", "<= 1 us"))
    peer = pybullet_fk_peer(Q)
    rows.append(("  peer: pybullet reset + getLinkState", f"{peer * 1e6:.2f} us/call",
                 f"armtwin {peer / fk:.1f}x faster"))
    batch = per_call(lambda: tool_points_batch(MODEL, Q), 1, 5)
    rows.append(("FK batch, 1e6 configurations", f"{len(Q) / batch / 1e6:.1f} M/s",
                 ">= 10 M/s"))
    jac = per_call(lambda: jacobian(MODEL, q), 50_000)
    rows.append(("Jacobian 6x4, one configuration", f"{jac * 1e6:.2f} us/call", "<= 1.5 us"))

    P = tool_points_batch(MODEL, Q[:n_ik])
    pitch = Q[:n_ik, 1:].sum(axis=1)
    targets = list(zip(P.tolist(), pitch.tolist(), strict=True))
    cf = each(lambda tp: ik_closed_form(MODEL, tp[0], tp[1]), targets)
    rows.append(("closed-form IK, one target (all solutions)", spread(cf), "<= 5 us"))
    PB, pitchB = tool_points_batch(MODEL, Q[:100_000]), Q[:100_000, 1:].sum(axis=1)
    cfb = per_call(lambda: ik_closed_form_batch(MODEL, PB, pitchB), 1, 5)
    rows.append(("closed-form IK batch, 1e5 targets", f"{cfb / len(PB) * 1e9:.0f} ns/target",
                 ""))

    judge = Judge()
    home = np.array(MODEL.named_poses["home"])
    # the peer and armtwin on the same targets, from the same start, judged the same way
    peer_targets = P[:n_ikpy]
    ikpy_times, ikpy_found = ikpy_peer(peer_targets)
    rows.append((f"  peer: ikpy (position) from home, {n_ikpy} targets",
                 f"{judge.rate(ikpy_found, peer_targets)}, {spread(ikpy_times)}", ""))
    single_times, single = timed(lambda p: ik_numeric(MODEL, p, q0=home, restart=False),
                                 peer_targets)
    rows.append(("numeric IK (position) from home, single shot, same targets",
                 f"{judge.rate(single, peer_targets)}, {spread(single_times)}",
                 f"median {statistics.median(ikpy_times) / statistics.median(single_times):.0f}"
                 f"x ikpy's"))
    full_times, full = timed(lambda p: ik_numeric(MODEL, p, q0=home), peer_targets)
    rows.append(("numeric IK (position) from home, with its restarts, same targets",
                 f"{judge.rate(full, peer_targets)}, {spread(full_times)}",
                 f"p99 {np.percentile(ikpy_times, 99) / np.percentile(full_times, 99):.0f}x "
                 f"ikpy's"))
    for label, use_pitch in (("position", False), ("position + pitch", True)):
        times, found = timed(lambda tp, use_pitch=use_pitch: ik_numeric(
            MODEL, tp[0], tp[1] if use_pitch else None), targets)
        rows.append((f"numeric IK ({label}), {n_ik} random targets",
                     f"{judge.rate(found, P[:n_ik])}, {spread(times)}",
                     "100 %, p99 <= 150 us" + (", median <= 15 us" if not use_pitch else "")))
    refusals = outside_the_limits(rng, 50 if args.quick else 200)
    times, found = timed(lambda p: ik_numeric(MODEL, p), refusals)
    assert not any(q is not None for q in found)
    rows.append((f"numeric IK refusing {len(refusals)} targets outside the joint limits",
                 spread(times), "<= 100 us"))

    def line() -> None:
        plan_line(MODEL, [0, 0.9, 0.3], [0, 0.9, 0], -math.pi / 2, "constant", 3.0).sample(1e-3)

    rows.append(("line 3 s, planned + sampled at 1 kHz", f"{per_call(line, 20) * 1e3:.2f} ms",
                 "<= 1.5 ms"))

    goal = home + 0.5

    def quintic() -> None:
        plan_joint(MODEL, home, goal, "quintic", 5.0).sample(0.1)

    mine = per_call(quintic, 2000)
    rows.append(("quintic 5 s joint move, planned + sampled at 0.1 s", f"{mine * 1e6:.0f} us",
                 "ahead of the peer"))
    peer_quintic = jtraj_peer(home, goal)
    if peer_quintic is None:
        rows.append(("  peer: roboticstoolbox jtraj, same move and times", "not installed",
                     "make bench installs it (.[peers])"))
    else:
        rows.append(("  peer: roboticstoolbox jtraj, same move and times",
                     f"{peer_quintic * 1e6:.0f} us", f"armtwin {peer_quintic / mine:.2f}x faster"))

    print_table(("what", "measured", "target / peer"), rows)


if __name__ == "__main__":
    main()
