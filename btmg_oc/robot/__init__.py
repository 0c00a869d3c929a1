"""Robot models: descriptions from `robots/`, Pinocchio kinematics and dynamics, CasADi
symbolic kinematics and IPOPT inverse kinematics."""

from btmg_oc.robot.description import Description, available_robots, available_tools, load_description
from btmg_oc.robot.ik import IKResult, InverseKinematics, orientation_error, solve_ik
from btmg_oc.robot.model import FRAME_NAMES, JointLimits, Robot, load_robot
from btmg_oc.robot.symbolic import forward_kinematics_function, frame_jacobian_function

__all__ = [
    "Description",
    "FRAME_NAMES",
    "IKResult",
    "InverseKinematics",
    "JointLimits",
    "Robot",
    "available_robots",
    "available_tools",
    "forward_kinematics_function",
    "frame_jacobian_function",
    "load_description",
    "load_robot",
    "orientation_error",
    "solve_ik",
]
