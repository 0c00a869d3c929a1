"""The *Learned* baseline: run the learning pipeline on the new variation itself (the paper's
upper reference, at the cost of a full BO study of simulated trials per query)."""

from __future__ import annotations

import time
from dataclasses import fields
from pathlib import Path

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.learn.bo import BOSettings, learn_variation
from btmg_oc.learn.campaign import run_campaign, study_wall_times
from btmg_oc.learn.dataset import Dataset
from btmg_oc.learn.method import AdaptationMethod, QueryResult
from btmg_oc.tasks.base import Task
from btmg_oc.tasks.registry import get_task


class Learned(AdaptationMethod):
    """`query(v)` learns θ for v by constrained BO and answers the best feasible θ found (the
    best overall where none is); `query_batch(V)` learns many variations as one campaign.

    n_iterations, n_startup, rollouts: the BO settings (`BOSettings`); seed: the campaign's
    seed; storage: where the studies are kept (a journal path or an RDB URL; None: in memory,
    `query` only); executor, workers, scheduler, progress: how `query_batch` runs its campaign
    (`run_campaign`); task: the task object (or name) to learn on, None: the fitted dataset's
    task by its identity (its robot and source). Its answers carry no prediction: Learned has no model.
    """

    def __init__(
        self,
        n_iterations: int = 120,
        n_startup: int = 10,
        seed: int = 0,
        storage: str | Path | None = None,
        rollouts: int = 1,
        executor: str = "serial",
        workers: int | None = None,
        scheduler: str | None = None,
        progress: bool = False,
        task: str | Task | None = None,
        bo: dict | None = None,
    ) -> None:
        self.n_iterations = n_iterations
        self.n_startup = n_startup
        self.seed = seed
        self.storage = storage
        self.rollouts = rollouts
        self.executor = executor
        self.workers = workers
        self.scheduler = scheduler
        self.progress = progress
        self.task = task
        self.bo = bo

    def settings(self) -> BOSettings:
        if self.bo is not None and not isinstance(self.bo, dict):
            raise BtmgError(f"bo: expected a table of BOSettings names (sampler, gp_warm_start, ...), got {self.bo!r}")
        extra = dict(self.bo or {})
        for key in ("n_iterations", "n_startup", "rollouts"):
            if key in extra:
                raise BtmgError(f"bo: {key!r} is Learned's own setting; expected it as Learned({key}=...)")
        known = {f.name for f in fields(BOSettings)}
        unknown = sorted(set(extra) - known)
        if unknown:
            raise BtmgError(f"bo: unknown key(s) {', '.join(unknown)}; expected keys from {', '.join(sorted(known))}")
        return BOSettings(self.n_iterations, min(self.n_startup, self.n_iterations), rollouts=self.rollouts, **extra)

    def fit(self, dataset: Dataset) -> Learned:
        """Keep the task and its spaces; Learned learns nothing from a campaign."""
        self.settings()  # bad settings fail here, before any query
        self._fit_spaces(dataset)
        return self

    def query(self, v, **_: object) -> QueryResult:
        t0 = time.perf_counter()
        v = self._check_variation(v)
        name = f"learned-{self.task_}-" + "-".join(f"{x:.5f}" for x in v) + f"-s{self.seed}"
        storage = None if self.storage is None else str(self.storage)
        result = learn_variation(self._task(), v, self.settings(), seed=self.seed, storage=storage, study_name=name)
        return self._answer(result.best_theta, t0, "learned")

    def _task(self) -> Task:
        """The task to learn on: `task` (an object, or a name or folder the caller gave), else
        the fitted dataset's task by its identity (robot and source: `resolve_task`)."""
        if self.task is None:
            return self.resolve_task()
        task = get_task(self.task)
        if task.spec != self.task_:
            raise BtmgError(f"task: {task.spec!r}, but Learned was fitted on a dataset of task {self.task_!r}")
        return task

    def query_batch(self, variations) -> list[QueryResult]:
        """θ for each row of `variations` (n, d_v), learned as one campaign in `storage` (study
        i named `study_name_for(task, i)`; resumed where it stopped). Each answer's wall time
        is its study's: the sum of its trials' durations, right across an interruption."""
        self._check_fitted()
        if self.storage is None:
            raise BtmgError("storage: Learned.query_batch needs a storage (a journal path or an RDB URL), got None")
        V = np.atleast_2d(np.asarray(variations, dtype=float))
        rows = [self._check_variation(v) for v in V]
        campaign = run_campaign(
            self._task(),
            rows,
            self.settings(),
            storage=self.storage,
            executor=self.executor,
            workers=self.workers,
            scheduler=self.scheduler,
            seed=self.seed,
            progress=self.progress,
        )
        times = study_wall_times(self.storage)
        # the campaign's own study names ("push@panda-v000": spec and index)
        return [
            QueryResult(r.best_theta, None, None, None, None, times[r.study_name], "learned")
            for r in campaign.variations
        ]
