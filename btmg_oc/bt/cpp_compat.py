"""BehaviorTree.CPP's standard nodes that the BTMG skills' trees do not use.

A toolkit that loads BehaviorTree.CPP XML should load trees written against BehaviorTree.CPP's
standard node library, so `default_registry()` registers these nodes too. They live here to
keep the core (the nodes the tasks' trees use: `composites`, `motion_nodes`, `subtree`) apart
from BehaviorTree.CPP compatibility. They are built on the same bases as the core nodes
(`ControlNode`, `DecoratorNode`, `ActionNode`) and follow BehaviorTree.CPP's semantics.

Control nodes ("halt" is py_trees' `stop(Status.INVALID)`):

- SequenceWithMemory (v3: SequenceStar): like Sequence, but a FAILURE does not restart; the
  next tick retries the failed child.
- Parallel: ticks every child that has not completed since it started; it succeeds when
  `success_count` children succeeded and fails when `failure_count` failed or success became
  impossible (counts below zero count from the number of children, -1 = all).

Decorators (a decorator halts its child when it finishes; a halt forgets its counters):

- Inverter: SUCCESS <-> FAILURE; RUNNING passes.
- ForceSuccess / ForceFailure: a completed child gives SUCCESS / FAILURE; RUNNING passes.
- Repeat(num_cycles): repeat a succeeding child up to N times, within one tick while the child
  completes at once; FAILURE stops (FAILURE). num_cycles=-1 repeats forever, one cycle per tick.
- RetryUntilSuccessful(num_attempts): retry a failing child up to N times, within one tick;
  SUCCESS stops (SUCCESS). num_attempts=-1 retries forever, one attempt per tick.
- Timeout(msec): FAILURE, halting the child, once the child has been RUNNING for msec of the
  tree clock (simulated time) since this decorator started; msec=0 never times out.

Leaves: AlwaysSuccess, AlwaysFailure, and Sleep(msec) (RUNNING for msec of the tree clock).
"""

from __future__ import annotations

import math
from collections.abc import Sequence as SequenceType

from py_trees.behaviour import Behaviour
from py_trees.common import Status

from btmg_oc.bt.composites import ControlNode
from btmg_oc.bt.decorators import DecoratorNode
from btmg_oc.bt.node import CLOCK_EPS, ActionNode, BtNode, NodeSource, TickGen
from btmg_oc.bt.ports import PortType, input_port

# ---------------------------------------------------------------------- control nodes


class SequenceWithMemory(ControlNode):
    """Like `Sequence`, but a FAILURE does not restart: the next tick retries the failed child
    (children that succeeded are not ticked again). BT.CPP v3 calls it SequenceStar.

    `reset_on_halt`: whether a halt from outside forgets the index. BehaviorTree.CPP v3's
    SequenceStar resets it; v4's SequenceWithMemory keeps it (the default here); the XML
    loader picks the one that matches the file's format.
    """

    def __init__(
        self,
        name: str | None = None,
        children: SequenceType[Behaviour] = (),
        *,
        source: NodeSource | None = None,
        reset_on_halt: bool = False,
        **ports: object,
    ) -> None:
        self.reset_on_halt = bool(reset_on_halt)
        super().__init__(name, children, source=source, **ports)

    def _reset_memory(self) -> None:
        self._index = 0

    def _reset_memory_on_halt(self) -> bool:
        return self.reset_on_halt

    def _tick_children(self) -> TickGen:
        children = self.children
        if self._index >= len(children):  # children were removed since the last tick
            self._index = 0
        while self._index < len(children):
            status = yield from self._tick_child(children[self._index])
            if status == Status.RUNNING:
                return Status.RUNNING
            if status == Status.FAILURE:
                self._reset_children(self._index)  # keep the index: retry this child
                return Status.FAILURE
            self._index += 1
        self._reset_children()
        self._index = 0
        return Status.SUCCESS


