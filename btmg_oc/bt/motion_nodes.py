"""Motion-skill nodes: TCP conditions and the `MoveTo` action that sets the motion target.

They talk to the robot only through the tree's `MotionInterface`. All positions, points and
directions are in frame `world`, in m; rotations as in `btmg_oc.bt.ports` (PortType.ROTATION).
Comparisons are strict for the half-space conditions (at exactly the threshold neither
`TcpAbove` nor `TcpBelow` holds) and inclusive for distances and angles (`TcpNear`,
`MoveTo.tolerance`, `MoveTo.rotation_tolerance`).
"""

from __future__ import annotations

import math

import numpy as np
from py_trees.common import Status

from btmg_oc.bt.node import CLOCK_EPS, ActionNode, BtNode, ConditionNode
from btmg_oc.bt.ports import PortType, input_port, output_port


def tcp_position(node: BtNode) -> np.ndarray:
    """The TCP position (3,) m in `world`, checked: a bad interface fails loudly, by name."""
    if node.tree.motion is None:
        raise node.error("needs a MotionInterface; pass motion= to BehaviorTree / load_tree")
    p = node.tree.tcp_position()
    if p.shape != (3,) or not math.isfinite(p[0] + p[1] + p[2]):  # a sum is NaN/inf if any is
        raise node.error(f"MotionInterface.tcp_position(): expected 3 finite values (m), got {p!r}")
    return p


def _tcp_rotation(node: BtNode) -> np.ndarray:
    """The TCP orientation (3x3, columns the TCP axes in `world`), checked like the position."""
    R = np.asarray(node.motion.tcp_rotation(), dtype=float)
    if R.shape != (3, 3) or not math.isfinite(float(R.sum())):
        raise node.error(f"MotionInterface.tcp_rotation(): expected a finite 3x3 rotation matrix, got {R!r}")
    return R


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """The angle (rad, in [0, pi]) of the rotation between two orientations given in the same
    frame: the angle of R_b R_a^T (equal to that of R_a^T R_b, so it does not depend on the
    frame the difference is expressed in). atan2 of the sine and cosine, accurate near 0 and pi."""
    E = R_b @ R_a.T
    sin = 0.5 * math.sqrt((E[2, 1] - E[1, 2]) ** 2 + (E[0, 2] - E[2, 0]) ** 2 + (E[1, 0] - E[0, 1]) ** 2)
    cos = 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)
    return math.atan2(sin, cos)


def _float(node: BtNode, port: str, minimum: float | None = None) -> float:
    value = float(node.get_input(port))  # type: ignore[arg-type]
    if minimum is not None and not value >= minimum:
        raise node.error(f"port {port!r}: expected a value >= {minimum:g}, got {value:g}")
    return value


class _HalfSpace(ConditionNode):
    """Signed distance of the TCP along `axis`, measured from `origin`, vs `threshold`."""

    PORTS = (
        input_port(
            "axis",
            PortType.DIRECTION,
            default="z",
            description="direction in `world` along which the distance is measured",
        ),
        input_port("threshold", PortType.FLOAT, unit="m", description="signed distance from `origin` along `axis`"),
        input_port(
            "origin",
            PortType.VECTOR,
            unit="m",
            default="0;0;0",
            size=3,
            description="point in `world` the distance is measured from",
        ),
    )

    def signed_distance(self) -> float:
        """(p_tcp - origin) . axis, m."""
        axis = self.get_input("axis")
        origin = self.get_input("origin")
        return float(np.dot(tcp_position(self) - origin, axis))  # type: ignore[operator]


class TcpAbove(_HalfSpace):
    """SUCCESS when (p_tcp - origin) . axis > threshold (m), e.g. axis="z": higher than."""

    def check(self) -> bool:
        return self.signed_distance() > _float(self, "threshold")


class TcpBelow(_HalfSpace):
    """SUCCESS when (p_tcp - origin) . axis < threshold (m), e.g. axis="y": before y = t."""

    def check(self) -> bool:
        return self.signed_distance() < _float(self, "threshold")


class TcpPast(ConditionNode):
    """SUCCESS when the TCP lies more than `threshold` (m) beyond the plane through `point`
    with normal `direction`: (p_tcp - point) . direction > threshold."""

    PORTS = (
        input_port("point", PortType.VECTOR, unit="m", size=3, description="a point of the reference plane, `world`"),
        input_port(
            "direction", PortType.DIRECTION, description="the plane's normal, pointing to the side that counts as past"
        ),
        input_port("threshold", PortType.FLOAT, unit="m", default=0.0, description="how far past the plane"),
    )

    def signed_distance(self) -> float:
        """(p_tcp - point) . direction, m."""
        point = self.get_input("point")
        direction = self.get_input("direction")
        return float(np.dot(tcp_position(self) - point, direction))  # type: ignore[operator]

    def check(self) -> bool:
        return self.signed_distance() > _float(self, "threshold")


class TcpNear(ConditionNode):
    """SUCCESS when |p_tcp - point| <= distance (m)."""

    PORTS = (
        input_port("point", PortType.VECTOR, unit="m", size=3, description="`world`"),
        input_port("distance", PortType.FLOAT, unit="m", description="radius, >= 0"),
    )

    def check(self) -> bool:
        point = self.get_input("point")
        distance = _float(self, "distance", minimum=0.0)
        offset = tcp_position(self) - point  # type: ignore[operator]
        return float(np.linalg.norm(offset)) <= distance


