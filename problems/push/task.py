"""Push task: push a right-angled triangular prism from a start pose to a goal pose.

Paper section V ("Push task"); docs/tasks/push.md. Frames: `world` (z up, table top z = 0;
the robot's base where `[robots.<name>]` puts it, the iiwa's at the origin). The object frame
has its origin at the centroid of the triangular footprint, half-way up the prism, its x axis
along the 0.30 m leg and its y axis along the 0.15 m leg; the object's *position* is that
origin's (x, y) in `world`, its *orientation* the frame's rotation. Start and goal orientations are fixed (yaw from
`[region]`); v = (start_x, start_y, goal_x, goal_y) with the start in a circle and the goal in
a triangle; θ = the push vector's start and goal offsets from the object's start and goal
(paper Figure 2). Everything numeric comes from `config.toml`; docs/tasks/push.md explains it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from btmg_oc.bt import Blackboard
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.bt.xml_loader import read_document
from btmg_oc.errors import BtmgError
from btmg_oc.sim.episode import EpisodeResult
from btmg_oc.sim.scene import Box, FreeBody, Friction, Prism, Scene, Table
from btmg_oc.tasks.base import Shift, Task
from btmg_oc.tasks.config import ConfigTable

OBJECT = "prism"
DOMAIN_EPS = 1e-9  # m, slack of the domain checks for points on a region's boundary


def _friction(table: ConfigTable) -> Friction:
    """The `friction = { static = ..., dynamic = ... }` entry of a table."""
    spec = table.table("friction")
    static = spec.number("static", positive=True)
    dynamic = spec.number("dynamic", positive=True)
    if dynamic > static:
        raise BtmgError(f"{spec.where}: expected dynamic <= static, got {dynamic:g} > {static:g}")
    return Friction(static, dynamic)


def yaw_quaternion(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by `yaw` rad about world z."""
    return np.array([np.cos(0.5 * yaw), 0.0, 0.0, np.sin(0.5 * yaw)])


def orientation_error(quaternion: np.ndarray, goal_yaw: float) -> float:
    """Angle (rad, in [0, pi]) of the rotation between a pose (quaternion w, x, y, z) and the
    goal orientation (yaw about world z): the full 3-D angular distance, so a tilt counts."""
    q = np.asarray(quaternion, dtype=float)
    q = q / np.linalg.norm(q)
    dot = abs(float(np.dot(q, yaw_quaternion(goal_yaw))))
    return float(2.0 * np.arccos(min(1.0, dot)))


def composite_object(table: ConfigTable) -> tuple[Prism, float, np.ndarray, np.ndarray]:
    """(footprint prism, mass kg, centre of mass m, inertia about the COM kg*m^2), all in the
    object frame, of a uniform prism body with a box insert (config table [object])."""
    where = table.where
    a, b = table.vector("legs", 2, "m")
    h = table.number("height", positive=True)
    if not (a > 0 and b > 0):
        raise BtmgError(f"{where}.legs: expected two positive lengths (m), got {[a, b]}")
    # Right angle at the origin of the leg frame; shift so that the footprint centroid is the
    # object frame's origin.
    c = np.array([a / 3.0, b / 3.0])
    prism = Prism(tuple((float(x), float(y)) for x, y in np.array([[0.0, 0.0], [a, 0.0], [0.0, b]]) - c), h)
    m_body = table.number("body_mass", positive=True)
    m_ins = table.number("insert_mass", positive=True)
    size = table.vector("insert_size", 3, "m")
    p_ins = table.vector("insert_center", 3, "m")
    # The insert must lie inside the prism: its 8 corners in the footprint and the height.
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size / 2 + p_ins
    uv = (corners[:, :2] + c) / [a, b]
    if np.any(size <= 0) or np.any(uv < 0) or np.any(uv.sum(axis=1) > 1) or np.any(np.abs(corners[:, 2]) > h / 2):
        raise BtmgError(
            f"{where}.insert_center / insert_size: expected a box inside the prism, "
            f"got centre {p_ins.tolist()} size {size.tolist()}"
        )
    mass = m_body + m_ins
    com = m_ins * p_ins / mass  # the body's own centre of mass is the origin

    def shifted(I: np.ndarray, m: float, d: np.ndarray) -> np.ndarray:  # parallel-axis theorem
        return I + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))

    inertia = shifted(m_body * prism.unit_inertia(), m_body, -com) + shifted(
        m_ins * Box(tuple(size)).unit_inertia(), m_ins, p_ins - com
    )
    return prism, mass, com, inertia


