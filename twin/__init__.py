"""armtwin's core: the arm model, kinematics, inverse kinematics and trajectories.

The public surface, re-exported explicitly; see each module for units and frames.
"""

from .description import load_model as load_model
from .errors import ArmtwinError as ArmtwinError
from .errors import DescriptionError as DescriptionError
from .errors import InvalidInput as InvalidInput
from .errors import JointLimitError as JointLimitError
from .errors import TrajectoryRefused as TrajectoryRefused
from .errors import Unreachable as Unreachable
from .ik import IKResult as IKResult
from .ik import IKSolution as IKSolution
from .ik import ik_closed_form as ik_closed_form
from .ik import ik_closed_form_batch as ik_closed_form_batch
from .ik import ik_numeric as ik_numeric
from .kinematics import frames as frames
from .kinematics import jacobian as jacobian
from .kinematics import jacobian_position as jacobian_position
from .kinematics import joint_velocity as joint_velocity
from .kinematics import singularity as singularity
from .kinematics import tool_pitch as tool_pitch
from .kinematics import tool_point as tool_point
from .kinematics import tool_points_batch as tool_points_batch
from .kinematics import tool_pose as tool_pose
from .kinematics import tool_velocity as tool_velocity
from .line import plan_line as plan_line
from .model import ArmModel as ArmModel
from .model import JointLimits as JointLimits
from .trajectory import Samples as Samples
from .trajectory import plan_joint as plan_joint
from .trajectory import plan_waypoints as plan_waypoints
