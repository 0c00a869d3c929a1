"""The paper's protocol (paper section V), run into one resumable folder.

Per task and repetition k (seed s_k = seed + k), in `OUT/<task>/rep<k>/`:

1. training variations: `n_train` by LHS with seed s_k (the same as `btmg-oc learn TASK
   --variations n_train --seed s_k`), learned by BO into `train.journal`, exported as
   `train.parquet` (the datasets K, E, T);
2. test variations: `n_test` by LHS (rounds seeded by (s_k, round, salt): one stream per
   repetition), each farther than 2 % of the box diagonal (unit scale) from every training
   variation of every repetition and from every test variation drawn before it (those of
   the earlier repetitions): the study's test sets are disjoint (`study_variations`);
3. *Learned*: BO on each test variation into `learned.journal` (its trials exported as
   `learned.parquet`), its θ* the answer;
4. PerF (both modes), Direct, Nearest Neighbor and Single Policy fitted on the training
   datasets (`fit.json`: training times), queried on each test variation;
5. every answer simulated in each setting ("nominal"; any other setting is a shift the task
   defines, [shift.NAME] in its config: "reality", or a part of it such as the obstacle's
   "reality-no-geometry"; a study runs on each task the settings it defines), one line per
   episode appended to `episodes.jsonl` as soon as it finishes.

With `rollouts = K > 1` every evaluation (the campaigns' trials, Learned's, each answer in
each setting) scores θ over K rollouts (`Task.evaluate(..., rollouts=K)`): a line then holds
the mean reward, the AND of the feasibilities and the mean metrics (with the task's worst
cases) of the K rollouts.

Rerunning the same command continues: the BO campaigns resume from their journals (no
finished trial is re-run), and episodes already in `episodes.jsonl` are kept, not re-run.
Episode seeds depend on (s_k, test variation, setting) only, so every method meets the same
sensing noise in the same episode; every shifted setting has the seed of "reality"
(`episode_salt`), so the partial shifts differ from it by the part they leave out only.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from btmg_oc.errors import BtmgError
from btmg_oc.files import atomic_write_text
from btmg_oc.learn.bo import study_name_for
from btmg_oc.learn.campaign import run_campaign, study_wall_times
from btmg_oc.learn.dataset import Dataset
from btmg_oc.learn.learned import Learned
from btmg_oc.learn.method import QueryResult
from btmg_oc.learn.storage import cut_partial_line
from btmg_oc.perf.methods import MethodSet, fit_methods, make_method, method_spec
from btmg_oc.progress import progress_bar
from btmg_oc.seeds import SALT_LEARNED, SALT_QUERY, SALT_TEST, derived_seed, episode_salt
from btmg_oc.study.config import CAMPAIGN_KEYS, StudyConfig
from btmg_oc.study.records import episode_row, read_episodes
from btmg_oc.study.report import write_report
from btmg_oc.study.selection import candidate_grid, select_query_settings
from btmg_oc.study.trials import run_learned_curve, write_trials_report
from btmg_oc.tasks import Task, get_task

# Salts of the derived seeds (numpy SeedSequence([s_k, index, salt])).
CONFIG_FILE = "study.json"
LEARNED_DATASET = "learned.parquet"  # Learned's trials on the test variations
SELECTION_FILE = "selection.json"  # the repetition's PerF query settings, chosen on its training campaign
PERFK_STORAGE = "perfk.journal"  # PerF+K's trials on the test variations
# Config keys added after run folders were written, with the value those folders used (the
# BO of studies run before the [bo] table had Optuna's own GP sampler settings; their PerF
# query settings were not recorded).
RECORD_DEFAULTS = {
    "rollouts": 1,
    "bo": {
        "sampler": "gp",
        "gp_warm_start": False,
        "gp_preliminary_samples": 2048,
        "gp_local_searches": 10,
        "gp_acquisition_tolerance": 1e-4,
    },
    "perf": None,
}


def _too_close_limit(task) -> float:
    """The least distance (unit-scaled variation box) a test variation keeps from the others:
    2 % of the unit box's diagonal."""
    return 0.02 * np.sqrt(task.variation_space.dim)


