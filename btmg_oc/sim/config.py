"""Simulation settings: time steps, contact model, controller gains, failure thresholds."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.mg.impedance import ImpedanceGains
from btmg_oc.mg.trajectory import CartesianLimits

CONTACT_MODELS = ("point", "hydroelastic_with_fallback")
CONTACT_APPROXIMATIONS = ("sap", "tamsi", "lagged", "similar")
IMPEDANCE_CODES = ("numpy", "c")


@dataclass(frozen=True)
class SimConfig:
    """How an episode is simulated and controlled.

    time_step: the discrete MultibodyPlant's step (s). control_period: the impedance law's
    period (s), a multiple of the time step. tree_period: the behavior tree's tick period (s),
    a multiple of the control period; the trace is sampled at this period too.
    contact_model / contact_approximation: Drake's contact model and discrete solver.
    max_penetration (m), velocity_factor (x the joint velocity limits) and joint_limit_margin
    (rad) end an episode as diverged / at a joint limit. position_noise (rad) and
    velocity_noise (rad/s) are standard deviations of the controller's sensing noise;
    actuation_delay: control periods between computing and applying a torque.
    joint_damping: viscous damping of every robot joint in the simulated plant (N*m*s/rad);
    None keeps the robot description's (1.0 for the iiwa 14). support_spheres: under point
    contact, free bodies rest on small spheres at the corners of their bottom face (see
    `btmg_oc.sim.scene.support_points`); False lets their own bottom face touch the table.
    Both exist to measure why the defaults were chosen (`python -m benchmarks.sim_sweep`).
    impedance_code: "numpy" (the default, NumPy and Pinocchio) or "c" (the same law as
    generated C, `btmg_oc.mg.impedance_c`: needs a C compiler; about a third of the law's time
    per step, the torques within about 1e-13 N*m of NumPy's, so not the same records).
    """

    # 4 ms plant step and 250 Hz impedance law: chosen by measurement (benchmarks/sim_sweep.py,
    # table in docs/runtime.md). Pushing gives the same object motion at 1, 2 and 4 ms, and
    # holding is stable over the workspace; the episode costs half of the 2 ms setting.
    time_step: float = 0.004
    control_period: float = 0.004
    tree_period: float = 0.02
    contact_model: str = "point"
    contact_approximation: str = "sap"
    gains: ImpedanceGains = field(default_factory=ImpedanceGains)
    limits: CartesianLimits = field(default_factory=CartesianLimits)
    max_penetration: float = 0.01
    velocity_factor: float = 2.0
    joint_limit_margin: float = 0.005
    position_noise: float = 0.0
    velocity_noise: float = 0.0
    actuation_delay: int = 0
    record_contacts: bool = False
    joint_damping: float | None = None
    support_spheres: bool = True
    impedance_code: str = "numpy"

    def __post_init__(self) -> None:
        for name in ("time_step", "control_period", "tree_period", "max_penetration", "velocity_factor"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise BtmgError(f"SimConfig.{name}: expected a positive number, got {value!r}")
        for name in ("joint_limit_margin", "position_noise", "velocity_noise"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise BtmgError(f"SimConfig.{name}: expected a non-negative number, got {value!r}")
        if self.contact_model not in CONTACT_MODELS:
            raise BtmgError(f"SimConfig.contact_model: expected one of {CONTACT_MODELS}, got {self.contact_model!r}")
        if self.contact_approximation not in CONTACT_APPROXIMATIONS:
            raise BtmgError(
                f"SimConfig.contact_approximation: expected one of {CONTACT_APPROXIMATIONS}, "
                f"got {self.contact_approximation!r}"
            )
        if self.joint_damping is not None and not (
            isinstance(self.joint_damping, (int, float)) and np.isfinite(self.joint_damping) and self.joint_damping >= 0
        ):
            raise BtmgError(
                "SimConfig.joint_damping: expected a non-negative number (N*m*s/rad) or None, "
                f"got {self.joint_damping!r}"
            )
        if self.impedance_code not in IMPEDANCE_CODES:
            raise BtmgError(f"SimConfig.impedance_code: expected one of {IMPEDANCE_CODES}, got {self.impedance_code!r}")
        if not isinstance(self.support_spheres, bool):
            raise BtmgError(f"SimConfig.support_spheres: expected True or False, got {self.support_spheres!r}")
        if not (isinstance(self.actuation_delay, int) and self.actuation_delay >= 0):
            raise BtmgError(
                f"SimConfig.actuation_delay: expected an integer >= 0 (control periods), got {self.actuation_delay!r}"
            )
        _ratio(self.control_period, self.time_step, "control_period", "time_step")
        _ratio(self.tree_period, self.control_period, "tree_period", "control_period")

    @property
    def control_steps_per_tick(self) -> int:
        """Control periods per tree tick."""
        return _ratio(self.tree_period, self.control_period, "tree_period", "control_period")


def _ratio(a: float, b: float, name_a: str, name_b: str) -> int:
    n = round(a / b)
    if n < 1 or abs(n * b - a) > 1e-9 * max(a, 1.0):
        raise BtmgError(f"SimConfig.{name_a}: expected a whole multiple of {name_b} ({b} s), got {a} s")
    return int(n)
