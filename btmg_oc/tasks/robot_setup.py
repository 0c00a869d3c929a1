"""Which robot a task runs on, where it stands and how it starts: the `[robots.<name>]` tables
of a task's `config.toml`.

    robot = "iiwa14"                 # optional: run on this robot (default: the first table below)
    [robots.iiwa14]
    base_position = [0.0, 0.0, 0.0]  # m, `world`: where the arm's `base` stands
    base_rpy = [0.0, 0.0, 0.0]       # rad
    start_q = [...]                  # rad, the start joints
    [robots.panda]
    base_position = [-0.05, 0.0, 0.0]
    start_position = [0.45, 0.0, 0.25]  # m, `world`: the TCP's start, tool down, by IK
    start_q = [...]                  # rad: that IK's answer, checked at load (re-solved when off)
    posture = [...]                  # rad, the IK's preference (default: the robot's ready posture)

A task names its robot with a spec `TASK@ROBOT` (`get_task("push@panda")`, `--robot panda`);
a bare `TASK` runs on the default robot. The impedance gains come with the robot
(`robots/<name>/robot.toml` [gains]); a task's `[sim.gains]` overrides single entries.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.tasks.config import ConfigTable

DEFAULT_ROBOT = "iiwa14"
DEFAULT_TOOL = "peg45"
ROBOT_KEYS = ("tool", "base_position", "base_rpy", "start_position", "start_q", "posture")
# A start_q of the config is the start when its TCP is this close to the start pose.
_START_POSITION_TOL = 1e-3  # m
_START_ROTATION_TOL = 1e-2  # rotation-matrix entries


def split_task_spec(spec: str) -> tuple[str, str | None]:
    """("push", "panda") of "push@panda"; ("push", None) of "push"."""
    if not isinstance(spec, str):
        raise BtmgError(f"task: expected a task name (TASK or TASK@ROBOT), got {spec!r}")
    name, at, robot = spec.partition("@")
    if at and not (name and robot):
        raise BtmgError(f"task: expected TASK or TASK@ROBOT (e.g. push@panda), got {spec!r}")
    return name, (robot if at else None)


def task_spec(name: str, robot: str | None) -> str:
    """The spec of task `name` on `robot` ("push@panda"; "push" for None)."""
    return name if robot is None else f"{name}@{robot}"


def with_robot(config: Mapping[str, object], robot: str | None) -> Mapping[str, object]:
    """`config` with its robot chosen (the top-level key `robot`); unchanged for None."""
    return config if robot is None else {**config, "robot": robot}


@dataclass(frozen=True)
class RobotSetup:
    """The robot of a task: `robots/<robot>` with `tool`, its `base` at `base_position` (m)
    and `base_rpy` (rad) in `world`. The start: `start_q` (rad) as given, or, with a start pose
    (`start_position`, m, `world`, tool down; or the task's own), the IK's answer for it, with
    `posture` (rad; None: the robot's ready posture) as its preference. `default`: True when
    no robot was chosen (no `robot` key: the task's first [robots.*] table), so that its spec
    is the bare task name; a chosen robot, even that one, keeps `TASK@ROBOT`, the name it was
    asked for."""

    robot: str = DEFAULT_ROBOT
    tool: str | None = DEFAULT_TOOL
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_position: tuple[float, float, float] | None = None
    start_q: tuple[float, ...] | None = None
    posture: tuple[float, ...] | None = None
    default: bool = True

    @classmethod
    def from_config(cls, root: ConfigTable) -> RobotSetup:
        """The robot chosen by the config's `robot` key (default: its first `[robots.*]`
        table, or the iiwa 14 at the origin for a config without any)."""
        from btmg_oc.robot.description import available_robots, available_tools  # Pinocchio on first use only

        tables = root.table("robots", required=False).tables()
        default = next(iter(tables), DEFAULT_ROBOT)
        robot = root.raw("robot", default)
        robots = available_robots()
        if not isinstance(robot, str) or robot not in robots:
            raise BtmgError(f"robot: expected one of {robots}, got {robot!r}")
        if tables and robot not in tables:
            raise BtmgError(
                f"{root.where}: task {root.where.split('/')[1]!r} has no [robots.{robot}] table "
                f"(where the arm stands and how it starts); it runs on {', '.join(tables)}"
            )
        if not tables:
            return cls(robot=robot, default="robot" not in root.values)
        table = tables[robot]
        unknown = sorted(set(table.values) - set(ROBOT_KEYS))
        if unknown:
            raise BtmgError(f"{table.where}: unknown key {unknown[0]!r}; expected some of {', '.join(ROBOT_KEYS)}")
        tool = table.raw("tool", DEFAULT_TOOL)
        if tool is not None and tool not in available_tools():
            raise BtmgError(f"{table.where}.tool: expected one of {available_tools()}, got {tool!r}")

        def vec3(key: str, unit: str, default: object) -> tuple[float, float, float] | None:
            value = table.raw(key, default)
            if value is None:
                return None
            return tuple(float(x) for x in table.vector(key, 3, unit, default))  # type: ignore[return-value]

        def joints(key: str) -> tuple[float, ...] | None:
            value = table.raw(key, None)
            if value is None:
                return None
            if not (isinstance(value, list) and value and all(isinstance(x, int | float) for x in value)):
                raise BtmgError(f"{table.where}.{key}: expected a list of joint positions (rad), got {value!r}")
            return tuple(float(x) for x in value)

        return cls(
            robot=robot,
            tool=tool,
            base_position=vec3("base_position", "m", (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
            base_rpy=vec3("base_rpy", "rad", (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
            start_position=vec3("start_position", "m", None),
            start_q=joints("start_q"),
            posture=joints("posture"),
            default="robot" not in root.values,
        )

    def load(self):
        """The `Robot` (Pinocchio model) of this setup, placed as in the scene."""
        from btmg_oc.robot.model import load_robot

        return load_robot(self.robot, self.tool, self.base_position, self.base_rpy)

    def start_configuration(self, robot, position: object = None, where: str = "start_q") -> np.ndarray:
        """The start joints (rad) of `robot` (this setup's): for a start pose (`start_position`,
        else `position`, m, `world`, tool down as `ROTATION_DOWN`) the configured `start_q`
        when it reaches that pose (to 1 mm), else the IK's answer; without a start pose,
        `start_q`, else the robot's ready posture."""
        from btmg_oc.bt.ports import ROTATION_DOWN

        target = self.start_position if self.start_position is not None else position
        q = None if self.start_q is None else robot.check_q(self.start_q, where)
        if target is None:
            return robot.ready_posture if q is None else q
        target = np.asarray(target, dtype=float)
        if q is not None and robot.limits.contains(q):
            pose = robot.frame_pose(q)
            if (
                np.linalg.norm(pose.translation - target) <= _START_POSITION_TOL
                and np.abs(pose.rotation - ROTATION_DOWN).max() <= _START_ROTATION_TOL
            ):
                return q
        from btmg_oc.robot.ik import solve_ik

        settings = {} if self.posture is None else {"posture": self.posture}
        return solve_ik(robot, target, np.array(ROTATION_DOWN), **settings).q

    def scene_fields(self, q0: np.ndarray) -> dict[str, object]:
        """The `Scene` fields of this robot starting at `q0` (rad)."""
        return {
            "robot": self.robot,
            "tool": self.tool,
            "base_position": self.base_position,
            "base_rpy": self.base_rpy,
            "q0": tuple(float(x) for x in q0),
        }
