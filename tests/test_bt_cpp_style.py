"""Trees written the BehaviorTree.CPP way: the user's own condition and action nodes read the
robot state from blackboard entries (`RobotStateFeed`) and write motion goals to output ports
(`MotionGoalSink`); they run in the real Drake simulation with their registration only."""

from __future__ import annotations

import numpy as np
import pytest

from btmg_oc.bt import (
    ActionNode,
    BehaviorTree,
    ConditionNode,
    MotionGoalSink,
    PortType,
    RobotStateFeed,
    Status,
    UserFrame,
    default_registry,
    input_port,
    load_tree,
    output_port,
    tree_structure,
    write_tree,
)
from btmg_oc.bt.testing import PointMotion
from btmg_oc.errors import BtmgError
from btmg_oc.rotations import matrix_to_quaternion, rpy_to_matrix
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.episode import EpisodeRunner
from btmg_oc.sim.scene import Scene


class TcpHigherThan(ConditionNode):
    """SUCCESS when the TCP (read from the blackboard, as a BT.CPP node would) is above z."""

    PORTS = (
        input_port("tcp", PortType.VECTOR, unit="m", size=3, default="{tcp_pos}", description="TCP position"),
        input_port("z", PortType.FLOAT, unit="m", description="height in world"),
    )

    def check(self) -> bool:
        return float(self.get_input("tcp")[2]) > float(self.get_input("z"))


class ReachPoint(ActionNode):
    """Write `target` to the goal output port every tick; SUCCESS once the TCP, read from the
    blackboard entry `tcp`, is within `tolerance` of it. The node never calls the robot."""

    PORTS = (
        input_port("target", PortType.VECTOR, unit="m", size=3, description="where to go"),
        input_port("tcp", PortType.VECTOR, unit="m", size=3, default="{tcp_pos}"),
        input_port("tolerance", PortType.FLOAT, unit="m", default=0.005),
        output_port("goal", PortType.VECTOR, unit="m", size=3, default="{mg_goal}", description="motion goal"),
        output_port("goal_rotation", PortType.ROTATION, default="{mg_goal_rot}"),
    )

    def update(self) -> Status:
        target = self.get_input("target")
        self.set_output("goal", target)
        self.set_output("goal_rotation", "down")
        error = np.linalg.norm(np.asarray(self.get_input("tcp")) - target)
        return Status.SUCCESS if error <= float(self.get_input("tolerance")) else Status.RUNNING


class CountTicks(ActionNode):
    """Counts the ticks in an output port and records the clock it read from the feed."""

    PORTS = (
        input_port("clock", PortType.FLOAT, unit="s", default="{t}"),
        output_port("seen", PortType.FLOAT, unit="s", default="{seen_time}"),
    )

    def update(self) -> Status:
        self.set_output("seen", self.get_input("clock"))
        return Status.SUCCESS


XML = """<root BTCPP_format="4" main_tree_to_execute="Lab">
  <BehaviorTree ID="Lab">
    <Sequence>
      <CountTicks/>
      <ReachPoint name="lift" target="0.55;0.1;0.40"/>
      <TcpHigherThan z="0.38"/>
      <ReachPoint name="lower" target="{place}" tolerance="0.004"/>
    </Sequence>
  </BehaviorTree>
</root>"""


def _registry():
    registry = default_registry()
    for cls in (TcpHigherThan, ReachPoint, CountTicks):
        registry.register(cls)
    return registry


FEED = RobotStateFeed(tcp_position="tcp_pos", tcp_quaternion="tcp_quat", joint_positions="q", time="t")
SINK = MotionGoalSink(position="mg_goal", rotation="mg_goal_rot")


def test_user_xml_runs_an_episode_to_success_with_registrations_only():
    tree = load_tree(XML, registry=_registry(), blackboard={"place": [0.5, -0.1, 0.25]}, feed=FEED, sink=SINK)
    runner = EpisodeRunner(Scene(), SimConfig())
    result = runner.run(tree, duration=8.0)
    assert result.success, result.detail
    final = result.trace.tcp_position[-1]
    assert np.linalg.norm(final - [0.5, -0.1, 0.25]) <= 0.004 + 1e-9
    # it went through the lift point above z = 0.38 first
    assert result.trace.tcp_position[:, 2].max() > 0.38
    board = tree.blackboard
    # the feed's entries hold the measured state of the last tick
    assert board.get("q").shape == (7,)
    np.testing.assert_allclose(board.get("tcp_pos"), final, atol=2e-3)
    assert np.linalg.norm(board.get("tcp_quat")) == pytest.approx(1.0)
    assert board.get("t") == pytest.approx(result.finish_time)
    assert board.get("seen_time") == 0.0  # a Sequence does not tick a child that succeeded again


