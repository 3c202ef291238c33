"""The plant: the arm and its cell as physics, in a pybullet world the emulator owns.

Joints are stepper-driven: each joint's motor tracks the step generator's position (stiff
position control within the URDF's effort limit); a stalled joint (missed steps) stops
following. The vacuum pump's pressure follows first-order dynamics and seals only on a part
under the cup; a sealed part is held by a constraint whose strength follows the vacuum, and
falls when the vacuum is lost. The twin never reads this world: only the serial feedback.

Frames: pybullet's world frame is the arm's base frame (DH frame 0), z up, m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet

from ..description import DEFAULT_URDF, TOOL_LINK
from ..layout import Box, CellLayout

#: gravity, m/s^2
GRAVITY = 9.81
#: the suction cup's face area, m^2 (25 mm radius)
CUP_AREA = math.pi * 0.025**2


@dataclass
class VacuumModel:
    """Pressure in kPa gauge (negative is suction) with time constants in s.

    Pumping on a sealed cup tends to `sealed_kpa`, on an open cup to `open_kpa`; with the
    pump off the release valve vents towards 0. A leak (fault injection) raises the sealed
    level to `leak_kpa`, too weak to hold.
    """

    sealed_kpa: float = -75.0
    open_kpa: float = -6.0
    leak_kpa: float = -22.0
    tau_pump_s: float = 0.15
    tau_vent_s: float = 0.08
    held_kpa: float = -40.0  # a part sticks below this
    released_kpa: float = -30.0  # ... and drops above this (hysteresis)


class Plant:
    """The physical arm, belt and parts; stepped at a fixed dt (s)."""

    def __init__(self, dt: float = 1e-3, layout: CellLayout | None = None,
                 parts: tuple[tuple[float, float, float, float], ...] = (),
                 vacuum: VacuumModel | None = None) -> None:
        """parts: (x, y, size, thickness) of square parts lying on the belt at start, m."""
        self.dt = dt
        self.layout = layout or CellLayout()
        self.vacuum_model = vacuum or VacuumModel()
        self.client = pybullet.connect(pybullet.DIRECT)
        c = self.client
        pybullet.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        pybullet.setTimeStep(dt, physicsClientId=c)
        self.arm = pybullet.loadURDF(str(DEFAULT_URDF), useFixedBase=True, physicsClientId=c)
        names = {pybullet.getJointInfo(self.arm, j, physicsClientId=c)[12].decode(): j
                 for j in range(pybullet.getNumJoints(self.arm, physicsClientId=c))}
        self.joints = [names[f"link{i}"] for i in (1, 2, 3, 4)]
        self.tool = names[TOOL_LINK]
        self.effort = [pybullet.getJointInfo(self.arm, j, physicsClientId=c)[10]
                       for j in self.joints]
        self.belt = _static_box(c, self.layout.belt)
        self.obstacles = [_static_box(c, box) for box in self.layout.obstacles]
        self.parts: list[int] = []
        for x, y, size, thickness in parts:
            self.spawn_part(x, y, size, thickness)
        self.stalled = [False] * 4
        self.pressure_kpa = 0.0
        self.pump = False
        self.leak = False
        self.held: tuple[int, int] | None = None  # (part body, constraint)
        self.set_joints(np.array([0.0, 1.2, -1.6, -math.pi / 2 + 0.4]))

    def close(self) -> None:
        pybullet.disconnect(self.client)

    def spawn_part(self, x: float, y: float, size: float = 0.08,
                   thickness: float = 0.01) -> int:
        """A square part of `size` (m) and `thickness` (m) lying on the belt at (x, y)."""
        c = self.client
        top = self.layout.belt.top
        half = (size / 2, size / 2, thickness / 2)
        shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half,
                                              physicsClientId=c)
        mass = 2700.0 * size * size * thickness * 0.1  # thin aluminium-ish blank, ~0.2 kg
        body = pybullet.createMultiBody(mass, shape, basePosition=(x, y, top + thickness / 2),
                                        physicsClientId=c)
        pybullet.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=c)
        self.parts.append(body)
        return body

    def set_joints(self, q: np.ndarray) -> None:
        """Place the arm (rad) at rest: power-up position, before any stepping."""
        for j, value in zip(self.joints, q, strict=True):
            pybullet.resetJointState(self.arm, j, float(value), 0.0, physicsClientId=self.client)
        self._targets = np.asarray(q, dtype=float).copy()

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """True joint positions (rad) and velocities (rad/s)."""
        states = pybullet.getJointStates(self.arm, self.joints, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def tool_point(self) -> np.ndarray:
        """The cup's face in the base frame, m (pybullet's own forward kinematics)."""
        state = pybullet.getLinkState(self.arm, self.tool, computeForwardKinematics=1,
                                      physicsClientId=self.client)
        return np.array(state[4])

    def step(self, drive_targets: np.ndarray | None) -> None:
        """Advance dt: motors track `drive_targets` (rad); None: drives off, the holding
        brakes stop the joints (at up to the effort limit) and hold them."""
        c = self.client
        if drive_targets is None:  # holding brakes at the effort limit stop the joints
            pybullet.setJointMotorControlArray(
                self.arm, self.joints, pybullet.VELOCITY_CONTROL, targetVelocities=[0.0] * 4,
                forces=self.effort, physicsClientId=c)
            self._targets = self.joint_state()[0]  # on power-up the drives hold here
        else:
            for i, stalled in enumerate(self.stalled):
                if not stalled:
                    self._targets[i] = drive_targets[i]
            pybullet.setJointMotorControlArray(
                self.arm, self.joints, pybullet.POSITION_CONTROL,
                targetPositions=self._targets.tolist(), positionGains=[0.5] * 4,
                forces=self.effort, physicsClientId=c)
        self._vacuum()
        pybullet.stepSimulation(physicsClientId=c)

    def _sealed_part(self) -> int | None:
        """The part the cup seals on: its face within 2 mm and the cup pointing into it."""
        c = self.client
        state = pybullet.getLinkState(self.arm, self.tool, computeForwardKinematics=1,
                                      physicsClientId=c)
        axis = np.reshape(pybullet.getMatrixFromQuaternion(state[5]), (3, 3))[:, 0]
        if axis[2] > -0.96:  # the cup's approach axis must point down within ~16 degrees
            return None
        for part in self.parts:
            if self.held and part == self.held[0]:
                return part
            if pybullet.getClosestPoints(self.arm, part, 0.002, self.tool, -1,
                                         physicsClientId=c):
                return part
        return None

    def _vacuum(self) -> None:
        m = self.vacuum_model
        part = self._sealed_part() if self.pump else None
        if not self.pump:
            target, tau = 0.0, m.tau_vent_s
        elif part is None:
            target, tau = m.open_kpa, m.tau_pump_s
        else:
            target, tau = (m.leak_kpa if self.leak else m.sealed_kpa), m.tau_pump_s
        self.pressure_kpa += (target - self.pressure_kpa) * (1.0 - math.exp(-self.dt / tau))
        c = self.client
        if self.held is None and part is not None and self.pressure_kpa < m.held_kpa:
            tool = pybullet.getLinkState(self.arm, self.tool, computeForwardKinematics=1,
                                         physicsClientId=c)
            pose = pybullet.getBasePositionAndOrientation(part, physicsClientId=c)
            inverse = pybullet.invertTransform(tool[4], tool[5])
            local = pybullet.multiplyTransforms(*inverse, *pose)
            constraint = pybullet.createConstraint(
                self.arm, self.tool, part, -1, pybullet.JOINT_FIXED, (0, 0, 0), local[0],
                (0, 0, 0), local[1], physicsClientId=c)
            self.held = (part, constraint)
        if self.held is not None:
            if self.pressure_kpa > m.released_kpa:
                pybullet.removeConstraint(self.held[1], physicsClientId=c)
                self.held = None
            else:
                force = -self.pressure_kpa * 1000.0 * CUP_AREA  # N
                pybullet.changeConstraint(self.held[1], maxForce=force, physicsClientId=c)

    def contact_force(self) -> float:
        """Normal force at the cup from everything but a held part, N (the load cell)."""
        held = self.held[0] if self.held else None
        total = 0.0
        for contact in pybullet.getContactPoints(bodyA=self.arm, linkIndexA=self.tool,
                                                 physicsClientId=self.client):
            if contact[2] != held:
                total += contact[9]
        return total

    def part_present(self) -> bool:
        """The pick station's light barrier: a part within pick_radius of the station and
        within 15 mm of the belt's surface (a lifted part is gone from it)."""
        x0, y0 = self.layout.pick_station
        top = self.layout.belt.top
        for part in self.parts:
            (x, y, z), _ = pybullet.getBasePositionAndOrientation(part,
                                                                 physicsClientId=self.client)
            if math.hypot(x - x0, y - y0) < self.layout.pick_radius and z - top < 0.015:
                return True
        return False


def _static_box(client: int, box: Box) -> int:
    """A fixed (mass 0) box body in a pybullet world."""
    shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=box.half_extents,
                                          physicsClientId=client)
    return pybullet.createMultiBody(0, shape, basePosition=box.center, physicsClientId=client)
