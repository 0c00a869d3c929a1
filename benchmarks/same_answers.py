"""`python -m benchmarks.same_answers TASK REP [--run out/study-paper] [--config studies/paper.toml]`:
refit the campaign methods on a study repetition's training campaign with the code as it is,
query its test variations with the study's seeds, and print the largest |θ̂ − recorded θ̂| per
method against the repetition's `episodes.jsonl` (0.0: the code gives the recorded answers)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from btmg_oc.learn import Dataset
from btmg_oc.perf.methods import CAMPAIGN_METHODS, fit_methods, method_spec
from btmg_oc.seeds import SALT_QUERY, derived_seed
from btmg_oc.study.config import load_config
from btmg_oc.study.protocol import plan_repetition


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.same_answers")
    parser.add_argument("task")
    parser.add_argument("repetition", type=int)
    parser.add_argument("--run", default="out/study-paper", help="the study's run folder")
    parser.add_argument("--config", default="studies/paper.toml")
    args = parser.parse_args()
    config = load_config(args.config)
    rep = plan_repetition(config, args.task, args.repetition, Path(args.run))
    train = Dataset.load(rep.folder / "train.parquet")
    rows = [json.loads(line) for line in open(rep.folder / "episodes.jsonl")]
    names = [m for m in CAMPAIGN_METHODS if m in config.methods]
    fitted = fit_methods(train, names)
    worst: dict[str, float] = {}
    for row in rows:
        if row["setting"] != "nominal" or row["method"] not in names:
            continue
        i = row["test_index"]
        kwargs = {}
        if row["method"].startswith("perf"):  # as the study queries: its starts for the methods that take them
            kwargs["seed"] = derived_seed(rep.seed, i, SALT_QUERY)
            if method_spec(row["method"]).study_settings:
                kwargs["n_starts"] = config.query_starts
        q = fitted.get(row["method"]).query(rep.test[i], **kwargs)
        recorded = np.array([row[f"theta:{n}"] for n in train.theta_names])
        worst[row["method"]] = max(worst.get(row["method"], 0.0), float(np.abs(q.theta - recorded).max()))
    for name, value in worst.items():
        print(f"{name:<12} max |theta - recorded theta| = {value:.3g}")


if __name__ == "__main__":
    main()
