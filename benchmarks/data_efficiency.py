"""How PerF's success grows with its training data: the default PerF fitted on subsets of a
shipped campaign, its answers simulated on the study's test variations.

    python -m benchmarks.data_efficiency [--tasks obstacle push] [--sizes 5 10 20]
        [--trials 30 60 120] [--subsets 3] [--campaign FILE] [--out docs/results/data_efficiency]

Each task's shipped campaign (`problems/TASK/datasets/campaign_20x120_seed0.parquet`: 20
training variations x 120 constrained-BO trials, the training variations of repetition 0 of
`studies/paper.toml`; or, for one task, `--campaign FILE`: another campaign of it, as
`problems/obstacle/datasets/campaign_80x120_seed0.parquet` of 80 variations)
is cut two ways: n of its variations (for n below all of them, `--subsets`
different random choices, seeded) and the first t trials of each variation's BO run (BO's own
prefix: what a campaign of t iterations would have stored, since the sampler's draws do not
depend on later trials). For every cut the default `PerF()` is fitted, asked for θ̂ on the test
variations of repetitions 0 and 1 of `studies/paper.toml` (40 variations, away from every
training variation of the study), and each θ̂ simulated once in the nominal setting. A rate
is the mean over subsets of the fraction of test variations passed; its 95 % interval is a
percentile bootstrap over the test variations (2000 draws, seeded), the subsets kept together.

Writes `OUT/episodes.csv` (a row per simulated answer, appended as each finishes: a rerun
continues where it stopped), `OUT/README.md` (the table and the command) and
`OUT/data_efficiency.png` (success against training variations, a line per trial count).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from btmg_oc.errors import BtmgError
from btmg_oc.learn.dataset import Dataset
from btmg_oc.perf import PerF
from btmg_oc.progress import progress_bar
from btmg_oc.study.config import load_config
from btmg_oc.study.protocol import study_variations
from btmg_oc.tasks import get_task

REPO = Path(__file__).resolve().parents[1]
KEYS = ["task", "n_variations", "n_trials", "subset", "test_index"]
BOOTSTRAP_DRAWS = 2000


def campaign_path(task: str) -> Path:
    """The task's shipped campaign of the paper's size (20 variations x 120 trials)."""
    return REPO / "problems" / task / "datasets" / "campaign_20x120_seed0.parquet"


def study_test_variations(task: str, repetitions: int = 2) -> np.ndarray:
    """The test variations of the first `repetitions` repetitions of studies/paper.toml."""
    config = load_config(REPO / "studies" / "paper.toml")
    return np.vstack([test for _, test in study_variations(config, get_task(task), repetitions)])


def cut(data: Dataset, n_variations: int, n_trials: int, subset: int, seed: int) -> Dataset:
    """n_variations of the campaign's variations (all of them for subset 0 when that is all;
    else a seeded random choice per subset) and the first n_trials trials of each."""
    indices = np.unique(data.table["variation_index"])
    if n_variations > len(indices):
        raise BtmgError(f"--sizes: at most {len(indices)} variations in this campaign, got {n_variations}")
    chosen = (
        indices
        if n_variations == len(indices)
        else np.random.default_rng([seed, n_variations, subset]).choice(indices, n_variations, replace=False)
    )
    return data.subset(
        lambda t: t["variation_index"].isin(chosen).to_numpy() & (t["trial_index"] < n_trials).to_numpy()
    )


def run(out: Path, campaigns: dict[str, Path], sizes, trials, subsets: int, seed: int = 0) -> pd.DataFrame:
    """Simulate every (task, size, trials, subset, test variation) not in `out/episodes.csv` yet,
    for each task's campaign file (`campaigns`: task -> file)."""
    tasks = list(campaigns)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "episodes.csv"
    done = pd.read_csv(path) if path.exists() else pd.DataFrame(columns=[*KEYS, "reward", "feasible"])
    have = set(map(tuple, done[KEYS].astype(str).to_numpy())) if len(done) else set()
    data = {name: Dataset.load(path) for name, path in campaigns.items()}
    tests_of = {name: study_test_variations(name) for name in tasks}
    jobs = []
    for name in tasks:
        whole = data[name].table["variation_index"].nunique()
        for n in sizes:
            for t in trials:
                jobs += [(name, n, t, s) for s in range(1 if n == whole else subsets)]
    bar = progress_bar(total=len(jobs), desc="data efficiency", unit="fit")
    for name, n, t, s in jobs:
        task, tests = get_task(name), tests_of[name]
        missing = [i for i in range(len(tests)) if tuple(map(str, (name, n, t, s, i))) not in have]
        if missing:
            model = PerF(random_state=seed).fit(cut(data[name], n, t, s, seed))
            rows = []
            for i in missing:
                answer = model.query(tests[i])
                result = task.evaluate(answer.theta, tests[i])
                rows.append((name, n, t, s, i, result.reward, result.feasible))
            frame = pd.DataFrame(rows, columns=[*KEYS, "reward", "feasible"])
            frame.to_csv(path, mode="a", header=not path.exists(), index=False)
        bar.update(1)
    bar.close()
    return pd.read_csv(path)


