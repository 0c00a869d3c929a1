"""Quality against robot trials on the new variation: Learned's BO after n trials (n in
`CURVE_TRIALS`, 1 to 120), PerF (0 trials) and PerF+K (K trials), in the study's test
protocol.

Learned's answer after n trials is its incumbent: the best feasible of its first n trials on
the test variation (the best overall where none is feasible yet), chosen as `summarize_study`
chooses the final answer. The study simulates only the final one (n = N); this module reads
the incumbents from the study's own `learned.journal` and simulates each distinct one in
the settings of `CURVE_SETTINGS` with the test episode's seed (the same seed as every method's episode on that
variation), one line per episode in `learned_trials.jsonl` beside `episodes.jsonl`
(resumable). The incumbent at n = N is the recorded Learned answer: its episodes are taken
from `episodes.jsonl`. So the curve measures what the study measures for every method: the
answer's success and reward in a fresh test episode, not the BO trial's own outcome.

`trials_markdown` and `plot_trials` turn them into the curve (success % and median reward
against n), with PerF at n = 0 and each PerF+K at n = K from the episodes of the study.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
from optuna.trial import TrialState
from tqdm import tqdm

from btmg_oc.errors import BtmgError
from btmg_oc.files import atomic_write_text, save_figure
from btmg_oc.learn.bo import study_name_for
from btmg_oc.learn.storage import cut_partial_line, open_storage
from btmg_oc.seeds import derived_seed, episode_salt
from btmg_oc.study.records import episode_row, read_episodes
from btmg_oc.study.report import SETTING_LABELS

TRIALS_FILE = "learned_trials.jsonl"
INCUMBENTS_FILE = "learned_incumbents.json"  # per test variation, the incumbent's index after n trials
# The n (trials) at which Learned's answer is simulated: the curve's points and the table's
# rows (every n from 1 to 120 would cost about 1.4 times the episodes, measured on push).
CURVE_TRIALS = (1, 2, 3, 5, 10, 15, 20, 30, 40, 60, 80, 100, 120)
# The settings Learned's incumbents are simulated in (n < N; at N the study has them all).
# Nominal only: the study's success target is its simulation's, and on the 2-core machine
# shared by several runs a push episode took up to 13 s of wall time (measured).
CURVE_SETTINGS = ("nominal",)
_PERFK = re.compile(r"^perf\+(\d+)$")


def learned_incumbents(storage: str | Path, task: str, n_test: int, n_max: int) -> dict[int, list[int]]:
    """Per test variation i, the evaluation index of Learned's incumbent after n = 1 ... n_max
    trials (a list of n_max indices) from the study's `learned.journal`."""
    store = open_storage(str(storage), create=False)
    out = {}
    for i in range(n_test):
        study = optuna.load_study(study_name=study_name_for(task, i), storage=store)
        trials = sorted(
            study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)), key=lambda t: t.user_attrs["index"]
        )
        if len(trials) < n_max:
            raise BtmgError(f"{storage}: study {study.study_name!r} has {len(trials)} trials, expected {n_max}")
        best_feasible = best_any = None
        incumbents = []
        for t in trials[:n_max]:
            key = (t.value, -t.number)  # summarize_study's order
            if t.user_attrs.get("feasible") and (best_feasible is None or key > best_feasible[0]):
                best_feasible = (key, t)
            if best_any is None or key > best_any[0]:
                best_any = (key, t)
            incumbents.append((best_feasible or best_any)[1].user_attrs["index"])
        out[i] = incumbents
    return out


