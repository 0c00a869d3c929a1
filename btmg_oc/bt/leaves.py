"""BehaviorTree.CPP's built-in generic leaves: AlwaysSuccess, AlwaysFailure, Sleep."""

from __future__ import annotations

from py_trees.common import Status

from btmg_oc.bt.decorators import CLOCK_EPS
from btmg_oc.bt.node import ActionNode
from btmg_oc.bt.ports import PortType, input_port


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
