"""Decorators with BehaviorTree.CPP's semantics, on py_trees' tick machinery.

As in BehaviorTree.CPP, a decorator resets (halts) its child when it finishes, and a halt of
the decorator halts the child and forgets the decorator's counters.

- Inverter: SUCCESS <-> FAILURE; RUNNING passes.
- ForceSuccess / ForceFailure: a completed child gives SUCCESS / FAILURE; RUNNING passes.
- Repeat(num_cycles): repeat a succeeding child up to N times, within one tick while the child
  completes at once; FAILURE stops (FAILURE). num_cycles=-1 repeats forever, one cycle per tick.
- RetryUntilSuccessful(num_attempts): retry a failing child up to N times, within one tick;
  SUCCESS stops (SUCCESS). num_attempts=-1 retries forever, one attempt per tick.
- Timeout(msec): FAILURE, halting the child, once the child has been RUNNING for msec of the
  tree clock (simulated time) since this decorator started; msec=0 never times out.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Generator

import py_trees
from py_trees.behaviour import Behaviour
from py_trees.common import Status

from btmg_oc.bt.node import BtNode, NodeKind, NodeSource
from btmg_oc.bt.ports import PortType, input_port
from btmg_oc.errors import BtmgError

TickGen = Generator[Behaviour, None, Status]

# Ticks land on float sums of the step (0.1 s may be 0.09999999999999999): a deadline that
# is within this much of the clock counts as reached.
CLOCK_EPS = 1e-9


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
            raise BtmgError(
                f"{type(self).__name__}: child: expected a py_trees Behaviour (a tree node), "
                f"got {child!r}"
            )
        py_trees.decorators.Decorator.__init__(
            self, name=self._resolve_name(name, source), child=child
        )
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

    def _count_port(self, port: str) -> int:
        value = int(self.get_input(port))  # type: ignore[call-overload]
        if value < -1:
            raise self.error(f"port {port!r}: expected -1 (forever) or a count >= 0, got {value}")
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
        cycles = self._count_port("num_cycles")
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
        attempts = self._count_port("num_attempts")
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
