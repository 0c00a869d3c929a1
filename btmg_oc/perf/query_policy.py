"""PerF's query policy: how a variation's θ̂ is found on a fitted surrogate (`PerfSurrogate`).

    surrogate(θ, v) = min(r̂(θ, v) - kappa * σ̂(θ, v), cap) - (1 - f̂(θ, v)) * mu

`QueryPolicy` holds the settings (the penalty mu, the mode of f̂, the cap, the margin
threshold, the optimiser and its starts); `QueryPolicy.bind(surrogate)` resolves them against a
fitted surrogate (mu and the cap in its units) as a `SurrogateQuery`, which optimises: L-BFGS-B
(or IPOPT) from several points of the unit θ box, each start its own problem with its own
stopping test (the L-BFGS-B starts evaluated together, one batched call per round:
`minimize_batched`), and the paper's rule for the answer: the best (capped) predicted reward
among every point evaluated on the way that is predicted feasible (the highest surrogate value
where none is). Everything here is on the unit box (θ then v, as the models saw them); PerF
(`btmg_oc.perf.perf`) maps to and from the task's units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from threadpoolctl import ThreadpoolController

from btmg_oc.errors import BtmgError
from btmg_oc.perf.batch_lbfgsb import minimize_batched
from btmg_oc.perf.fast import BatchedSurrogate
from btmg_oc.perf.surrogate import PerfSurrogate
from btmg_oc.seeds import latin_hypercube
from btmg_oc.validation import check_choice

MODES = ("paper", "smooth")
OPTIMIZERS = ("lbfgs", "ipopt")
# The named infeasibility penalties (reward units), from the training rewards: "range" their
# full range (max - min), "std" their standard deviation; "K*range" / "K*std" a multiple.
MU_BASES = ("range", "std")
# What mu="auto" means: twice the standard deviation of the training rewards (6,700 on the
# shipped obstacle campaign, where the range is 33,000), the paper's "small factor". Chosen by
# `python -m benchmarks.query_choice` on that campaign (docs/perf_query.md): on held-out
# variations the true success was the same with 2*std as with the range (paper mode 80 %,
# smooth 90 %, margin threshold 1), so the paper's small factor is kept.
MU_AUTO = "2*std"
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


def _count(value: object, low: int) -> bool:
    """Whether `value` is an integer (not a bool) >= low."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= low


@dataclass(frozen=True)
class QueryPolicy:
    """How PerF answers a variation: the surrogate's form and its optimiser (`PerF`'s query
    settings, under its names; `PerF` documents each). Models that differ only in their
    policy share one fitted surrogate (`PerF.fit_like`)."""

    mu: float | str = "auto"
    mode: str = "paper"
    tau: float = 0.5
    kappa: float = 0.0
    kappa_select: float = 0.0
    kappa_refine: int | None = None
    reward_cap: float | str | None = "observed"
    margin_threshold: float = 1.0
    constraint: bool = False
    optimizer: str = "lbfgs"
    n_starts: int = 5
    n_nearest: int = 3
    ipopt_options: dict | None = None

    def check(self) -> None:
        """`BtmgError` naming the first setting out of its form."""
        check_choice(self.mode, MODES, "mode")
        if not _count(self.n_nearest, 0):
            raise BtmgError(
                "n_nearest: expected an integer >= 0 (starts at the θ* of that many nearest training variations), "
                f"got {self.n_nearest!r}"
            )
        check_choice(self.optimizer, OPTIMIZERS, "optimizer")
        parse_mu(self.mu)
        check_reward_cap(self.reward_cap)
        if not finite_number(self.margin_threshold):
            raise BtmgError(
                "margin_threshold: expected a finite number (SVM decision units; 0 = the SVM's boundary), "
                f"got {self.margin_threshold!r}"
            )
        if self.ipopt_options is not None:
            check_ipopt_options(self.ipopt_options)
        if not _count(self.n_starts, 0):
            raise BtmgError(f"n_starts: expected an integer >= 0 (LHS starts per query), got {self.n_starts!r}")
        if self.n_starts + self.n_nearest < 1:
            raise BtmgError("n_starts, n_nearest: expected at least one start between them, got 0 and 0")
        for name in ("kappa", "kappa_select"):
            value = getattr(self, name)
            if not (finite_number(value) and value >= 0):
                raise BtmgError(f"{name}: expected a number >= 0 (0 = off), got {value!r}")
        if self.kappa_refine is not None and not _count(self.kappa_refine, 1):
            raise BtmgError(
                "kappa_refine: expected None (every start optimises the lower confidence bound) or a positive "
                f"integer (how many of the kappa = 0 answers are refined on it), got {self.kappa_refine!r}"
            )

    def label(self, optimizer: str | None = None) -> str:
        """What a query solves, as its answers' `method`: "perf-<mode>-lbfgs", or for IPOPT
        "perf-smooth-ipopt" (the smooth surrogate), "perf-smooth-ipopt-constrained" (and the
        margin constraint) or "perf-paper-ipopt-constrained" (paper mode: the capped reward
        estimate subject to the margin constraint, the binary penalty's smooth form)."""
        optimizer = check_choice(optimizer or self.optimizer, OPTIMIZERS, "optimizer")
        if optimizer == "lbfgs":
            return f"perf-{self.mode}-lbfgs"
        constrained = self.mode == "paper" or self.constraint
        return f"perf-{self.mode}-ipopt" + ("-constrained" if constrained else "")

    def bind(self, surrogate: PerfSurrogate) -> SurrogateQuery:
        """This policy on a fitted surrogate (settings checked)."""
        self.check()
        return SurrogateQuery(self, surrogate)


