"""The learning pipeline: sampler overhead per iteration, one variation at 120 iterations per
task (simulation included), campaign throughput on 1 and 2 workers, and BO against random
search with the same budget on obstacle variations."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import optuna
from optuna.distributions import FloatDistribution

from benchmarks.harness import Figure, samples_figure
from btmg_oc.learn import BOSettings, Dataset, learn_variation, open_storage, run_campaign
from btmg_oc.learn.bo import make_sampler
from btmg_oc.tasks import get_task


def _sampler_overhead(n_trials: int, settings: BOSettings) -> np.ndarray:
    """Seconds per ask+tell of the GP sampler on a cheap 6-D objective, per iteration."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize")
    dist = {f"x{i}": FloatDistribution(0.0, 1.0) for i in range(6)}
    rng = np.random.default_rng(0)
    times = []
    for k in range(n_trials):
        t0 = time.perf_counter()
        study.sampler = make_sampler(settings, k)
        trial = study.ask(dist)
        x = np.array(list(trial.params.values()))
        trial.set_constraint("feasibility", float(x[0] - 0.8))
        study.tell(trial, float(-np.sum((x - 0.4) ** 2) + 0.01 * rng.standard_normal()))
        times.append(time.perf_counter() - t0)
    return np.array(times)


def figures(quick: bool = False) -> list[Figure]:
    out = []
    n = 30 if quick else 120
    t = _sampler_overhead(n, BOSettings(n_iterations=n))
    for lo, hi in ((10, 30), (30, 60), (60, 120)):
        if hi <= n:
            seg = t[lo:hi] * 1e3
            out.append(samples_figure("learn", f"GP sampler ask+tell, trials {lo}-{hi}", seg, "ms"))
    for name in ("obstacle", "push"):
        task = get_task(name)
        t0 = time.perf_counter()
        res = learn_variation(task, task.nominal_variation, seed=0, settings=BOSettings(n_iterations=n))
        wall = time.perf_counter() - t0
        budget = {"obstacle": 77, "push": 123}[name]
        out.append(
            Figure(
                "learn",
                f"{name}: one variation, {n} iterations",
                wall,
                wall,
                wall,
                "s",
                1,
                f"budget {budget} s at 120; {res.n_feasible} feasible",
            )
        )
    with tempfile.TemporaryDirectory() as tmp:
        V = get_task("obstacle").sample_variations(4, "lhs", seed=0)
        iters = 8 if quick else 30
        rates = {}
        for workers in (1, 2):
            # Both as worker processes with one thread each (the campaign's local executor).
            storage = Path(tmp) / f"w{workers}.journal"
            res = run_campaign(
                "obstacle",
                V,
                storage=storage,
                executor="local",
                workers=workers,
                seed=0,
                progress=False,
                settings=BOSettings(n_iterations=iters),
            )
            rates[workers] = 4 * iters / res.wall_time
            out.append(
                Figure(
                    "learn",
                    f"campaign throughput, {workers} worker(s)",
                    rates[workers],
                    rates[workers],
                    rates[workers],
                    "trials/s",
                    1,
                    f"4 variations x {iters}",
                )
            )
        out.append(
            Figure(
                "learn",
                "throughput ratio 2 workers / 1",
                rates[2] / rates[1],
                rates[2] / rates[1],
                rates[2] / rates[1],
                "x",
                1,
                "budget >= 1.8x",
            )
        )
    if not quick:
        task = get_task("obstacle")
        V = task.sample_variations(5, "lhs", seed=11)
        best = {"gp": [], "random": []}
        for sampler in best:
            for i, v in enumerate(V):
                storage = open_storage(Path(tempfile.mkdtemp()) / "bo.journal")
                learn_variation(
                    task, v, seed=i, storage=storage, settings=BOSettings(n_iterations=120, sampler=sampler)
                )
                table = Dataset.from_storage(storage).table
                r = np.where(table["feasible"], table["reward"], -np.inf)
                best[sampler].append([np.max(r[:k]) for k in (30, 60, 120)])
        for sampler, rows in best.items():
            rows = np.array(rows)
            for j, k in enumerate((30, 60, 120)):
                col = rows[:, j]
                finite = col[np.isfinite(col)]
                med = float(np.median(finite)) if finite.size else float("nan")
                out.append(
                    Figure(
                        "learn",
                        f"best feasible reward after {k} trials, {sampler}",
                        med,
                        float(np.percentile(finite, 25)) if finite.size else med,
                        float(np.percentile(finite, 75)) if finite.size else med,
                        "reward",
                        len(col),
                        f"{finite.size}/5 variations with a feasible trial",
                    )
                )
    return out