def test_without_the_sink_the_goals_reach_nothing():
    """The goals move the arm only through the sink: the same tree without it times out."""
    tree = load_tree(XML, registry=_registry(), blackboard={"place": [0.5, -0.1, 0.25]}, feed=FEED)
    result = EpisodeRunner(Scene(), SimConfig()).run(tree, duration=1.0)
    assert not result.success and result.failure_reason == "time-out"


def test_sink_hands_over_a_goal_only_when_it_changes():
    motion = PointMotion([0.0, 0.0, 0.0])
    calls = []
    original = motion.set_target

    def record(position, rotation):
        calls.append((np.array(position), rotation))
        original(position, rotation)

    motion.set_target = record
    tree = load_tree(
        XML,
        registry=_registry(),
        blackboard={"place": [0.2, 0.0, 0.1]},
        motion=motion,
        feed=FEED.__class__(),
        sink=SINK,
    )
    # the default feed writes tcp_position, tcp_rotation and time; this tree reads t and tcp_pos
    with pytest.raises(BtmgError, match="CountTicks.*'t' was never set"):
        tree.tick(0.0)
    tree = load_tree(
        XML,
        registry=_registry(),
        blackboard={"place": [0.2, 0.0, 0.1], "q": None},
        motion=motion,
        feed=RobotStateFeed(tcp_position="tcp_pos", time="t"),
        sink=SINK,
    )
    calls.clear()
    for k in range(3):
        tree.tick(0.1 * k)
    assert len(calls) == 1  # the same goal written on every tick is handed over once
    np.testing.assert_allclose(calls[0][0], [0.55, 0.1, 0.4])
    np.testing.assert_allclose(calls[0][1], rpy_to_matrix(0.0, np.pi, 0.0), atol=1e-12)


def test_feed_needs_a_joint_state_source_for_joint_entries():
    tree = BehaviorTree(
        CountTicks(), motion=PointMotion([0, 0, 0]), feed=RobotStateFeed(joint_positions="q", time="t"), sink=None
    )
    with pytest.raises(BtmgError, match="joint_positions"):
        tree.tick(0.0)
    with pytest.raises(BtmgError, match=r"RobotStateFeed.time: expected a blackboard key"):
        RobotStateFeed(time="{t}")
    with pytest.raises(BtmgError, match="unknown entry 'tcp'"):
        RobotStateFeed.from_mapping({"tcp": "x"}, "[tree.feed]")
    assert MotionGoalSink.from_mapping({"position": "g", "rotation": ""}) == MotionGoalSink("g", None)


def test_quaternion_matches_the_rotation():
    for rpy in [(0.0, 0.0, 0.0), (0.3, -0.2, 1.1), (np.pi, 0.0, 0.0), (0.0, np.pi, 0.0), (0.1, 2.9, -3.0)]:
        R = rpy_to_matrix(*rpy)
        x, y, z, w = matrix_to_quaternion(R)
        # the rotation matrix of the quaternion
        Q = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(Q, R, atol=1e-12)


def test_user_tree_round_trips_through_write_tree():
    registry = _registry()
    tree = load_tree(XML, registry=registry, blackboard={"place": [0.5, -0.1, 0.25]})
    text = write_tree(tree, registry=registry)
    assert '<Action ID="ReachPoint">' in text and '<output_port name="goal"' in text
    again = load_tree(text, registry=registry)
    assert tree_structure(again) == tree_structure(tree)


# ------------------------------------------------------------------ the authors' style: scalar entries, own frame


class EeAbove(ConditionNode):
    """SUCCESS when the TCP height, read as the scalar entry `ee_z` of the tree's own world, is above z."""

    PORTS = (
        input_port("ee_z", PortType.FLOAT, unit="m", default="{ee_z}"),
        input_port("z", PortType.FLOAT, unit="m"),
    )

    def check(self) -> bool:
        return float(self.get_input("ee_z")) > float(self.get_input("z"))


