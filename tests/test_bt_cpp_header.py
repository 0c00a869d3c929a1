"""`cpp_header` and `btmg-oc tree header`: the C++ header for BehaviorTree.CPP v4 users.

The header is read back here (its classes, bases and `providedPorts()` entries, the C++ string
literals unescaped) and compared with the `<TreeNodesModel>` that `tree export` writes for the
same tree: every port of every node type with the same name, direction, type, default and
description, so the two outputs cannot drift apart. The header's C++ itself is not compiled here
(BehaviorTree.CPP is not installed where the tests run).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from py_trees.common import Status

from btmg_oc.bt import (
    ActionNode,
    BehaviorTree,
    ConditionNode,
    ControlNode,
    DecoratorNode,
    GetTcpPosition,
    MoveTo,
    NodeRegistry,
    PortType,
    Sequence,
    TcpAbove,
    TcpBelow,
    TcpNear,
    TcpPast,
    default_registry,
    input_port,
    load_tree,
    output_port,
    write_tree,
)
from btmg_oc.bt.cpp_header import cpp_header, cpp_string, registered_node_types, stateful
from btmg_oc.bt.plan_nodes import PlanMoveTo
from btmg_oc.bt.ports import ROTATION_DOWN, UNIT_TOLERANCE, Port
from btmg_oc.bt.xml_writer import model_node_types
from btmg_oc.cli import main
from btmg_oc.errors import BtmgError

TASKS = ("obstacle", "obstacle-ocp", "push")
KIND_OF_BASE = {
    "BT::ConditionNode": "Condition",
    "BT::SyncActionNode": "Action",
    "BT::StatefulActionNode": "Action",
    "BT::ControlNode": "Control",
    "BT::DecoratorNode": "Decorator",
}
_LITERAL = r'"(?:[^"\\]|\\.)*"'
_CLASS = re.compile(r"^class (\w+) : public (BT::\w+)\n\{\n(.*?)^\};$", re.M | re.S)
_PORT = re.compile(
    rf"^ +BT::(InputPort|OutputPort)<(.+?)>\(({_LITERAL})(?:, (std::string\()?({_LITERAL})\)?)?, ({_LITERAL})\),$",
    re.M,
)
_ESCAPE = re.compile(r'\\([0-7]{3}|[\\"n])')


def _unescape(literal: str) -> str:
    def one(match: re.Match) -> str:
        code = match.group(1)
        return {"\\": "\\", '"': '"', "n": "\n"}.get(code) or chr(int(code, 8))

    return _ESCAPE.sub(one, literal[1:-1])


def _header_model(text: str) -> dict[str, tuple]:
    """tag -> (kind, ports) of the header's classes; a port: (direction, name, type, default, description)."""
    out = {}
    for tag, base, body in _CLASS.findall(text):
        ports = []
        for function, type_name, name, wrapped, default, description in _PORT.findall(body):
            if type_name == "bool" and default:
                assert wrapped, f"{tag}.{_unescape(name)}: a bool default must be a std::string"
            direction = "input" if function == "InputPort" else "output"
            ports.append((direction, _unescape(name), type_name, _unescape(default) if default else None))
            ports[-1] += (_unescape(description),)
        assert body.count("Port<") == len(ports), f"{tag}: a port line the test does not read"
        out[tag] = (KIND_OF_BASE[base], tuple(ports))
    return out


def _xml_model(text: str) -> dict[str, tuple]:
    """tag -> (kind, ports) of a file's <TreeNodesModel>, as `_header_model`."""
    model = ET.fromstring(text).find("TreeNodesModel")
    out = {}
    for decl in model if model is not None else []:
        ports = tuple((e.tag.split("_")[0], e.get("name"), e.get("type"), e.get("default"), e.text or "") for e in decl)
        out[decl.get("ID")] = (decl.tag, ports)
    return out


def _registered(text: str) -> list[str]:
    return re.findall(r'^  factory\.registerNodeType<btmg::(\w+)>\("(\w+)"\);$', text, re.M)


@pytest.mark.parametrize("task_name", TASKS)
def test_the_header_declares_the_ports_the_exported_model_lists(task_name, tmp_path, capsys):
    header, xml = tmp_path / "nodes.hpp", tmp_path / "tree.xml"
    assert main(["tree", "header", task_name, "--out", str(header)]) == 0
    assert main(["tree", "export", task_name, "--out", str(xml)]) == 0
    assert f"written to {header}" in capsys.readouterr().out
    text = header.read_text()
    declared, listed = _header_model(text), _xml_model(xml.read_text())
    assert listed and declared == listed
    # each class is registered once, under its tag
    assert _registered(text) == [(tag, tag) for tag in listed]


