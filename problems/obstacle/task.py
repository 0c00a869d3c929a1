"""Obstacle avoidance (paper section V-A): the TCP moves in a vertical plane from a start point
over a box obstacle to a goal on the table; docs/tasks/obstacle.md describes it in full.

Frames. `world`: table top z = 0; the robot's base stands where `[robots.<name>]` puts it
(the iiwa's at the origin). `task`: origin at the goal
(`[scene] goal`, 0.10 m above the table), x along the motion direction (`[scene]
motion_direction`, horizontal; world +y by default), z up (world +z), y = z x x (world -x by
default). The start lies `start_distance` before the goal (task x = -0.574 m) at
`start_height` (task z = 0.048 m): the authors' obstacle skill on our table.

Variation v = (obstacle height, width along x, centre distance before the goal), m: a box
standing on the table, centred on the motion plane, `obstacle_depth` across it.
Parameters theta = (threshold_1, threshold_2, via_1_x, via_1_z, via_2_x, via_2_z), m, task
frame: switch to via 2 once the TCP is higher than threshold_1 above the goal, to the goal once
it is past task x = threshold_2 (`tree.xml`).

Score (per 20 ms trace step over the 12 s horizon): a Gaussian goal-distance term, an
inverse-square obstacle term in the exact clearance between the tool box and the obstacle box
(`geometry.py`), an inverse-square table term in the TCP's height; after success the remaining
steps are scored at the final pose, each with a finish reward. Feasible: the tree succeeded
and the clearance never fell below 40 mm, the minimum taken over the trace samples and over
the straight motion between them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from btmg_oc.bt import Blackboard, load_tree
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.errors import BtmgError
from btmg_oc.robot.description import tool_box
from btmg_oc.sim.episode import EpisodeResult
from btmg_oc.sim.scene import Box, Prop, Scene
from btmg_oc.tasks.base import Shift, Task, TaskResult
from btmg_oc.tasks.config import ConfigTable
from btmg_oc.tasks.registry import load_sibling

geometry = load_sibling(__file__, "geometry")
box_distance = geometry.box_distance
swept_min_distance = geometry.swept_min_distance

OBSTACLE_COLOR = (0.35, 0.45, 0.75, 1.0)


@dataclass(frozen=True)
class ObstacleShift:
    """How the real obstacle differs from the nominal v: size_delta (m) added to (width,
    depth, height), centre_offset (m) along the motion direction."""

    size_delta: tuple[float, float, float] = (0.0, 0.0, 0.0)
    centre_offset: float = 0.0

    @classmethod
    def from_table(cls, table: ConfigTable) -> ObstacleShift:
        unknown = sorted(set(table.values) - {"size_delta", "centre_offset"})
        if unknown:
            raise BtmgError(f"{table.where}: unknown setting {unknown[0]!r}; expected size_delta, centre_offset")
        dx, dy, dz = (float(x) for x in table.vector("size_delta", 3, "m", default=(0.0, 0.0, 0.0)))
        return cls((dx, dy, dz), table.number("centre_offset", 0.0))


@dataclass(frozen=True)
class ObstacleBox:
    """The obstacle as placed in `world`: centre (m), rotation (columns: task x, y, z axes),
    half extents (m) along them."""

    centre: np.ndarray
    rotation: np.ndarray
    half: np.ndarray


class ObstacleTask(Task):
    name = "obstacle"
    report_metrics = ("total_reward", "finish_time_s")

    def __init__(self, config: Mapping[str, object], directory: Path) -> None:
        super().__init__(config, directory)
        root = ConfigTable.of_task(config, self.name)
        scene, rw = root.table("scene"), root.table("reward")
        self.goal = scene.vector("goal", 3, "m")
        direction = scene.vector("motion_direction", 3)
        self.start_distance = scene.number("start_distance", positive=True)
        self.start_height = scene.number("start_height")
        self.obstacle_depth = scene.number("obstacle_depth", positive=True)
        self.goal_tolerance = scene.number("goal_tolerance", positive=True)
        self.goal_weight = rw.number("goal_weight", non_negative=True)
        self.goal_sigma = rw.number("goal_sigma", positive=True)
        self.obstacle_weight = rw.number("obstacle_weight", non_negative=True)
        self.obstacle_offset = rw.number("obstacle_offset", positive=True)
        self.table_weight = rw.number("table_weight", non_negative=True)
        self.table_offset = rw.number("table_offset", positive=True)
        self.finish_reward = rw.number("finish_reward")
        self.min_clearance = root.table("feasibility").number("min_clearance", non_negative=True)
        if abs(direction[2]) > 1e-9 or np.linalg.norm(direction) < 1e-9:
            raise BtmgError(f"{scene.where}.motion_direction: expected a horizontal vector, got {direction.tolist()}")
        # Task frame axes in world.
        self.ex = direction / np.linalg.norm(direction)
        self.ez = np.array([0.0, 0.0, 1.0])
        self.ey = np.cross(self.ez, self.ex)
        self.frame = np.column_stack([self.ex, self.ey, self.ez])  # task -> world rotation
        self.start = self.to_world(-self.start_distance, self.start_height)
        self.obstacle_shifts = {
            name: ObstacleShift.from_table(t)
            for name, t in root.table("obstacle_shift", required=False).tables().items()
        }
        unknown = sorted(set(self.obstacle_shifts) - set(self.shifts))
        if unknown:
            raise BtmgError(
                f"{root.where} [obstacle_shift.{unknown[0]}]: expected a [shift.{unknown[0]}] table beside it"
            )
        # The tool's collision box in the tcp frame (the 45 mm peg: it extends 0.10 m from the
        # tcp, the centre of its tip face, along -z of tcp).
        self.tool = tool_box(self.robot_setup.tool)
        # The start joints: the robot's configured start_q when it reaches the start pose, else IK.
        self.start_q = self.robot_start()
        self.tree_file = directory / "tree.xml"
        self.tree_xml = self.tree_file.read_text()
        # the nominal reference must be feasible; checked by the tests, not at load (it costs an episode)

    # -- frames ------------------------------------------------------------------------
    def to_world(self, x: float, z: float) -> np.ndarray:
        """The world point (m) of task-frame coordinates (x, 0, z) (in the motion plane)."""
        return self.goal + x * self.ex + z * self.ez

    def to_task(self, points: np.ndarray) -> np.ndarray:
        """Task-frame coordinates (..., 3) of world points (..., 3)."""
        return (np.asarray(points, dtype=float) - self.goal) @ self.frame

    # -- the scene ---------------------------------------------------------------------
    def obstacle_box(self, variation: object, shift: ObstacleShift | None = None) -> ObstacleBox:
        """The obstacle of variation v in `world` (with `shift`: the real one)."""
        height, width, position = self.check_variation(variation)
        s = shift or ObstacleShift()
        size = np.array([width, self.obstacle_depth, height]) + np.asarray(s.size_delta)
        centre = self.goal + (-position + s.centre_offset) * self.ex
        centre[2] = 0.5 * size[2]  # standing on the table (z = 0)
        return ObstacleBox(centre, self.frame.copy(), 0.5 * size)

    def robot_start_position(self) -> np.ndarray:
        """The start pose (m, `world`), tool down: the robot's start joints are its IK."""
        return self.start

    def scene(self, variation: np.ndarray, shift: Shift | None = None) -> Scene:
        """The table-less scene of v: the obstacle box (the real one under `shift`) and the
        robot at its start configuration."""
        box = self.obstacle_box(variation, self.obstacle_shift_for(shift))
        yaw = math.atan2(self.ex[1], self.ex[0])
        prop = Prop(
            "obstacle",
            Box(tuple(float(x) for x in 2 * box.half)),
            tuple(float(x) for x in box.centre),
            rpy=(0.0, 0.0, yaw),
            color=OBSTACLE_COLOR,
        )
        return Scene(props=(prop,), **self.robot_scene_fields(self.start_q))

    # -- the tree ----------------------------------------------------------------------
    def blackboard(self, theta: np.ndarray) -> Blackboard:
        """The tree's entries: theta bound by name, the via points in world computed from it."""
        board = Blackboard(
            {
                "goal": self.goal.copy(),
                "motion_direction": self.ex.copy(),
                "goal_tolerance": self.goal_tolerance,
            }
        )
        self.parameter_space.bind(theta, board)
        for via in ("via_1", "via_2"):
            board.set(via, self.to_world(float(board.get(f"{via}_x")), float(board.get(f"{via}_z"))))
        return board

    def tree(self, theta: np.ndarray, variation: np.ndarray) -> BehaviorTree:
        th = self.check_theta(theta)
        self.check_variation(variation)
        return load_tree(self.tree_xml, blackboard=self.blackboard(th), filename=str(self.tree_file))

    # -- scoring -----------------------------------------------------------------------
    def obstacle_shift_for(self, shift: Shift | None) -> ObstacleShift:
        """The obstacle part of a shift: that of the configured shift that is `shift` (the
        object `evaluate` passes on), else of the first whose `Shift` equals it. By identity
        first, because "reality-no-geometry" has reality's `Shift` without its obstacle part."""
        if shift is None:
            return ObstacleShift()
        for name, s in self.shifts.items():
            if s is shift:
                return self.obstacle_shifts.get(name, ObstacleShift())
        for name, s in self.shifts.items():
            if s == shift and name in self.obstacle_shifts:
                return self.obstacle_shifts[name]
        return ObstacleShift()

    def tool_boxes(self, tcp_position: np.ndarray, tcp_rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centres (N, 3) and rotations (N, 3, 3) of the peg box at each sample."""
        R = np.asarray(tcp_rotation, dtype=float)
        return np.asarray(tcp_position, dtype=float) + R @ self.tool.centre, R

    def clearances(self, tcp_position: np.ndarray, tcp_rotation: np.ndarray, box: ObstacleBox) -> np.ndarray:
        """Exact signed distance (m) from the peg to the obstacle at each sample."""
        centres, R = self.tool_boxes(tcp_position, tcp_rotation)
        return box_distance(centres, R, self.tool.half, box.centre, box.rotation, box.half)

    def min_clearance_of(
        self, tcp_position: np.ndarray, tcp_rotation: np.ndarray, box: ObstacleBox
    ) -> tuple[float, np.ndarray]:
        """(least clearance over the samples and the straight motion between them, per-sample
        clearances). Between samples k and k+1 the peg translates along the chord with sample
        k's rotation; the clearance is convex along it, and is searched only where the
        Lipschitz bound (d_k + d_k+1 - |chord|) / 2 could undercut the sampled minimum."""
        d = self.clearances(tcp_position, tcp_rotation, box)
        least = float(d.min())
        if d.size < 2 or least < 0.0:
            return least, d
        centres, R = self.tool_boxes(tcp_position, tcp_rotation)
        chord = np.linalg.norm(np.diff(centres, axis=0), axis=1)
        bound = 0.5 * (d[:-1] + d[1:] - chord)
        k = np.flatnonzero(bound < least)
        if k.size:
            swept = swept_min_distance(
                centres[k], centres[k + 1], R[k], self.tool.half, box.centre, box.rotation, box.half
            )
            least = min(least, float(swept.min()))
        return least, d

    def step_rewards(
        self, tcp_position: np.ndarray, clearance: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(goal term, obstacle term, table term) per sample; the table term uses the TCP's
        height above the table top (z = 0), the tool pointing down."""
        p = np.asarray(tcp_position, dtype=float)
        dist2 = np.sum((p - self.goal) ** 2, axis=-1)
        goal = self.goal_weight * np.exp(-0.5 * dist2 / self.goal_sigma**2)
        obstacle = -self.obstacle_weight / (np.maximum(clearance, 0.0) + self.obstacle_offset) ** 2
        table = -self.table_weight / (np.maximum(p[..., 2], 0.0) + self.table_offset) ** 2
        return goal, obstacle, table

    def score(
        self, episode: EpisodeResult, variation: np.ndarray, shift: Shift
    ) -> tuple[float, bool, dict[str, float]]:
        trace = episode.trace
        box = self.obstacle_box(variation, self.obstacle_shift_for(shift))
        p = np.asarray(trace.tcp_position, dtype=float)
        least, d = self.min_clearance_of(p, trace.tcp_rotation, box)
        goal, obstacle, table = self.step_rewards(p, d)
        per_step = goal + obstacle + table
        steps = int(round(self.duration / self.sim_config.tree_period))
        reward = float(per_step[1:].sum())  # the steps after t = 0
        if episode.success:
            # The arm holds the goal pose for the rest of the horizon (the simulation stops
            # at success), each of those steps also earning the finish reward.
            reward += max(steps - (len(per_step) - 1), 0) * (float(per_step[-1]) + self.finish_reward)
        goal_distance = float(np.linalg.norm(p[-1] - self.goal))
        feasible = bool(episode.success and least >= self.min_clearance)
        finish = float(episode.finish_time) if episode.success and episode.finish_time is not None else self.duration
        metrics = {
            "total_reward": reward,
            "finish_time_s": finish,
            "min_clearance_m": least,
            "goal_distance_m": goal_distance,
        }
        return reward, feasible, metrics

    def infeasibility_of(self, result: TaskResult) -> str | None:
        if not result.success:
            return super().infeasibility_of(result)
        least = result.metrics["min_clearance_m"]
        if least < self.min_clearance:
            return (
                f"clearance {1e3 * least:.1f} mm from the obstacle, under its {1e3 * self.min_clearance:.0f} mm "
                f"limit by {1e3 * (self.min_clearance - least):.1f} mm"
            )
        return None

    def constraint(self, result: TaskResult) -> float:
        """<= 0 feasible: min_clearance - clearance (m) on success; otherwise the clearance
        shortfall plus the final distance beyond the goal tolerance plus 0.01 (> 0)."""
        shortfall = self.min_clearance - result.metrics["min_clearance_m"]
        if result.success:
            return float(shortfall)
        beyond = max(result.metrics["goal_distance_m"] - self.goal_tolerance, 0.0)
        return float(max(shortfall, 0.0) + beyond + 0.01)


TASK = ObstacleTask
