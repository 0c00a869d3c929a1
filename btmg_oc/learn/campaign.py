"""Campaigns: one BO study per training variation, all in one persistent storage, run on
local processes, a Dask cluster, or in this process; with progress bars; resumable."""

from __future__ import annotations

import numbers
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from contextlib import nullcontext
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import optuna
from optuna.trial import TrialState
from tqdm import tqdm

from btmg_oc.errors import BtmgError
from btmg_oc.learn.bo import (
    BOSettings,
    VariationResult,
    as_settings,
    kept_settings_mismatch,
    learn_variation,
    study_name_for,
)
from btmg_oc.learn.storage import campaign_lock, is_storage_error, open_storage, storage_failure
from btmg_oc.learn.workers import (
    episode_pool,
    exit_if_orphaned,
    local_worker_init,
    one_thread_per_worker,
)
from btmg_oc.progress import progress_bar
from btmg_oc.seeds import SALT_VARIATION, derived_seed
from btmg_oc.tasks.base import Task
from btmg_oc.tasks.identity import TaskId
from btmg_oc.tasks.registry import TaskRef, get_task, task_ref
from btmg_oc.validation import check_choice

EXECUTORS = ("local", "dask", "serial")


@dataclass(frozen=True)
class CampaignResult:
    """The learned variations of a campaign, in the order given; `task` the task's spec
    ("push@panda"), `task_id` its identity."""

    task: str
    storage: str
    variations: tuple[VariationResult, ...]
    wall_time: float  # s
    task_id: TaskId | None = None


def variation_seed(seed: int, index: int) -> int:
    """The BO seed of variation `index` of a campaign with seed `seed`."""
    return derived_seed(seed, index, SALT_VARIATION)


def _learn_job(
    task_source: str | Task | TaskRef,
    storage: str,
    index: int,
    variation: list[float],
    settings: BOSettings,
    seed: int,
    on_trial: Callable[[optuna.trial.FrozenTrial], None] | None = None,
    episodes: Executor | None = None,
) -> VariationResult:
    """One variation's study, run to completion (in a worker process, or in this one). A
    storage library's error leaves as a `StorageFailure`, which names its innermost cause
    across the process boundary. `episodes`: the concurrent trials' episode pool, kept across
    the campaign's studies (the serial executor's; None: each study starts its own)."""
    task = task_source.load() if isinstance(task_source, TaskRef) else get_task(task_source)
    try:
        return learn_variation(
            task,
            variation,
            settings,
            seed=variation_seed(seed, index),
            storage=storage,
            study_name=study_name_for(task.spec, index),  # "push@panda-v000": the robot is part of it
            index=index,
            on_trial=on_trial if on_trial is not None else exit_if_orphaned,
            episodes=episodes,
        )
    except Exception as exc:
        if is_storage_error(exc):
            raise storage_failure(exc) from exc
        raise