def _draw_away(task, n: int, round_seed, avoid: np.ndarray, what: str, apart: bool) -> np.ndarray:
    """n LHS variations in rounds of n (round j: seed `round_seed(j)`), each kept when it is
    farther than `_too_close_limit` from every row of `avoid` (and, `apart`, from every row
    kept before it)."""
    span = task.variation_space.upper - task.variation_space.lower
    limit = _too_close_limit(task)
    seen = [np.atleast_2d(np.asarray(avoid, dtype=float)).reshape(-1, task.variation_space.dim)]
    out: list[np.ndarray] = []
    j = 0
    while len(out) < n:
        for v in task.sample_variations(n, "lhs", seed=round_seed(j)):
            rows = np.vstack(seen + out) if apart and out else seen[0]
            if len(out) < n and (len(rows) == 0 or np.min(np.linalg.norm((rows - v) / span, axis=1)) > limit):
                out.append(v)
        j += 1
        if j > 100:
            raise BtmgError(f"{what}: could not draw {n} away from the {len(seen[0])} variations to avoid")
    return np.array(out)


def draw_test_variations(task, n: int, seed: int, train: np.ndarray) -> np.ndarray:
    """n LHS variations (n, d_v), none closer than 2 % of the unit box's diagonal to a row of
    `train`; drawn in rounds of n with seeds seed + 1000, seed + 1001, ... One set away from
    one training set (the demo's, a benchmark's validation set): calls with consecutive seeds
    share rounds, so a study draws its sets with `study_variations`."""
    return _draw_away(task, n, lambda j: seed + 1000 + j, train, "test variations", apart=False)


def study_variations(config: StudyConfig, task, repetitions: int | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train (n_train, d_v), test (n_test, d_v)) of each repetition k < `repetitions`
    (default: the config's) of a study of `task`.

    Training variations: LHS with seed s_k = `config.repetition_seed(k)` (those of `btmg-oc
    learn TASK --variations n_train --seed s_k`). Test variations of repetition k: LHS rounds
    of n_test with seeds `derived_seed(s_k, j, SALT_TEST)` (round j), a row kept when it is
    farther than 2 % of the unit box's diagonal from every training variation of every
    repetition and from every test variation kept before it (repetitions 0..k-1's and its
    own). So no two test variations of a study are that close, nor any test variation to a
    training one; repetition k's sets depend on the repetitions before it and on every
    repetition's training set (a study's repetitions are fixed by its config)."""
    count = config.repetitions if repetitions is None else repetitions
    seeds = [config.repetition_seed(k) for k in range(count)]
    trains = [task.sample_variations(config.n_train, "lhs", seed=s) for s in seeds]
    tests: list[np.ndarray] = []
    for k, s in enumerate(seeds):
        avoid = np.vstack(trains + tests)
        tests.append(
            _draw_away(
                task,
                config.n_test,
                lambda j, s=s: derived_seed(s, j, SALT_TEST),
                avoid,
                f"test variations of repetition {k}",
                apart=True,
            )
        )
    return list(zip(trains, tests, strict=True))


def task_settings(config: StudyConfig, task: Task) -> tuple[str, ...]:
    """The settings of `config` that run on `task`: "nominal" and the shifts it defines."""
    return tuple(s for s in config.settings if s == "nominal" or s in task.shifts)


def check_settings(config: StudyConfig, tasks: Sequence[Task]) -> None:
    """Each setting of `config` runs on at least one of `tasks`, or is a shift of another task
    that can be studied (one config for several tasks, run one task at a time); a name no task
    defines is a typo."""
    unknown = [s for s in config.settings if not any(s in task_settings(config, t) for t in tasks)]
    if unknown:
        from btmg_oc.tasks.registry import available_tasks

        for name in available_tasks():
            try:
                shifts = get_task(name).shifts
            except BtmgError:  # a broken user task elsewhere does not stop this study
                continue
            unknown = [s for s in unknown if s not in shifts]
    if unknown:
        shifts = "; ".join(f"{t.name}: {', '.join(['nominal', *sorted(t.shifts)])}" for t in tasks)
        raise BtmgError(
            f"settings: {', '.join(map(repr, unknown))} is a setting of no task studied; expected ({shifts})"
        )


@dataclass(frozen=True)
class Repetition:
    """One (task, repetition) of a study: its seed, variations and folder. `task` is the
    task's spec ("push@panda": its studies, records and folder are named by it)."""

    task: str
    index: int
    seed: int
    train: np.ndarray  # (n_train, d_v)
    test: np.ndarray  # (n_test, d_v)
    folder: Path
    # the task object the repetition runs (on its robot); None: `task` is looked up by spec
    task_object: Task | None = field(default=None, compare=False, repr=False)

    @property
    def source(self) -> str | Task:
        """What to load the task from: the object, or the spec."""
        return self.task if self.task_object is None else self.task_object

    @property
    def train_storage(self) -> Path:
        return self.folder / "train.journal"

    @property
    def learned_storage(self) -> Path:
        return self.folder / "learned.journal"

    @property
    def episodes_file(self) -> Path:
        return self.folder / "episodes.jsonl"


