"""Which PerF surrogate ranks θ best? `python -m benchmarks.surrogate_choice DATASET.parquet
[--folds 5] [--candidates NAME ...] [--simulate] [--external] [--workers 1] [--out FILE.md]`.

Grouped cross-validation by variation over a campaign's training variations (the i-th
variation, in the order of `variation_index`, is held out in fold i mod folds, as
`benchmarks.query_choice` does): each candidate (`CANDIDATES`: a PerF fit setting, or the
task-metrics GP where the task's reward is a function of its metrics) is fitted on the other
variations, and on the held-out ones measured by

- rank: the Spearman rank correlation of predicted against true reward over each held-out
  variation's feasible trials (variations with at least `MIN_FEASIBLE` of them), then the
  median over the variations (and the 25th and 75th percentiles);
- MAE/IQR: the mean absolute error of the predicted reward over the held-out feasible trials,
  divided by the interquartile range of those trials' rewards (pooled over the folds);
- median error/IQR: the median of (predicted - true) over the same trials, over the same
  range: below 0 where the GP's mean is pulled down below the feasible rewards;
- noise/IQR: the reward GP's fitted white-noise standard deviation (reward units, median over
  the folds) over the same interquartile range: how much of the feasible spread the GP calls
  noise (not given for a warped GP, whose noise is in the warped units);
- bal. acc.: the balanced accuracy of the predicted feasibility (the SVM's sign, pooled);
- with `--simulate`: the success of the query's answer (PerF's default query settings, or
  the candidate's own) on each held-out variation, run as one real episode there
  (`task.evaluate(θ̂, v, seed=0)`, through `benchmarks.query_choice.simulate`).

With `--external` each candidate is also fitted on the whole campaign and answers the test
variations of the committed study in `docs/results/<task>/rep*/episodes.jsonl` (nominal
setting), each answer simulated there: more held-out variations than the campaign has. They
are development data only while the next study's test variations are drawn apart from them.
Also given there: the share of answers on a bound of the θ box and the median of predicted
minus true reward (how far the answers lean on the surrogate's extrapolation).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import qmc, spearmanr
from sklearn.metrics import balanced_accuracy_score

from benchmarks.query_choice import fold_of_variation, simulate
from btmg_oc.errors import BtmgError
from btmg_oc.learn import Dataset
from btmg_oc.perf import PerF, RewardGP

ROOT = Path(__file__).resolve().parents[1]
MIN_FEASIBLE = 5  # feasible trials a held-out variation needs for its rank correlation


@dataclass(frozen=True)
class Candidate:
    """A surrogate to measure: PerF settings (`perf`, passed to `PerF(...)`), or with
    `metrics` the task-metrics GP (`MetricsSurrogate`), which needs the task's reward and
    feasibility as functions of its metrics (push: `reward_of`, `feasible_of`)."""

    perf: dict = field(default_factory=dict)
    metrics: bool = False
    note: str = ""


CANDIDATES: dict[str, Candidate] = {
    "baseline": Candidate({}, note="PerF's defaults: every trial, lowest 10 % winsorised"),
    "feasible-only": Candidate({"reward_targets": "feasible"}, note="reward GP on the feasible trials only"),
    "floor": Candidate({"reward_targets": "floor"}, note="infeasible rewards raised to the lowest feasible"),
    "floor, q=0": Candidate(
        {"reward_targets": "floor", "reward_model": RewardGP(clip_quantile=None)}, note="floor, no winsorising"
    ),
    "feasible-only, 600 fit pts": Candidate(
        {"reward_targets": "feasible", "reward_model": RewardGP(max_fit_points=600)},
        note="hyperparameters on 600 feasible points",
    ),
    "feasible-only, rbf": Candidate(
        {"reward_targets": "feasible", "reward_model": RewardGP(kernel="rbf")}, note="RBF kernel, feasible only"
    ),
    "rank warp": Candidate({"reward_warp": "rank"}, note="reward GP on the normal scores of the rewards' ranks"),
    "feasible-only, rank warp": Candidate(
        {"reward_targets": "feasible", "reward_warp": "rank"}, note="feasible trials only, normal scores of their ranks"
    ),
    "log-gap warp": Candidate({"reward_warp": "log-gap"}, note="reward GP on -log(max - r + 1 % of the range)"),
    "feasible-only, log-gap warp": Candidate(
        {"reward_targets": "feasible", "reward_warp": "log-gap"}, note="feasible trials only, log-gap warp"
    ),
    "rank warp, nearest 10": Candidate(
        {"reward_warp": "rank", "n_nearest": 10}, note="rank warp and 10 nearest θ* starts"
    ),
    "nearest 10": Candidate({"n_nearest": 10}, note="baseline, θ* of the 10 nearest training variations as starts"),
    "feasible-only, nearest 10": Candidate(
        {"reward_targets": "feasible", "n_nearest": 10}, note="feasible only and 10 nearest θ* starts"
    ),
    "metrics GP": Candidate(
        metrics=True, note="GPs of log position and orientation error; reward, feasibility by the task's formulas"
    ),
}
DEFAULT_CANDIDATES = ("baseline", "feasible-only", "floor", "nearest 10", "feasible-only, nearest 10")


class MetricsSurrogate:
    """The task-metrics surrogate (push): GPs (`RewardGP`, unit-box inputs as PerF's) of
    log(position error m) and log(orientation error deg) over (θ, v); the predicted reward and
    feasibility are the task's `reward_of` / `feasible_of` of the predicted metrics. Its query:
    the best predicted reward among `n_candidates` Sobol points of the θ box and PerF's own
    answer (its SVM as the guard: a point counts as feasible where both the metrics say so and
    the SVM's margin exceeds PerF's threshold)."""

    METRICS = ("position_error_m", "orientation_error_deg")

    def __init__(self, task, n_candidates: int = 4096, seed: int = 0) -> None:
        if not (hasattr(task, "reward_of") and hasattr(task, "feasible_of")):
            raise BtmgError(f"metrics GP: task {task.name!r} has no reward_of / feasible_of of its metrics")
        self.task, self.n_candidates, self.seed = task, n_candidates, seed

    def fit(self, data: Dataset) -> MetricsSurrogate:
        self.perf_ = PerF().fit(data)
        V, Th, _ = data.K
        X = self.perf_._scale(Th, V)
        floor = {"position_error_m": 1e-5, "orientation_error_deg": 1e-3}  # m, deg: log of 0 guarded
        self.models_ = {}
        for name in self.METRICS:
            y = data.table[f"metric:{name}"].to_numpy(dtype=float)
            y = np.log(np.maximum(np.where(np.isfinite(y), y, np.nanmax(y[np.isfinite(y)])), floor[name]))
            self.models_[name] = RewardGP(clip_quantile=None).fit(X, y)
        return self

    def metrics(self, theta, v) -> tuple[np.ndarray, np.ndarray]:
        X = self.perf_._inputs(theta, v)
        return tuple(np.exp(self.models_[m].predict(X)) for m in self.METRICS)

    def predict_reward(self, theta, v) -> np.ndarray:
        pos, ori = self.metrics(theta, v)
        return np.array([self.task.reward_of(p, o) for p, o in zip(pos, ori)])

    def predict_feasible(self, theta, v) -> np.ndarray:
        pos, ori = self.metrics(theta, v)
        nominal = self.task.shift_named(None)[1]
        return np.array([self.task.feasible_of(p, o, True, nominal) for p, o in zip(pos, ori)])

    def query_theta(self, v) -> np.ndarray:
        p = self.perf_
        lo, hi = p.theta_bounds_[:, 0], p.theta_bounds_[:, 1]
        u = qmc.Sobol(d=len(lo), seed=self.seed).random(self.n_candidates)
        theta = np.vstack([lo + u * (hi - lo), p.query(v).theta])
        reward = self.predict_reward(theta, v)
        ok = self.predict_feasible(theta, v) & (p.margin(theta, v) > p.margin_threshold)
        score = np.where(ok, reward, -np.inf) if ok.any() else p.margin(theta, v)
        return theta[int(np.argmax(score))]


def noise_std(model) -> float:
    """The reward GP's fitted white-noise standard deviation in reward units (NaN for the
    metrics GP, whose GPs are of log metrics): the part of the targets the GP calls noise."""
    if isinstance(model, MetricsSurrogate) or model.surrogate_.warp is not None:
        return float("nan")  # in other units than the rewards' range
    gp = model.reward_model_.gp_
    return float(np.sqrt(gp.kernel_.k2.noise_level) * model.reward_model_.y_std_)


def make_model(candidate: Candidate, task):
    return MetricsSurrogate(task) if candidate.metrics else PerF(**candidate.perf)


def fitted_model(candidate: Candidate, task, data: Dataset, cache: dict, key: object):
    """The candidate fitted on `data`; a PerF whose fit settings equal one already fitted under
    `key` (the same data) takes its models (`PerF.fit_like`: only the query settings differ)."""
    model = make_model(candidate, task)
    if isinstance(model, MetricsSurrogate):
        return model.fit(data)
    tag = (key, repr(model.fit_settings()))
    if tag in cache:
        return model.fit_like(cache[tag])
    cache[tag] = model.fit(data)
    return model


def answer(model, v) -> np.ndarray:
    return model.query_theta(v) if isinstance(model, MetricsSurrogate) else model.query(v).theta


def answer_row(model, name: str, fold: int, index: int, v: np.ndarray) -> dict:
    """A query row: the answer θ̂, its predicted reward (reward units) and whether it lies on a
    bound of the θ box (any coordinate within 1e-9 of it, in the unit box)."""
    theta = answer(model, v)
    perf = model.perf_ if isinstance(model, MetricsSurrogate) else model
    u = perf._theta_unit(theta[None])[0]
    return {
        "setting": name,
        "fold": fold,
        "variation": index,
        "v": v,
        "theta": theta,
        "predicted_reward": float(model.predict_reward(theta[None], v)[0]),
        "on_bound": bool(np.any((u < 1e-9) | (u > 1.0 - 1e-9))),
    }


def held_out_scores(
    data: Dataset, candidates: dict[str, Candidate], folds: int, task, progress: bool = True
) -> tuple[dict[str, dict], list[dict]]:
    """Per candidate its pooled held-out figures (rank median and quartiles, variations
    ranked, MAE/IQR, bal. acc., fit seconds), and the query rows for `simulate` (setting,
    fold, variation, v, theta)."""
    fold = fold_of_variation(data, folds)
    table = data.table
    vidx = table["variation_index"].to_numpy()
    point_fold = table["variation_index"].map(fold).to_numpy()
    V, Th, r = data.K
    f = data.feasible
    out, rows, cache = {}, [], {}
    for name, cand in candidates.items():
        pred_r, pred_f = np.empty(len(r)), np.empty(len(r), dtype=bool)
        fit_s, noise = [], []
        for k in range(folds):
            hold = point_fold == k
            t0 = time.perf_counter()
            model = fitted_model(cand, task, data.subset(~hold), cache, k)
            fit_s.append(time.perf_counter() - t0)
            noise.append(noise_std(model))
            pred_r[hold] = model.predict_reward(Th[hold], V[hold])
            pred_f[hold] = model.predict_feasible(Th[hold], V[hold])
            for j in sorted(i for i, fk in fold.items() if fk == k):
                v = V[np.flatnonzero(vidx == j)[0]]
                rows.append(answer_row(model, name, k, j, v))
        ranks = []
        for j in fold:
            mine = (vidx == j) & f
            if mine.sum() >= MIN_FEASIBLE:
                ranks.append(float(spearmanr(pred_r[mine], r[mine]).statistic))
        ranks = np.array([x for x in ranks if np.isfinite(x)])
        iqr = float(np.subtract(*np.percentile(r[f], [75, 25])))
        out[name] = {
            "rank_median": float(np.median(ranks)) if ranks.size else float("nan"),
            "rank_q25": float(np.percentile(ranks, 25)) if ranks.size else float("nan"),
            "rank_q75": float(np.percentile(ranks, 75)) if ranks.size else float("nan"),
            "n_ranked": int(ranks.size),
            "mae_iqr": float(np.mean(np.abs(pred_r[f] - r[f])) / iqr),
            "bias_iqr": float(np.median(pred_r[f] - r[f]) / iqr),
            "balanced_accuracy": float(balanced_accuracy_score(f, pred_f)),
            "fit_s": float(np.median(fit_s)),
            "noise_iqr": float(np.median(noise)) / iqr,
        }
        if progress:
            print(f"{name}: {out[name]}", flush=True)
    return out, rows


def study_test_variations(task_name: str, names: tuple[str, ...]) -> pd.DataFrame:
    """The committed study's test variations of `task_name` (one row per repetition and test
    index: repetition, test_index, v:<name>, and Learned's nominal success there)."""
    frames = []
    for path in sorted((ROOT / "docs" / "results" / task_name).glob("rep*/episodes.jsonl")):
        ep = pd.read_json(path, lines=True)
        ep = ep[(ep["setting"] == "nominal") & (ep["method"] == "learned")]
        frames.append(ep[["repetition", "test_index", *(f"v:{n}" for n in names), "feasible"]])
    if not frames:
        raise BtmgError(f"--external: no docs/results/{task_name}/rep*/episodes.jsonl")
    return pd.concat(frames, ignore_index=True).rename(columns={"feasible": "learned_feasible"})


