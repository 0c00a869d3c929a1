"""Why a study's methods fail: each failed episode classed, and the rates where the task can be done.

    python -m benchmarks.study_failures STUDY TASK [--setting nominal] [--methods learned perf ...]
        [--out FILE.md]

Reads `STUDY/TASK/rep<k>/episodes.jsonl` and `train.parquet` (the records a study writes) and
simulates nothing. For every test and training variation it checks where the robot starts
(`Evaluator.start_clearance`: Drake's signed distances at the start joints): a variation where
the robot starts inside a prop cannot be done by any θ. Each failed episode of `--setting` is
then put in one class:

- **starts inside**: its variation is one of those (a shallow overlap at the start can be
  pushed out, so some episodes there succeed);
- the episode's failure reason (`diverged`, `time-out`, `joint limit`, `tree failure`);
- **constraint**: the tree succeeded, but the task's constraint was violated (for obstacle: the
  tool came closer than 40 mm to the box); with the task's metric `min_clearance_m`, the
  median of its values over these episodes is given.

Printed (and written to `--out`): the classes per method; each method's success % on all test
variations and on those where the robot starts clear of the scene, with the two-level bootstrap interval of the
study's tables; PerF − Learned paired on those; and, of the training campaigns, the share of
variations where the robot starts inside and of trials that diverged.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from btmg_oc.study.intervals import two_level_interval
from btmg_oc.study.report import load_episodes, paired_successes, success_interval
from btmg_oc.tasks import get_task

DEFAULT_METHODS = ("learned", "perf", "perf-smooth", "perf-paper", "direct", "nn", "single")
V_PREFIX = "v:"


def start_inside(task, variations: np.ndarray) -> np.ndarray:
    """True where the robot of `task` starts inside its scene, per row of `variations`."""
    out = np.zeros(len(variations), dtype=bool)
    for i, v in enumerate(variations):
        clearance = task.evaluator.start_clearance(v)
        out[i] = clearance is not None and clearance.in_collision
    return out


def classify(row: pd.Series) -> str:
    if row["feasible"]:
        return "success"
    if row["start_inside"]:
        return "starts inside"
    reason = row.get("failure_reason") or ""
    return reason if reason else "constraint"


def _interval(x) -> str:
    return f"{x.estimate:.0f} [{x.low:.0f}, {x.high:.0f}]"


def analyse(study: Path, spec: str, setting: str, methods: tuple[str, ...]) -> str:
    task = get_task(spec)
    episodes = load_episodes(study)
    episodes = episodes[(episodes["task"] == spec) & (episodes["setting"] == setting)].copy()
    if episodes.empty:
        raise SystemExit(f"{study}: no {setting} episodes of {spec}")
    v_cols = [f"{V_PREFIX}{n}" for n in task.variation_space.names]
    tests = episodes[["repetition", "test_index", *v_cols]].drop_duplicates(["repetition", "test_index"])
    tests = tests.assign(start_inside=start_inside(task, tests[v_cols].to_numpy()))
    episodes = episodes.merge(tests[["repetition", "test_index", "start_inside"]], on=["repetition", "test_index"])
    episodes["class"] = episodes.apply(classify, axis=1)
    methods = tuple(m for m in methods if m in set(episodes["method"]))

    lines = [
        f"# Failures of {spec}, {setting} ({study})",
        "",
        f"Test variations: {len(tests)}; the robot starts inside the scene in {int(tests['start_inside'].sum())}.",
        "",
    ]
    classes = ["starts inside", "constraint", "diverged", "time-out", "joint limit", "tree failure"]
    lines += ["| Method | episodes | success | " + " | ".join(classes) + " | median min_clearance_m of constraint |"]
    lines += ["|---" * (len(classes) + 4) + "|"]
    for m in methods:
        sub = episodes[episodes["method"] == m]
        counts = sub["class"].value_counts()
        constraint = sub[sub["class"] == "constraint"]
        clearance = (
            f"{1e3 * constraint['metric:min_clearance_m'].median():.1f} mm"
            if "metric:min_clearance_m" in sub and len(constraint)
            else "–"
        )
        cells = [str(int(counts.get(c, 0))) for c in classes]
        head = f"| {m} | {len(sub)} | {int(counts.get('success', 0))} | "
        lines.append(head + " | ".join(cells) + f" | {clearance} |")
    lines += ["", "Success % [95 % two-level bootstrap interval]:", ""]
    lines += ["| Method | all test variations | where the robot starts clear |", "|---|---|---|"]
    possible = episodes[~episodes["start_inside"]]
    for m in methods:
        lines.append(
            f"| {m} | {_interval(success_interval(episodes[episodes['method'] == m]))} "
            f"| {_interval(success_interval(possible[possible['method'] == m]))} |"
        )
    if {"perf", "learned"} <= set(methods):
        lines += ["", "Paired, PerF − method, in points:", ""]
        lines += ["| Method | all test variations | where the robot starts clear |", "|---|---|---|"]
        for m in methods:
            if m == "perf":
                continue
            cells = []
            for frame in (episodes, possible):
                diff = paired_successes(frame, spec, setting, "perf", m)
                cells.append("–" if diff is None else _interval(two_level_interval(diff).scaled(100.0)))
            lines.append(f"| {m} | {cells[0]} | {cells[1]} |")

    train_paths = sorted(study.glob(f"{spec}/rep*/train.parquet"))
    if train_paths:
        trials = pd.concat([pd.read_parquet(p).assign(repetition=i) for i, p in enumerate(train_paths)])
        key = ["repetition", "variation_index"]
        variations = trials[[*key, *v_cols]].drop_duplicates(key)
        inside = start_inside(task, variations[v_cols].to_numpy())
        diverged = (trials["failure_reason"].fillna("") == "diverged").mean()
        lines += [
            "",
            f"Training campaigns: {len(train_paths)} × {len(variations) // len(train_paths)} variations; the robot "
            f"starts inside the scene in {int(inside.sum())} of {len(variations)}; {100 * diverged:.1f} % of the "
            f"{len(trials)} trials diverged; {100 * trials['feasible'].mean():.1f} % feasible.",
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.study_failures", description=__doc__.splitlines()[0])
    parser.add_argument("study", type=Path, help="a study's output folder (docs/results/study, docs/results/panda)")
    parser.add_argument("task", help="the task's spec as the study names it (obstacle, obstacle@panda)")
    parser.add_argument("--setting", default="nominal")
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS))
    parser.add_argument("--out", type=Path, help="also write the tables here (Markdown)")
    args = parser.parse_args(argv)
    text = analyse(args.study, args.task, args.setting, tuple(args.methods))
    sys.stdout.write(text)
    if args.out is not None:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