class Parallel(ControlNode):
    """Tick all children that have not completed yet, in order, on every tick.

    Ports: `success_count` (default -1: all children), `failure_count` (default 1). A count
    c < 0 means n + c + 1 for n children (Python-style, as BT.CPP v4). SUCCESS once enough
    children succeeded; FAILURE once `failure_count` failed or success became impossible.
    Either way the running children are halted. Thresholds are checked after each child.
    """

    PORTS = (
        input_port(
            "success_count", PortType.INT, default=-1, description="children that must succeed (negative: n + c + 1)"
        ),
        input_port(
            "failure_count",
            PortType.INT,
            default=1,
            description="children whose failure fails the node (negative: n + c + 1)",
        ),
    )

    def _reset_memory(self) -> None:
        self._completed: set[int] = set()
        self._successes = 0
        self._failures = 0

    def _threshold(self, port: str) -> int:
        value = int(self.get_input(port))  # type: ignore[call-overload]
        n = len(self.children)
        required = max(n + value + 1, 0) if value < 0 else value
        if required > n:
            raise self.error(f"port {port!r} = {value} needs {required} children, but there are only {n}")
        return required

    def _tick_children(self) -> TickGen:
        n = len(self.children)
        need_success = self._threshold("success_count")
        need_failure = self._threshold("failure_count")
        for index, child in enumerate(self.children):
            if index not in self._completed:
                status = yield from self._tick_child(child)
                if status == Status.SUCCESS:
                    self._completed.add(index)
                    self._successes += 1
                elif status == Status.FAILURE:
                    self._completed.add(index)
                    self._failures += 1
            if self._successes >= need_success:
                self._finish()
                return Status.SUCCESS
            if n - self._failures < need_success or self._failures == need_failure:
                self._finish()
                return Status.FAILURE
        return Status.RUNNING

    def _finish(self) -> None:
        self._reset_memory()
        self._reset_children()


# ---------------------------------------------------------------------- decorators


def _count_input(node: BtNode, port: str) -> int:
    """Input `port` as a count: -1 (forever) or >= 0."""
    value = int(node.get_input(port))  # type: ignore[call-overload]
    if value < -1:
        raise node.error(f"port {port!r}: expected -1 (forever) or a count >= 0, got {value}")
    return value


class Inverter(DecoratorNode):
    """SUCCESS becomes FAILURE and FAILURE becomes SUCCESS; RUNNING passes."""

    def _tick_decorated(self) -> TickGen:
        status = yield from self._tick_child()
        if status == Status.SUCCESS:
            return Status.FAILURE
        if status == Status.FAILURE:
            return Status.SUCCESS
        return status


class ForceSuccess(DecoratorNode):
    """A completed child (SUCCESS or FAILURE) gives SUCCESS; RUNNING passes."""

    def _tick_decorated(self) -> TickGen:
        status = yield from self._tick_child()
        return Status.RUNNING if status == Status.RUNNING else Status.SUCCESS


class ForceFailure(DecoratorNode):
    """A completed child (SUCCESS or FAILURE) gives FAILURE; RUNNING passes."""

    def _tick_decorated(self) -> TickGen:
        status = yield from self._tick_child()
        return Status.RUNNING if status == Status.RUNNING else Status.FAILURE


class Repeat(DecoratorNode):
    """Tick the child up to `num_cycles` times while it succeeds (SUCCESS after the last);
    a FAILURE gives FAILURE and resets the count; RUNNING passes and resumes next tick.

    Cycles that complete at once run within the same tick, as in BehaviorTree.CPP. With
    num_cycles=-1 (forever) one cycle runs per tick and the node stays RUNNING: a synchronous
    child would otherwise loop forever inside one tick.
    """

    PORTS = (input_port("num_cycles", PortType.INT, description="cycles, -1: forever"),)

    def _reset_memory(self) -> None:
        self._count = 0

    def _tick_decorated(self) -> TickGen:
        cycles = _count_input(self, "num_cycles")
        while cycles == -1 or self._count < cycles:
            status = yield from self._tick_child()
            if status == Status.RUNNING:
                return Status.RUNNING
            if status == Status.FAILURE:
                self._count = 0
                self._reset_child()
                return Status.FAILURE
            self._count += 1
            self._reset_child()
            if cycles == -1:
                return Status.RUNNING
        self._count = 0
        return Status.SUCCESS


