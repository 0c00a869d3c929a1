"""Motion generators: Ruckig set points and the Cartesian impedance law."""

import numpy as np
import pinocchio as pin
import pytest

from btmg_oc import BtmgError
from btmg_oc.mg import CartesianImpedanceController, CartesianLimits, CartesianMotionGenerator, ImpedanceGains
from btmg_oc.robot import IIWA_READY_POSTURE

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
    gains = ImpedanceGains(translational_stiffness=1200.0, rotational_stiffness=100.0, nullspace_stiffness=0.0, nullspace_damping=0.0)
    ctrl = CartesianImpedanceController(robot, gains)
    q = IIWA_READY_POSTURE
    pose = robot.frame_pose(q)
    J = robot.frame_jacobian(q)
    offset = np.array([0.01, -0.02, 0.005])
    tau = ctrl.torque(q, np.zeros(7), pose.translation + offset, pose.rotation)
    # tau - g = J^T F: recover F with the pseudo-inverse of J^T.
    F = np.linalg.lstsq(J.T, tau - robot.gravity(q), rcond=None)[0]
    np.testing.assert_allclose(F, np.r_[1200.0 * offset, 0, 0, 0], atol=1e-8)
    # Moving in the set point's direction is damped: the force opposes the velocity.
    v = np.linalg.pinv(J) @ np.r_[0.1, 0, 0, 0, 0, 0]
    ctrl.reset()
    tau_moving = ctrl.torque(q, v, pose.translation, pose.rotation)
    F_damp = np.linalg.lstsq(J.T, tau_moving - robot.gravity(q), rcond=None)[0]
    assert F_damp[0] < 0 and F_damp[0] * 0.1 < 0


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
