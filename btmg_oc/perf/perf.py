"""PerF: one surrogate over (θ, v) from every evaluation of every training variation; a new
variation's θ̂ by optimising it, with no new trials (paper section IV).

    surrogate(θ, v) = min(r̂(θ, v) - kappa * σ̂(θ, v), cap) - (1 - f̂(θ, v)) * mu

r̂ is the GP's mean reward, σ̂ its standard deviation, f̂ the feasibility: binary (the SVM's
prediction; mode "paper") or sigmoid(margin / tau) (mode "smooth"); cap (`reward_cap`) the
largest training reward by default, so that the optimiser is not drawn to, and the selection
does not prefer, a predicted reward above anything observed.

`PerF` is two parts behind one estimator: the fitted surrogate (`surrogate_`, a
`btmg_oc.perf.surrogate.PerfSurrogate`: the two models as kernel expansions, on the unit box)
and the query policy (`policy()`, a `btmg_oc.perf.query_policy.QueryPolicy`: the settings above
and the optimiser, L-BFGS-B or IPOPT from several starts, answering by the paper's rule).
`fit` makes the first, the query settings the second; PerF maps between the task's units and
the unit box. `casadi_function` gives the fitted surrogate's parts to an NLP of one's own.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.learn.method import AdaptationMethod, QueryResult
from btmg_oc.perf.query_policy import (
    OPTIMIZERS,
    POLICY_SETTINGS,
    QueryPolicy,
    SurrogateQuery,
    check_ipopt_options,
)
from btmg_oc.perf.surrogate import PerfSurrogate, apply_knots
from btmg_oc.validation import check_choice

# A fitted PerF is its surrogate's expansions and its settings: a query (and a model file's
# loading) needs neither scikit-learn, SciPy's stats nor CasADi, which are imported where a fit,
# a warp or the CasADi / IPOPT path needs them.
if TYPE_CHECKING:
    import casadi as ca

    from btmg_oc.learn.dataset import Dataset
    from btmg_oc.perf.models import FeasibilitySVM, RewardGP

# Which trials the reward GP is fitted on, and with which targets (`PerF(reward_targets=...)`):
# "all" every trial's reward as recorded; "feasible" the feasible trials only; "floor" every
# trial, each infeasible reward below the lowest feasible one raised to it. The reward model's
# own `clip_quantile` applies after this (and after a `reward_warp`, to the warped targets).
# docs/perf_surrogate.md measures them.
REWARD_TARGETS = ("all", "feasible", "floor")
# The reward GP's output warping (`PerF(reward_warp=...)`): "none" the targets as they are;
# "rank" their normal scores, Phi^-1((rank - 1/2) / n) (ties averaged); "log-gap"
# -log(max - r + delta), delta = `LOG_GAP_DELTA` times the targets' range. Both are monotone maps
# that spread the top of the rewards (where the feasible θ are ranked) and squeeze the cliff
# below; the log of the gap to the best turns a reward that falls linearly with a distance
# (push: 10 exp(-d / 0.051 m) is 10 - 195 d near d = 0, a cone in θ) into its logarithm.
REWARD_WARPS = ("none", "rank", "log-gap")
LOG_GAP_DELTA = 0.01


def reward_targets(reward: np.ndarray, feasible: np.ndarray, which: str) -> tuple[np.ndarray, np.ndarray]:
    """(rows, targets) the reward GP is fitted on, by `PerF(reward_targets=which)`: "all" every
    row and its reward; "feasible" the feasible rows and their rewards (all rows where fewer
    than two are feasible: a GP needs points to fit); "floor" every row, each reward below the
    lowest feasible reward raised to it (as is where none is feasible). Reward units."""
    reward = np.asarray(reward, dtype=float)
    feasible = np.asarray(feasible, dtype=bool)
    which = check_choice(which, REWARD_TARGETS, "reward_targets")
    every = np.arange(len(reward))
    if which == "all" or feasible.sum() < 2:
        return every, reward
    if which == "feasible":
        rows = np.flatnonzero(feasible)
        return rows, reward[rows]
    return every, np.maximum(reward, reward[feasible].min())


def warp_knots(targets: np.ndarray, which: str) -> np.ndarray | None:
    """(2, m) knots (rewards ascending, distinct; their warped values) of the monotone
    piecewise-linear map of `PerF(reward_warp=which)`, or None for "none"."""
    which = check_choice(which, REWARD_WARPS, "reward_warp")
    if which == "none":
        return None
    targets = np.asarray(targets, dtype=float)
    values, first = np.unique(targets, return_index=True)
    if which == "log-gap":
        delta = LOG_GAP_DELTA * max(float(np.ptp(targets)), 1e-12)
        return np.vstack([values, -np.log(values.max() - values + delta)])
    from scipy.stats import norm, rankdata

    ranks = rankdata(targets, method="average")
    z = norm.ppf((ranks - 0.5) / len(targets))
    return np.vstack([values, z[first]])


class PerF(AdaptationMethod):
    """The PerF model (an `AdaptationMethod`: settings here, `fit(dataset)`, learned state in `*_`).

    Parameters
    ----------
    mu: the infeasibility penalty: a positive number (reward units) or named from the
        training rewards: "range" (max - min), "std" (standard deviation), "K*range" or
        "K*std" (K times it, e.g. "0.5*std"); "auto" is `MU_AUTO` ("2*std").
    mode: "paper" (binary f̂, L-BFGS) or "smooth" (sigmoid of the SVM margin).
    tau: margin scale of the smooth f̂. kappa: weight of the GP's standard deviation in the
        optimised surrogate (a lower confidence bound; 0 = off). σ̂ is exact, by a cached
        precision matrix (O(n^2) per point, all running starts in one matrix product; the
        first query computes the matrix, about 2-5 s at n = 2400).
    kappa_select: weight of the GP's standard deviation in the final choice only, among the
        best point of each start (a few O(n^2) evaluations per query; 0 = off).
    kappa_refine: with kappa > 0 and L-BFGS, how the lower confidence bound is optimised.
        None: every start optimises r̂ - kappa σ̂ from its start point (σ̂ at every evaluation of
        every start). A positive integer k: every start first optimises the surrogate without
        σ̂ (as kappa = 0), then the k answers that rank best by `select`'s rule on r̂ - kappa σ̂
        are refined on it from there, σ̂ exact; the candidates are the refined starts' points and the
        other starts' answers, all scored with σ̂. On the 2400-point obstacle campaign, smooth
        mode, kappa = 1, k = 1: median 69 ms a query against 326 ms for None, the same answer
        to 1 reward unit on 22 of 30 variations (docs/perf_query.md). IPOPT, and a kernel
        without the batched NumPy expansion (the CasADi path), ignore it.
    reward_cap: "observed" (the largest training reward), a number (reward units) or None
        (off): the reward estimate is clipped at it while optimising and ranking.
    margin_threshold: the SVM decision value above which a θ counts as predicted feasible (0:
        the SVM's own boundary; default 1, measured in docs/perf_query.md). Everywhere the
        query uses the margin (the binary f̂, the smooth f̂ = sigmoid((margin - threshold) / tau),
        the IPOPT constraint, the choice among candidates) it uses the margin less this
        threshold: the answers stay that far inside the predicted-feasible region instead of
        on its boundary, where the SVM errs.
    constraint: with IPOPT in smooth mode, also require margin >= margin_threshold (paper mode
        always does: see `_solve_ipopt`).
    optimizer: "lbfgs" or "ipopt"; n_starts: starts per query (LHS, drawn by the seed; 0: none), besides
        the θ* of the `n_nearest` training variations nearest v (in the unit variation box;
        default 3, all of them where there are fewer; 10 measured in docs/perf_surrogate.md);
        reward_model / feasibility_model: the estimators (default `RewardGP()` and
        `FeasibilitySVM()`); random_state: seeds fits and start points;
    reward_warp: the reward GP's output warping (`REWARD_WARPS`): "none" (default), "rank"
        (the GP learns the normal scores of its targets' ranks) or "log-gap" (of
        -log(max - r + delta), delta 1 % of the targets' range): monotone maps. The query then
        works in the warped units: the cap is the warped cap, a named mu ("2*std", ...) is
        taken from the warped targets and a numeric mu is in warped units, and `surrogate`
        and `casadi_function`'s "reward" are in them; `predict_reward` and the answers'
        `predicted_reward` map the GP's mean back to reward units (its std by the map's slope
        there);
    reward_targets: which trials the reward GP learns from (`REWARD_TARGETS`): "all" (every
        trial's reward, the default), "feasible" (the feasible trials only: the GP's mean then
        ranks inside the feasible region, and outside it falls back towards the feasible
        trials' mean, where the SVM's penalty decides) or "floor" (every trial, an infeasible
        reward below the lowest feasible one raised to it). On held-out variations of both tasks
        (docs/perf_surrogate.md) "feasible" and the warps rank the held-out feasible trials
        better than the default, but their answers succeed less (push 38-56 % against 74 %,
        obstacle "feasible" 69 % against 93 %): without the cliff of low infeasible rewards
        the GP's mean is over-optimistic away from the data, and the query's argmax goes
        there. The defaults ("all", "none") stay;
    ipopt_options: IPOPT options (name -> value, IPOPT's own names) over
        `btmg_oc.perf.ipopt_query.IPOPT_DEFAULTS` for the IPOPT query.

    Fitted state: `surrogate_` (a `PerfSurrogate`: the two models as kernel expansions,
    arrays only, the training variations and their θ* on the unit box, the scales of the named
    mu and the cap), which every prediction and query uses and a model file keeps;
    `reward_model_` and `feasibility_model_`, the scikit-learn estimators it came from, only on
    the PerF that fitted them (not saved).
    """

    def __init__(
        self,
        mu: float | str = "auto",
        mode: str = "paper",
        tau: float = 0.5,
        kappa: float = 0.0,
        constraint: bool = False,
        optimizer: str = "lbfgs",
        n_starts: int = 5,
        reward_model: RewardGP | None = None,
        feasibility_model: FeasibilitySVM | None = None,
        random_state: int = 0,
        reward_cap: float | str | None = "observed",
        kappa_select: float = 0.0,
        margin_threshold: float = 1.0,
        ipopt_options: dict | None = None,
        kappa_refine: int | None = None,
        reward_targets: str = "all",
        n_nearest: int = 3,
        reward_warp: str = "none",
    ) -> None:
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
        self.reward_cap = reward_cap
        self.kappa_select = kappa_select
        self.margin_threshold = margin_threshold
        self.ipopt_options = ipopt_options
        self.kappa_refine = kappa_refine
        self.reward_targets = reward_targets
        self.n_nearest = n_nearest
        self.reward_warp = reward_warp

    # -- fitting -----------------------------------------------------------------------
    def fit(self, dataset: Dataset) -> PerF:
        from sklearn.base import clone

        from btmg_oc.perf.models import FeasibilitySVM, RewardGP

        self.check_query_settings()
        self._fit_spaces(dataset)
        V, Th, r = dataset.K
        f = dataset.feasible
        X = self._scale(Th, V)
        rows, targets = reward_targets(r, f, self.reward_targets)
        knots = warp_knots(targets, self.reward_warp)
        targets = apply_knots(knots, targets)
        self.reward_model_ = clone(
            self.reward_model if self.reward_model is not None else RewardGP(random_state=self.random_state)
        ).fit(X[rows], targets)
        self.feasibility_model_ = clone(
            self.feasibility_model if self.feasibility_model is not None else FeasibilitySVM()
        ).fit(X, f.astype(int))
        # The scale of the reward estimate, for the named mu and the cap: the training rewards
        # (reward units), or with a warp the warped targets (the units the GP and the query use).
        scale = r if knots is None else targets
        Vt, theta_star, _ = dataset.T
        self.surrogate_ = PerfSurrogate(
            reward=self.reward_model_.expansion(),
            feasibility=self.feasibility_model_.expansion(),
            train_variations=self._variation_unit(Vt),
            train_theta_star=self._theta_unit(theta_star),
            reward_range=float(np.ptp(scale)),
            reward_std=float(np.std(scale)),
            reward_max=float(np.max(scale)),
            n_train=len(r),
            warp=knots,
        )
        return self

    def policy(self) -> QueryPolicy:
        """The query settings as a `QueryPolicy` (not checked: `check_query_settings`)."""
        return QueryPolicy(**{name: getattr(self, name) for name in POLICY_SETTINGS})

    def check_query_settings(self) -> None:
        """`BtmgError` naming the first setting out of its form (the policy's and the fit's)."""
        self.policy().check()
        check_choice(self.reward_targets, REWARD_TARGETS, "reward_targets")
        check_choice(self.reward_warp, REWARD_WARPS, "reward_warp")

    def surrogate_query(self) -> SurrogateQuery:
        """The query policy on the fitted surrogate, made for the current settings and kept
        while they stay (with what it builds at first use: σ̂'s precision, the IPOPT NLP)."""
        self._check_fitted()
        policy = self.policy()
        bound = getattr(self, "_bound", None)
        if bound is None or bound.surrogate is not self.surrogate_ or bound.policy != policy:
            self._bound = bound = policy.bind(self.surrogate_)
        return bound

    @property
    def mu_(self) -> float:
        """The infeasibility penalty resolved on the fitted surrogate (its units)."""
        return self.surrogate_query().mu

    @property
    def cap_(self) -> float | None:
        """The reward cap resolved on the fitted surrogate (its units), None where off."""
        return self.surrogate_query().cap

    def fit_settings(self) -> dict:
        """The settings that decide the fitted state (all but the policy's), comparable with
        ==: two PerF with equal fit settings fit the same models on the same data."""
        out = {}
        for key, value in self.get_params(deep=False).items():
            if key not in POLICY_SETTINGS:
                out[key] = (type(value).__name__, value.get_params()) if hasattr(value, "get_params") else value
        return out

    def fit_key(self) -> tuple:
        return ("PerF", self.fit_settings())

    def set_perf_params(self, **params) -> PerF:
        return self.set_params(**params)

    def perf_mode(self) -> str:
        return self.mode

    def fitted_perf(self) -> PerF | None:
        return self if self.__sklearn_is_fitted__() else None

    def fit_like(self, fitted: AdaptationMethod) -> PerF:
        """Take the fitted surrogate of `fitted` (a PerF fitted with the same `fit_settings`,
        or a method holding one, as PerF+K: its `fitted_perf()`) instead of fitting it again;
        only the query policies differ. The surrogate is shared, not copied. Returns self."""
        source = fitted.fitted_perf() if isinstance(fitted, AdaptationMethod) else None
        if source is None:
            raise BtmgError(f"fitted: expected a fitted PerF or a method holding one, got {type(fitted).__name__}")
        if source.fit_settings() != self.fit_settings():
            raise BtmgError(
                f"fitted: expected a PerF fitted with the same settings but for {', '.join(POLICY_SETTINGS)}"
            )
        self.check_query_settings()
        self._copy_spaces(source)
        self.surrogate_ = source.surrogate_
        for name in ("reward_model_", "feasibility_model_"):
            if hasattr(source, name):
                setattr(self, name, getattr(source, name))
        return self

    def __getstate__(self):
        # A model file keeps the surrogate's expansions, not the scikit-learn estimators they
        # came from, nor what a query builds.
        return {k: v for k, v in self.__dict__.items() if k not in ("reward_model_", "feasibility_model_", "_bound")}

    # -- scaling -----------------------------------------------------------------------
    def _scale(self, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.hstack([self._theta_unit(np.atleast_2d(theta)), self._variation_unit(np.atleast_2d(v))])

    def _inputs(self, theta, v) -> np.ndarray:
        self._check_fitted()
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        v = np.atleast_2d(np.asarray(v, dtype=float))
        if theta.shape[1] != len(self.theta_names_):
            raise BtmgError(
                f"theta: expected {len(self.theta_names_)} values per row "
                f"({', '.join(self.theta_names_)}), got {theta.shape[1]}"
            )
        if v.shape[1] != len(self.variation_names_):
            raise BtmgError(
                f"variation: expected {len(self.variation_names_)} values per row "
                f"({', '.join(self.variation_names_)}), got {v.shape[1]}"
            )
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
        """Predicted reward of θ ((n, d_θ) or (d_θ,)) on v ((d_v,) or (n, d_v)), reward units
        (with a `reward_warp`, the GP's mean mapped back, and its std by the map's slope)."""
        s = self.surrogate_
        out = s.reward.predict(self._inputs(theta, v), return_std=return_std)
        if return_std:
            mean, std = out
            return s.unwarp(mean), s.unwarp_std(mean, std)
        return s.unwarp(out)

    def predict_feasible(self, theta, v) -> np.ndarray:
        return self.margin(theta, v) > 0

    def margin(self, theta, v) -> np.ndarray:
        return self.surrogate_.feasibility.decision_function(self._inputs(theta, v))

    def surrogate(self, theta, v) -> np.ndarray:
        """min(r̂ - kappa σ̂, cap) - (1 - f̂) mu, with f̂ binary (paper) or sigmoid(margin / tau)
        (smooth) and cap `cap_` (none where `reward_cap` is None); reward units (with a
        `reward_warp`, the GP's warped units)."""
        return self.surrogate_query().value(self._inputs(theta, v))

    def casadi_function(self, v=None, with_std: bool = False) -> ca.Function:
        """The fitted surrogate's parts as a CasADi function, for an NLP of your own.

        Inputs: "theta" (d_θ,) in the task's own units (the names and order of
        `theta_names_`; the scaling to the unit box the models saw is inside), and "v"
        (d_v,) in the task's units where `v` is None; else v is fixed at `v` (a parameter of
        the function, not an input). Outputs: "reward" (the GP's mean reward, reward units),
        "std" (its standard deviation, reward units; only `with_std`: O(n^2) per evaluation,
        about 3 ms on 2400 points) and "margin" (the SVM's decision value; PerF counts θ
        predicted feasible where margin > `margin_threshold`). Derivatives of any order are
        exact (CasADi's algorithmic differentiation through the kernel expansions). The
        values equal `predict_reward`, `predict_reward(return_std=True)` and `margin` to 1e-9
        (relative), as tests/test_perf.py checks. With a `reward_warp`, "reward" and "std" are
        the GP's, in its warped units (what the query optimises), not `predict_reward`'s."""
        import casadi as ca

        from btmg_oc.perf.export import model_function

        self._check_fitted()
        d_th, d_v = len(self.theta_names_), len(self.variation_names_)
        F = model_function(self.surrogate_.reward, self.surrogate_.feasibility, d_th + d_v, with_std=with_std)
        theta = ca.MX.sym("theta", d_th)
        lo, span = self.theta_bounds_[:, 0], np.ptp(self.theta_bounds_, axis=1)
        theta_u = (theta - ca.DM(lo)) / ca.DM(span)
        inputs, names = [theta], ["theta"]
        if v is None:
            v_sym = ca.MX.sym("v", d_v)
            vlo, vspan = self.variation_bounds_[:, 0], np.ptp(self.variation_bounds_, axis=1)
            v_u = (v_sym - ca.DM(vlo)) / ca.DM(vspan)
            inputs, names = [theta, v_sym], ["theta", "v"]
        else:
            v_u = ca.DM(self._variation_unit(self._check_variation(v)))
        mean, std, margin = F(ca.vertcat(theta_u, v_u))
        outputs, out_names = (
            ([mean, std, margin], ["reward", "std", "margin"]) if with_std else ([mean, margin], ["reward", "margin"])
        )
        return ca.Function("perf_surrogate", inputs, outputs, names, out_names)

    # -- queries -----------------------------------------------------------------------
    def query(
        self,
        v,
        optimizer: str | None = None,
        n_starts: int | None = None,
        seed: int | None = None,
        ipopt_options: dict | None = None,
    ) -> QueryResult:
        """θ̂ for variation v: each start optimises the surrogate over the θ box on its own,
        then the paper's rule picks among every point evaluated on the way
        (`SurrogateQuery.select`). `ipopt_options` (IPOPT only) go over the model's own
        `ipopt_options` for this query."""
        t0 = time.perf_counter()
        v = self._check_variation(v)
        optimizer = check_choice(optimizer or self.optimizer, OPTIMIZERS, "optimizer")
        if ipopt_options is not None:
            if optimizer != "ipopt":
                raise BtmgError("ipopt_options: only for the IPOPT query (optimizer='ipopt')")
            check_ipopt_options(ipopt_options)
        n_starts = int(self.n_starts if n_starts is None else n_starts)
        v_u = self._variation_unit(v)
        bound = self.surrogate_query()
        starts = bound.starts(v_u, n_starts, self.random_state if seed is None else seed)
        with bound.single_blas_thread():
            candidates = bound.solve(starts, v_u, optimizer, ipopt_options)
            best = bound.select(candidates, v_u)
        theta = self._theta_from_unit(candidates.theta_u[best])
        margin, surrogate, mean = bound.score(self._scale(theta, v)[0])
        predicted = float(self.surrogate_.unwarp(np.array([mean]))[0])
        inside = margin - self.margin_threshold > 0
        return self._answer(theta, t0, self.query_label(optimizer), predicted, bool(inside), margin, surrogate)

    def query_label(self, optimizer: str | None = None) -> str:
        """What a query solves, as its answers' `method` (`QueryPolicy.label`)."""
        return self.policy().label(optimizer)

    def candidates(
        self, v, n: int, n_starts: int | None = None, seed: int | None = None, min_distance: float = 0.02
    ) -> np.ndarray:
        """Up to n distinct θ for variation v ((m, d_θ), physical units, m <= n), best first:
        the answer of `query(v, n_starts=n_starts, seed=seed)` (L-BFGS), then the best point
        of each of its other independent starts, ranked by the paper's rule. A point closer
        than `min_distance` times the unit box's diagonal to a better one is left out; where
        the query's starts give fewer than n, as many LHS starts again (seed + 1) add theirs."""
        v = self._check_variation(v)
        if not (isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 1):
            raise BtmgError(f"n: expected a positive integer (candidates to return), got {n!r}")
        n_starts = int(n_starts or self.n_starts)
        seed = self.random_state if seed is None else int(seed)
        limit = float(min_distance) * math.sqrt(len(self.theta_names_))
        chosen = self.surrogate_query().distinct(self._variation_unit(v), n, n_starts, seed, limit)
        return np.array([self._theta_from_unit(u) for u in chosen])
