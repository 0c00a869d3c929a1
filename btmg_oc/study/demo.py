"""The demo: the whole PerF pipeline at a small scale on one task.

Learn a few training variations by constrained BO (every trial kept), fit PerF and the
baselines on all evaluations, query unseen test variations, simulate every answer and
print the success and metric table; write a box plot and one Meshcat recording.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from btmg_oc.errors import BtmgError
from btmg_oc.learn import BOSettings, Dataset, run_campaign
from btmg_oc.perf.methods import fit_methods
from btmg_oc.tasks import get_task


@dataclass(frozen=True)
class DemoSettings:
    """task; n_train training variations x n_iterations BO trials; n_test unseen variations;
    seed; out: the run folder; workers: processes for the campaign."""

    task: str = "obstacle"
    n_train: int = 4
    n_iterations: int = 25
    n_test: int = 5
    seed: int = 0
    out: str = "out/demo"
    workers: int = 2
    methods: tuple[str, ...] = ("perf", "direct", "nn", "single")


def _test_variations(task, n: int, seed: int, train: np.ndarray) -> np.ndarray:
    """n LHS variations, none closer than 2 % of the box diagonal to a training variation."""
    span = task.variation_space.upper - task.variation_space.lower
    out, k = [], 0
    while len(out) < n:
        for v in task.sample_variations(n, "lhs", seed=seed + 1000 + k):
            if np.min(np.linalg.norm((train - v) / span, axis=1)) > 0.02 * np.sqrt(len(v)) and len(out) < n:
                out.append(v)
        k += 1
    return np.array(out)


def run_demo(settings: DemoSettings = DemoSettings(), progress: bool = True) -> pd.DataFrame:
    """Run the demo; returns the per-episode table (also written to `out`)."""
    task = get_task(settings.task)
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    V_train = task.sample_variations(settings.n_train, "lhs", seed=settings.seed)
    V_test = _test_variations(task, settings.n_test, settings.seed, V_train)
    storage = out / "campaign.journal"
    executor = "serial" if settings.workers == 1 else "local"
    campaign = run_campaign(settings.task, V_train, n_iterations=settings.n_iterations, storage=storage, executor=executor,
                            workers=settings.workers, seed=settings.seed, progress=progress,
                            settings=BOSettings(n_iterations=settings.n_iterations, n_startup=min(10, settings.n_iterations)))
    data = Dataset.from_storage(storage, task=settings.task)
    data.save(out / "dataset.parquet")
    t_learn = time.perf_counter() - t0
    methods = fit_methods(data, settings.methods)
    rows = []
    recording = out / "perf_first_test_variation.html"
    for i, v in enumerate(V_test):
        for name in settings.methods:
            q = methods.get(name).query(v)
            record = recording if (i == 0 and name == "perf") else None
            result = task.evaluate(q.theta, v, seed=settings.seed, record=record)
            row = {"test_index": i, "method": name, "feasible": result.feasible, "reward": result.reward, "query_ms": 1e3 * q.wall_time}
            row.update({f"v:{n}": x for n, x in zip(task.variation_space.names, v)})
            row.update({f"theta:{n}": x for n, x in zip(task.parameter_space.names, q.theta)})
            row.update(result.metrics)
            rows.append(row)
    table = pd.DataFrame(rows)
    table.to_csv(out / "episodes.csv", index=False)
    _plot(table, settings.methods, out / "rewards.png", task.name)
    summary = summarize(table, settings.methods, list(task.metric_names()) if hasattr(task, "metric_names") else [c for c in rows[0] if c not in ("test_index", "method", "feasible", "reward", "query_ms") and not c.startswith(("v:", "theta:"))])
    print(f"\n{task.name}: {settings.n_train} training variations x {settings.n_iterations} BO trials ({len(data.table)} evaluations, "
          f"{campaign.wall_time:.0f} s), {settings.n_test} unseen test variations, seed {settings.seed}")
    print(f"training: " + ", ".join(f"{n} {s:.2f} s" for n, s in methods.fit_times.items()))
    print(summary.to_string(float_format=lambda x: f"{x:.4g}"))
    print(f"\nwrote {out}/episodes.csv, {out}/rewards.png, {recording} ({time.perf_counter() - t0:.0f} s in all, learning {t_learn:.0f} s)")
    return table


def summarize(table: pd.DataFrame, methods, metrics) -> pd.DataFrame:
    """Success % and median [25th, 75th percentile] of the reward and metrics per method."""
    out = []
    for name in methods:
        sub = table[table["method"] == name]
        row = {"method": name, "success %": 100.0 * sub["feasible"].mean(), "n": len(sub)}
        for col in ["reward", *metrics, "query_ms"]:
            q = sub[col].quantile([0.25, 0.5, 0.75]).to_numpy()
            row[col] = f"{q[1]:.4g} [{q[0]:.4g}, {q[2]:.4g}]"
        out.append(row)
    return pd.DataFrame(out).set_index("method")


def _plot(table: pd.DataFrame, methods, path: Path, task: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    data = [table[table["method"] == m]["reward"].to_numpy() for m in methods]
    success = [100.0 * table[table["method"] == m]["feasible"].mean() for m in methods]
    ax.boxplot(data, tick_labels=[f"{m}\n{s:.0f} %" for m, s in zip(methods, success)])
    ax.set_ylabel("episode reward")
    ax.set_title(f"{task}: unseen test variations (success % under the names)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def demo_settings_from_env(**overrides) -> DemoSettings:
    workers = overrides.pop("workers", None) or min(2, os.cpu_count() or 1)
    try:
        return DemoSettings(workers=workers, **overrides)
    except TypeError as exc:
        raise BtmgError(f"demo settings: {exc}") from None
