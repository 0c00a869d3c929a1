"""Control nodes of the BTMG skills' trees, with BehaviorTree.CPP's ticking semantics, on
py_trees' tick machinery.

py_trees' Sequence/Selector differ from BehaviorTree.CPP (e.g. its memoryless Selector re-ticks
from the first child but keeps no index; its Sequence with memory resets on FAILURE the way
BT.CPP's plain Sequence does, and neither halts like BT.CPP), so each control node here is its
own `py_trees.composites.Composite` subclass. In the table, "halt" is py_trees'
`stop(Status.INVALID)`; BehaviorTree.CPP resets every child (halts the running ones, returns
the others to IDLE/INVALID) when a control node finishes.

=================== ============================== ============================================
node                child FAILURE                  child RUNNING
=================== ============================== ============================================
Sequence            FAILURE; restart at child 0    RUNNING; resume this child next tick
ReactiveSequence    FAILURE; restart at child 0    RUNNING; halt the others; restart at 0
Fallback            tick the next child            RUNNING; resume this child next tick
ReactiveFallback    tick the next child            RUNNING; halt the others; restart at 0
=================== ============================== ============================================

BehaviorTree.CPP's other control nodes (SequenceWithMemory, Parallel) are in
`btmg_oc.bt.cpp_compat`, on the `ControlNode` base defined here.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence as SequenceType

import py_trees
from py_trees.behaviour import Behaviour
from py_trees.common import Status

from btmg_oc.bt.node import BtNode, NodeKind, NodeSource, TickGen


class ControlNode(BtNode, py_trees.composites.Composite):
    """Base of the control nodes: one or more children, ticked by `_tick_children()`."""

    KIND = NodeKind.CONTROL

    def __init__(
        self,
        name: str | None = None,
        children: SequenceType[Behaviour] = (),
        *,
        source: NodeSource | None = None,
        **ports: object,
    ) -> None:
        py_trees.composites.Composite.__init__(self, self._resolve_name(name, source), list(children))
        self._init_node(source, ports)
        self._reset_memory()

    @abc.abstractmethod
    def _tick_children(self) -> TickGen:
        """The control logic: tick children (``yield from self._tick_child(c)``), return the
        new status."""

    def _reset_memory(self) -> None:
        """Forget the per-run state (index, counts)."""

    def _reset_memory_on_halt(self) -> bool:
        return True

    def validate_structure(self) -> None:
        if not self.children:
            raise self.error("a control node needs at least one child")

    def tick(self) -> TickGen:  # type: ignore[override]
        if self.status != Status.RUNNING:
            self.initialise()
        if not self.children:
            raise self.error("a control node needs at least one child")
        status = yield from self._tick_children()
        if status != Status.RUNNING:
            self.stop(status)
        self.status = status
        yield self

    def stop(self, new_status: Status = Status.INVALID) -> None:
        if new_status == Status.INVALID and self._reset_memory_on_halt():
            self._reset_memory()
        super().stop(new_status)  # Composite.stop: on INVALID, halts every non-idle child

    # ------------------------------------------------------------------ helpers

    def _tick_child(self, child: Behaviour) -> TickGen:
        self.current_child = child
        yield from child.tick()
        status = child.status
        if status == Status.INVALID:
            raise self._invalid_child(child)
        return status

    @staticmethod
    def _halt_child(child: Behaviour) -> None:
        if child.status != Status.INVALID:
            child.stop(Status.INVALID)

    def _reset_children(self, start: int = 0) -> None:
        for child in self.children[start:]:
            self._halt_child(child)

    def _halt_others(self, index: int) -> None:
        for i, child in enumerate(self.children):
            if i != index:
                self._halt_child(child)


class _InOrder(ControlNode):
    """Tick children in order while they return the other status than `STOP_ON`; a RUNNING
    child is resumed next tick (earlier children are not re-ticked); `STOP_ON` halts all and
    restarts at child 0 next time. Sequence and Fallback are its two mirror images."""

    STOP_ON: Status

    def _reset_memory(self) -> None:
        self._index = 0

    def _tick_children(self) -> TickGen:
        children = self.children
        while self._index < len(children):
            status = yield from self._tick_child(children[self._index])
            if status == Status.RUNNING:
                return Status.RUNNING
            if status == self.STOP_ON:
                self._reset_children()
                self._index = 0
                return status
            self._index += 1
        self._reset_children()
        self._index = 0
        return Status.SUCCESS if self.STOP_ON == Status.FAILURE else Status.FAILURE


class Sequence(_InOrder):
    """Tick children in order while they succeed. A RUNNING child is resumed next tick
    (earlier children are not re-ticked); a FAILURE halts all and restarts at child 0."""

    STOP_ON = Status.FAILURE


class _Reactive(ControlNode):
    """Tick from child 0 on every tick. A RUNNING child halts every other child (a running
    later child whose earlier sibling became RUNNING again); `STOP_ON` halts all. Reactive
    Sequence and Fallback are its two mirror images."""

    STOP_ON: Status

    def _tick_children(self) -> TickGen:
        for index, child in enumerate(self.children):
            status = yield from self._tick_child(child)
            if status == Status.RUNNING:
                self._halt_others(index)
                return Status.RUNNING
            if status == self.STOP_ON:
                self._reset_children()
                return status
        self._reset_children()
        return Status.SUCCESS if self.STOP_ON == Status.FAILURE else Status.FAILURE


class ReactiveSequence(_Reactive):
    """Tick from child 0 on every tick. A RUNNING child halts every other child (a running
    later child whose earlier sibling became RUNNING again); a FAILURE halts all."""

    STOP_ON = Status.FAILURE


class Fallback(_InOrder):
    """Tick children in order while they fail. A RUNNING child is resumed next tick (earlier
    children are not re-ticked); a SUCCESS halts all and restarts at child 0 next time."""

    STOP_ON = Status.SUCCESS


class ReactiveFallback(_Reactive):
    """Tick from child 0 on every tick. A RUNNING child halts every other child (a running
    later child whose earlier sibling became RUNNING); a SUCCESS halts all."""

    STOP_ON = Status.SUCCESS
