"""BehaviorTree.CPP XML: v3 and v4 files, SubTrees, and every error with tree, node and line."""

from __future__ import annotations

import re
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np
import pytest

from btmg_oc.bt import (
    ActionNode,
    BehaviorTree,
    ConditionNode,
    MoveTo,
    Parallel,
    PortType,
    ReactiveFallback,
    ReactiveSequence,
    SequenceWithMemory,
    Status,
    SubTree,
    TcpAbove,
    TcpBelow,
    TcpNear,
    default_registry,
    input_port,
    load_tree,
    load_tree_from_string,
    parse_document,
)
from btmg_oc.bt.testing import PointMotion
from btmg_oc.errors import BtmgError

# A v3 file of the same shape as the paper's obstacle tree (behavior-tree-policy-learning,
# res/BTs/bt_obstacle.xml): spaces around '=', a ReactiveFallback over a goal check, two
# ReactiveSequences (threshold condition -> set the motion goal) and a last motion node,
# attributes spread over lines, every parameter a {blackboard} reference.
OBSTACLE_V3 = """\
<root main_tree_to_execute = "Avoid">
    <BehaviorTree ID="Avoid">
        <ReactiveFallback name="avoid_root">
            <TcpNear name="goal_reached"
                    point="{goal}"
                    distance="0.01"/>
            <ReactiveSequence name="3-descend">
                <TcpBelow   name="past_threshold_2" axis="y" threshold="{threshold_2}"/>
                <MoveTo   name="to_goal"
                    position="{goal}"
                    hold="true"/>
            </ReactiveSequence>
            <ReactiveSequence name="2-cross">
                <TcpAbove   name="above_threshold_1" axis="z" threshold="{threshold_1}"/>
                <MoveTo   name="to_via_2"
                    position="{via_2}"
                    hold="true"/>
            </ReactiveSequence>
            <MoveTo   name="to_via_1"
                    position="{via_1}"
                    hold="true"/>
        </ReactiveFallback>
    </BehaviorTree>
</root>
"""

OBSTACLE_BB = {
    "goal": np.array([0.5, 0.0, 0.1]),
    "via_1": np.array([0.5, 0.45, 0.4]),
    "via_2": np.array([0.5, 0.1, 0.4]),
    "threshold_1": 0.3,
    "threshold_2": 0.15,
}


def line_of(text: str, needle: str) -> int:
    """1-based line of the first occurrence of `needle`."""
    return text[: text.index(needle)].count("\n") + 1


def assert_error(
    exc: pytest.ExceptionInfo, *, tree: str | None, node: str | None, line: int | None, message: str
) -> None:
    text = str(exc.value)
    if tree is not None:
        assert f"tree {tree!r}" in text, text
    if node is not None:
        assert node in text, text
    if line is not None:
        assert f"line {line}" in text, text
    assert re.search(message, text), text


# ---------------------------------------------------------------- loading


def test_v3_obstacle_shaped_file_loads_and_runs():
    motion = PointMotion([0.5, 0.6, 0.1], speed=0.5)
    tree = load_tree_from_string(OBSTACLE_V3, blackboard=OBSTACLE_BB, motion=motion)
    assert tree.tree_id == "Avoid"
    root = tree.root
    assert isinstance(root, ReactiveFallback) and root.name == "avoid_root"
    kinds = [type(c) for c in root.children]
    assert kinds == [TcpNear, ReactiveSequence, ReactiveSequence, MoveTo]
    assert [type(c) for c in root.children[1].children] == [TcpBelow, MoveTo]
    assert root.children[2].children[0].source.line == line_of(OBSTACLE_V3, "<TcpAbove")
    seen = []
    t = 0.0
    while tree.tick(now=t) == Status.RUNNING and t < 10.0:
        if not seen or seen[-1] != tree.active_node:
            seen.append(tree.active_node)
        motion.step(0.01)
        t += 0.01
    assert tree.status == Status.SUCCESS
    assert seen == ["avoid_root/to_via_1", "avoid_root/2-cross/to_via_2", "avoid_root/3-descend/to_goal"]
    assert np.linalg.norm(motion.position - OBSTACLE_BB["goal"]) <= 0.01


