"""Obstacle avoidance with an optimal-control motion generator: the obstacle task's scene,
variations, reward and feasibility (problems/obstacle/, reused as they are), with one tree node
that plans the whole motion with IPOPT (`PlanMoveTo`, `btmg_oc.mg.ocp`) instead of three
Ruckig moves switched by thresholds. docs/tasks/obstacle-ocp.md describes it.

Config. `config.toml` here holds [theta], [nominal] theta and [ocp] (the planner's settings);
every other table ([scene], [variation], [reward], [feasibility], [shift], ...) is read from
problems/obstacle/config.toml, so the two tasks score the same scenes the same way.

Parameters theta = (clearance (m), height_bias (m), time_weight (1/s)): the plan keeps the
tool's collision box `clearance` from the obstacle box and `clearance + height_bias` above its
top, and minimises time_weight x duration + the squared jerk normalised by its limits. The
planner knows the obstacle of the nominal v (`obstacle_box(v)`); under a shift the simulated
box is the real one, as in the obstacle task.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from btmg_oc.bt import Blackboard
from btmg_oc.bt.plan_nodes import boxes_to_vector
from btmg_oc.errors import BtmgError
from btmg_oc.mg.ocp import CODEGEN_MODES, OcpPlanner, OcpSettings, OcpSolverCache
from btmg_oc.planning import BoxObstacle
from btmg_oc.tasks.config import ConfigTable
from btmg_oc.tasks.registry import load_sibling

_OBSTACLE_DIR = Path(__file__).resolve().parent.parent / "obstacle"
obstacle = load_sibling(_OBSTACLE_DIR / "task.py", "task")

# [ocp] keys read into OcpSettings (the rest of OcpSettings keeps its defaults)
_INT_KEYS = ("knots", "samples", "max_iterations")
_FLOAT_KEYS = (
    "velocity_scale",
    "max_acceleration",
    "max_jerk",
    "max_tcp_speed",
    "tilt_tolerance",
    "floor_clearance",
    "min_duration",
    "max_duration",
    "velocity_weight",
    "max_wall_time",
)


def merged_config(own: Mapping[str, object]) -> dict[str, object]:
    """The obstacle task's config with this task's tables laid over it ([nominal] key by key)."""
    try:
        base = tomllib.loads((_OBSTACLE_DIR / "config.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise BtmgError(f"problems/obstacle/config.toml: cannot read it: {exc}") from None
    merged = {**base, **own}
    merged["nominal"] = {**base.get("nominal", {}), **own.get("nominal", {})}  # type: ignore[dict-item]
    return merged


def ocp_settings(table: ConfigTable) -> tuple[OcpSettings, float]:
    """(OcpSettings, max_solve_time s) from the [ocp] table, each key checked by name."""
    known = set(_INT_KEYS) | set(_FLOAT_KEYS) | {"codegen", "max_solve_time", "warm_start"}
    unknown = sorted(set(table.values) - known)
    if unknown:
        raise BtmgError(f"{table.where}: unknown setting {unknown[0]!r}; expected some of {sorted(known)}")
    values: dict[str, object] = {}
    for key in _INT_KEYS:
        if table.has(key):
            value = table.raw(key)
            if isinstance(value, bool) or not isinstance(value, int) or value < (0 if key == "samples" else 1):
                raise BtmgError(f"{table.where}.{key}: expected an integer >= {0 if key == 'samples' else 1}")
            values[key] = value
    for key in _FLOAT_KEYS:
        if table.has(key):
            values[key] = table.number(key, positive=key not in ("floor_clearance", "velocity_weight"))
    if table.has("warm_start"):
        value = table.raw("warm_start")
        if not isinstance(value, bool):
            raise BtmgError(f"{table.where}.warm_start: expected true or false, got {value!r}")
        values["warm_start"] = value
    if table.has("codegen"):
        values["codegen"] = table.string("codegen", choices=CODEGEN_MODES)
    try:
        settings = OcpSettings(**values)  # type: ignore[arg-type]
    except BtmgError as exc:
        raise BtmgError(f"{table.where}: {exc}") from None
    return settings, table.number("max_solve_time", 1.0, positive=True)


class ObstacleOcpTask(obstacle.ObstacleTask):
    name = "obstacle-ocp"
    report_metrics = ("total_reward", "finish_time_s")

    def __init__(self, config: Mapping[str, object], directory: Path) -> None:
        super().__init__(merged_config(config), directory)
        root = ConfigTable.of_task(config, self.name)
        self.ocp_settings, self.max_solve_time = ocp_settings(root.table("ocp", required=False))
        # One planner, one solver cache for every episode of this task object, on the task's robot.
        self.planner = OcpPlanner(
            self.robot_setup.load(),
            self.robot_setup.tool,
            self.ocp_settings,
            cache=OcpSolverCache(),
        )

    def runner_options(self) -> dict[str, object]:
        return {"planner": self.planner}

    def known_obstacle(self, variation: np.ndarray) -> BoxObstacle:
        """The obstacle box the robot plans around: that of the nominal v, `world`."""
        box = self.obstacle_box(variation)
        return BoxObstacle(box.centre, box.rotation, box.half)

    def blackboard(self, theta: np.ndarray, variation: np.ndarray | None = None) -> Blackboard:
        """The tree's entries: theta bound by name, the goal, the known obstacle."""
        board = Blackboard(
            {
                "goal": self.goal.copy(),
                "goal_tolerance": self.goal_tolerance,
                "max_solve_time": self.max_solve_time,
                "obstacles": boxes_to_vector(
                    [self.known_obstacle(self.nominal_variation if variation is None else variation)]
                ),
            }
        )
        self.parameter_space.bind(theta, board)
        return board

    def tree(self, theta: np.ndarray, variation: np.ndarray):
        from btmg_oc.bt import load_tree

        th = self.check_theta(theta)
        v = self.check_variation(variation)
        return load_tree(self.tree_xml, blackboard=self.blackboard(th, v), filename=str(self.tree_file))


TASK = ObstacleOcpTask
