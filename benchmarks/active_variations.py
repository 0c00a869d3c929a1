"""Active training variations against Latin hypercube: PerF's success on a study's test
variations after 5, 10 and 20 training variations, at a reduced scale (one repetition, fewer
BO trials per variation).

LHS n: the n variations of `task.sample_variations(n, "lhs", seed)`, learned by BO with
`--trials` trials each (seed as the study's); LHS 20 is the study's own training campaign of
that repetition, cut to its first `--trials` trials per variation (the first k trials of a BO
study are those of a k-trial one: the sampler is seeded per evaluation). Active: LHS 5, then
one variation at a time where PerF's GP is least sure of its answer's reward
(`btmg_oc.study.active`); so active 5 is LHS 5. Every PerF is queried on the repetition's
test variations with the study's query seeds and simulated in each setting with its episode
seeds.

    python -m benchmarks.active_variations obstacle --repetition 0 --trials 30
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from btmg_oc.learn.bo import BOSettings
from btmg_oc.learn.campaign import run_campaign
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf.methods import make_method
from btmg_oc.seeds import SALT_QUERY, derived_seed
from btmg_oc.study.active import run_active_campaign
from btmg_oc.study.config import load_config
from btmg_oc.study.protocol import episode_salt, plan_repetition
from btmg_oc.tasks import get_task


def _cut(data: Dataset, n_variations: int, n_trials: int) -> Dataset:
    t = data.table
    return dataclasses.replace(
        data, table=t[(t["variation_index"] < n_variations) & (t["trial_index"] < n_trials)].reset_index(drop=True)
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.active_variations")
    parser.add_argument("task")
    parser.add_argument("--study", default="out/study-paper")
    parser.add_argument("--config", default="studies/paper.toml")
    parser.add_argument("--repetition", type=int, default=0)
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--sizes", default="5,10,20")
    parser.add_argument("--pool", type=int, default=100)
    parser.add_argument("--out", default="out/active")
    parser.add_argument("--report", help="write the table (Markdown) here too")
    args = parser.parse_args(argv)
    config = load_config(args.config)
    rep = plan_repetition(config, args.task, args.repetition, Path(args.study))
    task = get_task(args.task)
    sizes = sorted(int(n) for n in args.sizes.split(","))
    settings = BOSettings(args.trials, min(config.n_startup, args.trials))
    out = Path(args.out) / args.task / f"rep{rep.index}"
    out.mkdir(parents=True, exist_ok=True)
    arms: dict[str, Dataset] = {}
    active = run_active_campaign(args.task, sizes[0], sizes[-1], settings, out / "active.journal", rep.seed, args.pool)
    for n in sizes:
        arms[f"active {n}"] = _cut(active, n, args.trials)
        if n == sizes[0]:
            arms[f"LHS {n}"] = arms[f"active {n}"]  # the same variations, seeds and trials
        elif n == config.n_train:
            arms[f"LHS {n}"] = _cut(Dataset.load(rep.folder / "train.parquet"), n, args.trials)
        else:
            V = task.sample_variations(n, "lhs", seed=rep.seed)
            storage = out / f"lhs{n}.journal"
            run_campaign(args.task, V, settings, storage=storage, executor="serial", seed=rep.seed, progress=False)
            arms[f"LHS {n}"] = _cut(Dataset.from_storage(storage, task=args.task), n, args.trials)
    results = {}
    for name, data in sorted(arms.items(), key=lambda kv: (int(kv[0].split()[1]), kv[0])):
        perf = make_method("perf").fit(data)
        rows = {s: [] for s in config.settings}
        for i, v in enumerate(rep.test):
            q = perf.query(v, n_starts=config.query_starts, seed=derived_seed(rep.seed, i, SALT_QUERY))
            for s in config.settings:
                seed = derived_seed(rep.seed, i, episode_salt(s))
                r = task.evaluate(q.theta, v, seed=seed, shift=None if s == "nominal" else s)
                rows[s].append((bool(r.feasible), float(r.reward)))
        results[name] = {
            s: {
                "success_pct": 100.0 * np.mean([f for f, _ in rows[s]]),
                "median_reward": float(np.median([r for _, r in rows[s]])),
            }
            for s in config.settings
        }
        line = ", ".join(f"{s} {results[name][s]['success_pct']:.0f} %" for s in config.settings)
        print(f"{args.task} {name} ({len(data.table)} points): {line}", flush=True)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    if args.report:
        lines = [
            f"# Active training variations against LHS ({args.task}, repetition {rep.index})",
            "",
            f"PerF (paper mode) fitted on n training variations x {args.trials} BO trials, queried on the "
            f"{len(rep.test)} test variations of the study's repetition {rep.index}; success % and median reward "
            f"of one episode per setting. `python -m benchmarks.active_variations {args.task} --repetition "
            f"{rep.index} --trials {args.trials}`.",
            "",
            "| Training variations | "
            + " | ".join(f"success % ({s}) | median reward ({s})" for s in config.settings)
            + " |",
            "|---|" + "---|---|" * len(config.settings),
        ]
        for name, r in results.items():
            cells = [f"{r[s]['success_pct']:.0f} | {r[s]['median_reward']:.4g}" for s in config.settings]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        Path(args.report).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
