"""Is a task a real learning problem? `python -m benchmarks.solvability TASK [--workers K]`.

For `--variations` LHS variations (seed 1), `--samples` θ drawn uniformly from the parameter
space (seed 100 + i for variation i) are simulated; the table gives, per variation, the
fraction of feasible θ and whether this random search found a feasible θ at all.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.harness import emit
from btmg_oc.tasks import get_task


def _evaluate_chunk(args: tuple[str, np.ndarray, np.ndarray]) -> list[tuple[bool, float]]:
    name, v, thetas = args
    task = get_task(name)
    return [(r.feasible, r.reward) for r in (task.evaluate(th, v, seed=0) for th in thetas)]


def solvability(
    name: str, n_variations: int = 10, n_samples: int = 200, workers: int = 1
) -> tuple[np.ndarray, list[list[tuple[bool, float]]]]:
    task = get_task(name)
    variations = task.sample_variations(n_variations, "lhs", seed=1)
    jobs = []
    for i, v in enumerate(variations):
        thetas = task.sample_parameters(n_samples, "uniform", seed=100 + i)
        jobs += [(name, v, chunk) for chunk in np.array_split(thetas, 4)]
    results: list[list[tuple[bool, float]]] = [[] for _ in variations]
    with (
        ProcessPoolExecutor(max_workers=workers) as pool,
        tqdm(total=len(jobs) * (n_samples // 4), desc=f"{name} episodes", unit="ep") as bar,
    ):
        for j, out in enumerate(pool.map(_evaluate_chunk, jobs)):
            results[j // 4].extend(out)
            bar.update(len(out))
    return variations, results


def table(name: str, variations: np.ndarray, results) -> str:
    task = get_task(name)
    names = task.variation_space.names
    lines = [
        "| # | " + " | ".join(names) + " | feasible fraction | found a feasible θ | best reward |",
        "|---" * (len(names) + 4) + "|",
    ]
    found = 0
    for i, (v, res) in enumerate(zip(variations, results)):
        feas = np.array([f for f, _ in res])
        rewards = np.array([r for _, r in res])
        found += bool(feas.any())
        lines.append(
            f"| {i} | "
            + " | ".join(f"{x:.3f}" for x in v)
            + f" | {feas.mean():.1%} | {'yes' if feas.any() else 'no'} | {rewards.max():.1f} |"
        )
    fractions = [np.mean([f for f, _ in res]) for res in results]
    lines.append(
        f"\nFound a feasible θ on {found} of {len(variations)} variations; "
        f"feasible fraction median {np.median(fractions):.1%}, range {min(fractions):.1%}–{max(fractions):.1%}."
    )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.solvability")
    parser.add_argument("task")
    parser.add_argument("--variations", type=int, default=10)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    t0 = time.perf_counter()
    variations, results = solvability(args.task, args.variations, args.samples, args.workers)
    text = table(args.task, variations, results)
    text += (
        f"\n\nCommand: `python -m benchmarks.solvability {args.task} --variations {args.variations} "
        f"--samples {args.samples} --workers {args.workers}` ({time.perf_counter() - t0:.0f} s wall).\n"
    )
    emit(text, args.out)


if __name__ == "__main__":
    main()
