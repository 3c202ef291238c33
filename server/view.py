"""The viser 3D view: the arm from urdf/ with the twin's live joints, the cell from its layout
file, a translucent ghost that previews the last planned trajectory (scrub and play) with its
tool path, the arm drawn red while a fault is active, the executing motion's tool path (its
plan's, green, while it runs), the tool's live trace (its last TRACE_S seconds), the
station's piece (under the cup while held), the scrap stacked in the racks, how many
pieces went into the reject chute (a label at the input belt's end), a draggable
target whose cup-down IK solution the ghost shows live and that can be turned into a stored
plan, and the record's replay (an amber arm labelled with the replayed time, posed by the
dashboard's replay; every viewer sees it).

viser runs its own thread, asyncio loop and HTTP/WebSocket port (it cannot be mounted in
FastAPI), so the view is started in the app's lifespan and stopped on shutdown; it only reads
the twin's snapshots. It listens on loopback only: browsers reach it through the API server's
/view/ (server/view_proxy.py), behind the same tokens. If the port is busy viser takes the
next one: `port` is the real one. Executing a plan needs the control lease, so the view only
plans (server/view_target.py): the dashboard executes. Scene updates come from viser's
callback threads and the view's own: one lock serialises them.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from twin.arm.model import ArmModel
from twin.arm.trajectory import JointTrajectory
from twin.cell.decisions import Stacks
from twin.description import DEFAULT_URDF
from twin.errors import ArmtwinError
from twin.layout import Box, CellLayout
from twin.sync.snapshot import Snapshot, SnapshotSource

from .view_guard import guarded_viser, new_secret
from .view_target import plan_to, target_solution

if TYPE_CHECKING:
    from viser import BoxHandle

#: scene updates per second
RATE_HZ = 30.0
#: the scene's refresh rate with no client connected, Hz
IDLE_RATE_HZ = 2.0
#: how often (s) the racks' stacks are read again, and the side (m) they are drawn with
STACKS_PERIOD_S = 1.0
STACK_SIDE = 0.08
#: the preview's sample period, s, and its most points
PREVIEW_DT = 0.02
PREVIEW_POINTS = 1000
#: the live trace: the tool's path over the last TRACE_S seconds, redrawn at TRACE_HZ
TRACE_S = 10.0
TRACE_HZ = 5.0
#: a replayed pose not renewed for this long (s) goes (its page went live or closed)
REPLAY_HOLD_S = 5.0


class View:
    def __init__(self, port: int, twin: SnapshotSource, model: ArmModel,
                 layout: CellLayout,
                 store_plan: Callable[[JointTrajectory], int] | None = None,
                 stacks: Callable[[], Stacks] | None = None,
                 plans: Callable[[int], JointTrajectory | None] | None = None,
                 flushed: Callable[[], int] | None = None) -> None:
        from viser.extras import ViserUrdf

        #: what the proxy sends viser: without it viser's port answers 403 (view_guard.py)
        self.secret = new_secret()
        self.server = guarded_viser(self.secret, host="127.0.0.1", port=port, verbose=False)
        self.port = self.server.get_port()
        self.twin = twin
        self.model = model
        self.store_plan = store_plan
        scene = self.server.scene
        # the live arm and its red twin for faults; the ghost for previews and the target
        self.frames = {name: scene.add_frame(f"/{name}", show_axes=False)
                       for name in ("arm", "fault", "ghost", "replay")}
        self.urdf = ViserUrdf(self.server, DEFAULT_URDF, root_node_name="/arm")
        self.fault_urdf = ViserUrdf(self.server, DEFAULT_URDF, root_node_name="/fault",
                                    mesh_color_override=(0.85, 0.05, 0.05))
        self.ghost = ViserUrdf(self.server, DEFAULT_URDF, root_node_name="/ghost",
                               mesh_color_override=(0.25, 0.55, 1.0, 0.35))
        self.replay = ViserUrdf(self.server, DEFAULT_URDF, root_node_name="/replay",
                                mesh_color_override=(1.0, 0.6, 0.1, 0.5))
        self.replay_label = scene.add_label("/replay/label", "replay", position=(0, 0, 1.0))
        for name in ("fault", "ghost", "replay"):
            self.frames[name].visible = False
        #: the replayed joints on show (j1..j4, rad) and when they were set (monotonic s)
        self.replay_q: np.ndarray | None = None
        self.replay_time: float | None = None
        self._replay_at = 0.0
        self._trace: deque[tuple[float, tuple[float, ...]]] = deque()  # (s, tool point m)
        self._trace_at = 0.0
        self._trace_shown = False
        self.order = list(self.urdf.get_actuated_joint_names())  # j1..j4 by name
        self._cell(layout)
        self._frame(layout)
        self.layout = layout
        self._piece: tuple[int, float, float, BoxHandle] | None = None  # id, size, yaw
        self.stacks = stacks  # the scrap in the racks, (rack, slot) -> (pieces, height m)
        self.plans = plans  # a motion's plan by its id (the twin's RanPlans.get)
        self.flushed = flushed  # how many pieces went into the reject chute (the record's)
        self.chute_count: int | None = None
        belt = layout.input.box  # the chute is at the input belt's +x end (urdf/cell.toml)
        self.chute_label = self.server.scene.add_label(
            "/cell/chute", "reject chute", position=(belt.center[0] + belt.half_extents[0],
                                                     belt.center[1], belt.top + 0.05))
        self.path_of: int | None = None  # the motion whose tool path is drawn
        self.stacks_shown: dict[tuple[str, int], tuple[float, BoxHandle]] = {}
        self._stacks_at = 0.0
        self._preview: tuple[np.ndarray, np.ndarray] | None = None  # (t, Q)
        self._lock = threading.Lock()
        self._scene = threading.RLock()  # one scene update at a time
        self.ghost_q: np.ndarray | None = None  # the ghost's joints (j1..j4, rad) now
        gui = self.server.gui
        self.time = gui.add_slider("preview t (s)", 0.0, 1.0, PREVIEW_DT, 0.0, disabled=True)
        self.play = gui.add_checkbox("play the preview", False, disabled=True)
        self.time.on_update(lambda _: self._show_preview())
        self.target = scene.add_transform_controls("/target", scale=0.15,
                                                   disable_rotations=True,
                                                   position=(0.0, 0.9, 0.3))
        self.ik_text = gui.add_markdown("Drag the target: the ghost shows its IK solution.")
        self.plan_button = gui.add_button("Plan to the target", disabled=store_plan is None)
        self.target.on_update(lambda _: self.show_target())
        self.plan_button.on_click(self._plan_clicked)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="viser-view", daemon=True)
        self._thread.start()

    def _cell(self, layout: CellLayout) -> None:
        scene = self.server.scene

        def box(name: str, b: Box, color: tuple[int, int, int], **kwargs: object) -> None:
            scene.add_box(name, color=color, dimensions=2.0 * np.array(b.half_extents),
                          position=b.center, **kwargs)  # type: ignore[arg-type]

        box("/cell/input", layout.input.box, (60, 60, 66))
        box("/cell/output", layout.output.box, (40, 90, 60))
        for rack in layout.racks:
            box(f"/cell/{rack.name}", rack.box, (150, 110, 40))
        for i, obstacle in enumerate(layout.obstacles):
            box(f"/cell/obstacle-{i}", obstacle, (230, 200, 0))
        box("/cell/workspace", layout.workspace, (120, 120, 120), wireframe=True)

    def _frame(self, layout: CellLayout) -> None:
        """The camera a new page starts with (and "Reset View" returns to): on the cell's
        boxes' bounding sphere, from the front right and above, far enough that the sphere
        fits the vertical field of view with a tenth to spare."""
        boxes = [layout.input.box, layout.output.box, *(r.box for r in layout.racks),
                 *layout.obstacles]
        corners = np.array([np.array(b.center) + np.array(b.half_extents) * np.array(signs)
                            for b in boxes for signs in itertools.product((-1, 1), repeat=3)])
        low, high = corners.min(axis=0), corners.max(axis=0)
        centre = (low + high) / 2.0
        radius = float(np.linalg.norm(high - low)) / 2.0
        camera = self.server.initial_camera
        direction = np.array([1.0, -0.8, 0.7]) / np.linalg.norm([1.0, -0.8, 0.7])
        distance = 1.1 * radius / math.sin(camera.fov / 2.0)
        camera.look_at = tuple(centre)
        camera.position = tuple(centre + distance * direction)

    def _joints(self, q: np.ndarray | tuple[float, ...]) -> np.ndarray:
        named = dict(zip(("j1", "j2", "j3", "j4"), q, strict=True))
        return np.array([named[name] for name in self.order])

    # -- previews ------------------------------------------------------------------------------

    def preview(self, trajectory: JointTrajectory) -> None:
        """Show a plan: the ghost at its start, the tool path, the scrubber over its time."""
        # at most PREVIEW_POINTS points, however long the plan
        samples = trajectory.sample(max(PREVIEW_DT, trajectory.duration / PREVIEW_POINTS))
        with self._lock:
            self._preview = (samples.t, samples.q)
        with self._scene:
            self.server.scene.add_spline_catmull_rom(
                "/preview/path", np.asarray(samples.tool, dtype=float), color=(30, 110, 255),
                thickness=0.004)
            self.time.max = float(samples.t[-1]) if samples.t[-1] > 0 else PREVIEW_DT
            self.time.disabled = False
            self.play.disabled = False
            self.time.value = 0.0  # type: ignore[misc]  # viser's setter, typed read-only
            self._show_preview()

    def _show_preview(self) -> None:
        with self._lock:
            preview = self._preview
        if preview is None:
            return
        t, Q = preview
        with self._scene:
            k = min(int(np.searchsorted(t, self.time.value)), len(t) - 1)
            self.frames["ghost"].visible = True
            self.ghost.update_cfg(self._joints(Q[k]))
            self.ghost_q = Q[k].copy()

    # -- the record's replay -------------------------------------------------------------------

    def show_replay(self, q: np.ndarray, when: float) -> None:
        """The arm as the record had it at `when` (epoch s, the label says it in this
        server's local time): the amber arm, until end_replay() or REPLAY_HOLD_S without a
        new pose."""
        clock = time.strftime("%H:%M:%S", time.localtime(when))
        with self._scene:
            self.replay.update_cfg(self._joints(q))
            self.replay_label.text = f"replay {clock}.{int(when * 10) % 10}"
            self.frames["replay"].visible = True
            self.replay_q, self.replay_time = np.array(q, dtype=float), when
            self._replay_at = time.monotonic()

    def end_replay(self) -> None:
        with self._scene:
            self.frames["replay"].visible = False
            self.replay_q, self.replay_time = None, None

    # -- the draggable target ------------------------------------------------------------------

    def _target_solution(self) -> tuple[np.ndarray | None, str]:
        return target_solution(self.model, self.twin.snapshot(),
                               np.asarray(self.target.position, dtype=float))

    def show_target(self) -> None:
        """The ghost at the target's cup-down IK solution (or why there is none)."""
        q, text = self._target_solution()
        self.ik_text.content = text
        if q is not None:
            with self._lock:
                self._preview = None
            with self._scene:
                self.frames["ghost"].visible = True
                self.ghost.update_cfg(self._joints(q))
                self.ghost_q = q.copy()

    def _plan_clicked(self, _: object) -> None:
        self.plan_to_target()

    def plan_to_target(self) -> int | None:
        """Store the minimum-time joint plan from the arm's hold point to the target."""
        snapshot = self.twin.snapshot()
        q, text = self._target_solution()
        if q is None or snapshot is None or self.store_plan is None:
            self.ik_text.content = text
            return None
        try:
            trajectory = plan_to(self.model, snapshot, q)
        except ArmtwinError as exc:
            self.ik_text.content = f"cannot plan: {exc}"
            return None
        plan_id = self.store_plan(trajectory)
        self.preview(trajectory)
        self.ik_text.content = (f"stored plan **#{plan_id}** ({trajectory.duration:.2f} s): "
                                "execute it from the dashboard")
        return plan_id

    # -- the loop --------------------------------------------------------------------------------

    def _run(self) -> None:
        last = 0.0
        while not self._stop.wait(1.0 / RATE_HZ):
            now = time.monotonic()
            if not self.server.get_clients() and now - last < 1.0 / IDLE_RATE_HZ:
                continue  # nobody watching: keep the scene recent for the next client only
            last = now
            snapshot = self.twin.snapshot()
            if snapshot is None:
                continue
            q = self._joints(snapshot.q)
            faulted = any(f.stop_category is not None for f in snapshot.faults)
            with self._scene, self.server.atomic():
                if faulted:
                    self.fault_urdf.update_cfg(q)
                else:
                    self.urdf.update_cfg(q)
                self.frames["fault"].visible = faulted
                self.frames["arm"].visible = not faulted
                self._show_piece(snapshot)
                self._show_trace(now, snapshot.tool)
                self._show_motion_path(snapshot)
                if self.replay_q is not None and now - self._replay_at > REPLAY_HOLD_S:
                    self.end_replay()
                if now - self._stacks_at >= STACKS_PERIOD_S:
                    self._stacks_at = now
                    if self.stacks is not None:
                        self._show_stacks(self.stacks())
                    if self.flushed is not None:
                        self._show_chute(self.flushed())
                if self.play.value and self._preview is not None:
                    t = self.time.value + 1.0 / RATE_HZ
                    self.time.value = t if t <= self.time.max else 0.0  # type: ignore[misc]

    def _show_trace(self, now: float, tool: tuple[float, ...]) -> None:
        """The tool's path over the last TRACE_S seconds, where it moved (points closer than
        a millimetre to the last are not kept), redrawn TRACE_HZ times a second."""
        trace = self._trace
        if not trace or math.dist(trace[-1][1], tool) > 1e-3:
            trace.append((now, tool))
        while trace and trace[0][0] < now - TRACE_S:
            trace.popleft()
        if now - self._trace_at < 1.0 / TRACE_HZ:
            return
        self._trace_at = now
        if len(trace) >= 2:  # (re-adding a node of the same name replaces it)
            points = self.trace
            self.server.scene.add_line_segments(
                "/trace", np.stack([points[:-1], points[1:]], axis=1), colors=(255, 120, 0),
                thickness=0.004)
        elif self._trace_shown:
            self.server.scene.remove_by_name("/trace")
        self._trace_shown = len(trace) >= 2

    def _show_motion_path(self, snapshot: Snapshot) -> None:
        """The running motion's planned tool path, from the moment it starts until it ends."""
        motion = snapshot.motion
        running = motion is not None and motion.outcome == "running"
        if running and motion is not None and motion.id != self.path_of and \
                self.plans is not None:
            plan = self.plans(motion.id)
            if plan is not None:
                samples = plan.sample(max(PREVIEW_DT, plan.duration / PREVIEW_POINTS))
                self.server.scene.add_spline_catmull_rom(
                    "/motion/path", np.asarray(samples.tool, dtype=float),
                    color=(20, 170, 60), thickness=0.004)
                self.path_of = motion.id
        elif not running and self.path_of is not None:
            self.server.scene.remove_by_name("/motion/path")
            self.path_of = None

    @property
    def trace(self) -> np.ndarray:
        """The live trace's points (m, base frame), oldest first."""
        return np.array([point for _, point in self._trace], dtype=float).reshape(-1, 3)

    def _show_piece(self, snapshot: Snapshot) -> None:
        """The piece the station's vision reports, on the belt (its thickness is unknown
        until the touch: drawn 5 mm thin), or under the cup while the twin holds it."""
        part = snapshot.part
        if part is not None:
            key, size, yaw = part.part_id, part.size, part.yaw
            position = (part.x, part.y, self.layout.belt.top + 0.0025)
        elif snapshot.holding and self._piece is not None:
            key, size, yaw = self._piece[0], self._piece[1], self._piece[2]
            position = (snapshot.tool[0], snapshot.tool[1], snapshot.tool[2] - 0.0025)
        else:
            if self._piece is not None:
                self._piece[3].remove()
                self._piece = None
            return
        if self._piece is None or self._piece[0] != key:
            if self._piece is not None:
                self._piece[3].remove()
            handle = self.server.scene.add_box("/cell/piece", color=(200, 200, 210),
                                               dimensions=(size, size, 0.005))
            self._piece = (key, size, yaw, handle)
        handle = self._piece[3]
        handle.position = position
        handle.wxyz = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))

    def _show_stacks(self, stacks: Stacks) -> None:
        """Each rack slot's stack of scrap as a column of its height (the pieces' sizes
        differ: drawn STACK_SIDE m square), gone when the slot is emptied."""
        for rack in self.layout.racks:
            for i, (x, y) in enumerate(rack.slots):
                key = (rack.name, i)
                count, height = stacks.get(key, (0, 0.0))
                shown = self.stacks_shown.get(key)
                if shown is not None and (count == 0 or shown[0] != height):
                    shown[1].remove()
                    del self.stacks_shown[key]
                if count > 0 and key not in self.stacks_shown:
                    handle = self.server.scene.add_box(
                        f"/cell/stacks/{rack.name}-{i}", color=(150, 150, 160),
                        dimensions=(STACK_SIDE, STACK_SIDE, height),
                        position=(x, y, rack.box.top + height / 2.0))
                    self.stacks_shown[key] = (height, handle)

    def _show_chute(self, count: int) -> None:
        if count != self.chute_count:
            self.chute_count = count
            self.chute_label.text = f"reject chute: {count} piece{'' if count == 1 else 's'}"

    @property
    def piece_shown(self) -> int | None:
        """The id of the piece drawn in the cell, if any."""
        return self._piece[0] if self._piece is not None else None

    @property
    def faulted(self) -> bool:
        """Whether the arm is drawn as faulted now."""
        return bool(self.frames["fault"].visible)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