def run_learned_curve(config, rep, progress: bool = True) -> Path:
    """Simulate, in the settings of `config` that are in `CURVE_SETTINGS`, each distinct
    incumbent of Learned's BO after n trials, n in `CURVE_TRIALS` and N, on the test
    variations of `rep` (a `protocol.Repetition`), that is not yet in `learned_trials.jsonl`."""
    from btmg_oc.tasks import get_task

    n_max = config.bo_iterations_learned
    incumbents = learned_incumbents(rep.learned_storage, rep.task, len(rep.test), n_max)
    atomic_write_text(rep.folder / INCUMBENTS_FILE, json.dumps({str(i): v for i, v in incumbents.items()}) + "\n")
    path = rep.folder / TRIALS_FILE
    if path.is_file():
        cut_partial_line(path)  # a line cut by an interruption would glue onto the next one
    done = {(r["setting"], r["test_index"], r["trial"]) for r in read_episodes(path)}
    final = {(r["setting"], r["test_index"]): r for r in read_episodes(rep.episodes_file) if r["method"] == "learned"}
    task = get_task(rep.source)  # the repetition's task object (its robot), or its spec
    store = open_storage(str(rep.learned_storage), create=False)
    todo = []
    grid = [n for n in CURVE_TRIALS if n < n_max] + [n_max]
    for i, indices in incumbents.items():
        last = indices[-1]
        for trial in sorted({indices[n - 1] for n in grid}):
            for setting in [s for s in config.settings if s in CURVE_SETTINGS]:
                if (setting, i, trial) not in done:
                    todo.append((i, trial, setting, trial == last))
    bar = tqdm(total=len(todo), desc=f"{rep.task} rep {rep.index} Learned's incumbents", unit="episode",
               disable=not progress, dynamic_ncols=True)  # fmt: skip
    extra = {"rollouts": config.rollouts} if config.rollouts != 1 else {}
    studies: dict[int, dict[int, optuna.trial.FrozenTrial]] = {}
    with open(path, "a") as log:
        for i, trial, setting, is_final in todo:
            if i not in studies:
                study = optuna.load_study(study_name=study_name_for(rep.task, i), storage=store)
                studies[i] = {
                    t.user_attrs["index"]: t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                }
            theta = np.array([studies[i][trial].params[n] for n in task.parameter_space.names])
            recorded = final.get((setting, i))
            if is_final and recorded is not None:
                rec_theta = np.array([recorded[f"theta:{n}"] for n in task.parameter_space.names])
                if not np.allclose(rec_theta, theta, rtol=0, atol=1e-12):
                    raise BtmgError(f"{rep.episodes_file}: Learned's answer on test variation {i} is not its incumbent")
                row = {**recorded, "trial": trial, "source": "episodes.jsonl"}
            else:
                shift = None if setting == "nominal" else setting
                seed = derived_seed(rep.seed, i, episode_salt(setting))
                result = task.evaluate(theta, rep.test[i], seed=seed, shift=shift, **extra)
                row = episode_row(
                    task, rep.index, rep.seed, "learned", setting, i, rep.test[i], theta, result, 0.0, (None, None)
                )
                row.update({"trial": trial, "source": "simulated"})
            log.write(json.dumps(row) + "\n")
            log.flush()
            bar.update(1)
    bar.close()
    return path


def curve_points(out: str | Path, task: str, n_max: int) -> pd.DataFrame:
    """Per (setting, method, n): the test episodes of the answer after n trials on the new
    variation: Learned's incumbent (n in `CURVE_TRIALS` below n_max, settings in
    `CURVE_SETTINGS`; at n_max its answer's episodes in every setting), PerF (n = 0) and
    PerF+K (n = K), of the repetitions whose `learned_trials.jsonl` is whole. Columns:
    setting, method, n, repetition, test_index, reward, feasible."""
    folder = Path(out) / task
    rows = []
    for rep_dir in sorted(folder.glob("rep*")):
        curve = read_episodes(rep_dir / TRIALS_FILE)
        if not curve:
            continue
        k = int(rep_dir.name[3:])
        incumbents = {int(i): v[:n_max] for i, v in json.loads((rep_dir / INCUMBENTS_FILE).read_text()).items()}
        by_trial = {(r["setting"], r["test_index"], r["trial"]): r for r in curve}
        settings = sorted({r["setting"] for r in curve} & set(CURVE_SETTINGS))
        grid = [n for n in CURVE_TRIALS if n < n_max]
        mine = []
        for i, indices in incumbents.items():
            for s in settings:
                for n in grid:
                    r = by_trial.get((s, i, indices[n - 1]))
                    if r is not None:
                        mine.append((s, "learned", n, k, i, r["reward"], bool(r["feasible"])))
        if len(mine) < len(incumbents) * len(settings) * len(grid):
            continue  # a repetition whose curve is still running counts only once it is whole
        rows += mine
        for r in read_episodes(rep_dir / "episodes.jsonl"):
            m = _PERFK.match(r["method"])
            n = 0 if r["method"] == "perf" else n_max if r["method"] == "learned" else int(m.group(1)) if m else None
            if n is not None:
                rows.append((r["setting"], r["method"], n, k, r["test_index"], r["reward"], bool(r["feasible"])))
    return pd.DataFrame(rows, columns=["setting", "method", "n", "repetition", "test_index", "reward", "feasible"])


