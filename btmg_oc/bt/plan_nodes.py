"""`PlanMoveTo`: move the TCP to a goal along an optimal-control plan that keeps the tool clear
of obstacle boxes.

The node talks to the robot through the tree's motion interface, which must also implement
`PlanningInterface` (`btmg_oc.planning`; the simulator's controller does when its runner
has a planner, `btmg_oc.mg.ocp`). Frame `world`, units m, s, rad.
"""

from __future__ import annotations

import math

import numpy as np
from py_trees.common import Status

from btmg_oc.bt.motion_nodes import tcp_position
from btmg_oc.bt.node import CLOCK_EPS, ActionNode
from btmg_oc.bt.ports import PortType, input_port
from btmg_oc.errors import BtmgError
from btmg_oc.planning import BoxObstacle, PlanningInterface, PlanOutcome, PlanRequest
from btmg_oc.rotations import rpy_to_matrix

#: floats per obstacle box in the `obstacles` port: centre (3, m), size (3, m), roll;pitch;yaw (rad)
BOX_FLOATS = 9


def boxes_to_vector(boxes: list[BoxObstacle] | tuple[BoxObstacle, ...]) -> np.ndarray:
    """The `obstacles` port value of boxes whose rotation is a yaw about world z (the form
    XML can spell): 9 floats per box."""
    rows = []
    for b in boxes:
        R = b.rotation
        if abs(R[2, 2] - 1.0) > 1e-9:
            raise BtmgError("boxes_to_vector: expected boxes rotated about world z only")
        rows.append(np.r_[b.centre, 2 * b.half, 0.0, 0.0, math.atan2(R[1, 0], R[0, 0])])
    return np.concatenate(rows)


def boxes_from_vector(values: np.ndarray) -> tuple[BoxObstacle, ...]:
    """Boxes from 9 floats each: centre (m), size (m), roll;pitch;yaw (rad), `world`."""
    if values.size % BOX_FLOATS:
        raise BtmgError(f"expected {BOX_FLOATS} floats per box (centre, size, roll;pitch;yaw), got {values.size}")
    boxes = []
    for row in values.reshape(-1, BOX_FLOATS):
        if np.any(row[3:6] <= 0):
            raise BtmgError(f"expected positive box sizes (m), got {row[3:6].tolist()}")
        boxes.append(BoxObstacle(row[:3], rpy_to_matrix(*row[6:9]), 0.5 * row[3:6]))
    return tuple(boxes)


