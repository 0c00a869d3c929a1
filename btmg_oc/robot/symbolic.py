"""CasADi (SX) forward kinematics built by walking the Pinocchio model.

The pip wheel of Pinocchio has no `pinocchio.casadi`, so the kinematic chain is rebuilt here:
each joint's placement in its parent joint frame (`model.jointPlacements`) and its motion
axis (read from the joint's motion subspace, so RX/RY/RZ/unaligned and prismatic joints
are all handled) give T_i = T_parent * M_i * exp(S_i q_i). The result is exact symbolic
expressions whose derivatives CasADi differentiates to any order.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin

from btmg_oc.errors import BtmgError
from btmg_oc.robot.model import Robot


def _joint_motion(robot: Robot, joint: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear and angular parts of a 1-DoF joint's motion subspace, in the joint frame."""
    jmodel = robot.model.joints[joint]
    jdata = jmodel.createData()
    jmodel.calc(jdata, pin.neutral(robot.model))
    S = np.asarray(jdata.S).reshape(6)
    return S[:3], S[3:]


def _rodrigues(axis: np.ndarray, angle: ca.SX) -> ca.SX:
    K = ca.SX(np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]))
    return ca.SX.eye(3) + ca.sin(angle) * K + (1.0 - ca.cos(angle)) * (K @ K)


def _through_joint(robot: Robot, q: ca.SX, j: int, p: ca.SX, R: ca.SX) -> tuple[ca.SX, ca.SX, tuple[int, ca.SX, bool]]:
    """The world pose after joint j's placement and motion, from its parent's (p, R), and the
    joint's (q index, world axis, revolute?)."""
    model = robot.model
    M = model.jointPlacements[j]
    p = p + R @ ca.SX(M.translation)
    R = R @ ca.SX(M.rotation)
    linear, angular = _joint_motion(robot, j)
    qi = q[model.joints[j].idx_q]
    if np.linalg.norm(angular) > 0.0:
        if np.linalg.norm(linear) > 0.0:
            raise BtmgError(f"joint {model.names[j]!r}: helical joints are not supported")
        joint = (model.joints[j].idx_q, R @ ca.SX(angular), True)
        return p, R @ _rodrigues(angular, qi), joint
    joint = (model.joints[j].idx_q, R @ ca.SX(linear), False)
    return p + R @ ca.SX(linear) * qi, R, joint


def _chain(robot: Robot, q: ca.SX, frame_id: int) -> tuple[ca.SX, ca.SX, list[tuple[int, ca.SX, bool]]]:
    """World position and rotation of a frame, and (q index, world axis, revolute?) per joint above it."""
    model = robot.model
    frame = model.frames[frame_id]
    path = []
    j = frame.parentJoint
    while j > 0:
        path.append(j)
        j = model.parents[j]
    R = ca.SX.eye(3)
    p = ca.SX.zeros(3)
    joints: list[tuple[int, ca.SX, bool]] = []
    for j in reversed(path):
        p, R, joint = _through_joint(robot, q, j, p, R)
        joints.append(joint)
    p = p + R @ ca.SX(frame.placement.translation)
    R = R @ ca.SX(frame.placement.rotation)
    return p, R, joints


def forward_kinematics_function(robot: Robot, frame: str = "tcp") -> ca.Function:
    """`casadi.Function` "fk": q (nq, rad) -> (p (3, m), R (3x3)), pose of `frame` in `world`."""
    q = ca.SX.sym("q", robot.nq)
    p, R, _ = _chain(robot, q, robot.frame_id(frame))
    return ca.Function("fk", [q], [p, R], ["q"], ["p", "R"])


def frame_jacobian_function(robot: Robot, frame: str = "tcp") -> ca.Function:
    """`casadi.Function` "jacobian": q -> J (6 x nq), rows [linear; angular] in `world` axes.

    The same convention as `Robot.frame_jacobian(..., reference="local_world_aligned")`: the
    linear rows are dp/dq of the frame origin, the angular rows each joint's world axis.
    """
    q = ca.SX.sym("q", robot.nq)
    return ca.Function("jacobian", [q], [frame_pose_and_jacobian(robot, q, frame)[2]], ["q"], ["J"])


def frame_pose_and_jacobian(robot: Robot, q: ca.SX, frame: str = "tcp") -> tuple[ca.SX, ca.SX, ca.SX]:
    """Expressions of `frame`'s position (m) and rotation in `world` at q and of its Jacobian
    (6 x nq, the convention of `frame_jacobian_function`)."""
    p, R, joints = _chain(robot, q, robot.frame_id(frame))
    J = ca.SX.zeros(6, robot.nq)
    J[:3, :] = ca.jacobian(p, q)
    for idx, axis, revolute in joints:
        if revolute:
            J[3:, idx] = axis
    return p, R, J


def _joint_placements(robot: Robot, q: ca.SX) -> list[tuple[ca.SX, ca.SX]]:
    """World position and rotation of every joint frame after its motion, by joint index
    (index 0, the universe, at the origin)."""
    model = robot.model
    poses: list[tuple[ca.SX, ca.SX]] = [(ca.SX.zeros(3), ca.SX.eye(3))]
    for j in range(1, model.njoints):  # Pinocchio orders joints parents first
        p, R, _ = _through_joint(robot, q, j, *poses[model.parents[j]])
        poses.append((p, R))
    return poses


def gravity_expression(robot: Robot, q: ca.SX) -> ca.SX:
    """The gravity torques at `q` (N*m, the same as `Robot.gravity`): the gradient of the
    potential energy -sum_i m_i g . c_i(q), c_i each body's centre of mass in `world`."""
    model = robot.model
    gravity = ca.SX(np.asarray(model.gravity.linear))
    energy = ca.SX(0.0)
    for j, (p, R) in enumerate(_joint_placements(robot, q)):
        if j == 0:
            continue
        inertia = model.inertias[j]
        energy -= inertia.mass * ca.dot(gravity, p + R @ ca.SX(np.asarray(inertia.lever)))
    return ca.gradient(energy, q)


def gravity_function(robot: Robot) -> ca.Function:
    """`casadi.Function` "gravity": q (nq, rad) -> g (nq, N*m), `Robot.gravity` in CasADi."""
    q = ca.SX.sym("q", robot.nq)
    return ca.Function("gravity", [q], [gravity_expression(robot, q)], ["q"], ["g"])
