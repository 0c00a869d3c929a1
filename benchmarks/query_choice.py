"""Which PerF query settings answer best? `python -m benchmarks.query_choice DATASET.parquet
[--folds 5] [--simulate] [--workers 1] [--out FILE.md]`.

Leave-k-variations-out over the training variations of a campaign (k = n_variations /
folds; the i-th variation, in the order of `variation_index`, is held out in fold i mod
folds): PerF (default models) is fitted once per fold on the other variations, and each
held-out variation is queried with every setting of a grid that shares that fit
(`PerF.fit_like`): the penalty mu ("range", "std" and multiples of it), the guard against
over-optimistic answers (off; the reward cap at the largest training reward; the cap plus a
lower confidence bound in the final choice, kappa_select = 1) and the mode (paper, smooth).

Per setting: the share of answers predicted feasible, the median predicted reward (the GP's
mean at θ̂, reward units) and the median query time (ms, this machine); with `--simulate`,
θ̂ is run on the held-out variation (`get_task(dataset.task).evaluate(θ̂, v, seed=0)`) for
the true success rate (feasible share) and the median and mean true reward. Two reference
rows: Nearest Neighbor (the θ* of the nearest training variation) and the held-out
variation's own θ* from the campaign (what BO found there: an upper reference). Above the
table: the held-out GP R² (all held-out points, and the feasible ones) and the SVM's
balanced accuracy, pooled over the folds (the models are the same for every setting).
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from sklearn.metrics import balanced_accuracy_score, r2_score
from tqdm import tqdm

from btmg_oc.errors import BtmgError
from btmg_oc.learn import Dataset
from btmg_oc.perf import NearestNeighbor, PerF, RewardGP

MUS = ("range", "std", "0.5*std", "2*std")
GUARDS = {
    "off": {"reward_cap": None},
    "cap": {"reward_cap": "observed"},
    "cap+LCB": {"reward_cap": "observed", "kappa_select": 1.0},
}
MODES = ("paper", "smooth")
THRESHOLDS = (0.0,)  # SVM margin thresholds (`PerF(margin_threshold=...)`)
REFERENCES = ("nn (nearest training θ*)", "own θ* (held-out campaign)")


def settings_grid(
    mus=MUS, guards=GUARDS, modes=MODES, thresholds=THRESHOLDS, kappas=(0.0,), refines=(None,)
) -> dict[str, dict]:
    """label -> PerF query settings, for every (mode, mu, guard, margin threshold, kappa: the
    weight of the GP's standard deviation in the optimised surrogate, and with kappa > 0 each
    `kappa_refine` of `refines`)."""
    grid = {}
    for mode in modes:
        for mu in mus:
            for g, params in guards.items():
                for m in thresholds:
                    for k in kappas:
                        for r in refines if k > 0 else (None,):
                            label = (
                                f"{mode}, mu={mu}, guard={g}"
                                + (f", margin>{m:g}" if len(thresholds) > 1 or m else "")
                                + (f", kappa={k:g}" if len(kappas) > 1 or k else "")
                                + (f", kappa_refine={r}" if k > 0 and (len(refines) > 1 or r is not None) else "")
                            )
                            grid[label] = {
                                "mode": mode,
                                "mu": mu,
                                "margin_threshold": float(m),
                                "kappa": float(k),
                                "kappa_refine": r,
                                **params,
                            }
    return grid


def fold_of_variation(dataset: Dataset, folds: int) -> dict[int, int]:
    """variation_index -> fold (the i-th variation in index order in fold i mod folds)."""
    ids = np.sort(dataset.table["variation_index"].unique())
    if not 2 <= folds <= len(ids):
        raise BtmgError(f"folds: expected an integer in [2, {len(ids)}] (the number of variations), got {folds}")
    return {int(v): i % folds for i, v in enumerate(ids)}


def cross_query(
    dataset: Dataset,
    folds: int = 5,
    settings: dict[str, dict] | None = None,
    progress: bool = True,
    reward_model: RewardGP | None = None,
) -> tuple[list[dict], dict[str, float]]:
    """Rows (one per setting and held-out variation: setting, fold, variation, v, theta,
    predicted_reward, predicted_feasible, query_ms) and the pooled held-out model scores
    (r2, r2_feasible, balanced_accuracy)."""
    settings = settings_grid() if settings is None else settings
    fold = fold_of_variation(dataset, folds)
    table = dataset.table
    point_fold = table["variation_index"].map(fold).to_numpy()
    V, Th, r = dataset.K
    f = dataset.feasible
    pred_r, pred_f = np.empty(len(r)), np.empty(len(r), dtype=bool)
    _, own_theta, _ = dataset.T  # per variation in index order, as `fold` counts them
    own = dict(zip(sorted(fold), own_theta))
    rows = []
    bar = tqdm(total=len(fold) * (len(settings) + len(REFERENCES)), desc="queries", unit="query", disable=not progress)
    for k in range(folds):
        hold = point_fold == k
        train = dataset.subset(~hold)
        base = PerF(reward_model=reward_model).fit(train)
        pred_r[hold] = base.predict_reward(Th[hold], V[hold])
        pred_f[hold] = base.predict_feasible(Th[hold], V[hold])
        models = {label: PerF(reward_model=reward_model, **params).fit_like(base) for label, params in settings.items()}
        nn = NearestNeighbor().fit(train)
        for j in sorted(i for i, fk in fold.items() if fk == k):
            v = V[np.flatnonzero(table["variation_index"].to_numpy() == j)[0]]
            answers = {}
            for label, model in models.items():
                q = model.query(v)
                answers[label] = (q.theta, q.wall_time)
            t0 = time.perf_counter()
            answers[REFERENCES[0]] = (nn.query(v).theta, time.perf_counter() - t0)
            answers[REFERENCES[1]] = (own[j], 0.0)
            for label, (theta, wall) in answers.items():
                rows.append(
                    {
                        "setting": label,
                        "fold": k,
                        "variation": j,
                        "v": v,
                        "theta": np.asarray(theta, dtype=float),
                        "predicted_reward": float(base.predict_reward(theta, v)[0]),
                        "predicted_feasible": bool(base.predict_feasible(theta, v)[0]),
                        "query_ms": 1e3 * wall,
                    }
                )
                bar.update(1)
    bar.close()
    scores = {
        "r2": float(r2_score(r, pred_r)),
        "r2_feasible": float(r2_score(r[f], pred_r[f])) if f.sum() > 1 else float("nan"),
        "balanced_accuracy": float(balanced_accuracy_score(f, pred_f)),
    }
    return rows, scores


_TASK = None


def _init_worker(task_name: str) -> None:
    global _TASK
    from btmg_oc.tasks import get_task  # Drake only where simulations run

    _TASK = get_task(task_name)


def _simulate(args: tuple[np.ndarray, np.ndarray, str | None]) -> tuple[float, bool]:
    """(true reward, feasible) of θ on v (seed 0; `shift`: None nominal, or the task's shift
    such as "reality"); NaN, False where the task rejects θ or v."""
    theta, v, shift = args
    try:
        result = _TASK.evaluate(theta, v, seed=0, shift=shift) if shift else _TASK.evaluate(theta, v, seed=0)
    except BtmgError:  # e.g. θ outside the task's current bounds
        return float("nan"), False
    return float(result.reward), bool(result.feasible)


def simulate(
    rows: list[dict], task_name: str, workers: int = 1, progress: bool = True, shift: str | None = None
) -> None:
    """Add `true_reward` and `true_feasible` to each row (with `shift`: `shifted_reward` and
    `shifted_feasible`, from the shifted simulation); each distinct (θ, v) runs once."""
    keys = {}
    for row in rows:
        keys.setdefault((row["theta"].tobytes(), row["v"].tobytes()), (row["theta"], row["v"], shift))
    jobs = list(keys.values())
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(task_name,)) as pool:
            results = list(
                tqdm(
                    pool.map(_simulate, jobs, chunksize=4),
                    total=len(jobs),
                    desc="episodes",
                    unit="episode",
                    disable=not progress,
                )
            )
    else:
        _init_worker(task_name)
        results = [_simulate(job) for job in tqdm(jobs, desc="episodes", unit="episode", disable=not progress)]
    outcome = dict(zip(keys, results))
    prefix = "shifted" if shift else "true"
    for row in rows:
        row[f"{prefix}_reward"], row[f"{prefix}_feasible"] = outcome[(row["theta"].tobytes(), row["v"].tobytes())]


def summarise(rows: list[dict]) -> list[dict]:
    """Per setting (in first-seen order): answers, predicted feasible share, median predicted
    reward, median query ms, and where simulated: episodes run, success rate, median and mean
    true reward (over the episodes that ran)."""
    out = []
    for label in dict.fromkeys(r["setting"] for r in rows):
        mine = [r for r in rows if r["setting"] == label]
        s = {
            "setting": label,
            "answers": len(mine),
            "predicted_feasible": float(np.mean([r["predicted_feasible"] for r in mine])),
            "median_predicted_reward": float(np.median([r["predicted_reward"] for r in mine])),
            "median_query_ms": float(np.median([r["query_ms"] for r in mine])),
        }
        if "true_reward" in mine[0]:
            ran = [r for r in mine if np.isfinite(r["true_reward"])]
            s.update(
                {
                    "episodes": len(ran),
                    "success": float(np.mean([r["true_feasible"] for r in ran])) if ran else float("nan"),
                    "median_true_reward": float(np.median([r["true_reward"] for r in ran])) if ran else float("nan"),
                    "mean_true_reward": float(np.mean([r["true_reward"] for r in ran])) if ran else float("nan"),
                }
            )
        if "shifted_reward" in mine[0]:
            ran = [r for r in mine if np.isfinite(r["shifted_reward"])]
            s.update(
                {
                    "shifted_success": float(np.mean([r["shifted_feasible"] for r in ran])) if ran else float("nan"),
                    "median_shifted_reward": float(np.median([r["shifted_reward"] for r in ran]))
                    if ran
                    else float("nan"),
                }
            )
        out.append(s)
    return out


def markdown(summary: list[dict], header: str) -> str:
    simulated = "success" in summary[0]
    cols = ["setting", "answers", "pred. feasible", "median pred. reward", "median query ms"]
    shifted = "shifted_success" in summary[0]
    if simulated:
        cols += ["episodes", "true success", "median true reward", "mean true reward"]
    if shifted:
        cols += ["shifted success", "median shifted reward"]
    lines = [header, "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for s in summary:
        cells = [
            s["setting"],
            str(s["answers"]),
            f"{s['predicted_feasible']:.2f}",
            f"{s['median_predicted_reward']:.0f}",
            f"{s['median_query_ms']:.1f}",
        ]
        if simulated:
            cells += [
                str(s["episodes"]),
                f"{s['success']:.2f}",
                f"{s['median_true_reward']:.0f}",
                f"{s['mean_true_reward']:.0f}",
            ]
        if shifted:
            cells += [f"{s['shifted_success']:.2f}", f"{s['median_shifted_reward']:.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _refine(text: str) -> int | None:
    """A --kappa-refines value: 'none' or a positive integer."""
    if text.strip().lower() == "none":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected 'none' or a positive integer, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.query_choice", description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, help="a campaign dataset (.parquet, as `btmg-oc dataset` writes)")
    parser.add_argument("--folds", type=int, default=5, help="folds of held-out variations (k = n_variations / folds)")
    parser.add_argument("--simulate", action="store_true", help="run each answer on its held-out variation (seed 0)")
    parser.add_argument("--workers", type=int, default=1, help="processes for the simulations")
    parser.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES, help="PerF modes of the grid")
    parser.add_argument("--mus", nargs="+", default=list(MUS), help="mu settings of the grid (PerF's forms)")
    parser.add_argument("--guards", nargs="+", default=list(GUARDS), choices=list(GUARDS), help="guards of the grid")
    parser.add_argument(
        "--thresholds", nargs="+", type=float, default=list(THRESHOLDS), help="SVM margin thresholds of the grid"
    )
    parser.add_argument(
        "--kappas", nargs="+", type=float, default=[0.0], help="weights of the GP's std in the surrogate (LCB)"
    )
    parser.add_argument(
        "--kappa-refines",
        nargs="+",
        type=_refine,
        default=[None],
        help="with kappa > 0: PerF's kappa_refine settings of the grid ('none': every start on the LCB, or k)",
    )
    parser.add_argument(
        "--shift", action="store_true", help="with --simulate: also run each answer in the shifted ('reality') setting"
    )
    parser.add_argument("--clip-quantile", type=float, help="the reward GP's clip_quantile (default: RewardGP's)")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error("--workers: expected an integer >= 1")
    data = Dataset.load(args.dataset)
    t0 = time.perf_counter()
    grid = settings_grid(
        tuple(args.mus),
        {g: GUARDS[g] for g in args.guards},
        tuple(args.modes),
        tuple(args.thresholds),
        tuple(args.kappas),
        tuple(args.kappa_refines),
    )
    gp = None if args.clip_quantile is None else RewardGP(clip_quantile=args.clip_quantile)
    rows, scores = cross_query(data, args.folds, grid, reward_model=gp)
    if args.simulate:
        simulate(rows, data.task, args.workers)
        if args.shift:
            simulate(rows, data.task, args.workers, shift="reality")
    n_var = data.table["variation_index"].nunique()
    r = data.reward
    header = (
        f"PerF query settings on {args.dataset.name} (task {data.task}, {len(r)} points, {n_var} variations), "
        f"leave-{n_var // args.folds}-variations-out x{args.folds} ({time.perf_counter() - t0:.0f} s). "
        f"Held-out GP R2 {scores['r2']:.3f} (feasible points {scores['r2_feasible']:.3f}), SVM balanced accuracy "
        f"{scores['balanced_accuracy']:.3f}. Training rewards: max {r.max():.0f}, std {r.std():.0f}, "
        f"range {np.ptp(r):.0f}."
    )
    command = "python -m benchmarks.query_choice " + " ".join(argv if argv is not None else sys.argv[1:])
    table = markdown(summarise(rows), header) + f"\n\nCommand: `{command}`.\n"
    print(table)
    if args.out:
        args.out.write_text(table)
    return table


if __name__ == "__main__":
    main()