class PushTask(Task):
    """Push the skewed triangular prism from its start (circle) to its goal (triangle)."""

    name = "push"
    report_metrics = ("position_error_m", "orientation_error_deg")

    def __init__(self, config: Mapping[str, object], directory: Path) -> None:
        root = ConfigTable.of_task(config, self.name)
        region = root.table("region")
        self.start_center = region.vector("start_center", 2, "m")
        self.start_radius = 0.5 * region.number("start_diameter", positive=True)
        tri = region.vector("goal_triangle", 6, "m").reshape(3, 2)
        e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
        if not e1[0] * e2[1] - e1[1] * e2[0] > 0:
            raise BtmgError(
                f"{region.where}.goal_triangle: expected three counter-clockwise vertices of a non-degenerate triangle"
            )
        self.goal_triangle = tri
        self.start_yaw = region.number("start_yaw")
        self.goal_yaw = region.number("goal_yaw")
        obj = root.table("object")
        self.prism, self.object_mass, self.object_com, self.object_inertia = composite_object(obj)
        self.object_friction = _friction(obj)
        self.table_friction = _friction(root.table("table"))
        tree_cfg = root.table("tree")
        self.approach_height = tree_cfg.number("approach_height", positive=True)
        self.push_height = tree_cfg.number("push_height", positive=True)
        self.retreat_height = tree_cfg.number("retreat_height", positive=True)
        rew = root.table("reward")
        self.position_weight = rew.number("position_weight", positive=True)
        self.orientation_weight = rew.number("orientation_weight", positive=True)
        self.position_width = rew.number("position_width", positive=True)
        self.orientation_width = rew.number("orientation_width", positive=True)
        feas = root.table("feasibility")
        self.max_position_error = feas.number("max_position_error", positive=True)
        self.max_orientation_error = feas.number("max_orientation_error", positive=True)
        super().__init__(config, directory)
        names = ("start_x", "start_y", "goal_x", "goal_y")
        if self.variation_space.names != names:
            raise BtmgError(f"{root.where} [variation]: expected the entries {', '.join(names)} in this order")
        if self.parameter_space.dim != 4:
            raise BtmgError(f"{root.where} [theta]: expected 4 entries (start and goal offsets, x and y)")
        self._check_regions_within_bounds(root.where)
        self.document = read_document(directory / "tree.xml")
        # The start joints: [robots.<name>] start_q, or the IK of its start_position.
        self.start_q = self.robot_start()

    # -- variation domain ----------------------------------------------------------------
    def _check_regions_within_bounds(self, where: str) -> None:
        lo, hi = self.variation_space.lower, self.variation_space.upper
        c, r = self.start_center, self.start_radius
        if np.any(c - r < lo[:2] - DOMAIN_EPS) or np.any(c + r > hi[:2] + DOMAIN_EPS):
            raise BtmgError(f"{where} [variation]: the bounds of start_x, start_y must contain the start circle")
        if np.any(self.goal_triangle < lo[2:] - DOMAIN_EPS) or np.any(self.goal_triangle > hi[2:] + DOMAIN_EPS):
            raise BtmgError(f"{where} [variation]: the bounds of goal_x, goal_y must contain the goal triangle")

    def barycentric(self, point: np.ndarray) -> np.ndarray:
        """(l0, l1, l2) of a point (x, y) in the goal triangle; all >= 0 inside."""
        A, B, C = self.goal_triangle
        T = np.column_stack([B - A, C - A])
        s, t = np.linalg.solve(T, np.asarray(point, dtype=float) - A)
        return np.array([1.0 - s - t, s, t])

    def check_variation_domain(self, v: np.ndarray) -> None:
        distance = float(np.linalg.norm(v[:2] - self.start_center))
        if distance > self.start_radius + DOMAIN_EPS:
            cx, cy = self.start_center
            raise BtmgError(
                f"variation[0:2] (start_x, start_y): expected a point within {self.start_radius:g} m of "
                f"({cx:g}, {cy:g}) (the start circle), got ({v[0]:g}, {v[1]:g}), {distance:.4g} m away"
            )
        lam = self.barycentric(v[2:])
        if np.any(lam < -DOMAIN_EPS):
            verts = ", ".join(f"({x:g}, {y:g})" for x, y in self.goal_triangle)
            raise BtmgError(
                f"variation[2:4] (goal_x, goal_y): expected a point in the goal triangle {verts}, "
                f"got ({v[2]:g}, {v[3]:g})"
            )

    def variation_from_unit(self, u: np.ndarray) -> np.ndarray:
        """Unit-cube samples (n, 4) to v: (u0, u1) to the start circle by r = R sqrt(u0),
        phi = 2 pi u1, and (u2, u3) to the goal triangle by folding the unit square along its
        diagonal; both maps preserve area, so uniform samples stay uniform."""
        u = np.atleast_2d(np.asarray(u, dtype=float))
        r = self.start_radius * np.sqrt(u[:, 0])
        phi = 2.0 * np.pi * u[:, 1]
        start = self.start_center + np.c_[r * np.cos(phi), r * np.sin(phi)]
        s, t = u[:, 2].copy(), u[:, 3].copy()
        fold = s + t > 1.0
        s[fold], t[fold] = 1.0 - s[fold], 1.0 - t[fold]
        A, B, C = self.goal_triangle
        goal = A + s[:, None] * (B - A) + t[:, None] * (C - A)
        v = np.c_[start, goal]
        return np.clip(v, self.variation_space.lower, self.variation_space.upper)

    # -- scene, tree, score ----------------------------------------------------------------
    def object_body(self, position: np.ndarray, yaw: float) -> FreeBody:
        return FreeBody(
            OBJECT,
            self.prism,
            mass=self.object_mass,
            position=(float(position[0]), float(position[1]), 0.5 * self.prism.height),
            rpy=(0.0, 0.0, float(yaw)),
            com=tuple(float(x) for x in self.object_com),
            inertia=tuple(tuple(float(x) for x in row) for row in self.object_inertia),
            friction=self.object_friction,
        )

    def scene(self, variation: np.ndarray, shift: Shift | None = None) -> Scene:
        """The object at v's start on the table; a shift's perturbations here are all generic
        (friction, mass, centre of mass: applied by `evaluate`)."""
        v = np.asarray(variation, dtype=float)
        return Scene(
            bodies=(self.object_body(v[:2], self.start_yaw),),
            table=Table(friction=self.table_friction),
            **self.robot_scene_fields(self.start_q),
        )

    def tree(self, theta: np.ndarray, variation: np.ndarray) -> BehaviorTree:
        v = np.asarray(variation, dtype=float)
        (sx, sy), (gx, gy) = v[:2], v[2:]
        board = Blackboard(
            {
                "object_start_above": np.array([sx, sy, self.approach_height]),
                "object_start_low": np.array([sx, sy, self.push_height]),
                "object_goal_low": np.array([gx, gy, self.push_height]),
                "object_goal_above": np.array([gx, gy, self.retreat_height]),
                "push_start_offset": np.zeros(3),
                "push_goal_offset": np.zeros(3),
            }
        )
        self.parameter_space.bind(theta, board)
        return self.document.build(blackboard=board)

    def final_errors(self, pose: np.ndarray, variation: np.ndarray) -> tuple[float, float]:
        """(position error m in the table plane, orientation error deg) of a final object pose
        (x, y, z, qw, qx, qy, qz) against the goal of v."""
        pose = np.asarray(pose, dtype=float)
        position = float(np.linalg.norm(pose[:2] - np.asarray(variation, dtype=float)[2:]))
        return position, float(np.degrees(orientation_error(pose[3:], self.goal_yaw)))

    def reward_of(self, position_error: float, orientation_error_deg: float) -> float:
        """w_p exp(-d / (2 w_d^2)) + w_o exp(-alpha / (2 w_a^2)), d in m, alpha in rad (the
        shapes of SkiREIL's ObjectPositionReward / ObjectOrientationReward)."""
        alpha = np.radians(orientation_error_deg)
        return float(
            self.position_weight * np.exp(-position_error / (2.0 * self.position_width**2))
            + self.orientation_weight * np.exp(-alpha / (2.0 * self.orientation_width**2))
        )

    def feasible_of(self, position_error: float, orientation_error_deg: float, success: bool, shift: Shift) -> bool:
        return bool(
            success
            and position_error < self.max_position_error + shift.extra_position_tolerance
            and orientation_error_deg < self.max_orientation_error
        )

    def infeasibility_of(self, result) -> str | None:
        if not result.success:
            return super().infeasibility_of(result)
        extra = self.shifts[result.shift].extra_position_tolerance if result.shift in self.shifts else 0.0
        limit = self.max_position_error + extra
        reasons = []
        pos = result.metrics["position_error_m"]
        if not pos < limit:
            reasons.append(
                f"position error {1e3 * pos:.1f} mm, over its {1e3 * limit:.0f} mm limit by "
                f"{1e3 * (pos - limit):.1f} mm"
            )
        ori = result.metrics["orientation_error_deg"]
        if not ori < self.max_orientation_error:
            reasons.append(
                f"orientation error {ori:.1f} deg, over its {self.max_orientation_error:.0f} deg limit by "
                f"{ori - self.max_orientation_error:.1f} deg"
            )
        return "; ".join(reasons) or None

    def constraint(self, result) -> float:
        """<= 0 exactly when feasible: the larger of the position error beyond its limit (m)
        and the orientation error beyond its limit (scaled so that 30 deg counts as 11 mm);
        a failed tree adds 0.01. A graded value gives the BO's constraint model a slope to
        follow where a binary one is flat (with +-1, the GP sampler found no feasible θ in 120
        trials on the nominal variation, where 5 % of uniform samples are feasible)."""
        extra = self.shifts[result.shift].extra_position_tolerance if result.shift in self.shifts else 0.0
        pos = result.metrics["position_error_m"] - (self.max_position_error + extra)
        scale = self.max_position_error / self.max_orientation_error
        ori = (result.metrics["orientation_error_deg"] - self.max_orientation_error) * scale
        value = max(pos, ori)
        if not result.success:
            value = max(value, 0.0) + 0.01
        return float(value) if result.feasible else float(max(value, 1e-9))

    def aggregate_metrics(self, results) -> dict[str, float]:
        """The means over the rollouts, and the worst rollout's errors: `max_position_error_m`
        and `max_orientation_error_deg` (feasibility needs every rollout within the limits)."""
        metrics = super().aggregate_metrics(results)
        metrics["max_position_error_m"] = float(max(r.metrics["position_error_m"] for r in results))
        metrics["max_orientation_error_deg"] = float(max(r.metrics["orientation_error_deg"] for r in results))
        return metrics

    def score(
        self, episode: EpisodeResult, variation: np.ndarray, shift: Shift
    ) -> tuple[float, bool, dict[str, float]]:
        poses = episode.trace.object_poses[OBJECT]
        finite = np.flatnonzero(np.all(np.isfinite(poses), axis=1))
        if finite.size == 0:  # diverged before the first sample: nothing to score
            return 0.0, False, {"position_error_m": float("inf"), "orientation_error_deg": 180.0, "total_reward": 0.0}
        pos_err, ori_err = self.final_errors(poses[finite[-1]], variation)
        reward = self.reward_of(pos_err, ori_err)
        feasible = self.feasible_of(pos_err, ori_err, episode.success, shift)
        metrics = {"position_error_m": pos_err, "orientation_error_deg": ori_err, "total_reward": reward}
        return reward, feasible, metrics


TASK = PushTask
