"""Port declarations and literal parsing; the per-tree, scoped Blackboard; the tree wrapper."""

from __future__ import annotations

import numpy as np
import pytest

from btmg_oc.bt import (
    ROTATION_DOWN,
    ActionNode,
    BehaviorTree,
    Blackboard,
    BlackboardRef,
    ConditionNode,
    LiteralValue,
    Parallel,
    PortType,
    Sequence,
    Status,
    SubTree,
    input_port,
    output_port,
    rpy_to_matrix,
)
from btmg_oc.bt.testing import ScriptedAction
from btmg_oc.errors import BtmgError


def port(kind: PortType, **kw: object):
    return input_port("p", kind, **kw)


# ---------------------------------------------------------------- literal parsing


@pytest.mark.parametrize(
    ("kind", "text", "value"),
    [
        (PortType.FLOAT, " 0.25 ", 0.25),
        (PortType.FLOAT, "-1e-3", -0.001),
        (PortType.FLOAT, 3, 3.0),
        (PortType.INT, "42", 42),
        (PortType.INT, 7, 7),
        (PortType.BOOL, "true", True),
        (PortType.BOOL, "FALSE", False),
        (PortType.BOOL, "1", True),
        (PortType.BOOL, False, False),
        (PortType.STR, "hello", "hello"),
    ],
)
def test_scalar_literals(kind, text, value):
    assert port(kind).parse(text) == value


@pytest.mark.parametrize("text", ["0.1;0.2;0.3", "0.1,0.2,0.3", " 0.1 ; 0.2 ; 0.3 "])
def test_vector_literals_semicolon_or_comma(text):
    parsed = port(PortType.VECTOR, size=3).parse(text)
    np.testing.assert_allclose(parsed, [0.1, 0.2, 0.3])
    assert not parsed.flags.writeable  # a literal cannot be changed by a node


@pytest.mark.parametrize(
    ("kind", "bad", "expected"),
    [
        (PortType.FLOAT, "abc", "expected a float"),
        (PortType.FLOAT, "nan", "NaN"),
        (PortType.FLOAT, True, "expected a float"),
        (PortType.INT, "1.5", "expected an integer"),
        (PortType.BOOL, "yes", "expected a boolean"),
        (PortType.STR, 3, "expected a string"),
        (PortType.VECTOR, "1;2", "3 floats as 'x;y;z'"),
        (PortType.VECTOR, "1;;2", "3 floats"),
        (PortType.VECTOR, "1;x;2", "3 floats"),
        (PortType.VECTOR, "1;nan;2", "finite"),
        (PortType.DIRECTION, "w", "unit vector"),
        (PortType.DIRECTION, "1;1;0", "unit vector"),
        (PortType.ROTATION, "up", "'keep', 'down'"),
        (PortType.ROTATION, "1;2", "'keep', 'down'"),
    ],
)
def test_bad_literals_name_expected_form(kind, bad, expected):
    with pytest.raises(BtmgError, match=expected):
        port(kind, size=3 if kind is PortType.VECTOR else None).parse(bad)


