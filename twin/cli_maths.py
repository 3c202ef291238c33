"""The command line's maths: fk, ik, plan and demo (twin/cli.py parses them), on the arm
model; one JSON document with --json, as docs/cli.md names its fields."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .arm.ik import ik_closed_form, ik_numeric
from .arm.kinematics import tool_pitch, tool_point, tool_pose
from .arm.line import plan_line
from .arm.model import ArmModel
from .arm.seed import SEED_P1, SEED_P2, SEED_P3, SEED_PITCH
from .arm.trajectory import JointTrajectory, PointToPoint, plan_joint
from .errors import InvalidInput


def run_maths(model: ArmModel, args: argparse.Namespace) -> int:
    """Run fk, ik, plan or demo as parsed; 0 (errors raise ArmtwinError)."""
    if args.command == "demo":
        _demo(model)
        return 0
    if args.command == "plan":
        if args.csv and args.json:
            raise InvalidInput("--csv and --json both write the samples: choose one")
        trajectory = _plan(model, args)
        if args.csv == "-":
            sys.stdout.write(trajectory.sample(args.dt).to_csv())
            return 0
        if args.csv:
            Path(args.csv).write_text(trajectory.sample(args.dt).to_csv())
        if not args.json:
            _print_samples(trajectory, args.dt)
            return 0
        document = plan_document(trajectory, args.dt)
    else:
        document = (_fk if args.command == "fk" else _ik)(model, args)
        if not args.json:
            for key, value in document.items():
                if key != "position":  # (the JSON's deprecated alias of point)
                    print(f"{key}: {json.dumps(value)}")
            return 0
    json.dump(document, sys.stdout)
    print()
    return 0


def _numbers(values: Sequence[str], count: int, what: str) -> list[float]:
    try:
        numbers = [float(v) for v in values]
    except ValueError:
        raise InvalidInput(f"{what} must be {count} numbers, got {' '.join(values)}") from None
    if len(numbers) != count:
        raise InvalidInput(f"{what} must be {count} numbers, got {len(numbers)}")
    return numbers


def _joints(model: ArmModel, values: Sequence[str], what: str, pitch: float = SEED_PITCH,
            near: np.ndarray | None = None) -> np.ndarray:
    """A named pose (one word), four joint values (rad), or a tool point X Y Z (m) reached
    at `pitch` (cup down by default) on the IK branch nearest `near`."""
    if len(values) == 1 and not values[0].lstrip("+-").replace(".", "", 1).isdigit():
        return model.pose(values[0])
    if len(values) == 3:
        point = _numbers(values, 3, what)
        return ik_closed_form(model, point, pitch, near=near).joints
    if len(values) != 4:
        raise InvalidInput(f"{what} takes a pose name, Q1..Q4 (rad) or X Y Z (m), got "
                           f"{len(values)} values")
    return model.check_joints(_numbers(values, 4, what), what=what)


def _fk(model: ArmModel, args: argparse.Namespace) -> dict[str, Any]:
    q = model.check_joints(_numbers(args.joints, 4, "joints"))
    point = tool_point(model, q).tolist()
    return {"joints": q.tolist(), "point": point, "pitch": tool_pitch(model, q),
            "T": tool_pose(model, q).tolist(), "position": point}  # (point's name before)


def _ik(model: ArmModel, args: argparse.Namespace) -> dict[str, Any]:
    target = _numbers(args.position, 3, "position")
    near = model.check_joints(_numbers(args.near, 4, "--near"), within_limits=False) \
        if args.near else None
    if args.pitch is None or args.method == "numeric":
        result = ik_numeric(model, target, args.pitch, q0=near)
    else:
        result = ik_closed_form(model, target, args.pitch, near=near)
    if not result.success:
        raise InvalidInput(result.reason)
    chosen = result.solutions if args.all else result.solutions[:1]
    return {"point": target, "pitch": args.pitch, "iterations": result.iterations,
            "solutions": [{"joints": s.joints.tolist(), "residual": s.residual,
                           "branch": s.branch} for s in chosen],
            "position": target}  # (point's name before)


def _plan(model: ArmModel, args: argparse.Namespace) -> JointTrajectory:
    if args.kind == "joint":
        if args.timing is not None:
            raise InvalidInput("--timing is for line plans; use --profile")
        start = _joints(model, args.start, "--from", args.pitch)
        return plan_joint(model, start, _joints(model, args.goal, "--to", args.pitch, start),
                          args.profile or "quintic", args.duration)
    if args.profile is not None:
        raise InvalidInput("--profile is for joint plans; use --timing")
    return plan_line(model, _numbers(args.start, 3, "--from"), _numbers(args.goal, 3, "--to"),
                     args.pitch, args.timing or "quintic", args.duration, dt=args.dt)


def plan_document(trajectory: JointTrajectory, dt: float) -> dict[str, Any]:
    """A plan as JSON: profile, duration, coefficients (or null) and its samples at dt."""
    samples = trajectory.sample(dt)
    coefficients = trajectory.coefficients if isinstance(trajectory, PointToPoint) else None
    return {
        "profile": trajectory.profile, "duration": trajectory.duration,
        "coefficients": None if coefficients is None else coefficients.tolist(),
        "samples": {"t": samples.t.tolist(), "q": samples.q.tolist(), "qd": samples.qd.tolist(),
                    "qdd": samples.qdd.tolist(), "tool": samples.tool.tolist(),
                    "pitch": samples.pitch.tolist()},
    }


def _print_samples(trajectory: JointTrajectory, dt: float) -> None:
    s = trajectory.sample(dt)
    print(f"{trajectory.profile} trajectory, {trajectory.duration:.4f} s, {len(s.t)} samples")
    print(f"{'t':>7} " + " ".join(f"{'q' + str(i):>8}" for i in range(1, 5))
          + f" {'x':>8} {'y':>8} {'z':>8}")
    for k in range(len(s.t)):
        print(f"{s.t[k]:7.3f} " + " ".join(f"{v:8.4f}" for v in s.q[k])
              + " " + " ".join(f"{v:8.4f}" for v in s.tool[k]))


def _demo(model: ArmModel) -> None:
    print(f"armtwin: {model.name}, links L1..L4 = {model.lengths} m, reach {model.reach:.3f} m")
    print(f"{'joint':>5} {'lower':>8} {'upper':>8} {'vel':>6} {'acc':>6} {'jerk':>6}")
    lim = model.limits
    for i, name in enumerate(model.joint_names):
        print(f"{name:>5} {lim.lower[i]:8.4f} {lim.upper[i]:8.4f} {lim.velocity[i]:6.2f} "
              f"{lim.acceleration[i]:6.2f} {lim.jerk[i]:6.1f}")
    home = model.pose("home")
    q1 = ik_closed_form(model, SEED_P1, SEED_PITCH, near=home).joints
    q2 = ik_closed_form(model, SEED_P2, SEED_PITCH, near=q1).joints
    print(f"\nSeed joint move {SEED_P1} -> {SEED_P2} m, cup down, quintic over 5 s:")
    _print_samples(plan_joint(model, q1, q2, "quintic", 5.0), 0.5)
    fastest = plan_joint(model, q1, q2, "jerk")
    print(f"(the same move jerk-limited within the joint limits takes {fastest.duration:.3f} s)")
    print(f"\nSeed line {SEED_P2} -> {SEED_P3} m, constant speed over 3 s:")
    _print_samples(plan_line(model, SEED_P2, SEED_P3, SEED_PITCH, "constant", 3.0, near=q2), 0.5)
