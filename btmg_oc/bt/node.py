"""Base classes of every btmg_oc tree node: ports, origin (for messages), tree access.

Every node is a `py_trees.behaviour.Behaviour` and is ticked by py_trees' tick machinery; the
`BtNode` mixin adds what BehaviorTree.CPP nodes have: declared ports bound to literals or
blackboard entries, the tree's blackboard, clock and motion interface (reached through the
`BehaviorTree` the node belongs to), and error messages that name the tree, the node (tag and
name) and the XML line it came from.

Halting follows py_trees: a halt is `stop(Status.INVALID)`. Leaves get `on_halt()` only when
they are halted while RUNNING (BehaviorTree.CPP calls `halt()` only on running nodes).
"""

from __future__ import annotations

import abc
from collections.abc import Generator, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import ClassVar, Protocol

import numpy as np
import py_trees
from py_trees.behaviour import Behaviour
from py_trees.common import Status

from btmg_oc.bt.blackboard import Blackboard
from btmg_oc.bt.motion_interface import MotionInterface
from btmg_oc.bt.ports import (
    BlackboardRef,
    LiteralValue,
    Port,
    PortBinding,
    PortDirection,
)
from btmg_oc.errors import BtmgError

# What py_trees' tick() generators yield (the nodes ticked) and, here, return (the status).
TickGen = Generator[Behaviour, None, Status]

# Ticks land on float sums of the step (0.1 s may be 0.09999999999999999): a deadline that
# is within this much of the clock counts as reached.
CLOCK_EPS = 1e-9


class TreeContext(Protocol):
    """What a node uses of the `BehaviorTree` it belongs to.

    `btmg_oc.bt.tree` builds on this module, so nodes name their tree by this protocol
    rather than by importing `BehaviorTree` (no import cycle, not even for type checking).
    """

    @property
    def now(self) -> float:
        """The tree clock (simulated time, s) of the current tick."""
        ...

    @property
    def motion(self) -> MotionInterface | None:
        """The robot, for motion-skill nodes; None when the tree has none."""
        ...

    def tcp_position(self) -> np.ndarray:
        """The TCP position (3,) m in `world`, read once per tick."""
        ...


class NodeKind(Enum):
    """BehaviorTree.CPP's node categories; they fix how many children a node takes."""

    ACTION = "Action"
    CONDITION = "Condition"
    CONTROL = "Control"  # one or more children
    DECORATOR = "Decorator"  # exactly one child
    SUBTREE = "SubTree"


@dataclass(frozen=True)
class NodeSource:
    """Where a node came from: its XML tag (or registered ID), tree ID, line and file."""

    tag: str
    tree_id: str | None = None
    line: int | None = None
    file: str | None = None


def node_location(
    tag: str,
    name: str | None,
    *,
    tree_id: str | None = None,
    line: int | None = None,
    file: str | None = None,
) -> str:
    """ "file: tree 'T', node <Tag name='n'>, line L" for messages (unknown parts left out)."""
    parts = []
    if tree_id:
        parts.append(f"tree {tree_id!r}")
    parts.append(f"node <{tag}" + (f" name={name!r}>" if name is not None else ">"))
    if line is not None:
        parts.append(f"line {line}")
    text = ", ".join(parts)
    return f"{file}: {text}" if file else text


