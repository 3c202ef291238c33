"""The plant: the arm and its cell as physics, in a pybullet world the emulator owns.

Joints are steppers through reducers (twin/emulator/stepper.py): each rotor lags its step by
its load angle, within a pull-out torque that falls with speed; overloaded it slips whole
tooth pitches, and an injected stall (missed steps) stops it following: steps lost stay lost
when it turns again (the encoder shows it).
The suction cup's bellows is a spring (the load cell reads its compression) and seals only
when its lip sits on a piece, fully inside the piece's edges; the vacuum pump's pressure
follows first-order dynamics; a sealed piece is held by a constraint whose strength follows
the vacuum, and falls when the vacuum is lost. The input conveyor indexes pieces to the pick
station (or flushes them into the reject chute), the output conveyor carries blanks away.
The twin never reads this world: only the serial feedback.

Frames: pybullet's world frame is the arm's base frame (DH frame 0), z up, m.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pybullet

from ..layout import Box, CellLayout, load_layout
from ..link.protocol import BeltMode, PieceKind
from ..sim.pybullet_arm import load_arm
from .bodies import Piece, bounds, static_box
from .stepper import steppers
from .vacuum import CupWear, GaugeDrift, VacuumModel

#: gravity, m/s^2
GRAVITY = 9.81
#: how far beyond each joint's URDF limit its mechanical end stop sits, rad: the limit switch
#: trips at the limit (twin/emulator/server.py, firmware/sim/chip.c), and a joint that does
#: not stop there runs on into the stop (pybullet would otherwise stop it at the limit itself,
#: hiding any overtravel past the switch)
END_STOP_MARGIN = 0.1
#: how far apart the cup's ray and a body's bounds must be (m) for the ray not to be cast: a
#: margin over the shapes' own (bullet's convex margin is 4 mm, inside a box's extents)
RAY_MARGIN = 0.01


#: joint speeds under which an engaged brake has brought the arm to rest, rad/s: from there it
#: holds the joints where they are (pybullet's velocity motor alone lets a loaded joint creep,
#: 0.15 mrad/s on j4)
BRAKE_REST = 1e-3

class Plant:
    """The physical arm, conveyors and pieces; stepped at a fixed dt (s)."""

    def __init__(self, dt: float = 1e-3, layout: CellLayout | None = None,
                 parts: tuple[tuple[float, float, float, float], ...] = (),
                 vacuum: VacuumModel | None = None) -> None:
        """parts: (x, y, size, thickness) of square pieces lying on the belt at start, m."""
        self.dt = dt
        self.layout = layout or load_layout()
        self.vacuum_model = vacuum or VacuumModel()
        self.cup = self.layout.cup
        self.client = pybullet.connect(pybullet.DIRECT)
        c = self.client
        pybullet.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        pybullet.setTimeStep(dt, physicsClientId=c)
        arm = load_arm(c)
        self.arm, self.joints, self.tool = arm.body, list(arm.joints), arm.tool
        info = [pybullet.getJointInfo(self.arm, j, physicsClientId=c) for j in self.joints]
        self.effort = [i[10] for i in info]
        self.drives = steppers(self.effort, [i[11] for i in info])  # URDF effort, velocity
        for j, joint in zip(self.joints, info, strict=True):  # the end stops, beyond the
            lower, upper = joint[8:10]  # limits and their switches
            pybullet.changeDynamics(self.arm, j, jointLowerLimit=lower - END_STOP_MARGIN,
                                    jointUpperLimit=upper + END_STOP_MARGIN,
                                    physicsClientId=c)
        lay = self.layout
        self.fixed = [static_box(c, box) for box in lay.fixed_boxes()]
        #: the fixed boxes' bounds, the floor's too, m ((low corner, high corner) each)
        self._fixed_bounds = [bounds(box) for box in (*lay.fixed_boxes(), self._floor_box())]
        self.floor = static_box(c, self._floor_box())
        self.pieces: dict[int, Piece] = {}  # body -> piece
        self.delivered: list[int] = []  # ids carried off the output conveyor's end
        self.belt_mode = BeltMode.STOP
        self._poses: dict[int, tuple[float, float, float]] = {}  # piece centres, last step
        for x, y, size, thickness in parts:
            self.spawn_part(x, y, size, thickness)
        self.stalled = [False] * 4
        self.pressure_kpa = 0.0
        self.pump = False
        self.leak = False
        self.wear = CupWear()  # the cup's lip (twin/emulator/vacuum.py)
        self.gauge = GaugeDrift()  # the vacuum gauge's zero
        self.held: tuple[int, int] | None = None  # (piece body, constraint)
        # what is under the cup this step: (body, hit point, gap m)
        self._cup: tuple[int, tuple[float, float, float], float] | None = None
        self._axis = (0.0, 0.0, -1.0)  # the cup's axis in the base frame, this step
        self.set_joints(np.array([0.0, 1.2, -1.6, -math.pi / 2 + 0.4]))

    def close(self) -> None:
        pybullet.disconnect(self.client)

    def _floor_box(self) -> Box:
        """The floor, a slab whose top is the layout's floor."""
        return Box((0.0, 0.0, self.layout.floor_z - 0.05), (3.0, 3.0, 0.05))

    def spawn_part(self, x: float, y: float, size: float = 0.08, thickness: float = 0.01,
                   yaw: float = 0.0, kind: PieceKind = PieceKind.BLANK,
                   piece_id: int | None = None, hole: float = 0.0) -> int:
        """A square piece of `size` and `thickness` (m) lying on the input belt at (x, y) m,
        turned by `yaw` rad; returns its body."""
        if not (0.02 <= size <= 0.2 and 0.001 <= thickness <= 0.05):
            raise ValueError(f"a piece must be 20..200 mm wide and 1..50 mm thick, got "
                             f"{size} x {thickness} m")
        c = self.client
        top = self.layout.belt.top
        half = (size / 2, size / 2, thickness / 2)
        shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half,
                                              physicsClientId=c)
        mass = 2700.0 * size * size * thickness * 0.1  # thin aluminium-ish blank, <= 0.2 kg
        body = pybullet.createMultiBody(
            mass, shape, basePosition=(x, y, top + thickness / 2),
            baseOrientation=pybullet.getQuaternionFromEuler((0.0, 0.0, yaw)),
            physicsClientId=c)
        # a piece at rest sleeps (a full rack costs the solver nothing) until touched
        pybullet.changeDynamics(body, -1, lateralFriction=0.8,
                                activationState=pybullet.ACTIVATION_STATE_ENABLE_SLEEPING,
                                physicsClientId=c)
        self._poses[body] = pybullet.getBasePositionAndOrientation(body, physicsClientId=c)[0]
        number = piece_id if piece_id is not None else len(self.pieces) + 1
        self.pieces[body] = Piece(number, kind, size, thickness, hole)
        return body

    def remove_piece(self, body: int) -> None:
        """Take a piece out of the world (carried away, or an operator removed it)."""
        if self.held and self.held[0] == body:
            pybullet.removeConstraint(self.held[1], physicsClientId=self.client)
            self.held = None
        pybullet.removeBody(body, physicsClientId=self.client)
        del self.pieces[body]
        del self._poses[body]

    def piece_pose(self, body: int) -> tuple[np.ndarray, float]:
        """A piece's centre (m) and its yaw (rad)."""
        position, orientation = pybullet.getBasePositionAndOrientation(
            body, physicsClientId=self.client)
        return np.array(position), pybullet.getEulerFromQuaternion(orientation)[2]

    def piece_velocity(self, body: int) -> float:
        """A piece's speed, m/s."""
        v, _ = pybullet.getBaseVelocity(body, physicsClientId=self.client)
        return math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)

    def where(self, body: int) -> str:
        """Where a piece is: "held", "input", "output", a rack's name, "floor" or "moving"."""
        if self.held and self.held[0] == body:
            return "held"
        p, _ = self.piece_pose(body)
        lay = self.layout
        if p[2] < lay.floor_z + 0.06:
            return "floor"
        for name, box in (("input", lay.input.box), ("output", lay.output.box),
                          *((r.name, r.box) for r in lay.racks)):
            if box.contains_xy(p[0], p[1]) and box.top < p[2] < box.top + 0.2:
                return name
        return "moving"

    def set_joints(self, q: np.ndarray) -> None:
        """Place the arm (rad) at rest: power-up position, before any stepping."""
        for j, value in zip(self.joints, q, strict=True):
            pybullet.resetJointState(self.arm, j, float(value), 0.0, physicsClientId=self.client)
        self._joints: tuple[tuple[float, ...], tuple[float, ...]] | None = None  # read since
        self._anchored = False  # the drives' steps not yet taken up where the joints are
        self._braked_at: list[float] | None = None  # where the brakes brought the joints to rest
        for drive, at in zip(self.drives, q, strict=True):
            drive.anchor(float(at), float(at))

    def joint_values(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """True joint positions (rad) and velocities (rad/s), read once a step (what the
        emulator's period reads several times, as plain floats)."""
        if self._joints is None:
            states = pybullet.getJointStates(self.arm, self.joints, physicsClientId=self.client)
            self._joints = (tuple(s[0] for s in states), tuple(s[1] for s in states))
            self._torques = [s[3] for s in states]  # the motors' torques, the last step
        return self._joints

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """True joint positions (rad) and velocities (rad/s), as arrays of their own."""
        q, v = self.joint_values()
        return np.array(q), np.array(v)

    def tool_point(self) -> np.ndarray:
        """The bellows' lip in the base frame, m (pybullet's own forward kinematics)."""
        state = pybullet.getLinkState(self.arm, self.tool, computeForwardKinematics=1,
                                      physicsClientId=self.client)
        return np.array(state[4])

    def step(self, drive_targets: Sequence[float] | None, braked: bool) -> None:
        """Advance dt under the drives and the holding brakes: `drive_targets` (rad), the
        motors' step positions, None with the drives off. Braked, the brakes stop the
        joints (at up to the effort limit) and hold them, and steps sent meanwhile are lost
        against them; released with the drives off, nothing holds the joints: they fall
        under gravity. Drives that gain power (or the brakes' release) hold where the joints
        are: their later steps move them from there."""
        c = self.client
        if braked:
            q, v = self.joint_values()
            if self._braked_at is None and all(abs(rate) < BRAKE_REST for rate in v):
                self._braked_at = list(q)  # at rest: the brake holds it there, without creep
            if self._braked_at is None:  # still moving: the brakes stop it
                pybullet.setJointMotorControlArray(
                    self.arm, self.joints, pybullet.VELOCITY_CONTROL,
                    targetVelocities=[0.0] * 4, forces=self.effort, physicsClientId=c)
            else:
                pybullet.setJointMotorControlArray(
                    self.arm, self.joints, pybullet.POSITION_CONTROL,
                    targetPositions=self._braked_at, positionGains=[1.0] * 4,
                    forces=self.effort, physicsClientId=c)
            self._anchored = False
        elif drive_targets is None:  # nothing holds the joints but the reducers' friction
            pybullet.setJointMotorControlArray(
                self.arm, self.joints, pybullet.VELOCITY_CONTROL, targetVelocities=[0.0] * 4,
                forces=[d.factor * d.coulomb_nm for d in self.drives], physicsClientId=c)
            self._braked_at = None
            self._anchored = False
        else:
            self._braked_at = None  # the drives' motors (twin/emulator/stepper.py)
            q, v = self.joint_values()
            if not self._anchored:  # the rotors take up their steps where the joints are
                for drive, steps, at in zip(self.drives, drive_targets, q, strict=True):
                    drive.anchor(steps, at)
                self._anchored = True
            rates, forces = zip(*(drive.command(steps, stalled, at, speed, torque, self.dt)
                                  for drive, steps, stalled, at, speed, torque in zip(
                                      self.drives, drive_targets, self.stalled, q, v,
                                      self._torques, strict=True)), strict=True)
            pybullet.setJointMotorControlArray(
                self.arm, self.joints, pybullet.VELOCITY_CONTROL, targetVelocities=rates,
                forces=forces, physicsClientId=c)
        self._cup = self._cup_contact()
        self._bellows_push()
        self._vacuum()
        self.gauge.step(self.dt)
        self._convey()
        pybullet.stepSimulation(physicsClientId=c)
        self._joints = None
        self._poses = {b: pybullet.getBasePositionAndOrientation(b, physicsClientId=c)[0]
                       for b in self.pieces}

    def _cup_contact(self) -> tuple[int, tuple[float, float, float], float] | None:
        """What is under the bellows: (body, hit point, gap from the lip in m, negative when
        compressed), along the cup's axis; None if nothing within the seal gap. The ray is
        cast only when it can meet something: when its bounds overlap a fixed box's or a
        piece's (its centre, plus its side and thickness however it lies)."""
        c = self.client
        state = pybullet.getLinkState(self.arm, self.tool, computeForwardKinematics=1,
                                      physicsClientId=c)
        lip = state[4]
        matrix = pybullet.getMatrixFromQuaternion(state[5])
        self._axis = axis = (matrix[0], matrix[3], matrix[6])  # the link's x, in the base frame
        stroke = self.cup.stroke - 0.0005  # the ray starts just outside the rigid holder
        start = [p - a * stroke for p, a in zip(lip, axis, strict=True)]
        end = [p + a * self.cup.seal_gap for p, a in zip(lip, axis, strict=True)]
        if not self._may_meet(start, end):
            return None
        body, _, fraction, point, _ = pybullet.rayTest(start, end, physicsClientId=c)[0]
        if body < 0 or body == self.arm:
            return None
        gap = fraction * float(np.linalg.norm(np.subtract(end, start))) - stroke
        return body, point, gap

    def _may_meet(self, start: list[float], end: list[float]) -> bool:
        """Whether a ray from `start` to `end` (m) may meet a body: its bounds overlap a
        fixed box's, the floor's or a piece's (its centre, plus its side and thickness
        however it lies)."""
        low = [min(a, b) - RAY_MARGIN for a, b in zip(start, end, strict=True)]
        high = [max(a, b) + RAY_MARGIN for a, b in zip(start, end, strict=True)]
        for lo, hi in self._fixed_bounds:
            if all(a <= d and c <= b for a, b, c, d in zip(low, high, lo, hi, strict=True)):
                return True
        for body, centre in self._poses.items():
            reach = self.pieces[body].size + self.pieces[body].thickness
            if all(a <= v + reach and v - reach <= b
                   for a, b, v in zip(low, high, centre, strict=True)):
                return True
        return False

    def _bellows_push(self) -> None:
        """The compressed bellows pushes the piece under it down."""
        if self._cup is None or self.held is not None:
            return
        body, point, gap = self._cup
        if body in self.pieces and gap < 0.0:
            pybullet.applyExternalForce(body, -1, (0.0, 0.0, self.cup.rate * gap),
                                        point, pybullet.WORLD_FRAME,
                                        physicsClientId=self.client)

    def _sealed_part(self) -> int | None:
        """The piece the cup seals on: the lip within the seal gap of its top, the cup
        pointing down within ~16 degrees, the whole lip on the piece (within the overhang
        tolerance), and no hole in the piece under the cup."""
        if self.held:
            return self.held[0]
        if self._cup is None or self._cup[0] not in self.pieces:
            return None
        if self._axis[2] > -0.96:  # (the axis _cup_contact found this step)
            return None
        body, point, _ = self._cup
        centre, yaw = self.piece_pose(body)
        dx, dy = point[0] - centre[0], point[1] - centre[1]
        local_x = math.cos(yaw) * dx + math.sin(yaw) * dy
        local_y = -math.sin(yaw) * dx + math.cos(yaw) * dy
        piece = self.pieces[body]
        inside = piece.size / 2 - self.cup.radius + self.cup.seal_overhang
        if max(abs(local_x), abs(local_y)) > inside:
            return None
        if piece.hole and math.hypot(local_x, local_y) < self.cup.radius + piece.hole:
            return None
        return body

    def _vacuum(self) -> None:
        m = self.vacuum_model
        part = self._sealed_part() if self.pump else None
        self.pressure_kpa = m.after(self.pressure_kpa, self.dt, self.pump, part is not None,
                                    self.leak or self.wear.torn, self.wear.wear)
        c = self.client
        if self.held is None and part is not None and self.pressure_kpa < m.held_kpa:
            tool = pybullet.getLinkState(self.arm, self.tool, computeForwardKinematics=1,
                                         physicsClientId=c)
            pose = pybullet.getBasePositionAndOrientation(part, physicsClientId=c)
            # a constraint's parent frame is relative to the link's centre of mass
            inverse = pybullet.invertTransform(tool[0], tool[1])
            local = pybullet.multiplyTransforms(*inverse, *pose)
            constraint = pybullet.createConstraint(
                self.arm, self.tool, part, -1, pybullet.JOINT_FIXED, (0, 0, 0), local[0],
                (0, 0, 0), local[1], physicsClientId=c)
            self.held = (part, constraint)
            self.wear.sealed()
        if self.held is not None:
            if self.pressure_kpa > m.released_kpa:
                pybullet.removeConstraint(self.held[1], physicsClientId=c)
                self.held = None
            else:
                force = -self.pressure_kpa * 1000.0 * self.cup.area  # N
                pybullet.changeConstraint(self.held[1], maxForce=force, physicsClientId=c)

    def _convey(self) -> None:
        """Belt friction as velocity: pieces on the input belt run along +x while indexing
        (until one reaches the station) or flushing; pieces on the output conveyor run along
        +y and leave the world past its end."""
        lay = self.layout
        held = self.held[0] if self.held else None
        station_x = lay.input.spot[0]
        positions = self.positions()
        at_station = self.belt_mode == BeltMode.INDEX and any(
            abs(p[0] - station_x) < 0.5 * self.pieces[b].size and self._on(lay.input.box, b, p)
            and p[0] >= station_x for b, p in positions if b != held)
        for body, p in positions:
            if body == held:
                continue
            if self._on(lay.input.box, body, p):
                running = self.belt_mode == BeltMode.FLUSH or (
                    self.belt_mode == BeltMode.INDEX and not at_station)
                if running:
                    self._drive(body, lay.input.speed * np.array(lay.input.direction))
            elif self._on(lay.output.box, body, p):
                box = lay.output.box
                if p[1] > box.center[1] + box.half_extents[1] - 0.5 * self.pieces[body].size:
                    self.delivered.append(self.pieces[body].id)
                    self.remove_piece(body)
                else:
                    self._drive(body, lay.output.speed * np.array(lay.output.direction))

    def positions(self) -> list[tuple[int, tuple[float, float, float]]]:
        """Every piece's body and centre (m) after the last step (one query per step)."""
        return list(self._poses.items())

    def _on(self, box: Box, body: int, p: tuple[float, float, float]) -> bool:
        """Whether a piece lies on a box's top surface."""
        return box.contains_xy(p[0], p[1]) and \
            abs(p[2] - box.top - self.pieces[body].thickness / 2) < 0.004

    def _drive(self, body: int, velocity: np.ndarray) -> None:
        c = self.client
        pybullet.changeDynamics(body, -1, activationState=pybullet.ACTIVATION_STATE_WAKE_UP,
                                physicsClientId=c)  # a belt moves a sleeping piece too
        v, _ = pybullet.getBaseVelocity(body, physicsClientId=c)
        pybullet.resetBaseVelocity(body, (float(velocity[0]), float(velocity[1]), v[2]),
                                   (0.0, 0.0, 0.0), physicsClientId=c)

    def contact_force(self) -> float:
        """The load cell, N: the bellows' spring and any hard contact at the cup; while a
        piece is held, what that piece presses on."""
        c = self.client
        total = 0.0
        if self.held is not None:
            for contact in pybullet.getContactPoints(bodyA=self.held[0], physicsClientId=c):
                if contact[2] != self.arm:
                    total += contact[9]
        elif self._cup is not None and self._cup[2] < 0.0:
            total += -self.cup.rate * self._cup[2]
        held = self.held[0] if self.held else None
        for contact in pybullet.getContactPoints(bodyA=self.arm, linkIndexA=self.tool,
                                                 physicsClientId=c):
            if contact[2] != held:
                total += contact[9]
        return total

    def part_present(self) -> bool:
        """The pick station's light barrier: a piece's centre within the sensor radius of
        the station, lying on the belt (a lifted piece is gone from it)."""
        return self.station_piece(True) is not None

    def station_piece(self, held_too: bool = False) -> int | None:
        """The body of the piece lying at the pick station, if any (held_too: even if the
        cup holds it there)."""
        x0, y0 = self.layout.pick_station
        held = self.held[0] if self.held and not held_too else None
        for body, p in self.positions():
            if body != held and math.hypot(p[0] - x0, p[1] - y0) < self.layout.sensor_radius \
                    and self._on(self.layout.belt, body, p):
                return body
        return None