class _Progress:
    """Overall and per-variation progress bars (trials, trials per second, ETA, best feasible
    reward and feasible trials so far), polled from the storage: works for any executor. The
    serial executor polls after every trial, the others every second."""

    def __init__(self, storage: str, task: str, n_variations: int, n_iterations: int, enabled: bool) -> None:
        self.enabled = enabled
        if not enabled:
            return
        self.storage = open_storage(storage)
        self.names = [study_name_for(task, i) for i in range(n_variations)]
        self.n_iterations = n_iterations
        self.done: dict[str, tuple[int, int, float]] = {}  # finished studies: (trials, feasible, best feasible)
        self.counts = {
            name: n for name, (n, _, _) in self._stats().items()
        }  # trials already there (a resumed campaign)
        # `initial`: the rates and ETAs count only the trials run now.
        self.total = progress_bar(
            total=n_variations * n_iterations,
            initial=sum(self.counts.values()),
            desc=f"{task} campaign",
            unit="trial",
            position=0,
        )
        self.bars: dict[str, tqdm] = {}

    def _stats(self) -> dict[str, tuple[int, int, float]]:
        existing = {s.study_name for s in optuna.get_all_study_summaries(self.storage, include_best_trial=False)}
        out = {}
        for name in self.names:
            if name in self.done:
                out[name] = self.done[name]
                continue
            if name not in existing:
                out[name] = (0, 0, -np.inf)
                continue
            trials = optuna.load_study(study_name=name, storage=self.storage).get_trials(
                deepcopy=False, states=(TrialState.COMPLETE,)
            )
            feas = [t.value for t in trials if t.user_attrs.get("feasible")]
            out[name] = (len(trials), len(feas), max(feas, default=-np.inf))
            if len(trials) >= self.n_iterations:  # no more trials this run
                self.done[name] = out[name]
        return out

    def poll(self) -> None:
        if not self.enabled:
            return
        stats = self._stats()
        for name, (n, n_feas, v_best) in stats.items():
            if n != self.counts[name]:
                self.total.update(n - self.counts[name])
                self.counts[name] = n
            if 0 < n < self.n_iterations or (n >= self.n_iterations and name in self.bars):
                bar = self.bars.get(name)
                new = bar is None
                if new:
                    # initial=n: its rate counts from now (the trial that made it appear took unknown time).
                    bar = self.bars[name] = progress_bar(
                        terminal_only=True,  # on a log, the campaign's line says enough
                        total=self.n_iterations,
                        initial=n,
                        desc=name,
                        unit="trial",
                        position=len(self.bars) + 1,
                        leave=False,
                    )
                bar.set_postfix(best_feasible=f"{v_best:.1f}", feasible=n_feas, refresh=False)
                moved = n != bar.n
                bar.update(n - bar.n)
                finished = n >= self.n_iterations
                if new or moved or finished:
                    # tqdm skips a redraw within 0.1 s of the last one, and fast trials come faster:
                    # every count polled is drawn (the polls are at most one a trial or a second).
                    bar.refresh()
                if finished:
                    bar.close()
                    del self.bars[name]
        best = max((b for _, _, b in stats.values()), default=-np.inf)
        # refresh=False: on a log a forced redraw would be a line per poll (it ignores the interval)
        total_feasible = sum(f for _, f, _ in stats.values())
        self.total.set_postfix(best_feasible=f"{best:.1f}", feasible=total_feasible, refresh=False)

    def close(self) -> None:
        if self.enabled:
            self.poll()
            for bar in self.bars.values():
                bar.close()
            self.total.close()