class TranslateTo(ActionNode):
    """Write the goal as three scalars `mg_trans_x/y/z` every tick; SUCCESS once the TCP, read
    as `ee_x/y/z`, is within 5 mm of it (all in the tree's own world)."""

    PORTS = (
        input_port("x", PortType.FLOAT, unit="m"),
        input_port("y", PortType.FLOAT, unit="m"),
        input_port("z", PortType.FLOAT, unit="m"),
        *(input_port(f"ee_{a}", PortType.FLOAT, unit="m", default=f"{{ee_{a}}}") for a in "xyz"),
        *(output_port(f"goal_{a}", PortType.FLOAT, unit="m", default=f"{{mg_trans_{a}}}") for a in "xyz"),
    )

    def update(self) -> Status:
        target = np.array([float(self.get_input(a)) for a in "xyz"])
        for a, value in zip("xyz", target):
            self.set_output(f"goal_{a}", float(value))
        ee = np.array([float(self.get_input(f"ee_{a}")) for a in "xyz"])
        return Status.SUCCESS if np.linalg.norm(ee - target) <= 0.005 else Status.RUNNING


AUTHORS_XML = """<root BTCPP_format="4">
  <BehaviorTree ID="Theirs">
    <Sequence>
      <TranslateTo name="up" x="-0.55" y="-0.05" z="0.45"/>
      <EeAbove z="0.43"/>
      <TranslateTo name="down" x="-0.5" y="0.1" z="0.3"/>
    </Sequence>
  </BehaviorTree>
</root>"""


def test_a_tree_in_the_authors_style_runs_with_configuration_only():
    """Scalar TCP entries and goals in the tree's own world (here turned half a turn about z
    and 0.1 m lower than ours): the registrations and a feed, sink and frame, no subclass."""
    frame = UserFrame(position=(0.0, 0.0, -0.1), rpy=(0.0, 0.0, np.pi))
    registry = default_registry()
    for cls in (EeAbove, TranslateTo):
        registry.register(cls)
    feed = RobotStateFeed(
        tcp_position=None, tcp_rotation=None, time=None, tcp_xyz=("ee_x", "ee_y", "ee_z"), frame=frame
    )
    sink = MotionGoalSink(position_xyz=("mg_trans_x", "mg_trans_y", "mg_trans_z"), rotation=None, frame=frame)
    tree = load_tree(AUTHORS_XML, registry=registry, feed=feed, sink=sink)
    result = EpisodeRunner(Scene(), SimConfig()).run(tree, duration=8.0)
    assert result.success, result.detail
    # their (-0.5, 0.1, 0.3) is our (0.5, -0.1, 0.2); their lift to z 0.45 is our 0.35
    np.testing.assert_allclose(frame.point_to_world([-0.5, 0.1, 0.3]), [0.5, -0.1, 0.2], atol=1e-12)
    assert np.linalg.norm(result.trace.tcp_position[-1] - [0.5, -0.1, 0.2]) <= 0.005 + 1e-9
    assert result.trace.tcp_position[:, 2].max() > 0.33
    board = tree.blackboard
    ours = result.trace.tcp_position[-1]
    np.testing.assert_allclose([board.get(k) for k in ("ee_x", "ee_y", "ee_z")], frame.point_to_user(ours), atol=2e-3)
    # the same setup from config tables
    assert (
        RobotStateFeed.from_mapping(
            {
                "tcp_position": "",
                "tcp_rotation": "",
                "time": "",
                "tcp_xyz": ["ee_x", "ee_y", "ee_z"],
                "frame": {"position": [0.0, 0.0, -0.1], "rpy": [0.0, 0.0, float(np.pi)]},
            }
        )
        == feed
    )
    with pytest.raises(BtmgError, match=r"tcp_xyz: expected three blackboard keys"):
        RobotStateFeed(tcp_xyz=("ee_x", "ee_y"))
    with pytest.raises(BtmgError, match=r"UserFrame.rpy: expected 3 finite numbers"):
        UserFrame(rpy=(0.0, float("nan"), 0.0))