class BtNode:
    """Mixin for py_trees behaviours with BehaviorTree.CPP-style ports and tree access.

    Subclasses set `PORTS` (a tuple of `Port`) and `KIND`; `TAG` is the name the node is
    registered under (default: the class name).
    """

    PORTS: ClassVar[tuple[Port, ...]] = ()
    KIND: ClassVar[NodeKind] = NodeKind.ACTION
    TAG: ClassVar[str | None] = None
    _PORT_MAP: ClassVar[dict[str, Port]] = {}

    # instance attributes (set by _init_node / _attach)
    name: str
    status: Status
    source: NodeSource | None
    _bindings: dict[str, PortBinding]
    _tree: TreeContext | None
    _board: Blackboard | None
    _tree_id: str | None

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        names = [p.name for p in cls.PORTS]
        if len(set(names)) != len(names):
            raise BtmgError(f"{cls.__name__}.PORTS: duplicate port names in {names}")
        cls._PORT_MAP = {p.name: p for p in cls.PORTS}

    @classmethod
    def tag(cls) -> str:
        """The registration ID of this class (its XML tag)."""
        return cls.TAG or cls.__name__

    @classmethod
    def default_name(cls, source: NodeSource | None) -> str:
        return source.tag if source is not None else cls.tag()

    @classmethod
    def _resolve_name(cls, name: object, source: NodeSource | None) -> str:
        """`name`, or (as BT.CPP) the node's type when it has none."""
        if name is None or name == "":
            return cls.default_name(source)
        if not isinstance(name, str):
            raise BtmgError(f"{cls.tag()}: name: expected a string, got {name!r}")
        return name

    def _init_node(self, source: NodeSource | None, ports: Mapping[str, object]) -> None:
        """Bind the ports given (literals parsed now) and the defaults of the others."""
        self.source = source
        self._tree = None
        self._board = None
        self._tree_id = source.tree_id if source is not None else None
        bindings: dict[str, PortBinding] = {}
        unknown = [key for key in ports if key not in self._PORT_MAP]
        if unknown:
            known = ", ".join(self._PORT_MAP) or "none"
            raise self.error(f"unknown port {unknown[0]!r} (ports of {self.node_tag}: {known})")
        for port in self.PORTS:
            if port.name in ports:
                raw = ports[port.name]
            elif port.required:
                raise self.error(f"missing required port {port.name!r}: expected {port.expected()}")
            else:
                raw = port.default
            try:
                bindings[port.name] = port.bind(raw)
            except BtmgError as exc:
                raise self.error(f"port {port.name!r}: {exc}") from None
        self._bindings = bindings

    # ------------------------------------------------------------------ identity, messages

    @property
    def node_tag(self) -> str:
        return self.source.tag if self.source is not None else self.tag()

    def where(self) -> str:
        """ "tree 'T', node <Tag name='n'>, line L" (the parts that are known)."""
        source = self.source
        return node_location(
            self.node_tag,
            self.name,
            tree_id=self._tree_id,
            line=source.line if source is not None else None,
            file=source.file if source is not None else None,
        )

    def error(self, message: str) -> BtmgError:
        """A `BtmgError` whose message starts with `where()`."""
        return BtmgError(f"{self.where()}: {message}")

    # ------------------------------------------------------------------ tree access

    def _attach(self, tree: TreeContext, board: Blackboard, tree_id: str | None) -> None:
        if self._tree is not None and self._tree is not tree:
            raise self.error("already belongs to another BehaviorTree; build a new node")
        self._tree = tree
        self._board = board
        if self.source is None or self.source.tree_id is None:
            self._tree_id = tree_id  # built in Python: the tree (or SubTree) it sits in

    @property
    def tree(self) -> TreeContext:
        if self._tree is None:
            raise self.error("is not part of a BehaviorTree; wrap the root in BehaviorTree(root)")
        return self._tree

    @property
    def blackboard(self) -> Blackboard:
        if self._board is None:
            raise self.error("is not part of a BehaviorTree; wrap the root in BehaviorTree(root)")
        return self._board

    @property
    def now(self) -> float:
        """The tree clock (simulated time, s) of the current tick."""
        return self.tree.now

    @property
    def motion(self) -> MotionInterface:
        motion = self.tree.motion
        if motion is None:
            raise self.error("needs a MotionInterface; pass motion= to BehaviorTree / load_tree")
        return motion

    # ------------------------------------------------------------------ ports

    def port_binding(self, name: str) -> PortBinding:
        try:
            return self._bindings[name]
        except KeyError:
            raise self.error(f"has no port {name!r}") from None

    def get_input(self, name: str) -> object:
        """The value of input port `name`: its literal, or its blackboard entry converted to
        the port's type. Raises `BtmgError` naming the node when the entry was never set."""
        binding = self.port_binding(name)
        if isinstance(binding, LiteralValue):
            return binding.value
        port = self._PORT_MAP[name]
        try:
            return port.parse(self.blackboard.get(binding.key))
        except BtmgError as exc:
            raise self.error(f"port {name!r} = '{{{binding.key}}}': {exc}") from None

    def set_output(self, name: str, value: object) -> None:
        """Write `value` (converted to the port's type) to the entry output port `name` names."""
        binding = self.port_binding(name)
        port = self._PORT_MAP[name]
        if port.direction is not PortDirection.OUTPUT or not isinstance(binding, BlackboardRef):
            raise self.error(f"port {name!r} is not an output port")
        try:
            self.blackboard.set(binding.key, port.parse(value))
        except BtmgError as exc:
            raise self.error(f"port {name!r}: {exc}") from None

    def _invalid_child(self, child: py_trees.behaviour.Behaviour) -> BtmgError:
        # BehaviorTree.CPP: "a child node must never return IDLE"
        return self.error(
            f"child {child.name!r} returned {child.status.name}; a ticked node must return SUCCESS, FAILURE or RUNNING"
        )


class ActionNode(BtNode, py_trees.behaviour.Behaviour):
    """A leaf that acts. Override `update()` (and `initialise()`, `on_halt()` as needed).

    `initialise()` runs on the first tick of each activation (status was not RUNNING);
    `on_halt()` runs when a RUNNING action is halted by its parent or the tree (override it
    rather than py_trees' `terminate()`, which this class uses to call it).
    """

    KIND = NodeKind.ACTION

    def __init__(self, name: str | None = None, *, source: NodeSource | None = None, **ports: object) -> None:
        py_trees.behaviour.Behaviour.__init__(self, self._resolve_name(name, source))
        self._init_node(source, ports)

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID and self.status == Status.RUNNING:
            self.on_halt()

    def on_halt(self) -> None:
        """Called when this action is halted while RUNNING; default: nothing."""

    def stop(self, new_status: Status) -> None:
        _stop_leaf(self, new_status)


class ConditionNode(BtNode, py_trees.behaviour.Behaviour):
    """A leaf that checks: `check()` -> True (SUCCESS) or False (FAILURE); never RUNNING."""

    KIND = NodeKind.CONDITION

    def __init__(self, name: str | None = None, *, source: NodeSource | None = None, **ports: object) -> None:
        py_trees.behaviour.Behaviour.__init__(self, self._resolve_name(name, source))
        self._init_node(source, ports)

    @abc.abstractmethod
    def check(self) -> bool:
        """True when the condition holds (SUCCESS), False otherwise (FAILURE)."""

    def update(self) -> Status:
        return Status.SUCCESS if self.check() else Status.FAILURE

    def stop(self, new_status: Status) -> None:
        _stop_leaf(self, new_status)


def _stop_leaf(node: py_trees.behaviour.Behaviour, new_status: Status) -> None:
    """py_trees' Behaviour.stop without its debug log line, whose formatting of two enums
    costs more than the rest of a tick: reactive trees stop leaves on every tick."""
    node.terminate(new_status)
    node.status = new_status
    node.iterator = node.tick()