class PlanMoveTo(ActionNode):
    """Plan an optimal-control motion to `goal` and follow it until the TCP gets there.

    On the first tick of an activation the node asks the planner (`plan_motion`) for a
    motion from the robot's current state to `goal`, through the `via_count` points of
    `vias`, with the tool pointing down and its collision box at least `clearance` m from
    each box of `obstacles` (their tops raised by `height_bias` m), minimising
    `time_weight` x duration plus the squared jerk. FAILURE at once when the plan fails
    (infeasible, not converged, over `max_solve_time`): the feedback message gives the
    planner's reason and the robot stays where it is. Then RUNNING while the plan executes;
    SUCCESS once the TCP is within `tolerance` of the goal and the plan has ended (with
    `hold=true` it stays RUNNING there); FAILURE when that has not happened `settle_time` s
    after the planned end. A halt leaves the set point where it is.
    """

    PORTS = (
        input_port("goal", PortType.VECTOR, unit="m", size=3, description="the TCP's goal, `world`"),
        input_port(
            "obstacles",
            PortType.VECTOR,
            unit="m, rad",
            description="boxes to keep clear of, 9 floats each: centre x;y;z (m), size x;y;z (m), "
            "roll;pitch;yaw (rad), `world`",
        ),
        input_port("via_count", PortType.INT, default=0, description="how many via targets `vias` holds"),
        input_port(
            "vias",
            PortType.VECTOR,
            unit="m",
            default="0;0;0",
            description="via targets, 3 floats each (x;y;z, `world`), passed in order; read when via_count > 0",
        ),
        input_port("clearance", PortType.FLOAT, unit="m", default=0.05, description="least tool-obstacle distance"),
        input_port(
            "height_bias", PortType.FLOAT, unit="m", default=0.0, description="extra room above each obstacle's top"
        ),
        input_port(
            "time_weight",
            PortType.FLOAT,
            unit="1/s",
            default=1.0,
            description="cost per second of motion, against the normalised squared jerk",
        ),
        input_port("floor", PortType.FLOAT, unit="m", default=0.0, description="height the tool stays above"),
        input_port("via_tolerance", PortType.FLOAT, unit="m", default=0.01, description="how near each via"),
        input_port(
            "max_solve_time", PortType.FLOAT, unit="s", default=1.0, description="wall-time budget of the solve"
        ),
        input_port("tolerance", PortType.FLOAT, unit="m", default=0.005, description="arrival radius"),
        input_port(
            "settle_time",
            PortType.FLOAT,
            unit="s",
            default=2.0,
            description="FAILURE when not arrived this long after the planned end (tree clock)",
        ),
        input_port("hold", PortType.BOOL, default=False, description="stay RUNNING after arrival instead of SUCCESS"),
    )

    def __init__(self, name: str | None = None, **kwargs: object) -> None:
        super().__init__(name, **kwargs)  # type: ignore[arg-type]
        self.outcome: PlanOutcome | None = None
        self.goal: np.ndarray | None = None
        self.started_at: float | None = None

    def _float(self, port: str, minimum: float | None = None, positive: bool = False) -> float:
        value = float(self.get_input(port))  # type: ignore[arg-type]
        if not math.isfinite(value) or (minimum is not None and value < minimum) or (positive and value <= 0):
            form = "> 0" if positive else f">= {minimum:g}" if minimum is not None else "finite"
            raise self.error(f"port {port!r}: expected a value {form}, got {value:g}")
        return value

    def request(self) -> PlanRequest:
        """The planning request from the ports, checked."""
        goal = np.asarray(self.get_input("goal"), dtype=float)
        try:
            boxes = boxes_from_vector(np.asarray(self.get_input("obstacles"), dtype=float))
        except BtmgError as exc:
            raise self.error(f"port 'obstacles': {exc}") from None
        count = int(self.get_input("via_count"))  # type: ignore[arg-type]
        vias: tuple[np.ndarray, ...] = ()
        if count < 0:
            raise self.error(f"port 'via_count': expected an integer >= 0, got {count}")
        if count:
            flat = np.asarray(self.get_input("vias"), dtype=float)
            if flat.size != 3 * count:
                raise self.error(f"port 'vias': expected {3 * count} floats (via_count = {count}), got {flat.size}")
            vias = tuple(flat.reshape(count, 3))
        bias = self._float("height_bias", minimum=0.0)
        return PlanRequest(
            goal,
            vias=vias,
            obstacles=tuple(b.raised(bias) for b in boxes),
            clearance=self._float("clearance", minimum=0.0),
            floor=self._float("floor"),
            time_weight=self._float("time_weight", minimum=0.0),
            via_tolerance=self._float("via_tolerance", minimum=0.0),
            max_solve_time=self._float("max_solve_time", positive=True),
            label=self.name,
        )

    def initialise(self) -> None:
        if not isinstance(self.motion, PlanningInterface):
            raise self.error(
                "needs a motion interface that plans (PlanningInterface): run it in an episode "
                "whose runner has an optimal-control planner (EpisodeRunner(planner=...))"
            )
        request = self.request()
        self._tolerance = self._float("tolerance", minimum=0.0)
        self._settle = self._float("settle_time", minimum=0.0)
        self._hold = bool(self.get_input("hold"))
        self.goal = request.goal
        self.started_at = self.now
        self.outcome = self.motion.plan_motion(request)
        self.feedback_message = "" if self.outcome.success else self.outcome.reason

    def update(self) -> Status:
        assert self.outcome is not None and self.goal is not None and self.started_at is not None
        if not self.outcome.success:
            self.feedback_message = self.outcome.reason
            return Status.FAILURE
        arrived = float(np.linalg.norm(tcp_position(self) - self.goal)) <= self._tolerance
        if arrived and not self.motion.plan_active():  # type: ignore[union-attr]
            return Status.RUNNING if self._hold else Status.SUCCESS
        if self.now - self.started_at >= self.outcome.duration + self._settle - CLOCK_EPS:
            self.feedback_message = (
                f"not within {self._tolerance:g} m of the goal {self._settle:g} s after the planned "
                f"end ({self.outcome.duration:.3f} s)"
            )
            return Status.FAILURE
        return Status.RUNNING
