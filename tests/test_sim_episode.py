"""Closed-loop episodes in Drake: reaching, holding, pushing with contact, failures, determinism."""

import re
import subprocess
import sys
from contextlib import contextmanager

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw
from pydrake.systems.framework import EventStatus

from btmg_oc import BtmgError
from btmg_oc.bt.composites import Sequence
from btmg_oc.bt.cpp_compat import Sleep
from btmg_oc.bt.motion_nodes import MoveTo
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.mg import ImpedanceGains
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.episode import EpisodeRunner
from btmg_oc.sim.scene import Box, FreeBody, Prism, Scene


def reach_tree() -> BehaviorTree:
    return BehaviorTree(
        Sequence(
            "reach",
            children=[
                MoveTo("first", position="0.55;0.15;0.25", tolerance=0.003),
                MoveTo("second", position="0.65;-0.2;0.1", tolerance=0.003),
            ],
        )
    )


@pytest.fixture(scope="module")
def free_runner():
    return EpisodeRunner(Scene())


def test_reaches_and_holds_cartesian_goal(free_runner):
    goal = np.array([0.6, 0.1, 0.2])
    tree = BehaviorTree(MoveTo("hold", position="0.6;0.1;0.2", hold=True))
    result = free_runner.run(tree, duration=6.0)
    assert result.failure_reason == "time-out"  # `hold` keeps the tree running
    tr = result.trace
    error = np.linalg.norm(tr.tcp_position - goal, axis=1)
    # Within 5 mm from 3 s on (the set point arrives after about 2 s; the TCP lags it and
    # overshoots by a few mm), and within 0.1 mm over the last second.
    outside = np.flatnonzero(error >= 0.005)
    assert tr.t[outside[-1]] < 3.0
    assert error[tr.t >= 3.0].max() < 0.005 and error[-50:].max() < 1e-4
    assert np.abs(tr.v[-50:]).max() < 1e-2


def test_sequence_of_goals_succeeds_with_finish_time(free_runner):
    result = free_runner.run(reach_tree(), duration=12.0)
    assert result.success and result.failure_reason is None
    assert 0.5 < result.finish_time < 6.0
    assert result.trace.t[-1] == pytest.approx(result.finish_time, abs=0.021)
    assert np.linalg.norm(result.trace.tcp_position[-1] - [0.65, -0.2, 0.1]) < 0.003
    assert {"reach/first", "reach/second"} == set(filter(None, result.trace.active_node))
    assert result.trace.tree_status[-1] == "SUCCESS"


def test_stepped_and_system_controllers_agree():
    config = SimConfig(position_noise=1e-4)
    a = EpisodeRunner(Scene(), config, controller="stepped").run(reach_tree(), seed=4)
    b = EpisodeRunner(Scene(), config, controller="system").run(reach_tree(), seed=4)
    assert a.finish_time == b.finish_time
    np.testing.assert_allclose(a.trace.q, b.trace.q, atol=1e-12)
    assert a.trace.active_node == b.trace.active_node


def test_the_system_controller_keeps_the_episode_in_its_context_only(tmp_path):
    """The law of an episode is state of the controller's context, gone when the episode ends;
    so nothing of it (its Ruckig objects) is left alive at exit for nanobind to report."""
    runner = EpisodeRunner(Scene(), SimConfig(), controller="system")
    controller = runner._diagram.GetSubsystemByName("btmg_controller")
    assert not hasattr(controller, "_law")
    runner.run(reach_tree(), duration=0.2, seed=0)
    context = controller.GetMyContextFromRoot(runner._simulator.get_context())
    assert controller.law(context) is None
    script = tmp_path / "episode.py"
    script.write_text(
        "from btmg_oc.sim.episode import EpisodeRunner\n"
        "from btmg_oc.sim.scene import Scene\n"
        "from btmg_oc.bt.motion_nodes import MoveTo\n"
        "from btmg_oc.bt.tree import BehaviorTree\n"
        "tree = BehaviorTree(MoveTo('a', position='0.5;0.3;0.3', rotation='keep'))\n"
        "EpisodeRunner(Scene(), controller='system').run(tree, duration=0.2)\n"
    )
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "leaked" not in done.stderr, done.stderr[-2000:]