def summary(rows: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Per (task, n_variations, n_trials): the success rate (%) and its 95 % interval."""
    out = []
    for (name, n, t), group in rows.groupby(["task", "n_variations", "n_trials"]):
        per_test = group.groupby("test_index")["feasible"].mean().to_numpy(float)  # mean over subsets
        rng = np.random.default_rng([seed, int(n), int(t)])
        draws = rng.choice(per_test, (BOOTSTRAP_DRAWS, len(per_test)), replace=True).mean(axis=1)
        low, high = np.percentile(draws, [2.5, 97.5])
        subsets = group["subset"].nunique()
        out.append((name, int(n), int(t), subsets, len(per_test), 100 * per_test.mean(), 100 * low, 100 * high))
    return pd.DataFrame(out, columns=["task", "n_variations", "n_trials", "subsets", "tests", "success", "low", "high"])


def plot(table: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(table["task"]))
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6), squeeze=False)
    for ax, name in zip(axes[0], tasks):
        part = table[table["task"] == name]
        for t, line in part.groupby("n_trials"):
            line = line.sort_values("n_variations")
            ax.errorbar(
                line["n_variations"],
                line["success"],
                yerr=[line["success"] - line["low"], line["high"] - line["success"]],
                marker="o",
                capsize=3,
                label=f"{t} trials per variation",
            )
        ax.set_title(f"{name}: PerF on {int(part['tests'].iloc[0])} test variations")
        ax.set_xlabel("training variations")
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 105)
        ax.set_xticks(sorted(part["n_variations"].unique()))
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_readme(table: pd.DataFrame, out: Path, command: str, campaigns: dict[str, Path]) -> None:
    files = ", ".join(f"`{_shown(path)}`" for path in campaigns.values())
    lines = [
        "# PerF's success against its training data",
        "",
        "The default PerF fitted on subsets of each task's campaign (its BO trials on each training",
        f"variation: {files}): n of its variations (below all of them, several random choices:",
        "`subsets`) and the first t trials of each; each fit answers the test variations of repetitions 0 and 1 of",
        "`studies/paper.toml`, every answer simulated once (nominal). Success: the mean over subsets of",
        "the fraction passed, with a 95 % bootstrap interval over the test variations. Made by",
        "",
        f"    {command}",
        "",
        "(`benchmarks/data_efficiency.py` says how; `episodes.csv` holds every episode).",
        "",
        "![success against training variations](data_efficiency.png)",
        "",
        "| task | training variations | trials per variation | subsets | success % [95 % interval] |",
        "|---|---|---|---|---|",
    ]
    for row in table.itertuples():
        lines.append(
            f"| {row.task} | {row.n_variations} | {row.n_trials} | {row.subsets} | "
            f"{row.success:.0f} [{row.low:.0f}, {row.high:.0f}] |"
        )
    (out / "README.md").write_text("\n".join(lines) + "\n")


def _shown(path: Path) -> str:
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.data_efficiency")
    parser.add_argument("--tasks", nargs="+", default=["obstacle", "push"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[5, 10, 20])
    parser.add_argument("--trials", nargs="+", type=int, default=[30, 60, 120])
    parser.add_argument("--subsets", type=int, default=3)
    parser.add_argument(
        "--campaign", type=Path, help="with one task: its campaign file in place of the shipped 20 x 120 one"
    )
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results" / "data_efficiency")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    if args.campaign is not None and len(args.tasks) != 1:
        parser.error(f"--campaign: expected one task in --tasks (the campaign's), got {len(args.tasks)}")
    if args.campaign is not None and not args.campaign.is_file():
        parser.error(
            f"--campaign: expected a campaign file (.parquet), got {str(args.campaign)!r}, which does not exist"
        )
    campaigns = {name: args.campaign or campaign_path(name) for name in args.tasks}
    try:
        rows = run(args.out, campaigns, args.sizes, args.trials, args.subsets)
    except BtmgError as exc:
        sys.exit(f"python -m benchmarks.data_efficiency: error: {exc}")
    table = summary(rows)
    plot(table, args.out / "data_efficiency.png")
    command = "python -m benchmarks.data_efficiency " + " ".join(
        ["--tasks", *args.tasks, "--sizes", *map(str, args.sizes), "--trials", *map(str, args.trials)]
        + ["--subsets", str(args.subsets)]
        + (["--campaign", _shown(args.campaign)] if args.campaign is not None else [])
        + ["--out", _shown(args.out)]
    )
    write_readme(table, args.out, command, campaigns)
    print(table.to_string(index=False))
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
