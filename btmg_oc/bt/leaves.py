"""BehaviorTree.CPP's generic leaves, kept under this name for existing imports.

AlwaysSuccess, AlwaysFailure and Sleep are BehaviorTree.CPP compatibility nodes; they are
defined in `btmg_oc.bt.cpp_compat`.
"""

from btmg_oc.bt.cpp_compat import AlwaysFailure, AlwaysSuccess, Sleep

__all__ = ["AlwaysFailure", "AlwaysSuccess", "Sleep"]
