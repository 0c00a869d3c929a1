"""The demo, the README's main job: PerF and the baselines on the obstacle task.

By default it fits PerF (both modes), Direct, Nearest Neighbor and Single Policy on the
shipped full-scale campaign (`problems/obstacle/datasets/campaign_20x120_seed0.parquet`: 20
training variations x 120 BO trials, made by `btmg-oc learn obstacle --variations 20
--iterations 120 --seed 0`), queries unseen test variations, simulates every answer, prints
the success and metric table and writes the box plots and one Meshcat recording.
`from_scratch=True` first learns a few training variations by BO itself (small scale).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from btmg_oc.errors import BtmgError
from btmg_oc.files import atomic_write_text
from btmg_oc.learn import BOSettings, Dataset, run_campaign
from btmg_oc.perf.methods import fit_methods
from btmg_oc.resources import data_dir
from btmg_oc.study.protocol import draw_test_variations
from btmg_oc.study.records import episode_row
from btmg_oc.study.report import plot_boxes, table_markdown, write_episode_tables
from btmg_oc.tasks import get_task

SHIPPED = {"obstacle": "obstacle/datasets/campaign_20x120_seed0.parquet"}


def shipped_dataset_path(task: str) -> Path:
    """The shipped full-scale campaign of `task` (Parquet)."""
    if task not in SHIPPED:
        raise BtmgError(
            f"task: a full-scale dataset ships for {', '.join(SHIPPED)} only, not {task!r}; use --from-scratch"
        )
    return data_dir("problems") / SHIPPED[task]


@dataclass(frozen=True)
class DemoSettings:
    """task; from_scratch: learn n_train variations x n_iterations BO trials first (else use
    the shipped campaign); n_test unseen test variations (None: 20 on the shipped dataset, 5
    from scratch); seed; out: the run folder; workers: campaign processes; methods."""

    task: str = "obstacle"
    from_scratch: bool = False
    n_train: int = 4
    n_iterations: int = 25
    n_test: int | None = None
    seed: int = 0
    out: str = "out/demo"
    workers: int = 2
    methods: tuple[str, ...] = ("perf", "perf-smooth", "direct", "nn", "single")

    @property
    def test_count(self) -> int:
        return self.n_test if self.n_test is not None else (5 if self.from_scratch else 20)


def run_demo(settings: DemoSettings = DemoSettings(), progress: bool = True) -> pd.DataFrame:
    """Run the demo; returns the per-episode table (also written to `out`)."""
    task = get_task(settings.task)
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if settings.from_scratch:
        storage = out / "campaign.journal"
        V = task.sample_variations(settings.n_train, "lhs", seed=settings.seed)
        campaign = run_campaign(
            settings.task,
            V,
            storage=storage,
            executor="serial" if settings.workers == 1 else "local",
            workers=settings.workers,
            seed=settings.seed,
            progress=progress,
            settings=BOSettings(n_iterations=settings.n_iterations, n_startup=min(10, settings.n_iterations)),
        )
        data = Dataset.from_storage(storage, task=settings.task)
        data.save(out / "dataset.parquet")
        source = (
            f"learned here: {settings.n_train} training variations x {settings.n_iterations} BO trials "
            f"in {campaign.wall_time:.0f} s"
        )
    else:
        path = shipped_dataset_path(settings.task)
        data = Dataset.load(path)
        source = f"shipped dataset {path.name}"
    V_train = data.T[0]
    V_test = draw_test_variations(task, settings.test_count, settings.seed, V_train)
    print(
        f"{task.name}: {source}; {len(data.table)} evaluations of {len(V_train)} training variations; "
        f"{len(V_test)} unseen test variations, seed {settings.seed}"
    )
    methods = fit_methods(data, settings.methods)
    print("training: " + ", ".join(f"{n} {s:.2f} s" for n, s in methods.fit_times.items()))
    for note in methods.notes():
        print(f"  note: {note}")

    rows = []
    recording = out / "perf_first_test_variation.html"
    bar = tqdm(
        total=len(V_test) * len(settings.methods),
        desc="query + simulate",
        unit="episode",
        disable=not progress,
        dynamic_ncols=True,
    )
    for i, v in enumerate(V_test):
        for name in settings.methods:
            kwargs = {"seed": settings.seed + i} if name.startswith("perf") else {}
            q = methods.get(name).query(v, **kwargs)
            record = recording if (i == 0 and name == "perf") else None
            result = task.evaluate(q.theta, v, seed=settings.seed + i, record=record)
            rows.append(
                episode_row(
                    task,
                    0,
                    settings.seed,
                    name,
                    "nominal",
                    i,
                    v,
                    q.theta,
                    result,
                    q.wall_time,
                    (q.predicted_reward, q.predicted_feasible),
                )
            )
            bar.update(1)
    bar.close()
    episodes = pd.DataFrame(rows)
    write_episode_tables(episodes, out)
    table = table_markdown(episodes)
    atomic_write_text(out / "table.md", table)
    plots = plot_boxes(episodes, task.spec, out / f"{task.spec}_boxplots")  # the records name the spec
    atomic_write_text(out / "fit_times.json", json.dumps(methods.fit_times, indent=2) + "\n")
    queries = episodes.groupby("method", sort=False)["query_time_s"].median()
    print(table.split("\n", 4)[-1])
    print("median query time: " + ", ".join(f"{m} {1e3 * t:.1f} ms" for m, t in queries.items()))
    print(
        f"wrote {out}/episodes.csv, table.md, {', '.join(p.name for p in plots)}, {recording.name} "
        f"({time.perf_counter() - t0:.0f} s in all)"
    )
    return episodes


def demo_settings_from_env(**overrides) -> DemoSettings:
    workers = overrides.pop("workers", None) or min(2, os.cpu_count() or 1)
    try:
        return DemoSettings(workers=workers, **overrides)
    except TypeError as exc:
        raise BtmgError(f"demo settings: {exc}") from None
