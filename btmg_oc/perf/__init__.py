"""PerF and the baselines: fit on a Dataset, query θ̂ for a new variation (no Drake here)."""

from btmg_oc.learn.method import QueryResult
from btmg_oc.perf.baselines import Direct, NearestNeighbor, SinglePolicy
from btmg_oc.perf.models import FeasibilitySVM, RewardGP
from btmg_oc.perf.perf import MODES, OPTIMIZERS, PerF
from btmg_oc.perf.persistence import load_model, read_header, save_model

__all__ = [
    "Direct",
    "FeasibilitySVM",
    "MODES",
    "NearestNeighbor",
    "OPTIMIZERS",
    "PerF",
    "QueryResult",
    "RewardGP",
    "SinglePolicy",
    "load_model",
    "read_header",
    "save_model",
]
