"""PerF: one surrogate over (θ, v) from every evaluation of every training variation; a new
variation's θ̂ by optimising it, with no new trials (paper section IV).

    surrogate(θ, v) = r̂(θ, v) - (1 - f̂(θ, v)) * mu   [- kappa * σ̂(θ, v)]

r̂ is the GP's mean reward, σ̂ its standard deviation, f̂ the feasibility: binary (the SVM's
prediction; mode "paper") or sigmoid(margin / tau) (mode "smooth"). Queries start L-BFGS-B
(or IPOPT) from several points of the θ box and pick, by the paper's rule, the best
predicted reward among the results predicted feasible.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc
from sklearn.base import BaseEstimator, clone
from sklearn.utils.validation import check_is_fitted

from btmg_oc.errors import BtmgError
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf.export import model_function
from btmg_oc.perf.fast import BatchedSurrogate
from btmg_oc.perf.models import FeasibilitySVM, RewardGP
from btmg_oc.validation import as_vector, check_choice

MODES = ("paper", "smooth")
OPTIMIZERS = ("lbfgs", "ipopt")
# Settings that act only when querying (in `_build` and the solvers), not on the fitted models:
# PerF estimators that differ only in these can share one fit (`PerF.fit_like`).
QUERY_SETTINGS = ("mode", "tau", "kappa", "constraint", "optimizer", "n_starts")


@dataclass(frozen=True)
class QueryResult:
    """θ̂ for a variation, with what the model predicts for it (None where a method has no model)."""

    theta: np.ndarray
    predicted_reward: float | None
    predicted_feasible: bool | None
    margin: float | None  # SVM decision value, > 0 predicted feasible
    surrogate: float | None
    wall_time: float  # s
    method: str


def check_variation_vector(v: object, bounds: np.ndarray, names, field: str = "variation") -> np.ndarray:
    """v as a finite vector within `bounds` ((d, 2)), else `BtmgError` naming the entry."""
    x = as_vector(v, bounds.shape[0], field)
    for i, (lo, hi) in enumerate(bounds):
        if not lo <= x[i] <= hi:
            raise BtmgError(f"{field}[{i}] ({names[i]}): expected a value in [{lo:g}, {hi:g}], got {x[i]:g}")
    return x


class PerF(BaseEstimator):
    """The PerF model (scikit-learn style: settings here, `fit(dataset)`, learned state in `*_`).

    Parameters
    ----------
    mu: the infeasibility penalty (reward units), or "auto": the range of the training rewards.
    mode: "paper" (binary f̂, L-BFGS) or "smooth" (sigmoid of the SVM margin).
    tau: margin scale of the smooth f̂. kappa: weight of the GP's standard deviation
        (a lower confidence bound; 0 = off). constraint: with IPOPT, also require margin >= 0.
    optimizer: "lbfgs" or "ipopt"; n_starts: starts per query (plus the θ* of the nearest
        training variations); reward_model / feasibility_model: the estimators (default
        `RewardGP()` and `FeasibilitySVM()`); random_state: seeds fits and start points.
    """

    def __init__(self, mu: float | str = "auto", mode: str = "paper", tau: float = 0.5, kappa: float = 0.0,
                 constraint: bool = False, optimizer: str = "lbfgs", n_starts: int = 5,
                 reward_model: RewardGP | None = None, feasibility_model: FeasibilitySVM | None = None,
                 random_state: int = 0) -> None:
        self.mu = mu
        self.mode = mode
        self.tau = tau
        self.kappa = kappa
        self.constraint = constraint
        self.optimizer = optimizer
        self.n_starts = n_starts
        self.reward_model = reward_model
        self.feasibility_model = feasibility_model
        self.random_state = random_state

    # -- fitting -----------------------------------------------------------------------
    def fit(self, dataset: Dataset) -> PerF:
        check_choice(self.mode, MODES, "mode")
        check_choice(self.optimizer, OPTIMIZERS, "optimizer")
        if not isinstance(dataset, Dataset):
            raise BtmgError(f"dataset: expected a btmg_oc.learn.Dataset, got {type(dataset).__name__}")
        self.task_ = dataset.task
        self.theta_names_, self.variation_names_ = dataset.theta_names, dataset.variation_names
        self.theta_bounds_, self.variation_bounds_ = dataset.theta_bounds.copy(), dataset.variation_bounds.copy()
        V, Th, r = dataset.K
        f = dataset.feasible
        X = self._scale(Th, V)
        self.reward_model_ = clone(self.reward_model if self.reward_model is not None else RewardGP(random_state=self.random_state)).fit(X, r)
        self.feasibility_model_ = clone(self.feasibility_model if self.feasibility_model is not None else FeasibilitySVM()).fit(X, f.astype(int))
        self.mu_ = float(np.ptp(r)) if self.mu == "auto" else float(self.mu)
        Vt, theta_star, _ = dataset.T
        self.train_variations_ = self._unit(Vt, self.variation_bounds_)
        self.train_theta_star_ = self._unit(theta_star, self.theta_bounds_)
        self.n_train_ = len(r)
        self._build()
        return self

    def fit_settings(self) -> dict:
        """The settings that decide the fitted state (all but `QUERY_SETTINGS`), comparable
        with ==: two PerF with equal fit settings fit the same models on the same data."""
        out = {}
        for key, value in self.get_params(deep=False).items():
            if key not in QUERY_SETTINGS:
                out[key] = (type(value).__name__, value.get_params()) if isinstance(value, BaseEstimator) else value
        return out

    def fit_like(self, fitted: PerF) -> PerF:
        """Take the fitted models of `fitted` (a PerF fitted with the same `fit_settings`)
        instead of fitting them again; only the query settings differ. The models are shared,
        not copied. Returns self."""
        if not isinstance(fitted, PerF):
            raise BtmgError(f"fitted: expected a fitted PerF, got {type(fitted).__name__}")
        check_is_fitted(fitted, "reward_model_")
        if fitted.fit_settings() != self.fit_settings():
            raise BtmgError("fitted: expected a PerF fitted with the same settings but for mode, tau, kappa, constraint, optimizer and n_starts")
        check_choice(self.mode, MODES, "mode")
        check_choice(self.optimizer, OPTIMIZERS, "optimizer")
        self.__dict__.update({k: v for k, v in vars(fitted).items() if k.endswith("_") and not k.startswith("_")})
        self._build()
        return self

    def _build(self) -> None:
        d_th, d_v = len(self.theta_names_), len(self.variation_names_)
        F = model_function(self.reward_model_, self.feasibility_model_, d_th + d_v, with_std=self.kappa > 0)
        th, v = ca.MX.sym("theta_u", d_th), ca.MX.sym("v_u", d_v)
        mean, std, margin = F(ca.vertcat(th, v))
        f_smooth = 1.0 / (1.0 + ca.exp(-margin / self.tau))
        smooth = mean - self.kappa * std - (1.0 - f_smooth) * self.mu_
        # paper mode: L-BFGS follows r̂ - kappa σ̂ (the binary penalty has zero gradient almost
        # everywhere); the penalty is added to the value at evaluation.
        core = smooth if self.mode == "smooth" else mean - self.kappa * std
        self._models = F
        self._objective = ca.Function("objective", [th, v], [-core, -ca.gradient(core, th), margin])
        self._smooth = ca.Function("smooth", [th, v], [smooth, margin])
        self._ipopt = None
        self._mapped: dict = {}
        try:
            self._batched = BatchedSurrogate(self.reward_model_, self.feasibility_model_, d_th)
        except ValueError:  # a kernel without a NumPy expansion: the CasADi path serves
            self._batched = None

    def __getstate__(self):
        state = self.__dict__.copy()
        for key in ("_models", "_objective", "_smooth", "_ipopt", "_mapped", "_batched"):
            state.pop(key, None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        if hasattr(self, "reward_model_"):
            self._build()

    # -- scaling -----------------------------------------------------------------------
    @staticmethod
    def _unit(x: np.ndarray, bounds: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=float) - bounds[:, 0]) / (bounds[:, 1] - bounds[:, 0])

    def _scale(self, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.hstack([self._unit(np.atleast_2d(theta), self.theta_bounds_), self._unit(np.atleast_2d(v), self.variation_bounds_)])

    def _inputs(self, theta, v) -> np.ndarray:
        check_is_fitted(self, "reward_model_")
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        v = np.atleast_2d(np.asarray(v, dtype=float))
        if theta.shape[1] != len(self.theta_names_):
            raise BtmgError(f"theta: expected {len(self.theta_names_)} values per row ({', '.join(self.theta_names_)}), got {theta.shape[1]}")
        if v.shape[1] != len(self.variation_names_):
            raise BtmgError(f"variation: expected {len(self.variation_names_)} values per row ({', '.join(self.variation_names_)}), got {v.shape[1]}")
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(v))):
            raise BtmgError("theta, variation: expected finite values")
        if theta.shape[0] != v.shape[0]:
            if v.shape[0] == 1:
                v = np.repeat(v, theta.shape[0], axis=0)
            elif theta.shape[0] == 1:
                theta = np.repeat(theta, v.shape[0], axis=0)
            else:
                raise BtmgError("theta, variation: expected the same number of rows, or a single row of one of them")
        return self._scale(theta, v)

    # -- predictions -------------------------------------------------------------------
    def predict_reward(self, theta, v, return_std: bool = False):
        """Predicted reward of θ ((n, d_θ) or (d_θ,)) on v ((d_v,) or (n, d_v))."""
        return self.reward_model_.predict(self._inputs(theta, v), return_std=return_std)

    def predict_feasible(self, theta, v) -> np.ndarray:
        return self.feasibility_model_.predict(self._inputs(theta, v)).astype(bool)

    def margin(self, theta, v) -> np.ndarray:
        return self.feasibility_model_.decision_function(self._inputs(theta, v))

    def surrogate(self, theta, v) -> np.ndarray:
        """r̂ - (1 - f̂) mu [- kappa σ̂], with f̂ binary (paper) or sigmoid(margin / tau) (smooth)."""
        X = self._inputs(theta, v)
        mean, std = self.reward_model_.predict(X, return_std=True)
        margin = self.feasibility_model_.decision_function(X)
        f = (margin > 0).astype(float) if self.mode == "paper" else 1.0 / (1.0 + np.exp(-margin / self.tau))
        return mean - self.kappa * std - (1.0 - f) * self.mu_

    # -- queries -----------------------------------------------------------------------
    def _starts(self, v_u: np.ndarray, n_starts: int, seed: int) -> np.ndarray:
        d = len(self.theta_names_)
        starts = qmc.LatinHypercube(d=d, seed=np.random.default_rng(seed)).random(n_starts)
        nearest = np.argsort(np.linalg.norm(self.train_variations_ - v_u, axis=1))[:3]
        return np.vstack([self.train_theta_star_[nearest], starts])

    def query(self, v, optimizer: str | None = None, n_starts: int | None = None, seed: int | None = None) -> QueryResult:
        """θ̂ for variation v: multi-start optimisation of the surrogate over the θ box, then
        the best predicted reward among the predicted-feasible results."""
        check_is_fitted(self, "reward_model_")
        t0 = time.perf_counter()
        v = check_variation_vector(v, self.variation_bounds_, self.variation_names_)
        optimizer = check_choice(optimizer or self.optimizer, OPTIMIZERS, "optimizer")
        n_starts = int(n_starts or self.n_starts)
        v_u = self._unit(v, self.variation_bounds_)
        starts = self._starts(v_u, n_starts, self.random_state if seed is None else seed)
        if optimizer == "lbfgs":
            candidates = self._solve_lbfgs(starts, v_u)
        else:
            candidates = np.array([self._solve_ipopt(x0, v_u) for x0 in starts])
        lo, hi = self.theta_bounds_[:, 0], self.theta_bounds_[:, 1]
        # Clipped in physical units too: lo + 1.0 * (hi - lo) can round to just above hi.
        theta = np.clip(lo + candidates * (hi - lo), lo, hi)
        X = self._scale(theta, np.repeat(v[None], len(theta), axis=0))
        margin = self.feasibility_model_.decision_function(X)
        if self.kappa > 0:
            mean, std = self.reward_model_.predict(X, return_std=True)
        else:  # the standard deviation costs O(n^2) per point: only when it is used
            mean, std = self.reward_model_.predict(X), 0.0
        feasible = margin > 0
        f = feasible.astype(float) if self.mode == "paper" else 1.0 / (1.0 + np.exp(-margin / self.tau))
        surrogate = mean - self.kappa * std - (1.0 - f) * self.mu_
        score = np.where(feasible, mean, -np.inf) if feasible.any() else surrogate
        best = int(np.argmax(score))
        return QueryResult(theta[best], float(mean[best]), bool(feasible[best]), float(margin[best]), float(surrogate[best]),
                           time.perf_counter() - t0, f"perf-{self.mode}-{optimizer}")

    def _solve_lbfgs(self, starts: np.ndarray, v_u: np.ndarray) -> np.ndarray:
        """All starts at once: L-BFGS-B on the sum of the independent per-start objectives,
        evaluated in one batched pass (`BatchedSurrogate`, or the mapped CasADi function when
        the GP's standard deviation is part of the objective)."""
        n, d = starts.shape
        if self.kappa == 0 and self._batched is not None:
            fast = self._batched
            fast.prepare(v_u)

            def values(X):
                mean, gmean, margin, gmargin = fast(X)
                if self.mode == "smooth":
                    f = 1.0 / (1.0 + np.exp(-margin / self.tau))
                    value = mean - (1.0 - f) * self.mu_
                    grad = gmean + (self.mu_ / self.tau) * (f * (1.0 - f))[:, None] * gmargin
                    return -value, -grad, margin
                return -mean, -gmean, margin
        else:
            key = ("map", n)
            if self._mapped.get(key) is None:
                self._mapped[key] = self._objective.map(n)
            mapped = self._mapped[key]
            V = np.repeat(v_u[:, None], n, axis=1)

            def values(X):
                value, grad, margin = mapped(X.T, V)
                return np.asarray(value).ravel(), np.asarray(grad).T, np.asarray(margin).ravel()

        # In units of the penalty, so that the stopping tolerances mean the same for any task.
        unit = 1.0 / max(self.mu_, 1e-12)

        def f(x):
            value, grad, margin = values(x.reshape(n, d))
            if self.mode == "paper":
                value = value + self.mu_ * (margin <= 0)
            return unit * float(value.sum()), unit * np.ascontiguousarray(grad).ravel()

        res = minimize(f, starts.ravel(), jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0)] * (n * d),
                       options={"maxiter": 100, "ftol": 1e-7, "gtol": 1e-6})
        return np.clip(res.x.reshape(n, d), 0.0, 1.0)

    def _solve_ipopt(self, x0: np.ndarray, v_u: np.ndarray) -> np.ndarray:
        if self._ipopt is None:
            d_th, d_v = len(self.theta_names_), len(self.variation_names_)
            th, v = ca.MX.sym("theta_u", d_th), ca.MX.sym("v_u", d_v)
            smooth, margin = self._smooth(th, v)
            nlp = {"x": th, "p": v, "f": -smooth}
            if self.constraint:
                nlp["g"] = margin
            opts = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "max_iter": 60, "tol": 1e-6}}
            self._ipopt = ca.nlpsol("perf_query", "ipopt", nlp, opts)
        kwargs = {"lbg": 0.0, "ubg": np.inf} if self.constraint else {}
        sol = self._ipopt(x0=x0, p=v_u, lbx=0.0, ubx=1.0, **kwargs)
        return np.clip(np.asarray(sol["x"]).ravel(), 0.0, 1.0)
