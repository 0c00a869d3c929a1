"""Motion generators: Ruckig set points and the Cartesian impedance law."""

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg

from btmg_oc import BtmgError
from btmg_oc.mg import CartesianImpedanceController, CartesianLimits, CartesianMotionGenerator, ImpedanceGains
from btmg_oc.robot.description import ready_posture

IIWA_READY_POSTURE = np.asarray(ready_posture("iiwa14"))  # robots/iiwa14/robot.toml

DT = 0.002


def run_generator(gen: CartesianMotionGenerator, steps: int):
    out = [gen.step() for _ in range(steps)]
    p = np.array([s.position for s in out])
    v = np.array([s.velocity for s in out])
    return out, p, v


def test_reaches_target_within_limits():
    limits = CartesianLimits(max_velocity=0.2, max_acceleration=1.0, max_jerk=8.0)
    gen = CartesianMotionGenerator(DT, limits)
    gen.reset([0.5, 0.0, 0.3], np.eye(3))
    gen.set_target([0.7, -0.1, 0.2])
    out, p, v = run_generator(gen, 2000)
    assert out[-1].done
    np.testing.assert_allclose(p[-1], [0.7, -0.1, 0.2], atol=1e-12)
    speed = np.abs(v).max(axis=0)
    acc = np.abs(np.diff(v, axis=0) / DT).max(axis=0)
    jerk = np.abs(np.diff(v, n=2, axis=0) / DT**2).max(axis=0)
    assert np.all(speed <= 0.2 + 1e-9)
    assert np.all(acc <= 1.0 + 1e-6)
    assert np.all(jerk <= 8.0 * 1.01)  # finite differences of a piecewise-cubic profile
    # Time-synchronised: every axis starts and stops together, so the path is a straight line.
    direction = np.array([0.2, -0.1, -0.1]) / np.linalg.norm([0.2, -0.1, -0.1])
    offsets = p - np.array([0.5, 0.0, 0.3])
    np.testing.assert_allclose(offsets - np.outer(offsets @ direction, direction), 0.0, atol=1e-9)


def test_replanning_mid_motion_is_smooth():
    gen = CartesianMotionGenerator(DT)
    gen.reset([0.5, 0.0, 0.3], np.eye(3))
    gen.set_target([0.8, 0.0, 0.3])
    _, p1, v1 = run_generator(gen, 300)
    assert v1[-1, 0] > 0.1  # still moving fast when the target switches
    gen.set_target([0.6, 0.3, 0.3])
    out, p2, v2 = run_generator(gen, 3000)
    v = np.vstack([v1, v2])
    assert np.abs(np.diff(v, axis=0)).max() <= gen.limits.max_acceleration * DT * (1 + 1e-6)
    np.testing.assert_allclose(p2[-1], [0.6, 0.3, 0.3], atol=1e-12)


def test_orientation_target_and_rebase():
    gen = CartesianMotionGenerator(DT)
    R0 = pin.rpy.rpyToMatrix(np.pi, 0.0, 0.0)
    gen.reset([0.5, 0.0, 0.3], R0)
    R1 = R0 @ pin.exp3(np.array([0.0, 0.0, 1.2]))
    gen.set_target([0.5, 0.0, 0.3], R1)
    out, _, _ = run_generator(gen, 150)
    R2 = pin.rpy.rpyToMatrix(np.pi, 0.3, -0.5)
    gen.set_target([0.5, 0.1, 0.3], R2)  # re-bases at the current set-point orientation
    out2, _, _ = run_generator(gen, 4000)
    assert out2[-1].done
    assert np.linalg.norm(pin.log3(out2[-1].rotation.T @ R2)) < 1e-9
    # Angular velocity continuous across the switch (no jump larger than one step of accel).
    w = np.array([s.angular_velocity for s in out + out2])
    assert np.abs(np.diff(w, axis=0)).max() < gen.limits.max_angular_acceleration * DT * 1.5
    # The set-point angular velocity is the derivative of its rotation.
    Ra, Rb = out2[10].rotation, out2[11].rotation
    w_fd = pin.log3(Rb @ Ra.T) / DT
    np.testing.assert_allclose(w_fd, 0.5 * (out2[10].angular_velocity + out2[11].angular_velocity), atol=2e-3)


def test_generator_bad_input():
    with pytest.raises(BtmgError, match="CartesianLimits.max_jerk: expected a positive finite number"):
        CartesianLimits(max_jerk=-1.0)
    with pytest.raises(BtmgError, match="period: expected a positive number of seconds"):
        CartesianMotionGenerator(0.0)
    gen = CartesianMotionGenerator(DT)
    gen.reset([0.5, 0.0, 0.3], np.eye(3))
    with pytest.raises(BtmgError, match="target position: expected 3 finite values"):
        gen.set_target([np.nan, 0.0, 0.3])


