"""Does robustness learned over K rollouts carry to "reality"? `python -m benchmarks.rollouts TASK`.

    python -m benchmarks.rollouts push [--variations 4] [--iterations 40] [--startup 10]
        [--k 1 7] [--workers 1] [--seed 3] [--eval-seed 7919] [--eval-rollouts 7]
        [--storage-dir out/rollouts] [--out FILE.md]

For `--variations` LHS variations (`task.sample_variations(n, "lhs", seed)`) and each K of
`--k`: constrained BO per variation (`run_campaign`, GP sampler, `BOSettings(rollouts=K)`),
`--iterations` trials of which `--startup` random, in a journal per K under `--storage-dir`
(rerunning the same command resumes it; finished trials are kept). The best feasible θ* of
each variation (dataset T, `Dataset.from_storage(...).T`, only the first `--iterations`
trials) is then evaluated with one fixed evaluation seed, distinct from every training
episode seed:

- (a) nominal, K = 1;
- (b) shift "reality", K = 1;
- (c) shift "reality", `--eval-rollouts` rollouts (rollout 0 is (b), rollouts 1.. start from
  the task's randomised start, [episode] of its config.toml): a success needs every rollout
  feasible;
- (d) nominal, `--eval-rollouts` rollouts (the training distribution of K = 7, for reading (c)).

The same evaluation seed for every K means the same start draws and sensing noise in (c) and
(d) for every θ*: the comparison between the K is paired. Training wall time is the BO time of
this run (0 when the journal was already complete) and the evaluation time stored with the
trials (the sum of their `wall_time_s`, which survives a resume).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.harness import emit
from btmg_oc.learn import Dataset
from btmg_oc.learn.bo import BOSettings
from btmg_oc.learn.campaign import run_campaign
from btmg_oc.learn.workers import one_thread_per_worker
from btmg_oc.seeds import derived_seed
from btmg_oc.tasks import get_task

SETTINGS = ("nominal", "reality", "reality xR", "nominal xR")  # (a), (b), (c), (d)


def training_episode_seeds(seed: int, n_variations: int, n_iterations: int) -> set[int]:
    """The episode seeds `run_campaign(seed=seed)` gives its trials (bo.learn_variation)."""
    out = set()
    for i in range(n_variations):
        s = derived_seed(seed, i, 3)
        out.update(derived_seed(s, k, 2) % (2**31) for k in range(n_iterations))
    return out


def _summary(result) -> dict:
    """Feasibility, reward and errors of a result, with its rollouts' when K > 1."""
    rolls = result.rollouts or (result,)
    return {
        "feasible": bool(result.feasible),
        "reward": float(result.reward),
        "position_error_m": float(result.metrics["position_error_m"]),
        "orientation_error_deg": float(result.metrics["orientation_error_deg"]),
        "rollout_feasible": [bool(r.feasible) for r in rolls],
        "rollout_position_error_m": [float(r.metrics["position_error_m"]) for r in rolls],
        "rollout_orientation_error_deg": [float(r.metrics["orientation_error_deg"]) for r in rolls],
        "rollout_reward": [float(r.reward) for r in rolls],
    }


def _evaluate_job(args: tuple[str, int, int, np.ndarray, np.ndarray, int, int]) -> tuple[int, int, dict]:
    name, k, index, theta, v, seed, n_rollouts = args
    task = get_task(name)
    a = task.evaluate(theta, v, seed=seed)
    b = task.evaluate(theta, v, seed=seed, shift="reality")
    c = task.evaluate(theta, v, seed=seed, shift="reality", rollouts=n_rollouts)
    d = task.evaluate(theta, v, seed=seed, rollouts=n_rollouts)
    # Rollout 0 of K rollouts is the K = 1 episode of the same seed (Task.evaluate's contract).
    first = c.rollouts[0] if c.rollouts else c
    consistent = first.reward == b.reward and first.metrics == b.metrics and first.feasible == b.feasible
    out = {s: _summary(r) for s, r in zip(SETTINGS, (a, b, c, d))}
    out["rollout0_matches_k1"] = bool(consistent)
    return k, index, out


def train(name: str, variations: np.ndarray, k: int, args, storage: Path) -> tuple[Dataset, float]:
    settings = BOSettings(n_iterations=args.iterations, n_startup=args.startup, sampler="gp", rollouts=k)
    t0 = time.perf_counter()
    run_campaign(
        name,
        variations,
        storage=storage,
        executor="local",
        workers=args.workers,
        seed=args.seed,
        settings=settings,
        progress=True,
    )
    wall = time.perf_counter() - t0
    ds = Dataset.from_storage(storage, task=name)
    # A journal run further before (more iterations) keeps its extra trials: use the first ones.
    ds = ds.subset(lambda t: t["trial_index"] < args.iterations)
    return ds, wall