def test_v3_generic_action_condition_form_and_tree_nodes_model():
    xml = """
    <root main_tree_to_execute="Main">
      <BehaviorTree ID="Main">
        <SequenceStar name="steps">
          <Condition ID="TcpAbove" name="high" threshold="0.2"/>
          <Action ID="MoveTo" name="go" position="0;0;0.5" tolerance="0.01"/>
          <Decorator ID="RetryUntilSuccesful" num_attempts="2">
            <Action ID="AlwaysSuccess"/>
          </Decorator>
        </SequenceStar>
      </BehaviorTree>
      <TreeNodesModel>
        <Action ID="MoveTo"><input_port name="position"/></Action>
        <Condition ID="SomethingUnregistered"/>
      </TreeNodesModel>
    </root>"""
    tree = load_tree_from_string(xml)
    steps = tree.root
    assert isinstance(steps, SequenceWithMemory) and steps.reset_on_halt  # v3 SequenceStar
    assert [c.name for c in steps.children] == ["high", "go", "RetryUntilSuccesful"]
    assert steps.children[2].children[0].name == "AlwaysSuccess"  # name defaults to the type
    np.testing.assert_allclose(steps.children[1].get_input("position"), [0, 0, 0.5])


def test_a_tree_nodes_model_port_of_an_unknown_type_is_refused():
    xml = """<root BTCPP_format="4">
      <BehaviorTree ID="Main"><MoveTo position="0;0;0.5" tolerance="0.01"/></BehaviorTree>
      <TreeNodesModel>
        <Action ID="MoveTo"><input_port name="position" type="{type}"/></Action>
        <Action ID="NotOurs"><input_port name="pose" type="geometry_msgs::Pose"/></Action>
      </TreeNodesModel>
    </root>"""
    for accepted in ("std::vector<double>", "Eigen::Vector3d", "", "BT::AnyTypeAllowed"):
        load_tree_from_string(xml.format(type=escape(accepted)))  # an unregistered node's types are its own
    with pytest.raises(BtmgError, match=r"line 4: <TreeNodesModel> node 'MoveTo', port 'position': unknown type "):
        load_tree_from_string(xml.format(type="geometry_msgs::Point"))
    with pytest.raises(BtmgError, match=r"type 'double' does not match the node's declaration"):
        load_tree_from_string(xml.format(type="double"))


def test_v4_file_without_main_tree_uses_first_and_v4_names():
    xml = """<root BTCPP_format="4">
      <BehaviorTree ID="First">
        <Parallel success_count="1" failure_count="-1">
          <SequenceWithMemory><AlwaysSuccess/></SequenceWithMemory>
          <RetryUntilSuccessful num_attempts="3"><AlwaysFailure/></RetryUntilSuccessful>
        </Parallel>
      </BehaviorTree>
      <BehaviorTree ID="Second"><AlwaysFailure/></BehaviorTree>
    </root>"""
    tree = load_tree_from_string(xml)
    assert tree.tree_id == "First" and isinstance(tree.root, Parallel)
    assert not tree.root.children[0].reset_on_halt  # v4 SequenceWithMemory keeps its index
    assert tree.tick(now=0.0) == Status.SUCCESS
    second = parse_document(xml).build("Second")
    assert second.tick(now=0.0) == Status.FAILURE


def test_v3_parallel_threshold_names():
    xml = """<root><BehaviorTree ID="T">
      <Parallel success_threshold="1" failure_threshold="2">
        <AlwaysSuccess/><AlwaysFailure/>
      </Parallel></BehaviorTree></root>"""
    tree = load_tree_from_string(xml)
    assert tree.root.get_input("success_count") == 1
    assert tree.root.get_input("failure_count") == 2
    v4 = xml.replace("<root>", '<root BTCPP_format="4">')
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(v4)
    assert_error(exc, tree="T", node="<Parallel name='Parallel'>", line=2, message="unknown port 'success_threshold'")