def external_rows(data: Dataset, candidates: dict[str, Candidate], task, tests: pd.DataFrame) -> list[dict]:
    """Each candidate fitted on the whole campaign, answering every variation of `tests`."""
    V = tests[[f"v:{n}" for n in data.variation_names]].to_numpy(dtype=float)
    rows, cache = [], {}
    for name, cand in candidates.items():
        model = fitted_model(cand, task, data, cache, "all")
        for i, v in enumerate(V):
            rows.append(answer_row(model, name, -1, i, v))
    return rows


def simulate_cached(rows: list[dict], task_name: str, workers: int, cache: Path | None) -> None:
    """`simulate` the rows (true_reward, true_feasible), reusing and extending the episodes of
    `cache` (JSON lines: task, theta, v, reward, feasible; an episode depends only on θ and v
    here, nominal with seed 0), so that a rerun with more candidates runs only the new ones."""
    known = {}
    if cache is not None and cache.is_file():
        for line in cache.read_text().splitlines():
            e = json.loads(line)
            if e["task"] == task_name:
                known[(tuple(e["theta"]), tuple(e["v"]))] = (e["reward"], e["feasible"])
    todo = [r for r in rows if (tuple(r["theta"].tolist()), tuple(r["v"].tolist())) not in known]
    simulate(todo, task_name, workers)
    lines = []
    for r in todo:
        key = (tuple(r["theta"].tolist()), tuple(r["v"].tolist()))
        if key not in known:
            known[key] = (r["true_reward"], r["true_feasible"])
            lines.append(
                json.dumps(
                    {
                        "task": task_name,
                        "theta": key[0],
                        "v": key[1],
                        "reward": r["true_reward"],
                        "feasible": r["true_feasible"],
                    }
                )
            )
    for r in rows:
        r["true_reward"], r["true_feasible"] = known[(tuple(r["theta"].tolist()), tuple(r["v"].tolist()))]
    if cache is not None and lines:
        with cache.open("a") as f:
            f.write("\n".join(lines) + "\n")