def plan_repetition(config: StudyConfig, task_name: str | Task, k: int, out: Path) -> Repetition:
    task = get_task(task_name)
    train, test = study_variations(config, task, max(config.repetitions, k + 1))[k]
    return Repetition(
        task.spec,
        k,
        config.repetition_seed(k),
        train,
        test,
        Path(out) / task.spec / f"rep{k}",  # "push@panda/rep0"; the default robot's stays "push/rep0"
        task_object=task,  # the task as loaded (its robot and source), never looked up again by name
    )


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
    tasks: Sequence[str | Task] | None = None,
    add_methods: tuple[str, ...] | None = None,
    campaigns_only: bool = False,
) -> StudyRun:
    """Run (or continue) the study of `config` in `out`, then write the tables and plots.

    `tasks`: task names (or folders) or `Task` objects to study instead of `config.tasks`.
    `add_methods`: add these methods to the study already in `out` (same settings but the
    methods) and run only their episodes: the campaigns, the fits' records and the other
    methods' episodes are reused, and `study.json` records the addition (`additions`)."""
    t0 = time.perf_counter()
    out = Path(out)
    if tasks is None:
        chosen: list[str | Task] = list(config.tasks)
    else:
        # a name stays a name (looked up again where needed, as for config.tasks); a folder
        # path or an object is studied as that object
        chosen = []
        for t in tasks:
            obj = get_task(t)  # an unknown name fails here, before any work
            chosen.append(t if isinstance(t, str) and "/" not in t else obj)
        if not chosen:
            raise BtmgError("tasks: expected at least one task name or Task object, got none")
    names = [t if isinstance(t, str) else t.spec for t in chosen]
    if len(set(names)) != len(names):
        raise BtmgError(f"tasks: each task at most once, got {names}")
    check_settings(config, [get_task(t) for t in chosen])
    if add_methods:
        config, methods = _record_addition(config, out, tuple(add_methods), names)
    else:
        # where each task came from ({spec: {spec, source, location}}), kept beside the names
        identities = {t.spec: t.identity.to_record() for t in map(get_task, chosen)}
        _check_or_write_config(config, out, names, identities)
        methods = config.methods
    workers = workers or os.cpu_count() or 1
    # Repetition-major: a study stopped early holds whole repetitions of every task.
    for k in range(config.repetitions):
        for task_name in chosen:
            rep = plan_repetition(config, task_name, k, out)
            run_repetition(
                config,
                rep,
                workers=workers,
                scheduler=scheduler,
                progress=progress,
                methods=methods,
                campaigns_only=campaigns_only,
            )
    if campaigns_only:
        return StudyRun(out, pd.DataFrame(), time.perf_counter() - t0)
    episodes = write_study_report(out)
    return StudyRun(out, episodes, time.perf_counter() - t0)


