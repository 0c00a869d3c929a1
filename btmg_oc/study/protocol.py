"""The paper's protocol (paper section V), run into one resumable folder.

Per task and repetition k (seed s_k = seed + k), in `OUT/<task>/rep<k>/`:

1. training variations: `n_train` by LHS with seed s_k (the same as `btmg-oc learn TASK
   --variations n_train --seed s_k`), learned by BO into `train.journal`, exported as
   `train.parquet` (the datasets K, E, T);
2. test variations: `n_test` by LHS, each farther than 2 % of the box diagonal (unit scale)
   from every training variation;
3. *Learned*: BO on each test variation into `learned.journal`, its θ* the answer;
4. PerF (both modes), Direct, Nearest Neighbor and Single Policy fitted on the training
   datasets (`fit.json`: training times), queried on each test variation;
5. every answer simulated in each setting ("nominal", "reality" = the task's shift), one
   line per episode appended to `episodes.jsonl` as soon as it finishes.

With `rollouts = K > 1` every evaluation (the campaigns' trials, Learned's, each answer in
each setting) scores θ over K rollouts (`Task.evaluate(..., rollouts=K)`): a line then holds
the mean reward, the AND of the feasibilities and the mean metrics (with the task's worst
cases) of the K rollouts.

Rerunning the same command continues: the BO campaigns resume from their journals (no
finished trial is re-run), and episodes already in `episodes.jsonl` are kept, not re-run.
Episode seeds depend on (s_k, test variation, setting) only, so every method meets the same
sensing noise in the same episode.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
from optuna.trial import TrialState
from tqdm import tqdm

from btmg_oc.errors import BtmgError
from btmg_oc.learn.bo import BOSettings, _derived_seed, study_name_for
from btmg_oc.learn.campaign import run_campaign
from btmg_oc.learn.dataset import Dataset
from btmg_oc.learn.storage import open_storage
from btmg_oc.study.config import STUDY_SETTINGS, StudyConfig
from btmg_oc.tasks import get_task

# Salts of the derived seeds (numpy SeedSequence([s_k, index, salt])).
_SALT_LEARNED = 13
_SALT_EPISODE = 17
_SALT_QUERY = 19
CONFIG_FILE = "study.json"
# Config keys added after run folders were written, with the value those folders used.
_ADDED_KEYS = {"rollouts": 1}


def draw_test_variations(task, n: int, seed: int, train: np.ndarray) -> np.ndarray:
    """n LHS variations (n, d_v), none closer than 2 % of the unit box's diagonal to a row of
    `train`; drawn in rounds of n with seeds seed + 1000, seed + 1001, ..."""
    span = task.variation_space.upper - task.variation_space.lower
    limit = 0.02 * np.sqrt(task.variation_space.dim)
    out: list[np.ndarray] = []
    k = 0
    while len(out) < n:
        for v in task.sample_variations(n, "lhs", seed=seed + 1000 + k):
            if len(out) < n and np.min(np.linalg.norm((np.atleast_2d(train) - v) / span, axis=1)) > limit:
                out.append(v)
        k += 1
        if k > 100:
            raise BtmgError(f"test variations: could not draw {n} away from the training ones")
    return np.array(out)


@dataclass(frozen=True)
class Repetition:
    """One (task, repetition) of a study: its seed, variations and folder."""

    task: str
    index: int
    seed: int
    train: np.ndarray  # (n_train, d_v)
    test: np.ndarray  # (n_test, d_v)
    folder: Path

    @property
    def train_storage(self) -> Path:
        return self.folder / "train.journal"

    @property
    def learned_storage(self) -> Path:
        return self.folder / "learned.journal"

    @property
    def episodes_file(self) -> Path:
        return self.folder / "episodes.jsonl"


def plan_repetition(config: StudyConfig, task_name: str, k: int, out: Path) -> Repetition:
    task = get_task(task_name)
    s = config.repetition_seed(k)
    train = task.sample_variations(config.n_train, "lhs", seed=s)
    return Repetition(task_name, k, s, train, draw_test_variations(task, config.n_test, s, train), Path(out) / task_name / f"rep{k}")


@dataclass(frozen=True)
class StudyRun:
    """What `run_study` did: the run folder, the episodes table and the wall time (s)."""

    out: Path
    episodes: pd.DataFrame
    wall_time: float


def run_study(
    config: StudyConfig,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
) -> StudyRun:
    """Run (or continue) the study of `config` in `out`, then write the tables and plots."""
    from btmg_oc.study.report import write_report

    t0 = time.perf_counter()
    out = Path(out)
    _check_or_write_config(config, out)
    workers = workers or os.cpu_count() or 1
    # Repetition-major: a study stopped early holds whole repetitions of every task.
    for k in range(config.repetitions):
        for task_name in config.tasks:
            rep = plan_repetition(config, task_name, k, out)
            run_repetition(config, rep, workers=workers, scheduler=scheduler, progress=progress)
    episodes = write_report(out)
    return StudyRun(out, episodes, time.perf_counter() - t0)


def _check_or_write_config(config: StudyConfig, out: Path) -> None:
    """A run folder belongs to one protocol: resuming with other settings would mix them."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / CONFIG_FILE
    mine = {k: v for k, v in config.to_dict().items() if k != "tasks"}
    if path.is_file():
        try:
            theirs = json.loads(path.read_text())["config"]
        except (ValueError, KeyError, TypeError):
            raise BtmgError(f"--out {out}: {path.name} is not a study record; use an empty folder") from None
        theirs = {**_ADDED_KEYS, **theirs}  # a record from before a key was added holds its default
        diff = [k for k in mine if mine[k] != theirs.get(k)]
        if diff:
            detail = "; ".join(f"{k}: {theirs.get(k)!r} there, {mine[k]!r} now" for k in diff)
            raise BtmgError(f"--out {out}: holds a study with other settings ({detail}); use another --out")
        tasks = sorted(set(theirs.get("tasks", [])) | set(config.tasks))
    else:
        tasks = list(config.tasks)
    path.write_text(json.dumps({"config": {**mine, "tasks": tasks}}, indent=2) + "\n")