def test_direction_and_rotation_literals():
    d = port(PortType.DIRECTION)
    np.testing.assert_allclose(d.parse("-y"), [0, -1, 0])
    np.testing.assert_allclose(d.parse("0;0.6;0.8"), [0, 0.6, 0.8])
    r = port(PortType.ROTATION)
    assert r.parse("keep") is None
    np.testing.assert_allclose(r.parse("down") @ [0, 0, 1], [0, 0, -1])  # tcp z points down
    np.testing.assert_allclose(r.parse("down"), ROTATION_DOWN)
    np.testing.assert_allclose(r.parse("0;0;1.5707963267948966"), rpy_to_matrix(0, 0, np.pi / 2))
    np.testing.assert_allclose(rpy_to_matrix(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_references_and_output_ports():
    p = port(PortType.FLOAT)
    assert p.bind("{threshold_1}") == BlackboardRef("threshold_1")
    assert p.bind("{=}") == BlackboardRef("p")
    assert p.bind("{@root_key}") == BlackboardRef("@root_key")
    assert p.bind("0.5") == LiteralValue(0.5)
    with pytest.raises(BtmgError, match="blackboard reference"):
        p.bind("{}")
    out = output_port("out", PortType.FLOAT)
    with pytest.raises(BtmgError, match="output port must name a blackboard entry"):
        out.bind("0.5")


def test_port_declaration_checks():
    with pytest.raises(BtmgError, match="reserved"):
        input_port("name", PortType.STR)
    with pytest.raises(BtmgError, match="not starting with '_'"):
        input_port("_x", PortType.STR)
    with pytest.raises(BtmgError, match="PortType"):
        input_port("x", float)  # type: ignore[arg-type]


# ---------------------------------------------------------------- Blackboard


def test_blackboard_typed_get_set_and_missing_key():
    bb = Blackboard({"x": "0.5", "v": [1, 2, 3]})
    assert bb.get("x") == "0.5"
    assert bb.get("x", float) == 0.5
    np.testing.assert_allclose(bb.get("v", PortType.VECTOR, size=3), [1, 2, 3])
    bb.set("n", "3", int)
    assert bb["n"] == 3
    with pytest.raises(BtmgError, match=r"blackboard\['x'\]: expected an integer"):
        bb.get("x", int)
    with pytest.raises(BtmgError, match=r"blackboard\['n'\]: expected a float"):
        bb.set("n", "three", float)
    with pytest.raises(BtmgError, match="blackboard key 'missing' was never set"):
        bb.get("missing")
    assert "x" in bb and "missing" not in bb
    bb.unset("x")
    assert "x" not in bb


def test_two_trees_never_share_entries():
    a = BehaviorTree(ScriptedAction("a", "S"))
    b = BehaviorTree(ScriptedAction("b", "S"))
    a.blackboard.set("theta", 1.0)
    assert "theta" not in b.blackboard
    assert a.blackboard is not b.blackboard


def test_scoped_blackboard_remap_autoremap_and_root():
    root = Blackboard({"goal": 1.0, "speed": 2.0})
    child = Blackboard(parent=root, remap={"target": "goal"}, name="sub")
    assert child.get("target") == 1.0
    child.set("target", 5.0)  # writes through to the parent's key
    assert root.get("goal") == 5.0
    with pytest.raises(BtmgError, match="'speed' was never set"):
        child.get("speed")  # isolated: not remapped
    assert child.get("@speed") == 2.0  # '@' reaches the root
    auto = Blackboard(parent=root, autoremap=True, name="auto")
    auto.set_local("local", 3.0)
    assert auto.get("speed") == 2.0
    auto.set("new", 4.0)  # autoremap creates it in the parent, as BT.CPP v4
    assert root.get("new") == 4.0 and "local" not in root
    with pytest.raises(BtmgError, match="need a parent"):
        Blackboard(remap={"a": "b"})


# ---------------------------------------------------------------- nodes with ports


class Echo(ActionNode):
    """Copies `value` to `out`."""

    PORTS = (
        input_port("value", PortType.FLOAT, unit="m", default=0.1),
        output_port("out", PortType.FLOAT, unit="m", default="{echo}"),
    )

    def update(self) -> Status:
        self.set_output("out", self.get_input("value"))
        return Status.SUCCESS


class Positive(ConditionNode):
    PORTS = (input_port("x", PortType.FLOAT),)

    def check(self) -> bool:
        return float(self.get_input("x")) > 0  # type: ignore[arg-type]


def test_node_ports_defaults_references_and_outputs():
    tree = BehaviorTree(Sequence("seq", [Echo("e1"), Echo("e2", value="{v}", out="{copy}")]), {"v": 0.7})
    assert tree.tick(now=0.0) == Status.SUCCESS
    assert tree.blackboard.get("echo") == 0.1
    assert tree.blackboard.get("copy") == 0.7


def test_node_port_errors_name_node_and_port():
    with pytest.raises(BtmgError, match=r"node <Echo name='e'>: unknown port 'valu'"):
        Echo("e", valu="1")
    with pytest.raises(BtmgError, match=r"node <Positive name='p'>: missing required port 'x'"):
        Positive("p")
    with pytest.raises(BtmgError, match=r"<Positive name='p'>: port 'x': expected a float"):
        Positive("p", x="high")
    tree = BehaviorTree(Positive("p", x="{x}"), tree_id="Check")
    with pytest.raises(
        BtmgError,
        match=r"tree 'Check', node <Positive name='p'>: port 'x' "
        r"= '\{x\}': blackboard key 'x' was never set",
    ):
        tree.tick(now=0.0)
    tree.blackboard.set("x", "oops")
    with pytest.raises(BtmgError, match=r"port 'x' = '\{x\}': expected a float"):
        tree.tick(now=0.1)


def test_subtree_scope_in_python():
    inner = Sequence("inner", [Echo("e", value="{v}", out="{result}")])
    sub = SubTree(inner, tree_id="Inner", remap={"v": "0.3", "result": "{outer_result}"})
    tree = BehaviorTree(sub)
    assert tree.tick(now=0.0) == Status.SUCCESS
    assert tree.blackboard.get("outer_result") == 0.3  # literal parsed by the float port
    assert "result" not in tree.blackboard
    assert tree.active_node is None


# ---------------------------------------------------------------- BehaviorTree wrapper


def test_tree_clock_is_checked():
    tree = BehaviorTree(ScriptedAction("a", "R"))
    tree.tick(now=1.0)
    assert tree.now == 1.0
    tree.tick(now=1.0)  # the same time twice is fine
    with pytest.raises(BtmgError, match=r"now: expected a time >= the previous tick's 1 s"):
        tree.tick(now=0.5)
    with pytest.raises(BtmgError, match="finite"):
        tree.tick(now=float("nan"))


def test_error_during_tick_halts_the_tree():
    running = ScriptedAction("run", "R")
    tree = BehaviorTree(Parallel("par", [running, Positive("p", x="{x}")]))
    with pytest.raises(BtmgError, match="never set"):
        tree.tick(now=0.0)
    assert running.halts == 1 and tree.status == Status.INVALID


def test_node_belongs_to_one_tree_and_root_must_be_free():
    leaf = ScriptedAction("a", "S")
    BehaviorTree(leaf)
    with pytest.raises(BtmgError, match="already belongs to another BehaviorTree"):
        BehaviorTree(leaf)
    child = ScriptedAction("c", "S")
    Sequence("s", [child])
    with pytest.raises(BtmgError, match="already has a parent"):
        BehaviorTree(child)
    with pytest.raises(BtmgError, match="motion: expected an object with tcp_position"):
        BehaviorTree(ScriptedAction("d", "S"), motion=object())  # type: ignore[arg-type]


def test_active_node_is_the_deepest_running_leaf():
    shallow = ScriptedAction("shallow", "R")
    deep = ScriptedAction("deep", "R")
    tree = BehaviorTree(Parallel("par", [shallow, Sequence("seq", [deep])]))
    tree.tick(now=0.0)
    assert tree.active_node == "par/seq/deep"
    assert tree.active_leaf is deep
    assert tree.find("deep") is deep and tree.find("par/shallow") is shallow
    assert "deep" in tree.ascii()