def write_study_report(out: str | Path, record_machine: bool = True) -> pd.DataFrame:
    """Every output of the study in `out` from its records (`report.write_report`, and the
    Learned-curve report of `trials` where one was run); the episodes. `record_machine`: as
    `write_report`'s."""
    episodes = write_report(out, record_machine=record_machine)
    if not episodes.empty:
        write_trials_report(out)
    return episodes


def rewrite_report(out: str | Path) -> StudyRun:
    """Every output of the finished or partial study in `out` written again from its records
    (no episode run); the timings stay the study machine's (its machine.json is kept)."""
    out = Path(out)
    if not (out / CONFIG_FILE).is_file():
        raise BtmgError(f"--out {out}: holds no study (no {CONFIG_FILE})")
    t0 = time.perf_counter()
    episodes = write_study_report(out, record_machine=False)
    return StudyRun(out, episodes, time.perf_counter() - t0)


def learned_curves_study(config: StudyConfig, out: str | Path, progress: bool = True) -> StudyRun:
    """`run_learned_curves`, then the study's report written again with the curves."""
    t0 = time.perf_counter()
    run_learned_curves(config, out, progress=progress)
    return StudyRun(Path(out), write_study_report(out), time.perf_counter() - t0)


def run_learned_curves(config: StudyConfig, out: str | Path, progress: bool = True) -> None:
    """`trials.run_learned_curve` for every task and repetition of `config` in the study in `out`."""
    out = Path(out)
    if not (out / CONFIG_FILE).is_file():
        raise BtmgError(f"--out {out}: holds no study (no {CONFIG_FILE}); run the study first")
    for k in range(config.repetitions):
        for task in config.tasks:
            rep = plan_repetition(config, task, k, out)
            if not rep.learned_storage.is_file():
                raise BtmgError(f"--learned-curve: {rep.learned_storage} missing; run the study's Learned first")
            run_learned_curve(config, rep, progress=progress)


def _read_record(out: Path) -> dict:
    path = out / CONFIG_FILE
    try:
        record = json.loads(path.read_text())
        record["config"]["methods"]
    except (ValueError, KeyError, TypeError):
        raise BtmgError(f"--out {out}: {path.name} is not a study record; use an empty folder") from None
    return record


def _settings_diff(mine: dict, theirs: dict, skip: tuple[str, ...]) -> list[str]:
    theirs = {**RECORD_DEFAULTS, **theirs}  # a record from before a key was added holds its default
    return [
        f"{k}: {theirs.get(k)!r} there, {mine[k]!r} now" for k in mine if k not in skip and mine[k] != theirs.get(k)
    ]


