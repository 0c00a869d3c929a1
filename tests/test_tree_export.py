"""`write_tree` and `btmg-oc tree export`: BehaviorTree.CPP v4 XML with a `<TreeNodesModel>`
from the nodes' ports; read -> write -> read gives an equal tree; the shipped obstacle tree is
v4 and its v3 form (tests/fixtures) reads to the same tree; model type mismatches are named."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from btmg_oc.bt import (
    BehaviorTree,
    MoveTo,
    Sequence,
    TcpAbove,
    load_tree,
    parse_document,
    read_document,
    tree_structure,
    write_tree,
)
from btmg_oc.bt.xml_loader import parse_xml
from btmg_oc.cli import main
from btmg_oc.errors import BtmgError
from btmg_oc.tasks import get_task

ROOT = Path(__file__).resolve().parents[1]
V3_OBSTACLE = ROOT / "tests" / "fixtures" / "obstacle_tree_v3.xml"

MIXED = """<root BTCPP_format="4" main_tree_to_execute="Main">
  <BehaviorTree ID="Main">
    <Fallback name="top">
      <Timeout msec="1500">
        <SubTree ID="Reach" target="{goal}" speed="0.3" _autoremap="true"/>
      </Timeout>
      <Parallel success_count="1" failure_count="-1">
        <Inverter><TcpAbove axis="-y" threshold="0.25" origin="0.1;0.2;0.3"/></Inverter>
        <RetryUntilSuccessful num_attempts="3">
          <MoveTo position="0.4;0.0;0.3" rotation="0.1;-0.2;3.0" rotation_tolerance="0.05"/>
        </RetryUntilSuccessful>
        <SequenceWithMemory><AlwaysSuccess/><Sleep msec="20"/></SequenceWithMemory>
      </Parallel>
    </Fallback>
  </BehaviorTree>
  <BehaviorTree ID="Reach">
    <ReactiveSequence>
      <TcpNear point="{target}" distance="0.01"/>
      <MoveTo name="go" position="{target}" offset="0;0;0.05" timeout="2.5" hold="true"/>
    </ReactiveSequence>
  </BehaviorTree>
</root>"""


def _round_trip(tree: BehaviorTree) -> str:
    text = write_tree(tree)
    again = load_tree(text)
    assert tree_structure(again) == tree_structure(tree)
    assert write_tree(again) == text  # and writing is stable
    return text


@pytest.mark.parametrize("task_name", ["obstacle", "push"])
def test_shipped_trees_round_trip(task_name):
    task = get_task(task_name)
    tree = task.tree(task.reference_theta, task.nominal_variation)
    text = _round_trip(tree)
    assert text.count("<TreeNodesModel>") == 1 and 'BTCPP_format="4"' in text


def test_a_tree_with_subtrees_decorators_and_literals_round_trips():
    text = _round_trip(load_tree(MIXED))
    assert text.count("<BehaviorTree ID=") == 2 and '<SubTree ID="Reach"' in text
    assert 'rotation="0.1;-0.2;3.0"' in text  # the literal's own text is kept
    # built-in nodes are left out of the model, the motion nodes are in it
    model = text[text.index("<TreeNodesModel>") :]
    assert 'ID="MoveTo"' in model and 'ID="TcpNear"' in model and "Parallel" not in model


def test_a_tree_built_in_python_round_trips():
    tree = BehaviorTree(
        Sequence(
            "s",
            children=[
                TcpAbove(threshold=0.2, origin=np.array([0.1, 0.0, 0.0])),
                MoveTo("m", position=[0.5, 0.1, 0.2], rotation=np.eye(3), timeout=math.inf, tolerance=0.001),
            ],
        ),
        tree_id="Py",
    )
    text = _round_trip(tree)
    assert 'origin="0.1;0;0"' in text and 'position="0.5;0.1;0.2"' in text and 'rotation="0;0;0"' in text


def test_v3_obstacle_fixture_reads_as_the_shipped_v4_tree():
    v3, v4 = read_document(V3_OBSTACLE), read_document(ROOT / "problems" / "obstacle" / "tree.xml")
    assert (v3.format, v4.format) == (3, 4) and len(v4.models) == 1
    assert tree_structure(v3.build()) == tree_structure(v4.build())
    # the shipped file is what write_tree writes for it (model included)
    task = get_task("obstacle")
    written = write_tree(task.tree(task.reference_theta, task.nominal_variation))
    body = lambda t: t[t.index("<root") :]  # noqa: E731 - the header comment differs
    assert body(written) == body((ROOT / "problems" / "obstacle" / "tree.xml").read_text())


def test_inlined_tree_runs_the_same_episode():
    """θ written into the XML: the file alone (no blackboard) runs exactly the task's episode."""
    task = get_task("obstacle")
    theta, v = task.reference_theta, task.nominal_variation
    text = write_tree(task.tree(theta, v), inline=True)
    assert "{" not in text[text.index("<root") : text.index("<TreeNodesModel>")]
    runner = task.evaluator.runner(task.scene(v), task.sim_config)
    a = runner.run(task.tree(theta, v), duration=task.duration, seed=0)
    b = runner.run(load_tree(text), duration=task.duration, seed=0)
    assert a.success and b.success
    np.testing.assert_array_equal(a.trace.tcp_position, b.trace.tcp_position)


