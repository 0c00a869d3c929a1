"""PerF training time and held-out accuracy per option of fitting the reward GP, and query
latency per optimiser.

1. The shipped obstacle campaign (`problems/obstacle/datasets/campaign_20x120_seed0.parquet`,
   20 variations x 120 evaluations = 2400 points, θ 6-D, v 3-D), per option of `RewardGP`:
   the wall time of `PerF.fit` on all 2400 points (the CPU time in the note) and the accuracy
   by leave-variations-out cross-validation: 5 folds of 4 variations (variation i is held
   out in fold i mod 5), the out-of-fold predictions of all folds pooled: R² of the reward on
   all held-out points and on the held-out feasible ones (against the raw rewards, also where
   an option winsorises its training targets), balanced accuracy of the feasibility.
2. Synthetic campaigns shaped like the obstacle task's (θ 6-D, v 3-D, 120 evaluations per
   variation, two thirds concentrated near the optimum as BO concentrates them, a
   feasibility boundary through θ space, noisy rewards), so that sizes beyond a real
   campaign can be measured. Sizes are whole variations: 5, 9, 20, 40 variations = 600,
   1080, 2400, 4800 points; the accuracy is measured on 5 other variations.
3. `fit_methods` for every method on the real campaign (PerF's two modes share one fit).
4. Query latency (median over test variations) per mode and optimiser, and with the GP's
   standard deviation in the smooth surrogate (kappa = 1): obstacle, the default PerF on the
   real campaign, each L-BFGS row beside the former path on the same variations in the same
   run (one `minimize` per start; σ̂: the CasADi function a point at a time), with the
   speed-up and whether the answers are the same (budgets: L-BFGS 20 ms, IPOPT 100 ms, with σ̂
   100 ms); push-shaped, a synthetic campaign with θ 4-D, v 4-D, 20 variations x 120 = 2400
   points (budget 200 ms).
5. IPOPT beside L-BFGS per mode on 30 obstacle test variations (`ipopt_figures`): query times,
   how the answers rank by the query's own rule, and both simulated on 20 of them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import minimize
from scipy.stats import qmc
from sklearn.metrics import balanced_accuracy_score, r2_score

from benchmarks.harness import Figure, samples_figure
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf import PerF, RewardGP
from btmg_oc.perf.methods import CAMPAIGN_METHODS, fit_methods
from btmg_oc.perf.query_policy import LBFGS_OPTIONS, Candidates

PER_VARIATION = 120
CAMPAIGN = Path(__file__).resolve().parents[1] / "problems" / "obstacle" / "datasets" / "campaign_20x120_seed0.parquet"
N_FOLDS = 5


def _default_label() -> str:
    gp = RewardGP()
    return (
        f"default ({gp.kernel}, subsample {gp.max_fit_points}, {gp.n_restarts} restarts"
        + (f", winsorised at q={gp.clip_quantile:g}" if gp.clip_quantile is not None else "")
        + ")"
    )


# On the real campaign. The previous default (600 points, 1 restart) took 24 s here: kept as
# the reference the current default was chosen against. Measured once beside these (same
# folds, `RewardGP` seed 0): winsorised at q=0.01 R2 0.397 / feasible -0.264; at q=0.2 (which
# clips 4.7 % of the feasible rewards) 0.224 / 0.670; 600 points at q=0.05 0.340 / -0.202.
REAL_OPTIONS = {
    "Matern, subsample 600, 1 restart (previous default)": RewardGP(
        max_fit_points=600, n_restarts=1, clip_quantile=None
    ),
    "Matern, subsample 600, 0 restarts": RewardGP(max_fit_points=600, n_restarts=0, clip_quantile=None),
    "Matern, subsample 300, 0 restarts": RewardGP(max_fit_points=300, n_restarts=0, clip_quantile=None),
    "RBF, subsample 600, 0 restarts": RewardGP(kernel="rbf", max_fit_points=600, n_restarts=0, clip_quantile=None),
    "Matern, subsample 300, 0 restarts, winsorised at q=0.05": RewardGP(
        max_fit_points=300, n_restarts=0, clip_quantile=0.05
    ),
    "Matern, subsample 300, 0 restarts, winsorised at q=0.1": RewardGP(
        max_fit_points=300, n_restarts=0, clip_quantile=0.1
    ),
    "Matern, subsample 600, 0 restarts, winsorised at q=0.1": RewardGP(
        max_fit_points=600, n_restarts=0, clip_quantile=0.1
    ),
}

SYNTHETIC_OPTIONS = {
    "subsample 600 + condition on all": RewardGP(max_fit_points=600, n_restarts=0, clip_quantile=None),
    "subsample 600, RBF": RewardGP(kernel="rbf", max_fit_points=600, n_restarts=0, clip_quantile=None),
    "full ARD fit (all points)": RewardGP(max_fit_points=None, n_restarts=0, clip_quantile=None),
}


def _same(a: RewardGP, b: RewardGP) -> bool:
    return a.get_params() == b.get_params()


def _with_default(options: dict) -> dict:
    """The options with the default marked (or added first where it is none of them)."""
    default = RewardGP()
    out, found = {}, False
    for name, gp in options.items():
        if _same(gp, default):
            name, found = f"{name} = default", True
        out[name] = gp
    return out if found else {_default_label(): default, **out}


# -- synthetic campaigns ---------------------------------------------------------------------
def _optimum(V: np.ndarray, d_theta: int) -> np.ndarray:
    A = np.linspace(-0.3, 0.3, d_theta * V.shape[1]).reshape(d_theta, V.shape[1])
    return 0.5 + 0.4 * np.tanh((V - 0.5) @ A.T * 2.0)


def _reward(T: np.ndarray, V: np.ndarray) -> np.ndarray:
    return 5000.0 * np.exp(-np.sum((T - _optimum(V, T.shape[1])) ** 2, -1) / (2 * 0.25**2))


def _feasible(T: np.ndarray, V: np.ndarray) -> np.ndarray:
    return T[:, 0] + 0.5 * T[:, 1] > 0.3 + 0.4 * V[:, 0]


def campaign(
    n_variations: int, seed: int = 0, d_theta: int = 6, d_v: int = 3, name: str = "synthetic-obstacle-shape"
) -> Dataset:
    """A synthetic campaign of `n_variations` x 120 evaluations (θ `d_theta`-D, v `d_v`-D)."""
    rng = np.random.default_rng(seed)
    V = qmc.LatinHypercube(d=d_v, seed=seed).random(n_variations)
    rows = []
    for i, v in enumerate(V):
        n_local = 2 * PER_VARIATION // 3
        T = np.vstack(
            [
                rng.random((PER_VARIATION - n_local, d_theta)),
                np.clip(_optimum(v[None], d_theta) + 0.12 * rng.standard_normal((n_local, d_theta)), 0, 1),
            ]
        )
        Vi = np.repeat(v[None], PER_VARIATION, 0)
        r = _reward(T, Vi) + rng.normal(0.0, 150.0, PER_VARIATION)
        f = _feasible(T, Vi)
        for k in range(PER_VARIATION):
            row = {
                "variation_index": i,
                "study": f"syn-v{i:03d}",
                "trial_index": k,
                "reward": r[k],
                "feasible": bool(f[k]),
                "wall_time_s": 0.0,
                "failure_reason": "",
            }
            row.update({f"v:v{j}": v[j] for j in range(d_v)})
            row.update({f"theta:t{j}": T[k, j] for j in range(d_theta)})
            rows.append(row)
    vn, tn = tuple(f"v{j}" for j in range(d_v)), tuple(f"t{j}" for j in range(d_theta))
    bounds_v, bounds_t = np.tile([0.0, 1.0], (d_v, 1)), np.tile([0.0, 1.0], (d_theta, 1))
    return Dataset.from_table(name, vn, tn, pd.DataFrame(rows), bounds_v, bounds_t)


# -- measurements ------------------------------------------------------------------------------
def _timed_fit(model: PerF, data: Dataset) -> tuple[PerF, float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    model.fit(data)
    return model, time.perf_counter() - t0, time.process_time() - c0


def cross_validate(data: Dataset, reward_model: RewardGP, n_folds: int = N_FOLDS) -> tuple[float, float, float]:
    """(R² all, R² feasible, balanced accuracy) of the pooled out-of-fold predictions, the
    variations held out by fold (variation i in fold i mod n_folds)."""
    V, Th, r = data.K
    f = data.feasible
    fold = data.table["variation_index"].to_numpy() % n_folds
    pred, pred_f = np.empty(len(r)), np.empty(len(r), dtype=bool)
    for k in range(n_folds):
        hold = fold == k
        train = data.subset(~hold)
        model = PerF(reward_model=reward_model).fit(train)
        pred[hold] = model.predict_reward(Th[hold], V[hold])
        pred_f[hold] = model.predict_feasible(Th[hold], V[hold])
    return r2_score(r, pred), r2_score(r[f], pred[f]), balanced_accuracy_score(f, pred_f)


def real_campaign_figures(quick: bool) -> tuple[list[Figure], Dataset, PerF]:
    data = Dataset.load(CAMPAIGN)
    options = _with_default(REAL_OPTIONS)
    if quick:
        options = {k: v for k, v in options.items() if _same(v, RewardGP())}
    out, default_model = [], None
    for name, gp in options.items():
        model, wall, cpu = _timed_fit(PerF(reward_model=gp), data)
        if _same(gp, RewardGP()):
            default_model = model
        r2, r2_feasible, bacc = cross_validate(data, gp)
        out.append(
            Figure(
                "perf",
                f"real obstacle campaign: train {name}, {len(data.table)} points",
                wall,
                wall,
                wall,
                "s",
                1,
                f"CPU {cpu:.2f} s; leave-4-variations-out x{N_FOLDS}: R2 {r2:.3f}, R2 feasible {r2_feasible:.3f}, "
                f"feasibility balanced acc {bacc:.3f}; budget 7 s",
            )
        )
    return out, data, default_model


def synthetic_size_figures(quick: bool) -> list[Figure]:
    n_variations = (5,) if quick else (5, 9, 20, 40)
    held_out = campaign(5, seed=99)
    Vh, Th, rh = held_out.K
    fh = held_out.feasible
    out = []
    for name, gp in _with_default(SYNTHETIC_OPTIONS).items():
        for n_var in n_variations:
            if name.startswith("full") and n_var > 9:
                continue  # O(n^3) per optimiser step: 57-80 s measured at 2400 points, far beyond the budget
            data = campaign(n_var)
            model, wall, cpu = _timed_fit(PerF(reward_model=gp), data)
            r2 = r2_score(rh, model.predict_reward(Th, Vh))
            bacc = balanced_accuracy_score(fh, model.predict_feasible(Th, Vh))
            out.append(
                Figure(
                    "perf",
                    f"synthetic: train {name}, {n_var} variations = {len(data.table)} points",
                    wall,
                    wall,
                    wall,
                    "s",
                    1,
                    f"CPU {cpu:.2f} s; held-out R2 {r2:.3f}, feasibility balanced acc {bacc:.3f}",
                )
            )
    return out


def fit_methods_figure(data: Dataset) -> Figure:
    names = CAMPAIGN_METHODS  # Learned fits nothing (it learns at query time)
    t0 = time.perf_counter()
    methods = fit_methods(data, names)
    wall = time.perf_counter() - t0
    parts = ", ".join(
        f"{n} {s:.2f} s" + (f" (shares {methods.shared[n]}'s fit)" if n in methods.shared else "")
        for n, s in methods.fit_times.items()
    )
    return Figure("perf", f"real obstacle campaign: fit_methods, {', '.join(names)}", wall, wall, wall, "s", 1, parts)


def former_lbfgs(model: PerF, starts: np.ndarray, v_u: np.ndarray) -> Candidates:
    """The query's L-BFGS-B before the starts were batched: `scipy.optimize.minimize` on each
    start alone, one row per evaluation (the reference the batched query equals bit for bit)."""
    evaluate, d = model.surrogate_query().evaluator(v_u), starts.shape[1]
    unit = 1.0 / max(model.surrogate_.reward_range, 1e-12)
    points, estimates, margins, index = [], [], [], []
    for i, x0 in enumerate(starts):

        def objective(x, i=i):
            value, grad, margin, estimate = evaluate(x[None, :])
            points.append(x.copy())
            estimates.append(estimate[0])
            margins.append(margin[0])
            index.append(i)
            penalty = model.mu_ if model.mode == "paper" and margin[0] <= 0 else 0.0
            return unit * (float(value[0]) + penalty), unit * grad[0]

        minimize(objective, x0, jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0)] * d, options=LBFGS_OPTIONS)
    return Candidates(np.clip(np.array(points), 0.0, 1.0), np.array(estimates), np.array(margins), np.array(index))


def former_std_evaluator(model: PerF) -> Callable:
    """The query's evaluator with the GP's σ̂ before: the CasADi function, one point at a time
    (the standard deviation by the explicit inverse of the Cholesky factor in the graph)."""
    F = model.surrogate_query().casadi_functions()[1]

    def evaluator(v_u: np.ndarray, margin_gradient: bool = False, kappa: float | None = None):
        def evaluate(X: np.ndarray):
            out = [F(x, v_u) for x in X]
            value, margin, estimate = (np.array([float(o[i]) for o in out]) for i in (0, 2, 3))
            grad, gmargin = (np.array([np.asarray(o[i]).ravel() for o in out]) for i in (1, 4))
            return (value, grad, margin, estimate, gmargin) if margin_gradient else (value, grad, margin, estimate)

        return evaluate

    return evaluator


def _paired(model: PerF, tests: np.ndarray, former: Callable[[PerF, np.ndarray], np.ndarray]) -> tuple:
    """(new ms, former ms, max |θ_new - θ_former|) over the tests, each variation timed new then
    former, side by side."""
    new, old, worst = [], [], 0.0
    for v in tests:
        q = model.query(v)
        t0 = time.perf_counter()
        theta = former(model, v)
        old.append(1e3 * (time.perf_counter() - t0))
        new.append(1e3 * q.wall_time)
        worst = max(worst, float(np.abs(theta - q.theta).max()))
    return np.array(new), np.array(old), worst


def _former_query(model: PerF, v: np.ndarray, solve: str) -> np.ndarray:
    """θ̂ by the former query path `solve` ("lbfgs" or "std"), the rest as today."""
    bound = model.surrogate_query()
    name = "solve_lbfgs" if solve == "lbfgs" else "evaluator"
    if solve == "lbfgs":
        bound.solve_lbfgs = lambda starts, v_u: former_lbfgs(model, starts, v_u)
    else:
        bound.evaluator = former_std_evaluator(model)
    try:
        return model.query(v).theta
    finally:
        delattr(bound, name)


def lhs_variations(model: PerF, n: int, seed: int) -> np.ndarray:
    """n query variations (n, d_v) by LHS over the fitted model's variation box, seeded."""
    unit = qmc.LatinHypercube(d=len(model.variation_names_), seed=seed).random(n)
    return model.variation_bounds_[:, 0] + unit * np.ptp(model.variation_bounds_, axis=1)


