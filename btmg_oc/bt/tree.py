"""`BehaviorTree`: a root node with its own blackboard, clock and motion interface.

The caller owns time: `tree.tick(now=t)` sets the tree clock (simulated time, s) and ticks the
root once through py_trees' tick machinery. Nodes reach the blackboard, the clock and the
`MotionInterface` through the tree they belong to; nothing is process-global, so any number of
trees can live side by side.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping

import numpy as np
import py_trees
from py_trees.behaviour import Behaviour
from py_trees.common import Status

from btmg_oc.bt.blackboard import Blackboard
from btmg_oc.bt.blackboard_io import MotionGoalSink, RobotStateFeed
from btmg_oc.bt.composites import ControlNode
from btmg_oc.bt.decorators import DecoratorNode
from btmg_oc.bt.motion_interface import MotionInterface
from btmg_oc.bt.node import BtNode
from btmg_oc.bt.subtree import SubTree
from btmg_oc.errors import BtmgError


class BehaviorTree:
    """A tree ready to tick.

    root: the root node (a py_trees Behaviour; btmg_oc nodes get their ports bound to the
    tree). blackboard: a `Blackboard`, a mapping of initial entries, or None (empty).
    motion: the robot, for motion-skill nodes (may be set later, before the first tick that
    needs it). tree_id: the main tree's ID, for messages of nodes built in Python.
    feed, sink: a `RobotStateFeed` that writes the robot's state to the blackboard before
    each tick and a `MotionGoalSink` that hands the goal entries to the motion interface after
    each tick (`btmg_oc.bt.blackboard_io`: trees in the BehaviorTree.CPP style); None: none.
    """

    def __init__(
        self,
        root: Behaviour,
        blackboard: Blackboard | Mapping[str, object] | None = None,
        *,
        motion: MotionInterface | None = None,
        tree_id: str = "MainTree",
        feed: RobotStateFeed | None = None,
        sink: MotionGoalSink | None = None,
    ) -> None:
        if not isinstance(root, Behaviour):
            raise BtmgError(f"root: expected a py_trees Behaviour (a tree node), got {root!r}")
        if root.parent is not None:
            raise BtmgError(f"root: node {root.name!r} already has a parent ({root.parent.name!r})")
        if blackboard is None:
            blackboard = Blackboard()
        elif isinstance(blackboard, Mapping):
            blackboard = Blackboard(blackboard)
        elif not isinstance(blackboard, Blackboard):
            raise BtmgError(f"blackboard: expected a Blackboard, a mapping or None, got {blackboard!r}")
        self.root = root
        self.blackboard = blackboard
        self.tree_id = tree_id
        self.motion = motion
        self._now = 0.0
        self._tcp: np.ndarray | None = None
        self._ticked = False
        self.tick_count = 0
        if feed is not None and not isinstance(feed, RobotStateFeed):
            raise BtmgError(f"feed: expected a RobotStateFeed or None, got {feed!r}")
        if sink is not None and not isinstance(sink, MotionGoalSink):
            raise BtmgError(f"sink: expected a MotionGoalSink or None, got {sink!r}")
        self.feed = feed
        self.sink = sink
        self._goal: tuple | None = None  # the sink's goal last handed to the motion interface
        self._attach(root, blackboard, tree_id)

    # ------------------------------------------------------------------ wiring

    def _attach(self, node: Behaviour, board: Blackboard, tree_id: str) -> None:
        if isinstance(node, BtNode):
            node._attach(self, board, tree_id)
            if isinstance(node, ControlNode | DecoratorNode):
                node.validate_structure()
        if isinstance(node, SubTree):
            board = node.make_scope(board)
            tree_id = node.subtree_id
        for child in node.children:
            self._attach(child, board, tree_id)

    @property
    def motion(self) -> MotionInterface | None:
        return self._motion

    @motion.setter
    def motion(self, motion: MotionInterface | None) -> None:
        if motion is not None and not isinstance(motion, MotionInterface):
            raise BtmgError(
                "motion: expected an object with tcp_position(), tcp_rotation() and "
                f"set_target(position, rotation) (a MotionInterface), got {motion!r}"
            )
        self._motion = motion
        self._tcp = None

    # ------------------------------------------------------------------ running

    @property
    def now(self) -> float:
        """The tree clock (s): the `now` of the current (or last) tick; 0 before the first."""
        return self._now

    @property
    def status(self) -> Status:
        return self.root.status

    def tick(self, now: float) -> Status:
        """Set the clock to `now` (s, simulated, never decreasing) and tick the root once.

        Returns the root's status. A `BtmgError` raised by a node (e.g. a blackboard entry that
        was never set) halts the tree and propagates.
        """
        try:
            t = float(now)
        except (TypeError, ValueError):
            raise BtmgError(f"now: expected a time in s, got {now!r}") from None
        if not math.isfinite(t):
            raise BtmgError(f"now: expected a finite time in s, got {now!r}")
        if self._ticked and t < self._now:
            raise BtmgError(f"now: expected a time >= the previous tick's {self._now:g} s, got {t:g} s")
        self._now = t
        self._ticked = True
        self._tcp = None  # the robot moved since the last tick
        try:
            if self.feed is not None:
                self.feed.write(self.blackboard, self._motion, t)
            self.root.tick_once()
            if self.sink is not None:
                self._goal = self.sink.apply(self.blackboard, self._motion, self._goal)
        except BtmgError:
            self.halt()
            raise
        self.tick_count += 1
        return self.root.status

    def tcp_position(self) -> np.ndarray:
        """The TCP position (3,) m in `world` from the motion interface, read once per tick
        and shared by the nodes of that tick (the arm does not move within a tick; a real
        interface may run forward kinematics for each call). Read-only."""
        if self._tcp is None:
            if self._motion is None:
                raise BtmgError("motion: this tree has no MotionInterface; pass motion= to BehaviorTree / load_tree")
            tcp = np.array(self._motion.tcp_position(), dtype=float)
            tcp.setflags(write=False)
            self._tcp = tcp
        return self._tcp

    def halt(self) -> None:
        """Halt every running node (py_trees `stop(Status.INVALID)` from the root).

        The root is stopped even when it looks idle: after an error inside a tick its own
        status may not have been set yet while a child already runs."""
        self.root.stop(Status.INVALID)

    # ------------------------------------------------------------------ introspection

    def nodes(self) -> Iterator[Behaviour]:
        """Every node, depth first, parents before children."""
        stack = [self.root]
        while stack:
            node = stack.pop()
            yield node
            stack.extend(reversed(node.children))

    def path_of(self, node: Behaviour) -> str:
        """Names from the root to `node`, joined by '/'."""
        names = []
        current: Behaviour | None = node
        while current is not None:
            names.append(current.name)
            current = current.parent
        return "/".join(reversed(names))

    def running_leaves(self) -> list[Behaviour]:
        """The RUNNING leaves reached through RUNNING parents, depth first."""
        found: list[Behaviour] = []

        def visit(node: Behaviour) -> None:
            if node.status != Status.RUNNING:
                return
            if not node.children:
                found.append(node)
            for child in node.children:
                visit(child)

        visit(self.root)
        return found

    @property
    def active_leaf(self) -> Behaviour | None:
        """The deepest RUNNING leaf (the first in depth-first order among the deepest)."""
        leaves = self.running_leaves()
        if not leaves:
            return None
        depth = {id(leaf): self.path_of(leaf).count("/") for leaf in leaves}
        return max(leaves, key=lambda leaf: depth[id(leaf)])

    @property
    def active_node(self) -> str | None:
        """Path ('root/.../leaf' by names) of `active_leaf`, None when nothing is RUNNING."""
        leaf = self.active_leaf
        return None if leaf is None else self.path_of(leaf)

    def find(self, name: str) -> Behaviour:
        """The node called `name` (or with that path); `BtmgError` if none or several."""
        matches = [n for n in self.nodes() if n.name == name or self.path_of(n) == name]
        if len(matches) != 1:
            what = "no node" if not matches else f"{len(matches)} nodes"
            raise BtmgError(f"name: {what} called {name!r} in tree {self.tree_id!r}")
        return matches[0]

    def ascii(self) -> str:
        """The tree with each node's status, as text (py_trees' display)."""
        return py_trees.display.unicode_tree(self.root, show_status=True)

    def __repr__(self) -> str:
        return (
            f"BehaviorTree(tree_id={self.tree_id!r}, root={self.root.name!r}, "
            f"status={self.root.status.name}, now={self._now:g})"
        )