def test_same_seed_same_trace_and_seed_matters():
    runner = EpisodeRunner(Scene(), SimConfig(position_noise=2e-4, velocity_noise=1e-3))
    a = runner.run(reach_tree(), seed=7)
    b = runner.run(reach_tree(), seed=7)
    c = runner.run(reach_tree(), seed=8)
    np.testing.assert_array_equal(a.trace.q, b.trace.q)
    assert a.trace.tree_status == b.trace.tree_status
    assert np.abs(a.trace.q[: len(c.trace.q)][:50] - c.trace.q[:50]).max() > 1e-6


def yaw_deg(pose_row: np.ndarray) -> float:
    q = pose_row[3:] / np.linalg.norm(pose_row[3:])
    return float(np.degrees(RollPitchYaw(Quaternion(q)).vector()[2]))


def push_tree(y: float) -> BehaviorTree:
    return BehaviorTree(
        Sequence(
            "push",
            children=[
                MoveTo("above", position=f"0.48;{y};0.15"),
                MoveTo("descend", position=f"0.48;{y};0.025"),
                MoveTo("push", position=f"0.70;{y};0.025", timeout=6.0),
                MoveTo("retreat", position=f"0.70;{y};0.15"),
            ],
        )
    )


@pytest.fixture(scope="module")
def push_runner():
    # 2.5 kg box, centre of mass 3 cm off its centre in +x and +y.
    box = FreeBody("box", Box((0.15, 0.15, 0.07)), mass=2.5, position=(0.6, 0.0, 0.035), com=(0.03, 0.03, 0.0))
    return EpisodeRunner(Scene(bodies=(box,)), SimConfig(record_contacts=True))


@pytest.mark.parametrize("y, turn", [(0.07, -1), (-0.06, +1)])
def test_peg_pushes_box_along_the_table(push_runner, y, turn):
    result = push_runner.run(push_tree(y), duration=12.0)
    assert result.success, result.detail
    P = result.trace.object_poses["box"]
    # Moved the pushed way, by roughly the push length minus the gap to the box face.
    assert 0.1 < P[-1, 0] - 0.6 < 0.25
    # Stayed on the table: no sinking, no lift-off, no tipping.
    assert np.abs(P[:, 2] - 0.035).max() < 2e-3
    rpy = [RollPitchYaw(Quaternion(r[3:] / np.linalg.norm(r[3:]))).vector() for r in P]
    assert np.degrees(np.abs(np.array(rpy)[:, :2])).max() < 2.0
    # An off-centre push turns the box about the vertical: clockwise when pushed left of its
    # centre of mass (y > COM), counter-clockwise when pushed right of it.
    assert turn * yaw_deg(P[-1]) > 10.0
    # No explosion: bounded contact force on the tool, slow object.
    forces = result.trace.contact_forces
    assert 1.0 < np.linalg.norm(forces["tool"], axis=1).max() < 200.0
    assert np.abs(np.diff(P[:, :3], axis=0)).max() / 0.02 < 0.5


def test_prism_body_rests_and_has_consistent_inertia():
    # A right-angled triangular prism resting on the table, as in the push task.
    tri = Prism(((0.0, 0.0), (0.30, 0.0), (0.0, 0.15)), 0.07)
    body = FreeBody("prism", tri, mass=2.5, position=(0.55, -0.05, 0.035))
    result = EpisodeRunner(Scene(bodies=(body,))).run(
        BehaviorTree(MoveTo("wait", position="0.45;0.3;0.3", hold=True)), duration=1.0
    )
    P = result.trace.object_poses["prism"]
    assert np.abs(P[:, :3] - P[0, :3]).max() < 1e-3
    # Centroid and inertia of the triangle: (a/3, b/3) and the textbook second moments.
    np.testing.assert_allclose(tri.centroid(), [0.1, 0.05, 0.0])
    a, b = 0.30, 0.15
    I = tri.unit_inertia()
    np.testing.assert_allclose(I[0, 0] - 0.07**2 / 12, b * b / 18, rtol=1e-12)
    np.testing.assert_allclose(I[1, 1] - 0.07**2 / 12, a * a / 18, rtol=1e-12)
    np.testing.assert_allclose(I[0, 1], a * b / 36, rtol=1e-12)  # -Ixy with Ixy = -ab/36 about the centroid
    square = Prism(((-0.05, -0.1), (0.05, -0.1), (0.05, 0.1), (-0.05, 0.1)), 0.04)
    np.testing.assert_allclose(square.unit_inertia(), Box((0.1, 0.2, 0.04)).unit_inertia(), atol=1e-15)


