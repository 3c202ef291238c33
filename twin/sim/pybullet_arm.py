"""The arm in a pybullet world, loaded the one way the shadow, the plant and the tests load
it: the packaged URDF on a fixed base, its links by name, j1..j4 by index."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet

from ..description import DEFAULT_URDF, TOOL_LINK


@dataclass(frozen=True)
class PybulletArm:
    """body: the arm's pybullet id in `client`; links: link name -> link index (the base
    link is -1); joints: j1..j4's joint indices (joint j_i's child is link_i)."""

    client: int
    body: int
    links: dict[str, int]
    joints: tuple[int, ...]

    @property
    def tool(self) -> int:
        return self.links[TOOL_LINK]

    def set_joints(self, q: np.ndarray) -> None:
        """Reset j1..j4 to q (rad), at rest."""
        pybullet.resetJointStatesMultiDof(self.body, list(self.joints), [[float(v)] for v in q],
                                          physicsClientId=self.client)

    def pose(self, link: str) -> np.ndarray:
        """T_base_link (4, 4) as pybullet computes it (single precision)."""
        state = pybullet.getLinkState(self.body, self.links[link], computeForwardKinematics=1,
                                      physicsClientId=self.client)
        T = np.eye(4)
        T[:3, :3] = np.reshape(pybullet.getMatrixFromQuaternion(state[5]), (3, 3))
        T[:3, 3] = state[4]
        return T


def load_arm(client: int) -> PybulletArm:
    """Load the arm into pybullet world `client`."""
    body = pybullet.loadURDF(str(DEFAULT_URDF), useFixedBase=True, physicsClientId=client)
    links = {pybullet.getJointInfo(body, j, physicsClientId=client)[12].decode(): j
             for j in range(pybullet.getNumJoints(body, physicsClientId=client))}
    return PybulletArm(client, body, {"base_link": -1, **links},
                       tuple(links[f"link{i}"] for i in (1, 2, 3, 4)))
