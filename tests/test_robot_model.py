"""The iiwa 14 description against the datasheet, Drake, and the CasADi rebuild."""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces

from btmg_oc import BtmgError
from btmg_oc.robot import forward_kinematics_function, frame_jacobian_function, load_robot
from btmg_oc.sim.plant import add_robot


@pytest.fixture(scope="module")
def drake(robot):
    plant = MultibodyPlant(0.0)
    add_robot(plant, robot.description)
    plant.Finalize()
    return plant, plant.CreateDefaultContext()


def test_datasheet_heights_at_zero(robot):
    data = robot.create_data()
    pin.forwardKinematics(robot.model, data, np.zeros(7))
    pin.updateFramePlacements(robot.model, data)
    heights = {name: data.oMi[robot.model.getJointId(name)].translation for name in ("joint_2", "joint_4", "joint_6")}
    for name, z in zip(("joint_2", "joint_4", "joint_6"), (0.360, 0.780, 1.180)):
        np.testing.assert_allclose(heights[name], [0.0, 0.0, z], atol=1e-12)
    np.testing.assert_allclose(robot.frame_pose(np.zeros(7), "flange").translation, [0, 0, 1.306], atol=1e-12)
    # The 45 mm peg is 0.10 m long: its tip stands 0.10 m above the flange.
    np.testing.assert_allclose(robot.frame_pose(np.zeros(7), "tcp").translation, [0, 0, 1.406], atol=1e-12)


def test_bending_and_turning_axes(robot):
    # J1, J3, J5, J7 turn about the arm's long axis (z at q = 0), J2, J4, J6 bend it (y).
    J = robot.frame_jacobian(np.zeros(7), "tcp")
    for i in (0, 2, 4, 6):
        np.testing.assert_allclose(np.abs(J[3:, i]), [0, 0, 1], atol=1e-12)
    for i in (1, 3, 5):
        np.testing.assert_allclose(np.abs(J[3:, i]), [0, 1, 0], atol=1e-12)


def test_limits_match_datasheet(robot):
    lim = robot.limits
    np.testing.assert_allclose(np.degrees(lim.upper), [170, 120, 170, 120, 170, 120, 175], atol=1e-9)
    np.testing.assert_allclose(lim.lower, -lim.upper)
    np.testing.assert_allclose(np.degrees(lim.velocity), [85, 85, 100, 75, 130, 135, 135], atol=1e-9)
    np.testing.assert_allclose(lim.effort, [320, 320, 176, 176, 110, 40, 40])


def test_mass_about_30kg(robot, drake):
    plant, context = drake
    arm = load_robot("iiwa14", tool=None)
    arm_mass = sum(i.mass for i in arm.model.inertias)
    assert 29.0 < arm_mass < 32.0
    np.testing.assert_allclose(plant.CalcTotalMass(context), sum(i.mass for i in robot.model.inertias), rtol=1e-12)


def test_pinocchio_and_drake_tcp_agree(robot, drake):
    plant, context = drake
    tcp = plant.GetFrameByName("tcp")
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = robot.random_configuration(rng)
        plant.SetPositions(context, q)
        X = tcp.CalcPoseInWorld(context)
        pose = robot.frame_pose(q, "tcp")
        np.testing.assert_allclose(X.translation(), pose.translation, atol=1e-9)
        np.testing.assert_allclose(X.rotation().matrix(), pose.rotation, atol=1e-9)


def test_gravity_matches_drake_inverse_dynamics(robot, drake):
    plant, context = drake
    rng = np.random.default_rng(1)
    forces = MultibodyForces(plant)
    for _ in range(50):
        q = robot.random_configuration(rng)
        plant.SetPositions(context, q)
        plant.SetVelocities(context, np.zeros(7))
        # Drake's inverse dynamics takes gravity as an applied force (a force element).
        plant.CalcForceElementsContribution(context, forces)
        tau_drake = plant.CalcInverseDynamics(context, np.zeros(7), forces)
        np.testing.assert_allclose(robot.gravity(q), tau_drake, atol=1e-9)
    # Not trivially zero: the shoulder holds the outstretched arm.
    assert abs(robot.gravity([0, np.pi / 2, 0, 0, 0, 0, 0])[1]) > 50.0


def test_drake_has_actuators_with_torque_limits(drake):
    plant, _ = drake
    assert plant.num_actuators() == 7
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), [320, 320, 176, 176, 110, 40, 40])


def test_casadi_fk_and_jacobian_match_pinocchio(robot):
    fk = forward_kinematics_function(robot, "tcp")
    jac = frame_jacobian_function(robot, "tcp")
    assert isinstance(fk, ca.Function)
    rng = np.random.default_rng(2)
    for _ in range(100):
        q = robot.random_configuration(rng)
        p, R = fk(q)
        pose = robot.frame_pose(q, "tcp")
        np.testing.assert_allclose(np.asarray(p).ravel(), pose.translation, atol=1e-10)
        np.testing.assert_allclose(np.asarray(R), pose.rotation, atol=1e-10)
        np.testing.assert_allclose(np.asarray(jac(q)), robot.frame_jacobian(q, "tcp"), atol=1e-10)


def test_casadi_jacobian_is_derivative_of_fk(robot):
    # The symbolic angular rows must be the true derivative: dR/dq_i R^T = skew(J_w[:, i]).
    q_sym = ca.SX.sym("q", 7)
    p, R = forward_kinematics_function(robot)(q_sym)
    dR = ca.Function("dR", [q_sym], [ca.jacobian(ca.reshape(R, 9, 1), q_sym)])
    q = np.random.default_rng(3).uniform(-1, 1, 7)
    Rq = robot.frame_pose(q).rotation
    Jw = robot.frame_jacobian(q)[3:]
    D = np.asarray(dR(q))
    for i in range(7):
        W = D[:, i].reshape(3, 3, order="F") @ Rq.T
        np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], Jw[:, i], atol=1e-10)


def test_bare_flange_has_tcp_at_flange():
    arm = load_robot("iiwa14", tool=None)
    q = np.random.default_rng(4).uniform(-1, 1, 7)
    np.testing.assert_allclose(arm.frame_pose(q, "tcp").homogeneous, arm.frame_pose(q, "flange").homogeneous)


@pytest.mark.parametrize(
    "call, fragment",
    [
        (lambda r: load_robot("ur5"), "robot: expected one of ['iiwa14', 'panda']"),
        (lambda r: load_robot("iiwa14", tool="gripper"), "tool: expected one of ['peg45']"),
        (lambda r: r.frame_pose(np.zeros(6)), "q: expected 7 finite values (rad), got shape (6,)"),
        (
            lambda r: r.gravity([0, 0, np.nan, 0, 0, 0, 0]),
            "q: expected 7 finite values (rad), got NaN or inf at index [2]",
        ),
        (lambda r: r.frame_jacobian(np.zeros(7), reference="body"), "reference: expected one of"),
        (lambda r: r.frame_pose(np.zeros(7), frame="hand"), "frame: expected one of"),
        (lambda r: r.frame_pose("seven"), "q: expected 7 finite values (rad)"),
    ],
)
def test_bad_input_names_field(robot, call, fragment):
    with pytest.raises(BtmgError) as info:
        call(robot)
    assert fragment in str(info.value)
