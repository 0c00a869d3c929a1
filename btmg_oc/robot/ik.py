"""Inverse kinematics with CasADi and IPOPT.

The TCP pose is an equality constraint and the posture preference the objective, so a
solution meets the pose exactly (to the solver tolerance) and, among the many joint
configurations of a redundant arm that do, prefers the one nearest the preferred posture.
Joint limits are hard bounds. Two orientation modes:

- "down": the tool's z axis points along -z of `world` (yaw about it is free), the usual
  mode for table-top skills;
- a 3x3 rotation matrix: the full TCP orientation in `world`.

An unreachable target raises `BtmgError`; a solution is only returned after Pinocchio's
forward kinematics confirms it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

from btmg_oc.errors import BtmgError
from btmg_oc.robot.model import Robot
from btmg_oc.robot.symbolic import forward_kinematics_function
from btmg_oc.validation import as_rotation, as_vector

_WORLD_DOWN = np.array([0.0, 0.0, -1.0])
# Weighs orientation against position in the pose error: 0.1 m per unit of rotation-matrix error.
_ORIENTATION_SCALE = 0.1
# Pose error (m, rad) below which the constrained posture stage is well-posed and may start.
_REFINE_GATE = 1e-3


@dataclass(frozen=True)
class IKResult:
    """A joint configuration (rad) reaching the target, with its checked residuals."""

    q: np.ndarray
    position_error: float  # m, |p_tcp(q) - p_target|
    orientation_error: float  # rad, angle between achieved and target orientation
    attempts: int  # solver starts used (1 = the warm start sufficed)
    solve_time: float  # s, wall time of the whole solve


def orientation_error(rotation: np.ndarray, target: np.ndarray | str) -> float:
    """Angle (rad) between a TCP rotation and a target rotation, or its z axis and -z ("down")."""
    if isinstance(target, str):
        z = rotation[:, 2]
        return float(np.arctan2(np.linalg.norm(np.cross(z, _WORLD_DOWN)), z @ _WORLD_DOWN))
    return float(np.linalg.norm(pin.log3(target.T @ rotation)))


class InverseKinematics:
    """IK for one robot frame; settings here, targets in `solve`.

    Parameters
    ----------
    robot: the robot (its joint limits bound the solution).
    frame: the frame to place, "tcp" by default.
    posture: preferred joint configuration (rad); defaults to the robot's ready posture
        (`Robot.ready_posture`: its `robot.toml`'s, else the middle of the limits).
    posture_weights: per-joint weights of the posture preference (dimensionless).
    tolerance: accepted position (m) and orientation (rad) error.
    max_attempts: solver starts before a target is declared unreachable: the warm start, the
        posture, then random configurations within the limits.
    max_iterations: IPOPT iterations per start.
    """

    def __init__(
        self,
        robot: Robot,
        frame: str = "tcp",
        posture: object | None = None,
        posture_weights: object | None = None,
        tolerance: float = 1e-8,
        max_attempts: int = 10,
        max_iterations: int = 200,
    ) -> None:
        self.robot = robot
        self.frame = frame
        robot.frame_id(frame)
        if posture is None:
            posture = robot.ready_posture
        self.posture = robot.check_q(posture, "posture")
        self.posture_weights = (
            np.ones(robot.nq) if posture_weights is None else as_vector(posture_weights, robot.nq, "posture_weights")
        )
        if np.any(self.posture_weights < 0):
            raise BtmgError("posture_weights: expected non-negative values")
        if not (tolerance > 0 and np.isfinite(tolerance)):
            raise BtmgError(f"tolerance: expected a positive number (m and rad), got {tolerance!r}")
        if int(max_attempts) < 1:
            raise BtmgError(f"max_attempts: expected an integer >= 1, got {max_attempts!r}")
        self.tolerance = float(tolerance)
        self.max_attempts = int(max_attempts)
        self.max_iterations = int(max_iterations)
        self._fk = forward_kinematics_function(robot, frame)
        self._solvers: dict[str, tuple[ca.Function, ca.Function]] = {}
        self._pivot, self._reach = self._workspace_sphere()

    def _workspace_sphere(self) -> tuple[np.ndarray, float]:
        """A sphere that holds every reachable frame position: centre (m, `world`), radius (m).

        Centre: the second joint's origin, which the first joint leaves in place on arms like
        the iiwa (else the first joint's origin); radius: the chain's link lengths beyond it.
        """
        model, data = self.robot.model, self.robot.create_data()
        pin.forwardKinematics(model, data, pin.neutral(model))
        origins = [data.oMi[j].translation.copy() for j in range(1, model.njoints)]
        fid = self.robot.frame_id(self.frame)
        pin.updateFramePlacements(model, data)
        tip = data.oMf[fid].translation.copy()
        start = 1 if len(origins) > 1 else 0
        if start == 1:
            q = pin.neutral(model)
            q[0] = 1.0
            pin.forwardKinematics(model, data, q)
            if np.linalg.norm(data.oMi[2].translation - origins[1]) > 1e-12:
                start = 0
        points = origins[start:] + [tip]
        reach = sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:]))
        return origins[start], float(reach)

    def _solvers_for(self, mode: str) -> tuple[ca.Function, ca.Function]:
        """(reach, refine) IPOPT solvers for an orientation mode, compiled once.

        "reach" minimises the pose error alone over the joint box, a well-posed least-squares
        problem from any start. "refine" starts on its answer and keeps the pose as an
        equality constraint while it moves toward the preferred posture; started elsewhere
        its orientation constraints would be degenerate, hence the two stages.
        """
        if mode not in self._solvers:
            n = self.robot.nq
            q = ca.SX.sym("q", n)
            p_target = ca.SX.sym("p_target", 3)
            R_target = ca.SX.sym("R_target", 3, 3)
            posture = ca.SX.sym("posture", n)
            p, R = self._fk(q)
            dp = p - p_target
            dq = q - posture
            if mode == "down":
                # The tool's z axis on -z of world: two equalities fix it, the inequality
                # picks the downward of their two solutions.
                z_error = R[:, 2] - ca.SX(_WORLD_DOWN)
                pose_error = ca.dot(dp, dp) + _ORIENTATION_SCALE**2 * ca.dot(z_error, z_error)
                orient = ca.vertcat(R[0, 2], R[1, 2], R[2, 2])
            else:
                E = R_target.T @ R
                R_error = ca.reshape(R - R_target, 9, 1)
                pose_error = ca.dot(dp, dp) + _ORIENTATION_SCALE**2 * ca.dot(R_error, R_error)
                # A zero skew part of E means a rotation of 0 or pi; the trace bound drops pi.
                orient = ca.vertcat(E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1], ca.trace(E))
            params = ca.vertcat(p_target, ca.reshape(R_target, 9, 1), posture)
            ipopt = {
                "print_level": 0,
                "sb": "yes",
                "tol": 1e-14,
                "constr_viol_tol": 1e-12,
                "max_iter": self.max_iterations,
                "bound_relax_factor": 0.0,
            }
            options = {"print_time": False, "ipopt": ipopt}
            reach = ca.nlpsol(f"ik_reach_{mode}", "ipopt", {"x": q, "p": params, "f": pose_error}, options)
            refine = ca.nlpsol(
                f"ik_refine_{mode}",
                "ipopt",
                {
                    "x": q,
                    "p": params,
                    "f": 0.5 * ca.sum1(ca.SX(self.posture_weights) * dq * dq),
                    "g": ca.vertcat(dp, orient),
                },
                options,
            )
            self._solvers[mode] = (reach, refine)
        return self._solvers[mode]

    def solve(
        self,
        position: object,
        rotation: object = "down",
        q0: object | None = None,
        seed: int = 0,
    ) -> IKResult:
        """Joint positions (rad) placing the frame at `position` (m, `world`) with `rotation`.

        `rotation` is "down" or a 3x3 rotation matrix in `world`; `q0` warm-starts the solver
        (default: the posture); `seed` drives the random restarts. Raises `BtmgError` when no
        configuration within the joint limits reaches the target.
        """
        start_time = time.perf_counter()
        target_p = as_vector(position, 3, "position", "m")
        if isinstance(rotation, str):
            if rotation != "down":
                raise BtmgError(f"rotation: expected 'down' or a 3x3 rotation matrix, got {rotation!r}")
            mode, target_R = "down", np.eye(3)
        else:
            mode, target_R = "full", as_rotation(rotation, "rotation")
        warm = self.posture if q0 is None else self.robot.check_q(q0, "q0")

        distance = float(np.linalg.norm(target_p - self._pivot))
        if distance > self._reach:
            raise BtmgError(
                f"position {np.round(target_p, 4).tolist()} m: unreachable for {self.robot.name} "
                f"({distance:.3f} m from the shoulder, reach {self._reach:.3f} m)"
            )
        reach, refine = self._solvers_for(mode)
        lower, upper = self.robot.limits.lower, self.robot.limits.upper
        if mode == "down":
            lbg, ubg = np.r_[np.zeros(5), -np.inf], np.r_[np.zeros(5), -0.5]
            target_for_error: np.ndarray | str = "down"
        else:
            lbg, ubg = np.r_[np.zeros(6), 0.0], np.r_[np.zeros(6), np.inf]
            target_for_error = target_R
        params = np.r_[target_p, target_R.reshape(-1, order="F"), self.posture]
        rng = np.random.default_rng(seed)
        starts = [warm] if q0 is None else [warm, self.posture]
        best = (np.inf, np.inf)

        def errors(q: np.ndarray) -> tuple[float, float]:
            pose = self.robot.frame_pose(q, self.frame)
            return float(np.linalg.norm(pose.translation - target_p)), orientation_error(
                pose.rotation, target_for_error
            )

        for attempt in range(1, self.max_attempts + 1):
            x0 = starts[attempt - 1] if attempt <= len(starts) else rng.uniform(0.9 * lower, 0.9 * upper)
            x0 = np.clip(x0, lower, upper)
            q_reach = np.clip(np.asarray(reach(x0=x0, p=params, lbx=lower, ubx=upper)["x"]).ravel(), lower, upper)
            e_reach = errors(q_reach)
            if max(e_reach) < _REFINE_GATE:
                sol = refine(x0=q_reach, p=params, lbx=lower, ubx=upper, lbg=lbg, ubg=ubg)
                q = np.clip(np.asarray(sol["x"]).ravel(), lower, upper)
                e_refine = errors(q)
                for candidate, e in ((q, e_refine), (q_reach, e_reach)):
                    if max(e) <= self.tolerance:
                        return IKResult(candidate, e[0], e[1], attempt, time.perf_counter() - start_time)
                e_reach = min(e_reach, e_refine, key=sum)
            if sum(e_reach) < sum(best):
                best = e_reach
        raise BtmgError(
            f"position {np.round(target_p, 4).tolist()} m with rotation {rotation if mode == 'down' else 'matrix'}: "
            f"unreachable for {self.robot.name} within its joint limits (best of {self.max_attempts} starts: "
            f"position error {best[0]:.3g} m, orientation error {best[1]:.3g} rad)"
        )


def solve_ik(
    robot: Robot, position: object, rotation: object = "down", q0: object | None = None, **settings
) -> IKResult:
    """One-off IK: `InverseKinematics(robot, **settings).solve(position, rotation, q0)`.

    Build an `InverseKinematics` once and call `solve` repeatedly when solving many targets:
    it compiles the IPOPT problem once.
    """
    return InverseKinematics(robot, **settings).solve(position, rotation, q0)