def _every_node_type_tree() -> BehaviorTree:
    obstacles = "0.5;0;0.1;0.1;0.1;0.2;0;0;0"
    return BehaviorTree(
        Sequence(
            "all",
            children=[
                TcpAbove(threshold=0.2),
                TcpBelow(threshold=0.5, axis="-y"),
                TcpNear(point=[0.4, 0.0, 0.3], distance=0.01),
                TcpPast(point=[0.4, 0.0, 0.3], direction="x"),
                MoveTo(position=[0.5, 0.1, 0.2]),
                PlanMoveTo(goal=[0.5, 0.1, 0.2], obstacles=obstacles),
                GetTcpPosition(),
            ],
        )
    )


def test_the_header_of_every_node_type_matches_their_model(capsys):
    assert main(["tree", "header"]) == 0
    text = capsys.readouterr().out
    tags = list(registered_node_types(default_registry()))
    assert tags == ["GetTcpPosition", "MoveTo", "PlanMoveTo", "TcpAbove", "TcpBelow", "TcpNear", "TcpPast"]
    assert _header_model(text) == _xml_model(write_tree(_every_node_type_tree()))
    assert _registered(text) == [(tag, tag) for tag in tags]
    assert "// btmg-oc tree header (btmg-oc " in text and "every btmg-oc node type" in text


def test_bases_and_behaviour_methods_follow_the_node_semantics():
    text = cpp_header(model_node_types(_every_node_type_tree()))
    classes = {tag: (base, body) for tag, base, body in _CLASS.findall(text)}
    stateful_methods = ("BT::NodeStatus onStart() override;", "BT::NodeStatus onRunning() override;")
    for tag in ("MoveTo", "PlanMoveTo"):  # they keep state over an activation
        base, body = classes[tag]
        assert base == "BT::StatefulActionNode" and all(m in body for m in stateful_methods)
        assert "void onHalted() override;" in body and "tick()" not in body
    assert classes["GetTcpPosition"][0] == "BT::SyncActionNode"
    for tag in ("TcpAbove", "TcpBelow", "TcpNear", "TcpPast"):
        assert classes[tag][0] == "BT::ConditionNode" and "BT::NodeStatus tick() override;" in classes[tag][1]
    assert stateful(MoveTo) and not stateful(GetTcpPosition)
    # declared for the user to define: no body of a behaviour method anywhere
    assert not re.search(r"(tick|onStart|onRunning|onHalted)\(\) override\s*\{", text)
    # the output port's default is its blackboard entry, and a bool default is kept as text
    assert 'BT::OutputPort<std::vector<double>>("position", "{tcp_position}", ' in text
    assert 'BT::InputPort<bool>("hold", std::string("false"), ' in text
    assert 'BT::InputPort<double>("timeout", "inf", ' in text


def test_the_port_types_are_parsed_with_the_loaders_constants():
    text = cpp_header(registered_node_types(default_registry()))
    down = re.search(r"kRotationDown\{ (.*?) \};", text).group(1)
    assert [float(x) for x in down.split(", ")] == ROTATION_DOWN.ravel().tolist()
    assert float(re.search(r"kUnitTolerance = (.*?);", text).group(1)) == UNIT_TOLERANCE
    for kind in (PortType.DIRECTION, PortType.ROTATION):  # the loader's own messages
        assert cpp_string(f"expected {Port('p', kind).expected()}, got '") in text
    for name in ("Direction", "Rotation"):
        assert f"struct {name}\n{{" in text
        assert f"inline btmg::{name} convertFromString<btmg::{name}>(StringView str)" in text


class _Choose(ControlNode):
    """Ticks the child `index` names."""

    PORTS = (input_port("index", PortType.INT, default=0, description='which child ("0" first)'),)

    def _tick_children(self):
        status = yield from self._tick_child(self.children[int(self.get_input("index"))])
        return status


class _Twice(DecoratorNode):
    """Ticks its child twice."""

    def _tick_decorated(self):
        yield from self._tick_child()
        status = yield from self._tick_child()
        return status