def run(args) -> dict:
    task = get_task(args.task)
    variations = task.sample_variations(args.variations, "lhs", seed=args.seed)
    train_seeds = training_episode_seeds(args.seed, args.variations, args.iterations)
    if args.eval_seed in train_seeds:
        raise SystemExit(f"--eval-seed {args.eval_seed} is a training episode seed; choose another")
    storage_dir = Path(args.storage_dir) if args.storage_dir else Path(tempfile.mkdtemp(prefix="rollouts-"))
    storage_dir.mkdir(parents=True, exist_ok=True)
    per_k: dict[int, dict] = {}
    jobs = []
    for k in args.k:
        storage = storage_dir / f"{args.task}-n{args.variations}-seed{args.seed}-st{args.startup}-k{k}.journal"
        print(f"[K = {k}: BO, {args.variations} variations x {args.iterations} trials, storage {storage}]", flush=True)
        ds, wall = train(args.task, variations, k, args, storage)
        V, theta_star, found = ds.T
        if V.shape[0] != len(variations) or not np.allclose(V, variations):
            raise SystemExit(f"{storage}: its variations differ from this command's; use another --storage-dir")
        counts = ds.table.groupby("variation_index").agg(trials=("reward", "size"), feasible=("feasible", "sum"))
        best_reward = [
            float(ds.table[(ds.table.variation_index == i) & (ds.table.feasible == f)]["reward"].max())
            for i, f in enumerate(found)
        ]
        per_k[k] = {
            "storage": str(storage),
            "bo_wall_s": wall,
            "trial_time_s": float(ds.table["wall_time_s"].sum()),
            "theta_star": theta_star,
            "found": found,
            "trials": counts["trials"].tolist(),
            "feasible_trials": counts["feasible"].tolist(),
            "best_training_reward": best_reward,
            "eval": {},
        }
        jobs += [
            (args.task, k, i, theta_star[i], variations[i], args.eval_seed, args.eval_rollouts)
            for i in range(len(variations))
        ]
    t0 = time.perf_counter()
    n_episodes = len(jobs) * (2 + 2 * args.eval_rollouts)
    with tqdm(total=len(jobs), desc=f"evaluate θ* ({n_episodes} episodes)", unit="θ*") as bar:
        if args.workers > 1:
            with ProcessPoolExecutor(
                max_workers=args.workers, mp_context=get_context("spawn"), initializer=one_thread_per_worker
            ) as pool:
                for k, i, out in pool.map(_evaluate_job, jobs):
                    per_k[k]["eval"][i] = out
                    bar.update()
        else:
            for job in jobs:
                k, i, out = _evaluate_job(job)
                per_k[k]["eval"][i] = out
                bar.update()
    return {
        "variations": variations,
        "per_k": per_k,
        "eval_wall_s": time.perf_counter() - t0,
        "storage_dir": str(storage_dir),
        "theta_names": task.parameter_space.names,
        "variation_names": task.variation_space.names,
    }


def _pct(x) -> str:
    x = list(x)
    return f"{100 * np.mean(x):.0f}% ({int(np.sum(x))}/{len(x)})"