def test_tree_failure_and_timeout_are_reported(free_runner):
    failing = BehaviorTree(MoveTo("slow", position="0.3;0.5;0.4", timeout=0.2))
    result = free_runner.run(failing, duration=5.0)
    assert not result.success and result.failure_reason == "tree failure"
    assert result.finish_time is None and result.duration < 0.5
    result = free_runner.run(BehaviorTree(MoveTo("far", position="0.5;-0.3;0.3")), duration=0.3)
    assert result.failure_reason == "time-out" and result.duration == pytest.approx(0.3)


def test_exploding_simulation_ends_the_episode_with_a_reason():
    gains = ImpedanceGains(translational_stiffness=2e6, rotational_stiffness=2e5, max_torque_rate=1e7)
    runner = EpisodeRunner(Scene(), SimConfig(gains=gains, velocity_factor=1.5))
    result = runner.run(reach_tree(), duration=4.0)
    assert not result.success
    assert result.failure_reason in ("diverged", "joint limit")
    assert result.duration < 4.0


def test_bad_input(free_runner):
    with pytest.raises(BtmgError, match="duration: expected a positive number of seconds"):
        free_runner.run(reach_tree(), duration=-1.0)
    with pytest.raises(BtmgError, match="record: this runner has no Meshcat"):
        free_runner.run(reach_tree(), duration=1.0, record="x.html")
    with pytest.raises(BtmgError, match="SimConfig.control_period: expected a whole multiple of time_step"):
        SimConfig(time_step=0.002, control_period=0.003, tree_period=0.03)
    with pytest.raises(BtmgError, match="SimConfig.contact_model: expected one of"):
        SimConfig(contact_model="magic")
    with pytest.raises(BtmgError, match="scene.q0: expected 7 joint positions"):
        EpisodeRunner(Scene(q0=(0.0,) * 6))
    with pytest.raises(BtmgError, match="controller: expected one of"):
        EpisodeRunner(Scene(), controller="threads")
    with pytest.raises(BtmgError, match="mass expected a positive number of kg"):
        Scene(bodies=(FreeBody("b", Box((0.1, 0.1, 0.1)), mass=-1.0, position=(0.5, 0, 0.05)),))


def test_joint_damping_and_support_spheres_switches():
    box = Scene(bodies=(FreeBody("box", Box((0.15, 0.15, 0.07)), mass=2.5, position=(0.6, 0.0, 0.035)),))
    default, changed = EpisodeRunner(box), EpisodeRunner(box, SimConfig(joint_damping=0.25, support_spheres=False))
    for runner, damping, shapes in ((default, 1.0, 5), (changed, 0.25, 1)):  # 4 corner spheres + the box
        plant = runner.plant
        joints = [plant.get_joint(i) for i in plant.GetJointIndices() if plant.get_joint(i).num_velocities() == 1]
        assert len(joints) == 7 and all(np.allclose(j.default_damping_vector(), damping) for j in joints)
        assert len(plant.GetCollisionGeometriesForBody(plant.GetBodyByName("box"))) == shapes

    # Without its spheres the box's own face meets the table at one point and sinks (docs/runtime.md).
    def hold():
        return BehaviorTree(MoveTo("hold", position="0.3;0.3;0.4", hold=True))

    sunk = {
        name: r.run(hold(), duration=0.6).trace.object_poses["box"][-1, 2]
        for name, r in (("with", default), ("without", changed))
    }
    assert abs(sunk["with"] - 0.035) < 5e-4 and 0.035 - sunk["without"] > 2e-3
    with pytest.raises(BtmgError, match="SimConfig.joint_damping: expected a non-negative number"):
        SimConfig(joint_damping=-1.0)
    with pytest.raises(BtmgError, match="SimConfig.support_spheres: expected True or False"):
        SimConfig(support_spheres="no")


@contextmanager
def nan_in_state(runner: EpisodeRunner, t: float, index: int):
    """Write NaN into entry `index` of the plant's state [q; v] at simulated time `t`, from
    inside Drake's `AdvanceTo` (a simulator monitor runs after every step), as a plant that
    diverges there would. Yields the times at which it struck (one entry)."""
    struck: list[float] = []

    def monitor(root):
        if not struck and root.get_time() >= t - 1e-6:
            state = runner.plant.GetMyContextFromRoot(root).get_mutable_discrete_state_vector()
            state.SetAtIndex(index, np.nan)
            struck.append(root.get_time())
        return EventStatus.Succeeded()

    simulator = runner._simulator  # test-only access: the runner exposes no simulator
    simulator.set_monitor(monitor)
    try:
        yield struck
    finally:
        simulator.clear_monitor()