def test_model_ports_carry_types_defaults_and_units():
    text = write_tree(load_tree(MIXED))
    model = parse_xml(text).children[-1]
    assert model.tag == "TreeNodesModel"
    move = next(c for c in model.children if c.attrib["ID"] == "MoveTo")
    assert move.tag == "Action"
    ports = {p.attrib["name"]: p.attrib for p in move.children}
    assert ports["position"]["type"] == "std::vector<double>" and "default" not in ports["position"]
    assert ports["tolerance"] == {"name": "tolerance", "type": "double", "default": "0.005"}
    assert ports["hold"]["type"] == "bool" and ports["rotation"]["default"] == "keep"
    assert "arrival radius [m]" in text and "FAILURE when not arrived after this long (tree clock) [s]" in text
    assert next(c for c in model.children if c.attrib["ID"] == "TcpNear").tag == "Condition"


def _with_model(port_line: str, kind: str = "Condition") -> str:
    return f"""<root BTCPP_format="4">
  <BehaviorTree ID="T">
    <TcpNear point="0;0;0" distance="0.1"/>
  </BehaviorTree>
  <TreeNodesModel>
    <{kind} ID="TcpNear">
      {port_line}
    </{kind}>
  </TreeNodesModel>
</root>"""


@pytest.mark.parametrize(
    ("port_line", "kind", "message"),
    [
        (
            '<input_port name="distance" type="std::string"/>',
            "Condition",
            r"line 7: <TreeNodesModel> node 'TcpNear', port 'distance': type 'std::string' does not match the "
            r"node's declaration \(float, written 'double': a float \(m\)\)",
        ),
        (
            '<input_port name="point" type="bool"/>',
            "Condition",
            r"line 7: <TreeNodesModel> node 'TcpNear', port 'point': type 'bool' does not match",
        ),
        (
            '<output_port name="distance" type="double"/>',
            "Condition",
            r"line 7: .* port 'distance': declared as <output_port>, but the node reads it as an input port",
        ),
        ('<input_port name="radius" type="double"/>', "Condition", r"port 'radius': the node class TcpNear has no"),
        ('<input_port name="distance" type="double"/>', "Action", r"line 6: .* 'TcpNear' as a Action node"),
    ],
    ids=["type", "vector-as-bool", "direction", "unknown-port", "kind"],
)
def test_model_mismatch_names_node_port_and_line(port_line, kind, message):
    with pytest.raises(BtmgError, match=message):
        load_tree(_with_model(port_line, kind))


def test_model_with_matching_types_loads_and_unknown_types_are_refused():
    load_tree(_with_model('<input_port name="distance" type="float"/><input_port name="point" type="AnyTypeAllowed"/>'))
    with pytest.raises(BtmgError, match=r"port 'point': unknown type 'geometry_msgs::Point' for a vector port"):
        load_tree(_with_model('<input_port name="point" type="geometry_msgs::Point"/>'))


def test_literal_of_the_wrong_type_names_node_port_and_line():
    xml = '<root BTCPP_format="4">\n<BehaviorTree ID="T">\n<TcpNear name="n" point="0;0" distance="0.1"/>\n'
    with pytest.raises(BtmgError, match=r"node <TcpNear name='n'>, line 3: port 'point': expected 3 floats"):
        load_tree(xml + "</BehaviorTree></root>")


def test_v3_only_forms_are_refused_in_v4():
    doc = parse_document(
        '<root main_tree_to_execute="T"><BehaviorTree ID="T"><SequenceStar><AlwaysSuccess/>'
        "</SequenceStar></BehaviorTree></root>"
    )
    with pytest.raises(BtmgError, match="SequenceStar .* has no BehaviorTree.CPP v4 form"):
        write_tree(doc.build())


def test_cli_tree_export(tmp_path, capsys):
    assert main(["tree", "export", "obstacle"]) == 0
    text = capsys.readouterr().out
    assert 'BTCPP_format="4"' in text and "<TreeNodesModel>" in text and 'position="{via_1}"' in text
    out = tmp_path / "obstacle.xml"
    assert main(["tree", "export", "obstacle", "--theta", "via_1_z=0.35", "--out", str(out)]) == 0
    assert f"written to {out}" in capsys.readouterr().out
    written = out.read_text()
    assert "via_1_z=0.35" in written and "{via_1}" not in written
    task = get_task("obstacle")
    via_1 = task.to_world(task.reference_theta[2], 0.35)
    node = load_tree(written).find("to_via_1")
    np.testing.assert_allclose(node.get_input("position"), via_1)
    assert main(["tree", "export", "obstacle", "--theta", "via_1_z=9"]) == 2
    assert "via_1_z" in capsys.readouterr().err
    assert main(["tree", "export", "obstacle", "--out", str(tmp_path / "new" / "x.xml")]) == 0
    assert (tmp_path / "new" / "x.xml").is_file()
    (tmp_path / "file").write_text("")
    assert main(["tree", "export", "obstacle", "--out", str(tmp_path / "file" / "x.xml")]) == 2
    assert "--out: expected a file path for the tree" in capsys.readouterr().err
