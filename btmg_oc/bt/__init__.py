"""Behavior trees of BTMGs: py_trees nodes with BehaviorTree.CPP semantics and XML.

Build a tree in Python or load BehaviorTree.CPP XML (v3, as the paper's code, or v4); bind θ_e
to the tree's own blackboard with a `ParameterSpace`; tick it with the simulated time:

    tree = load_tree(xml_text, motion=robot)
    space.bind(theta, tree.blackboard)
    while tree.tick(now=t) == Status.RUNNING: ...

Motion-skill nodes reach the robot only through `MotionInterface`. Trees in the
BehaviorTree.CPP style, whose nodes read the robot state from blackboard entries and write
motion goals to output ports, get a `RobotStateFeed` and a `MotionGoalSink`
(`blackboard_io`). `write_tree` writes any tree back as BehaviorTree.CPP v4 XML with a
`<TreeNodesModel>` (`xml_writer`, `nodes_model`).

Core and BehaviorTree.CPP compatibility. The core is what the tasks' trees are built from: the
motion-skill nodes (`motion_nodes`), Sequence, ReactiveSequence and ReactiveFallback
(`composites`), SubTree, and the bases ActionNode, ConditionNode, ControlNode and
DecoratorNode. Fallback is core too: it is Sequence with the roles of SUCCESS and FAILURE
swapped, on the same base class. The rest of BehaviorTree.CPP's standard node library
(SequenceWithMemory alias SequenceStar, Parallel, Inverter, ForceSuccess, ForceFailure,
Repeat, RetryUntilSuccessful, Timeout, AlwaysSuccess, AlwaysFailure, Sleep) is in
`cpp_compat`. `default_registry()` registers both, so XML written for BehaviorTree.CPP's
standard nodes loads.

Taken from py_trees: `Behaviour` (every node is one and runs through its `tick()` generator,
started by `tick_once()` at the root, with the initialise / update / terminate / stop life
cycle), `Status` (INVALID plays BehaviorTree.CPP's IDLE), `Composite` and `Decorator` as the
bases of control nodes and decorators, and `display.unicode_tree` for `BehaviorTree.ascii()`.

Not taken from py_trees:

- Sequence, Selector, Parallel: they resume, restart and halt children differently from
  BehaviorTree.CPP (see `composites`), and py_trees' Parallel fails on any child's failure
  where BehaviorTree.CPP's counts successes and failures.
- the Timeout decorator: it counts wall time (`time.monotonic()`). Timeout and Sleep here
  count the tree clock (the simulated time passed to `tick(now=t)`, which need not keep pace
  with real time), in BehaviorTree.CPP's `msec` port.
- Blackboard: py_trees keeps the entries in class attributes, one store for the whole
  process. Here each `BehaviorTree` owns its `Blackboard` (a SubTree gets a scoped one,
  remapped as in BehaviorTree.CPP), so trees side by side never share entries.
- ports and the BehaviorTree.CPP XML parser (py_trees 2.5 and later, marked experimental):
  the ports keep their data in that process-wide Blackboard and register every ports class
  in one module-level table, and the project supports py_trees from 2.2. The ports here read
  each `{key}` from the tree's own blackboard and parse BehaviorTree.CPP's literals ("x;y;z"
  vectors, rotations such as "down") to typed values when the tree is built.
"""

from py_trees.common import Status

from btmg_oc.bt.blackboard import Blackboard
from btmg_oc.bt.blackboard_io import JointStateSource, MotionGoalSink, RobotStateFeed, UserFrame
from btmg_oc.bt.composites import (
    ControlNode,
    Fallback,
    ReactiveFallback,
    ReactiveSequence,
    Sequence,
)
from btmg_oc.bt.cpp_compat import (
    AlwaysFailure,
    AlwaysSuccess,
    ForceFailure,
    ForceSuccess,
    Inverter,
    Parallel,
    Repeat,
    RetryUntilSuccessful,
    SequenceWithMemory,
    Sleep,
    Timeout,
)
from btmg_oc.bt.decorators import DecoratorNode
from btmg_oc.bt.motion_interface import MotionInterface
from btmg_oc.bt.motion_nodes import GetTcpPosition, MoveTo, TcpAbove, TcpBelow, TcpNear, TcpPast
from btmg_oc.bt.node import ActionNode, BtNode, ConditionNode, NodeKind, NodeSource
from btmg_oc.bt.parameters import Parameter, ParameterSpace
from btmg_oc.bt.ports import (
    REQUIRED,
    ROTATION_DOWN,
    BlackboardRef,
    LiteralValue,
    Port,
    PortDirection,
    PortType,
    input_port,
    output_port,
)
from btmg_oc.bt.registry import NodeRegistry, NodeSpec, default_registry
from btmg_oc.bt.subtree import SubTree
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.bt.xml_loader import (
    BtDocument,
    load_tree,
    load_tree_from_file,
    load_tree_from_string,
    parse_document,
    read_document,
)
from btmg_oc.bt.xml_writer import tree_structure, write_tree
from btmg_oc.rotations import rpy_to_matrix

__all__ = [
    "REQUIRED",
    "ROTATION_DOWN",
    "ActionNode",
    "AlwaysFailure",
    "AlwaysSuccess",
    "BehaviorTree",
    "Blackboard",
    "BlackboardRef",
    "BtDocument",
    "BtNode",
    "ConditionNode",
    "ControlNode",
    "DecoratorNode",
    "Fallback",
    "ForceFailure",
    "ForceSuccess",
    "GetTcpPosition",
    "Inverter",
    "JointStateSource",
    "LiteralValue",
    "MotionGoalSink",
    "MotionInterface",
    "MoveTo",
    "NodeKind",
    "NodeRegistry",
    "NodeSource",
    "NodeSpec",
    "Parallel",
    "Parameter",
    "ParameterSpace",
    "Port",
    "PortDirection",
    "PortType",
    "ReactiveFallback",
    "ReactiveSequence",
    "Repeat",
    "RetryUntilSuccessful",
    "RobotStateFeed",
    "UserFrame",
    "Sequence",
    "SequenceWithMemory",
    "Sleep",
    "Status",
    "SubTree",
    "TcpAbove",
    "TcpBelow",
    "TcpNear",
    "TcpPast",
    "Timeout",
    "default_registry",
    "input_port",
    "load_tree",
    "load_tree_from_file",
    "load_tree_from_string",
    "output_port",
    "parse_document",
    "read_document",
    "rpy_to_matrix",
    "tree_structure",
    "write_tree",
]