class MoveTo(ActionNode):
    """Send the motion generator to `position + offset` and wait until the TCP gets there.

    On the first tick of an activation the target (and `rotation`, unless "keep") is given to
    `MotionInterface.set_target`; the ports are read then, not again while it runs. Then:
    SUCCESS once the TCP has arrived; FAILURE if that has not happened `timeout` s of tree
    time after the start; RUNNING otherwise. Arrival is |p_tcp - target| <= tolerance (m,
    `world`), and by default only the position counts. With `rotation_tolerance` (rad) set,
    the orientation must be within it too: the angle of R_target R_tcp^T, the rotation that
    takes the TCP's orientation (`MotionInterface.tcp_rotation()`, columns the TCP axes in
    `world`) to the target `rotation` (also in `world`), must be <= rotation_tolerance. That
    angle does not depend on the frame it is measured in. It needs an explicit `rotation`
    ("keep" leaves the target orientation to the motion generator, unknown to the node). With
    `hold=true` it stays RUNNING after arrival, holding the target, so that conditions
    elsewhere in a reactive tree decide when to switch (BehaviorTree.CPP trees of BTMGs set
    the motion-generator goal this way). A halt does nothing: the target stays where it was
    until another node sets one, so the arm is not jerked anywhere.
    """

    PORTS = (
        input_port("position", PortType.VECTOR, unit="m", size=3, description="target, `world`"),
        input_port(
            "offset", PortType.VECTOR, unit="m", default="0;0;0", size=3, description="added to `position`, `world`"
        ),
        input_port(
            "rotation",
            PortType.ROTATION,
            default="keep",
            description="target orientation: keep, down, or roll;pitch;yaw (rad)",
        ),
        input_port("tolerance", PortType.FLOAT, unit="m", default=0.005, description="arrival radius"),
        input_port(
            "rotation_tolerance",
            PortType.FLOAT,
            unit="rad",
            default=math.inf,
            description="largest orientation error at arrival (angle of R_target "
            "R_tcp^T); inf, the default: position only",
        ),
        input_port(
            "timeout",
            PortType.FLOAT,
            unit="s",
            default=math.inf,
            description="FAILURE when not arrived after this long (tree clock)",
        ),
        input_port("hold", PortType.BOOL, default=False, description="stay RUNNING after arrival instead of SUCCESS"),
    )

    def __init__(self, name: str | None = None, **kwargs: object) -> None:
        super().__init__(name, **kwargs)  # type: ignore[arg-type]
        self.target: np.ndarray | None = None
        self.target_rotation: np.ndarray | None = None
        self.started_at: float | None = None
        self.arrived = False

    def initialise(self) -> None:
        position = self.get_input("position")
        offset = self.get_input("offset")
        rotation = self.get_input("rotation")
        self._tolerance = _float(self, "tolerance", minimum=0.0)
        self._rotation_tolerance = _float(self, "rotation_tolerance", minimum=0.0)
        if rotation is None and self._rotation_tolerance < math.inf:
            raise self.error(
                "port 'rotation_tolerance': needs an explicit target orientation in port "
                "'rotation' ('down' or roll;pitch;yaw), not 'keep'"
            )
        self._timeout = _float(self, "timeout", minimum=0.0)
        self._hold = bool(self.get_input("hold"))
        target = np.asarray(position, dtype=float) + np.asarray(offset, dtype=float)
        target.setflags(write=False)
        self.target = target
        self.target_rotation = None if rotation is None else np.array(rotation, dtype=float)
        self.started_at = self.now
        self.arrived = False
        rot = None if rotation is None else np.array(rotation, dtype=float)  # a writable copy
        self.motion.set_target(target.copy(), rot)

    def update(self) -> Status:
        assert self.target is not None and self.started_at is not None  # set by initialise
        if not self.arrived:
            error = float(np.linalg.norm(tcp_position(self) - self.target))
            self.arrived = error <= self._tolerance
            if self.arrived and self._rotation_tolerance < math.inf:
                angle = rotation_angle(_tcp_rotation(self), self.target_rotation)  # type: ignore[arg-type]
                self.arrived = angle <= self._rotation_tolerance
        if self.arrived:
            return Status.RUNNING if self._hold else Status.SUCCESS
        if self.now - self.started_at >= self._timeout - CLOCK_EPS:
            within = f"{self._tolerance:g} m"
            if self._rotation_tolerance < math.inf:
                within += f" and {self._rotation_tolerance:g} rad"
            self.feedback_message = f"not within {within} after {self._timeout:g} s"
            return Status.FAILURE
        return Status.RUNNING


class GetTcpPosition(ActionNode):
    """Write the TCP position (3,) m in `world` to the output port `position`; SUCCESS."""

    PORTS = (
        output_port(
            "position",
            PortType.VECTOR,
            unit="m",
            default="{tcp_position}",
            size=3,
            description="where to write the TCP position",
        ),
    )

    def update(self) -> Status:
        self.set_output("position", tcp_position(self))
        return Status.SUCCESS
