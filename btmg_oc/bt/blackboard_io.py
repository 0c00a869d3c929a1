"""Trees in the BehaviorTree.CPP style: the robot's state into the blackboard before each tick,
motion goals out of it after each tick.

In BehaviorTree.CPP code of BTMGs the nodes never call the robot: a condition reads the TCP
pose from a blackboard entry the robot driver writes, an action writes the motion generator's
goal to an output port, and the program hands that entry to the motion generator. Give a
`BehaviorTree` (or `load_tree`) these two objects and a user's XML with its own node classes
runs in simulation with nothing but their registration:

    feed = RobotStateFeed(tcp_position="tcp_pos", joint_positions="q", time="t")
    sink = MotionGoalSink(position="goal_pos", rotation="goal_rot")
    tree = load_tree(xml, registry=my_nodes, feed=feed, sink=sink)

`RobotStateFeed` writes, before every tick, the entries it names (None: not written): the
TCP position (3,) m and orientation (3x3 matrix, quaternion (x, y, z, w) or roll;pitch;yaw
rad), all in `world`; the joint positions (rad) and velocities (rad/s) when the motion
interface has them (`JointStateSource`; the simulator's has); the tree clock (s).

`MotionGoalSink` reads, after every tick, the goal position ((3,) m, `world`) and optionally
the goal orientation (anything a rotation port takes: 3x3, roll;pitch;yaw, "down", "keep"),
and calls `MotionInterface.set_target` when they differ from the goal it handed over last:
writing the same goal on every tick does not restart the motion, and an entry not set yet
hands over nothing.

Trees written for another setup often read the TCP as three scalar entries in their own world
frame and write the goal the same way (the paper authors' trees read `ee_x`, `ee_y`, `ee_z`
and write `mg_trans_x`, ...). Both objects take that form without a line of glue code:

    frame = UserFrame(position=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 3.14159))  # their world in ours
    feed = RobotStateFeed(tcp_xyz=("ee_x", "ee_y", "ee_z"), frame=frame)
    sink = MotionGoalSink(position_xyz=("mg_trans_x", "mg_trans_y", "mg_trans_z"), frame=frame)

Positions and orientations are then written and read in the user's frame (`UserFrame`: where
the user's world stands in `world`, position m and roll, pitch, yaw rad).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Protocol, runtime_checkable

import numpy as np

from btmg_oc.bt.blackboard import Blackboard
from btmg_oc.bt.motion_interface import MotionInterface
from btmg_oc.bt.ports import Port, PortType
from btmg_oc.errors import BtmgError
from btmg_oc.rotations import matrix_to_quaternion, matrix_to_rpy, rpy_to_matrix

_POSITION = Port("position", PortType.VECTOR, unit="m", size=3)
_ROTATION = Port("rotation", PortType.ROTATION)


@runtime_checkable
class JointStateSource(Protocol):
    """What a motion interface offers for the joint-state entries of a `RobotStateFeed`."""

    def joint_positions(self) -> np.ndarray:
        """The measured joint positions (nq,), rad."""
        ...

    def joint_velocities(self) -> np.ndarray:
        """The measured joint velocities (nq,), rad/s."""
        ...


@dataclass(frozen=True)
class UserFrame:
    """Where a tree's own world frame stands in `world`: `position` (3,) m and `rpy` (roll,
    pitch, yaw) rad, R = Rz Ry Rx. A point p in `world` is R^T (p - position) in the user's
    frame; the default is `world` itself."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("position", "rpy"):
            value = np.asarray(getattr(self, name), dtype=float) if _numbers(getattr(self, name)) else None
            if value is None or value.shape != (3,) or not np.all(np.isfinite(value)):
                raise BtmgError(f"UserFrame.{name}: expected 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in value))

    @property
    def rotation(self) -> np.ndarray:
        return rpy_to_matrix(*self.rpy)

    def point_to_user(self, p: np.ndarray) -> np.ndarray:
        return self.rotation.T @ (np.asarray(p, dtype=float) - np.asarray(self.position))

    def point_to_world(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(self.position) + self.rotation @ np.asarray(p, dtype=float)

    def rotation_to_user(self, R: np.ndarray) -> np.ndarray:
        return self.rotation.T @ np.asarray(R, dtype=float)

    def rotation_to_world(self, R: np.ndarray) -> np.ndarray:
        return self.rotation @ np.asarray(R, dtype=float)


def _numbers(value: object) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def _bad_key(key: object) -> bool:
    return not isinstance(key, str) or not key.strip() or any(c in key for c in "{} \t\n")


def _check_keys(obj: object, where: str) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        key = getattr(obj, f.name)
        if f.name == "frame":
            if key is not None and not isinstance(key, UserFrame):
                raise BtmgError(f"{where}.frame: expected a UserFrame or None, got {type(key).__name__}")
        elif f.name.endswith("_xyz"):
            if key is not None and (
                not isinstance(key, (tuple, list)) or len(key) != 3 or any(_bad_key(k) for k in key)
            ):
                raise BtmgError(f"{where}.{f.name}: expected three blackboard keys (x, y, z) or None, got {key!r}")
            if key is not None:
                object.__setattr__(obj, f.name, tuple(key))
        elif key is not None and _bad_key(key):
            raise BtmgError(f"{where}.{f.name}: expected a blackboard key (a name without braces) or None, got {key!r}")


def _from_mapping(cls, values: Mapping[str, object], where: str):
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise BtmgError(f"{where}: unknown entry {unknown[0]!r}; expected some of {', '.join(sorted(known))}")
    given = {k: (None if v in ("", None) else v) for k, v in values.items()}
    if isinstance(given.get("frame"), Mapping):  # a config table {position = [...], rpy = [...]}
        frame = dict(given["frame"])
        extra = sorted(set(frame) - {"position", "rpy"})
        if extra:
            raise BtmgError(f"{where}.frame: unknown entry {extra[0]!r}; expected position and rpy")
        given["frame"] = UserFrame(**frame)
    return cls(**given)


@dataclass(frozen=True)
class RobotStateFeed:
    """Blackboard keys the robot's state is written to before every tick (None: not written).

    tcp_position: (3,) m, `world`. tcp_rotation: 3x3 (columns the TCP axes in `world`).
    tcp_quaternion: (x, y, z, w), w >= 0. tcp_rpy: (roll, pitch, yaw) rad, R = Rz Ry Rx.
    tcp_xyz: three keys the TCP position is written to as scalars (x, y, z), m.
    joint_positions, joint_velocities: (nq,) rad and rad/s. time: the tree clock, s.
    frame: the tree's own world (`UserFrame`); the TCP entries are then in it, not in `world`.
    """

    tcp_position: str | None = "tcp_position"
    tcp_rotation: str | None = "tcp_rotation"
    tcp_quaternion: str | None = None
    tcp_rpy: str | None = None
    joint_positions: str | None = None
    joint_velocities: str | None = None
    time: str | None = "time"
    tcp_xyz: tuple[str, str, str] | None = None
    frame: UserFrame | None = None

    def __post_init__(self) -> None:
        _check_keys(self, "RobotStateFeed")

    @classmethod
    def from_mapping(cls, values: Mapping[str, object], where: str = "feed") -> RobotStateFeed:
        """From a config table {field: key} (an empty key: not written); errors name `where`."""
        return _from_mapping(cls, values, where)

    def write(self, board: Blackboard, motion: MotionInterface | None, now: float) -> None:
        """Write the entries for a tick at tree time `now` (s)."""
        if self.time is not None:
            board.set(self.time, float(now))
        wants_pose = any(
            k is not None
            for k in (self.tcp_position, self.tcp_rotation, self.tcp_quaternion, self.tcp_rpy, self.tcp_xyz)
        )
        wants_joints = self.joint_positions is not None or self.joint_velocities is not None
        if not (wants_pose or wants_joints):
            return
        if motion is None:
            raise BtmgError("RobotStateFeed: the tree has no MotionInterface to read the robot state from")
        if wants_pose:
            p = np.array(motion.tcp_position(), dtype=float)
            if self.frame is not None:
                p = self.frame.point_to_user(p)
            if self.tcp_position is not None:
                board.set(self.tcp_position, p)
            if self.tcp_xyz is not None:
                for key, x in zip(self.tcp_xyz, p):
                    board.set(key, float(x))
            if self.tcp_rotation is not None or self.tcp_quaternion is not None or self.tcp_rpy is not None:
                R = np.array(motion.tcp_rotation(), dtype=float)
                if self.frame is not None:
                    R = self.frame.rotation_to_user(R)
                if self.tcp_rotation is not None:
                    board.set(self.tcp_rotation, R)
                if self.tcp_quaternion is not None:
                    board.set(self.tcp_quaternion, matrix_to_quaternion(R))
                if self.tcp_rpy is not None:
                    board.set(self.tcp_rpy, np.array(matrix_to_rpy(R)))
        if wants_joints:
            if not isinstance(motion, JointStateSource):
                raise BtmgError(
                    "RobotStateFeed.joint_positions / joint_velocities: the motion interface "
                    f"{type(motion).__name__} has no joint_positions() and joint_velocities()"
                )
            if self.joint_positions is not None:
                board.set(self.joint_positions, np.array(motion.joint_positions(), dtype=float))
            if self.joint_velocities is not None:
                board.set(self.joint_velocities, np.array(motion.joint_velocities(), dtype=float))


@dataclass(frozen=True)
class MotionGoalSink:
    """Blackboard keys of the motion goal, read after every tick and handed to the motion
    generator when they change. position: (3,) m in `world`. rotation: the goal orientation
    (None: no such entry; the goal keeps the current orientation target). position_xyz:
    three scalar keys (x, y, z) of the goal position instead of `position` (m; the goal is
    handed over once all three are set). frame: the tree's own world (`UserFrame`); the goal
    entries are then in it, not in `world`."""

    position: str | None = "goal_position"
    rotation: str | None = "goal_rotation"
    position_xyz: tuple[str, str, str] | None = None
    frame: UserFrame | None = None

    def __post_init__(self) -> None:
        _check_keys(self, "MotionGoalSink")
        if self.position_xyz is not None:
            object.__setattr__(self, "position", None)  # the scalar keys replace the vector entry
        elif self.position is None:
            raise BtmgError("MotionGoalSink.position: expected a blackboard key (or position_xyz), got None")

    @classmethod
    def from_mapping(cls, values: Mapping[str, object], where: str = "sink") -> MotionGoalSink:
        """From a config table {position: key, rotation: key}; errors name `where`."""
        return _from_mapping(cls, values, where)

    def read(self, board: Blackboard) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The goal (position, rotation or None) in `world` that the entries hold; None when no
        position is set."""
        if self.position_xyz is not None:
            if not all(board.has(key) for key in self.position_xyz):
                return None
            try:
                position = np.array([float(board.get(key)) for key in self.position_xyz])
            except (TypeError, ValueError):
                values = [board.get(key) for key in self.position_xyz]
                raise BtmgError(
                    f"MotionGoalSink: blackboard{list(self.position_xyz)}: expected 3 numbers, got {values}"
                ) from None
            if not np.all(np.isfinite(position)):
                raise BtmgError(f"MotionGoalSink: blackboard{list(self.position_xyz)}: expected finite numbers")
        elif not board.has(self.position):
            return None
        else:
            try:
                position = np.array(_POSITION.parse(board.get(self.position)), dtype=float)
            except BtmgError as exc:
                raise BtmgError(f"MotionGoalSink: blackboard[{self.position!r}]: {exc}") from None
        if self.frame is not None:
            position = self.frame.point_to_world(position)
        rotation = None
        if self.rotation is not None and board.has(self.rotation):
            try:
                value = _ROTATION.parse(board.get(self.rotation))
            except BtmgError as exc:
                raise BtmgError(f"MotionGoalSink: blackboard[{self.rotation!r}]: {exc}") from None
            rotation = None if value is None else np.array(value, dtype=float)
            if rotation is not None and self.frame is not None:
                rotation = self.frame.rotation_to_world(rotation)
        return position, rotation

    def apply(
        self,
        board: Blackboard,
        motion: MotionInterface | None,
        last: tuple[np.ndarray, np.ndarray | None] | None,
    ) -> tuple[np.ndarray, np.ndarray | None] | None:
        """Hand the goal to `motion` if it differs from `last` (the goal handed over before);
        returns the goal now in force."""
        goal = self.read(board)
        if goal is None or _same(goal, last):
            return last
        if motion is None:
            raise BtmgError("MotionGoalSink: the tree has no MotionInterface to hand the goal to")
        motion.set_target(goal[0].copy(), None if goal[1] is None else goal[1].copy())
        return goal


def _same(a: tuple[np.ndarray, np.ndarray | None], b: tuple[np.ndarray, np.ndarray | None] | None) -> bool:
    if b is None:
        return False
    if not np.array_equal(a[0], b[0]):
        return False
    if a[1] is None or b[1] is None:
        return a[1] is None and b[1] is None
    return bool(np.array_equal(a[1], b[1]))
