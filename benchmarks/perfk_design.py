"""How many of PerF+K's trials should be PerF's candidates: measured on validation variations.

For a study repetition (its training campaign and fitted PerF), draws validation variations
by LHS away from both its training and its test variations (so the study's test episodes
play no part in the choice), runs PerF+K with K = 10 for each `n_candidates` compared (one
journal per setting; K = 3 and 5 are its prefixes) and simulates each answer once (nominal,
a seed per variation). Prints success % and median reward per (n_candidates, K).

    python -m benchmarks.perfk_design obstacle --repetition 0 --variations 10 --candidates 1,3,10
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf.methods import fit_methods
from btmg_oc.perf.perfk import PerFK
from btmg_oc.seeds import derived_seed
from btmg_oc.study.config import load_config
from btmg_oc.study.protocol import draw_test_variations, plan_repetition
from btmg_oc.tasks import get_task


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.perfk_design")
    parser.add_argument("task")
    parser.add_argument("--study", default="out/study-paper", help="the study's run folder")
    parser.add_argument("--config", default="studies/paper.toml")
    parser.add_argument("--repetition", type=int, default=0)
    parser.add_argument("--variations", type=int, default=10)
    parser.add_argument("--candidates", default="1,3,10")
    parser.add_argument("--ks", default="3,5,10")
    parser.add_argument("--out", default="out/perfk-design")
    args = parser.parse_args(argv)
    config = load_config(args.config)
    rep = plan_repetition(config, args.task, args.repetition, Path(args.study))
    task = get_task(args.task)
    seen = np.vstack([rep.train, rep.test])
    V = draw_test_variations(task, args.variations, rep.seed + 500, seen)
    perf = fit_methods(Dataset.load(rep.folder / "train.parquet"), ["perf"]).get("perf")
    ks = [int(k) for k in args.ks.split(",")]
    out = Path(args.out) / args.task / f"rep{rep.index}"
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    rows = []
    for i, v in enumerate(V):
        q = perf.query(v, n_starts=config.query_starts, seed=derived_seed(rep.seed, i, 29))
        r = task.evaluate(q.theta, v, seed=derived_seed(rep.seed, i, 31))
        rows.append((bool(r.feasible), float(r.reward)))
    feasible, reward = np.array(rows).T
    results["perf"] = {"success_pct": 100 * feasible.mean(), "median_reward": float(np.median(reward))}
    print(f"{args.task} PerF: success {100 * feasible.mean():.0f} %, median reward {np.median(reward):.4g}", flush=True)
    for m in (int(c) for c in args.candidates.split(",")):
        for k in sorted(ks):
            method = PerFK(k=k, n_candidates=m, storage=out / f"c{m}.journal").fit_like(perf)
            rows = []
            for i, v in enumerate(V):
                q = method.query(v, n_starts=config.query_starts, seed=derived_seed(rep.seed, i, 29))
                r = task.evaluate(q.theta, v, seed=derived_seed(rep.seed, i, 31))
                rows.append((bool(r.feasible), float(r.reward)))
            feasible, reward = np.array(rows).T
            results[f"c{m}_k{k}"] = {"success_pct": 100 * feasible.mean(), "median_reward": float(np.median(reward))}
            print(f"{args.task} n_candidates={m} K={k}: success {100 * feasible.mean():.0f} %, "
                  f"median reward {np.median(reward):.4g}", flush=True)  # fmt: skip
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