def test_v4_subtree_remapping_literals_and_autoremap():
    xml = """<root BTCPP_format="4" main_tree_to_execute="Main">
      <BehaviorTree ID="Main">
        <Sequence>
          <SubTree ID="Reach" name="first" target="{via}" tol="0.02"/>
          <SubTree ID="Report" _autoremap="true"/>
        </Sequence>
      </BehaviorTree>
      <BehaviorTree ID="Reach">
        <MoveTo name="reach" position="{target}" tolerance="{tol}"/>
      </BehaviorTree>
      <BehaviorTree ID="Report">
        <GetTcpPosition position="{where}"/>
      </BehaviorTree>
    </root>"""
    motion = PointMotion([0, 0, 0], speed=10.0)
    tree = load_tree_from_string(xml, blackboard={"via": "0.1;0;0"}, motion=motion)
    first = tree.root.children[0]
    assert isinstance(first, SubTree) and first.name == "first" and first.subtree_id == "Reach"
    assert tree.tick(now=0.0) == Status.RUNNING
    assert tree.active_node == "Sequence/first/reach"
    motion.step(0.1)
    assert tree.tick(now=0.1) == Status.SUCCESS
    np.testing.assert_allclose(motion.targets[0][0], [0.1, 0, 0])
    np.testing.assert_allclose(tree.blackboard.get("where"), [0.1, 0, 0])  # autoremapped out
    assert "tol" not in tree.blackboard and "target" not in tree.blackboard


def test_v3_subtree_plain_keys_shared_blackboard_and_subtreeplus():
    xml = """<root main_tree_to_execute="Main">
      <BehaviorTree ID="Main">
        <Sequence>
          <SubTree ID="Reach" target="via"/>
          <SubTree ID="Write" __shared_blackboard="true"/>
          <SubTreePlus ID="Reach" target="{via}" __autoremap="1"/>
        </Sequence>
      </BehaviorTree>
      <BehaviorTree ID="Reach"><MoveTo position="{target}"/></BehaviorTree>
      <BehaviorTree ID="Write"><GetTcpPosition/></BehaviorTree>
    </root>"""
    motion = PointMotion([0.2, 0, 0])
    tree = load_tree_from_string(xml, blackboard={"via": [0.2, 0, 0]}, motion=motion)
    assert tree.tick(now=0.0) == Status.SUCCESS
    np.testing.assert_allclose(tree.blackboard.get("tcp_position"), [0.2, 0, 0])  # shared
    assert len(motion.targets) == 2


def test_custom_node_types_register_per_registry():
    class SetGoal(ActionNode):
        PORTS = (input_port("x", PortType.FLOAT, unit="m"),)

        def update(self) -> Status:
            self.blackboard.set("goal_x", self.get_input("x"))
            return Status.SUCCESS

    reg = default_registry()
    reg.register(SetGoal)
    xml = '<root><BehaviorTree ID="T"><Action ID="SetGoal" x="0.3"/></BehaviorTree></root>'
    tree = load_tree_from_string(xml, registry=reg)
    assert tree.tick(now=0.0) == Status.SUCCESS and tree.blackboard.get("goal_x") == 0.3
    assert "SetGoal" not in default_registry()  # registries are independent
    with pytest.raises(BtmgError, match="already registered"):
        reg.register(SetGoal)
    with pytest.raises(BtmgError, match="reserved"):
        reg.register(SetGoal, "SubTree")


def test_load_tree_from_file_and_two_trees_from_one_document(tmp_path: Path):
    path = tmp_path / "obstacle.xml"
    path.write_text(OBSTACLE_V3)
    a = load_tree(path, blackboard=OBSTACLE_BB)
    b = load_tree(str(path), blackboard=dict(OBSTACLE_BB, threshold_1=0.2))
    assert a.blackboard.get("threshold_1") == 0.3 and b.blackboard.get("threshold_1") == 0.2
    assert a.root is not b.root
    assert a.root.children[0].source.file == str(path)


def test_python_node_built_by_tag():
    node = default_registry().create("TcpAbove", name="z_up", ports={"threshold": "0.3"})
    assert isinstance(node, TcpAbove) and node.get_input("threshold") == 0.3
    with pytest.raises(BtmgError, match="unknown node type 'Nope'"):
        default_registry().create("Nope")


# ---------------------------------------------------------------- the paper's node types

