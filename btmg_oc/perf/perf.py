"""PerF: one surrogate over (θ, v) from every evaluation of every training variation; a new
variation's θ̂ by optimising it, with no new trials (paper section IV).

    surrogate(θ, v) = min(r̂(θ, v) - kappa * σ̂(θ, v), cap) - (1 - f̂(θ, v)) * mu

r̂ is the GP's mean reward, σ̂ its standard deviation, f̂ the feasibility: binary (the SVM's
prediction; mode "paper") or sigmoid(margin / tau) (mode "smooth"); cap (`reward_cap`) the
largest training reward by default, so that the optimiser is not drawn to, and the selection
does not prefer, a predicted reward above anything observed. Queries run L-BFGS-B (or IPOPT)
from several points of the θ box, each start its own problem with its own stopping test (the
L-BFGS-B starts evaluated together, one batched call per round: `minimize_batched`), and
answer, by the paper's rule, the best (capped) predicted reward among every point evaluated
on the way that is predicted feasible (the highest surrogate value where none is).
`casadi_function` gives the fitted surrogate's parts to an NLP of one's own.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from threadpoolctl import ThreadpoolController

from btmg_oc.errors import BtmgError
from btmg_oc.learn.method import AdaptationMethod, QueryResult
from btmg_oc.perf.batch_lbfgsb import minimize_batched
from btmg_oc.perf.fast import BatchedSurrogate
from btmg_oc.seeds import latin_hypercube
from btmg_oc.validation import check_choice

# A fitted PerF is its surrogate's expansions (`btmg_oc.perf.surrogate`) and its settings: a
# query (and a model file's loading) needs neither scikit-learn, SciPy's stats nor CasADi, which
# are imported where a fit, a warp or the CasADi / IPOPT path needs them.
if TYPE_CHECKING:
    import casadi as ca

    from btmg_oc.learn.dataset import Dataset
    from btmg_oc.perf.models import FeasibilitySVM, RewardGP

MODES = ("paper", "smooth")
OPTIMIZERS = ("lbfgs", "ipopt")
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
# The named infeasibility penalties (reward units), from the training rewards: "range" their
# full range (max - min), "std" their standard deviation; "K*range" / "K*std" a multiple.
MU_BASES = ("range", "std")
# What mu="auto" means: twice the standard deviation of the training rewards (6,700 on the
# shipped obstacle campaign, where the range is 33,000), the paper's "small factor". Chosen by
# `python -m benchmarks.query_choice` on that campaign (docs/perf_query.md): on held-out
# variations the true success was the same with 2*std as with the range (paper mode 80 %,
# smooth 90 %, margin threshold 1), so the paper's small factor is kept.
MU_AUTO = "2*std"
# Settings that act only when querying (in `_build` and the solvers), not on the fitted models:
# PerF models that differ only in these can share one fit (`PerF.fit_like`).
QUERY_SETTINGS = (
    "mu",
    "mode",
    "tau",
    "kappa",
    "kappa_select",
    "kappa_refine",
    "reward_cap",
    "margin_threshold",
    "constraint",
    "optimizer",
    "n_starts",
    "n_nearest",
    "ipopt_options",
)
# L-BFGS-B per start: its iteration limit and tolerances (on the objective in units of the
# training rewards' range, so that they mean the same for any task and any mu).
LBFGS_OPTIONS = {"maxiter": 100, "ftol": 1e-7, "gtol": 1e-6}
# The refinement of `kappa_refine` (the lower confidence bound from a start's kappa = 0 answer,
# every evaluation an O(n^2) σ̂): it stops when an iteration gains less than 1e-5 of the range
# (0.33 reward units on the shipped obstacle campaign, whose GP noise is about 100). Measured
# there on 30 test variations against 1e-7 / 1e-6: median query 69 against 81 ms, the same
# answer as the exact path to 1 reward unit on 22 against 23 (docs/perf_query.md).
REFINE_OPTIONS = {"maxiter": 100, "ftol": 1e-5, "gtol": 1e-5}


@dataclass(frozen=True)
class Candidates:
    """Points of the unit θ box a query evaluated (all starts, all iterates): `theta_u` (N, d),
    `estimate` (N,) the capped reward estimate min(r̂ - kappa σ̂, cap) (reward units, no
    feasibility term), `margin` (N,) the SVM decision value (less the margin threshold),
    `start` (N,) the start's index (ascending: each start's points in evaluation order), and
    `final` (one per start, or None) the index of each start's converged point (L-BFGS-B's last
    iterate, IPOPT's solution)."""

    theta_u: np.ndarray
    estimate: np.ndarray
    margin: np.ndarray
    start: np.ndarray
    final: np.ndarray | None = None


_MU_EXPECTED = (
    "mu: expected a positive number (reward units), 'auto', 'range', 'std', or 'K*range' / 'K*std' "
    "with K a positive number (e.g. '0.5*std')"
)


