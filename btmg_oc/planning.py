"""The planning channel between tree nodes and an optimal-control motion generator.

A node that wants a planned motion (`PlanMoveTo`, `btmg_oc.bt.plan_nodes`) sends a
`PlanRequest` through the tree's motion interface, which must then also satisfy
`PlanningInterface`; it gets a `PlanOutcome` back at once (the solve runs inside the tick).
The BT layer never imports the planner itself: these plain types are all the two sides share.
Frame `world`, SI units (m, s, rad).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from btmg_oc.errors import BtmgError


@dataclass(frozen=True)
class BoxObstacle:
    """A solid box the tool must keep clear of: centre (3,) m, rotation (3x3, columns the
    box axes in `world`), half extents (3,) m along them."""

    centre: np.ndarray
    rotation: np.ndarray
    half: np.ndarray

    def __post_init__(self) -> None:
        c = np.asarray(self.centre, dtype=float).reshape(-1)
        R = np.asarray(self.rotation, dtype=float)
        h = np.asarray(self.half, dtype=float).reshape(-1)
        if c.size != 3 or not np.all(np.isfinite(c)):
            raise BtmgError(f"BoxObstacle.centre: expected 3 finite numbers (m), got {self.centre!r}")
        if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise BtmgError("BoxObstacle.rotation: expected a 3x3 rotation matrix")
        if h.size != 3 or not np.all(np.isfinite(h)) or np.any(h <= 0):
            raise BtmgError(f"BoxObstacle.half: expected 3 positive half extents (m), got {self.half!r}")
        object.__setattr__(self, "centre", c)
        object.__setattr__(self, "rotation", R.copy())
        object.__setattr__(self, "half", h)

    def vertices(self) -> np.ndarray:
        """The 8 corners (8, 3), m, `world`."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return self.centre + (signs * self.half) @ self.rotation.T

    def raised(self, height: float) -> BoxObstacle:
        """The box with its top face (highest along world z) moved up by `height` m (the
        bottom stays): how a planner keeps extra room above an obstacle."""
        if height == 0.0:
            return self
        axis = int(np.argmax(np.abs(self.rotation[2, :])))
        half = self.half.copy()
        half[axis] += 0.5 * height
        return BoxObstacle(self.centre + np.array([0.0, 0.0, 0.5 * height]), self.rotation, half)


@dataclass(frozen=True)
class PlanRequest:
    """What a node asks the planner for. Frame `world`.

    goal: the TCP's final position (3,) m (the tool pointing down, at rest).
    vias: positions (k, 3) m the TCP passes within `via_tolerance` of, in order.
    obstacles: boxes the tool's collision box keeps `clearance` (m) away from.
    floor: height (m) the tool stays above (the table top).
    time_weight: weight of the motion's duration (per s) against its smoothness (the
        integral of squared jerk, normalised by the jerk limits) in the cost.
    max_solve_time: wall-clock budget of the solve (s); past it the plan fails.
    """

    goal: np.ndarray
    vias: tuple[np.ndarray, ...] = ()
    obstacles: tuple[BoxObstacle, ...] = ()
    clearance: float = 0.05
    floor: float = 0.0
    time_weight: float = 1.0
    via_tolerance: float = 0.01
    max_solve_time: float = 1.0
    label: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        goal = np.asarray(self.goal, dtype=float).reshape(-1)
        if goal.size != 3 or not np.all(np.isfinite(goal)):
            raise BtmgError(f"PlanRequest.goal: expected 3 finite numbers (m), got {self.goal!r}")
        vias = tuple(np.asarray(v, dtype=float).reshape(-1) for v in self.vias)
        if any(v.size != 3 or not np.all(np.isfinite(v)) for v in vias):
            raise BtmgError("PlanRequest.vias: expected points of 3 finite numbers (m)")
        if not all(isinstance(b, BoxObstacle) for b in self.obstacles):
            raise BtmgError("PlanRequest.obstacles: expected BoxObstacle entries")
        for name in ("clearance", "time_weight", "via_tolerance", "max_solve_time"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0) or (name == "max_solve_time" and value <= 0):
                raise BtmgError(f"PlanRequest.{name}: expected a non-negative finite number, got {value!r}")
        if not np.isfinite(self.floor):
            raise BtmgError(f"PlanRequest.floor: expected a finite height (m), got {self.floor!r}")
        object.__setattr__(self, "goal", goal)
        object.__setattr__(self, "vias", vias)
        object.__setattr__(self, "obstacles", tuple(self.obstacles))


@dataclass(frozen=True)
class PlanOutcome:
    """The planner's answer: success, and on failure a sentence saying why (`reason`).
    duration: the planned motion's length (s); solve_time: wall time of the solve (s);
    min_clearance: the planned least tool-obstacle distance (m, inf without obstacles)."""

    success: bool
    reason: str = ""
    duration: float = 0.0
    solve_time: float = 0.0
    min_clearance: float = float("inf")


@runtime_checkable
class PlanningInterface(Protocol):
    """A motion interface that can also execute optimal-control plans."""

    def plan_motion(self, request: PlanRequest) -> PlanOutcome:
        """Plan from the robot's current state to `request.goal` and start executing it;
        on failure keep the robot where it is (no motion toward the goal)."""
        ...

    def plan_active(self) -> bool:
        """True while a plan's motion is still being executed."""
        ...