# The tags and ports of the paper's own obstacle tree (BehaviorTree.CPP v3,
# behavior-tree-policy-learning res/BTs/bt_obstacle.xml): a ReactiveFallback
# over an end-effector goal check, two ReactiveSequences of a threshold condition and a
# SetMGGoal, and a last SetMGGoal. Written here with our own names and values; the node
# types are minimal stand-ins, registered for this test only, and the end-effector position
# comes in on the blackboard as the paper's policy writes it.
PAPER_SHAPED_V3 = """\
<root main_tree_to_execute = "ObstacleTree">
  <BehaviorTree ID="ObstacleTree">
    <ReactiveFallback name="avoid">
      <EEPositionDistance name="arrived" threshold="0.02"
          target_x="0.55" target_y="-0.3" target_z="0.12"
          ee_x="{ee_x}" ee_y="{ee_y}" ee_z="{ee_z}"/>
      <ReactiveSequence name="descend">
        <EEYThreshold name="past_obstacle" threshold="{y_threshold}" ee_y="{ee_y}" above="false"/>
        <SetMGGoal name="goal_to_target"
            mp_param_x="{mp_3_x}" mp_param_y="{mp_3_y}" mp_param_z="{mp_3_z}"
            mg_trans_x="{mg_trans_x}" mg_trans_y="{mg_trans_y}" mg_trans_z="{mg_trans_z}"/>
      </ReactiveSequence>
      <ReactiveSequence name="cross">
        <EEZThreshold name="high_enough" threshold="{z_threshold}" ee_z="{ee_z}" above="true"/>
        <SetMGGoal name="goal_to_via_2"
            mp_param_x="{mp_2_x}" mp_param_y="{mp_2_y}" mp_param_z="{mp_2_z}"
            mg_trans_x="{mg_trans_x}" mg_trans_y="{mg_trans_y}" mg_trans_z="{mg_trans_z}"/>
      </ReactiveSequence>
      <SetMGGoal name="goal_to_via_1"
          mp_param_x="{mp_1_x}" mp_param_y="{mp_1_y}" mp_param_z="{mp_1_z}"
          mg_trans_x="{mg_trans_x}" mg_trans_y="{mg_trans_y}" mg_trans_z="{mg_trans_z}"/>
    </ReactiveFallback>
  </BehaviorTree>
</root>
"""


class EEPositionDistance(ConditionNode):
    """SUCCESS when |ee - target| <= threshold (m, world)."""

    PORTS = (
        input_port("threshold", PortType.FLOAT, unit="m"),
        *(input_port(f"target_{a}", PortType.FLOAT, unit="m") for a in "xyz"),
        *(input_port(f"ee_{a}", PortType.FLOAT, unit="m") for a in "xyz"),
    )

    def check(self) -> bool:
        ee = np.array([self.get_input(f"ee_{a}") for a in "xyz"])
        target = np.array([self.get_input(f"target_{a}") for a in "xyz"])
        return float(np.linalg.norm(ee - target)) <= self.get_input("threshold")


def _axis_threshold(axis: str) -> type[ConditionNode]:
    class AxisThreshold(ConditionNode):
        PORTS = (
            input_port("threshold", PortType.FLOAT, unit="m"),
            input_port(f"ee_{axis}", PortType.FLOAT, unit="m"),
            input_port("above", PortType.BOOL, default=True),
        )

        def check(self) -> bool:
            value, threshold = self.get_input(f"ee_{axis}"), self.get_input("threshold")
            return value > threshold if self.get_input("above") else value < threshold

    AxisThreshold.__name__ = AxisThreshold.__qualname__ = f"EE{axis.upper()}Threshold"
    return AxisThreshold


class SetMGGoal(ActionNode):
    """Sets the motion generator's goal, mg_trans + mp_param (m), on the blackboard entry
    `mg_goal`, and stays RUNNING while the reactive tree keeps choosing it."""

    PORTS = tuple(input_port(f"{p}_{a}", PortType.FLOAT, unit="m") for p in ("mp_param", "mg_trans") for a in "xyz")

    def __init__(self, name=None, **kwargs) -> None:
        super().__init__(name, **kwargs)
        self.halts = 0

    def update(self) -> Status:
        goal = [self.get_input(f"mg_trans_{a}") + self.get_input(f"mp_param_{a}") for a in "xyz"]
        self.blackboard.set("mg_goal", np.array(goal))
        return Status.RUNNING

    def on_halt(self) -> None:
        self.halts += 1


