"""PerF training time against dataset size for the GP-fitting options, with held-out accuracy,
and query latency per optimiser.

The data is a synthetic campaign shaped like the obstacle task's (θ 6-D, v 3-D, 120
evaluations per variation, two thirds concentrated near the optimum as BO concentrates them,
a feasibility boundary through θ space, noisy rewards), so that sizes beyond a real campaign
can be measured; the accuracy is measured on held-out variations.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
from scipy.stats import qmc
from sklearn.metrics import balanced_accuracy_score, r2_score

from benchmarks.harness import Figure
from btmg_oc.learn.dataset import Dataset, _ordered
from btmg_oc.perf import PerF, RewardGP

D_THETA, D_V, PER_VARIATION = 6, 3, 120


def _optimum(V: np.ndarray) -> np.ndarray:
    A = np.linspace(-0.3, 0.3, D_THETA * D_V).reshape(D_THETA, D_V)
    return 0.5 + 0.4 * np.tanh((V - 0.5) @ A.T * 2.0)


def _reward(T: np.ndarray, V: np.ndarray) -> np.ndarray:
    return 5000.0 * np.exp(-np.sum((T - _optimum(V)) ** 2, -1) / (2 * 0.25**2))


def _feasible(T: np.ndarray, V: np.ndarray) -> np.ndarray:
    return T[:, 0] + 0.5 * T[:, 1] > 0.3 + 0.4 * V[:, 0]


def campaign(n_variations: int, seed: int = 0) -> Dataset:
    rng = np.random.default_rng(seed)
    V = qmc.LatinHypercube(d=D_V, seed=seed).random(n_variations)
    rows = []
    for i, v in enumerate(V):
        n_local = 2 * PER_VARIATION // 3
        T = np.vstack([rng.random((PER_VARIATION - n_local, D_THETA)), np.clip(_optimum(v[None]) + 0.12 * rng.standard_normal((n_local, D_THETA)), 0, 1)])
        Vi = np.repeat(v[None], PER_VARIATION, 0)
        r = _reward(T, Vi) + rng.normal(0.0, 150.0, PER_VARIATION)
        f = _feasible(T, Vi)
        for k in range(PER_VARIATION):
            row = {"variation_index": i, "study": f"syn-v{i:03d}", "trial_index": k, "reward": r[k], "feasible": bool(f[k]), "wall_time_s": 0.0, "failure_reason": ""}
            row.update({f"v:v{j}": v[j] for j in range(D_V)})
            row.update({f"theta:t{j}": T[k, j] for j in range(D_THETA)})
            rows.append(row)
    vn, tn = tuple(f"v{j}" for j in range(D_V)), tuple(f"t{j}" for j in range(D_THETA))
    bounds_v, bounds_t = np.tile([0.0, 1.0], (D_V, 1)), np.tile([0.0, 1.0], (D_THETA, 1))
    return Dataset("synthetic-obstacle-shape", vn, tn, _ordered(pd.DataFrame(rows), vn, tn), bounds_v, bounds_t)


OPTIONS = {
    "subsample 300 + condition on all": RewardGP(max_fit_points=300, n_restarts=0),
    "subsample 600 + condition on all": RewardGP(max_fit_points=600, n_restarts=0),
    "subsample 600, RBF": RewardGP(kernel="rbf", max_fit_points=600, n_restarts=0),
    "full ARD fit (all points)": RewardGP(max_fit_points=None, n_restarts=0),
}


def figures(quick: bool = False) -> list[Figure]:
    sizes = (500, 1000) if quick else (500, 1000, 2400, 4800)
    held_out = campaign(5, seed=99)
    Vh, Th, rh = held_out.K
    fh = held_out.feasible
    out = []
    for name, gp in OPTIONS.items():
        for n in sizes:
            if name.startswith("full") and n > (1000 if quick else 2400):
                continue  # O(n^3) per optimiser step: 80 s at 2400 here, far beyond the budget at 4800
            data = campaign(n // PER_VARIATION + (n % PER_VARIATION > 0))
            model = PerF(reward_model=gp)
            t0 = time.perf_counter()
            model.fit(data)
            seconds = time.perf_counter() - t0
            r2 = r2_score(rh, model.predict_reward(Th, Vh))
            bacc = balanced_accuracy_score(fh, model.predict_feasible(Th, Vh))
            out.append(Figure("perf", f"train {name}, {len(data.table)} points", seconds, seconds, seconds, "s", 1,
                              f"held-out R2 {r2:.3f}, feasibility balanced acc {bacc:.3f}"))
    data = campaign(20)
    model = PerF(reward_model=OPTIONS["subsample 600 + condition on all"]).fit(data)
    tests = qmc.LatinHypercube(d=D_V, seed=7).random(10 if quick else 40)
    for optimizer in ("lbfgs", "ipopt"):
        for mode in ("paper", "smooth"):
            if optimizer == "ipopt" and mode == "paper":
                continue  # IPOPT always optimises the smooth surrogate
            m = PerF(reward_model=model.reward_model, mode=mode, optimizer=optimizer)
            m.__dict__.update({k: v for k, v in model.__dict__.items() if k.endswith("_")})
            m._build()
            m.query(tests[0])
            times = np.array([m.query(v).wall_time for v in tests]) * 1e3
            out.append(Figure("perf", f"query {mode} / {optimizer}, 2400 points", float(np.median(times)), float(np.percentile(times, 25)), float(np.percentile(times, 75)), "ms", len(tests), "budget 50 ms obstacle"))
    return out