def parse_mu(mu: object) -> tuple[float, str | None]:
    """(factor, base) of a `mu` setting: (mu, None) for a number, (K, "range" | "std") for a
    named choice ("auto" is `MU_AUTO`); else `BtmgError` naming the field and the forms."""
    if isinstance(mu, (int, float, np.integer, np.floating)) and not isinstance(mu, bool):
        if not (finite_number(mu) and mu > 0):
            raise BtmgError(f"{_MU_EXPECTED}, got {mu!r}")
        return float(mu), None
    if not isinstance(mu, str):
        raise BtmgError(f"{_MU_EXPECTED}, got {mu!r}")
    text = MU_AUTO if mu.strip() == "auto" else mu.strip()
    factor, star, base = text.rpartition("*")
    try:
        k = float(factor) if star else 1.0
    except ValueError:
        raise BtmgError(f"{_MU_EXPECTED}, got {mu!r}") from None
    if base.strip() not in MU_BASES or not (np.isfinite(k) and k > 0):
        raise BtmgError(f"{_MU_EXPECTED}, got {mu!r}")
    return k, base.strip()


def finite_number(x: object) -> bool:
    """Whether `x` is a finite real number (not a bool); ints of any size included, which
    `np.isfinite` refuses beyond int64."""
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def check_reward_cap(cap: object) -> None:
    """`reward_cap` is "observed", None or a finite number, else `BtmgError`."""
    if cap is None or (isinstance(cap, str) and cap == "observed"):
        return
    if finite_number(cap):
        return
    raise BtmgError(
        "reward_cap: expected 'observed' (the largest training reward), a finite number (reward units) "
        f"or None (off), got {cap!r}"
    )


# The surrogate, in three parts that NumPy and CasADi (`xp`: either module) both evaluate.
def reward_estimate(mean, std, kappa: float, cap: float | None, xp=np):
    """min(r̂ - kappa σ̂, cap): the reward the query trusts (reward units; no cap where None)."""
    estimate = mean - kappa * std
    return estimate if cap is None else xp.fmin(estimate, cap)


def feasibility(margin, mode: str, tau: float, xp=np):
    """f̂ from the SVM margin (less the threshold): 1 where it is > 0, else 0 (mode "paper",
    NumPy only: it has no gradient), or sigmoid(margin / tau) (mode "smooth")."""
    if mode == "paper":
        return (margin > 0).astype(float)
    return 1.0 / (1.0 + xp.exp(-margin / tau))


def surrogate_value(estimate, f, mu: float):
    """The surrogate from the reward estimate and f̂: estimate - (1 - f̂) mu (reward units)."""
    return estimate - (1.0 - f) * mu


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