def test_paper_obstacle_tree_v3_with_its_own_node_types():
    reg = default_registry()
    for cls in (EEPositionDistance, _axis_threshold("y"), _axis_threshold("z"), SetMGGoal):
        reg.register(cls)
    assert {"EEPositionDistance", "EEYThreshold", "EEZThreshold", "SetMGGoal"} <= set(reg.tags())
    # Task frame at the target; via 1 up and back, via 2 over the obstacle, then the target.
    trans = {"mg_trans_x": 0.55, "mg_trans_y": -0.3, "mg_trans_z": 0.12}
    params = {
        "mp_1_x": 0.0,
        "mp_1_y": 0.45,
        "mp_1_z": 0.25,
        "mp_2_x": 0.0,
        "mp_2_y": 0.15,
        "mp_2_z": 0.22,
        "mp_3_x": 0.0,
        "mp_3_y": 0.0,
        "mp_3_z": 0.0,
    }
    board = {**trans, **params, "y_threshold": -0.1, "z_threshold": 0.3}
    tree = load_tree_from_string(PAPER_SHAPED_V3, registry=reg, blackboard=board)
    assert tree.tree_id == "ObstacleTree"
    root = tree.root
    assert isinstance(root, ReactiveFallback)
    assert [type(c).__name__ for c in root.children] == [
        "EEPositionDistance",
        "ReactiveSequence",
        "ReactiveSequence",
        "SetMGGoal",
    ]
    assert [type(c).__name__ for c in root.children[1].children] == ["EEYThreshold", "SetMGGoal"]
    assert [type(c).__name__ for c in root.children[2].children] == ["EEZThreshold", "SetMGGoal"]
    assert root.children[1].children[0].get_input("above") is False
    via_1, via_2, target = (tree.find(n) for n in ("goal_to_via_1", "goal_to_via_2", "goal_to_target"))

    def tick(t: float, ee) -> Status:
        for axis, value in zip("xyz", ee):
            tree.blackboard.set(f"ee_{axis}", value)
        return tree.tick(now=t)

    def goal(i: int) -> list[float]:
        return [trans[f"mg_trans_{a}"] + params[f"mp_{i}_{a}"] for a in "xyz"]

    # Start: low and on the far side of both thresholds -> the last SetMGGoal (via 1).
    assert tick(0.0, (0.55, 0.3, 0.12)) == Status.RUNNING
    assert tree.active_node == "avoid/goal_to_via_1"
    np.testing.assert_allclose(tree.blackboard.get("mg_goal"), goal(1))
    # Above z_threshold -> the "cross" branch takes over and via 1 is halted.
    assert tick(0.1, (0.55, 0.2, 0.32)) == Status.RUNNING
    assert tree.active_node == "avoid/cross/goal_to_via_2" and via_1.halts == 1
    np.testing.assert_allclose(tree.blackboard.get("mg_goal"), goal(2))
    # Past y_threshold (below it, above="false") -> "descend", checked before "cross".
    assert tick(0.2, (0.55, -0.15, 0.32)) == Status.RUNNING
    assert tree.active_node == "avoid/descend/goal_to_target" and via_2.halts == 1
    np.testing.assert_allclose(tree.blackboard.get("mg_goal"), goal(3))
    # Coming down below z_threshold does not switch back: the y condition still holds.
    assert tick(0.3, (0.55, -0.25, 0.2)) == Status.RUNNING
    assert tree.active_node == "avoid/descend/goal_to_target"
    # Back beyond y_threshold but low again: the fallback's last child once more.
    assert tick(0.4, (0.55, -0.05, 0.2)) == Status.RUNNING
    assert tree.active_node == "avoid/goal_to_via_1" and target.halts == 1
    # Within 0.02 m of the target: the goal check succeeds and so does the tree.
    tick(0.5, (0.55, -0.2, 0.2))
    assert tick(0.6, (0.55, -0.29, 0.125)) == Status.SUCCESS
    assert tree.active_node is None and target.halts == 2
    # The same file without the extra node types is refused, naming the tag and its line.
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(PAPER_SHAPED_V3, blackboard=board)
    assert_error(
        exc,
        tree="ObstacleTree",
        node="EEPositionDistance",
        line=line_of(PAPER_SHAPED_V3, "<EEPositionDistance"),
        message="unknown node",
    )