# The settings a policy holds, in its order: what two PerF models may differ in and share a fit.
POLICY_SETTINGS = tuple(f.name for f in fields(QueryPolicy))


class SurrogateQuery:
    """A `QueryPolicy` on a fitted `PerfSurrogate`: `mu` and `cap` resolved in the surrogate's
    units (reward units, or the warped ones), the batched NumPy evaluator, and what is built at
    its first use and reused (the GP's precision for σ̂, the IPOPT NLP, the CasADi reference
    functions). All θ and v on the unit box."""

    def __init__(self, policy: QueryPolicy, surrogate: PerfSurrogate) -> None:
        self.policy, self.surrogate = policy, surrogate
        factor, base = parse_mu(policy.mu)
        self.mu = (
            factor if base is None else factor * {"range": surrogate.reward_range, "std": surrogate.reward_std}[base]
        )
        cap = policy.reward_cap
        self.cap = (
            None
            if cap is None
            else surrogate.reward_max
            if cap == "observed"
            else float(surrogate.warp_reward(np.array([float(cap)]))[0])
        )
        self.batched = BatchedSurrogate(surrogate.reward, surrogate.feasibility, surrogate.d_theta)
        self.ipopt = None  # the IPOPT query's NLP (`ipopt_query.IpoptQuery`), built at its first use
        self._casadi = None
        # Found once: `threadpool_limits` scans the loaded libraries on every call (2 ms
        # measured with scikit-learn and CasADi loaded, a tenth of a query).
        self._threadpools = ThreadpoolController()

    def single_blas_thread(self):
        """A context with one BLAS thread: the evaluations are small matrix products, which
        threads do not speed up but double the CPU time of (measured), and crawl when other
        processes hold the cores."""
        return self._threadpools.limit(limits=1, user_api="blas")

    # -- the surrogate's value ---------------------------------------------------------
    def penalised(self, estimate: np.ndarray, margin: np.ndarray) -> np.ndarray:
        """The surrogate from the capped reward estimate and the SVM margin (less the threshold)."""
        return surrogate_value(estimate, feasibility(margin, self.policy.mode, self.policy.tau), self.mu)

    def value(self, Z: np.ndarray) -> np.ndarray:
        """The surrogate at the rows of Z (θ then v, unit box)."""
        mean, std = self.surrogate.reward.predict(Z, return_std=True)
        margin = self.surrogate.feasibility.decision_function(Z) - self.policy.margin_threshold
        return self.penalised(reward_estimate(mean, std, self.policy.kappa, self.cap), margin)

    def score(self, z: np.ndarray) -> tuple[float, float, float]:
        """(margin, surrogate value, the GP's mean) at one point z (θ then v, unit box): what an
        answer reports (σ̂, O(n^2), only where kappa uses it)."""
        X = np.atleast_2d(z)
        margin = float(self.surrogate.feasibility.decision_function(X)[0])
        inside = margin - self.policy.margin_threshold
        if self.policy.kappa > 0:
            mean, std = (float(a[0]) for a in self.surrogate.reward.predict(X, return_std=True))
        else:
            mean, std = float(self.surrogate.reward.predict(X)[0]), 0.0
        estimate = reward_estimate(np.array([mean]), np.array([std]), self.policy.kappa, self.cap)
        return margin, float(self.penalised(estimate, np.array([inside]))[0]), mean

    def casadi_functions(self):
        """(models, evaluate, smooth) as CasADi functions of (θ_u, v_u), the reference the
        batched evaluator is checked against: the fitted models x -> (r_mean, r_std, margin)
        (`export.model_function`), the objective the L-BFGS query follows and its gradient
        (as `evaluator`'s outputs), and the smooth surrogate with the margin. Built at the first
        call (CasADi is not imported before)."""
        if self._casadi is None:
            import casadi as ca

            from btmg_oc.perf.export import model_function

            policy, s = self.policy, self.surrogate
            d_th, d_v = s.d_theta, s.d_variation
            F = model_function(s.reward, s.feasibility, d_th + d_v, with_std=policy.kappa > 0)
            th, v = ca.MX.sym("theta_u", d_th), ca.MX.sym("v_u", d_v)
            mean, std, decision = F(ca.vertcat(th, v))
            margin = decision - policy.margin_threshold
            estimate = reward_estimate(mean, std, policy.kappa, self.cap, xp=ca)
            smooth = surrogate_value(estimate, feasibility(margin, "smooth", policy.tau, xp=ca), self.mu)
            # paper mode: L-BFGS follows the (capped) r̂ - kappa σ̂ (the binary penalty has zero
            # gradient almost everywhere); the penalty is added to the value at evaluation.
            core = smooth if policy.mode == "smooth" else estimate
            evaluate = ca.Function(
                "evaluate", [th, v], [-core, -ca.gradient(core, th), margin, estimate, ca.gradient(margin, th)]
            )
            self._casadi = (F, evaluate, ca.Function("smooth", [th, v], [smooth, margin]))
        return self._casadi

    # -- a query -----------------------------------------------------------------------
    def starts(self, v_u: np.ndarray, n_starts: int, seed: int) -> np.ndarray:
        """The θ* of the `n_nearest` training variations nearest v, then `n_starts` LHS points
        drawn by `seed`."""
        s = self.surrogate
        lhs = latin_hypercube(s.d_theta, n_starts, np.random.default_rng(seed))
        nearest = np.argsort(np.linalg.norm(s.train_variations - v_u, axis=1), kind="stable")[: self.policy.n_nearest]
        return np.vstack([s.train_theta_star[nearest], lhs])

    def solve(
        self, starts: np.ndarray, v_u: np.ndarray, optimizer: str, ipopt_options: dict | None = None
    ) -> Candidates:
        """Every point the optimiser evaluated from `starts` at v (the caller holds one BLAS thread)."""
        if optimizer == "lbfgs":
            return self.solve_lbfgs(starts, v_u)
        return self.solve_ipopt(starts, v_u, ipopt_options)

    def select(self, candidates: Candidates, v_u: np.ndarray) -> int:
        """Index of the answer among `candidates` (the paper's rule, over every evaluated
        point; margins less `margin_threshold`): among those predicted feasible (> 0) the
        highest capped reward estimate; where none is, the largest margin (paper mode) or the
        highest surrogate value (smooth mode). Ties (points at the cap) go to the larger
        margin. With `kappa_select` > 0 the best point of each start is ranked instead by that
        score minus kappa_select σ̂ (σ̂ costs O(n^2) a point: a few here)."""
        score = self.rule_score(candidates.estimate, candidates.margin)
        # lexsort: the last key is the primary one; the last index holds the maximum.
        order = np.lexsort((candidates.margin, score))
        if self.policy.kappa_select == 0:
            return int(order[-1])
        # The best point of each start (the last of its points in `order`), finite scores only.
        ranked = order[np.isfinite(score[order])]
        _, last = np.unique(candidates.start[ranked][::-1], return_index=True)
        top = ranked[::-1][last]
        X = np.hstack([candidates.theta_u[top], np.repeat(v_u[None], len(top), axis=0)])
        std = self.surrogate.reward.predict(X, return_std=True)[1]
        lcb = score[top] - self.policy.kappa_select * std
        return int(top[np.lexsort((candidates.margin[top], lcb))[-1]])

    def evaluator(self, v_u: np.ndarray, margin_gradient: bool = False, kappa: float | None = None):
        """For v (unit box): θ_u (S, d) -> (objective to minimise (S,) without the paper
        mode's binary penalty, its θ-gradient (S, d), margin (S,), capped reward estimate
        (S,)[, the margin's θ-gradient (S, d) with `margin_gradient`]); by the batched
        expansions (with kappa > 0, the exact σ̂ by the cached precision matrix). `kappa`: in
        place of the policy's (0: without σ̂)."""
        policy = self.policy
        kappa = policy.kappa if kappa is None else float(kappa)
        fast = self.batched
        with_std = kappa > 0
        if with_std and getattr(fast, "precision", None) is None:
            fast.enable_std(self.surrogate.reward)
        fast.prepare(v_u)
        cap, mu, tau, threshold, smooth = (
            self.cap,
            self.mu,
            policy.tau,
            policy.margin_threshold,
            policy.mode == "smooth",
        )

        def evaluate(X: np.ndarray):
            if with_std:  # the lower confidence bound r̂ - kappa σ̂ in place of r̂
                mean, gmean, decision, gmargin, std, gstd = fast(X, with_std=True)
                mean, gmean = mean - kappa * std, gmean - kappa * gstd
            else:
                mean, gmean, decision, gmargin = fast(X)
            margin = decision - threshold
            if cap is not None and np.any(mean > cap):  # above the cap the estimate is flat
                above = mean > cap
                mean, gmean = np.where(above, cap, mean), np.where(above[:, None], 0.0, gmean)
            if smooth:
                f = feasibility(margin, "smooth", tau)
                value = surrogate_value(mean, f, mu)
                grad = gmean + (mu / tau) * (f * (1.0 - f))[:, None] * gmargin
                out = -value, -grad, margin, mean
            else:
                out = -mean, -gmean, margin, mean
            return (*out, gmargin) if margin_gradient else out

        return evaluate

    def solve_lbfgs(self, starts: np.ndarray, v_u: np.ndarray) -> Candidates:
        """Each start its own L-BFGS-B problem (own line searches and stopping test: a start
        stuck on the binary penalty stops alone), all starts still running evaluated in one
        batched call per round (`minimize_batched`), every evaluated point recorded. With
        kappa > 0 and `kappa_refine` set: `solve_refined`."""
        if self.policy.kappa > 0 and self.policy.kappa_refine is not None:
            return self.solve_refined(starts, v_u)
        return self.run_lbfgs(self.evaluator(v_u), starts)

    def solve_refined(self, starts: np.ndarray, v_u: np.ndarray) -> Candidates:
        """The lower confidence bound at the cost of a few starts: every start optimises the
        surrogate without σ̂ (kappa = 0: no O(n^2) work); each start's answer (its best point
        by `select`'s rule) is scored with the exact σ̂ (one batch), and the `kappa_refine`
        answers that rank best by the same rule on r̂ - kappa σ̂ are refined on it by L-BFGS-B
        from there (`REFINE_OPTIONS`), with the exact σ̂. Candidates: each refined start's
        points (the first is its kappa = 0 answer), and for every other start its kappa = 0
        answer alone, all scored with σ̂."""
        first = self.run_lbfgs(self.evaluator(v_u, kappa=0.0), starts)
        best = np.array(
            [np.flatnonzero(first.start == s)[self.rule_best(first, first.start == s)] for s in range(len(starts))]
        )
        exact = self.evaluator(v_u)
        # The starts ranked by their answers' lower confidence bound (one O(n^2) batch).
        _, _, margin_all, estimate_all = exact(first.theta_u[best])
        ranked = np.lexsort((margin_all, self.rule_score(estimate_all, margin_all)))[::-1]
        refine = np.sort(ranked[: self.policy.kappa_refine])
        rest = np.setdiff1d(np.arange(len(starts)), refine)
        second = self.run_lbfgs(exact, first.theta_u[best[refine]], REFINE_OPTIONS)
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

    def rule_score(self, estimate: np.ndarray, margin: np.ndarray) -> np.ndarray:
        """`select`'s score (higher is better; ties to the larger margin) over a set of points:
        where any is predicted feasible the capped estimate of those (-inf elsewhere); else
        the margin (paper mode) or the surrogate value (smooth mode)."""
        feasible = margin > 0
        if feasible.any():
            return np.where(feasible, estimate, -np.inf)
        if self.policy.mode == "paper":
            # The binary surrogate is r̂ - mu at every candidate: its maximum would be the most
            # optimistic of points all predicted infeasible. The largest margin is the one
            # most likely feasible instead.
            return margin
        return self.penalised(estimate, margin)

    def rule_best(self, candidates: Candidates, mask: np.ndarray) -> int:
        """Index, within the points `mask` selects, of the best by `select`'s rule without
        `kappa_select`."""
        estimate, margin = candidates.estimate[mask], candidates.margin[mask]
        return int(np.lexsort((margin, self.rule_score(estimate, margin)))[-1])

    def run_lbfgs(self, evaluate, starts: np.ndarray, options: dict = LBFGS_OPTIONS) -> Candidates:
        """L-BFGS-B from each start on `evaluate` (`evaluator`'s form), batched (`options`:
        `minimize_batched`'s tolerances)."""
        # In units of the training rewards' range, so that the tolerances mean the same for any
        # task and any mu.
        unit = 1.0 / max(self.surrogate.reward_range, 1e-12)
        paper, mu = self.policy.mode == "paper", self.mu
        points, estimates, margins, index = [], [], [], []

        def objective(X: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            value, grad, margin, estimate = evaluate(X)
            points.append(X.copy())
            estimates.append(estimate)
            margins.append(margin)
            index.append(owner)
            penalty = np.where(margin <= 0, mu, 0.0) if paper else 0.0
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

    def solve_ipopt(self, starts: np.ndarray, v_u: np.ndarray, options: dict | None = None) -> Candidates:
        """IPOPT from all starts in one NLP (`IpoptQuery`: built at the first IPOPT query and
        reused while the starts' count, the settings and the options stay). Smooth mode: the
        smooth surrogate (with `constraint`, subject to margin >= 0 too). Paper mode: its
        binary penalty has no gradient, so IPOPT maximises the capped reward estimate subject
        to margin >= 0 (margins less the threshold), which is the paper surrogate's maximum
        for any penalty larger than the estimate's range over the box; `select` then applies
        the paper rule to every point IPOPT evaluated and each start's solution. `options`
        go over the policy's `ipopt_options`."""
        from btmg_oc.perf.ipopt_query import IpoptQuery, QueryProblem

        policy = self.policy
        options = {**(policy.ipopt_options or {}), **(options or {})}
        problem = QueryProblem(
            d=self.surrogate.d_theta,
            smooth=policy.mode == "smooth",
            constrained=policy.mode == "paper" or bool(policy.constraint),
            mu=float(self.mu),
            tau=float(policy.tau),
            cap=self.cap,
            unit=1.0 / max(self.surrogate.reward_range, 1e-12),
            exact_hessian=policy.kappa == 0,
        )
        query = self.ipopt
        if query is None or query.requested != options or query.problem != problem or query.n_starts != len(starts):
            self.ipopt = query = IpoptQuery(problem, len(starts), options)
        solutions, visited = query.solve(self.ipopt_parts(v_u), starts)
        # Every point IPOPT evaluated (as for L-BFGS), start by start in evaluation order, and
        # each start's solution (clipped to the box) last.
        _, _, margin, estimate = self.evaluator(v_u)(solutions)
        theta = np.stack([np.clip(p[0], 0.0, 1.0) for p in visited] + [solutions], axis=1)  # (S, k + 1, d)
        means = np.stack([p[1] for p in visited], axis=1)
        cap = np.inf if self.cap is None else self.cap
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

    def ipopt_parts(self, v_u: np.ndarray):
        """`ipopt_query.Parts` at v (unit box) from the batched expansions: the reward estimate
        r̂ - kappa σ̂ (before the cap) and the margin less the threshold, with exact first
        derivatives, and exact second derivatives where kappa = 0 (with σ̂ IPOPT takes
        limited-memory BFGS)."""
        threshold, kappa = self.policy.margin_threshold, self.policy.kappa
        fast = self.batched
        if kappa > 0 and getattr(fast, "precision", None) is None:
            fast.enable_std(self.surrogate.reward)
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

        return parts

    def distinct(self, v_u: np.ndarray, n: int, n_starts: int, seed: int, limit: float) -> list[np.ndarray]:
        """Up to n θ_u for v, best first, none within `limit` (unit-box distance) of a better
        one: the query's answer (L-BFGS), then the best point of each of its other starts,
        ranked by `select`'s rule; where they give fewer than n, as many LHS starts again
        (seed + 1) add theirs."""
        chosen: list[np.ndarray] = []
        with self.single_blas_thread():
            for round_seed in (seed, seed + 1):
                c = self.solve_lbfgs(self.starts(v_u, n_starts, round_seed), v_u)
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
                        c.margin[rest]
                        if self.policy.mode == "paper"
                        else self.penalised(c.estimate[rest], c.margin[rest])
                    )
                # Infeasible ones after the feasible ones, by margin (the paper mode's fallback).
                order = np.lexsort((c.margin[rest], np.where(np.isfinite(score), score, -np.inf), feasible))[::-1]
                for k in [head, *rest[order]]:
                    if len(chosen) < n and all(np.linalg.norm(c.theta_u[k] - u) > limit for u in chosen):
                        chosen.append(c.theta_u[k])
                if len(chosen) >= n:
                    break
        return chosen
