"""The viser 3D view: the arm from urdf/ with the twin's live joints, and the cell's belt.

viser runs its own thread, asyncio loop and HTTP/WebSocket port (it cannot be mounted in
FastAPI), so the view is started in the app's lifespan and stopped on shutdown; it only reads
the twin's snapshots. If the port is busy viser takes the next one: `port` is the real one.
The operator UI issue extends this scene (ghost previews, tool path, faults, IK target).
"""

from __future__ import annotations

import threading

import numpy as np

from twin.description import DEFAULT_URDF
from twin.layout import CellLayout
from twin.sync.loop import SnapshotSource

#: scene updates per second
RATE_HZ = 30.0


class View:
    def __init__(self, host: str, port: int, twin: SnapshotSource, layout: CellLayout) -> None:
        import viser
        from viser.extras import ViserUrdf

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = self.server.get_port()
        self.twin = twin
        self.urdf = ViserUrdf(self.server, DEFAULT_URDF, root_node_name="/arm",
                              load_meshes=True)
        self.order = list(self.urdf.get_actuated_joint_names())  # j1..j4 by name
        belt = layout.belt
        self.server.scene.add_box("/cell/belt", color=(60, 60, 66),
                                  dimensions=2.0 * np.array(belt.half_extents),
                                  position=belt.center)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="viser-view", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(1.0 / RATE_HZ):
            snapshot = self.twin.snapshot()
            if snapshot is None:
                continue
            q = dict(zip(("j1", "j2", "j3", "j4"), snapshot.q, strict=True))
            with self.server.atomic():
                self.urdf.update_cfg(np.array([q[name] for name in self.order]))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