def _check_or_write_config(
    config: StudyConfig, out: Path, task_names: Sequence[str] | None = None, identities: dict | None = None
) -> None:
    """A run folder belongs to one protocol: resuming with other settings would mix them. Its
    methods may be fewer than the record's by methods added later (`additions`). The
    evaluation settings (all but `CAMPAIGN_KEYS`) may change while no episode is recorded
    (after a `campaigns_only` run). `identities`: {spec: `TaskId.to_record()`} of the tasks,
    kept as `task_ids`."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / CONFIG_FILE
    mine = {k: v for k, v in config.to_dict().items() if k != "tasks"}
    names = list(config.tasks if task_names is None else task_names)
    record: dict = {}
    if path.is_file():
        record = _read_record(out)
        theirs = record["config"]
        if not any(out.glob("*/rep*/episodes.jsonl")):
            theirs = {**theirs, **{k: v for k, v in mine.items() if k not in CAMPAIGN_KEYS}}
        added = {m for a in record.get("additions", []) for m in a["methods"]}
        methods_ok = (
            set(mine["methods"]) <= set(theirs["methods"]) and set(theirs["methods"]) - set(mine["methods"]) <= added
        )
        diff = _settings_diff(mine, theirs, skip=("methods",) if methods_ok else ())
        if diff:
            raise BtmgError(
                f"--out {out}: holds a study with other settings ({'; '.join(diff)}); use another --out "
                "(or --add-methods to add methods to it)"
            )
        tasks = sorted(set(theirs.get("tasks", [])) | set(names))
        mine = {**mine, "methods": theirs["methods"]}
    else:
        tasks = list(names)
    if identities:
        record = {**record, "task_ids": {**record.get("task_ids", {}), **identities}}
    atomic_write_text(path, json.dumps({**record, "config": {**mine, "tasks": tasks}}, indent=2) + "\n")


def _record_addition(
    config: StudyConfig, out: Path, methods: tuple[str, ...], task_names: Sequence[str] | None = None
) -> tuple[StudyConfig, tuple[str, ...]]:
    """Check that `out` holds a study with `config`'s settings but for its methods, and record
    the addition of `methods` (study.json: `config.methods` extended, and an entry in
    `additions`: the methods, the tasks and when). Returns the study's config (all of its
    methods, `config`'s tasks) and the methods to run."""
    if not methods:
        raise BtmgError("--add-methods: expected one or more method names")
    config.with_methods(methods)  # known names, each once
    path = out / CONFIG_FILE
    if not path.is_file():
        raise BtmgError(f"--out {out}: holds no study to add methods to (no {CONFIG_FILE}); run the study first")
    record = _read_record(out)
    theirs = record["config"]
    diff = _settings_diff({k: v for k, v in config.to_dict().items() if k != "tasks"}, theirs, skip=("methods",))
    if diff:
        raise BtmgError(f"--out {out}: holds a study with other settings ({'; '.join(diff)}); use its own --config")
    new = [m for m in methods if m not in theirs["methods"]]
    additions = list(record.get("additions", []))
    entry = next((a for a in additions if set(methods) <= set(a["methods"])), None)
    if entry is None:
        if not new:
            raise BtmgError(
                f"--add-methods: {', '.join(methods)} already in the study of {out}; "
                "rerun its own command to continue it"
            )
        entry = {"methods": list(methods), "tasks": [], "date": datetime.now(UTC).isoformat(timespec="seconds")}
        additions.append(entry)
    names = list(config.tasks if task_names is None else task_names)
    entry["tasks"] = sorted(set(entry["tasks"]) | set(names))
    all_methods = list(theirs["methods"]) + new
    tasks = sorted(set(theirs.get("tasks", [])) | set(names))
    record = {**record, "config": {**theirs, "methods": all_methods, "tasks": tasks}, "additions": additions}
    atomic_write_text(path, json.dumps(record, indent=2) + "\n")
    return config.with_methods(tuple(all_methods)), methods


def run_repetition(
    config: StudyConfig,
    rep: Repetition,
    workers: int,
    scheduler: str | None,
    progress: bool,
    methods: tuple[str, ...] | None = None,
    campaigns_only: bool = False,
) -> None:
    """Run (or continue) one repetition: the training campaign, Learned's BO, the fits, then
    every episode not yet in `episodes.jsonl`; of `methods` only (default: the config's).
    `campaigns_only`: stop after the campaigns (the training one and Learned's BO)."""
    rep.folder.mkdir(parents=True, exist_ok=True)
    if rep.episodes_file.is_file():
        # A line cut by an interruption would glue onto the next one appended, losing both.
        cut = cut_partial_line(rep.episodes_file)
        if cut:
            print(
                f"btmg-oc: warning: {rep.episodes_file}: cut a partial last episode ({cut} bytes) left by an "
                "interruption; it runs again",
                file=sys.stderr,
            )
    # Episodes are recorded only after both campaigns finished: when all are there, nothing
    # of this repetition is left to run (nor any journal to read again).
    done = {(r["method"], r["setting"], r["test_index"]) for r in read_episodes(rep.episodes_file)}
    settings = task_settings(config, get_task(rep.source))
    todo = [
        (i, m)
        for i in range(len(rep.test))
        for m in (methods or config.methods)
        if any((m, s, i) not in done for s in settings)
    ]
    if not todo:
        return
    run = _Runner(
        executor="dask" if scheduler else ("serial" if workers == 1 else "local"),
        workers=workers,
        scheduler=scheduler,
        progress=progress,
    )
    train = _train(config, rep, run)
    answers = {}
    running = [m for m in (methods or config.methods) if any(m == n for _, n in todo)]
    if "learned" in running:
        answers["learned"] = _learned_answers(config, rep, train, run)
    if campaigns_only:
        return
    others = [m for m in running if m != "learned"]
    if others:
        params = _perf_params(config, rep, train, others, progress)
        fitted = _fit(train, others, rep.folder / "fit.json", params)
        for name in others:
            answers[name] = _query(config, rep, fitted.get(name), name, [i for i, m in todo if m == name], run.progress)
    _simulate(config, rep, todo, done, answers, progress)


