"""The Franka Emika Panda from example-robot-data: its description, Pinocchio against Drake,
Franka's published limits, the tasks on it (their [robots.panda] tables) and bad input."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces

from btmg_oc import BtmgError
from btmg_oc.bt import ROTATION_DOWN
from btmg_oc.robot import InverseKinematics, load_robot
from btmg_oc.robot.description import load_description, package_folder, robot_source
from btmg_oc.sim.plant import add_robot

# Franka Control Interface documentation, "Robot and interface specifications" (Panda): joint
# position limits (rad), velocity limits (rad/s), torque limits (N*m).
FRANKA_Q_MIN = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
FRANKA_Q_MAX = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
FRANKA_DQ_MAX = [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]
FRANKA_TAU_MAX = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
PLACED = {"base_position": [0.1, -0.2, 0.05], "base_rpy": [0.02, -0.03, 0.7]}


@pytest.fixture(scope="module", params=["at the origin", "placed"])
def panda(request):
    return load_robot("panda", tool="peg45", **({} if request.param == "at the origin" else PLACED))


def _drake(robot):
    plant = MultibodyPlant(0.0)
    instance = add_robot(plant, robot.description)
    plant.Finalize()
    return plant, instance, plant.CreateDefaultContext()


def test_description_uses_the_package_urdf_and_meshes():
    source = robot_source("panda")
    share = package_folder("example-robot-data", "example-robot-data", "test")
    assert source.urdf == share / "robots/panda_description/urdf/panda_collision.urdf"
    description = load_description("panda", "peg45")
    assert description.packages == (("example-robot-data", str(share)),)
    meshes = [m for m in description.urdf.split('filename="')[1:]]
    files = [m.split('"')[0] for m in meshes]
    assert len(files) == 8 and all(f.startswith("package://example-robot-data/") for f in files)  # base + 7 links
    for uri in files:
        assert (share / uri.removeprefix("package://example-robot-data/")).is_file(), uri
    # The hand and its fingers are left out: the peg takes their place on the flange.
    for name in ("panda_hand", "panda_leftfinger", "panda_finger_joint1"):
        assert f'"{name}"' not in description.urdf


def test_joints_frames_and_mass(panda):
    assert panda.nq == 7
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    for frame in ("base", "flange", "tcp"):
        panda.frame_id(frame)
    # example-robot-data's link masses (17.24 kg with the peg: 16.69 kg of arm + 0.547 kg).
    np.testing.assert_allclose(sum(i.mass for i in panda.model.inertias), 16.692 + 0.5468, atol=2e-3)
    # The flange is 0.107 m along link 7's z axis; the peg's tip 0.10 m beyond it.
    q = panda.ready_posture
    flange, tcp = panda.frame_pose(q, "flange"), panda.frame_pose(q, "tcp")
    np.testing.assert_allclose(flange.rotation.T @ (tcp.translation - flange.translation), [0, 0, 0.10], atol=1e-12)


def test_limits_match_franka_published_values(panda):
    lim = panda.limits
    np.testing.assert_allclose(lim.lower, FRANKA_Q_MIN, atol=1e-12)
    np.testing.assert_allclose(lim.upper, FRANKA_Q_MAX, atol=1e-12)
    np.testing.assert_allclose(lim.velocity, FRANKA_DQ_MAX, atol=1e-12)
    np.testing.assert_allclose(lim.effort, FRANKA_TAU_MAX, atol=1e-12)
    assert lim.contains(panda.ready_posture)


def test_drake_has_direct_drives_with_franka_torque_limits(panda):
    plant, _, _ = _drake(panda)
    assert plant.num_actuators() == 7 and plant.num_positions() == 7
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), FRANKA_TAU_MAX)


def test_pinocchio_and_drake_tcp_agree(panda):
    plant, instance, context = _drake(panda)
    rng = np.random.default_rng(0)
    worst = 0.0
    for frame in ("tcp", "flange"):
        for _ in range(100):
            q = panda.random_configuration(rng)
            plant.SetPositions(context, instance, q)
            X = plant.GetFrameByName(frame, instance).CalcPoseInWorld(context)
            pose = panda.frame_pose(q, frame)
            worst = max(worst, np.abs(X.GetAsMatrix4() - pose.homogeneous).max())
    assert worst < 1e-9, worst


def test_base_placement_moves_the_arm_in_world():
    origin = load_robot("panda", tool="peg45")
    placed = load_robot("panda", tool="peg45", **PLACED)
    X = pin.SE3(pin.rpy.rpyToMatrix(*PLACED["base_rpy"]), np.array(PLACED["base_position"]))
    q = origin.ready_posture
    np.testing.assert_allclose(placed.frame_pose(q, "base").homogeneous, X.homogeneous, atol=1e-15)
    np.testing.assert_allclose(placed.frame_pose(q).homogeneous, (X * origin.frame_pose(q)).homogeneous, atol=1e-12)


def test_gravity_matches_drake_inverse_dynamics(panda):
    plant, instance, context = _drake(panda)
    forces = MultibodyForces(plant)
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = panda.random_configuration(rng)
        plant.SetPositions(context, instance, q)
        plant.SetVelocities(context, instance, np.zeros(7))
        plant.CalcForceElementsContribution(context, forces)
        tau = plant.CalcInverseDynamics(context, np.zeros(7), forces)
        np.testing.assert_allclose(panda.gravity(q), tau, atol=1e-9)
    assert np.abs(panda.gravity(panda.ready_posture)).max() > 5.0  # not trivially zero


def test_tool_points_down_at_the_ready_posture_and_ik_prefers_it():
    panda = load_robot("panda", tool="peg45")
    # The tool is mounted turned by 3 pi / 4: "tool down" is the iiwa's at Franka's ready posture.
    np.testing.assert_allclose(panda.frame_pose(panda.ready_posture).rotation, ROTATION_DOWN, atol=1e-9)
    ik = InverseKinematics(panda)
    np.testing.assert_array_equal(ik.posture, panda.ready_posture)
    result = ik.solve([0.55, -0.2, 0.025], np.array(ROTATION_DOWN))  # the push height, on the table
    assert result.position_error < 1e-8 and panda.limits.contains(result.q)


def test_gains_and_damping_live_with_the_robot():
    from btmg_oc.tasks import get_task

    push = get_task("push@panda")
    gains = dict(robot_source("panda").gains)
    for name, value in gains.items():
        assert getattr(push.sim_config.gains, name) == value
    # The Panda's joints are damped as the iiwa's (robot.toml joint_damping), not the URDF's 0.003.
    plant, _, _ = _drake(load_robot("panda"))
    dampings = [plant.get_joint(j).default_damping_vector() for j in plant.GetJointIndices()]
    assert [float(d[0]) for d in dampings if len(d)] == [1.0] * 7


@pytest.mark.parametrize("name", ["push", "obstacle"])
def test_tasks_run_on_the_panda_with_a_feasible_reference(name):
    from btmg_oc.tasks import get_task

    task = get_task(f"{name}@panda")
    assert task.spec == f"{name}@panda" and task.robot_setup.robot == "panda"
    assert get_task(name).spec == name and get_task(name).robot_setup.robot == "iiwa14"
    # The configured start joints are the IK of the start pose: no IK at load.
    np.testing.assert_array_equal(task.start_q, task.config["robots"]["panda"]["start_q"])
    scene = task.scene(task.nominal_variation)
    assert scene.robot == "panda" and scene.q0 == tuple(task.start_q)
    result = task.evaluate(task.reference_theta, task.nominal_variation)
    assert result.success and result.feasible, result.metrics
    reality = task.evaluate(task.reference_theta, task.nominal_variation, shift="reality")
    assert reality.feasible, reality.metrics


def test_start_is_solved_again_when_the_configured_one_is_off():
    from btmg_oc.tasks.registry import get_task

    task = get_task("push@panda")
    setup = task.robot_setup
    off = type(setup)(**{**setup.__dict__, "start_q": tuple(np.asarray(setup.start_q) + 0.05)})
    q = off.start_configuration(setup.load())
    pose = setup.load().frame_pose(q)
    np.testing.assert_allclose(pose.translation, setup.start_position, atol=1e-6)
    np.testing.assert_allclose(pose.rotation, ROTATION_DOWN, atol=1e-6)


@pytest.mark.parametrize(
    ("call", "fragment"),
    [
        (lambda: load_robot("panda", base_position=[0, 0]), "base_position: expected 3 finite numbers"),
        (lambda: package_folder("no-such-distribution", "x", "robots/x"), "pip install no-such-distribution"),
        (lambda: __import__("btmg_oc.tasks").tasks.get_task("push@ur5"), "robot: expected one of"),
        (lambda: __import__("btmg_oc.tasks").tasks.get_task("push@"), "expected TASK or TASK@ROBOT"),
    ],
)
def test_bad_input_names_the_field(call, fragment):
    with pytest.raises(BtmgError) as info:
        call()
    assert fragment in str(info.value)


def test_bad_robot_toml_names_file_and_key(tmp_path, monkeypatch):
    import btmg_oc.robot.description as description

    robots = tmp_path / "robots"
    (robots / "tools").mkdir(parents=True)
    (robots / "arm").mkdir()
    (robots / "arm" / "robot.toml").write_text('[urdf]\nfile = "arm.urdf"\nflange = "x"\n')
    monkeypatch.setattr(description, "data_dir", lambda name: robots)
    with pytest.raises(BtmgError, match=r"robots/arm/robot.toml \[urdf\]: unknown key 'flange'"):
        description.robot_source("arm")
    (robots / "arm" / "robot.toml").write_text('[urdf]\nfile = "arm.urdf"\n')
    with pytest.raises(BtmgError, match="no URDF at"):
        description.robot_source("arm")
    (robots / "arm" / "robot.toml").write_text('[urdf]\nfile = "arm.urdf"\nbase_link = "root"\n')
    Path(robots / "arm" / "arm.urdf").write_text('<robot name="arm"><link name="base"/><link name="flange"/></robot>')
    with pytest.raises(BtmgError, match="its URDF has no link 'root'"):
        description.load_description("arm", None)


def test_task_without_the_robot_names_its_tables(monkeypatch):
    from btmg_oc.tasks.config import ConfigTable
    from btmg_oc.tasks.robot_setup import RobotSetup

    root = ConfigTable({"robot": "panda", "robots": {"iiwa14": {}}}, "problems/demo/config.toml")
    with pytest.raises(BtmgError, match=r"no \[robots.panda\] table .* it runs on iiwa14"):
        RobotSetup.from_config(root)
    root = ConfigTable({"robots": {"iiwa14": {"start": [0.0]}}}, "problems/demo/config.toml")
    with pytest.raises(BtmgError, match=r"\[robots.iiwa14\]: unknown key 'start'"):
        RobotSetup.from_config(root)


def test_cli_runs_the_panda(capsys):
    from btmg_oc.cli import main

    assert main(["robot", "--robot", "panda"]) == 0
    out = capsys.readouterr().out
    assert "panda+peg45: 7 joints" in out and "panda_joint4" in out
    assert main(["episode", "push", "--robot", "ur5"]) == 2
    assert "robot: expected one of" in capsys.readouterr().err


def test_start_check_finds_where_the_panda_starts_inside_the_obstacle(capsys):
    """The Panda's wrist (link 6 stands 88 mm off the tool axis) reaches over the tallest,
    widest obstacles at the start; the iiwa's in-line wrist does not. Found by Drake's signed
    distances, nothing simulated, and named in the episode that runs there."""
    from btmg_oc.cli import main
    from btmg_oc.tasks import get_task

    panda, iiwa = get_task("obstacle@panda"), get_task("obstacle@iiwa14")
    corner = np.array([0.331, 0.331, 0.311])  # tallest, widest, nearest the start
    inside = panda.evaluator.start_clearance(corner)
    assert inside.in_collision and inside.robot_body == "panda_link6" and inside.other == "obstacle"
    assert -0.06 < inside.distance < -0.05
    clear = iiwa.evaluator.start_clearance(corner)
    assert not clear.in_collision and 0.03 < clear.distance < 0.05
    assert panda.evaluator.start_clearance(panda.nominal_variation).distance > 0.05

    survey = panda.evaluator.start_survey(0, progress=False)  # the box's 8 corners
    assert len(survey.variations) == 8 and survey.n_in_collision == 2
    assert np.allclose(survey.closest()[0], corner) and survey.closest()[1] == inside
    assert iiwa.evaluator.start_survey(0, progress=False).n_in_collision == 0

    episode = panda.evaluate(panda.reference_theta, corner).episode
    assert episode.failure_reason == "diverged"
    assert episode.detail.startswith("the robot's panda_link6 and obstacle interpenetrated by")

    assert main(["task", "obstacle", "--robot", "panda", "--start-check", "0"]) == 1
    out = capsys.readouterr().out
    assert "starts inside the scene: 2 of 8 (25.0 %)" in out
    assert "panda_link6 starts 56.0 mm inside obstacle, at obstacle_height=0.331" in out
    assert main(["task", "obstacle", "--start-check", "0"]) == 0
    assert "starts inside the scene: 0 of 8" in capsys.readouterr().out
    assert main(["task", "obstacle", "--start-check", "-1"]) == 2
    assert "--start-check: expected a number of variations >= 0" in capsys.readouterr().err
