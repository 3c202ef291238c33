"""The shadow: a pybullet DIRECT world of the arm and the cell's fixed objects, owned by the
control loop's thread, set every cycle to the twin's estimated joints.

It answers what the twin cannot see in the feedback: the tool pose as pybullet computes it,
the clearance from every link to the cell and between non-adjacent links, and whether a plan
stays clear before it is sent. It never reads the emulator's world (the plant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet

from ..arm.kinematics import joint_points_batch, tool_pose
from ..arm.model import ArmModel
from ..description import TOOL_LINK
from ..errors import TrajectoryRefused
from ..layout import Box, CellLayout, load_layout
from .pybullet_arm import load_arm

#: how far (m) the clearance queries look; beyond it a clearance is reported as this
HORIZON = 0.5
#: link pairs that can touch: not neighbours in the chain (link4-tool are one rigid body)
SELF_PAIRS = (("base_link", "link2"), ("base_link", "link3"), ("base_link", "link4"),
              ("base_link", TOOL_LINK), ("link1", "link3"), ("link1", "link4"),
              ("link1", TOOL_LINK), ("link2", "link4"), ("link2", TOOL_LINK))
#: links that can reach the cell's objects
MOVING = ("link2", "link3", "link4", TOOL_LINK)


@dataclass(frozen=True)
class Clearance:
    """Smallest distances, m (negative: penetration): from a moving link to a cell object,
    and between two non-adjacent links; with the links involved."""

    cell_m: float
    cell_link: str
    self_m: float
    self_pair: tuple[str, str]


@dataclass(frozen=True)
class Payload:
    """A piece the cup holds, for plan checks: a disc of `radius` (m; a square piece's half
    diagonal, so any turn of it fits) and `thickness` (m), on the cup's axis with its top
    `top` m beyond the lip (negative: the bellows is compressed)."""

    radius: float
    thickness: float
    top: float


class Shadow:
    """The twin's model world; `margin` (m) is the clearance a plan must keep."""

    def __init__(self, model: ArmModel, layout: CellLayout | None = None,
                 margin: float = 0.003) -> None:
        self.model = model
        self.layout = layout or load_layout()
        self.margin = margin
        c = self.client = pybullet.connect(pybullet.DIRECT)
        self.body = load_arm(c)
        self.arm, self.link = self.body.body, self.body.links
        self.objects = [self._box(box) for box in self.layout.fixed_boxes()]
        self._payload: tuple[Payload, int] | None = None
        #: distance queries made so far (a plan check's cost is their count: lockstep.py)
        self.queries = 0

    def _box(self, box: Box) -> int:
        shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=box.half_extents,
                                              physicsClientId=self.client)
        return pybullet.createMultiBody(0, shape, basePosition=box.center,
                                        physicsClientId=self.client)

    def close(self) -> None:
        pybullet.disconnect(self.client)

    def set_joints(self, q: np.ndarray) -> None:
        self.body.set_joints(q)

    def tool_pose(self) -> np.ndarray:
        """T_base_tool (4, 4) as pybullet sees it (single precision)."""
        return self.body.pose(TOOL_LINK)

    def _distance(self, body_b: int, link_a: str, link_b: int) -> float:
        self.queries += 1
        points = pybullet.getClosestPoints(self.arm, body_b, HORIZON, self.link[link_a], link_b,
                                           physicsClientId=self.client)
        return min((p[8] for p in points), default=HORIZON)

    def clearance(self) -> Clearance:
        """Clearances at the joints last set."""
        cell = min(((self._distance(body, name, -1), name) for name in MOVING
                    for body in self.objects), default=(HORIZON, ""))
        own = min((self._distance(self.arm, a, self.link[b]), (a, b)) for a, b in SELF_PAIRS)
        return Clearance(cell[0], cell[1], own[0], own[1])

    def _payload_body(self, payload: Payload) -> int:
        if self._payload is not None and self._payload[0] == payload:
            return self._payload[1]
        if self._payload is not None:
            pybullet.removeBody(self._payload[1], physicsClientId=self.client)
        shape = pybullet.createCollisionShape(pybullet.GEOM_CYLINDER, radius=payload.radius,
                                              height=payload.thickness,
                                              physicsClientId=self.client)
        body = pybullet.createMultiBody(0, shape, physicsClientId=self.client)
        self._payload = (payload, body)
        return body

    def payload_clearance(self, q: np.ndarray, payload: Payload) -> float:
        """The held piece's smallest distance to the cell's objects at joints q, m."""
        body = self._payload_body(payload)
        T = tool_pose(self.model, q, check_limits=False)
        axis = T[:3, 0]
        centre = T[:3, 3] + axis * (payload.top + payload.thickness / 2)
        # the cylinder's own axis is z; a disc is the same either way up, so turn z onto
        # whichever of +-axis is nearer (never the degenerate half turn)
        a = axis if axis[2] >= 0.0 else -axis
        x, y, z = float(-a[1]), float(a[0]), 0.0  # z cross a
        w = 1.0 + float(a[2])
        norm = math.sqrt(x * x + y * y + z * z + w * w)
        quaternion = (x / norm, y / norm, z / norm, w / norm)
        pybullet.resetBasePositionAndOrientation(body, centre.tolist(), quaternion,
                                                 physicsClientId=self.client)
        self.queries += len(self.objects)
        return min((p[8] for obj in self.objects for p in pybullet.getClosestPoints(
            body, obj, HORIZON, physicsClientId=self.client)), default=HORIZON)

    def check_plan(self, t: np.ndarray, Q: np.ndarray, payload: Payload | None = None) -> None:
        """Refuse (TrajectoryRefused, first offending sample) a plan sampled at t (N,) s as
        Q (N, 4) rad: joint limits, every joint point inside the workspace box, clearance to
        the cell and between links above the margin, and of a held piece (payload) to the
        cell."""
        lo, hi = self.model.limits.lower, self.model.limits.upper
        box = self.layout.workspace
        low = np.array(box.center) - box.half_extents
        high = np.array(box.center) + box.half_extents
        outside = ~self.model.within_limits(Q, 1e-9)
        points = joint_points_batch(self.model, Q)
        out = ~np.all((points >= low) & (points <= high), axis=(1, 2))
        n = len(Q)
        k_limit = int(np.argmax(outside)) if outside.any() else n
        k_box = int(np.argmax(out)) if out.any() else n
        for k in range(min(k_limit, k_box)):  # the earliest problem of any kind is reported
            self.set_joints(Q[k])
            c = self.clearance()
            if c.self_m < self.margin:
                raise TrajectoryRefused(
                    f"sample {k} (t = {t[k]:.3f} s): {c.self_pair[0]} and {c.self_pair[1]} "
                    f"collide (clearance {c.self_m:.4f} m)", reason="self_collision", sample=k,
                    time=float(t[k]))
            if c.cell_m < self.margin:
                raise TrajectoryRefused(
                    f"sample {k} (t = {t[k]:.3f} s): {c.cell_link} hits the cell (clearance "
                    f"{c.cell_m:.4f} m)", reason="collision", sample=k, time=float(t[k]))
            if payload is not None:
                held = self.payload_clearance(Q[k], payload)
                if held < self.margin:
                    raise TrajectoryRefused(
                        f"sample {k} (t = {t[k]:.3f} s): the held piece hits the cell "
                        f"(clearance {held:.4f} m)", reason="collision", sample=k,
                        time=float(t[k]))
        if k_limit < n and k_limit <= k_box:
            k = k_limit
            j = int(np.argmax((Q[k] < lo - 1e-9) | (Q[k] > hi + 1e-9)))
            raise TrajectoryRefused(
                f"sample {k} (t = {t[k]:.3f} s): {self.model.joint_names[j]} = {Q[k, j]:.4f} rad "
                f"outside [{lo[j]:.4f}, {hi[j]:.4f}]", reason="joint_limit", sample=k,
                time=float(t[k]))
        if k_box < n:
            k = k_box
            raise TrajectoryRefused(
                f"sample {k} (t = {t[k]:.3f} s) leaves the workspace box {low.tolist()} .. "
                f"{high.tolist()} m", reason="workspace", sample=k, time=float(t[k]))