class RetryUntilSuccessful(DecoratorNode):
    """Tick the child up to `num_attempts` times while it fails (FAILURE after the last);
    a SUCCESS gives SUCCESS and resets the count; RUNNING passes and resumes next tick.

    Attempts that fail at once run within the same tick, as in BehaviorTree.CPP. With
    num_attempts=-1 (forever) one attempt runs per tick and the node stays RUNNING.
    """

    PORTS = (input_port("num_attempts", PortType.INT, description="attempts, -1: forever"),)

    def _reset_memory(self) -> None:
        self._tries = 0

    def _tick_decorated(self) -> TickGen:
        attempts = _count_input(self, "num_attempts")
        while attempts == -1 or self._tries < attempts:
            status = yield from self._tick_child()
            if status == Status.RUNNING:
                return Status.RUNNING
            if status == Status.SUCCESS:
                self._tries = 0
                self._reset_child()
                return Status.SUCCESS
            self._tries += 1
            self._reset_child()
            if attempts == -1:
                return Status.RUNNING
        self._tries = 0
        return Status.FAILURE


class Timeout(DecoratorNode):
    """Pass the child's status through, but give FAILURE (halting the child) once the child
    is still RUNNING `msec` milliseconds of tree time after this node started.

    The timer starts on the node's first tick (from the tree clock, not wall time) and is
    checked before the child is ticked, so a timed-out child is not ticked again; msec=0
    disables the timeout. A halt, or the child completing, stops the timer.
    """

    PORTS = (input_port("msec", PortType.INT, unit="ms", description="timeout, 0: none"),)

    def _reset_memory(self) -> None:
        self._deadline: float | None = None

    @property
    def deadline(self) -> float | None:
        """Tree time (s) at which a still-running child times out; None when not started."""
        return self._deadline

    def _tick_decorated(self) -> TickGen:
        now = self.now
        if self._deadline is None:
            msec = int(self.get_input("msec"))  # type: ignore[call-overload]
            if msec < 0:
                raise self.error(f"port 'msec': expected a duration >= 0 (ms), got {msec}")
            self._deadline = now + msec / 1000.0 if msec > 0 else math.inf
        if self.decorated.status == Status.RUNNING and now >= self._deadline - CLOCK_EPS:
            self._deadline = None
            self._reset_child()
            return Status.FAILURE
        status = yield from self._tick_child()
        if status != Status.RUNNING:
            self._deadline = None
        return status


# ---------------------------------------------------------------------- leaves


class AlwaysSuccess(ActionNode):
    """Returns SUCCESS."""

    def update(self) -> Status:
        return Status.SUCCESS


class AlwaysFailure(ActionNode):
    """Returns FAILURE."""

    def update(self) -> Status:
        return Status.FAILURE


class Sleep(ActionNode):
    """RUNNING until `msec` ms of tree time (simulated) have passed since its first tick,
    then SUCCESS (msec <= 0: SUCCESS at once), as BehaviorTree.CPP v4's Sleep."""

    PORTS = (input_port("msec", PortType.INT, unit="ms", description="duration"),)

    def initialise(self) -> None:
        msec = int(self.get_input("msec"))  # type: ignore[call-overload]
        self._until = self.now + max(msec, 0) / 1000.0

    def update(self) -> Status:
        return Status.SUCCESS if self.now >= self._until - CLOCK_EPS else Status.RUNNING
