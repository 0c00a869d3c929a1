"""The methods compared by the study, by name, and a fitted set of them kept in one file."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from sklearn.base import BaseEstimator

from btmg_oc.errors import BtmgError
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf.baselines import Direct, NearestNeighbor, SinglePolicy
from btmg_oc.perf.perf import PerF

# name -> a fresh unfitted estimator
FACTORIES = {
    "perf": lambda: PerF(mode="paper", optimizer="lbfgs"),
    # The smooth surrogate (sigmoid of the SVM margin), by L-BFGS, without the LCB term: on a
    # 2400-point campaign IPOPT with exact Hessians took up to 166 s per query (kappa=0) and
    # the O(n^2) GP standard deviation about a minute per start (measured); both stay options.
    "perf-smooth": lambda: PerF(mode="smooth", optimizer="lbfgs"),
    "direct": Direct,
    "nn": NearestNeighbor,
    "single": SinglePolicy,
}
METHOD_NAMES = tuple(FACTORIES)


def make_method(name: str) -> BaseEstimator:
    if name not in FACTORIES:
        raise BtmgError(f"method: expected one of {', '.join(METHOD_NAMES)}, got {name!r}")
    return FACTORIES[name]()


@dataclass
class MethodSet:
    """Fitted methods of one task, by name, with their training times (s)."""

    task_: str
    models: dict[str, BaseEstimator] = field(default_factory=dict)
    fit_times: dict[str, float] = field(default_factory=dict)
    n_train: int = 0

    def get(self, name: str) -> BaseEstimator:
        if name not in self.models:
            raise BtmgError(f"method: expected one of the fitted methods {', '.join(self.models)}, got {name!r}")
        return self.models[name]


def fit_methods(dataset: Dataset, names: list[str] | tuple[str, ...] = METHOD_NAMES) -> MethodSet:
    """Fit each named method on `dataset`."""
    out = MethodSet(dataset.task, n_train=len(dataset.table))
    for name in names:
        model = make_method(name)
        t0 = time.perf_counter()
        out.models[name] = model.fit(dataset)
        out.fit_times[name] = time.perf_counter() - t0
    return out