def success(rows: list[dict], name: str) -> tuple[float, int, float, float, float]:
    """(success rate, episodes, median true reward, share of answers on a θ bound, median of
    predicted - true reward) of a candidate's simulated rows."""
    mine = [r for r in rows if r["setting"] == name and np.isfinite(r["true_reward"])]
    if not mine:
        return float("nan"), 0, float("nan"), float("nan"), float("nan")
    return (
        float(np.mean([r["true_feasible"] for r in mine])),
        len(mine),
        float(np.median([r["true_reward"] for r in mine])),
        float(np.mean([r["on_bound"] for r in mine])),
        float(np.median([r["predicted_reward"] - r["true_reward"] for r in mine])),
    )


def markdown(
    data_name: str, task_name: str, scores: dict, cv_rows: list[dict] | None, ext_rows: list[dict] | None, note: str
) -> str:
    cols = [
        "candidate",
        "rank corr. median [q25, q75] (n var.)",
        "MAE / IQR",
        "median error / IQR",
        "noise / IQR",
        "bal. acc.",
        "fit s",
    ]
    if cv_rows is not None:
        cols += ["success, held-out train var. (n)", "median reward"]
    if ext_rows is not None:
        cols += ["success, study test var. (n)", "median reward", "on a θ bound", "pred. − true, median"]
    lines = [note, "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for name, s in scores.items():
        cells = [
            name,
            f"{s['rank_median']:.2f} [{s['rank_q25']:.2f}, {s['rank_q75']:.2f}] ({s['n_ranked']})",
            f"{s['mae_iqr']:.2f}",
            f"{s['bias_iqr']:+.2f}",
            f"{s['noise_iqr']:.2f}",
            f"{s['balanced_accuracy']:.3f}",
            f"{s['fit_s']:.1f}",
        ]
        for rows in (cv_rows, ext_rows):
            if rows is not None:
                rate, n, med, bound, over = success(rows, name)
                cells += [f"{100 * rate:.0f} % ({n})", f"{med:.4g}"]
                if rows is ext_rows:
                    cells += [f"{100 * bound:.0f} %", f"{over:+.3g}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.surrogate_choice", description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, help="a campaign dataset (.parquet, as `btmg-oc dataset` writes)")
    parser.add_argument("--folds", type=int, default=5, help="folds of held-out variations")
    parser.add_argument(
        "--candidates", nargs="+", default=list(DEFAULT_CANDIDATES), choices=list(CANDIDATES), metavar="NAME"
    )
    parser.add_argument("--simulate", action="store_true", help="run each held-out answer on its variation (seed 0)")
    parser.add_argument(
        "--external", action="store_true", help="also answer the committed study's test variations (fit on all)"
    )
    parser.add_argument("--workers", type=int, default=1, help="processes for the simulations")
    parser.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    parser.add_argument("--cache", type=Path, help="JSON-lines file of simulated episodes, reused and extended")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error("--workers: expected an integer >= 1")
    from btmg_oc.tasks import get_task

    data = Dataset.load(args.dataset)
    task = get_task(data.task)
    chosen = {name: CANDIDATES[name] for name in args.candidates}
    t0 = time.perf_counter()
    scores, cv_rows = held_out_scores(data, chosen, args.folds, task)
    if args.simulate:
        simulate_cached(cv_rows, data.task, args.workers, args.cache)
    ext_rows = None
    if args.external:
        tests = study_test_variations(data.task, data.variation_names)
        ext_rows = external_rows(data, chosen, task, tests)
        simulate_cached(ext_rows, data.task, args.workers, args.cache)
        learned = f" Learned's recorded nominal success on them: {100 * tests['learned_feasible'].mean():.0f} %."
    n_var = data.table["variation_index"].nunique()
    f = data.feasible
    note = (
        f"Surrogates on {args.dataset.name} (task {data.task}, {len(f)} trials, {int(f.sum())} feasible, "
        f"{n_var} variations), grouped {args.folds}-fold cross-validation by variation "
        f"({time.perf_counter() - t0:.0f} s)." + (learned if args.external else "")
    )
    command = "python -m benchmarks.surrogate_choice " + shlex.join(argv if argv is not None else sys.argv[1:])
    text = markdown(args.dataset.name, data.task, scores, cv_rows if args.simulate else None, ext_rows, note)
    text += f"\nCommand: `{command}`.\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    return text


if __name__ == "__main__":
    main()
