"""Helpers to test trees without a robot: scripted leaves and a point-mass MotionInterface."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from py_trees.common import Status

from btmg_oc.bt.node import ActionNode
from btmg_oc.errors import BtmgError
from btmg_oc.validation import as_vector

_SHORT = {"S": Status.SUCCESS, "F": Status.FAILURE, "R": Status.RUNNING}


def _as_status(item: Status | str) -> Status:
    if isinstance(item, Status) and item != Status.INVALID:
        return item
    if isinstance(item, str) and item.upper() in _SHORT:
        return _SHORT[item.upper()]
    raise BtmgError(f"script: expected SUCCESS, FAILURE, RUNNING or 'S', 'F', 'R', got {item!r}")


class ScriptedAction(ActionNode):
    """An action that returns the statuses of `script`, one per tick (the last repeats).

    Counts `ticks`, `starts` (initialise: ticked while not RUNNING) and `halts` (stopped with
    INVALID while RUNNING); appends "tick:<name>" / "halt:<name>" to `log` when given, so
    tests can check the order of events across nodes.
    """

    def __init__(self, name: str, script: Iterable[Status | str] | str, log: list[str] | None = None) -> None:
        super().__init__(name)
        items = list(script)  # a string gives its letters
        if not items:
            raise BtmgError("script: expected at least one status")
        self.script: list[Status] = [_as_status(s) for s in items]
        self.log = log
        self.ticks = 0
        self.starts = 0
        self.halts = 0

    def initialise(self) -> None:
        self.starts += 1

    def update(self) -> Status:
        status = self.script[min(self.ticks, len(self.script) - 1)]
        self.ticks += 1
        if self.log is not None:
            self.log.append(f"tick:{self.name}")
        return status

    def on_halt(self) -> None:
        self.halts += 1
        if self.log is not None:
            self.log.append(f"halt:{self.name}")


class PointMotion:
    """A `MotionInterface` whose TCP is a point moving straight to the target at `speed`
    (m/s) each time `step(dt)` is called. Frame `world`, m. Records every `set_target`."""

    def __init__(
        self, start: Sequence[float] | np.ndarray, speed: float = 0.5, rotation: np.ndarray | None = None
    ) -> None:
        self.position = as_vector(start, 3, "start", "m").copy()
        if not speed > 0:
            raise BtmgError(f"speed: expected a value > 0 (m/s), got {speed!r}")
        self.speed = float(speed)
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        self.target = self.position.copy()
        self.targets: list[tuple[np.ndarray, np.ndarray | None]] = []

    def tcp_position(self) -> np.ndarray:
        return self.position.copy()

    def tcp_rotation(self) -> np.ndarray:
        return self.rotation.copy()

    def set_target(self, position: np.ndarray, rotation: np.ndarray | None) -> None:
        self.target = as_vector(position, 3, "position", "m").copy()
        if rotation is not None:
            self.rotation = np.asarray(rotation, dtype=float).copy()  # reached at once
        self.targets.append((self.target.copy(), None if rotation is None else self.rotation.copy()))

    def step(self, dt: float) -> None:
        delta = self.target - self.position
        dist = float(np.linalg.norm(delta))
        reach = self.speed * dt
        self.position = self.target.copy() if dist <= reach else self.position + delta * (reach / dist)
