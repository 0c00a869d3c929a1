"""PerF+K: PerF's answer as the first of K robot trials on the new variation.

For a new variation v, PerF's query answers θ̂ with no trial. PerF+K spends K trials there:
the first are PerF's answer and its next-best distinct candidates (`PerF.candidates`: the
best point of each independent start of the query, best first), evaluated in that order as
the first trials of a constrained BO study on v (`learn_variation(..., enqueue=...)`); the GP
sampler proposes the rest of the K, seeing every trial so far. The answer is the best
feasible trial (the best overall where none was feasible), as for *Learned*, which runs the
same BO from scratch with 120 trials.

The prior knowledge is the surrogate's ranking of its candidates. How many of the K trials
go to candidates (`n_candidates`) was chosen by measurement (docs/results/README.md, "PerF+K").

One study per variation, named from v and the seed but not from K: with a `storage`, PerF+3,
PerF+5 and PerF+10 share it, and PerF+K reads the first K trials only (by evaluation index).
Since the k-th trial depends only on the trials before it (the sampler is seeded per
evaluation), the first K trials of a 10-trial study are exactly a K-trial study: a K = 10 run
holds the K = 3 and K = 5 answers, and running the three costs the trials of K = 10 alone.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import optuna
from optuna.trial import TrialState

from btmg_oc.errors import BtmgError
from btmg_oc.learn.bo import BOSettings, learn_variation
from btmg_oc.learn.dataset import Dataset
from btmg_oc.learn.method import AdaptationMethod, QueryResult
from btmg_oc.learn.storage import open_storage
from btmg_oc.perf.perf import PerF
from btmg_oc.seeds import SALT_PERFK_BO, derived_seed


class PerFK(AdaptationMethod):
    """PerF+K (`AdaptationMethod`): `fit(dataset)` fits PerF (`perf`, default the registry's
    "perf"); `query(v)` runs K trials on v (simulated episodes of the task, nominal) and
    answers the best feasible one.

    k: robot trials per query; n_candidates: how many of them are PerF's candidates (at most
    k are used; the GP sampler proposes the others); n_starts, seed: the PerF query's starts
    and seed (`query` arguments override them); storage: where the BO studies are kept (a
    journal path or an RDB URL; None: in memory); rollouts: rollouts per trial.
    """

    def __init__(
        self,
        k: int = 10,
        n_candidates: int = 3,
        perf: PerF | None = None,
        n_starts: int = 5,
        seed: int = 0,
        storage: str | Path | None = None,
        rollouts: int = 1,
    ) -> None:
        self.k = k
        self.n_candidates = n_candidates
        self.perf = perf
        self.n_starts = n_starts
        self.seed = seed
        self.storage = storage
        self.rollouts = rollouts

    def _check_settings(self) -> None:
        for name in ("k", "n_candidates", "n_starts", "rollouts"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1):
                raise BtmgError(f"{name}: expected a positive integer, got {value!r}")
        if self.perf is not None and not isinstance(self.perf, PerF):
            raise BtmgError(f"perf: expected a PerF (or None: the registry's 'perf'), got {type(self.perf).__name__}")

    def base_perf(self) -> PerF:
        """A fresh unfitted copy of the PerF this one wraps (`perf`, or the registry's "perf")."""
        if self.perf is not None:
            from sklearn.base import clone

            return clone(self.perf)
        return PerF(mode="paper", optimizer="lbfgs")  # the registry's "perf": PerF's own defaults

    def fit(self, dataset: Dataset) -> PerFK:
        self._check_settings()
        self._fit_spaces(dataset)
        self.perf_ = self.base_perf().fit(dataset)
        return self

    def set_perf_params(self, **params) -> PerFK:
        return self.set_params(perf=self.base_perf().set_params(**params))

    def fit_key(self) -> tuple:
        return self.base_perf().fit_key()  # its PerF's: it shares a fit with "perf"

    def perf_mode(self) -> str:
        return self.base_perf().mode

    def fitted_perf(self) -> PerF | None:
        return getattr(self, "perf_", None)

    def fit_like(self, fitted: PerF | PerFK) -> PerFK:
        """Take `fitted`'s models (a fitted PerF with this one's PerF fit settings, or a PerF+K
        holding one) instead of fitting them again. Returns self."""
        self._check_settings()
        self.perf_ = self.base_perf().fit_like(fitted)
        fitted = self.perf_
        for key in ("task_", "task_id_", "theta_names_", "variation_names_", "theta_bounds_", "variation_bounds_"):
            setattr(self, key, getattr(fitted, key))
        return self

    def study_name(self, v: np.ndarray, seed: int) -> str:
        """The BO study of v: the same for every K (the trials are shared)."""
        return f"perfk-{self.task_}-" + "-".join(f"{x:.6f}" for x in v) + f"-c{self.n_candidates}-s{seed}"

    def query(self, v, n_starts: int | None = None, seed: int | None = None, **_: object) -> QueryResult:
        """The best feasible of K trials on v: PerF's candidates first, then the GP sampler."""
        self._check_fitted()
        t0 = time.perf_counter()
        v = self._check_variation(v)
        n_starts = int(n_starts or self.n_starts)
        seed = self.seed if seed is None else int(seed)
        name = self.study_name(v, seed)
        storage = optuna.storages.InMemoryStorage() if self.storage is None else open_storage(str(self.storage))
        warm = self.perf_.candidates(v, self.n_candidates, n_starts=n_starts, seed=seed)
        query_time = time.perf_counter() - t0
        settings = BOSettings(self.k, len(warm), rollouts=self.rollouts)  # the default GP sampler
        learn_variation(
            self.resolve_task(),  # the fitted task on its robot (and Drake, on first use)
            v,
            settings,
            seed=derived_seed(seed, 0, SALT_PERFK_BO),
            storage=storage,
            study_name=name,
            enqueue=warm,
        )
        trials = first_trials(optuna.load_study(study_name=name, storage=storage), self.k)
        feasible = [t for t in trials if t.user_attrs.get("feasible")]
        best = max(feasible or trials, key=lambda t: (t.value, -t.user_attrs["index"]))
        theta = np.array([best.params[n] for n in self.theta_names_])
        trial_time = float(sum(t.user_attrs.get("wall_time_s", 0.0) for t in trials))
        reward = float(self.perf_.predict_reward(theta, v)[0])
        margin = float(self.perf_.margin(theta, v)[0])
        out = self._answer(theta, t0, f"perf+{self.k}", reward, margin > self.perf_.margin_threshold, margin)
        # The answer's time: PerF's query and the K trials' episodes (what a robot would spend).
        return QueryResult(out.theta, reward, out.predicted_feasible, margin, None, query_time + trial_time, out.method)


def first_trials(study: optuna.Study, k: int) -> list[optuna.trial.FrozenTrial]:
    """The finished trials of `study` with evaluation index < k, in index order."""
    trials = [
        t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.user_attrs.get("index", k) < k
    ]
    trials.sort(key=lambda t: t.user_attrs["index"])
    if len(trials) < k:
        raise BtmgError(f"study {study.study_name!r}: has {len(trials)} of the first {k} trials finished")
    return trials