@pytest.fixture(scope="module", params=["stepped", "system"])
def any_runner(request):
    runner = EpisodeRunner(Scene(), controller=request.param)
    assert runner.plant.num_positions() == 7  # the free scene's state is the arm's [q; v]
    return runner


# Where the NaN lands decides what notices it first. At t = 0.2 s, a tree tick (every 5th
# control step): MoveTo reads a NaN TCP and raises BtmgError; a tree that does not read the TCP
# (Sleep) lets the impedance law refresh its damping (every 10th step) and numpy's eigh raises
# LinAlgError. At t = 0.204 s, between ticks: the law returns a NaN torque and Drake refuses it.
@pytest.mark.parametrize(
    "t_nan, tree, raised",
    [
        (
            0.2,
            lambda: MoveTo("reach", position="0.6;0.1;0.2"),
            "BtmgError: tree 'MainTree', node <MoveTo name='reach'>",
        ),
        (0.2, lambda: Sleep("nap", msec=5000), "LinAlgError"),
        (0.204, lambda: Sleep("nap", msec=5000), "RuntimeError: Actuation input port"),
    ],
    ids=["tree-reads-nan-tcp", "law-linalg-error", "drake-refuses-nan-torque"],
)
def test_nan_state_mid_episode_ends_it_as_diverged(any_runner, t_nan, tree, raised):
    with nan_in_state(any_runner, t_nan, index=2) as struck:  # joint 3's position
        result = any_runner.run(BehaviorTree(tree()), duration=2.0)
    assert struck, "the state was never poisoned"
    assert not result.success and result.finish_time is None
    assert result.failure_reason == "diverged"
    assert result.detail.startswith(f"the state became NaN or inf by t = {t_nan:.3f} s"), result.detail
    assert raised in result.detail
    assert result.duration == pytest.approx(t_nan, abs=1e-9)
    tr = result.trace  # ends with the last tick before the NaN, all finite
    assert tr.t[-1] < t_nan and np.isfinite(tr.q).all() and np.isfinite(tr.v).all()
    # The runner is not left broken: the next episode starts from the scene's initial state.
    after = any_runner.run(BehaviorTree(MoveTo("hold", position="0.6;0.1;0.2", hold=True)), duration=0.1)
    assert after.failure_reason == "time-out" and np.isfinite(after.trace.q).all()


def test_error_from_a_healthy_state_is_not_taken_for_divergence(any_runner):
    # A genuine mistake (a blackboard key never set, met at t = 0.1 s) must stay visible.
    tree = BehaviorTree(Sequence("s", children=[Sleep("nap", msec=100), MoveTo("go", position="{nowhere}")]))
    with pytest.raises(BtmgError, match="blackboard key 'nowhere' was never set"):
        any_runner.run(tree, duration=1.0)


@pytest.mark.parametrize("controller", ["stepped", "system"])
def test_interpenetrating_start_pose_ends_the_episode_as_diverged(controller):
    # The box starts 30 mm deep in the table (its bottom at z = -0.03 m): more than the
    # configured max_penetration (10 mm) at the first check, one tree period in.
    box = FreeBody("box", Box((0.15, 0.15, 0.07)), mass=2.5, position=(0.6, 0.0, 0.005))
    config = SimConfig()
    runner = EpisodeRunner(Scene(bodies=(box,)), config, controller=controller)
    result = runner.run(BehaviorTree(MoveTo("hold", position="0.45;0.2;0.4", hold=True)), duration=2.0)
    assert not result.success and result.failure_reason == "diverged"
    m = re.fullmatch(r"bodies interpenetrated by (\d+\.\d) mm at t = 0\.020 s", result.detail)
    assert m, result.detail
    assert float(m.group(1)) > 1e3 * config.max_penetration
    assert result.duration == pytest.approx(config.tree_period)


def test_a_scene_without_start_joints_starts_its_own_robot_at_its_ready_posture():
    """The start posture comes from the robot's file, for the robot the scene names (it used
    to be the iiwa's posture whatever the robot)."""
    from btmg_oc.robot import load_robot

    for robot in ("iiwa14", "panda"):
        scene = Scene(robot=robot)
        np.testing.assert_array_equal(scene.q0, load_robot(robot).ready_posture)
        assert EpisodeRunner(scene).robot.limits.contains(np.asarray(scene.q0))
    assert Scene(robot="panda").q0 != Scene().q0