# ---------------------------------------------------------------- errors: tree, node, line


def test_malformed_xml_names_line_and_enclosing_node():
    xml = """<root main_tree_to_execute="T">
  <BehaviorTree ID="T">
    <Sequence name="seq">
      <AlwaysSuccess/>
    </Sequenze>
  </BehaviorTree>
</root>"""
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(xml)
    assert_error(
        exc, tree="T", node="<Sequence name='seq'>", line=5, message=r"malformed XML at line 5.*mismatched tag"
    )


def test_unknown_node_tag():
    xml = OBSTACLE_V3.replace('<TcpAbove   name="above_threshold_1"', '<TcpHigher name="h"')
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(xml)
    assert_error(
        exc,
        tree="Avoid",
        node="<TcpHigher name='h'>",
        line=line_of(xml, "<TcpHigher"),
        message="unknown node type 'TcpHigher'",
    )


def test_missing_required_port():
    xml = OBSTACLE_V3.replace('threshold="{threshold_1}"', "")
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(xml)
    assert_error(
        exc,
        tree="Avoid",
        node="<TcpAbove name='above_threshold_1'>",
        line=line_of(xml, "<TcpAbove"),
        message="missing required port 'threshold'",
    )


def test_unknown_extra_port():
    xml = OBSTACLE_V3.replace('distance="0.01"', 'distance="0.01" radius="2"')
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(xml)
    assert_error(
        exc,
        tree="Avoid",
        node="<TcpNear name='goal_reached'>",
        line=line_of(xml, "<TcpNear"),
        message=r"unknown port 'radius' \(ports of TcpNear: point, distance\)",
    )


def test_unparsable_literal():
    xml = OBSTACLE_V3.replace('distance="0.01"', 'distance="close"')
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(xml)
    assert_error(
        exc,
        tree="Avoid",
        node="<TcpNear name='goal_reached'>",
        line=line_of(xml, "<TcpNear"),
        message=r"port 'distance': expected a float \(m\), got 'close'",
    )


def test_key_never_set_at_tick_time():
    tree = load_tree_from_string(
        OBSTACLE_V3,
        motion=PointMotion([0.5, 0.6, 0.1]),
        blackboard={k: v for k, v in OBSTACLE_BB.items() if k != "threshold_2"},
    )
    with pytest.raises(BtmgError) as exc:
        tree.tick(now=0.0)
    assert_error(
        exc,
        tree="Avoid",
        node="<TcpBelow name='past_threshold_2'>",
        line=line_of(OBSTACLE_V3, "<TcpBelow"),
        message=r"port 'threshold' = '\{threshold_2\}': blackboard key 'threshold_2' "
        "was never set",
    )


def test_key_never_set_inside_subtree_names_the_subtree():
    xml = """<root BTCPP_format="4">
      <BehaviorTree ID="Main"><SubTree ID="Inner"/></BehaviorTree>
      <BehaviorTree ID="Inner">
        <TcpAbove name="check" threshold="{t}"/>
      </BehaviorTree>
    </root>"""
    tree = load_tree_from_string(xml, blackboard={"t": 0.1}, motion=PointMotion([0, 0, 0]))
    with pytest.raises(BtmgError) as exc:
        tree.tick(now=0.0)  # 't' is the parent's: not remapped, so unseen
    assert_error(exc, tree="Inner", node="<TcpAbove name='check'>", line=4, message="blackboard key 't'")


def test_unknown_subtree_id():
    xml = """<root main_tree_to_execute="Main">
      <BehaviorTree ID="Main">
        <Sequence>
          <SubTree ID="Missing" name="call"/>
        </Sequence>
      </BehaviorTree>
    </root>"""
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(xml)
    assert_error(
        exc, tree="Main", node="<SubTree name='call'>", line=4, message=r"unknown SubTree ID 'Missing' \(trees: Main\)"
    )


