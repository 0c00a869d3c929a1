"""The *Learned* baseline: run the learning pipeline on the new variation itself (the paper's
upper reference, at the cost of a full BO study of simulated trials per query)."""

from __future__ import annotations

import time

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from btmg_oc.errors import BtmgError
from btmg_oc.learn.bo import BOSettings, learn_variation
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf.perf import QueryResult, check_variation_vector
from btmg_oc.tasks.registry import get_task


class Learned(BaseEstimator):
    """`query(v)` learns θ for v by constrained BO (`n_iterations` episodes) and returns the
    best feasible θ found. `storage`: where its studies are kept (None: in memory)."""

    def __init__(self, n_iterations: int = 120, n_startup: int = 10, seed: int = 0, storage: str | None = None) -> None:
        self.n_iterations = n_iterations
        self.n_startup = n_startup
        self.seed = seed
        self.storage = storage

    def fit(self, dataset: Dataset) -> Learned:
        if not isinstance(dataset, Dataset):
            raise BtmgError(f"dataset: expected a btmg_oc.learn.Dataset, got {type(dataset).__name__}")
        self.task_ = dataset.task
        self.theta_names_, self.variation_names_ = dataset.theta_names, dataset.variation_names
        self.theta_bounds_, self.variation_bounds_ = dataset.theta_bounds.copy(), dataset.variation_bounds.copy()
        return self

    def query(self, v, **_: object) -> QueryResult:
        check_is_fitted(self, "task_")
        t0 = time.perf_counter()
        v = check_variation_vector(v, self.variation_bounds_, self.variation_names_)
        task = get_task(self.task_)
        name = f"learned-{self.task_}-" + "-".join(f"{x:.5f}" for x in v) + f"-s{self.seed}"
        result = learn_variation(task, v, n_iterations=self.n_iterations, seed=self.seed, storage=self.storage,
                                 study_name=name, settings=BOSettings(self.n_iterations, self.n_startup))
        return QueryResult(np.asarray(result.best_theta), result.best_reward, result.best_feasible, None, None,
                           time.perf_counter() - t0, "learned")
