"""The 3D view's planning, apart from its drawing (server/view.py): the draggable target's
cup-down IK solution nearest where the arm is, and the stored plan from the arm's hold point
to it. Pure functions of the model, the twin's snapshot and the target point (m, base frame);
viser never enters here."""

from __future__ import annotations

import math

import numpy as np

from twin.arm.ik import ik_closed_form
from twin.arm.model import ArmModel
from twin.arm.trajectory import JointTrajectory, plan_joint
from twin.errors import ArmtwinError
from twin.sync.snapshot import Snapshot

#: the target's tool pitch: the cup pointing down, rad
DOWN = -math.pi / 2


def target_solution(model: ArmModel, snapshot: Snapshot | None, point: np.ndarray
                    ) -> tuple[np.ndarray | None, str]:
    """The cup-down IK solution at `point` nearest the arm's joints (the home pose before any
    snapshot), with the text the view shows: the joints, or why there is none."""
    near = np.array(snapshot.q) if snapshot is not None else model.pose("home")
    where = ", ".join(f"{v:.3f}" for v in point)
    try:
        result = ik_closed_form(model, point, DOWN, near=near)
    except ArmtwinError as exc:  # out of reach: how far, in the message
        return None, f"target ({where}) m: **{exc}**"
    if not result.success:
        return None, f"target ({where}) m: **{result.reason}**"
    q = result.joints
    return q, f"target ({where}) m: q = ({', '.join(f'{v:.3f}' for v in q)}) rad"


def plan_to(model: ArmModel, snapshot: Snapshot, q: np.ndarray) -> JointTrajectory:
    """The minimum-time quintic joint plan from the arm's hold point to `q` (rad);
    ArmtwinError if none is allowed."""
    return plan_joint(model, np.array(snapshot.q_command), q, "quintic")