def _summary(points: pd.DataFrame) -> pd.DataFrame:
    g = points.groupby(["setting", "method", "n"])
    return pd.DataFrame(
        {
            "episodes": g.size(),
            "repetitions": g["repetition"].nunique(),
            "success_pct": 100.0 * g["feasible"].mean(),
            "median_reward": g["reward"].median(),
        }
    ).reset_index()


def smallest_k(points: pd.DataFrame, setting: str, n_max: int, tolerance: float = 2.0) -> dict | None:
    """The PerF+K with the smallest K whose success is within `tolerance` points of Learned's
    after n_max trials on the same test episodes (the repetitions and test variations PerF+K
    has), with its success, median reward and episodes; None where no K reaches it."""
    here = points[points["setting"] == setting]
    learned = here[(here["method"] == "learned") & (here["n"] == n_max)].set_index(["repetition", "test_index"])
    for k in sorted({int(n) for m, n in zip(here["method"], here["n"]) if _PERFK.match(m)}):
        mine = here[here["method"] == f"perf+{k}"]
        keys = list(zip(mine["repetition"], mine["test_index"]))
        ref = learned.loc[learned.index.intersection(keys)]
        if ref.empty:
            continue
        success = 100.0 * mine["feasible"].mean()
        target = 100.0 * ref["feasible"].mean()
        if success >= target - tolerance:
            return {
                "k": k,
                "success_pct": success,
                "median_reward": float(mine["reward"].median()),
                "learned": target,
                "learned_median_reward": float(ref["reward"].median()),
                "episodes": len(mine),
            }
    return None


def trials_markdown(out: str | Path, tasks: list[str], n_max: int) -> str:
    """The curve's table per task: success % and median reward per setting after n trials."""
    from btmg_oc.perf.methods import METHOD_LABELS

    parts = [
        "# Quality against robot trials on the new variation",
        "",
        "Success % and median reward of the answer after n trials on the test variation, in a fresh "
        "test episode (the study's protocol: every repetition and test variation). Learned: the best "
        "feasible of its first n BO trials (from scratch); PerF: no trial; PerF+K: PerF's candidates "
        "first, K trials in all. Written by `btmg-oc study --report-only` from `learned_trials.jsonl` "
        "and `episodes.jsonl`.",
        "",
    ]
    for task in tasks:
        points = curve_points(out, task, n_max)
        if points.empty:
            continue
        summary = _summary(points)
        settings = [s for s in SETTING_LABELS if s in set(summary["setting"])]
        reps = sorted(points.loc[points["method"] == "learned", "repetition"].unique())
        parts += [
            f"## {task}",
            "",
            f"Repetitions with Learned's curve: {', '.join(map(str, reps))}; n = trials on the new variation; "
            "episodes per setting (each method's own repetitions so far).",
            "",
        ]
        header = ["Method", "n", "episodes"] + [
            f"{what} ({SETTING_LABELS[s]})" for s in settings for what in ("success %", "median reward")
        ]
        parts += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        keys = [("perf", 0)] + sorted(
            {(m, n) for m, n in zip(summary["method"], summary["n"]) if _PERFK.match(m)}, key=lambda x: x[1]
        )
        keys += [("learned", n) for n in CURVE_TRIALS if n <= n_max]
        for method, n in keys:
            rows = summary[(summary["method"] == method) & (summary["n"] == n)]
            cells = [METHOD_LABELS.get(method, method), str(n), str(int(rows["episodes"].max())) if len(rows) else "–"]
            for s in settings:
                r = summary[(summary["setting"] == s) & (summary["method"] == method) & (summary["n"] == n)]
                cells += (
                    ["–", "–"] if r.empty else [f"{r['success_pct'].iloc[0]:.0f}", _fmt(r["median_reward"].iloc[0])]
                )
            parts.append("| " + " | ".join(cells) + " |")
        parts.append("")
        for s in settings if points["method"].str.match(_PERFK.pattern).any() else ():
            best = smallest_k(points, s, n_max)
            label = SETTING_LABELS[s]
            if best is None:
                parts.append(
                    f"- {label}: no PerF+K comes within 2 points of Learned's success after {n_max} trials "
                    "(on the same test episodes)."
                )
            else:
                parts.append(
                    f"- {label}: the smallest K within 2 points of Learned's success after {n_max} trials "
                    f"({best['learned']:.0f} %, median reward {_fmt(best['learned_median_reward'])}, on the same "
                    f"{best['episodes']} test episodes) is K = {best['k']}: {best['success_pct']:.0f} %, median "
                    f"reward {_fmt(best['median_reward'])}."
                )
        parts.append("")
    return "\n".join(parts)