def test_recursive_subtree():
    xml = """<root BTCPP_format="4">
      <BehaviorTree ID="A"><SubTree ID="B"/></BehaviorTree>
      <BehaviorTree ID="B"><Sequence><SubTree ID="A"/></Sequence></BehaviorTree>
    </root>"""
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(xml)
    assert_error(exc, tree="B", node="<SubTree name='A'>", line=3, message=r"includes itself \(A -> B -> A\)")


@pytest.mark.parametrize(
    ("body", "node", "message"),
    [
        ("<Sequence name='s'/>", "<Sequence name='s'>", "at least one child"),
        (
            "<Inverter name='i'><AlwaysSuccess/><AlwaysFailure/></Inverter>",
            "<Inverter name='i'>",
            "exactly one child, got 2",
        ),
        ("<AlwaysSuccess name='a'><AlwaysFailure/></AlwaysSuccess>", "<AlwaysSuccess name='a'>", "takes no children"),
        ("<Action name='x'/>", "<Action name='x'>", "needs ID"),
        (
            "<Action ID='Sequence' name='x'><AlwaysSuccess/></Action>",
            "<Sequence name='x'>",
            "is a Control node, not a <Action>",
        ),
        (
            "<Repeat num_cycles='2' _skipIf='x'><AlwaysSuccess/></Repeat>",
            "<Repeat name='Repeat'>",
            "unsupported attribute '_skipIf'",
        ),
        (
            "<SequenceWithMemory><AlwaysSuccess/></SequenceWithMemory>",
            "<SequenceWithMemory name='SequenceWithMemory'>",
            "not a BehaviorTree.CPP v3 node .BehaviorTree.CPP v3 calls it SequenceStar",
        ),
        (
            "<Timeout msec='1.5'><AlwaysSuccess/></Timeout>",
            "<Timeout name='Timeout'>",
            "port 'msec': expected an integer",
        ),
    ],
)
def test_structure_errors(body, node, message):
    xml = f'<root main_tree_to_execute="T">\n<BehaviorTree ID="T">\n{body}\n</BehaviorTree></root>'
    with pytest.raises(BtmgError) as exc:
        load_tree_from_string(xml)
    assert_error(exc, tree="T", node=node, line=3, message=message)


@pytest.mark.parametrize(
    ("xml", "message"),
    [
        ("<tree/>", "expected <root> as the document element"),
        (
            '<root BTCPP_format="5"><BehaviorTree ID="T"><AlwaysSuccess/></BehaviorTree></root>',
            r'BTCPP_format: expected "3" or "4"',
        ),
        (
            '<root main_tree_to_execute="X"><BehaviorTree ID="T"><AlwaysSuccess/></BehaviorTree></root>',
            r"main_tree_to_execute='X' is not a tree of this file \(trees: T\)",
        ),
        (
            '<root><BehaviorTree ID="A"><AlwaysSuccess/></BehaviorTree>'
            '<BehaviorTree ID="B"><AlwaysSuccess/></BehaviorTree></root>',
            "main_tree_to_execute is required in a v3 file with several trees",
        ),
        (
            '<root><BehaviorTree ID="A"><AlwaysSuccess/></BehaviorTree>'
            '<BehaviorTree ID="A"><AlwaysSuccess/></BehaviorTree></root>',
            "defined twice",
        ),
        ('<root><BehaviorTree ID="A"></BehaviorTree></root>', "exactly one root node, got 0"),
        ("<root/>", "no <BehaviorTree>"),
        ('<root><include path="x.xml"/></root>', "<include> is not supported"),
        ('<!DOCTYPE root [<!ENTITY x "y">]><root/>', "DOCTYPE or entity"),
        ("", "malformed XML"),
    ],
)
def test_document_errors(xml, message):
    with pytest.raises(BtmgError, match=message):
        load_tree_from_string(xml)


