"""Training variations chosen actively: each next one where the surrogate is least sure of
its own best θ, against the paper's Latin hypercube.

Criterion: for a pool of candidate variations (an LHS of `pool` points, drawn afresh each
step), PerF fitted on the campaign so far answers θ̂(v) for each (its query, no trial), and
the GP's posterior standard deviation of the reward at (θ̂(v), v) measures how unsure the
surrogate is of the reward of the θ it would answer; the next training variation is the pool
point where that standard deviation is largest. The campaign starts from `n_initial` LHS variations (the same as the LHS
campaign of that size) and adds one variation at a time, each learned by the same BO as the
others (`learn_variation`, study `study_name_for(task, index)`, seed as in `run_campaign`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import optuna

from btmg_oc.errors import BtmgError
from btmg_oc.learn.bo import BOSettings, learn_variation, study_name_for
from btmg_oc.learn.campaign import run_campaign, variation_seed
from btmg_oc.learn.dataset import Dataset
from btmg_oc.learn.storage import open_storage
from btmg_oc.perf.methods import make_method
from btmg_oc.progress import progress_bar
from btmg_oc.seeds import SALT_POOL, derived_seed
from btmg_oc.tasks import get_task


def least_sure(perf, pool: np.ndarray, n_starts: int = 3, seed: int = 0) -> tuple[int, np.ndarray]:
    """Index of the pool variation (rows of `pool`, physical units) where the fitted PerF's
    GP is least sure of the reward of its answer θ̂(v), and each pool point's standard
    deviation there (reward units)."""
    std = np.empty(len(pool))
    for j, v in enumerate(pool):
        q = perf.query(v, n_starts=n_starts, seed=seed + j)
        std[j] = float(perf.predict_reward(q.theta, v, return_std=True)[1][0])
    return int(np.argmax(std)), std


def run_active_campaign(
    task: str,
    n_initial: int,
    n_total: int,
    settings: BOSettings,
    storage: str | Path,
    seed: int = 0,
    pool: int = 100,
    progress: bool = True,
) -> Dataset:
    """A campaign of `n_total` training variations in `storage`: `n_initial` by LHS (seed
    `seed`, learned by `run_campaign`), then one at a time where `least_sure` points, each
    learned to `settings.n_iterations` trials. Resumes: the variations already in `storage`
    are kept (their order is the choice order) and the next ones chosen from them."""
    if not (isinstance(n_initial, int) and 2 <= n_initial <= n_total):
        raise BtmgError(f"n_initial: expected an integer from 2 to n_total ({n_total}), got {n_initial!r}")
    task_obj = get_task(task)
    spec = task_obj.spec  # the studies' names and attributes: the task on its robot
    initial = task_obj.sample_variations(n_initial, "lhs", seed=seed)
    run_campaign(task_obj, initial, settings, storage=storage, executor="serial", seed=seed, progress=False)
    bar = progress_bar(enabled=progress, total=n_total - n_initial, desc=f"{spec} active variations")
    for index in range(n_initial, n_total):
        store = open_storage(str(storage))
        name = study_name_for(spec, index)
        existing = {s.study_name: s for s in optuna.get_all_study_summaries(store)}
        if name in existing and "variation" in existing[name].user_attrs:
            v = np.asarray(existing[name].user_attrs["variation"], dtype=float)  # chosen before an interruption
        else:
            perf = make_method("perf").fit(Dataset.from_storage(storage, task=spec))
            candidates = task_obj.sample_variations(pool, "lhs", seed=derived_seed(seed, index, SALT_POOL) % 2**31)
            best, _ = least_sure(perf, candidates, seed=seed)
            v = candidates[best]
        learn_variation(
            task_obj, v, settings, seed=variation_seed(seed, index), storage=store, study_name=name, index=index
        )
        bar.update(1)
    bar.close()
    return Dataset.from_storage(storage, task=spec)