@dataclass(frozen=True)
class _Runner:
    """How the repetition's campaigns run (`run_campaign`'s executor settings)."""

    executor: str
    workers: int
    scheduler: str | None
    progress: bool


def _train(config: StudyConfig, rep: Repetition, run: _Runner) -> Dataset:
    """Stage 1: the training campaign -> the datasets K, E, T (`train.parquet`). A finished
    campaign is read from `train.parquet`, not resumed, so a folder needs no journal once its
    campaigns are done (a study can be carried on elsewhere from its committed records)."""
    parquet = rep.folder / "train.parquet"
    if parquet.is_file():
        train = Dataset.load(parquet)
        if _finished(train, len(rep.train), config.n_iterations):
            return train
    settings = config.bo_settings()
    run_campaign(
        rep.source,
        rep.train,
        settings,
        storage=rep.train_storage,
        executor=run.executor,
        workers=run.workers,
        scheduler=run.scheduler,
        seed=rep.seed,
        progress=run.progress,
    )
    train = Dataset.from_storage(rep.train_storage, task=rep.task)
    train.save(rep.folder / "train.parquet")
    _write_json(rep.folder / "bo_train.json", study_wall_times(rep.train_storage))
    return train


def learned_seed(rep_seed: int) -> int:
    """The seed of Learned's campaign in the repetition of seed `rep_seed`."""
    return derived_seed(rep_seed, 0, SALT_LEARNED)


def _finished(data: Dataset, n_variations: int, n_trials: int) -> bool:
    """Whether `data` holds a whole campaign: `n_variations` variations of `n_trials` trials."""
    counts = data.table.groupby("variation_index").size()
    return len(counts) == n_variations and bool((counts >= n_trials).all())


def _learned_answers(config: StudyConfig, rep: Repetition, train: Dataset, run: _Runner) -> dict[int, QueryResult]:
    """Stage 2: Learned, BO on each test variation (`learned.journal`); its θ* the answers.
    A finished campaign is read from `learned.parquet` and `bo_learned.json` (its studies' wall
    times): each answer is the variation's best feasible trial (the best overall where none is),
    the rule of the BO's own summary."""
    parquet, times = rep.folder / LEARNED_DATASET, rep.folder / "bo_learned.json"
    if parquet.is_file() and times.is_file():
        trials = Dataset.load(parquet)
        if _finished(trials, len(rep.test), config.bo_iterations_learned):
            wall = json.loads(times.read_text())
            _, theta_star, _ = trials.T
            return {
                i: QueryResult(theta, None, None, None, None, float(wall[study_name_for(rep.task, i)]), "learned")
                for i, theta in enumerate(theta_star)
            }
    learned = Learned(
        config.bo_iterations_learned,
        config.n_startup,
        seed=learned_seed(rep.seed),
        storage=rep.learned_storage,
        rollouts=config.rollouts,
        executor=run.executor,
        workers=run.workers,
        scheduler=run.scheduler,
        progress=run.progress,
        task=rep.task_object,
        bo=config.bo,
    ).fit(train)
    answers = learned.query_batch(rep.test)
    path = rep.folder / LEARNED_DATASET
    if not path.is_file():  # Learned's trials beside the training campaign's, without the journal
        Dataset.from_storage(rep.learned_storage, task=rep.task).save(path)
    # Each answer's wall time is its study's (read from the journal once, by query_batch).
    _write_json(
        rep.folder / "bo_learned.json", {study_name_for(rep.task, i): a.wall_time for i, a in enumerate(answers)}
    )
    return dict(enumerate(answers))


