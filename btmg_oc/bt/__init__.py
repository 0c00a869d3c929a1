"""Behavior trees of BTMGs: py_trees nodes with BehaviorTree.CPP semantics and XML.

Build a tree in Python or load BehaviorTree.CPP XML (v3, as the paper's code, or v4); bind θ_e
to the tree's own blackboard with a `ParameterSpace`; tick it with the simulated time:

    tree = load_tree(xml_text, motion=robot)
    space.bind(theta, tree.blackboard)
    while tree.tick(now=t) == Status.RUNNING: ...

Motion-skill nodes reach the robot only through `MotionInterface`.
"""

from py_trees.common import Status

from btmg_oc.bt.blackboard import Blackboard
from btmg_oc.bt.composites import (
    ControlNode,
    Fallback,
    Parallel,
    ReactiveFallback,
    ReactiveSequence,
    Sequence,
    SequenceWithMemory,
)
from btmg_oc.bt.decorators import (
    DecoratorNode,
    ForceFailure,
    ForceSuccess,
    Inverter,
    Repeat,
    RetryUntilSuccessful,
    Timeout,
)
from btmg_oc.bt.leaves import AlwaysFailure, AlwaysSuccess, Sleep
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
    rpy_to_matrix,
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
    "LiteralValue",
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
]
