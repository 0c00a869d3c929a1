"""Where a robot's TCP reaches with the tool pointing down: a grid of TCP positions per
height, each solved by the project's IK (`InverseKinematics`, rotation "down": the tool's z
axis along -z of `world`, yaw free; within the joint limits), summarised as the reachable
x, y and radial ranges per height.

Frame `world` (the robot's `base` at its placement; table top at z = 0), units m. A point
counts as reachable when the IK meets its tolerance within `attempts` starts (the ready
posture first, then the neighbouring point's answer, then random ones): a point near the
border of the workspace may be missed with few starts, never reported falsely.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.robot.ik import InverseKinematics
from btmg_oc.robot.model import Robot

DEFAULT_HEIGHTS = (0.05, 0.15, 0.3, 0.5)  # m, TCP heights above the table (world z)
DEFAULT_STEP = 0.1  # m, grid spacing in x and y


@dataclass(frozen=True)
class HeightSlice:
    """The reachable grid points at one TCP height z (m, `world`): `x`, `y` (m) of the grid,
    `reachable` (len(y), len(x)) booleans; ranges None where no point is reachable. `radius`:
    the reachable points' distance from the base's vertical axis (m), min and max."""

    z: float
    x: np.ndarray
    y: np.ndarray
    reachable: np.ndarray

    def _points(self) -> np.ndarray:
        X, Y = np.meshgrid(self.x, self.y)
        return np.c_[X[self.reachable], Y[self.reachable]]

    @property
    def count(self) -> int:
        return int(self.reachable.sum())

    def x_range(self) -> tuple[float, float] | None:
        p = self._points()
        return None if len(p) == 0 else (float(p[:, 0].min()), float(p[:, 0].max()))

    def y_range(self) -> tuple[float, float] | None:
        p = self._points()
        return None if len(p) == 0 else (float(p[:, 1].min()), float(p[:, 1].max()))

    def radius_range(self, base_xy: Sequence[float]) -> tuple[float, float] | None:
        p = self._points()
        if len(p) == 0:
            return None
        r = np.linalg.norm(p - np.asarray(base_xy, dtype=float), axis=1)
        return float(r.min()), float(r.max())


@dataclass(frozen=True)
class Workspace:
    """The tool-down workspace of `robot_name` ("iiwa14+peg45") standing at `base_position` (m): one
    `HeightSlice` per height; `solve_time` the survey's wall time (s), `attempts` the IK
    starts per point."""

    robot_name: str
    base_position: tuple[float, float, float]
    step: float
    attempts: int
    slices: tuple[HeightSlice, ...]
    solve_time: float

    def summary(self) -> str:
        """One line per height: the reachable count, x, y and radial ranges."""
        bx, by, bz = self.base_position
        lines = [
            f"{self.robot_name}, base at [{bx:g}, {by:g}, {bz:g}] m: TCP positions reachable with the tool "
            f"down (grid step {self.step:g} m, IK with {self.attempts} start(s) per point, within the joint limits)"
        ]
        for s in self.slices:
            total = s.reachable.size
            xr, yr, rr = s.x_range(), s.y_range(), s.radius_range((bx, by))
            if xr is None:
                lines.append(f"  z = {s.z:.3f} m: none of {total} points")
                continue
            lines.append(
                f"  z = {s.z:.3f} m: {s.count:>4}/{total:<4} points; x [{xr[0]: .2f}, {xr[1]: .2f}] m, "
                f"y [{yr[0]: .2f}, {yr[1]: .2f}] m, distance from the base axis [{rr[0]:.2f}, {rr[1]:.2f}] m"
            )
        lines.append(f"surveyed in {self.solve_time:.1f} s")
        return "\n".join(lines)

    def maps(self) -> str:
        """A character map per height ('#' reachable, '.' not; rows +y at the top, columns
        +x to the right; 'B' marks the grid point nearest the base's axis)."""
        out = []
        bx, by, _ = self.base_position
        for s in self.slices:
            out.append(f"z = {s.z:.3f} m (x {s.x[0]:g} .. {s.x[-1]:g} m ->, y {s.y[-1]:g} .. {s.y[0]:g} m down)")
            i0, j0 = int(np.argmin(np.abs(s.y - by))), int(np.argmin(np.abs(s.x - bx)))
            for i in range(len(s.y) - 1, -1, -1):
                row = "".join(
                    "B" if (i, j) == (i0, j0) else ("#" if s.reachable[i, j] else ".") for j in range(len(s.x))
                )
                out.append("  " + row)
        return "\n".join(out)


def _check_heights(heights: object) -> tuple[float, ...]:
    try:
        values = tuple(float(z) for z in heights)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        values = ()
    if not values or not all(np.isfinite(values)):
        raise BtmgError(f"heights: expected one or more TCP heights (m, world z), got {heights!r}")
    return values


def tool_down_workspace(
    robot: Robot,
    heights: Sequence[float] = DEFAULT_HEIGHTS,
    step: float = DEFAULT_STEP,
    attempts: int = 3,
) -> Workspace:
    """Survey the TCP positions `robot` reaches with the tool pointing down: at each height
    (m, `world` z), the x-y grid of spacing `step` (m) over the square around the base that
    holds the IK's reach sphere, each point solved by `InverseKinematics` with `attempts`
    starts (points outside the reach sphere are refused by it at once). The radial ranges are
    measured from the vertical axis of the robot's base, where `load_robot` placed it."""
    if not (isinstance(step, int | float) and np.isfinite(step) and step > 0):
        raise BtmgError(f"step: expected a positive grid spacing (m), got {step!r}")
    if isinstance(attempts, bool) or not isinstance(attempts, int) or attempts < 1:
        raise BtmgError(f"attempts: expected a positive integer (IK starts per point), got {attempts!r}")
    zs = _check_heights(heights)
    ik = InverseKinematics(robot, max_attempts=attempts, tolerance=1e-6)
    pivot, reach = ik._pivot, ik._reach  # the IK's own reach sphere: the grid covers it
    n = int(np.ceil(reach / step))
    t0 = time.perf_counter()
    slices = []
    for z in zs:
        x = np.round(pivot[0] + step * np.arange(-n, n + 1), 10)
        y = np.round(pivot[1] + step * np.arange(-n, n + 1), 10)
        reachable = np.zeros((len(y), len(x)), dtype=bool)
        for i, yi in enumerate(y):
            warm = None  # along a row, the neighbour's answer is a good start
            for j, xj in enumerate(x):
                target = np.array([xj, yi, z])
                if np.linalg.norm(target - pivot) > reach:
                    warm = None
                    continue
                try:
                    q = ik.solve(target, "down", q0=warm).q
                except BtmgError:
                    warm = None
                    continue
                reachable[i, j] = True
                warm = q
        slices.append(HeightSlice(float(z), x, y, reachable))
    return Workspace(
        robot.name,
        tuple(float(v) for v in robot.description.base_position),  # type: ignore[arg-type]
        float(step),
        attempts,
        tuple(slices),
        time.perf_counter() - t0,
    )
