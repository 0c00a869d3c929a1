"""Does a task separate the methods? `python -m benchmarks.discrimination TASK [--dataset FILE]`.

A task on which one θ solves every variation cannot show what PerF adds over Nearest
Neighbor or one fixed policy. This benchmark measures, per task:

- the feasible fraction of uniformly random θ at a low, a middle and a high variation (the
  first variation coordinate at 10 %, 50 % and 90 % of its range, the others at the middle:
  for the obstacle task, a low, a middle and a tall obstacle);
- from a campaign (`--dataset`, the best feasible θ* of each training variation, dataset T):
  the share of θ* coordinates on a bound (within 1 % of the range), and the median margin of
  θ* (the task's `min_clearance_m` metric where it has one, else minus its constraint value);
- whether θ* of the lowest training variation (smallest first coordinate) fails on the
  highest one, and whether the midpoint of their two θ* fails on the highest one;
- Single Policy's success on `--test` unseen variations (the study's draw, seed 0).

Targets for the obstacle task (what the paper's task shows): random-θ feasible 1-25 %
(median of the three), under 20 % of θ* coordinates on a bound, median θ* clearance
40-80 mm, both "fails" true.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.harness import emit
from btmg_oc.learn import Dataset
from btmg_oc.perf.baselines import SinglePolicy
from btmg_oc.study.protocol import draw_test_variations
from btmg_oc.tasks import get_task

LEVELS = (("low", 0.1), ("middle", 0.5), ("high", 0.9))
BOUND_TOLERANCE = 0.01  # share of a parameter's range counted as "on the bound"


def _evaluate(args: tuple[str, np.ndarray, np.ndarray]) -> list[tuple[bool, dict[str, float], float]]:
    name, v, thetas = args
    task = get_task(name)
    out = []
    for th in np.atleast_2d(thetas):
        r = task.evaluate(th, v, seed=0)
        out.append((r.feasible, r.metrics, task.constraint(r)))
    return out


def level_variations(task) -> list[tuple[str, np.ndarray]]:
    """The low, middle and high variations: the first coordinate at 10/50/90 % of its range."""
    space = task.variation_space
    out = []
    for label, q in LEVELS:
        v = 0.5 * (space.lower + space.upper)
        v[0] = space.lower[0] + q * (space.upper[0] - space.lower[0])
        out.append((label, v))
    return out


def margin_of(metrics: dict[str, float], constraint: float) -> float:
    return float(metrics["min_clearance_m"]) if "min_clearance_m" in metrics else -float(constraint)


def measure(name: str, dataset: Dataset | None, n_samples: int, n_test: int, workers: int) -> dict:
    task = get_task(name)
    jobs: list[tuple[str, str, np.ndarray, np.ndarray]] = []  # (key, task, v, thetas)
    for i, (label, v) in enumerate(level_variations(task)):
        thetas = task.sample_parameters(n_samples, "uniform", seed=100 + i)
        jobs += [(f"random:{label}", name, v, chunk) for chunk in np.array_split(thetas, 4)]
    summary: dict = {"task": name, "levels": {label: v.tolist() for label, v in level_variations(task)}}
    if dataset is not None:
        Vt, theta_star, _ = dataset.T
        lo, hi = task.parameter_space.lower, task.parameter_space.upper
        on_bound = (np.abs(theta_star - lo) <= BOUND_TOLERANCE * (hi - lo)) | (
            np.abs(theta_star - hi) <= BOUND_TOLERANCE * (hi - lo)
        )
        summary["on_bound_share"] = float(on_bound.mean())
        summary["on_bound_per_parameter"] = dict(
            zip(task.parameter_space.names, on_bound.mean(axis=0).round(3).tolist())
        )
        for j, v in enumerate(Vt):
            jobs.append((f"best:{j}", name, v, theta_star[j]))
        low, high = int(np.argmin(Vt[:, 0])), int(np.argmax(Vt[:, 0]))
        summary["low_variation"], summary["high_variation"] = Vt[low].tolist(), Vt[high].tolist()
        jobs.append(("low_on_high", name, Vt[high], theta_star[low]))
        jobs.append(("midpoint_on_high", name, Vt[high], 0.5 * (theta_star[low] + theta_star[high])))
        single = SinglePolicy().fit(dataset)
        for j, v in enumerate(draw_test_variations(task, n_test, 0, Vt)):
            jobs.append((f"single:{j}", name, v, single.query(v).theta))
    results: dict[str, list] = {}
    total = sum(len(np.atleast_2d(j[3])) for j in jobs)
    with (
        ProcessPoolExecutor(max_workers=workers) as pool,
        tqdm(total=total, desc=f"{name} episodes", unit="ep", dynamic_ncols=True) as bar,
    ):
        for (key, *_), out in zip(jobs, pool.map(_evaluate, [j[1:] for j in jobs])):
            results.setdefault(key, []).extend(out)
            bar.update(len(out))
    summary["random_feasible"] = {
        label: float(np.mean([f for f, _, _ in results[f"random:{label}"]])) for label, _ in LEVELS
    }
    summary["random_feasible_median"] = float(np.median(list(summary["random_feasible"].values())))
    if dataset is not None:
        best = [results[f"best:{j}"][0] for j in range(len(dataset.T[0]))]
        summary["best_feasible_share"] = float(np.mean([f for f, _, _ in best]))
        summary["best_margin_median"] = float(np.median([margin_of(m, c) for _, m, c in best]))
        summary["low_fails_on_high"] = not results["low_on_high"][0][0]
        summary["midpoint_fails_on_high"] = not results["midpoint_on_high"][0][0]
        summary["single_success"] = float(
            np.mean([f for f, _, _ in (results[f"single:{j}"][0] for j in range(n_test))])
        )
    return summary


def report(s: dict) -> str:
    rows = [
        ("random-θ feasible, " + label + f" (v = {np.round(s['levels'][label], 3).tolist()})", f"{100 * x:.1f} %")
        for label, x in s["random_feasible"].items()
    ]
    rows.append(("random-θ feasible, median of the three", f"{100 * s['random_feasible_median']:.1f} %"))
    if "on_bound_share" in s:
        rows += [
            (
                "θ* coordinates on a bound",
                f"{100 * s['on_bound_share']:.1f} % "
                f"({', '.join(f'{k} {100 * x:.0f} %' for k, x in s['on_bound_per_parameter'].items())})",
            ),
            ("θ* re-simulated feasible", f"{100 * s['best_feasible_share']:.0f} %"),
            ("median θ* margin (min clearance, m; else -constraint)", f"{s['best_margin_median']:.4f}"),
            (
                "θ* of the lowest training v fails on the highest "
                f"({np.round(s['low_variation'], 3).tolist()} → {np.round(s['high_variation'], 3).tolist()})",
                str(s["low_fails_on_high"]),
            ),
            ("midpoint of the two θ* fails on the highest", str(s["midpoint_fails_on_high"])),
            ("Single Policy success on unseen variations", f"{100 * s['single_success']:.0f} %"),
        ]
    lines = [f"### {s['task']}", "", "| figure | value |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.discrimination")
    parser.add_argument("task")
    parser.add_argument("--dataset", type=Path, help="a campaign (Parquet/CSV from `btmg-oc dataset`, or a journal)")
    parser.add_argument("--samples", type=int, default=200, help="random θ per level")
    parser.add_argument("--test", type=int, default=20, help="unseen variations for Single Policy")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    t0 = time.perf_counter()
    dataset = None
    if args.dataset is not None:
        dataset = (
            Dataset.from_storage(args.dataset, task=args.task)
            if args.dataset.suffix in (".journal", ".log", ".db")
            else Dataset.load(args.dataset)
        )
    summary = measure(args.task, dataset, args.samples, args.test, args.workers)
    command = (
        f"python -m benchmarks.discrimination {args.task}"
        + (f" --dataset {args.dataset}" if args.dataset else "")
        + f" --samples {args.samples} --test {args.test} --workers {args.workers}"
    )
    text = report(summary) + f"\n\nCommand: `{command}` ({time.perf_counter() - t0:.0f} s wall).\n"
    emit(text, args.out)


if __name__ == "__main__":
    main()
