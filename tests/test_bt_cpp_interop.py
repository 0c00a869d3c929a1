"""The shipped trees in real BehaviorTree.CPP (v4, through its Python bindings
`behaviortreepy`): each exported tree builds there, and on the same outcomes of its leaves it
ticks them in the same order as btmg-oc does, tick after tick.

The bindings register a node only as a function without ports, so the leaves' port attributes
are taken out of the XML for BT.CPP, and each leaf on both sides returns a scripted outcome.
What this checks is the tree's structure and the control nodes' semantics (ReactiveFallback,
ReactiveSequence, Sequence, ...) on the XML btmg-oc writes. A BT.CPP user declares the leaf
classes with their ports from the header `btmg-oc tree header` writes (`cpp_header`) and
defines their behaviour.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import behaviortreepy as btcpp
import numpy as np
import pytest

from btmg_oc.bt import ActionNode, ConditionNode, Status, default_registry, load_tree, write_tree
from btmg_oc.bt.node import NodeKind
from btmg_oc.tasks import get_task

TASKS = ("obstacle", "obstacle-ocp", "push")
N_TICKS = 4


def _exported(task_name: str) -> tuple[str, dict[str, NodeKind]]:
    """The task's tree as btmg-oc exports it, its leaves' port attributes taken out (the
    bindings cannot declare ports), and the kind of each leaf tag."""
    task = get_task(task_name)
    xml = write_tree(task.tree(task.reference_theta, task.nominal_variation))
    registry = default_registry()
    root = ET.fromstring(xml)
    kinds = {}
    for tree in root.iter("BehaviorTree"):
        for element in tree.iter():
            if element.tag in registry and registry.get(element.tag).cls.KIND in (NodeKind.ACTION, NodeKind.CONDITION):
                kinds[element.tag] = registry.get(element.tag).cls.KIND
                for key in [k for k in element.attrib if k != "name"]:
                    del element.attrib[key]
    for model in root.findall("TreeNodesModel"):
        root.remove(model)
    return ET.tostring(root, encoding="unicode"), kinds


def _cpp_order(xml: str, kinds: dict[str, NodeKind], outcome: dict[str, bool]) -> list[list[str]]:
    factory = btcpp.BehaviorTreeFactory()
    ticked: list[str] = []

    def leaf(node) -> btcpp.NodeStatus:
        ticked.append(node.name())
        return btcpp.NodeStatus.SUCCESS if outcome[node.name()] else btcpp.NodeStatus.FAILURE

    for tag, kind in kinds.items():
        register = factory.register_simple_condition if kind is NodeKind.CONDITION else factory.register_simple_action
        register(tag, leaf)
    tree = factory.create_tree_from_text(xml)
    out = []
    for _ in range(N_TICKS):
        ticked.clear()
        tree.tick_once()
        out.append(list(ticked))
    return out


def _our_order(xml: str, kinds: dict[str, NodeKind], outcome: dict[str, bool]) -> list[list[str]]:
    ticked: list[str] = []
    registry = default_registry()
    for tag, kind in kinds.items():
        if kind is NodeKind.CONDITION:

            def check(self) -> bool:
                ticked.append(self.name)
                return outcome[self.name]

            cls = type(tag, (ConditionNode,), {"PORTS": (), "check": check})
        else:

            def update(self) -> Status:
                ticked.append(self.name)
                return Status.SUCCESS if outcome[self.name] else Status.FAILURE

            cls = type(tag, (ActionNode,), {"PORTS": (), "update": update})
        registry.register(cls, replace=True)
    tree = load_tree(xml, registry=registry)
    out = []
    for k in range(N_TICKS):
        ticked.clear()
        tree.tick(now=0.02 * k)
        out.append(list(ticked))
    return out


@pytest.mark.parametrize("task_name", TASKS)
def test_a_shipped_tree_ticks_its_leaves_in_the_same_order_in_behaviortree_cpp(task_name):
    xml, kinds = _exported(task_name)
    names = [e.attrib["name"] for e in ET.fromstring(xml).iter() if e.tag in kinds]
    assert names and len(set(names)) == len(names)
    rng = np.random.default_rng(0)
    scripts = [dict.fromkeys(names, False), dict.fromkeys(names, True)]
    scripts += [dict(zip(names, map(bool, rng.integers(0, 2, len(names))))) for _ in range(30)]
    for outcome in scripts:
        ours = _our_order(xml, kinds, outcome)
        assert _cpp_order(xml, kinds, outcome) == ours, outcome
        assert any(ours)