def test_missing_file_and_wrong_tree_id(tmp_path: Path):
    with pytest.raises(BtmgError, match="cannot read tree file"):
        load_tree(tmp_path / "nope.xml")
    with pytest.raises(BtmgError, match=r"tree_id: no <BehaviorTree ID='Other'> \(trees: Avoid\)"):
        load_tree_from_string(OBSTACLE_V3, tree_id="Other")


def test_loaded_tree_is_a_behavior_tree_with_its_own_blackboard():
    tree = load_tree_from_string(OBSTACLE_V3, blackboard=OBSTACLE_BB)
    assert isinstance(tree, BehaviorTree)
    tree.blackboard.set("threshold_1", 0.25)
    assert OBSTACLE_BB["threshold_1"] == 0.3  # the mapping was copied in


def test_the_work_of_a_tree_file_is_bounded():
    """Deep nesting, many elements, and SubTrees that double at every level (2^30 nodes
    without a cycle) are refused by name before the work grows, never by a RecursionError."""
    from btmg_oc.limits import MAX_TREE_DEPTH, MAX_TREE_NODES, MAX_XML_DEPTH, MAX_XML_ELEMENTS

    deep = '<root BTCPP_format="4"><BehaviorTree ID="T">' + "<Inverter>" * 601 + "<AlwaysSuccess/>"
    deep += "</Inverter>" * 601 + "</BehaviorTree></root>"
    with pytest.raises(BtmgError, match=f"nested more than {MAX_XML_DEPTH} deep"):
        load_tree_from_string(deep)
    wide = '<root BTCPP_format="4"><BehaviorTree ID="T"><Sequence>' + "<AlwaysSuccess/>" * (MAX_XML_ELEMENTS + 1)
    wide += "</Sequence></BehaviorTree></root>"
    with pytest.raises(BtmgError, match="MAX_XML_ELEMENTS"):
        load_tree_from_string(wide)
    levels = 31
    trees = [
        f'<BehaviorTree ID="L{i}"><Sequence><SubTree ID="L{i + 1}"/><SubTree ID="L{i + 1}"/></Sequence></BehaviorTree>'
        for i in range(levels)
    ]
    trees.append(f'<BehaviorTree ID="L{levels}"><AlwaysSuccess/></BehaviorTree>')
    doubling = '<root BTCPP_format="4" main_tree_to_execute="L0">' + "".join(trees) + "</root>"
    with pytest.raises(BtmgError, match=f"more than {MAX_TREE_NODES} nodes"):
        load_tree_from_string(doubling)
    # SubTrees each within the file's depth but nested past MAX_TREE_DEPTH together.
    chain = [
        f'<BehaviorTree ID="C{i}">'
        + "<Inverter>" * 100
        + f'<SubTree ID="C{i + 1}"/>'
        + "</Inverter>" * 100
        + "</BehaviorTree>"
        for i in range(3)
    ]
    chain.append('<BehaviorTree ID="C3"><AlwaysSuccess/></BehaviorTree>')
    nested = '<root BTCPP_format="4" main_tree_to_execute="C0">' + "".join(chain) + "</root>"
    with pytest.raises(BtmgError, match=f"nested more than {MAX_TREE_DEPTH} deep with the SubTrees expanded"):
        load_tree_from_string(nested)
    # A tree just inside the bounds still loads and ticks.
    ok = '<root BTCPP_format="4"><BehaviorTree ID="T">' + "<Inverter>" * 100 + "<AlwaysFailure/>"
    ok += "</Inverter>" * 100 + "</BehaviorTree></root>"
    assert load_tree_from_string(ok).tick(now=0.0) == Status.FAILURE


def test_an_error_in_xml_text_names_the_file_it_came_from():
    from btmg_oc.bt import load_tree

    deep = "<AlwaysSuccess/>"
    for _ in range(200):
        deep = f"<Inverter>{deep}</Inverter>"
    text = f'<root BTCPP_format="4" main_tree_to_execute="M"><BehaviorTree ID="M">{deep}</BehaviorTree></root>'
    with pytest.raises(BtmgError, match=r"^tasks/mine/tree\.xml: line 1: elements nested more than"):
        load_tree(text, filename="tasks/mine/tree.xml")
    with pytest.raises(BtmgError, match=r"^<string>: line 1"):
        load_tree(text)
