"""PerF at more data than the paper's: fit and query times on a larger campaign, beside the
shipped 20 x 120 one in the same run.

    python -m benchmarks.scale DATASET [DATASET ...] [--queries 20] [--seed 7]

For each dataset (a campaign file, e.g. `problems/obstacle/datasets/campaign_20x120_seed0.parquet`
and an 80 x 120 campaign made by `btmg-oc learn obstacle --variations 80 --iterations 120
--workers 2 --seed 0`): the default `PerF()` is fitted (wall and CPU time), then asked for θ̂ on
`--queries` variations drawn by LHS over the dataset's variation box (seeded), in paper and
smooth mode (L-BFGS), each query's own wall time. Budgets (the design's, for 80 x 120): fit 60 s,
query 50 ms.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.perf import lhs_variations
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf import PerF

FIT_BUDGET_S, QUERY_BUDGET_MS = 60.0, 50.0


def measure(path: Path, n_queries: int, seed: int) -> dict:
    """Fit and query times of the default PerF on the campaign at `path`."""
    data = Dataset.load(path)
    wall, cpu = time.perf_counter(), time.process_time()
    model = PerF().fit(data)
    fit_wall, fit_cpu = time.perf_counter() - wall, time.process_time() - cpu
    tests = lhs_variations(model, n_queries, seed)
    out = {"points": len(data.table), "fit_wall_s": fit_wall, "fit_cpu_s": fit_cpu}
    for mode in ("paper", "smooth"):
        m = PerF(mode=mode).fit_like(model)
        m.query(tests[0])  # what the first query builds once
        times = np.array([m.query(v).wall_time for v in tests]) * 1e3
        out[f"query_{mode}_ms"] = (float(np.median(times)), *np.percentile(times, [25, 75]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.scale")
    parser.add_argument("datasets", nargs="+", type=Path)
    parser.add_argument("--queries", type=int, default=20)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    print("| campaign | points | fit wall s (CPU s) | query paper, ms median [q1, q3] | query smooth, ms | budgets |")
    print("|---|---|---|---|---|---|")
    for path in args.datasets:
        r = measure(path, args.queries, args.seed)
        paper, smooth = r["query_paper_ms"], r["query_smooth_ms"]
        print(
            f"| {path.name} | {r['points']} | {r['fit_wall_s']:.1f} ({r['fit_cpu_s']:.1f}) "
            f"| {paper[0]:.1f} [{paper[1]:.1f}, {paper[2]:.1f}] | {smooth[0]:.1f} [{smooth[1]:.1f}, {smooth[2]:.1f}] "
            f"| fit {FIT_BUDGET_S:g} s, query {QUERY_BUDGET_MS:g} ms |",
            flush=True,
        )


if __name__ == "__main__":
    main()
