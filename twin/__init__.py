"""armtwin's core: the arm model, kinematics, inverse kinematics and trajectories.

The public surface, re-exported explicitly; see each module for units and frames.
"""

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
