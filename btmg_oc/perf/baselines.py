"""The paper's baselines that need no simulator, with PerF's interface (`fit(dataset)`,
`query(v)`): Direct, Nearest Neighbor and Single Policy. (Learned, which runs the learning
pipeline on the new variation, lives in `btmg_oc.learn.learned`.)"""

from __future__ import annotations

import time

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel
from sklearn.utils.validation import check_is_fitted

from btmg_oc.errors import BtmgError
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf.perf import QueryResult, check_variation_vector


class _FromT(BaseEstimator):
    """Shared fitting of the baselines that use T (v, θ*) only."""

    def _fit_t(self, dataset: Dataset) -> None:
        if not isinstance(dataset, Dataset):
            raise BtmgError(f"dataset: expected a btmg_oc.learn.Dataset, got {type(dataset).__name__}")
        self.task_ = dataset.task
        self.theta_names_, self.variation_names_ = dataset.theta_names, dataset.variation_names
        self.theta_bounds_, self.variation_bounds_ = dataset.theta_bounds.copy(), dataset.variation_bounds.copy()
        V, theta_star, flags = dataset.T
        self.train_variations_ = (V - self.variation_bounds_[:, 0]) / np.ptp(self.variation_bounds_, axis=1)
        self.train_theta_star_ = theta_star
        self.train_feasible_ = flags

    def _v_unit(self, v) -> np.ndarray:
        check_is_fitted(self, "train_theta_star_")
        v = check_variation_vector(v, self.variation_bounds_, self.variation_names_)
        return (v - self.variation_bounds_[:, 0]) / np.ptp(self.variation_bounds_, axis=1)

    def _result(self, theta: np.ndarray, t0: float, method: str) -> QueryResult:
        return QueryResult(np.clip(theta, self.theta_bounds_[:, 0], self.theta_bounds_[:, 1]), None, None, None, None, time.perf_counter() - t0, method)


class Direct(_FromT):
    """GP regression v -> θ* on T (ARD Matérn 5/2 + noise, normalised), clipped to the bounds."""

    def __init__(self, n_restarts: int = 3, random_state: int = 0) -> None:
        self.n_restarts = n_restarts
        self.random_state = random_state

    def fit(self, dataset: Dataset) -> Direct:
        self._fit_t(dataset)
        d = self.train_variations_.shape[1]
        kernel = ConstantKernel(1.0, (1e-3, 1e3)) * Matern(np.full(d, 0.5), (1e-2, 1e2), nu=2.5) + WhiteKernel(1e-2, (1e-8, 1.0))
        Y = (self.train_theta_star_ - self.theta_bounds_[:, 0]) / np.ptp(self.theta_bounds_, axis=1)
        self.gp_ = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=self.n_restarts, random_state=self.random_state).fit(self.train_variations_, Y)
        return self

    def query(self, v, **_: object) -> QueryResult:
        t0 = time.perf_counter()
        y = np.atleast_2d(self.gp_.predict(self._v_unit(v)[None]))[0]
        return self._result(self.theta_bounds_[:, 0] + y * np.ptp(self.theta_bounds_, axis=1), t0, "direct")


class NearestNeighbor(_FromT):
    """θ* of the training variation nearest to v (Euclidean, variations scaled to the unit box)."""

    def fit(self, dataset: Dataset) -> NearestNeighbor:
        self._fit_t(dataset)
        return self

    def query(self, v, **_: object) -> QueryResult:
        t0 = time.perf_counter()
        i = int(np.argmin(np.linalg.norm(self.train_variations_ - self._v_unit(v), axis=1)))
        return self._result(self.train_theta_star_[i], t0, "nn")


class SinglePolicy(_FromT):
    """One θ for every variation: θ* of training variation `index` ("center": the one nearest
    the centre of the variation box)."""

    def __init__(self, index: int | str = "center") -> None:
        self.index = index

    def fit(self, dataset: Dataset) -> SinglePolicy:
        self._fit_t(dataset)
        n = len(self.train_theta_star_)
        if self.index == "center":
            i = int(np.argmin(np.linalg.norm(self.train_variations_ - 0.5, axis=1)))
        elif isinstance(self.index, int | np.integer) and 0 <= self.index < n:
            i = int(self.index)
        else:
            raise BtmgError(f"index: expected 'center' or an integer in [0, {n - 1}], got {self.index!r}")
        self.theta_ = self.train_theta_star_[i].copy()
        self.chosen_index_ = i
        return self

    def query(self, v, **_: object) -> QueryResult:
        t0 = time.perf_counter()
        self._v_unit(v)
        return self._result(self.theta_, t0, "single")
