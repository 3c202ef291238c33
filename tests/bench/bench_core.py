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


def ikpy_peer(targets: np.ndarray) -> tuple[list[float], int]:
    from ikpy.chain import Chain

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        chain = Chain.from_urdf_file(str(DEFAULT_URDF), base_elements=["base_link"],
                                     active_links_mask=[False, True, True, True, True, False])
    home = [0.0, *MODEL.named_poses["home"], 0.0]
    ok = 0
    times = []
    for p in targets:
        start = time.perf_counter()
        q = chain.inverse_kinematics(target_position=p, initial_position=home)
        times.append(time.perf_counter() - start)
        ok += np.linalg.norm(chain.forward_kinematics(q)[:3, 3] - p) < 1e-6
    return times, ok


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
    rows.append(("Jacobian 6x4, one configuration", f"{jac * 1e6:.2f} us/call", ""))

    P = tool_points_batch(MODEL, Q[:n_ik])
    pitch = Q[:n_ik, 1:].sum(axis=1)
    targets = list(zip(P.tolist(), pitch.tolist(), strict=True))
    cf = each(lambda tp: ik_closed_form(MODEL, tp[0], tp[1]), targets)
    rows.append(("closed-form IK, one target (all solutions)",
                 f"{statistics.median(cf) * 1e6:.2f} us/call", "<= 5 us"))
    PB, pitchB = tool_points_batch(MODEL, Q[:100_000]), Q[:100_000, 1:].sum(axis=1)
    cfb = per_call(lambda: ik_closed_form_batch(MODEL, PB, pitchB), 1, 5)
    rows.append(("closed-form IK batch, 1e5 targets", f"{cfb / len(PB) * 1e9:.0f} ns/target",
                 ""))

    for label, use_pitch in (("position", False), ("position + pitch", True)):
        results = []

        def solve(tp, use_pitch=use_pitch, results=results):
            results.append(ik_numeric(MODEL, tp[0], tp[1] if use_pitch else None))

        times = each(solve, targets)
        ok = sum(r.success and r.residual < 1e-6 for r in results)
        rows.append((f"numeric IK ({label}), {n_ik} random targets",
                     f"{100 * ok / n_ik:.2f} % ok, median {statistics.median(times) * 1e6:.1f} us,"
                     f" p99 {np.percentile(times, 99) * 1e6:.0f} us",
                     "100 %, median <= 20 us"))
        if not use_pitch:
            numeric_median = statistics.median(times)
    ikpy_times, ikpy_ok = ikpy_peer(P[:n_ikpy])
    rows.append((f"  peer: ikpy (position), first {n_ikpy} targets",
                 f"{100 * ikpy_ok / n_ikpy:.1f} % ok, median "
                 f"{statistics.median(ikpy_times) * 1e6:.0f} us",
                 f"armtwin {statistics.median(ikpy_times) / numeric_median:.0f}x faster "
                 f"(target >= 300x)"))

    def line() -> None:
        plan_line(MODEL, [0, 0.9, 0.3], [0, 0.9, 0], -math.pi / 2, "constant", 3.0).sample(1e-3)

    rows.append(("line 3 s, planned + sampled at 1 kHz", f"{per_call(line, 20) * 1e3:.2f} ms",
                 "<= 2 ms"))

    print_table(("what", "measured", "target / peer"), rows)


if __name__ == "__main__":
    main()
