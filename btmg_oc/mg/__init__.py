"""Motion generators: jerk-limited Cartesian set points (Ruckig) and the Cartesian impedance
law that turns them into joint torques."""

from btmg_oc.mg.impedance import CartesianImpedanceController, ImpedanceGains
from btmg_oc.mg.trajectory import CartesianLimits, CartesianMotionGenerator, SetPoint

__all__ = ["CartesianImpedanceController", "CartesianLimits", "CartesianMotionGenerator", "ImpedanceGains", "SetPoint"]