def _perf_params(config: StudyConfig, rep: Repetition, train: Dataset, names: list[str], progress: bool) -> dict:
    """Method name -> the PerF settings of the study's PerF methods in this repetition: the
    [perf] table, with the [select] table's choice for the method's mode made on the training
    campaign alone (`selection.json`, recorded in study.json; made once, then read)."""
    modes = {}  # of every PerF method of the study: a resumed run chooses for the same modes
    for name in dict.fromkeys([*config.methods, *names]):
        mode = make_method(name).perf_mode() if method_spec(name).study_settings else None
        if mode is not None:
            modes[name] = mode
    mine = {name: mode for name, mode in modes.items() if name in names}
    if not mine or not config.select_grid:
        return {name: dict(config.perf) for name in mine}
    path = rep.folder / SELECTION_FILE
    candidates = candidate_grid(config.perf, config.select_grid)
    wanted = sorted(set(modes.values()))
    record = json.loads(path.read_text()) if path.is_file() else None
    if record is None or record["candidates"] != candidates or sorted(record["chosen"]) != wanted:
        selection = select_query_settings(
            train,
            get_task(rep.source),
            candidates,
            wanted,
            folds=int(config.select["folds"]),
            seed=rep.seed,
            n_starts=config.query_starts,
            progress=progress,
        )
        record = selection.to_dict()
        _write_json(path, record, sort_keys=False)
        _record_selection(rep, record["chosen"])
    return {name: dict(record["chosen"][mode]) for name, mode in mine.items()}


def _record_selection(rep: Repetition, chosen: dict) -> None:
    """study.json's `selection`: task -> repetition -> mode -> the chosen PerF settings."""
    path = rep.folder.parent.parent / CONFIG_FILE
    record = json.loads(path.read_text())
    record.setdefault("selection", {}).setdefault(rep.task, {})[f"rep{rep.index}"] = chosen
    atomic_write_text(path, json.dumps(record, indent=2) + "\n")


def _fit(train: Dataset, names: list[str], fit_file: Path, params: dict) -> MethodSet:
    """Stage 3: the methods fitted on the training campaign (`fit.json`: the first fit's times;
    a resumed run refits the same models; methods added later add their times)."""
    fitted = fit_methods(train, names, params=params)
    if not fit_file.is_file():
        _write_json(fit_file, {"fit_time_s": fitted.fit_times, "n_points": len(train.table)}, sort_keys=False)
    else:
        record = json.loads(fit_file.read_text())
        new = {k: v for k, v in fitted.fit_times.items() if k not in record["fit_time_s"]}
        if new:
            record["fit_time_s"].update(new)
            _write_json(fit_file, record, sort_keys=False)
    return fitted


def _query(
    config: StudyConfig, rep: Repetition, model, name: str, indices: list[int], progress: bool = False
) -> dict[int, QueryResult]:
    """Stage 4: the fitted method's answers for the test variations `indices`. PerF+K runs
    its trials into the repetition's `perfk.journal` (one study per test variation, shared by
    every K)."""
    out = {}
    trials = method_spec(name).robot_trials
    if trials:
        model.set_params(storage=rep.folder / PERFK_STORAGE, rollouts=config.rollouts)
    bar = progress_bar(
        enabled=bool(progress and trials),
        total=len(indices),
        desc=f"{rep.task} rep {rep.index} {name} queries",
        unit="query",
    )
    for i in indices:
        out[i] = model.query(rep.test[i], **_query_kwargs(config, rep, name, i))
        bar.update(1)
    bar.close()
    return out


