"""The robot model: a constant Pinocchio model, a data workspace, frames and limits.

Following Pinocchio, `Robot.model` never changes after loading; `Robot.data` is the default
workspace that the convenience methods use (call `Robot.create_data()` for another one, e.g.
per thread). Frames: `base` stands in `world` at the description's base placement (by default
at the origin, so `world` coincides with `base`); `flange` is the mechanical interface; `tcp`
is the tool's tip. Every pose and Jacobian here is in `world`. Units: m, rad, N*m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from btmg_oc.errors import BtmgError
from btmg_oc.robot.description import Description, load_description
from btmg_oc.validation import as_vector, check_choice

FRAME_NAMES = ("base", "flange", "tcp")
REFERENCES = ("world", "local", "local_world_aligned")
_PIN_REFERENCE = {
    "world": pin.ReferenceFrame.WORLD,
    "local": pin.ReferenceFrame.LOCAL,
    "local_world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
}


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, in the order of `Robot.joint_names`: rad, rad/s, N*m."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def contains(self, q: np.ndarray, tol: float = 0.0) -> bool:
        """True when every joint of `q` (rad) lies within [lower - tol, upper + tol]."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))


@dataclass(frozen=True, eq=False)
class Robot:
    """A serial arm with its tool. Build it with `load_robot`."""

    description: Description
    model: pin.Model
    data: pin.Data = field(repr=False, compare=False)
    joint_names: tuple[str, ...]
    limits: JointLimits
    frame_ids: dict[str, int]

    @property
    def name(self) -> str:
        return self.description.name

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def tcp_frame_id(self) -> int:
        return self.frame_ids["tcp"]

    @property
    def ready_posture(self) -> np.ndarray:
        """The arm's relaxed joint configuration (rad) from its `robot.toml`; the middle of the
        joint limits for a robot that gives none."""
        posture = self.description.ready_posture
        if posture is None:
            return 0.5 * (self.limits.lower + self.limits.upper)
        return self.check_q(posture, f"robots/{self.description.robot} ready_posture")

    def create_data(self) -> pin.Data:
        """A fresh Pinocchio workspace for this model."""
        return self.model.createData()

    def check_q(self, q: object, field: str = "q") -> np.ndarray:
        """`q` as a finite vector of `nq` joint positions (rad), or `BtmgError`."""
        return as_vector(q, self.nq, field, "rad")

    def frame_id(self, frame: str) -> int:
        """Pinocchio frame id of one of `FRAME_NAMES`, or any frame of the model by name."""
        if frame in self.frame_ids:
            return self.frame_ids[frame]
        if isinstance(frame, str) and self.model.existFrame(frame):
            return self.model.getFrameId(frame)
        raise BtmgError(f"frame: expected one of {FRAME_NAMES} or a frame of the model, got {frame!r}")

    def frame_pose(self, q: object, frame: str = "tcp") -> pin.SE3:
        """Pose of `frame` in `world` at joint positions `q` (rad)."""
        qv = self.check_q(q)
        fid = self.frame_id(frame)
        pin.framesForwardKinematics(self.model, self.data, qv)
        return pin.SE3(self.data.oMf[fid])

    def frame_jacobian(self, q: object, frame: str = "tcp", reference: str = "local_world_aligned") -> np.ndarray:
        """6 x nq Jacobian of `frame` ([linear; angular], m/rad and rad/rad).

        `reference` "local_world_aligned" (default) gives the frame origin's velocity and the
        angular velocity in `world` axes; "local" uses the frame's own axes; "world" is
        Pinocchio's spatial Jacobian.
        """
        qv = self.check_q(q)
        fid = self.frame_id(frame)
        ref = _PIN_REFERENCE[check_choice(reference, REFERENCES, "reference")]
        return pin.computeFrameJacobian(self.model, self.data, qv, fid, ref).copy()

    def gravity(self, q: object) -> np.ndarray:
        """Joint torques (N*m) that hold the arm still against gravity at `q` (rad)."""
        qv = self.check_q(q)
        return pin.computeGeneralizedGravity(self.model, self.data, qv).copy()

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """A configuration drawn uniformly within the limits shrunk by `margin` (rad) per side."""
        return rng.uniform(self.limits.lower + margin, self.limits.upper - margin)


def load_robot(
    name: str = "iiwa14", tool: str | None = "peg45", base_position: object = None, base_rpy: object = None
) -> Robot:
    """Load `robots/<name>` with `robots/tools/<tool>` on its flange (tool None: bare flange),
    its `base` placed in `world` at `base_position` (m) and `base_rpy` (rad; default: the origin).

    >>> robot = load_robot("iiwa14", tool="peg45")
    >>> round(robot.frame_pose([0.0] * 7, "tcp").translation[2], 3)
    1.406
    >>> panda = load_robot("panda", tool="peg45")  # from example-robot-data
    >>> round(panda.frame_pose(panda.ready_posture, "tcp").translation[2], 3)
    0.49
    """
    description = load_description(name, tool, base_position, base_rpy)
    model = pin.buildModelFromXML(description.urdf)
    joint_names = tuple(model.names[i] for i in range(1, model.njoints))
    for i in range(1, model.njoints):
        if model.joints[i].nq != 1:
            raise BtmgError(f"robot {name!r}: joint {model.names[i]!r} is not a 1-DoF joint")
    limits = JointLimits(
        lower=model.lowerPositionLimit.copy(),
        upper=model.upperPositionLimit.copy(),
        velocity=model.velocityLimit.copy(),
        effort=model.effortLimit.copy(),
    )
    frame_ids = {f: model.getFrameId(f) for f in FRAME_NAMES}
    return Robot(
        description=description,
        model=model,
        data=model.createData(),
        joint_names=joint_names,
        limits=limits,
        frame_ids=frame_ids,
    )