class _Say(ActionNode):
    """Writes a word."""

    PORTS = (
        input_port("word", PortType.STR, default="a \\ b", description='quoted "x"\nnext\tline'),
        input_port("loud", PortType.BOOL, default=True),
        output_port("said", PortType.STR, default="{said}"),
    )

    def update(self) -> Status:
        self.set_output("said", self.get_input("word"))
        return Status.SUCCESS


class _Odd(ConditionNode):
    PORTS = (input_port("1st", PortType.FLOAT, default=math.pi),)

    def check(self) -> bool:
        return True


def _user_registry() -> NodeRegistry:
    registry = default_registry()
    registry.register(_Choose, "Choose")
    registry.register(_Twice, "Twice")
    registry.register(_Say, "Say")
    return registry


def test_a_users_node_types_of_every_kind_are_declared(tmp_path):
    registry = _user_registry()
    xml = """<root BTCPP_format="4" main_tree_to_execute="Main">
      <BehaviorTree ID="Main"><Choose index="1"><SubTree ID="Inner"/><Say word="hi"/></Choose></BehaviorTree>
      <BehaviorTree ID="Inner"><Twice><Say name="again" loud="false"/></Twice></BehaviorTree>
    </root>"""
    tree = load_tree(xml, registry=registry)
    types = model_node_types(tree, registry=registry)
    assert types == {"Choose": _Choose, "Say": _Say, "Twice": _Twice}  # the SubTree's too
    text = cpp_header(types)
    declared = _header_model(text)
    assert declared == _xml_model(write_tree(tree, registry=registry))
    assert {tag: kind for tag, (kind, _) in declared.items()} == {
        "Choose": "Control",
        "Say": "Action",
        "Twice": "Decorator",
    }
    # quotes, backslashes and new lines survive as C++ escapes
    assert declared["Say"][1][0] == ("input", "word", "std::string", "a \\ b", 'quoted "x"\nnext\tline')
    assert 'InputPort<std::string>("word", "a \\\\ b", "quoted \\"x\\"\\nnext\\011line")' in text
    assert set(registered_node_types(registry)) >= {"Choose", "Twice", "Say"}


@pytest.mark.parametrize(
    ("tag", "cls", "message"),
    [
        ("delete", _Say, "not usable as a C++ class name"),
        ("Direction", _Say, "not usable as a C++ class name"),
        ("Two__Words", _Say, "not usable as a C++ class name"),
        ("Größe", _Say, "not usable as a C++ class name"),
        ("Odd", _Odd, "port '1st': BehaviorTree.CPP refuses the name"),
    ],
)
def test_names_cpp_or_behaviortree_cpp_cannot_take_are_refused(tag, cls, message):
    with pytest.raises(BtmgError, match=re.escape(message)):
        cpp_header({tag: cls})


def test_bad_input_is_refused():
    with pytest.raises(BtmgError, match="node_types: expected a mapping"):
        cpp_header([MoveTo])  # type: ignore[arg-type]
    with pytest.raises(BtmgError, match="expected a btmg_oc.bt node class"):
        cpp_header({"MoveTo": np.ndarray})  # type: ignore[dict-item]
    with pytest.raises(BtmgError, match="registry: expected a NodeRegistry"):
        registered_node_types({})  # type: ignore[arg-type]
    with pytest.raises(BtmgError, match="tree: expected a BehaviorTree"):
        model_node_types("<root/>")  # type: ignore[arg-type]


def test_cli_tree_header_writes_the_file_and_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "new" / "btmg_nodes.hpp"  # a missing folder is made
    assert main(["tree", "header", "push", "--out", str(out)]) == 0
    assert "C++ header of the node types of task push's tree (1) written to" in capsys.readouterr().out
    assert [tag for tag, _ in _registered(out.read_text())] == ["MoveTo"]
    assert main(["tree", "header", "no-such-task"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("btmg-oc: error: task: ") and err.count("\n") == 1
    # --out is checked before the task is looked up
    (tmp_path / "file").write_text("")
    assert main(["tree", "header", "no-such-task", "--out", str(tmp_path / "file" / "x.hpp")]) == 2
    assert "--out: expected a file path for the header" in capsys.readouterr().err
    assert main(["tree", "header", "--out", str(tmp_path)]) == 2
    assert "it is a folder" in capsys.readouterr().err


def test_a_comment_is_put_at_the_top_line_by_line():
    text = cpp_header({"TcpNear": TcpNear}, comment=["one", "two\nthree"])
    assert text.startswith("// one\n// two\n// three\n//\n// What it declares:")