def test_impedance_holds_gravity_at_rest(robot):
    ctrl = CartesianImpedanceController(robot, posture=IIWA_READY_POSTURE)
    q = IIWA_READY_POSTURE
    pose = robot.frame_pose(q)
    tau = ctrl.torque(q, np.zeros(7), pose.translation, pose.rotation)
    np.testing.assert_allclose(tau, robot.gravity(q), atol=1e-9)


def test_impedance_is_a_cartesian_spring(robot):
    gains = ImpedanceGains(
        translational_stiffness=1200.0, rotational_stiffness=100.0, nullspace_stiffness=0.0, nullspace_damping=0.0
    )
    ctrl = CartesianImpedanceController(robot, gains)
    q = IIWA_READY_POSTURE
    pose = robot.frame_pose(q)
    J = robot.frame_jacobian(q)
    offset = np.array([0.01, -0.02, 0.005])
    tau = ctrl.torque(q, np.zeros(7), pose.translation + offset, pose.rotation)
    # tau - g = J^T F: recover F with the pseudo-inverse of J^T.
    F = np.linalg.lstsq(J.T, tau - robot.gravity(q), rcond=None)[0]
    np.testing.assert_allclose(F, np.r_[1200.0 * offset, 0, 0, 0], atol=1e-8)
    # Moving at the set point is damped: the task force opposes the TCP velocity, is linear
    # in it (twice the speed, twice the force; the reverse motion, the reverse force) and
    # vanishes at rest.
    xdot = np.r_[0.1, 0, 0, 0, 0, 0]  # m/s along world x

    def damping_force(scale: float) -> np.ndarray:
        ctrl.reset()
        tau_moving = ctrl.torque(q, np.linalg.pinv(J) @ (scale * xdot), pose.translation, pose.rotation)
        return np.linalg.lstsq(J.T, tau_moving - robot.gravity(q), rcond=None)[0]

    F_damp = damping_force(1.0)
    assert F_damp @ xdot < 0 and F_damp[0] < -1.0  # N; well above round-off
    np.testing.assert_allclose(damping_force(2.0), 2.0 * F_damp, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(damping_force(-1.0), -F_damp, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(damping_force(0.0), 0.0, atol=1e-8)


# A configuration away from the posture, well inside the joint limits (rad).
Q_OFF_POSTURE = np.asarray(IIWA_READY_POSTURE) + np.array([0.3, -0.2, 0.4, 0.25, -0.3, 0.2, 0.5])


def _tcp_pose_and_jacobian(robot, q):
    """A fresh Pinocchio data at q, the TCP pose and its Jacobian (world-aligned axes)."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    J = pin.computeFrameJacobian(robot.model, data, q, robot.tcp_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return data, data.oMf[robot.tcp_frame_id], J


def test_impedance_nullspace_posture_term_leaves_the_task_alone(robot):
    # The TCP at its set point, at rest, the joints away from the posture: only the null-space
    # term acts. The controller's definition (module docstring): tau - g = N^T K_n (q_n - q)
    # with N^T = I - J^T (J^+)^T and J^+ = J^T (J J^T + lambda I)^-1, lambda = 1e-4, the
    # static (damped pseudo-inverse) projector. It makes the null-space torque orthogonal to
    # the range of J^T, so it produces no task-space force: F = (J^T)^+ (tau - g) = 0 up to the
    # damping, |J N^T tau_0| <= lambda / (sigma_min^2 + lambda) |J tau_0|.
    k_n, lam = 50.0, 1e-4
    gains = ImpedanceGains(nullspace_stiffness=k_n, nullspace_damping=0.0)
    ctrl = CartesianImpedanceController(robot, gains, posture=IIWA_READY_POSTURE)
    q = Q_OFF_POSTURE
    data, pose, J = _tcp_pose_and_jacobian(robot, q)
    g = pin.computeGeneralizedGravity(robot.model, data, q)
    tau_null = ctrl.torque(q, np.zeros(7), pose.translation.copy(), pose.rotation.copy()) - g
    tau_0 = k_n * (np.asarray(IIWA_READY_POSTURE) - q)  # the posture spring before projection
    N_T = np.eye(7) - J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), J)
    np.testing.assert_allclose(tau_null, N_T @ tau_0, atol=1e-10)
    # It acts, and toward the posture.
    assert np.linalg.norm(tau_null) > 5.0 and tau_null @ tau_0 > 0
    sigma_min = np.linalg.svd(J, compute_uv=False).min()
    assert np.linalg.norm(J @ tau_null) <= lam / (sigma_min**2 + lam) * np.linalg.norm(J @ tau_0) * (1 + 1e-9)
    F = np.linalg.lstsq(J.T, tau_null, rcond=None)[0]  # N, N*m
    F_unprojected = np.linalg.lstsq(J.T, tau_0, rcond=None)[0]
    assert np.linalg.norm(F) < 0.01 * np.linalg.norm(F_unprojected)
    # Without the projection the same posture spring would push the TCP hard.
    assert np.linalg.norm(F_unprojected) > 50.0


@pytest.mark.parametrize("zeta", [1.0, 0.7])
def test_impedance_damping_is_critical_for_the_operational_space_inertia(robot, zeta):
    # D = zeta (Lambda^1/2 K^1/2 + K^1/2 Lambda^1/2) with Lambda = (J M^-1 J^T)^-1, computed
    # here from Pinocchio's mass matrix (CRBA) and Jacobian and scipy's matrix square root,
    # against D measured from the controller's torques: at the set point with the null space
    # off, tau - g = -J^T D (J v), so a joint velocity with J v = s e_i gives column i of D.
    q = Q_OFF_POSTURE
    data, pose, J = _tcp_pose_and_jacobian(robot, q)
    M = pin.crba(robot.model, data, q)
    M = np.triu(M) + np.triu(M, 1).T  # CRBA fills the upper triangle
    g = pin.computeGeneralizedGravity(robot.model, data, q)

    def measured_damping(gains: ImpedanceGains, s: float = 0.01) -> np.ndarray:
        ctrl = CartesianImpedanceController(robot, gains)
        D = np.empty((6, 6))
        for i in range(6):
            ctrl.reset()  # no rate limit; Lambda refreshed at this q
            v = np.linalg.pinv(J) @ (s * np.eye(6)[i])  # J v = s e_i (m/s or rad/s)
            tau = ctrl.torque(q, v, pose.translation.copy(), pose.rotation.copy())
            D[:, i] = -np.linalg.lstsq(J.T, tau - g, rcond=None)[0] / s
        return D

    gains = ImpedanceGains(
        translational_stiffness=1500.0,
        rotational_stiffness=120.0,
        damping_ratio=zeta,
        nullspace_stiffness=0.0,
        nullspace_damping=0.0,
    )
    D = measured_damping(gains)
    sqrt_K = np.diag(np.sqrt(gains.stiffness))

    def critical(Lambda: np.ndarray) -> np.ndarray:
        S = np.real(scipy.linalg.sqrtm(Lambda))
        return zeta * (S @ sqrt_K + sqrt_K @ S)

    JMJ = J @ np.linalg.solve(M, J.T)
    # The controller regularises Lambda = (J M^-1 J^T + 1e-6 I)^-1 against singularities: with
    # that, D agrees to round-off; against the textbook Lambda, to the regularisation's size.
    Lambda = np.linalg.inv(JMJ + 1e-6 * np.eye(6))
    D_hand = critical(Lambda)
    np.testing.assert_allclose(D, D_hand, atol=1e-7 * np.abs(D_hand).max())
    D_textbook = critical(np.linalg.inv(JMJ))
    np.testing.assert_allclose(D, D_textbook, atol=1e-4 * np.abs(D_textbook).max())
    np.testing.assert_allclose(D, D.T, atol=1e-7 * np.abs(D).max())
    assert np.linalg.eigvalsh(0.5 * (D + D.T)).min() > 0
    # With the same stiffness k on all six axes, D = 2 zeta sqrt(k) Lambda^1/2: along each
    # principal direction u of Lambda (apparent mass m) the TCP is a 1-D mass-spring-damper
    # with D u = 2 zeta sqrt(k m) u, damping ratio exactly zeta.
    k = 800.0
    D_iso = measured_damping(
        ImpedanceGains(
            translational_stiffness=k,
            rotational_stiffness=k,
            damping_ratio=zeta,
            nullspace_stiffness=0.0,
            nullspace_damping=0.0,
        )
    )
    masses, U = np.linalg.eigh(Lambda)
    for m, u in zip(masses, U.T):
        np.testing.assert_allclose(D_iso @ u, 2.0 * zeta * np.sqrt(k * m) * u, atol=1e-7 * np.abs(D_iso).max())


def test_impedance_limits_torque_and_rate(robot):
    gains = ImpedanceGains(max_torque_rate=500.0, torque_scale=0.5)
    ctrl = CartesianImpedanceController(robot, gains, posture=IIWA_READY_POSTURE)
    q = IIWA_READY_POSTURE
    pose = robot.frame_pose(q)
    far = pose.translation + np.array([0.5, 0.5, 0.5])
    tau0 = ctrl.torque(q, np.zeros(7), pose.translation, pose.rotation, dt=DT)
    tau1 = ctrl.torque(q, np.zeros(7), far, pose.rotation, dt=DT)
    assert np.abs(tau1 - tau0).max() <= 500.0 * DT + 1e-12
    for _ in range(2000):
        tau = ctrl.torque(q, np.zeros(7), far, pose.rotation, dt=DT)
    assert np.all(np.abs(tau) <= 0.5 * robot.limits.effort + 1e-12)
    assert np.any(np.isclose(np.abs(tau), 0.5 * robot.limits.effort))


def test_impedance_bad_gains():
    with pytest.raises(BtmgError, match="ImpedanceGains.translational_stiffness: expected a positive number"):
        ImpedanceGains(translational_stiffness=0.0)
    with pytest.raises(BtmgError, match="ImpedanceGains.torque_scale: expected a fraction in"):
        ImpedanceGains(torque_scale=1.5)