def run_campaign(
    task: str | Task,
    variations: Sequence[Sequence[float]] | np.ndarray,
    settings: BOSettings | None = None,
    storage: str | Path = "campaign.journal",
    executor: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
    seed: int = 0,
    progress: bool = True,
) -> CampaignResult:
    """Learn every variation (rows of `variations`) with its own BO study in `storage`, each
    to `settings.n_iterations` finished trials (`settings` default: `BOSettings()`).

    executor: "local" (processes; `workers`, default the number of cores divided by
    `settings.concurrent_trials`), "dask" (the cluster at `scheduler`, or an in-process
    LocalCluster of `workers` processes when None), or "serial" (this process). With
    `settings.concurrent_trials` = q > 1 each study also runs its episodes on q processes of its
    own (not on Dask, whose worker processes cannot start processes). Rerunning the same call
    continues unfinished studies and leaves finished trials alone; the results are the same as an uninterrupted run's.
    `settings.rollouts` (K) scores every trial over K rollouts; a storage whose studies were
    run with another K is refused. `task`: a task name (or folder) or a `Task` object; worker
    processes load it again from its `task_ref`.
    """
    check_choice(executor, EXECUTORS, "executor")
    settings = as_settings(settings)
    if executor == "dask" and settings.concurrent_trials > 1:
        raise BtmgError(
            f"concurrent_trials: expected 1 on executor 'dask' (its worker processes cannot start the "
            f"episode processes), got {settings.concurrent_trials}; use executor 'local' or 'serial'"
        )
    if workers is None:  # each study's concurrent trials take processes of their own
        workers = max(1, (os.cpu_count() or 1) // settings.concurrent_trials)
    elif isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1:
        raise BtmgError(f"workers: expected a positive integer (or None: the number of cores), got {workers!r}")
    workers = int(workers)
    task_obj = get_task(task)
    task_id = task_obj.identity
    spec = task_id.spec  # the studies' names and attributes: the task on its robot
    V = np.atleast_2d(np.asarray(variations, dtype=float))
    if V.shape[0] < 1 or V.shape[1] != task_obj.variation_space.dim:
        raise BtmgError(
            f"variations: expected rows of {task_obj.variation_space.dim} values "
            f"({', '.join(task_obj.variation_space.names)}), got shape {V.shape}"
        )
    rows = [task_obj.check_variation(v).tolist() for v in V]
    storage = str(storage)
    _check_resumable(
        open_storage(storage), spec, len(rows), settings
    )  # validates the path or URL before any worker starts
    # The task itself in this process, else its reference (robot and source included), which
    # each worker process loads again: never its bare name, which would be the default robot.
    source = task_obj if executor == "serial" else task_ref(task_obj)
    jobs = [(source, storage, i, v, settings, seed) for i, v in enumerate(rows)]
    t0 = time.perf_counter()
    with campaign_lock(storage):
        results = _run_jobs(
            jobs, executor, workers, scheduler, _Progress(storage, spec, len(rows), settings.n_iterations, progress)
        )
    return CampaignResult(spec, storage, tuple(results), time.perf_counter() - t0, task_id)


def _run_jobs(jobs: list, executor: str, workers: int, scheduler: str | None, bars: _Progress) -> list[VariationResult]:
    """Run the campaign's jobs on the executor, the progress bars polled meanwhile."""
    try:
        if executor == "serial":
            results = []
            source, settings = jobs[0][0], jobs[0][4]  # the same in every job
            q = settings.concurrent_trials
            # One episode pool for every study's concurrent trials.
            with episode_pool(task_ref(source), q) if q > 1 else nullcontext() as episodes:
                for job in jobs:  # the bars move with every trial
                    results.append(_learn_job(*job, on_trial=lambda _trial: bars.poll(), episodes=episodes))
                    bars.poll()
        elif executor == "local":
            with ProcessPoolExecutor(
                max_workers=min(workers, len(jobs)),
                mp_context=get_context("spawn"),
                initializer=local_worker_init,
                initargs=(os.getpid(),),
            ) as pool:
                futures = [pool.submit(_learn_job, *job) for job in jobs]
                while wait_futures(futures, timeout=1.0).not_done:
                    bars.poll()
                results = [f.result() for f in futures]
        else:
            results = _run_dask(jobs, scheduler, workers, bars)
    finally:
        bars.close()
    return results


def _check_resumable(store, task: str, n: int, settings: BOSettings) -> None:
    """Refuse at once (not in a worker) to continue a study of this campaign that scored
    another number of rollouts per trial, or ran another number of trials at once
    (`learn_variation` checks both again)."""
    names = {study_name_for(task, i) for i in range(n)}
    for summary in optuna.get_all_study_summaries(store, include_best_trial=False):
        if summary.study_name in names:
            mismatch = kept_settings_mismatch(summary.study_name, summary.user_attrs, settings)
            if mismatch is not None:
                raise mismatch


def _run_dask(jobs, scheduler: str | None, workers: int, bars: _Progress) -> list[VariationResult]:
    from distributed import Client, LocalCluster, wait

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        )
        client = Client(cluster)
        client.run(one_thread_per_worker)
    else:
        try:
            client = Client(scheduler, timeout=10)
        except OSError as exc:
            raise BtmgError(f"scheduler: cannot reach the Dask scheduler at {scheduler!r}: {exc}") from None
    try:
        # pure=False: every job is a distinct piece of work even with equal arguments.
        futures = [client.submit(_learn_job, *job, pure=False, key=f"learn-{job[2]}-{time.time_ns()}") for job in jobs]
        while True:
            try:
                wait(futures, timeout=1.0)
                break
            except TimeoutError:  # distributed's wait raises when the timeout passes
                bars.poll()
        return client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def study_wall_times(storage: str | Path | optuna.storages.BaseStorage) -> dict[str, float]:
    """Wall time (s) of each BO study in `storage`: the sum of its finished trials' durations
    (sampling and simulation), which stays right across an interruption."""
    store = storage if isinstance(storage, optuna.storages.BaseStorage) else open_storage(storage, create=False)
    times = {}
    for summary in optuna.get_all_study_summaries(store, include_best_trial=False):
        trials = optuna.load_study(study_name=summary.study_name, storage=store).get_trials(
            deepcopy=False, states=(TrialState.COMPLETE,)
        )
        times[summary.study_name] = float(sum((t.datetime_complete - t.datetime_start).total_seconds() for t in trials))
    return times