def _fmt_s(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def report(res: dict, args, command: str, total_wall: float) -> str:
    R = args.eval_rollouts
    per_k = res["per_k"]
    n = len(res["variations"])
    lines = [
        f'# Rollouts in training: does K carry to "reality"? ({args.task})',
        "",
        f"Command: `{command}` ({_fmt_s(total_wall)} wall in all: BO and evaluation).",
        "",
        f"{n} LHS variations (seed {args.seed}), constrained BO (GP sampler, {args.iterations} trials per variation, "
        f"{args.startup} random first) per K; θ* = the best feasible trial of each variation (dataset T). "
        f"Evaluation seed {args.eval_seed} for every θ* (not a training episode seed): (a) nominal K = 1, "
        f"(b) reality K = 1, (c) reality with {R} rollouts (randomised starts, success = all {R} feasible), "
        f"(d) nominal with {R} rollouts (the training distribution of K > 1; same start draws as (c)).",
        "",
        "| K (training) | θ* feasible in training | success (a) nominal | success (b) reality | "
        f"success (c) reality ×{R} | "
        f"rollouts feasible (c) | success (d) nominal ×{R} | rollouts feasible (d) | "
        f"median pos. err. (a) / (b) / (c) / (c) worst, mm | median ori. err. (a) / (b) / (c), deg | "
        f"training wall: BO this run / trial episodes |",
        "|---:|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k, d in per_k.items():
        ev = [d["eval"][i] for i in range(n)]

        def col(setting, key, ev=ev):
            return [e[setting][key] for e in ev]

        rf_c = [f for e in ev for f in e["reality xR"]["rollout_feasible"]]
        rf_d = [f for e in ev for f in e["nominal xR"]["rollout_feasible"]]
        pos_c = [p for e in ev for p in e["reality xR"]["rollout_position_error_m"]]
        ori_c = [p for e in ev for p in e["reality xR"]["rollout_orientation_error_deg"]]
        worst_c = [max(e["reality xR"]["rollout_position_error_m"]) for e in ev]
        pos = "{:.1f} / {:.1f} / {:.1f} / {:.1f}".format(
            1e3 * np.median(col("nominal", "position_error_m")),
            1e3 * np.median(col("reality", "position_error_m")),
            1e3 * np.median(pos_c),
            1e3 * np.median(worst_c),
        )
        ori = "{:.1f} / {:.1f} / {:.1f}".format(
            np.median(col("nominal", "orientation_error_deg")),
            np.median(col("reality", "orientation_error_deg")),
            np.median(ori_c),
        )
        lines.append(
            f"| {k} | {int(np.sum(d['found']))}/{n} | {_pct(col('nominal', 'feasible'))} | "
            f"{_pct(col('reality', 'feasible'))} | "
            f"{_pct(col('reality xR', 'feasible'))} | {_pct(rf_c)} | "
            f"{_pct(col('nominal xR', 'feasible'))} | {_pct(rf_d)} | "
            f"{pos} | {ori} | {_fmt_s(d['bo_wall_s'])} / {_fmt_s(d['trial_time_s'])} |"
        )
    lines += [
        "",
        f'Position errors of (c) are the median over all {n} × {R} rollouts; "worst" is the median over the variations '
        'of each θ*\'s worst rollout. Feasible: within 11 mm and 30° of the goal, 15 mm under "reality" '
        "(its `extra_position_tolerance`), and the tree succeeded.",
        "",
        "Per variation (position errors in mm; (c) and (d): mean reward, feasible rollouts, worst position error):",
        "",
        "| # | "
        + " | ".join(res["variation_names"])
        + " | K | θ* ("
        + ", ".join(res["theta_names"])
        + ") mm | feasible trials | "
        "(a) pos. err. | (b) pos. err. | (c) reward | (c) feasible | (c) worst | "
        "(d) reward | (d) feasible | (d) worst |",
        "|---" * (len(res["variation_names"]) + 12) + "|",
    ]
    mismatches = []
    for i, v in enumerate(res["variations"]):
        for k, d in per_k.items():
            e = d["eval"][i]
            c, dd = e["reality xR"], e["nominal xR"]
            if not e["rollout0_matches_k1"]:
                mismatches.append((k, i))
            th = ", ".join(f"{1e3 * x:.1f}" for x in d["theta_star"][i]) + ("" if d["found"][i] else " (none feasible)")
            lines.append(
                f"| {i} | "
                + " | ".join(f"{x:.3f}" for x in v)
                + f" | {k} | {th} | {d['feasible_trials'][i]}/{d['trials'][i]} | "
                f"{1e3 * e['nominal']['position_error_m']:.1f} | {1e3 * e['reality']['position_error_m']:.1f} | "
                f"{c['reward']:.2f} | {sum(c['rollout_feasible'])}/{R} | "
                f"{1e3 * max(c['rollout_position_error_m']):.1f} | "
                f"{dd['reward']:.2f} | {sum(dd['rollout_feasible'])}/{R} | "
                f"{1e3 * max(dd['rollout_position_error_m']):.1f} |"
            )
    lines += [
        "",
        f"Evaluation: {_fmt_s(res['eval_wall_s'])}. Journals: `{res['storage_dir']}`. "
        + (
            "Rollout 0 of every (c) equals its (b) (same seed), as `Task.evaluate` promises."
            if not mismatches
            else f"Rollout 0 of (c) DIFFERS from (b) for (K, variation) {mismatches}: a bug in the rollouts code."
        ),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.rollouts", description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--variations", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--startup", type=int, default=10)
    parser.add_argument(
        "--k", type=int, nargs="+", default=[1, 7], help="rollouts per trial in training, one campaign each"
    )
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--seed", type=int, default=3, help="variations' LHS seed and the campaigns' seed")
    parser.add_argument("--eval-seed", type=int, default=7919, help="episode seed of every evaluation")
    parser.add_argument("--eval-rollouts", type=int, default=7, help="rollouts of the evaluations (c) and (d)")
    parser.add_argument("--storage-dir", help="folder of the journals (resumable); default a new temporary folder")
    parser.add_argument("--out", type=Path, help="also write the report to this Markdown file")
    args = parser.parse_args(argv)
    if (
        args.variations < 1
        or args.iterations < 1
        or args.startup < 1
        or args.workers < 1
        or args.eval_rollouts < 1
        or min(args.k) < 1
    ):
        parser.error("--variations, --iterations, --startup, --workers, --eval-rollouts and every --k must be positive")
    args.k = list(dict.fromkeys(args.k))
    command = "python -m benchmarks.rollouts " + shlex.join(sys.argv[1:] if argv is None else argv)
    t0 = time.perf_counter()
    res = run(args)
    text = report(res, args, command, time.perf_counter() - t0)
    emit(text, args.out)


if __name__ == "__main__":
    main()