def check_ipopt_options(options: object) -> None:
    """`options` is a dict of IPOPT option names to numbers or strings, else `BtmgError`
    (whether IPOPT knows them is checked when the NLP is built)."""
    if not (
        isinstance(options, dict)
        and all(
            isinstance(k, str) and isinstance(v, (str, int, float)) and not isinstance(v, bool)
            for k, v in options.items()
        )
    ):
        raise BtmgError(
            "ipopt_options: expected a dict of IPOPT option names to numbers or strings "
            f"(e.g. {{'tol': 1e-6}}), got {options!r}"
        )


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

    Fitted state: `reward_surrogate_` and `feasibility_surrogate_` (`btmg_oc.perf.surrogate`:
    the two models as kernel expansions, arrays only), which every prediction and query uses
    and a model file keeps; `reward_model_` and `feasibility_model_`, the scikit-learn
    estimators they came from, only on the PerF that fitted them (not saved); the training
    variations and their θ* on the unit box; the scales of the named mu and the cap.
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
        self.reward_warp_ = warp_knots(targets, self.reward_warp)
        if self.reward_warp_ is not None:
            targets = self._warp(targets)
        self.reward_model_ = clone(
            self.reward_model if self.reward_model is not None else RewardGP(random_state=self.random_state)
        ).fit(X[rows], targets)
        self.feasibility_model_ = clone(
            self.feasibility_model if self.feasibility_model is not None else FeasibilitySVM()
        ).fit(X, f.astype(int))
        # What PerF keeps and predicts with: the two models as kernel expansions (arrays).
        self.reward_surrogate_ = self.reward_model_.expansion()
        self.feasibility_surrogate_ = self.feasibility_model_.expansion()
        # The scale of the reward estimate, for the named mu and the cap: the training rewards
        # (reward units), or with a warp the warped targets (the units the GP and the query use).
        scale = r if self.reward_warp_ is None else targets
        self.reward_range_, self.reward_std_ = float(np.ptp(scale)), float(np.std(scale))
        self.reward_max_ = float(np.max(scale))
        Vt, theta_star, _ = dataset.T
        self.train_variations_ = self._variation_unit(Vt)
        self.train_theta_star_ = self._theta_unit(theta_star)
        self.n_train_ = len(r)
        self._build()
        return self

    def check_query_settings(self) -> None:
        check_choice(self.mode, MODES, "mode")
        check_choice(self.reward_targets, REWARD_TARGETS, "reward_targets")
        check_choice(self.reward_warp, REWARD_WARPS, "reward_warp")
        nearest = self.n_nearest
        if not (isinstance(nearest, (int, np.integer)) and not isinstance(nearest, bool) and nearest >= 0):
            raise BtmgError(
                "n_nearest: expected an integer >= 0 (starts at the θ* of that many nearest training variations), "
                f"got {nearest!r}"
            )
        check_choice(self.optimizer, OPTIMIZERS, "optimizer")
        parse_mu(self.mu)
        check_reward_cap(self.reward_cap)
        threshold = self.margin_threshold
        if not finite_number(threshold):
            raise BtmgError(
                "margin_threshold: expected a finite number (SVM decision units; 0 = the SVM's boundary), "
                f"got {threshold!r}"
            )
        if self.ipopt_options is not None:
            check_ipopt_options(self.ipopt_options)
        starts = self.n_starts
        if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 0:
            raise BtmgError(f"n_starts: expected an integer >= 0 (LHS starts per query), got {starts!r}")
        if self.n_starts + self.n_nearest < 1:
            raise BtmgError("n_starts, n_nearest: expected at least one start between them, got 0 and 0")
        for name in ("kappa", "kappa_select"):
            value = getattr(self, name)
            if not (finite_number(value) and value >= 0):
                raise BtmgError(f"{name}: expected a number >= 0 (0 = off), got {value!r}")
        refine = self.kappa_refine
        if refine is not None and not (
            isinstance(refine, (int, np.integer)) and not isinstance(refine, bool) and refine >= 1
        ):
            raise BtmgError(
                "kappa_refine: expected None (every start optimises the lower confidence bound) or a positive "
                f"integer (how many of the kappa = 0 answers are refined on it), got {refine!r}"
            )

    def fit_settings(self) -> dict:
        """The settings that decide the fitted state (all but `QUERY_SETTINGS`), comparable
        with ==: two PerF with equal fit settings fit the same models on the same data."""
        out = {}
        for key, value in self.get_params(deep=False).items():
            if key not in QUERY_SETTINGS:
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
        """Take the fitted models of `fitted` (a PerF fitted with the same `fit_settings`, or a
        method holding one, as PerF+K: its `fitted_perf()`) instead of fitting them again; only
        the query settings differ. The models are shared, not copied. Returns self."""
        source = fitted.fitted_perf() if isinstance(fitted, AdaptationMethod) else None
        if source is None:
            raise BtmgError(f"fitted: expected a fitted PerF or a method holding one, got {type(fitted).__name__}")
        fitted = source
        if fitted.fit_settings() != self.fit_settings():
            raise BtmgError(
                f"fitted: expected a PerF fitted with the same settings but for {', '.join(QUERY_SETTINGS)}"
            )
        self.check_query_settings()
        self.__dict__.update({k: v for k, v in vars(fitted).items() if k.endswith("_") and not k.startswith("_")})
        self._build()
        return self

    def _build(self) -> None:
        """The query settings resolved against the fitted state (`mu_`, `cap_`) and the
        surrogate's evaluators (CasADi, and the batched NumPy one where the kernel allows)."""
        factor, base = parse_mu(self.mu)
        self.mu_ = factor if base is None else factor * {"range": self.reward_range_, "std": self.reward_std_}[base]
        self.cap_ = (
            None
            if self.reward_cap is None
            else self.reward_max_
            if self.reward_cap == "observed"
            else float(self._warp(np.array([float(self.reward_cap)]))[0])
        )
        self._casadi = None  # the CasADi functions of the surrogate, built at their first use
        self._ipopt = None  # the IPOPT query's NLP, built at its first use
        self._parts_casadi = None  # its CasADi evaluator
        self._batched = BatchedSurrogate(self.reward_surrogate_, self.feasibility_surrogate_, len(self.theta_names_))

    def _casadi_functions(self) -> tuple[ca.Function, ca.Function, ca.Function]:
        """(models, evaluate, smooth): the fitted models x -> (r_mean, r_std, margin)
        (`export.model_function`), the objective the L-BFGS query follows with its gradient,
        and the smooth surrogate with the margin, as CasADi functions of (θ_u, v_u); built at
        the first call (CasADi is not imported before)."""
        if self._casadi is None:
            import casadi as ca

            from btmg_oc.perf.export import model_function

            d_th, d_v = len(self.theta_names_), len(self.variation_names_)
            F = model_function(self.reward_surrogate_, self.feasibility_surrogate_, d_th + d_v, with_std=self.kappa > 0)
            th, v = ca.MX.sym("theta_u", d_th), ca.MX.sym("v_u", d_v)
            mean, std, decision = F(ca.vertcat(th, v))
            margin = decision - self.margin_threshold
            estimate = reward_estimate(mean, std, self.kappa, self.cap_, xp=ca)
            smooth = surrogate_value(estimate, feasibility(margin, "smooth", self.tau, xp=ca), self.mu_)
            # paper mode: L-BFGS follows the (capped) r̂ - kappa σ̂ (the binary penalty has zero
            # gradient almost everywhere); the penalty is added to the value at evaluation.
            core = smooth if self.mode == "smooth" else estimate
            evaluate = ca.Function(
                "evaluate", [th, v], [-core, -ca.gradient(core, th), margin, estimate, ca.gradient(margin, th)]
            )
            self._casadi = (F, evaluate, ca.Function("smooth", [th, v], [smooth, margin]))
        return self._casadi

    @property
    def _models(self) -> ca.Function:
        return self._casadi_functions()[0]

    @property
    def _evaluate(self) -> ca.Function:
        return self._casadi_functions()[1]

    @property
    def _smooth(self) -> ca.Function:
        return self._casadi_functions()[2]

    def __getstate__(self):
        # A model file keeps the expansions, not the scikit-learn estimators they came from.
        state = self.__dict__.copy()
        for key in (
            "reward_model_",
            "feasibility_model_",
            "_casadi",
            "_ipopt",
            "_parts_casadi",
            "_batched",
            "_threadpools",
        ):
            state.pop(key, None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        if hasattr(self, "reward_surrogate_"):
            self._build()

    # -- the reward warp ---------------------------------------------------------------
    def _warp(self, reward: np.ndarray) -> np.ndarray:
        """Rewards (reward units) to the GP's units (identity without a warp; clamped to the
        warped range outside the training rewards)."""
        knots = getattr(self, "reward_warp_", None)
        return np.asarray(reward, dtype=float) if knots is None else np.interp(reward, knots[0], knots[1])

    def _unwarp(self, value: np.ndarray) -> np.ndarray:
        """The GP's units back to reward units (clamped to the training rewards' range)."""
        knots = getattr(self, "reward_warp_", None)
        return np.asarray(value, dtype=float) if knots is None else np.interp(value, knots[1], knots[0])

    def _unwarp_std(self, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
        """A standard deviation in the GP's units at `mean` to reward units, by the inverse
        map's slope there (a central difference over +-std, at least 1e-3: the map is
        piecewise linear)."""
        if getattr(self, "reward_warp_", None) is None:
            return std
        h = np.maximum(std, 1e-3)
        return std * (self._unwarp(mean + h) - self._unwarp(mean - h)) / (2.0 * h)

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
        out = self.reward_surrogate_.predict(self._inputs(theta, v), return_std=return_std)
        if return_std:
            mean, std = out
            return self._unwarp(mean), self._unwarp_std(mean, std)
        return self._unwarp(out)

    def predict_feasible(self, theta, v) -> np.ndarray:
        return self.margin(theta, v) > 0

    def margin(self, theta, v) -> np.ndarray:
        return self.feasibility_surrogate_.decision_function(self._inputs(theta, v))

    def surrogate(self, theta, v) -> np.ndarray:
        """min(r̂ - kappa σ̂, cap) - (1 - f̂) mu, with f̂ binary (paper) or sigmoid(margin / tau)
        (smooth) and cap `cap_` (none where `reward_cap` is None); reward units (with a
        `reward_warp`, the GP's warped units)."""
        X = self._inputs(theta, v)
        mean, std = self.reward_surrogate_.predict(X, return_std=True)
        margin = self.feasibility_surrogate_.decision_function(X) - self.margin_threshold
        return self._penalised(reward_estimate(mean, std, self.kappa, self.cap_), margin)

    def _penalised(self, estimate: np.ndarray, margin: np.ndarray) -> np.ndarray:
        """The surrogate from the capped reward estimate and the SVM margin (less the threshold)."""
        return surrogate_value(estimate, feasibility(margin, self.mode, self.tau), self.mu_)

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
        F = model_function(self.reward_surrogate_, self.feasibility_surrogate_, d_th + d_v, with_std=with_std)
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
    def _starts(self, v_u: np.ndarray, n_starts: int, seed: int) -> np.ndarray:
        d = len(self.theta_names_)
        starts = latin_hypercube(d, n_starts, np.random.default_rng(seed))
        nearest = np.argsort(np.linalg.norm(self.train_variations_ - v_u, axis=1), kind="stable")[: self.n_nearest]
        return np.vstack([self.train_theta_star_[nearest], starts])

    def query(
        self,
        v,
        optimizer: str | None = None,
        n_starts: int | None = None,
        seed: int | None = None,
        ipopt_options: dict | None = None,
    ) -> QueryResult:
        """θ̂ for variation v: each start optimises the surrogate over the θ box on its own,
        then `select` picks among every point evaluated on the way. `ipopt_options` (IPOPT
        only) go over the model's own `ipopt_options` for this query."""
        t0 = time.perf_counter()
        v = self._check_variation(v)
        optimizer = check_choice(optimizer or self.optimizer, OPTIMIZERS, "optimizer")
        if ipopt_options is not None:
            if optimizer != "ipopt":
                raise BtmgError("ipopt_options: only for the IPOPT query (optimizer='ipopt')")
            check_ipopt_options(ipopt_options)
        n_starts = int(self.n_starts if n_starts is None else n_starts)
        v_u = self._variation_unit(v)
        starts = self._starts(v_u, n_starts, self.random_state if seed is None else seed)
        # One BLAS thread: the evaluations are small matrix products, which threads do not speed
        # up but double the CPU time of (measured), and crawl when other processes hold the cores.
        with self._blas_controller().limit(limits=1, user_api="blas"):
            if optimizer == "lbfgs":
                candidates = self._solve_lbfgs(starts, v_u)
            else:
                candidates = self._solve_ipopt(starts, v_u, ipopt_options)
            best = self.select(candidates, v_u)
        theta = self._theta_from_unit(candidates.theta_u[best])
        X = self._scale(theta, v)
        margin = float(self.feasibility_surrogate_.decision_function(X)[0])
        inside = margin - self.margin_threshold
        if self.kappa > 0:
            mean, std = (float(a[0]) for a in self.reward_surrogate_.predict(X, return_std=True))
        else:  # the standard deviation costs O(n^2) per point: only when it is used
            mean, std = float(self.reward_surrogate_.predict(X)[0]), 0.0
        surrogate = float(
            self._penalised(
                reward_estimate(np.array([mean]), np.array([std]), self.kappa, self.cap_), np.array([inside])
            )[0]
        )
        predicted = float(self._unwarp(np.array([mean]))[0])
        return self._answer(theta, t0, self.query_label(optimizer), predicted, bool(inside > 0), margin, surrogate)

    def query_label(self, optimizer: str | None = None) -> str:
        """What a query solves, as its answers' `method`: "perf-<mode>-lbfgs", or for IPOPT
        "perf-smooth-ipopt" (the smooth surrogate), "perf-smooth-ipopt-constrained" (and the
        margin constraint) or "perf-paper-ipopt-constrained" (paper mode: the capped reward
        estimate subject to the margin constraint, the binary penalty's smooth form)."""
        optimizer = check_choice(optimizer or self.optimizer, OPTIMIZERS, "optimizer")
        if optimizer == "lbfgs":
            return f"perf-{self.mode}-lbfgs"
        constrained = self.mode == "paper" or self.constraint
        return f"perf-{self.mode}-ipopt" + ("-constrained" if constrained else "")

    def _blas_controller(self) -> ThreadpoolController:
        # Found once per model: `threadpool_limits` scans the loaded libraries on every call
        # (2 ms measured with scikit-learn and CasADi loaded, a tenth of a query).
        if getattr(self, "_threadpools", None) is None:
            self._threadpools = ThreadpoolController()
        return self._threadpools

    def select(self, candidates: Candidates, v_u: np.ndarray) -> int:
        """Index of the answer among `candidates` (the paper's rule, over every evaluated
        point; margins less `margin_threshold`): among those predicted feasible (> 0) the highest capped reward
        estimate; where none is, the largest margin (paper mode) or the highest surrogate
        value (smooth mode). Ties (points at the cap) go to
        the larger margin. With `kappa_select` > 0 the best point of each start is ranked
        instead by that score minus kappa_select σ̂ (σ̂ costs O(n^2) a point: a few here)."""
        score = self._rule_score(candidates.estimate, candidates.margin)
        # lexsort: the last key is the primary one; the last index holds the maximum.
        order = np.lexsort((candidates.margin, score))
        if self.kappa_select == 0:
            return int(order[-1])
        # The best point of each start (the last of its points in `order`), finite scores only.
        ranked = order[np.isfinite(score[order])]
        _, last = np.unique(candidates.start[ranked][::-1], return_index=True)
        top = ranked[::-1][last]
        X = np.hstack([candidates.theta_u[top], np.repeat(v_u[None], len(top), axis=0)])
        std = self.reward_surrogate_.predict(X, return_std=True)[1]
        lcb = score[top] - self.kappa_select * std
        return int(top[np.lexsort((candidates.margin[top], lcb))[-1]])

    def _evaluator(self, v_u: np.ndarray, margin_gradient: bool = False, kappa: float | None = None):
        """For v (unit box): θ_u (S, d) -> (objective to minimise (S,) without the paper
        mode's binary penalty, its θ-gradient (S, d), margin (S,), capped reward estimate
        (S,)[, the margin's θ-gradient (S, d) with `margin_gradient`]); by
        `BatchedSurrogate` (with kappa > 0, its exact σ̂ by the cached precision matrix) or,
        for a kernel it cannot expand, the CasADi function. `kappa` (batched only): in place of
        the model's (0: without σ̂)."""
        kappa = self.kappa if kappa is None else float(kappa)
        if self._batched is not None:
            fast = self._batched
            with_std = kappa > 0
            if with_std and getattr(fast, "precision", None) is None:
                fast.enable_std(self.reward_surrogate_)
            fast.prepare(v_u)
            cap = self.cap_

            def evaluate(X: np.ndarray):
                if with_std:  # the lower confidence bound r̂ - kappa σ̂ in place of r̂
                    mean, gmean, decision, gmargin, std, gstd = fast(X, with_std=True)
                    mean, gmean = mean - kappa * std, gmean - kappa * gstd
                else:
                    mean, gmean, decision, gmargin = fast(X)
                margin = decision - self.margin_threshold
                if cap is not None and np.any(mean > cap):  # above the cap the estimate is flat
                    above = mean > cap
                    mean, gmean = np.where(above, cap, mean), np.where(above[:, None], 0.0, gmean)
                if self.mode == "smooth":
                    f = feasibility(margin, "smooth", self.tau)
                    value = surrogate_value(mean, f, self.mu_)
                    grad = gmean + (self.mu_ / self.tau) * (f * (1.0 - f))[:, None] * gmargin
                    out = -value, -grad, margin, mean
                else:
                    out = -mean, -gmean, margin, mean
                return (*out, gmargin) if margin_gradient else out

            return evaluate
        F = self._evaluate

        def evaluate(X: np.ndarray):
            out = [F(x, v_u) for x in X]
            value, margin, estimate = (np.array([float(o[i]) for o in out]) for i in (0, 2, 3))
            grad, gmargin = (np.array([np.asarray(o[i]).ravel() for o in out]) for i in (1, 4))
            return (value, grad, margin, estimate, gmargin) if margin_gradient else (value, grad, margin, estimate)

        return evaluate

    def _solve_lbfgs(self, starts: np.ndarray, v_u: np.ndarray) -> Candidates:
        """Each start its own L-BFGS-B problem (own line searches and stopping test: a start
        stuck on the binary penalty stops alone), all starts still running evaluated in one
        batched call per round (`minimize_batched`), every evaluated point recorded. With
        kappa > 0 and `kappa_refine` set: `_solve_refined`."""
        if self.kappa > 0 and self.kappa_refine is not None and self._batched is not None:
            return self._solve_refined(starts, v_u)
        return self._run_lbfgs(self._evaluator(v_u), starts)

    def _solve_refined(self, starts: np.ndarray, v_u: np.ndarray) -> Candidates:
        """The lower confidence bound at the cost of a few starts: every start optimises the
        surrogate without σ̂ (kappa = 0: no O(n^2) work); each start's answer (its best point
        by `select`'s rule) is scored with the exact σ̂ (one batch), and the `kappa_refine`
        answers that rank best by the same rule on r̂ - kappa σ̂ are refined on it by L-BFGS-B
        from there (`REFINE_OPTIONS`), with the exact σ̂. Candidates:
        each refined start's points (the first is its kappa = 0 answer), and for every other
        start its kappa = 0 answer alone, all scored with σ̂."""
        first = self._run_lbfgs(self._evaluator(v_u, kappa=0.0), starts)
        best = np.array(
            [np.flatnonzero(first.start == s)[self._rule_best(first, first.start == s)] for s in range(len(starts))]
        )
        exact = self._evaluator(v_u)
        # The starts ranked by their answers' lower confidence bound (one O(n^2) batch).
        _, _, margin_all, estimate_all = exact(first.theta_u[best])
        ranked = np.lexsort((margin_all, self._rule_score(estimate_all, margin_all)))[::-1]
        refine = np.sort(ranked[: self.kappa_refine])
        rest = np.setdiff1d(np.arange(len(starts)), refine)
        second = self._run_lbfgs(exact, first.theta_u[best[refine]], REFINE_OPTIONS)
        margin, estimate = margin_all[rest], estimate_all[rest]
        # Start by start (ascending), each refined start's points in its evaluation order.
        owner = np.concatenate([refine[second.start], rest])
        order = np.argsort(owner, kind="stable")
        theta = np.vstack([second.theta_u, first.theta_u[best[rest]]])[order]
        start = owner[order]
        final_of = np.empty(len(starts), dtype=int)
        position = np.empty(len(order), dtype=int)
        position[order] = np.arange(len(order))
        final_of[refine] = position[second.final]
        final_of[rest] = position[len(second.start) + np.arange(len(rest))]
        return Candidates(
            theta,
            np.concatenate([second.estimate, estimate])[order],
            np.concatenate([second.margin, margin])[order],
            start,
            final_of,
        )

    def _rule_score(self, estimate: np.ndarray, margin: np.ndarray) -> np.ndarray:
        """`select`'s score (higher is better; ties to the larger margin) over a set of points:
        where any is predicted feasible the capped estimate of those (-inf elsewhere); else
        the margin (paper mode) or the surrogate value (smooth mode)."""
        feasible = margin > 0
        if feasible.any():
            return np.where(feasible, estimate, -np.inf)
        if self.mode == "paper":
            # The binary surrogate is r̂ - mu at every candidate: its maximum would be the most
            # optimistic of points all predicted infeasible. The largest margin is the one
            # most likely feasible instead.
            return margin
        return self._penalised(estimate, margin)

    def _rule_best(self, candidates: Candidates, mask: np.ndarray) -> int:
        """Index, within the points `mask` selects, of the best by `select`'s rule without
        `kappa_select`."""
        estimate, margin = candidates.estimate[mask], candidates.margin[mask]
        return int(np.lexsort((margin, self._rule_score(estimate, margin)))[-1])

    def _run_lbfgs(self, evaluate, starts: np.ndarray, options: dict = LBFGS_OPTIONS) -> Candidates:
        """L-BFGS-B from each start on `evaluate` (`_evaluator`'s form), batched (`options`:
        `minimize_batched`'s tolerances)."""
        # In units of the training rewards' range, so that the tolerances mean the same for any
        # task and any mu.
        unit = 1.0 / max(self.reward_range_, 1e-12)
        paper = self.mode == "paper"
        points, estimates, margins, index = [], [], [], []

        def objective(X: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            value, grad, margin, estimate = evaluate(X)
            points.append(X.copy())
            estimates.append(estimate)
            margins.append(margin)
            index.append(owner)
            penalty = np.where(margin <= 0, self.mu_, 0.0) if paper else 0.0
            return unit * (value + penalty), unit * grad

        result = minimize_batched(objective, starts, 0.0, 1.0, **options)
        index = np.concatenate(index)
        # Start by start, each in its own evaluation order (a stable sort of the rounds).
        order = np.argsort(index, kind="stable")
        start = index[order]
        first = np.searchsorted(start, np.arange(len(starts)))
        return Candidates(
            np.clip(np.concatenate(points)[order], 0.0, 1.0),
            np.concatenate(estimates)[order],
            np.concatenate(margins)[order],
            start,
            first + result.final_index,
        )

    def _solve_ipopt(self, starts: np.ndarray, v_u: np.ndarray, options: dict | None = None) -> Candidates:
        """IPOPT from all starts in one NLP (`IpoptQuery`: built at the first IPOPT query and
        reused while the starts' count, the settings and the options stay). Smooth mode: the
        smooth surrogate (with `constraint`, subject to margin >= 0 too). Paper mode: its
        binary penalty has no gradient, so IPOPT maximises the capped reward estimate subject
        to margin >= 0 (margins less the threshold), which is the paper surrogate's maximum
        for any penalty larger than the estimate's range over the box; `select` then applies
        the paper rule to every point IPOPT evaluated and each start's solution."""
        from btmg_oc.perf.ipopt_query import IpoptQuery, QueryProblem

        options = {**(self.ipopt_options or {}), **(options or {})}
        parts, exact = self._ipopt_parts(v_u)
        problem = QueryProblem(
            d=len(self.theta_names_),
            smooth=self.mode == "smooth",
            constrained=self.mode == "paper" or bool(self.constraint),
            mu=float(self.mu_),
            tau=float(self.tau),
            cap=self.cap_,
            unit=1.0 / max(self.reward_range_, 1e-12),
            exact_hessian=exact,
        )
        query = self._ipopt
        if query is None or query.requested != options or query.problem != problem or query.n_starts != len(starts):
            self._ipopt = query = IpoptQuery(problem, len(starts), options)
        solutions, visited = query.solve(parts, starts)
        # Every point IPOPT evaluated (as for L-BFGS), start by start in evaluation order, and
        # each start's solution (clipped to the box) last.
        _, _, margin, estimate = self._evaluator(v_u)(solutions)
        theta = np.stack([np.clip(p[0], 0.0, 1.0) for p in visited] + [solutions], axis=1)  # (S, k + 1, d)
        means = np.stack([p[1] for p in visited], axis=1)
        cap = np.inf if self.cap_ is None else self.cap_
        est = np.hstack([np.fmin(means, cap), estimate[:, None]])
        marg = np.hstack([np.stack([p[2] for p in visited], axis=1), margin[:, None]])
        n, k = theta.shape[:2]
        return Candidates(
            theta.reshape(n * k, -1),
            est.reshape(-1),
            marg.reshape(-1),
            np.repeat(np.arange(n), k),
            k * np.arange(1, n + 1) - 1,
        )

    def _ipopt_parts(self, v_u: np.ndarray):
        """(parts, exact) for the IPOPT query at v (unit box): `ipopt_query.Parts` of the
        reward estimate r̂ - kappa σ̂ (before the cap) and the margin less the threshold, and
        whether it gives second derivatives: the batched NumPy expansions (exact Hessians
        without σ̂; with it, first derivatives only), or, for a kernel they cannot expand,
        CasADi's derivatives of the exported models a point at a time."""
        threshold, kappa = self.margin_threshold, self.kappa
        fast = self._batched
        if fast is not None:
            if kappa > 0 and getattr(fast, "precision", None) is None:
                fast.enable_std(self.reward_surrogate_)
            fast.prepare(v_u)

            def parts(X: np.ndarray, hessian: bool):
                if hessian:
                    return fast.hessians(X)
                if kappa > 0:
                    mean, gmean, decision, gmargin, std, gstd = fast(X, with_std=True)
                    mean, gmean = mean - kappa * std, gmean - kappa * gstd
                else:
                    mean, gmean, decision, gmargin = fast(X)
                return mean, gmean, decision - threshold, gmargin

            return parts, kappa == 0
        if self._parts_casadi is None:
            import casadi as ca

            d_th, d_v = len(self.theta_names_), len(self.variation_names_)
            th, v = ca.MX.sym("theta_u", d_th), ca.MX.sym("v_u", d_v)
            mean, std, decision = self._models(ca.vertcat(th, v))
            estimate = mean - kappa * std
            self._parts_casadi = ca.Function(
                "ipopt_parts",
                [th, v],
                [
                    estimate,
                    ca.gradient(estimate, th),
                    decision - threshold,
                    ca.gradient(decision, th),
                    ca.hessian(estimate, th)[0],
                    ca.hessian(decision, th)[0],
                ],
            )
        F = self._parts_casadi

        def parts(X: np.ndarray, hessian: bool):
            out = [[np.asarray(o, dtype=float) for o in F(x, v_u)] for x in X]
            if hessian:
                return np.stack([o[4] for o in out]), np.stack([o[5] for o in out])
            scalars = (np.array([float(o[i]) for o in out]) for i in (0, 2))
            vectors = (np.stack([o[i].ravel() for o in out]) for i in (1, 3))
            (mean, margin), (gmean, gmargin) = scalars, vectors
            return mean, gmean, margin, gmargin

        return parts, True

    def candidates(
        self, v, n: int, n_starts: int | None = None, seed: int | None = None, min_distance: float = 0.02
    ) -> np.ndarray:
        """Up to n distinct θ for variation v ((m, d_θ), physical units, m <= n), best first:
        the answer of `query(v, n_starts=n_starts, seed=seed)` (L-BFGS), then the best point
        of each of its other independent starts, ranked by `select`'s rule. A point closer
        than `min_distance` times the unit box's diagonal to a better one is left out; where
        the query's starts give fewer than n, as many LHS starts again (seed + 1) add theirs."""
        v = self._check_variation(v)
        if not (isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 1):
            raise BtmgError(f"n: expected a positive integer (candidates to return), got {n!r}")
        v_u = self._variation_unit(v)
        n_starts = int(n_starts or self.n_starts)
        seed = self.random_state if seed is None else int(seed)
        limit = float(min_distance) * math.sqrt(len(self.theta_names_))
        chosen: list[np.ndarray] = []
        with self._blas_controller().limit(limits=1, user_api="blas"):
            for round_seed in (seed, seed + 1):
                c = self._solve_lbfgs(self._starts(v_u, n_starts, round_seed), v_u)
                best = [self.select(c, v_u)]  # the query's answer first (same starts, same rule)
                for s in np.unique(c.start):
                    mask = np.flatnonzero(c.start == s)
                    sub = Candidates(c.theta_u[mask], c.estimate[mask], c.margin[mask], c.start[mask])
                    best.append(int(mask[self.select(sub, v_u)]))
                head, rest = best[0], np.array(best[1:])
                feasible = c.margin[rest] > 0
                if feasible.any():
                    score = np.where(feasible, c.estimate[rest], -np.inf)
                else:
                    score = (
                        c.margin[rest] if self.mode == "paper" else self._penalised(c.estimate[rest], c.margin[rest])
                    )
                # Infeasible ones after the feasible ones, by margin (the paper mode's fallback).
                order = np.lexsort((c.margin[rest], np.where(np.isfinite(score), score, -np.inf), feasible))[::-1]
                for k in [head, *rest[order]]:
                    if len(chosen) < n and all(np.linalg.norm(c.theta_u[k] - u) > limit for u in chosen):
                        chosen.append(c.theta_u[k])
                if len(chosen) >= n:
                    break
        return np.array([self._theta_from_unit(u) for u in chosen])
