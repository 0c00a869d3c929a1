"""A study's outputs from its run folder: the per-episode table (Parquet and CSV), the paper's
Table I layout (Markdown and LaTeX; success rates with two-level bootstrap intervals), the
paired differences PerF - each method (`differences.md`), box plots like its Figures 4 and 5
(PNG and SVG), the timing table and the machine it ran on.

Everything here is computed from the files `btmg_oc.study.protocol` writes, so the report of
a partial or resumed study is always that of the episodes recorded so far.
"""

from __future__ import annotations

import json
import os
import platform
import sys
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

from btmg_oc.errors import BtmgError
from btmg_oc.files import atomic_open, atomic_write_text, save_figure
from btmg_oc.perf.methods import METHOD_LABELS, SHORT_LABELS
from btmg_oc.study.intervals import BOOTSTRAP_SEED, N_RESAMPLES, Interval, two_level_interval
from btmg_oc.study.records import read_episodes

SETTING_LABELS = {
    "nominal": "simulation",
    "reality": "shifted simulation",
    # the shifted simulation taken apart (problems/*/config.toml: [shift.reality-no-...])
    "reality-no-geometry": "shifted, no obstacle change",
    "reality-no-com": "shifted, no CoM offset",
    "reality-no-friction": "shifted, no friction change",
}
# The paper's timings (section V, i7-10870H laptop), medians in s, for the timing table.
PAPER_TIMING_S = {
    "obstacle": {"BO from scratch per variation": 770.0, "PerF training": 66.6, "PerF query": 1.27},
    "push": {"BO from scratch per variation": 1233.0, "PerF training": 317.0, "PerF query": 5.19},
}
# The paper's Table I and success rates (section V), for the side-by-side comparison: per task,
# setting ("nominal" = its simulation, "reality" = its real robot) and method, the success %
# (None: only in its figures) and (median, 25th, 75th) per metric. Single Policy and Direct
# were not run on the real robot.
PAPER_TABLE1 = {
    "obstacle": {
        "nominal": {
            "learned": (89, {"total_reward": (5050, 4467, 5531), "finish_time_s": (5.7, 5.3, 7.3)}),
            "perf": (87, {"total_reward": (5013, 4290, 5462), "finish_time_s": (5.9, 5.3, 7.5)}),
            "nn": (71, {"total_reward": (4834, 3607, 5357), "finish_time_s": (6.1, 5.4, 12)}),
            "direct": (67, {"total_reward": (4594, 2635, 5143), "finish_time_s": (7.0, 5.9, 12)}),
            "single": (None, {"total_reward": (4496, -200, 5184), "finish_time_s": (7.6, 5.7, 12)}),
        },
        "reality": {
            "learned": (None, {"total_reward": (4963, 4357, 5414), "finish_time_s": (5.8, 5.4, 7.4)}),
            "perf": (None, {"total_reward": (4966, 4238, 5426), "finish_time_s": (6.1, 5.4, 7.8)}),
            "nn": (None, {"total_reward": (4782, 3625, 5327), "finish_time_s": (6.1, 5.5, 12)}),
        },
    },
    "push": {
        "nominal": {
            "learned": (97, {"position_error_m": (0.002, 0.002, 0.003), "orientation_error_deg": (0.15, 0.07, 0.33)}),
            "perf": (86, {"position_error_m": (0.006, 0.004, 0.009), "orientation_error_deg": (0.16, 0.07, 0.34)}),
            "nn": (52, {"position_error_m": (0.011, 0.007, 0.083), "orientation_error_deg": (0.18, 0.08, 29.48)}),
            "direct": (65, {"position_error_m": (0.007, 0.005, 0.014), "orientation_error_deg": (0.11, 0.06, 0.26)}),
            "single": (38, {"position_error_m": (0.016, 0.007, 0.123), "orientation_error_deg": (0.29, 0.1, 45.76)}),
        },
        "reality": {
            "learned": (None, {"position_error_m": (0.01, 0.007, 0.014), "orientation_error_deg": (1.51, 0.98, 2.76)}),
            "perf": (None, {"position_error_m": (0.009, 0.007, 0.012), "orientation_error_deg": (1.42, 0.94, 2.74)}),
            "nn": (None, {"position_error_m": (0.016, 0.01, 0.028), "orientation_error_deg": (2.58, 1.18, 6.23)}),
        },
    },
}
# Units shown in labels, from the metric name's suffix.
_UNITS = {"_m": "m", "_s": "s", "_deg": "deg"}