def _query_kwargs(config: StudyConfig, rep: Repetition, name: str, i: int) -> dict:
    """The query arguments of method `name` on test variation i: PerF's seed and starts."""
    if not name.startswith("perf"):
        return {}
    kwargs: dict = {"seed": derived_seed(rep.seed, i, SALT_QUERY)}
    if method_spec(name).study_settings:
        kwargs["n_starts"] = config.query_starts
    return kwargs


def episode_seed(rep: Repetition, i: int, setting: str) -> int:
    """The seed of every method's episode on test variation i in `setting`."""
    return derived_seed(rep.seed, i, episode_salt(setting))


def replay_answer(config: StudyConfig, rep: Repetition, name: str, i: int) -> np.ndarray:
    """Method `name`'s answer θ on test variation i, made again from the repetition's
    `train.parquet` and (for PerF) its `selection.json` (PerF+K's trials in memory)."""
    train = Dataset.load(rep.folder / "train.parquet")
    params = _perf_params(config, rep, train, [name], progress=False)
    model = fit_methods(train, [name], params=params).get(name)
    if method_spec(name).robot_trials:
        model.set_params(storage=None, rollouts=config.rollouts)
    return np.asarray(model.query(rep.test[i], **_query_kwargs(config, rep, name, i)).theta, dtype=float)


def simulate_answer(config: StudyConfig, rep: Repetition, task: Task, theta: np.ndarray, setting: str, i: int):
    """The episode (a `TaskResult`) of θ on test variation i in `setting`, as the study runs it."""
    extra = {"rollouts": config.rollouts} if config.rollouts != 1 else {}
    shift = None if setting == "nominal" else setting
    return task.evaluate(theta, rep.test[i], seed=episode_seed(rep, i, setting), shift=shift, **extra)


def _simulate(
    config: StudyConfig, rep: Repetition, todo: list[tuple[int, str]], done: set, answers: dict, progress: bool
) -> None:
    """Stage 5: every answer simulated in each setting not yet recorded, a line appended to
    `episodes.jsonl` as each finishes. An answer θ that another method gave on the same test
    variation (PerF+K's is often PerF's, or PerF+3's again) reuses that episode's outcome: an
    episode depends only on (θ, v, seed, setting), and all four are the same."""
    task = get_task(rep.source)
    names = task.parameter_space.names
    seen = {
        (r["setting"], r["test_index"], tuple(float(r[f"theta:{n}"]) for n in names)): r
        for r in read_episodes(rep.episodes_file)
    }
    settings = task_settings(config, task)
    n_episodes = sum(1 for i, m in todo for s in settings if (m, s, i) not in done)
    bar = progress_bar(
        enabled=progress,
        total=n_episodes,
        desc=f"{rep.task} rep {rep.index} episodes",
        unit="episode",
    )
    with open(rep.episodes_file, "a") as log:
        for i, method in todo:
            q = answers[method][i]
            for setting in settings:
                if (method, setting, i) in done:
                    continue
                key = (setting, i, tuple(float(x) for x in q.theta))
                if key in seen:
                    row = {
                        **seen[key],
                        "method": method,
                        "query_time_s": float(q.wall_time),
                        "predicted_reward": None if q.predicted_reward is None else float(q.predicted_reward),
                        "predicted_feasible": None if q.predicted_feasible is None else bool(q.predicted_feasible),
                    }
                    log.write(json.dumps(row) + "\n")
                    log.flush()
                    bar.update(1)
                    continue
                result = simulate_answer(config, rep, task, q.theta, setting, i)
                row = episode_row(
                    task,
                    rep.index,
                    rep.seed,
                    method,
                    setting,
                    i,
                    rep.test[i],
                    q.theta,
                    result,
                    q.wall_time,
                    (q.predicted_reward, q.predicted_feasible),
                )
                seen[key] = row
                log.write(json.dumps(row) + "\n")
                log.flush()
                bar.update(1)
    bar.close()


def _write_json(path: Path, data: dict, sort_keys: bool = True) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=sort_keys) + "\n")
