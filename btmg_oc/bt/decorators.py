"""`DecoratorNode`: the base of every decorator (and of `SubTree`), on py_trees' tick machinery.

As in BehaviorTree.CPP, a decorator resets (halts) its child when it finishes, and a halt of
the decorator halts the child and forgets the decorator's counters. The BTMG skills' trees use
no decorator; BehaviorTree.CPP's standard ones (Inverter, ForceSuccess, ForceFailure, Repeat,
RetryUntilSuccessful, Timeout) are in `btmg_oc.bt.cpp_compat`.
"""

from __future__ import annotations

import abc

import py_trees
from py_trees.behaviour import Behaviour
from py_trees.common import Status

from btmg_oc.bt.node import BtNode, NodeKind, NodeSource, TickGen
from btmg_oc.errors import BtmgError


class DecoratorNode(BtNode, py_trees.decorators.Decorator):
    """Base of the decorators: exactly one child, ticked by `_tick_decorated()`."""

    KIND = NodeKind.DECORATOR

    def __init__(
        self,
        child: Behaviour,
        name: str | None = None,
        *,
        source: NodeSource | None = None,
        **ports: object,
    ) -> None:
        if not isinstance(child, Behaviour):
            raise BtmgError(f"{type(self).__name__}: child: expected a py_trees Behaviour (a tree node), got {child!r}")
        py_trees.decorators.Decorator.__init__(self, name=self._resolve_name(name, source), child=child)
        self._init_node(source, ports)
        self._reset_memory()

    @abc.abstractmethod
    def _tick_decorated(self) -> TickGen:
        """The decorator logic: tick the child (``yield from self._tick_child()``), return the
        new status."""

    def _reset_memory(self) -> None:
        """Forget the per-run state (counters, timer)."""

    def update(self) -> Status:
        """Not used: `tick()` is overridden and runs `_tick_decorated()` instead."""
        return self.status

    def validate_structure(self) -> None:
        if len(self.children) != 1:
            raise self.error(f"a decorator needs exactly one child, got {len(self.children)}")

    def tick(self) -> TickGen:  # type: ignore[override]
        if self.status != Status.RUNNING:
            self.initialise()
        status = yield from self._tick_decorated()
        if status != Status.RUNNING:
            self.stop(status)
        self.status = status
        yield self

    def stop(self, new_status: Status = Status.INVALID) -> None:
        if new_status == Status.INVALID:
            self._reset_memory()
        self.terminate(new_status)
        self._reset_child()  # halt it if running; done or not, it starts afresh next time
        self.status = new_status
        self.iterator = self.tick()

    def _tick_child(self) -> TickGen:
        child = self.decorated
        yield from child.tick()
        if child.status == Status.INVALID:
            raise self._invalid_child(child)
        return child.status

    def _reset_child(self) -> None:
        if self.decorated.status != Status.INVALID:
            self.decorated.stop(Status.INVALID)
