"""PerF at more data than the paper's: fit and query times on a larger campaign, beside the
shipped 20 x 120 one in the same run.

    python -m benchmarks.scale DATASET [DATASET ...] [--queries 20] [--seed 7] [--inducing M]
        [--accuracy] [--simulate]

For each dataset (a campaign file, e.g. `problems/obstacle/datasets/campaign_20x120_seed0.parquet`
and an 80 x 120 campaign made by `btmg-oc learn obstacle --variations 80 --iterations 120
--workers 2 --seed 0`): the default `PerF()` is fitted (wall and CPU time), then asked for θ̂ on
`--queries` variations drawn by LHS over the dataset's variation box (seeded), in paper and
smooth mode (L-BFGS), each query's own wall time. Budgets (the design's, for 80 x 120): fit 60 s,
query 50 ms.

With `--inducing M`, the same for PerF on `RewardGP(inducing_points=M)` (the subset-of-regressors
GP on M inducing points) beside the exact one; `--accuracy` adds, per dataset, both GPs'
predictions on held-out variations (5 folds by variation index) against the recorded rewards of
the feasible held-out trials (RMSE, Spearman rank correlation, and the largest gap between the
two GPs); `--simulate` both PerFs' answers on the test variations of repetitions 0 and 1 of
`studies/paper.toml`, each simulated once (nominal), as successes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.perf import lhs_variations
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf import PerF, RewardGP

FIT_BUDGET_S, QUERY_BUDGET_MS = 60.0, 50.0


def perf_for(inducing: int | None) -> PerF:
    """The default PerF, or with its reward GP on `inducing` inducing points."""
    return PerF() if inducing is None else PerF(reward_model=RewardGP(inducing_points=inducing))


def measure(path: Path, n_queries: int, seed: int, inducing: int | None = None) -> dict:
    """Fit and query times of the default PerF (or on `inducing` points) on the campaign at `path`."""
    data = Dataset.load(path)
    wall, cpu = time.perf_counter(), time.process_time()
    model = perf_for(inducing).fit(data)
    fit_wall, fit_cpu = time.perf_counter() - wall, time.process_time() - cpu
    tests = lhs_variations(model, n_queries, seed)
    out = {"points": len(data.table), "fit_wall_s": fit_wall, "fit_cpu_s": fit_cpu}
    for mode in ("paper", "smooth"):
        m = perf_for(inducing).set_params(mode=mode).fit_like(model)
        m.query(tests[0])  # what the first query builds once
        times = np.array([m.query(v).wall_time for v in tests]) * 1e3
        out[f"query_{mode}_ms"] = (float(np.median(times)), *np.percentile(times, [25, 75]))
    return out


def held_out_accuracy(path: Path, inducing: int, folds: int = 5) -> dict:
    """The exact and the inducing-point GP of PerF fitted on all but one fold of the
    campaign's variations (fold: variation index mod `folds`), predicting the feasible trials
    of the held-out fold: RMSE (reward units) and Spearman's rank correlation against the
    recorded rewards, and the largest |approximate - exact| over the training rewards' std."""
    from scipy.stats import spearmanr

    data = Dataset.load(path)
    recorded, exact_all, approx_all = [], [], []
    for fold in range(folds):
        held = (data.table["variation_index"] % folds == fold).to_numpy()
        train, test = data.subset(lambda t, h=held: ~h), data.subset(lambda t, h=held: h)
        exact, approx = perf_for(None).fit(train), perf_for(inducing).fit(train)
        V, Th, r = test.K
        keep = test.feasible
        recorded.append(r[keep])
        exact_all.append(exact.predict_reward(Th[keep], V[keep]))
        approx_all.append(approx.predict_reward(Th[keep], V[keep]))
    r, e, a = (np.concatenate(x) for x in (recorded, exact_all, approx_all))
    return {
        "rmse_exact": float(np.sqrt(np.mean((e - r) ** 2))),
        "rmse_approx": float(np.sqrt(np.mean((a - r) ** 2))),
        "spearman_exact": float(spearmanr(e, r).statistic),
        "spearman_approx": float(spearmanr(a, r).statistic),
        "gap": float(np.abs(a - e).max() / np.std(data.K[2])),
        "n": len(r),
    }


def successes_on_tests(path: Path, inducing: int | None) -> tuple[int, int]:
    """(successes, tests): PerF's answers on the study's test variations (repetitions 0 and 1)."""
    from benchmarks.data_efficiency import study_test_variations
    from btmg_oc.tasks import get_task

    data = Dataset.load(path)
    model = perf_for(inducing).fit(data)
    task = get_task(data.task)
    tests = study_test_variations(data.task)
    return sum(bool(task.evaluate(model.query(v).theta, v).feasible) for v in tests), len(tests)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.scale")
    parser.add_argument("datasets", nargs="+", type=Path)
    parser.add_argument("--queries", type=int, default=20)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--inducing", type=int, help="also PerF on a GP of this many inducing points")
    parser.add_argument("--accuracy", action="store_true", help="held-out accuracy of both GPs (with --inducing)")
    parser.add_argument("--simulate", action="store_true", help="successes on the study's test variations")
    args = parser.parse_args()
    if (args.accuracy or args.simulate) and args.inducing is None:
        parser.error("--accuracy, --simulate: expected --inducing M (the approximation to compare)")
    gps = [None] if args.inducing is None else [None, args.inducing]
    print(
        "| campaign | GP | points | fit wall s (CPU s) | query paper, ms median [q1, q3] | query smooth, ms | budgets |"
    )
    print("|---|---|---|---|---|---|---|")
    for path in args.datasets:
        for inducing in gps:
            r = measure(path, args.queries, args.seed, inducing)
            paper, smooth = r["query_paper_ms"], r["query_smooth_ms"]
            gp = "exact" if inducing is None else f"{inducing} inducing points"
            print(
                f"| {path.name} | {gp} | {r['points']} | {r['fit_wall_s']:.1f} ({r['fit_cpu_s']:.1f}) "
                f"| {paper[0]:.1f} [{paper[1]:.1f}, {paper[2]:.1f}] "
                f"| {smooth[0]:.1f} [{smooth[1]:.1f}, {smooth[2]:.1f}] "
                f"| fit {FIT_BUDGET_S:g} s, query {QUERY_BUDGET_MS:g} ms |",
                flush=True,
            )
    if args.accuracy:
        print(
            "\n| campaign | held-out feasible trials | RMSE exact | RMSE approx | Spearman exact | approx | gap / std |"
        )
        print("|---|---|---|---|---|---|---|")
        for path in args.datasets:
            a = held_out_accuracy(path, args.inducing)
            print(
                f"| {path.name} | {a['n']} | {a['rmse_exact']:.1f} | {a['rmse_approx']:.1f} | "
                f"{a['spearman_exact']:.3f} | {a['spearman_approx']:.3f} | {a['gap']:.3f} |",
                flush=True,
            )
    if args.simulate:
        print("\n| campaign | GP | successes on the study's test variations |")
        print("|---|---|---|")
        for path in args.datasets:
            for inducing in gps:
                ok, n = successes_on_tests(path, inducing)
                gp = "exact" if inducing is None else f"{inducing} inducing points"
                print(f"| {path.name} | {gp} | {ok}/{n} |", flush=True)


if __name__ == "__main__":
    main()
