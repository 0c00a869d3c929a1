"""The one channel between tree nodes and the robot: `MotionInterface`.

The BT layer never imports the motion generator or the simulator; whoever runs the tree (the
simulator's episode loop, a test) passes an object with these three methods.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class MotionInterface(Protocol):
    """What motion-skill nodes may ask of the robot. Frame `world`, units m."""

    def tcp_position(self) -> np.ndarray:
        """The TCP position, shape (3,), m, in frame `world`."""
        ...

    def tcp_rotation(self) -> np.ndarray:
        """The TCP orientation as a 3x3 rotation matrix (columns: tcp axes in `world`)."""
        ...

    def set_target(self, position: np.ndarray, rotation: np.ndarray | None) -> None:
        """Give the Cartesian motion generator a new target: `position` (3,) m in `world`;
        `rotation` 3x3 in `world`, or None to keep the current target orientation."""
        ...
