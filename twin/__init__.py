"""armtwin's core: the arm model, kinematics, inverse kinematics and trajectories.

The public surface, re-exported explicitly; see each module for units and frames. Loaded on
first use (PEP 562): `import twin.cli` (the command line's `--help`) or `twin.clock` loads
no numpy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: each public name and the module that defines it
_EXPORTS = {
    "IKResult": "arm.ik",
    "IKSolution": "arm.ik",
    "ik_closed_form": "arm.ik",
    "ik_closed_form_batch": "arm.ik",
    "ik_numeric": "arm.ik",
    "frames": "arm.kinematics",
    "jacobian": "arm.kinematics",
    "jacobian_position": "arm.kinematics",
    "joint_velocity": "arm.kinematics",
    "singularity": "arm.kinematics",
    "tool_pitch": "arm.kinematics",
    "tool_point": "arm.kinematics",
    "tool_points_batch": "arm.kinematics",
    "tool_pose": "arm.kinematics",
    "tool_velocity": "arm.kinematics",
    "plan_line": "arm.line",
    "ArmModel": "arm.model",
    "JointLimits": "arm.model",
    "Samples": "arm.trajectory",
    "plan_joint": "arm.trajectory",
    "plan_waypoints": "arm.trajectory",
    "load_model": "description",
    "ArmtwinError": "errors",
    "DescriptionError": "errors",
    "InvalidInput": "errors",
    "JointLimitError": "errors",
    "TrajectoryRefused": "errors",
    "Unreachable": "errors",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:  # the same names, for type checkers and editors
    from .arm.ik import IKResult as IKResult
    from .arm.ik import IKSolution as IKSolution
    from .arm.ik import ik_closed_form as ik_closed_form
    from .arm.ik import ik_closed_form_batch as ik_closed_form_batch
    from .arm.ik import ik_numeric as ik_numeric
    from .arm.kinematics import frames as frames
    from .arm.kinematics import jacobian as jacobian
    from .arm.kinematics import jacobian_position as jacobian_position
    from .arm.kinematics import joint_velocity as joint_velocity
    from .arm.kinematics import singularity as singularity
    from .arm.kinematics import tool_pitch as tool_pitch
    from .arm.kinematics import tool_point as tool_point
    from .arm.kinematics import tool_points_batch as tool_points_batch
    from .arm.kinematics import tool_pose as tool_pose
    from .arm.kinematics import tool_velocity as tool_velocity
    from .arm.line import plan_line as plan_line
    from .arm.model import ArmModel as ArmModel
    from .arm.model import JointLimits as JointLimits
    from .arm.trajectory import Samples as Samples
    from .arm.trajectory import plan_joint as plan_joint
    from .arm.trajectory import plan_waypoints as plan_waypoints
    from .description import load_model as load_model
    from .errors import ArmtwinError as ArmtwinError
    from .errors import DescriptionError as DescriptionError
    from .errors import InvalidInput as InvalidInput
    from .errors import JointLimitError as JointLimitError
    from .errors import TrajectoryRefused as TrajectoryRefused
    from .errors import Unreachable as Unreachable


def __getattr__(name: str) -> Any:
    """A public name, imported from its module on first use (then kept here)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'twin' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value
