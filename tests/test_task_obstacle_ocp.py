"""The obstacle-ocp task: the obstacle task's scene with one optimal-control tree node, run in
the real Drake episode; its reference theta feasible, a failed plan a clear failure reason."""

from __future__ import annotations

import numpy as np
import pytest

from btmg_oc.bt import Blackboard, load_tree
from btmg_oc.bt.testing import PointMotion
from btmg_oc.errors import BtmgError
from btmg_oc.sim.episode import EpisodeRunner
from btmg_oc.tasks import get_task


@pytest.fixture(scope="module")
def task():
    return get_task("obstacle-ocp")


def test_spaces_and_reused_obstacle_settings(task):
    obstacle = get_task("obstacle")
    assert task.parameter_space.names == ("clearance", "height_bias", "time_weight")
    assert task.variation_space.names == obstacle.variation_space.names
    assert np.array_equal(task.nominal_variation, obstacle.nominal_variation)
    assert np.array_equal(task.goal, obstacle.goal) and task.min_clearance == obstacle.min_clearance
    assert task.ocp_settings.knots == 10 and task.ocp_settings.samples == 0


def test_reference_theta_is_feasible(task):
    result = task.evaluate(task.reference_theta, task.nominal_variation)
    assert result.success and result.feasible, result.episode.detail
    assert result.metrics["min_clearance_m"] >= task.min_clearance
    assert result.metrics["finish_time_s"] < 5.0
    # the planner did the work: one plan, warm-started on a second episode
    again = task.evaluate(task.reference_theta, task.nominal_variation)
    assert again.feasible and abs(again.reward - result.reward) < 1e-6 * abs(result.reward)


def test_a_failed_plan_ends_the_episode_with_its_reason_and_no_motion(task):
    v = task.nominal_variation
    board = task.blackboard(task.reference_theta, v)
    board.set("max_solve_time", 1e-6)  # no solve is that fast: a time-out
    tree = load_tree(task.tree_xml, blackboard=board)
    scene = task.scene(v)
    episode = task.evaluator.runner(scene, task.sim_config).run(tree, duration=2.0)
    assert episode.failure_reason == "tree failure"
    assert "plan_to_goal" in episode.detail and "timed out" in episode.detail
    moved = np.linalg.norm(episode.trace.tcp_position - episode.trace.tcp_position[0], axis=1)
    assert moved.max() < 0.005  # the arm stayed where it was


def test_without_a_planner_the_node_says_so(task):
    v = task.nominal_variation
    tree = task.tree(task.reference_theta, v)
    episode = EpisodeRunner(task.scene(v), task.sim_config).run(tree, duration=0.5)
    assert episode.failure_reason == "tree failure" and "no optimal-control planner" in episode.detail


def test_bad_ports_and_config_name_the_field(task):
    xml = (
        '<root main_tree_to_execute="T"><BehaviorTree ID="T">'
        '<PlanMoveTo goal="0;0;0" obstacles="{o}"/></BehaviorTree></root>'
    )
    tree = load_tree(xml, blackboard=Blackboard({"o": np.ones(8)}))
    tree.motion = PointMotion(np.zeros(3))  # a MotionInterface that does not plan
    with pytest.raises(BtmgError, match="PlanningInterface"):
        tree.tick(now=0.0)
    module = type(task)
    with pytest.raises(BtmgError, match=r"\[ocp\].*unknown setting 'knotz'"):
        own = {"ocp": {"knotz": 3}, "nominal": {"theta": list(task.reference_theta)}, "theta": task.config["theta"]}
        module(own, task.directory)