def _fmt(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"


def plot_trials(out: str | Path, task: str, n_max: int, stem: Path) -> list[Path]:
    """Success % and median reward against trials on the new variation (log x; PerF at 0 drawn
    at the axis' left end), one line per setting: `stem`.png and `stem`.svg."""
    from matplotlib.figure import Figure

    points = curve_points(out, task, n_max)
    if points.empty:
        return []
    summary = _summary(points)
    fig = Figure(figsize=(10, 3.8))
    axes = fig.subplots(1, 2)
    colors = {"nominal": "tab:blue", "reality": "tab:orange"}
    zero = 0.5  # where n = 0 (PerF) sits on the log axis
    for s in [s for s in SETTING_LABELS if s in set(summary["setting"])]:
        here = summary[summary["setting"] == s]
        learned = here[here["method"] == "learned"].sort_values("n")
        perfk = here[here["method"].str.match(_PERFK.pattern)].sort_values("n")
        perf = here[here["method"] == "perf"]
        for ax, col in zip(axes, ("success_pct", "median_reward")):
            ax.plot(learned["n"], learned[col], "-s", ms=3, color=colors.get(s), label=f"Learned ({SETTING_LABELS[s]})")
            xs = [zero] + list(perfk["n"]) if len(perf) else list(perfk["n"])
            ys = list(perf[col]) + list(perfk[col])
            ax.plot(xs, ys, "o--", color=colors.get(s), label=f"PerF, PerF+K ({SETTING_LABELS[s]})")
    for ax, label in zip(axes, ("success %", "median reward")):
        ax.set_xscale("log")
        ticks = [zero, 1, 3, 5, 10, 30, 120]
        ax.set_xticks(ticks, ["0\n(PerF)", "1", "3", "5", "10", "30", "120"])
        ax.set_xlabel("trials on the new variation")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{task}: quality against robot trials", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, stem)


def write_trials_report(out: str | Path) -> list[Path]:
    """trials.md and `<task>_trials.png/.svg` in `out`, where any repetition has a
    `learned_trials.jsonl`; the number of Learned's trials from `study.json`."""
    out = Path(out)
    tasks = sorted({p.parent.parent.name for p in out.glob(f"*/rep*/{TRIALS_FILE}")})
    if not tasks:
        return []
    config = json.loads((out / "study.json").read_text())["config"]
    n_max = int(config.get("learned_iterations") or config["n_iterations"])
    paths = [out / "trials.md"]
    atomic_write_text(paths[0], trials_markdown(out, tasks, n_max))
    for task in tasks:
        paths += plot_trials(out, task, n_max, out / f"{task}_trials")
    return paths
