"""A Cartesian motion generator: jerk-limited TCP set points with Ruckig, re-planned online.

The set point is a pose in `world`: a position (m) and an orientation. Ruckig plans six
coordinates: the position, and the orientation as a rotation vector phi relative to a
reference rotation R_ref, R(t) = R_ref * exp(phi(t)). When the tree switches targets, the
generator re-plans from the current set-point state (position, velocity, acceleration), so the
set point stays continuous in velocity and acceleration; a new orientation target re-bases
R_ref at the current set-point orientation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from ruckig import InputParameter, OutputParameter, Result, Ruckig, Synchronization

from btmg_oc.errors import BtmgError
from btmg_oc.validation import as_rotation, as_vector


@dataclass(frozen=True)
class CartesianLimits:
    """Set-point limits: m/s, m/s^2, m/s^3 for translation; rad/s, rad/s^2, rad/s^3 for rotation."""

    max_velocity: float = 0.3
    max_acceleration: float = 1.5
    max_jerk: float = 10.0
    max_angular_velocity: float = 1.0
    max_angular_acceleration: float = 4.0
    max_angular_jerk: float = 30.0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise BtmgError(f"CartesianLimits.{name}: expected a positive finite number, got {value!r}")

    def vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lin = np.ones(3)
        return (
            np.r_[lin * self.max_velocity, lin * self.max_angular_velocity],
            np.r_[lin * self.max_acceleration, lin * self.max_angular_acceleration],
            np.r_[lin * self.max_jerk, lin * self.max_angular_jerk],
        )


@dataclass(frozen=True)
class SetPoint:
    """The motion generator's output at one instant, in `world`."""

    position: np.ndarray  # (3,) m
    rotation: np.ndarray  # (3, 3)
    velocity: np.ndarray  # (3,) m/s
    angular_velocity: np.ndarray  # (3,) rad/s, world axes
    done: bool  # True once the set point rests at the target


class CartesianMotionGenerator:
    """Online jerk-limited set points toward a target pose, one `step` per control period.

    Parameters
    ----------
    period: control period (s) between calls of `step`.
    limits: velocity, acceleration and jerk limits of the set point.
    """

    def __init__(self, period: float, limits: CartesianLimits | None = None) -> None:
        if not (np.isfinite(period) and period > 0):
            raise BtmgError(f"period: expected a positive number of seconds, got {period!r}")
        self.period = float(period)
        self.limits = limits or CartesianLimits()
        self._otg = Ruckig(6, self.period)
        self._input = InputParameter(6)
        self._output = OutputParameter(6)
        vmax, amax, jmax = self.limits.vectors()
        self._input.max_velocity = vmax
        self._input.max_acceleration = amax
        self._input.max_jerk = jmax
        # Phase synchronisation moves along the straight line to the target whenever the
        # current motion allows it (Ruckig falls back to time synchronisation otherwise).
        self._input.synchronization = Synchronization.Phase
        self._R_ref = np.eye(3)
        self._target_R = np.eye(3)
        self._done = True
        self._held: SetPoint | None = None  # the set point at rest, returned while _done

    def reset(self, position: object, rotation: object) -> None:
        """Start at rest at a pose (m, `world`); the target is that pose until `set_target`."""
        p = as_vector(position, 3, "position", "m")
        R = as_rotation(rotation, "rotation")
        self._R_ref = R.copy()
        self._target_R = R.copy()
        x = np.r_[p, np.zeros(3)]
        self._input.current_position = x
        self._input.current_velocity = np.zeros(6)
        self._input.current_acceleration = np.zeros(6)
        self._input.target_position = x
        self._input.target_velocity = np.zeros(6)
        self._input.target_acceleration = np.zeros(6)
        self._done = True
        self._held = None

    def reset_moving(
        self, position: object, rotation: object, velocity: object, angular_velocity: object, acceleration: object
    ) -> None:
        """Start at a pose in motion (another generator hands over): velocity (m/s),
        angular_velocity (rad/s, `world` axes) and acceleration (m/s^2) of the set point, the
        angular acceleration taken as zero. Without a `set_target` it comes to rest jerk
        limited and returns to `position`."""
        self.reset(position, rotation)
        v = as_vector(velocity, 3, "velocity", "m/s")
        w = as_vector(angular_velocity, 3, "angular_velocity", "rad/s")
        a = as_vector(acceleration, 3, "acceleration", "m/s^2")
        # at phi = 0 the rate of the rotation vector is the body angular velocity R^T w
        self._input.current_velocity = np.r_[v, self._R_ref.T @ w]
        self._input.current_acceleration = np.r_[a, np.zeros(3)]
        self._done = False

    def set_target(self, position: object, rotation: object | None = None) -> None:
        """Re-plan toward a new target pose; `rotation` None keeps the current target orientation."""
        p = as_vector(position, 3, "target position", "m")
        if rotation is not None:
            R_target = as_rotation(rotation, "target rotation")
            if not np.allclose(R_target, self._target_R, atol=1e-12):
                self._rebase()
                self._target_R = R_target
        phi_target = pin.log3(self._R_ref.T @ self._target_R)
        target = np.r_[p, phi_target]
        if not np.array_equal(target, np.asarray(self._input.target_position)):
            self._input.target_position = target
            self._done = False
            self._held = None

    def _rebase(self) -> None:
        # Express the orientation state relative to the current set-point rotation, so that phi
        # starts at zero and stays far from the rotation vector's singularity at pi.
        phi = np.asarray(self._input.current_position)[3:].copy()
        R_now = self._R_ref @ pin.exp3(phi)
        # At phi = 0 the rate of the rotation vector is the body angular velocity, Jr(phi) phi_dot
        # (Pinocchio's Jexp3 is the right Jacobian); the acceleration drops the small dJr term.
        Jr = pin.Jexp3(phi)
        pos = np.asarray(self._input.current_position).copy()
        vel = np.asarray(self._input.current_velocity).copy()
        acc = np.asarray(self._input.current_acceleration).copy()
        pos[3:] = 0.0
        vel[3:] = Jr @ vel[3:]
        acc[3:] = Jr @ acc[3:]
        self._input.current_position = pos
        self._input.current_velocity = vel
        self._input.current_acceleration = acc
        self._R_ref = R_now
        self._held = None

    def step(self) -> SetPoint:
        """Advance the set point by one period and return it (its arrays are read-only)."""
        if self._held is not None:
            return self._held
        if not self._done:
            result = self._otg.update(self._input, self._output)
            if result not in (Result.Working, Result.Finished):
                raise BtmgError(f"motion generator: Ruckig could not plan toward the target ({result})")
            self._output.pass_to_input(self._input)
            self._done = result == Result.Finished
        x = np.asarray(self._input.current_position)
        v = np.asarray(self._input.current_velocity)
        rotation = self._R_ref @ pin.exp3(x[3:])
        omega = rotation @ pin.Jexp3(x[3:]) @ v[3:]
        arrays = (x[:3].copy(), rotation, v[:3].copy(), omega)
        for a in arrays:
            a.setflags(write=False)
        sp = SetPoint(*arrays, self._done)
        if self._done:
            self._held = sp
        return sp

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray]:
        """The current target pose: position (m) and rotation, `world`."""
        return np.asarray(self._input.target_position)[:3].copy(), self._target_R.copy()
