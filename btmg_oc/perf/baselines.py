"""The paper's baselines that need no simulator, with PerF's interface (`fit(dataset)`,
`query(v)`): Direct, Nearest Neighbor and Single Policy. (Learned, which runs the learning
pipeline on the new variation, lives in `btmg_oc.learn.learned`.)"""

from __future__ import annotations

import time
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

from btmg_oc.errors import BtmgError
from btmg_oc.learn.dataset import Dataset
from btmg_oc.learn.method import AdaptationMethod, QueryResult, from_unit
from btmg_oc.logs import verbose


class _FromT(AdaptationMethod):
    """Shared fitting of the baselines that use T (v, θ*) only."""

    def _fit_t(self, dataset: Dataset) -> None:
        self._fit_spaces(dataset)
        V, theta_star, flags = dataset.T
        self.train_variations_ = self._variation_unit(V)
        self.train_theta_star_ = theta_star
        self.train_feasible_ = flags

    def _v_unit(self, v) -> np.ndarray:
        return self._variation_unit(self._check_variation(v))


# The length-scale bounds of Direct's GP (unit variation box).
_LENGTH_SCALE_BOUNDS = (1e-2, 1e2)


class Direct(_FromT):
    """GP regression v -> θ* on T (ARD Matérn 5/2 + noise, normalised), clipped to the bounds.

    `short_scales_`: the variation inputs along which the fitted length scale is at its lower
    bound (θ* changes between neighbouring training variations faster than the GP follows, so
    between them it answers close to the mean θ*); a note the CLI prints in place of
    scikit-learn's ConvergenceWarning."""

    def __init__(self, n_restarts: int = 3, random_state: int = 0) -> None:
        self.n_restarts = n_restarts
        self.random_state = random_state

    def fit(self, dataset: Dataset) -> Direct:
        self._fit_t(dataset)
        d = self.train_variations_.shape[1]
        kernel = ConstantKernel(1.0, (1e-3, 1e3)) * Matern(np.full(d, 0.5), _LENGTH_SCALE_BOUNDS, nu=2.5) + WhiteKernel(
            1e-2, (1e-8, 1.0)
        )
        Y = self._theta_unit(self.train_theta_star_)
        gp = GaussianProcessRegressor(
            kernel, normalize_y=True, n_restarts_optimizer=self.n_restarts, random_state=self.random_state
        )
        with warnings.catch_warnings():
            # Said once, in words, by `short_scales_` (the same fit either way; shown with -v).
            if not verbose():
                warnings.simplefilter("ignore", ConvergenceWarning)
            self.gp_ = gp.fit(self.train_variations_, Y)
        scales = np.broadcast_to(np.asarray(self.gp_.kernel_.k1.k2.length_scale, dtype=float), (d,))
        self.short_scales_ = tuple(
            n for n, x in zip(self.variation_names_, scales) if x <= _LENGTH_SCALE_BOUNDS[0] * (1 + 1e-3)
        )
        return self

    def query(self, v, **_: object) -> QueryResult:
        t0 = time.perf_counter()
        v_u = self._v_unit(v)  # first: an unfitted Direct raises NotFittedError, not AttributeError
        y = np.atleast_2d(self.gp_.predict(v_u[None]))[0]
        return self._answer(from_unit(y, self.theta_bounds_), t0, "direct")


class NearestNeighbor(_FromT):
    """θ* of the training variation nearest to v (Euclidean, variations scaled to the unit box)."""

    def fit(self, dataset: Dataset) -> NearestNeighbor:
        self._fit_t(dataset)
        return self

    def query(self, v, **_: object) -> QueryResult:
        t0 = time.perf_counter()
        v_u = self._v_unit(v)
        i = int(np.argmin(np.linalg.norm(self.train_variations_ - v_u, axis=1)))
        return self._answer(self.train_theta_star_[i], t0, "nn")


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
        self._check_variation(v)
        return self._answer(self.theta_, t0, "single")