def query_figures(
    model: PerF, label: str, budget_ms: int, n_tests: int, seed: int, former: bool = True, quick: bool = False
) -> list[Figure]:
    """Query time per mode and optimiser (and with the GP's σ̂ in the smooth surrogate,
    kappa = 1), each beside the former path on the same variations (`former`). `quick`: not
    beside the former σ̂ path (minutes a query on a busy machine: most of a quick run)."""
    tests = lhs_variations(model, n_tests, seed)
    cases = (
        ("paper", "lbfgs", 0.0, "lbfgs", tests, 20),
        ("smooth", "lbfgs", 0.0, "lbfgs", tests, 20),
        ("smooth", "ipopt", 0.0, None, tests[: max(2, len(tests) // 3)], 100),
        ("paper", "ipopt", 0.0, None, tests[: max(2, len(tests) // 3)], 100),
        ("smooth", "lbfgs", 1.0, "std", tests[: max(2, len(tests) // 6)], 100),
    )
    out = []
    for mode, optimizer, kappa, former_path, runs, budget in cases:
        m = PerF(**{**model.get_params(deep=False), "mode": mode, "optimizer": optimizer, "kappa": kappa}).fit_like(
            model
        )
        m.query(runs[0])  # builds what a query builds once (the IPOPT problem, σ̂'s cached factor)
        what = f"query {m.query_label()}" + (f", LCB kappa={kappa:g}" if kappa else "") + f", {label}"
        if not (former and former_path) or (quick and former_path == "std"):
            times = np.array([m.query(v).wall_time for v in runs]) * 1e3
            out.append(samples_figure("perf", what, times, "ms", f"budget {budget if former else budget_ms} ms"))
            continue
        # The former σ̂ path costs seconds a query: one variation.
        paired = runs[:1] if former_path == "std" else runs
        new, old, worst = _paired(m, paired, lambda mm, v, path=former_path: _former_query(mm, v, path))
        if len(runs) > len(paired):
            new = np.concatenate([new, [1e3 * m.query(v).wall_time for v in runs[len(paired) :]]])
        same = "same answers" if worst == 0 else f"max |dθ| vs former {worst:.2g}"
        out.append(
            samples_figure(
                "perf",
                what,
                new,
                "ms",
                f"budget {budget} ms; former path {np.median(old):.1f} ms on {len(old)} of these variations "
                f"(x{np.median(old) / np.median(new[: len(old)]):.1f}); {same}",
            )
        )
    return out


def _rule_key(model: PerF, answer) -> tuple:
    """An answer's rank by the query's own rule (`PerF.select`): predicted feasible first, then
    the capped reward estimate (where feasible; else the margin), then the margin."""
    cap = np.inf if model.cap_ is None else model.cap_
    feasible = bool(answer.predicted_feasible)
    estimate = min(float(answer.predicted_reward), cap) if feasible else float(answer.margin)
    return feasible, round(estimate, 6), round(float(answer.margin), 6)


def ipopt_figures(model: PerF, train: np.ndarray, label: str, n_tests: int, seed: int, simulate: int) -> list[Figure]:
    """The IPOPT query beside L-BFGS, per mode, on the same test variations (drawn as the study
    draws them, away from the training variations), each variation queried L-BFGS then IPOPT:
    IPOPT's query time (budget 100 ms), how its answers rank against L-BFGS's by the query's own
    rule, the capped reward estimates' difference, and, on the first `simulate` variations, both
    answers simulated (obstacle task): successes of each. train: the training variations (n, d_v)."""
    from btmg_oc.study.protocol import draw_test_variations
    from btmg_oc.tasks import get_task

    task = get_task("obstacle")
    tests = draw_test_variations(task, n_tests, seed, train)
    out = []
    for mode in ("paper", "smooth"):
        pair = [
            PerF(**{**model.get_params(deep=False), "mode": mode, "optimizer": o}).fit_like(model)
            for o in ("lbfgs", "ipopt")
        ]
        for m in pair:
            m.query(tests[0])  # builds what a query builds once
        times, answers = [[], []], [[], []]
        for v in tests:
            for k, m in enumerate(pair):
                q = m.query(v)
                times[k].append(1e3 * q.wall_time)
                answers[k].append(q)
        order = np.array(
            [
                np.sign((_rule_key(model, a) > _rule_key(model, b)) - (_rule_key(model, a) < _rule_key(model, b)))
                for a, b in zip(answers[1], answers[0])
            ]
        )
        cap = np.inf if pair[0].cap_ is None else pair[0].cap_
        diff = np.array(
            [min(a.predicted_reward, cap) - min(b.predicted_reward, cap) for a, b in zip(answers[1], answers[0])]
        )
        wins = [sum(task.evaluate(a.theta, v).feasible for a, v in zip(answers[k][:simulate], tests)) for k in (0, 1)]
        out.append(
            samples_figure(
                "perf",
                f"query {pair[1].query_label()} beside {pair[0].query_label()}, {label}",
                times[1],
                "ms",
                f"budget 100 ms; L-BFGS {np.median(times[0]):.1f} ms on the same {len(tests)} variations; by the "
                f"query's rule IPOPT's answer ranks above L-BFGS's on {int((order > 0).sum())}, equal on "
                f"{int((order == 0).sum())}, below on {int((order < 0).sum())}; capped r̂ IPOPT - L-BFGS median "
                f"{np.median(diff):.1f}, min {diff.min():.1f}, max {diff.max():.1f}; simulated on the first "
                f"{simulate}: IPOPT {wins[1]}, L-BFGS {wins[0]} successes",
            )
        )
    return out


def refine_figures(model: PerF, label: str, n_tests: int, seed: int, refine: int = 1) -> list[Figure]:
    """The smooth query with the GP's σ̂ (kappa = 1) by `kappa_refine` (the kappa = 0 query,
    then the best start refined on r̂ - σ̂ with the exact σ̂) beside the exact path (every start
    on r̂ - σ̂, `kappa_refine=None`) on the same variations in the same run, each variation
    timed refined then exact: the query times, and how far the answers are apart (θ̂ on the
    unit box; the capped lower confidence bound min(r̂ - σ̂, cap) at θ̂, the score the query
    ranks by, and whether θ̂ is predicted feasible; the surrogate value the answers report)."""
    tests = qmc.LatinHypercube(d=len(model.variation_names_), seed=seed).random(n_tests)
    tests = model.variation_bounds_[:, 0] + tests * np.ptp(model.variation_bounds_, axis=1)
    params = {**model.get_params(deep=False), "mode": "smooth", "optimizer": "lbfgs", "kappa": 1.0}
    fast = PerF(**{**params, "kappa_refine": refine}).fit_like(model)
    exact = PerF(**{**params, "kappa_refine": None}).fit_like(model)
    fast.query(tests[0])  # σ̂'s cached factor (shared by both: one reward model)
    new, old, dtheta, dscore, dsurrogate, feasible = [], [], [], [], [], [0, 0]
    for v in tests:
        answers = []
        for m, times in ((fast, new), (exact, old)):
            q = m.query(v)
            times.append(1e3 * q.wall_time)
            mean, std = m.predict_reward(q.theta, v, return_std=True)
            inside = float(m.margin(q.theta, v)[0]) > m.margin_threshold
            answers.append((m._theta_unit(q.theta[None])[0], float(np.fmin(mean[0] - std[0], m.cap_)), inside))
            dsurrogate.append(q.surrogate)
        (ta, sa, fa), (tb, sb, fb) = answers
        dtheta.append(float(np.abs(ta - tb).max()))
        dscore.append(sa - sb if fa == fb else np.nan)
        feasible[0] += fa
        feasible[1] += fb
    new, old, dtheta, dscore = map(np.array, (new, old, dtheta, dscore))
    dsurrogate = np.subtract(*np.reshape(dsurrogate, (-1, 2)).T)  # refined - exact
    both = dscore[np.isfinite(dscore)]
    return [
        samples_figure(
            "perf",
            f"query {fast.query_label()}, LCB kappa=1, kappa_refine={refine}, {label}",
            new,
            "ms",
            f"budget 100 ms; exact path (kappa_refine=None) {np.median(old):.1f} ms on the same {len(old)} variations "
            f"(x{np.median(old) / np.median(new):.1f}); same θ̂ (|dθ| < 1e-3, unit box) on "
            f"{int((dtheta < 1e-3).sum())}, predicted feasible {feasible[0]} / {feasible[1]} (refined / exact); "
            f"where both alike, min(r̂ - σ̂, cap) refined - exact: within 1 reward unit on "
            f"{int((np.abs(both) <= 1).sum())} of {len(both)} (lower on {int((both < -1).sum())}, higher on "
            f"{int((both > 1).sum())}), median {np.median(both):.1f}, min {both.min():.1f}, max {both.max():.1f}; "
            f"the surrogate at θ̂ (with the feasibility term) refined - exact within 1 on "
            f"{int((np.abs(dsurrogate) <= 1).sum())}, median {np.median(dsurrogate):.1f}, min {dsurrogate.min():.1f}, "
            f"max {dsurrogate.max():.1f}; |dθ| median {np.median(dtheta):.3g}, max {dtheta.max():.3g}",
        )
    ]


def std_approximation_figures(model: PerF, quick: bool = False) -> list[Figure]:
    """How far cheaper forms of the GP's standard deviation are from the exact one, on held-out
    points (300 random θ at 10 Latin-hypercube variations, none a training point): the median
    and 95th percentile of |σ̃ - σ̂| / σ̂ for a Nyström form on inducing training points chosen
    by pivoted Cholesky, the nearest training points (scaled distance) alone, and the points of
    the nearest training variations alone. The target for a fast σ̂ was 1 %."""
    from scipy.linalg import cho_solve, cholesky, solve_triangular

    gp = model.reward_model_.gp_
    X = np.asarray(gp.X_train_)
    amp, base = float(gp.kernel_.k1.k1.constant_value), gp.kernel_.k1.k2
    noise = float(gp.kernel_.k2.noise_level)
    ls = np.asarray(base.length_scale)
    d_th = len(model.theta_names_)
    rng = np.random.default_rng(0)
    tv = qmc.LatinHypercube(d=len(model.variation_names_), seed=7).random(10)
    Xh = np.hstack([rng.random((300, d_th)), np.repeat(tv, 30, axis=0)])
    exact = gp.predict(Xh, return_std=True)[1]
    prior, y_std = amp + noise, model.reward_model_.y_std_
    out = []

    def row(name: str, approx: np.ndarray, seconds: float) -> None:
        rel = np.abs(approx - exact) / exact
        out.append(
            Figure(
                "perf",
                f"fast σ̂ candidate: {name}",
                100 * float(np.median(rel)),
                100 * float(np.percentile(rel, 25)),
                100 * float(np.percentile(rel, 75)),
                "% error",
                len(rel),
                f"p95 {100 * np.quantile(rel, 0.95):.3g} %, max {100 * rel.max():.3g} %; {seconds:.2f} s; target 1 %",
            )
        )

    # The query's own σ̂ (`BatchedSurrogate`, the cached precision matrix): a row at a time (the
    # symmetric product, as for 1-3 running starts) and 8 rows at a time (the general product).
    fast = model.surrogate_query().batched
    if fast is not None:
        if getattr(fast, "precision", None) is None:
            fast.enable_std(model.reward_model_)
        for rows in (1, 8):
            t0, approx = time.perf_counter(), np.empty(len(Xh))
            for j, v in enumerate(tv):
                fast.prepare(v)
                for s in range(j * 30, (j + 1) * 30, rows):
                    approx[s : s + rows] = fast(Xh[s : s + rows, :d_th], with_std=True)[4]
            row(f"the query's exact σ̂ (cached precision), {rows} row(s) a product", approx, time.perf_counter() - t0)
    K = amp * base(X)
    ranks = (400,) if quick else (200, 400, 800)
    for rank in ranks:
        t0 = time.perf_counter()
        diag, rows, pivots = np.diag(K).copy(), np.zeros((rank, len(X))), []
        for j in range(rank):  # pivoted Cholesky: the next inducing point has the largest residual
            i = int(np.argmax(diag))
            pivots.append(i)
            rows[j] = (K[i] - rows[:j, i] @ rows[:j]) / np.sqrt(diag[i])
            diag -= rows[j] ** 2
            diag[i] = -np.inf
        Z = X[pivots]
        KXZ = amp * base(X, Z)
        LZ = cholesky(amp * base(Z) + 1e-8 * np.eye(rank), lower=True)
        H = KXZ.T @ cho_solve((gp.L_, True), KXZ)
        A = solve_triangular(LZ, solve_triangular(LZ, H, lower=True).T, lower=True).T
        u = solve_triangular(LZ, (amp * base(Xh, Z)).T, lower=True)
        approx = np.sqrt(np.maximum(prior - np.sum(u * (A @ u), axis=0), 0.0)) * y_std
        row(f"Nyström, {rank} inducing points", approx, time.perf_counter() - t0)
    for m in (100,) if quick else (100, 200, 400):
        t0, approx = time.perf_counter(), []
        for x in Xh:
            near = np.argpartition(np.sum(((X - x) / ls) ** 2, axis=1), m)[:m]
            L = np.linalg.cholesky(amp * base(X[near]) + (noise + 1e-10) * np.eye(m))
            w = solve_triangular(L, amp * base(x[None], X[near])[0], lower=True)
            approx.append(np.sqrt(max(prior - w @ w, 0.0)) * y_std)
        row(f"{m} nearest training points", np.array(approx), time.perf_counter() - t0)
    train_v = np.unique(X[:, d_th:], axis=0)
    for k in (5,) if quick else (5, 10, 15):
        t0, approx = time.perf_counter(), []
        for j, v in enumerate(tv):
            near = train_v[np.argsort(np.sum(((train_v - v) / ls[d_th:]) ** 2, axis=1))[:k]]
            keep = np.any(np.all(np.isclose(X[:, None, d_th:], near[None]), axis=2), axis=1)
            L = np.linalg.cholesky(amp * base(X[keep]) + (noise + 1e-10) * np.eye(keep.sum()))
            w = solve_triangular(L, (amp * base(Xh[j * 30 : (j + 1) * 30], X[keep])).T, lower=True)
            approx.extend(np.sqrt(np.maximum(prior - np.sum(w * w, axis=0), 0.0)) * y_std)
        row(f"the {k} nearest training variations' points", np.array(approx), time.perf_counter() - t0)
    return out


def figures(quick: bool = False) -> list[Figure]:
    real, data, default_model = real_campaign_figures(quick)
    out = real + synthetic_size_figures(quick)
    out.append(fit_methods_figure(data))
    n_tests = 6 if quick else 30
    out += query_figures(
        default_model, f"obstacle (real campaign, {len(data.table)} points)", 50, n_tests, seed=7, quick=quick
    )
    out += ipopt_figures(
        default_model,
        np.unique(data.V, axis=0),
        f"obstacle (real campaign, {len(data.table)} points)",
        n_tests,
        seed=11,
        simulate=min(n_tests, 20),
    )
    out += refine_figures(
        default_model, f"obstacle (real campaign, {len(data.table)} points)", n_tests if quick else 20, seed=7
    )
    out += std_approximation_figures(default_model, quick)
    push = PerF().fit(campaign(20, seed=1, d_theta=4, d_v=4, name="synthetic-push-shape"))
    out += query_figures(
        push, f"push-shaped (synthetic, θ 4-D, v 4-D, {push.n_train_} points)", 200, n_tests, seed=8, former=False
    )
    return out