def run_repetition(config: StudyConfig, rep: Repetition, workers: int, scheduler: str | None, progress: bool) -> None:
    task = get_task(rep.task)
    rep.folder.mkdir(parents=True, exist_ok=True)
    executor = "dask" if scheduler else ("serial" if workers == 1 else "local")
    # Episodes are recorded only after both campaigns finished: when all are there, nothing
    # of this repetition is left to run (nor any journal to read again).
    done = {(r["method"], r["setting"], r["test_index"]) for r in read_episodes(rep.episodes_file)}
    todo = [(i, m) for i in range(len(rep.test)) for m in config.methods
            if any((m, s, i) not in done for s in config.settings)]
    if not todo:
        return

    # 1. training campaign -> K, E, T
    run_campaign(rep.task, rep.train, n_iterations=config.n_iterations, storage=rep.train_storage, executor=executor,
                 workers=workers, scheduler=scheduler, seed=rep.seed, progress=progress,
                 settings=BOSettings(config.n_iterations, min(config.n_startup, config.n_iterations), rollouts=config.rollouts))
    train = Dataset.from_storage(rep.train_storage, task=rep.task)
    train.save(rep.folder / "train.parquet")
    _write_bo_times(rep.train_storage, rep.folder / "bo_train.json")

    # 2. Learned: BO on each test variation
    learned_theta = None
    if "learned" in config.methods:
        n_it = config.bo_iterations_learned
        run_campaign(rep.task, rep.test, n_iterations=n_it, storage=rep.learned_storage, executor=executor,
                     workers=workers, scheduler=scheduler, seed=_derived_seed(rep.seed, 0, _SALT_LEARNED), progress=progress,
                     settings=BOSettings(n_it, min(config.n_startup, n_it), rollouts=config.rollouts))
        learned = Dataset.from_storage(rep.learned_storage, task=rep.task)
        _, learned_theta, _ = learned.T
        bo_times = _write_bo_times(rep.learned_storage, rep.folder / "bo_learned.json")

    # 3. queries and episodes, skipping those already recorded
    fitted = {}
    fit_file = rep.folder / "fit.json"
    others = [m for m in config.methods if m != "learned"]
    if any(m != "learned" for _, m in todo):
        from btmg_oc.perf.methods import fit_methods

        fitted = fit_methods(train, others)
        if not fit_file.is_file():  # the first fit's times; a resumed run refits the same models
            fit_file.write_text(json.dumps({"fit_time_s": fitted.fit_times, "n_points": len(train.table)}, indent=2) + "\n")
    n_episodes = sum(1 for i, m in todo for s in config.settings if (m, s, i) not in done)
    bar = tqdm(total=n_episodes, desc=f"{rep.task} rep {rep.index} episodes", unit="episode", disable=not progress, dynamic_ncols=True)
    with open(rep.episodes_file, "a") as log:
        for i, method in todo:
            v = rep.test[i]
            if method == "learned":
                theta, query_time, predicted = learned_theta[i], bo_times[study_name_for(rep.task, i)], (None, None)
            else:
                model = fitted.get(method)
                kwargs = {"n_starts": config.query_starts, "seed": _derived_seed(rep.seed, i, _SALT_QUERY)} if method.startswith("perf") else {}
                q = model.query(v, **kwargs)
                theta, query_time, predicted = q.theta, q.wall_time, (q.predicted_reward, q.predicted_feasible)
            for setting in config.settings:
                if (method, setting, i) in done:
                    continue
                shift = None if setting == "nominal" else setting
                extra = {"rollouts": config.rollouts} if config.rollouts != 1 else {}
                result = task.evaluate(theta, v, seed=_derived_seed(rep.seed, i, _SALT_EPISODE + STUDY_SETTINGS.index(setting)), shift=shift, **extra)
                row = episode_row(task, rep.index, rep.seed, method, setting, i, v, theta, result, query_time, predicted)
                log.write(json.dumps(row) + "\n")
                log.flush()
                bar.update(1)
    bar.close()


