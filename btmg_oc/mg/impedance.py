"""Cartesian impedance control of the TCP, as on the real arm.

    tau = J^T (K e - D (J v - xdot_d)) + g(q) + N^T (K_n (q_n - q) - D_n v)

with e = [p_d - p; log(R_d R^T)] (m, rad; `world` axes), J the TCP Jacobian in `world` axes,
g the gravity torques, N^T = I - J^T (J^+)^T the null-space projector of the task (J^+ the
damped pseudo-inverse) and q_n a preferred posture. D is critical damping for the current
operational-space inertia Lambda = (J M^-1 J^T)^-1: D = zeta (Lambda^1/2 K^1/2 + K^1/2 Lambda^1/2).
Lambda and N change slowly with q, so they are refreshed every `damping_update_steps` calls
rather than at each one. The torques are clipped to the joint limits and rate-limited.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from btmg_oc.errors import BtmgError
from btmg_oc.robot.model import Robot


@dataclass(frozen=True)
class ImpedanceGains:
    """Stiffness, damping and limits of the Cartesian impedance law.

    translational_stiffness: N/m (typical 1000-2000); rotational_stiffness: N*m/rad (100-150);
    damping_ratio: 1 is critical; nullspace_stiffness: N*m/rad toward the posture;
    nullspace_damping: N*m*s/rad; max_torque_rate: N*m/s per joint (the iiwa's drives accept
    about 1 N*m per ms); torque_scale: fraction of the joint torque limits used (0-1];
    damping_update_steps: calls between refreshes of the operational-space inertia.
    """

    translational_stiffness: float = 1500.0
    rotational_stiffness: float = 120.0
    damping_ratio: float = 1.0
    nullspace_stiffness: float = 10.0
    nullspace_damping: float = 0.5
    max_torque_rate: float = 1000.0
    torque_scale: float = 1.0
    damping_update_steps: int = 10

    def __post_init__(self) -> None:
        for name in ("translational_stiffness", "rotational_stiffness", "max_torque_rate"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise BtmgError(f"ImpedanceGains.{name}: expected a positive number, got {value!r}")
        for name in ("damping_ratio", "nullspace_stiffness", "nullspace_damping"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise BtmgError(f"ImpedanceGains.{name}: expected a non-negative number, got {value!r}")
        if not (0 < self.torque_scale <= 1):
            raise BtmgError(f"ImpedanceGains.torque_scale: expected a fraction in (0, 1], got {self.torque_scale!r}")
        if int(self.damping_update_steps) < 1:
            raise BtmgError(
                f"ImpedanceGains.damping_update_steps: expected an integer >= 1, got {self.damping_update_steps!r}"
            )

    @property
    def stiffness(self) -> np.ndarray:
        """Diagonal of K (6,): N/m then N*m/rad."""
        return np.r_[np.full(3, self.translational_stiffness), np.full(3, self.rotational_stiffness)]


def _sym_sqrt(A: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(A)
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


class CartesianImpedanceController:
    """Joint torques (N*m) that make the TCP behave as a spring-damper around a set point.

    Holds a Pinocchio data workspace of its own and the previous torque (for rate limits):
    make one per episode, or call `reset` between episodes.
    """

    def __init__(self, robot: Robot, gains: ImpedanceGains | None = None, posture: object | None = None) -> None:
        self.robot = robot
        self.gains = gains or ImpedanceGains()
        self.posture = robot.check_q(posture if posture is not None else np.zeros(robot.nq), "posture")
        self._data = robot.create_data()
        self._K = self.gains.stiffness
        self._sqrtK = np.diag(np.sqrt(self._K))
        self._tau_max = robot.limits.effort * self.gains.torque_scale
        self._tau_min = -self._tau_max
        self._D = np.diag(2.0 * self.gains.damping_ratio * np.sqrt(self._K))
        self._N = np.eye(robot.nq)
        self._nullspace = self.gains.nullspace_stiffness > 0 or self.gains.nullspace_damping > 0
        self._error = np.empty(6)
        self._calls = 0
        self._tau_prev: np.ndarray | None = None
        # Constants of the hot path, computed once (the same values the expressions gave inline).
        self._upper = np.triu(np.ones((robot.nq, robot.nq), dtype=bool))
        self._eye_q = np.eye(robot.nq)
        self._reg_lambda = 1e-6 * np.eye(6)
        self._reg_pinv = 1e-4 * np.eye(6)
        self._update_steps = int(self.gains.damping_update_steps)
        self._rate = self.gains.max_torque_rate
        self._kn = self.gains.nullspace_stiffness
        self._dn = self.gains.nullspace_damping
        self._world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def reset(self, posture: object | None = None) -> None:
        """Forget the previous torque and damping state; optionally set a new posture (rad)."""
        if posture is not None:
            self.posture = self.robot.check_q(posture, "posture")
        self._calls = 0
        self._tau_prev = None

    def _refresh(self, J: np.ndarray, q: np.ndarray) -> None:
        """Recompute the critical damping D and the null-space projector N^T at q."""
        model, data = self.robot.model, self._data
        # Pinocchio fills the upper triangle of M^-1; mirror it into the lower one.
        Minv = pin.computeMinverse(model, data, q)
        Minv = np.where(self._upper, Minv, Minv.T)
        Lambda = np.linalg.inv(J @ Minv @ J.T + self._reg_lambda)
        S = _sym_sqrt(Lambda)
        self._D = self.gains.damping_ratio * (S @ self._sqrtK + self._sqrtK @ S)
        # N^T = I - J^T (J^+)^T with the damped pseudo-inverse J^+ = J^T (J J^T + lambda I)^-1.
        self._N = self._eye_q - J.T @ np.linalg.solve(J @ J.T + self._reg_pinv, J)

    def torque(
        self,
        q: np.ndarray,
        v: np.ndarray,
        position: np.ndarray,
        rotation: np.ndarray,
        velocity: np.ndarray | None = None,
        angular_velocity: np.ndarray | None = None,
        dt: float | None = None,
    ) -> np.ndarray:
        """Torques for joint state (q rad, v rad/s) toward the set point (m, rotation, m/s, rad/s).

        `dt` (s) since the previous call enables the torque-rate limit. Inputs are trusted
        (this is the control loop's hot path); the episode runner validates its own inputs.
        """
        J, error, xdot = self._task_error(q, v, position, rotation, velocity, angular_velocity)
        if self._calls % self._update_steps == 0:
            self._refresh(J, q)
        self._calls += 1
        return self._limited(self._unlimited(J, error, xdot, q, v), dt)

    def _tcp_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, pin.SE3]:
        """The TCP Jacobian (`world` axes) and pose at q, in this controller's workspace."""
        model, data = self.robot.model, self._data
        fid = self.robot.tcp_frame_id
        pin.computeJointJacobians(model, data, q)
        tcp = pin.updateFramePlacement(model, data, fid)
        return pin.getFrameJacobian(model, data, fid, self._world), tcp

    def _task_error(
        self,
        q: np.ndarray,
        v: np.ndarray,
        position: np.ndarray,
        rotation: np.ndarray,
        velocity: np.ndarray | None,
        angular_velocity: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """J, the pose error e (m, rad) and the velocity error J v - xdot_d (m/s, rad/s)."""
        J, tcp = self._tcp_jacobian(q)
        error = self._error
        np.subtract(position, tcp.translation, out=error[:3])
        error[3:] = pin.log3(rotation @ tcp.rotation.T)
        xdot = J @ v
        if velocity is not None:
            xdot[:3] -= velocity
        if angular_velocity is not None:
            xdot[3:] -= angular_velocity
        return J, error, xdot

    def _unlimited(
        self, J: np.ndarray, error: np.ndarray, xdot: np.ndarray, q: np.ndarray, v: np.ndarray
    ) -> np.ndarray:
        """The law's torque before the rate and torque limits."""
        tau = J.T @ (self._K * error - self._D @ xdot)
        tau += pin.computeGeneralizedGravity(self.robot.model, self._data, q)
        if self._nullspace:
            tau += self._N @ (self._kn * (self.posture - q) - self._dn * v)
        return tau

    def _limited(self, tau: np.ndarray, dt: float | None) -> np.ndarray:
        """`tau` within the torque-rate limit (when `dt` is given) and the torque limits; kept
        as the previous torque."""
        if self._tau_prev is not None and dt is not None:
            step = self._rate * dt
            tau = np.minimum(np.maximum(tau, self._tau_prev - step), self._tau_prev + step)
        tau = np.minimum(np.maximum(tau, self._tau_min), self._tau_max)
        self._tau_prev = tau
        return tau