def setting_label(setting: str) -> str:
    """A setting's name in the tables: its label, or the name itself (a task's own shift)."""
    return SETTING_LABELS.get(setting, setting)


def interval_note(n_resamples: int = N_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> str:
    """The sentence that says how the tables' intervals were computed."""
    return (
        f"[low, high]: 95 % two-level bootstrap interval (resampling the repetitions, then the test variations "
        f"within each; {n_resamples} resamples, seed {seed}; `btmg_oc.study.intervals`)"
    )


def metric_label(name: str) -> str:
    for suffix, unit in _UNITS.items():
        if name.endswith(suffix):
            return f"{name[: -len(suffix)].replace('_', ' ')} ({unit})"
    return name.replace("_", " ")


def load_episodes(out: str | Path) -> pd.DataFrame:
    """Every episode recorded under `out` (all tasks and repetitions), in a stable order."""
    rows = []
    for path in sorted(Path(out).glob("*/rep*/episodes.jsonl")):
        rows.extend(read_episodes(path))
    if not rows:
        return pd.DataFrame(columns=["task", "repetition", "method", "setting", "test_index", "reward", "feasible"])
    table = pd.DataFrame.from_records(rows)
    order = {m: i for i, m in enumerate(METHOD_LABELS)}
    table["_m"] = table["method"].map(order)
    table = table.sort_values(["task", "repetition", "setting", "_m", "test_index"], kind="stable").drop(columns="_m")
    return table.reset_index(drop=True)


def report_metrics(task: str, episodes: pd.DataFrame) -> list[str]:
    from btmg_oc.tasks import resolve_task

    try:  # the records' spec, looked up among the enabled tasks (never a path from the file)
        reported = resolve_task(task).report_metrics
    except BtmgError:  # a task given to the study as an object, not found by name here
        reported = ()
    names = [m for m in reported if f"metric:{m}" in episodes.columns]
    return names or [c[len("metric:") :] for c in episodes.columns if c.startswith("metric:")][:2]


def _ordered(values, labels) -> list[str]:
    present = set(values)
    return [k for k in labels if k in present] + sorted(present - set(labels))


def _successes(group: pd.DataFrame) -> list[np.ndarray]:
    """One array of 0/1 successes per repetition of `group` (ordered by repetition)."""
    return [g["feasible"].astype(bool).to_numpy(dtype=float) for _, g in group.groupby("repetition", sort=True)]


def success_interval(group: pd.DataFrame, n_resamples: int = N_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> Interval:
    """The success % of the episodes `group` (one method and setting) and its two-level
    bootstrap interval (repetitions, then test variations)."""
    return two_level_interval(_successes(group), n_resamples, seed).scaled(100.0)


def paired_successes(
    episodes: pd.DataFrame, task: str, setting: str, method: str, other: str
) -> list[np.ndarray] | None:
    """Per repetition, success(method) - success(other) on each test variation both have
    episodes of (task, setting), paired by (repetition, test variation); None when none."""
    sub = episodes[(episodes["task"] == task) & (episodes["setting"] == setting)]
    key = ["repetition", "test_index"]
    a = sub.loc[sub["method"] == method, [*key, "feasible"]]
    b = sub.loc[sub["method"] == other, [*key, "feasible"]]
    pairs = a.merge(b, on=key, suffixes=("_a", "_b"), validate="one_to_one")
    if pairs.empty:
        return None
    diff = pairs["feasible_a"].astype(bool).astype(float) - pairs["feasible_b"].astype(bool).astype(float)
    return [diff[pairs["repetition"] == r].to_numpy() for r in sorted(pairs["repetition"].unique())]


def result_table(episodes: pd.DataFrame, task: str) -> pd.DataFrame:
    """One row per (setting, method) of `task`: episodes n, success % with its two-level
    bootstrap interval (`success_low`, `success_high`), and the median, 25th and 75th
    percentile of each reported metric over all its episodes (feasible or not)."""
    sub = episodes[episodes["task"] == task]
    if sub.empty:
        raise BtmgError(f"task: no episodes of {task!r} in this study")
    metrics = report_metrics(task, episodes)
    rows = []
    for setting in _ordered(sub["setting"], SETTING_LABELS):
        for method in _ordered(sub["method"], METHOD_LABELS):
            group = sub[(sub["setting"] == setting) & (sub["method"] == method)]
            if group.empty:
                continue
            ci = success_interval(group)
            row = {
                "setting": setting,
                "method": method,
                "n": len(group),
                "success_pct": 100.0 * group["feasible"].astype(bool).mean(),
                "success_low": ci.low,
                "success_high": ci.high,
            }
            for m in metrics:
                q = group[f"metric:{m}"].astype(float).quantile([0.25, 0.5, 0.75]).to_numpy()
                row.update({f"{m}:median": q[1], f"{m}:p25": q[0], f"{m}:p75": q[2]})
            rows.append(row)
    return pd.DataFrame(rows)


def _fmt(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"


def _success_cell(r) -> str:
    """A success rate and its interval, in %: "93 [88, 97]"."""
    return f"{r['success_pct']:.0f} [{r['success_low']:.0f}, {r['success_high']:.0f}]"


def _signed(x: float) -> str:
    """A difference in points, signed, 0 unsigned: "+9", "-14", "0"."""
    text = f"{x:+.0f}"
    return "0" if text in ("+0", "-0") else text


def table_markdown(episodes: pd.DataFrame) -> str:
    """Table I per task: methods down, settings across; each metric as median [25th, 75th]."""
    parts = [
        "# Results (Table I layout)",
        "",
        "Median [25th, 75th percentile] over all test episodes of each method (every repetition "
        "and test variation, feasible or not); success = feasible episodes, with its " + interval_note() + ".",
        "",
    ]
    for task in sorted(episodes["task"].unique()):
        table = result_table(episodes, task)
        metrics = report_metrics(task, episodes)
        settings = _ordered(table["setting"], SETTING_LABELS)
        n_reps = episodes.loc[episodes["task"] == task, "repetition"].nunique()
        n_test = episodes.loc[episodes["task"] == task, "test_index"].nunique()
        parts += [f"## {task}", "", f"{n_reps} repetition(s) x {n_test} test variations.", ""]
        header = ["Method"]
        for s in settings:
            header += [f"success % ({setting_label(s)})"] + [f"{metric_label(m)} ({setting_label(s)})" for m in metrics]
        parts += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for method in _ordered(table["method"], METHOD_LABELS):
            cells = [METHOD_LABELS.get(method, method)]
            for s in settings:
                row = table[(table["setting"] == s) & (table["method"] == method)]
                if row.empty:
                    cells += ["–"] * (1 + len(metrics))
                    continue
                r = row.iloc[0]
                cells.append(f"{_success_cell(r)} (n={r['n']})")
                cells += [f"{_fmt(r[f'{m}:median'])} [{_fmt(r[f'{m}:p25'])}, {_fmt(r[f'{m}:p75'])}]" for m in metrics]
            parts.append("| " + " | ".join(cells) + " |")
        parts.append("")
    return "\n".join(parts)


def comparison_markdown(episodes: pd.DataFrame) -> str:
    """Ours beside the paper's Table I, per task and metric: success % and median [25th, 75th]
    in our simulation beside the paper's, our shifted simulation beside its real robot."""
    parts = [
        "# Beside the paper's Table I",
        "",
        'Ours: this run folder. Paper: Table I and section V (its "reality" is the real robot; '
        'ours is the shifted simulation). "–": not reported or not run. Our success % with its '
        + interval_note()
        + ".",
        "",
    ]

    def cell(q) -> str:
        return "–" if q is None else f"{_fmt(q[0])} [{_fmt(q[1])}, {_fmt(q[2])}]"

    for task in sorted(episodes["task"].unique()):
        table = result_table(episodes, task)
        paper = PAPER_TABLE1.get(task, {})
        metrics = report_metrics(task, episodes)
        header = ["Method", "success % ours", "paper", "ours shifted"]
        for m in metrics:
            header += [f"{metric_label(m)} ours", "paper", "ours shifted", "paper real robot"]
        parts += [f"## {task}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for method in _ordered(table["method"], METHOD_LABELS):
            ours = {s: table[(table["setting"] == s) & (table["method"] == method)] for s in ("nominal", "reality")}
            theirs = {s: paper.get(s, {}).get(method) for s in ("nominal", "reality")}

            def success(s, ours=ours):
                return "–" if ours[s].empty else _success_cell(ours[s].iloc[0])

            row = [
                METHOD_LABELS.get(method, method),
                success("nominal"),
                "–" if theirs["nominal"] is None or theirs["nominal"][0] is None else f"{theirs['nominal'][0]}",
                success("reality"),
            ]
            for m in metrics:
                for s in ("nominal", "reality"):
                    r = ours[s]
                    row.append(
                        "–"
                        if r.empty
                        else cell((r.iloc[0][f"{m}:median"], r.iloc[0][f"{m}:p25"], r.iloc[0][f"{m}:p75"]))
                    )
                    row.append(cell(None if theirs[s] is None else theirs[s][1].get(m)))
            parts.append("| " + " | ".join(row) + " |")
        parts.append("")
    return "\n".join(parts)


def difference_table(episodes: pd.DataFrame, task: str, reference: str = "perf") -> pd.DataFrame:
    """One row per (setting, other method) of `task`: the paired difference in success
    percentage points, `reference` - other, over the (repetition, test variation) pairs both
    have (n), with its two-level bootstrap interval (`low`, `high`)."""
    sub = episodes[episodes["task"] == task]
    rows = []
    for setting in _ordered(sub["setting"], SETTING_LABELS):
        for other in _ordered(sub["method"], METHOD_LABELS):
            if other == reference:
                continue
            groups = paired_successes(episodes, task, setting, reference, other)
            if groups is None:
                continue
            ci = two_level_interval(groups).scaled(100.0)
            rows.append(
                {
                    "setting": setting,
                    "method": other,
                    "n": int(sum(len(g) for g in groups)),
                    "difference_pct": ci.estimate,
                    "low": ci.low,
                    "high": ci.high,
                }
            )
    return pd.DataFrame(rows, columns=["setting", "method", "n", "difference_pct", "low", "high"])


def differences_markdown(episodes: pd.DataFrame, reference: str = "perf") -> str:
    """Per task: PerF's success minus each other method's, paired by (repetition, test
    variation), in percentage points with its two-level bootstrap interval; settings across."""
    name = METHOD_LABELS.get(reference, reference)
    parts = [
        f"# Paired differences: {name} - each method",
        "",
        f"Success % of {name} minus that of each method on the same (repetition, test variation), in "
        "percentage points over the pairs both have (n); " + interval_note() + ". An interval that "
        "holds 0 does not tell the two apart.",
        "",
    ]
    for task in sorted(episodes["task"].unique()):
        table = difference_table(episodes, task, reference)
        parts += [f"## {task}", ""]
        if table.empty:
            parts += [f"No {name} episodes paired with another method's.", ""]
            continue
        settings = _ordered(table["setting"], SETTING_LABELS)
        header = ["Method"] + [f"{name} - method ({setting_label(s)})" for s in settings]
        parts += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for method in _ordered(table["method"], METHOD_LABELS):
            cells = [METHOD_LABELS.get(method, method)]
            for s in settings:
                row = table[(table["setting"] == s) & (table["method"] == method)]
                if row.empty:
                    cells.append("–")
                    continue
                r = row.iloc[0]
                cells.append(f"{_signed(r['difference_pct'])} [{_signed(r['low'])}, {_signed(r['high'])}] (n={r['n']})")
            parts.append("| " + " | ".join(cells) + " |")
        parts.append("")
    return "\n".join(parts)


def _tex(text: str) -> str:
    return text.replace("%", r"\%").replace("_", r"\_").replace("&", r"\&")


def table_latex(episodes: pd.DataFrame) -> str:
    """The same tables as LaTeX `tabular`s (booktabs), one per task."""
    out = [
        "% Generated by btmg-oc study; needs \\usepackage{booktabs}.",
        "% Success %: " + interval_note() + ".",
    ]
    for task in sorted(episodes["task"].unique()):
        table = result_table(episodes, task)
        metrics = report_metrics(task, episodes)
        settings = _ordered(table["setting"], SETTING_LABELS)
        width = 1 + len(metrics)
        out += [f"% task: {task}", r"\begin{tabular}{l" + ("r" * width) * len(settings) + "}", r"\toprule"]
        out.append(
            " & " + " & ".join(rf"\multicolumn{{{width}}}{{c}}{{{_tex(setting_label(s))}}}" for s in settings) + r" \\"
        )
        out.append(
            "Method & "
            + " & ".join(" & ".join([r"Success \%"] + [_tex(metric_label(m)) for m in metrics]) for _ in settings)
            + r" \\"
        )
        out.append(r"\midrule")
        for method in _ordered(table["method"], METHOD_LABELS):
            cells = [_tex(METHOD_LABELS.get(method, method))]
            for s in settings:
                row = table[(table["setting"] == s) & (table["method"] == method)]
                if row.empty:
                    cells += ["--"] * width
                    continue
                r = row.iloc[0]
                cells.append(_success_cell(r))
                cells += [f"{_fmt(r[f'{m}:median'])} [{_fmt(r[f'{m}:p25'])}, {_fmt(r[f'{m}:p75'])}]" for m in metrics]
            out.append(" & ".join(cells) + r" \\")
        out += [r"\bottomrule", r"\end{tabular}", ""]
    return "\n".join(out)


def plot_boxes(episodes: pd.DataFrame, task: str, stem: Path) -> list[Path]:
    """Box plots of each reported metric per method (rows: settings), success % under the
    method names, like the paper's Figures 4 and 5; written as `stem`.png and `stem`.svg."""
    # A bare Figure (no pyplot): no global backend switch, so notebooks keep showing plots.
    from matplotlib.figure import Figure

    sub = episodes[episodes["task"] == task]
    metrics = report_metrics(task, episodes)
    settings = _ordered(sub["setting"], SETTING_LABELS)
    methods = _ordered(sub["method"], METHOD_LABELS)
    fig = Figure(figsize=(4.2 * len(metrics) + 1, 3.4 * len(settings)))
    axes = fig.subplots(len(settings), len(metrics), squeeze=False)
    for r, setting in enumerate(settings):
        here = sub[sub["setting"] == setting]
        labels = []
        for method in methods:
            group = here[here["method"] == method]
            pct = 100.0 * group["feasible"].astype(bool).mean() if len(group) else float("nan")
            labels.append(f"{SHORT_LABELS.get(method, method)}\n{pct:.0f} %")
        for c, metric in enumerate(metrics):
            ax = axes[r, c]
            data = [here.loc[here["method"] == m, f"metric:{metric}"].astype(float).to_numpy() for m in methods]
            ax.boxplot(data, tick_labels=labels, showfliers=True)
            ax.set_ylabel(metric_label(metric))
            ax.set_title(f"{task}, {setting_label(setting)}", fontsize=10)
            ax.tick_params(axis="x", labelsize=8)
            ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, stem)


def _quartiles(values) -> dict[str, float]:
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return {"n": 0, "median": float("nan"), "p25": float("nan"), "p75": float("nan")}
    q = np.quantile(v, [0.25, 0.5, 0.75])
    return {"n": int(v.size), "median": float(q[1]), "p25": float(q[0]), "p75": float(q[2])}


def timing_table(out: str | Path, episodes: pd.DataFrame) -> pd.DataFrame:
    """Per task: BO from scratch per variation (the *Learned* runs on test variations, or
    the training campaign's studies when Learned was not run), PerF training per repetition
    and PerF query per test variation, each as median and quartiles (s)."""
    rows = []
    for task_dir in sorted(p for p in Path(out).iterdir() if p.is_dir() and any(p.glob("rep*"))):
        task = task_dir.name
        bo, source = [], "learned"
        for name in ("bo_learned.json", "bo_train.json"):
            files = sorted(task_dir.glob(f"rep*/{name}"))
            if files:
                bo = [t for f in files for t in json.loads(f.read_text()).values()]
                source = "Learned on the test variations" if name == "bo_learned.json" else "training campaign"
                break
        fits = [json.loads(f.read_text()) for f in sorted(task_dir.glob("rep*/fit.json"))]
        sub = episodes[episodes["task"] == task] if len(episodes) else episodes
        entries = [("BO from scratch per variation", "", source, bo)]
        for method in ("perf", "perf-smooth"):
            label = METHOD_LABELS[method]
            train = [f["fit_time_s"][method] for f in fits if method in f["fit_time_s"]]
            n_points = sorted({f["n_points"] for f in fits})
            entries.append(("PerF training", label, f"{'/'.join(map(str, n_points))} points", train))
            # One query per (repetition, test variation), simulated in every setting.
            q = sub[sub["method"] == method].drop_duplicates(["repetition", "test_index"]) if len(sub) else sub
            entries.append(("PerF query", label, "per test variation", q["query_time_s"].tolist() if len(q) else []))
        for what, method, detail, values in entries:
            if not values:
                continue
            rows.append(
                {
                    "task": task,
                    "quantity": what,
                    "method": method,
                    "detail": detail,
                    **_quartiles(values),
                    "paper_median": PAPER_TIMING_S.get(task, {}).get(what, float("nan")),
                }
            )
    return pd.DataFrame(rows)


def timing_markdown(timing: pd.DataFrame, machine: dict) -> str:
    lines = [
        "# Timing",
        "",
        f"Machine: {machine['summary']}.",
        "",
        "| Task | Quantity | Method | Over | n | Median (s) | 25th (s) | 75th (s) | Paper median (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in timing.itertuples():
        lines.append(
            f"| {r.task} | {r.quantity} | {r.method or '–'} | {r.detail} | {r.n} | "
            f"{r.median:.3g} | {r.p25:.3g} | {r.p75:.3g} | "
            + ("–" if np.isnan(r.paper_median) else f"{r.paper_median:.3g}")  # the paper timed the iiwa only
            + " |"
        )
    lines += [
        "",
        "Paper: i7-10870H laptop (section V). BO time per variation includes the simulations and the sampler.",
    ]
    return "\n".join(lines) + "\n"


def numeric_kind() -> dict[str, str]:
    """What decides a record's last bits here: the SIMD target NumPy's float64 `exp` runs
    (`X86_V4` where its AVX-512 kernels run; `NPY_DISABLE_CPU_FEATURES` can lower it) and the
    OpenBLAS kernel set (`SkylakeX`, `Haswell`, ...: `OPENBLAS_CORETYPE` can choose it). A
    record replays to 1e-9 where both are the ones that made it; contact (push) amplifies a
    difference in either."""
    import threadpoolctl
    from numpy.lib.introspect import opt_func_info

    targets = [
        loop.get("current", "")
        for signatures in opt_func_info(func_name="^exp$", signature="float64").values()
        for loop in signatures.values()
    ]
    blas = [i.get("architecture") for i in threadpoolctl.threadpool_info() if i.get("internal_api") == "openblas"]
    return {"numpy_simd": targets[0] if targets else "unknown", "blas_kernel": str(blas[0]) if blas else "none"}


def machine_info() -> dict:
    """The machine and the versions of the libraries that set the timings (and the last bits:
    `numeric_kind`)."""
    versions = {}
    for package in ("btmg-oc", "drake", "optuna", "scikit-learn", "casadi", "numpy", "torch"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    try:
        memory_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        memory_gib = float("nan")
    cores = os.cpu_count()
    info = {
        "cpu": cpu,
        "cores": cores,
        "memory_gib": round(memory_gib, 1),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "versions": versions,
        **numeric_kind(),
        "written": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    info["summary"] = f"{cpu}, {cores} cores, {info['memory_gib']} GiB, {info['platform']}, Python {info['python']}"
    return info


def write_episode_tables(episodes: pd.DataFrame, out: Path) -> None:
    """`episodes.parquet` and `episodes.csv` in `out`, each written whole or not at all."""
    with atomic_open(out / "episodes.parquet", "wb") as f:
        episodes.to_parquet(f, index=False)
    with atomic_open(out / "episodes.csv", "w") as f:
        episodes.to_csv(f, index=False)


def write_report(out: str | Path, record_machine: bool = True) -> pd.DataFrame:
    """Write the tables, plots and timings of the study in `out` from its episode records (the
    Learned-curve report: `protocol.write_study_report`); return the episodes.
    `record_machine`: write this machine into `machine.json` (the one that ran the study);
    False (a report rewritten elsewhere) keeps the `machine.json` there, if any."""
    out = Path(out)
    episodes = load_episodes(out)
    if episodes.empty:
        return episodes
    write_episode_tables(episodes, out)
    atomic_write_text(out / "table1.md", table_markdown(episodes))
    atomic_write_text(out / "table1.tex", table_latex(episodes))
    atomic_write_text(out / "comparison.md", comparison_markdown(episodes))
    atomic_write_text(out / "differences.md", differences_markdown(episodes))
    for task in sorted(episodes["task"].unique()):
        plot_boxes(episodes, task, out / f"{task}_boxplots")
    if record_machine or not (out / "machine.json").is_file():
        machine = machine_info()
        atomic_write_text(out / "machine.json", json.dumps(machine, indent=2) + "\n")
    else:
        machine = json.loads((out / "machine.json").read_text())
    timing = timing_table(out, episodes)
    with atomic_open(out / "timing.csv", "w") as f:
        timing.to_csv(f, index=False)
    atomic_write_text(out / "timing.md", timing_markdown(timing, machine))
    return episodes