def episode_row(task, repetition: int, seed: int, method: str, setting: str, test_index: int, v: np.ndarray,
                theta: np.ndarray, result, query_time: float, predicted: tuple[float | None, bool | None]) -> dict:
    """One evaluated answer as a flat record (the columns of `episodes.parquet`)."""
    row = {"task": task.name, "repetition": repetition, "seed": seed, "method": method, "setting": setting, "test_index": test_index}
    row.update({f"v:{n}": float(x) for n, x in zip(task.variation_space.names, v)})
    row.update({f"theta:{n}": float(x) for n, x in zip(task.parameter_space.names, theta)})
    row.update({"reward": float(result.reward), "feasible": bool(result.feasible)})
    row.update({f"metric:{k}": float(x) for k, x in result.metrics.items()})
    row.update({
        "query_time_s": float(query_time), "episode_wall_time_s": float(result.wall_time),
        "predicted_reward": None if predicted[0] is None else float(predicted[0]),
        "predicted_feasible": None if predicted[1] is None else bool(predicted[1]),
        "failure_reason": result.failure_reason or "",
    })
    return row


def read_episodes(path: Path) -> list[dict]:
    """The episodes recorded so far; a last line cut short by an interruption is dropped."""
    if not path.is_file():
        return []
    rows = []
    with open(path) as f:
        for line in f:
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    return rows


def _write_bo_times(storage: Path, path: Path) -> dict[str, float]:
    """Wall time (s) of each BO study in `storage`: the sum of its trials' durations (sampling
    and simulation), which stays right across an interruption; written to `path` too."""
    store = open_storage(storage, create=False)
    times = {}
    for summary in optuna.get_all_study_summaries(store, include_best_trial=False):
        trials = optuna.load_study(study_name=summary.study_name, storage=store).get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        times[summary.study_name] = float(sum((t.datetime_complete - t.datetime_start).total_seconds() for t in trials))
    path.write_text(json.dumps(times, indent=2, sort_keys=True) + "\n")
    return times
