"""Constrained Bayesian optimisation of θ for one variation (the paper's "RL pipeline").

One Optuna study per variation: maximise the episode reward with the feasibility as a
constraint, a few random start-up trials, then the GP sampler. Every trial keeps θ, v, reward,
feasible, the task's metrics and its wall time.

The constraint is stored as Optuna's samplers store a `constraints_func`'s values (the trial
system attribute "constraints", a list), which Optuna's samplers and optuna-dashboard both
read; a study begun with `trial.set_constraint`'s named key ("constraints:feasibility",
which optuna-dashboard 0.21 does not read) keeps that key, since Optuna's GP sampler refuses
a study whose trials name their constraints differently.

Determinism and resumption: the sampler of the k-th evaluation is made afresh with a seed
derived from (seed, k) and sees only the finished trials, and the episode seed is derived the
same way; so an interrupted study that is resumed proposes exactly what an uninterrupted one
would have. A trial left running by a killed process is marked failed and its evaluation
redone; no finished trial is ever repeated. A study has one runner at a time: the call that
(re)starts it takes it over, and an earlier runner still going (a Dask task whose client died
or whose worker the scheduler gave up on) stops before it finishes another trial, so no
evaluation index is finished twice.

The GP sampler (`sampler="gp-numpy"`, the default: `btmg_oc.learn.gp_sampler`, written on
Optuna's public sampler API): each ask fits two GPs (reward and feasibility) and optimises the
acquisition function. Two settings make it cheaper (figures in benchmarks/README.md): the
kernel fit starts from the kernel parameters fitted at the previous evaluation (`gp_warm_start`;
they are stored with that trial, so a resumed study starts its fit from the same point as an
uninterrupted one and proposes the same θ), and the acquisition optimiser scores
`gp_preliminary_samples` quasi-random candidates and refines the best `gp_local_searches`.
`sampler="gp"` is Optuna's own GPSampler, made with its public arguments only: it runs at
Optuna's own effort (2048 candidates, 10 local searches, tolerance 1e-4) and fits its kernels
afresh at every ask, since Optuna offers no argument for either; it refuses other values.

Concurrent trials (`concurrent_trials` = q > 1, for a variation with more cores than studies):
q episodes run at once on q worker processes, and each ask stands in for the trials still
running by their nearest finished neighbour (`believer_ask`). The schedule is fixed, so the
same seed gives the same trials: evaluation k is asked once evaluations up to k - q - 1 are
told (in index order), k - q ... k - 1 running or queued (one trial waits queued, so that no
worker process waits for an ask). A resumed study redoes the evaluations a killed run left
running with their θ and their stored kernel fits, so it asks what an uninterrupted run would
have; resume it with the same q (a study keeps its q).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable
from concurrent.futures import Executor, Future
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass

import numpy as np
import optuna
import threadpoolctl
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState

from btmg_oc.errors import BtmgError
from btmg_oc.learn.gp_sampler import NumpyGPSampler
from btmg_oc.learn.storage import open_storage
from btmg_oc.learn.workers import episode_pool, worker_task
from btmg_oc.logs import verbose
from btmg_oc.seeds import SALT_BO_EPISODE, SALT_SAMPLER, derived_seed
from btmg_oc.tasks.base import Task
from btmg_oc.tasks.registry import task_ref
from btmg_oc.validation import check_choice, check_rollouts

SAMPLERS = ("gp", "gp-numpy", "tpe", "random")
GP_SAMPLERS = ("gp", "gp-numpy")
_RUNNER = "btmg_oc:runner"  # study system attribute: the id of the call running the study now
_KERNELS = "btmg_oc:gp_kernels"  # trial system attribute: the kernel parameters its ask fitted
_CONSTRAINTS = "constraints"  # trial system attribute: Optuna's list of constraint values (<= 0: met)


# What each GP sampler runs at where a setting is left out (None): gp-numpy's defaults, and
# Optuna's GPSampler's own, the only values it takes (it has no argument for them).
_GP_EFFORT = ("gp_warm_start", "gp_preliminary_samples", "gp_local_searches", "gp_acquisition_tolerance")
_OWN_EFFORT = {"gp": (False, 2048, 10, 1e-4), "gp-numpy": (True, 512, 5, 1e-4)}


@dataclass(frozen=True)
class BOSettings:
    """n_iterations: evaluations per variation (paper: 120); n_startup: random ones first;
    sampler: "gp-numpy" (the default: `btmg_oc.learn.gp_sampler`, a constrained GP method on
    Optuna's public sampler API), "gp" (Optuna's GPSampler at its own settings), "tpe" or
    "random" (the baselines of the benchmark);
    rollouts: K, the rollouts each evaluation scores θ over (`Task.evaluate(..., rollouts=K)`:
    mean reward, feasible only if all are; 1: one episode). Kept with the study: a study is
    resumed only with its own K.
    gp_warm_start, gp_preliminary_samples, gp_local_searches, gp_acquisition_tolerance: the GP
    sampler's kernel-fit warm start and acquisition-optimiser effort (see the module
    docstring; the tolerance is the local searches' gradient tolerance). Left out (None), they
    take the sampler's own: True, 512, 5, 1e-4 for "gp-numpy"; "gp" takes only Optuna's own,
    False, 2048, 10, 1e-4.
    concurrent_trials: q, the evaluations of the study that run at once, each in its own
    worker process (1: one after another in this process; see the module docstring). Kept with
    the study: a study is resumed only with its own q. Start Python with OMP_NUM_THREADS=1 for
    it (the CLI sets it): this process's GP sampler would otherwise keep a second OpenMP thread
    busy, on a core that the episode processes need."""

    n_iterations: int = 120
    n_startup: int = 10
    sampler: str = "gp-numpy"
    rollouts: int = 1
    gp_warm_start: bool | None = None
    gp_preliminary_samples: int | None = None
    gp_local_searches: int | None = None
    gp_acquisition_tolerance: float | None = None
    concurrent_trials: int = 1

    def __post_init__(self) -> None:
        if not (isinstance(self.n_iterations, int) and self.n_iterations >= 1):
            raise BtmgError(f"n_iterations: expected a positive integer, got {self.n_iterations!r}")
        if not (isinstance(self.n_startup, int) and self.n_startup >= 1):
            raise BtmgError(f"n_startup: expected a positive integer, got {self.n_startup!r}")
        check_choice(self.sampler, SAMPLERS, "sampler")
        check_rollouts(self.rollouts)
        own = _OWN_EFFORT.get(self.sampler, _OWN_EFFORT["gp-numpy"])
        for name, value in zip(_GP_EFFORT, own):
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        if not isinstance(self.gp_warm_start, bool):
            raise BtmgError(f"gp_warm_start: expected True or False, got {self.gp_warm_start!r}")
        for name, least in (("gp_preliminary_samples", 1), ("gp_local_searches", 2), ("concurrent_trials", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                kind = "a positive integer" if least == 1 else f"an integer >= {least}"
                raise BtmgError(f"{name}: expected {kind}, got {value!r}")
        tol = self.gp_acquisition_tolerance
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (np.isfinite(tol) and tol > 0):
            raise BtmgError(f"gp_acquisition_tolerance: expected a positive number, got {tol!r}")
        if self.sampler == "gp":
            for name, value in zip(_GP_EFFORT, own):
                if getattr(self, name) != value:
                    raise BtmgError(
                        f"{name}: Optuna's GPSampler (sampler 'gp') takes no such setting and runs at {value!r}; "
                        f"got {getattr(self, name)!r} (sampler 'gp-numpy' takes it)"
                    )


@dataclass(frozen=True)
class VariationResult:
    """A learned variation: its study, its trials so far and the best feasible θ."""

    study_name: str
    variation: np.ndarray
    n_trials: int
    best_theta: np.ndarray
    best_reward: float
    best_feasible: bool  # False: no trial was feasible; best_theta is then the best overall
    n_feasible: int


def make_sampler(
    settings: BOSettings,
    seed: int,
    kernels: dict | None = None,
    threadpools: threadpoolctl.ThreadpoolController | None = None,
) -> optuna.samplers.BaseSampler:
    """The Optuna sampler of `settings.sampler`, seeded with `seed`. For "gp-numpy",
    `kernels` (what `fitted_kernels` read from the previous ask's sampler) is where its kernel
    fits start when `settings.gp_warm_start` (None: from its priors), and `threadpools` the
    controller it limits BLAS threads through."""
    if kernels is not None and kernels.get("sampler") != settings.sampler:
        kernels = None  # another sampler's fit (a study resumed with another sampler)
    if settings.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if settings.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=settings.n_startup)
    if settings.sampler == "gp":
        return optuna.samplers.GPSampler(seed=seed, n_startup_trials=settings.n_startup, deterministic_objective=False)
    return NumpyGPSampler(
        seed=seed,
        n_startup_trials=settings.n_startup,
        n_preliminary_samples=settings.gp_preliminary_samples,
        n_local_search=settings.gp_local_searches,
        tol=float(settings.gp_acquisition_tolerance),
        kernels=kernels if settings.gp_warm_start else None,
        threadpools=threadpools,
    )


def fitted_kernels(sampler: optuna.samplers.BaseSampler) -> dict | None:
    """The log-hyperparameters the "gp-numpy" sampler fitted in its last ask, as JSON-ready
    lists ({"objective": [[log lengths ..., log signal, log noise]], "constraints": [...] or
    None, "sampler": "gp-numpy"}); None when it fitted none (a start-up trial) or for another
    sampler."""
    if isinstance(sampler, NumpyGPSampler) and sampler.kernels_ is not None:
        return {**sampler.kernels_, "sampler": "gp-numpy"}
    return None


def _previous_kernels(study: optuna.Study, index: int) -> dict | None:
    """The kernels stored with the finished or running trial of evaluation `index` (None: none
    stored; a concurrent study's previous evaluation may still be running)."""
    if index < 0:
        return None
    for t in reversed(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.RUNNING))):
        if t.user_attrs.get("index") == index:
            return t.system_attrs.get(_KERNELS)
    return None


def as_settings(settings: object) -> BOSettings:
    if settings is None:
        return BOSettings()
    if not isinstance(settings, BOSettings):
        raise BtmgError(
            "settings: expected a BOSettings (n_iterations, n_startup, sampler, rollouts), "
            f"got {type(settings).__name__}"
        )
    return settings


def study_name_for(task: str, index: int) -> str:
    return f"{task}-v{index:03d}"


def _finished(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    return [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]


# Settings a study keeps: (field, what a mismatch says, filled with the stored and the asked value).
_KEPT = (
    ("rollouts", "its trials score {} rollout(s) per evaluation, not {}"),
    ("concurrent_trials", "its trials were asked {} at a time, not {}"),
)


def kept_settings_mismatch(name: str, attrs: dict, settings: BOSettings) -> BtmgError | None:
    """The error for resuming study `name` (its user attributes `attrs`) with `settings` whose
    rollouts or concurrent trials are not the study's own; None where they are, or where the
    study has no trial settings yet. A study written before a setting was kept ran with 1."""
    if "task" not in attrs:
        return None
    for field, what in _KEPT:
        stored, wanted = attrs.get(field, 1), getattr(settings, field)
        if stored != wanted:
            return BtmgError(
                f"study {name!r}: {what.format(stored, wanted)}; "
                f"resume it with {field}={stored} (--{field.replace('_', '-')} {stored}) or use another storage"
            )
    return None


def _write_study_attrs(
    study: optuna.Study, task: Task, v: np.ndarray, seed: int, settings: BOSettings, index: int | None
) -> None:
    """The study's own attributes (storage.STUDY_ATTRS, and `index` in a campaign), written
    before its first trial; on a resumed study, the ones a killed process left unwritten.
    "task" comes last: a study that has it has all the others."""
    name = study.study_name
    expected = {
        "index": None if index is None else int(index),
        "variation": v.tolist(),
        "variation_names": list(task.variation_space.names),
        "theta_names": list(task.parameter_space.names),
        "variation_bounds": task.variation_space.bounds.tolist(),
        "theta_bounds": task.parameter_space.bounds.tolist(),
        "seed": int(seed),
        "sampler": settings.sampler,
        "rollouts": int(settings.rollouts),
        "concurrent_trials": int(settings.concurrent_trials),
        # where the task came from ({spec, source, location}: datasets and models keep it)
        "task_id": task.identity.to_record(),
        "task": task.spec,  # with @ROBOT for a robot other than the default
    }
    attrs = study.user_attrs
    if "task" in attrs and attrs["task"] != task.spec:
        raise BtmgError(f"study {name!r}: belongs to task {attrs['task']!r}, not {task.spec!r}")
    mismatch = kept_settings_mismatch(name, attrs, settings)
    if mismatch is not None:
        raise mismatch
    if "variation" in attrs and not np.allclose(attrs["variation"], v):
        raise BtmgError(f"study {name!r}: already holds variation {attrs['variation']}, not {v.tolist()}")
    if index is not None and "index" in attrs and attrs["index"] != int(index):
        raise BtmgError(f"study {name!r}: already holds variation index {attrs['index']}, not {int(index)}")
    for key, value in expected.items():
        if key not in attrs and value is not None:
            study.set_user_attr(key, value)


def learn_variation(
    task: Task,
    variation: object,
    settings: BOSettings | None = None,
    seed: int = 0,
    storage: str | optuna.storages.BaseStorage | None = None,
    study_name: str | None = None,
    on_trial: Callable[[optuna.trial.FrozenTrial], None] | None = None,
    index: int | None = None,
    enqueue: np.ndarray | None = None,
    episodes: Executor | None = None,
) -> VariationResult:
    """Run (or resume) the BO study of one variation until it has `settings.n_iterations`
    finished trials (`settings` default: `BOSettings()`, 120 trials). `storage`: a journal
    path, an RDB URL, an opened storage, or None (in memory); `index`: the variation's place
    in a campaign (kept with the study); `enqueue`: θ rows (m, d_θ, physical units) that are
    the study's first m trials, in order (warm starts; the sampler proposes the rest).
    With `settings.concurrent_trials` > 1 the episodes run on worker processes that load the
    task again (`task_ref`: a task by name, from a folder, or of an importable class):
    `episodes`, an `episode_pool(task_ref(task), q)` that the caller keeps across studies
    (starting q processes and loading Drake in each takes seconds), or None: a pool of this
    call's own."""
    settings = as_settings(settings)
    v = task.check_variation(variation)
    if storage is None:
        storage = optuna.storages.InMemoryStorage()  # what create_study would make; the runner mark needs it
    elif not isinstance(storage, optuna.storages.BaseStorage):
        storage = open_storage(storage)
    name = study_name or f"{task.spec}-{'-'.join(f'{x:.4f}' for x in v)}"
    # Optuna logs every trial and the GP sampler's "already converged" notes: the progress
    # bars say what matters (`btmg-oc -v` lets them through).
    optuna.logging.set_verbosity(optuna.logging.INFO if verbose() else optuna.logging.ERROR)
    study = optuna.create_study(storage=storage, study_name=name, direction="maximize", load_if_exists=True)
    _write_study_attrs(study, task, v, seed, settings, index)
    # Take the study over, then fail its open trials. An earlier runner reads the mark between
    # its ask and its tell: either it told before the sweep (its trial is counted below), or
    # its trial is failed by the sweep (its tell raises), or it sees this mark and gives up.
    study_id = storage.get_study_id_from_name(name)
    runner = uuid.uuid4().hex
    storage.set_study_system_attr(study_id, _RUNNER, runner)
    space = task.parameter_space
    redo: dict[int, tuple[dict, dict | None]] = {}  # concurrent: evaluation index -> (θ, kernels)
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING, TrialState.WAITING)):
        # Left by a killed process (or a runner just taken over): its evaluation is redone below.
        if t.state == TrialState.RUNNING and "index" in t.user_attrs and t.params.keys() == set(space.names):
            redo[int(t.user_attrs["index"])] = (dict(t.params), t.system_attrs.get(_KERNELS))
        _fail_open_trial(study, storage, study_id, t)
    distributions = {p.name: FloatDistribution(p.lower, p.upper) for p in space.extrinsic}
    finished = _finished(study)
    done = len(finished)
    queued = [] if enqueue is None else [space.validate(row) for row in np.atleast_2d(np.asarray(enqueue, float))]
    named = bool(finished) and _CONSTRAINTS not in finished[0].system_attrs
    run = _Run(
        study,
        storage,
        study_id,
        runner,
        task,
        v,
        seed,
        settings,
        distributions,
        queued,
        redo,
        named,
        threadpoolctl.ThreadpoolController(),
    )
    if settings.concurrent_trials == 1:
        while done < settings.n_iterations:
            trial = run.ask(done)
            try:
                outcome = _evaluate(task, run.theta(trial), v, run.episode_seed(done), settings.rollouts)
            except Exception:  # the task's own code failed (its error names it): the trial too
                study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
                raise
            frozen = run.tell(trial, done, outcome)
            done += 1
            if on_trial is not None:
                on_trial(frozen)
    else:
        _run_concurrent(run, done, on_trial, episodes)
    return summarize_study(study, space.names)


def _fail_open_trial(
    study: optuna.Study, storage: optuna.storages.BaseStorage, study_id: int, trial: optuna.trial.FrozenTrial
) -> None:
    """Fail a trial left running or waiting by an earlier run. Optuna's `tell` refuses a waiting
    trial (θ enqueued by a run killed before its `ask`), so that one is failed in the storage."""
    if trial.state == TrialState.RUNNING:
        study.tell(trial.number, state=TrialState.FAIL, skip_if_finished=True)  # its runner may have just told it
        return
    try:
        trial_id = storage.get_trial_id_from_study_id_trial_number(study_id, trial.number)
        storage.set_trial_state_values(trial_id, TrialState.FAIL)
    except optuna.exceptions.UpdateFinishedTrialError:  # popped and finished by its runner meanwhile
        pass


@dataclass(frozen=True)
class _Outcome:
    """What a trial keeps of its evaluation (small, so that a worker process returns it)."""

    reward: float
    feasible: bool
    metrics: dict[str, float]
    failure_reason: object
    rollout_rewards: list[float] | None
    constraint: float
    wall_time: float  # s, the evaluation alone


def _evaluate(task: Task, theta: np.ndarray, v: np.ndarray, seed: int, rollouts: int) -> _Outcome:
    t0 = time.perf_counter()
    # K = 1 calls evaluate as before (a task overriding evaluate need not know rollouts).
    extra = {"rollouts": rollouts} if rollouts != 1 else {}
    result = task.evaluate(theta, v, seed=seed, **extra)
    wall = time.perf_counter() - t0
    return _Outcome(
        reward=float(result.reward),
        feasible=bool(result.feasible),
        metrics={k: float(x) for k, x in result.metrics.items()},
        failure_reason=result.failure_reason,
        rollout_rewards=[float(r) for r in result.rollout_rewards] if result.rollouts else None,
        constraint=float(task.rollout_constraint(result)),
        wall_time=wall,
    )


def _evaluate_in_worker(theta: np.ndarray, v: np.ndarray, seed: int, rollouts: int, spec: str) -> _Outcome:
    task = worker_task()
    if task.spec != spec:  # a caller's pool made for another task
        raise BtmgError(f"episodes: expected a pool of episode workers for task {spec!r}, got one for {task.spec!r}")
    return _evaluate(task, theta, v, seed, rollouts)


class _TakenOver(BtmgError):
    """Another run took the study over."""


@dataclass(frozen=True)
class _Run:
    """One runner's hold on a study: asks and tells evaluation k the same way in either mode."""

    study: optuna.Study
    storage: optuna.storages.BaseStorage
    study_id: int
    runner: str
    task: Task
    v: np.ndarray
    seed: int
    settings: BOSettings
    distributions: dict
    queued: list
    redo: dict
    named_constraint: bool  # the study's trials store the constraint under set_constraint's key
    threadpools: threadpoolctl.ThreadpoolController  # found once per run, for the samplers

    @property
    def warm(self) -> bool:
        return self.settings.sampler == "gp-numpy" and self.settings.gp_warm_start

    def ask(self, k: int, pending: tuple[int, ...] = ()) -> optuna.trial.Trial:
        """Evaluation k's trial: enqueued θ, a killed run's θ redone, or the sampler's
        (`pending`: the numbers of this run's running trials, which the sampler's believer
        stands in for)."""
        study, names = self.study, self.task.parameter_space.names
        kernels = _previous_kernels(study, k - 1) if self.warm else None
        sampler = make_sampler(self.settings, derived_seed(self.seed, k, SALT_SAMPLER), kernels, self.threadpools)
        redone = self.redo.get(k)
        if redone is not None:
            fixed = redone[0]
        elif k < len(self.queued):
            fixed = dict(zip(names, map(float, self.queued[k])))
        else:
            fixed = None
        liar = None
        if fixed is None and self.settings.concurrent_trials > 1 and self.settings.sampler in GP_SAMPLERS:
            liar = believer_ask(study, sampler, self.distributions, self.settings.n_startup, pending)
        # θ fixed by the liar's ask: the study's own ask samples nothing.
        study.sampler = sampler if liar is None else optuna.samplers.RandomSampler(0)
        fixed = fixed if liar is None else liar
        if fixed is not None:  # enqueued only now: the sweep of a resumed study fails any left waiting
            study.enqueue_trial(fixed, skip_if_exists=False)
        trial = study.ask(self.distributions)
        fitted = redone[1] if redone is not None else fitted_kernels(sampler) if self.warm else None
        if fitted is not None:
            trial_id = self.storage.get_trial_id_from_study_id_trial_number(self.study_id, trial.number)
            self.storage.set_trial_system_attr(trial_id, _KERNELS, fitted)
        if self.settings.concurrent_trials > 1:  # a resumed run finds its running trials by it
            trial.set_user_attr("index", k)
        return trial

    def theta(self, trial: optuna.trial.Trial) -> np.ndarray:
        return np.array([trial.params[n] for n in self.task.parameter_space.names])

    def episode_seed(self, k: int) -> int:
        return derived_seed(self.seed, k, SALT_BO_EPISODE) % (2**31)

    def taken_over(self) -> _TakenOver:
        return _TakenOver(f"study {self.study.study_name!r}: resumed by another run meanwhile; this run of it stops")

    def tell(self, trial: optuna.trial.Trial, k: int, outcome: _Outcome) -> optuna.trial.FrozenTrial:
        study = self.study
        if self.storage.get_study_system_attrs(self.study_id).get(_RUNNER) != self.runner:
            study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
            raise self.taken_over()
        try:
            trial.set_user_attr("feasible", outcome.feasible)
            trial.set_user_attr("metrics", outcome.metrics)
            trial.set_user_attr("wall_time_s", outcome.wall_time)
            trial.set_user_attr("index", k)
            trial.set_user_attr("failure_reason", outcome.failure_reason)
            if outcome.rollout_rewards is not None:
                trial.set_user_attr("rollout_rewards", outcome.rollout_rewards)
            if self.named_constraint:
                trial.set_constraint("feasibility", outcome.constraint)
            else:
                trial_id = self.storage.get_trial_id_from_study_id_trial_number(self.study_id, trial.number)
                self.storage.set_trial_system_attr(trial_id, _CONSTRAINTS, [outcome.constraint])
            return study.tell(trial, outcome.reward)
        except optuna.exceptions.UpdateFinishedTrialError:  # the new runner failed this trial
            raise self.taken_over() from None


def believer_ask(
    study: optuna.Study,
    sampler: optuna.samplers.BaseSampler,
    distributions: dict,
    n_startup: int,
    pending: tuple[int, ...] | None = None,
) -> dict | None:
    """The θ (a dict by name) that `sampler` proposes for `study` with each running trial stood
    in for by a finished one at its θ: a believer, its reward and constraint values those of the
    finished trial nearest to it in the unit box of `distributions` (a cheap stand-in for the
    GP's prediction there, so that the acquisition no longer pays for θ that close). The study
    itself is not changed (gp-numpy proposes from the trials directly, `NumpyGPSampler.propose`;
    another sampler asks a copy in memory). Optuna's own treatment of
    running trials, a q-batch expected improvement by quasi-Monte-Carlo, costs more per ask
    (`python -m benchmarks.learn --concurrent`), and a constant liar (the worst reward) makes
    the kernel fit slow. `pending`: the numbers of the running trials to stand in for (None:
    every running trial). None: nothing is running, or fewer than `n_startup` trials are
    finished (the GP sampler samples at random then)."""
    trials = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.RUNNING))
    done = [t for t in trials if t.state == TrialState.COMPLETE]
    running = [
        t
        for t in trials
        if t.state == TrialState.RUNNING
        and t.params.keys() == distributions.keys()
        and (pending is None or t.number in pending)
    ]
    if not running or len(done) < n_startup:
        return None
    names = list(distributions)
    lo = np.array([distributions[n].low for n in names])
    width = np.array([distributions[n].high - distributions[n].low for n in names])

    def unit(t: optuna.trial.FrozenTrial) -> np.ndarray:
        return (np.array([t.params[n] for n in names]) - lo) / width

    finished = np.array([unit(t) for t in done])
    believers = []
    for t in running:
        nearest = done[int(np.argmin(np.sum((finished - unit(t)) ** 2, axis=1)))]
        lie = {key: value for key, value in nearest.system_attrs.items() if key.startswith("constraints")}
        believers.append(
            optuna.trial.create_trial(
                params=t.params, distributions=t.distributions, value=nearest.value, system_attrs=lie
            )
        )
    if isinstance(sampler, NumpyGPSampler):  # the same proposal without copying every trial into a study
        return sampler.propose(done + believers, study.direction)
    shadow = optuna.create_study(direction=study.direction, sampler=sampler)
    shadow.add_trials(done + believers)
    return dict(shadow.ask(distributions).params)


def _run_concurrent(
    run: _Run,
    done: int,
    on_trial: Callable[[optuna.trial.FrozenTrial], None] | None,
    episodes: Executor | None = None,
) -> None:
    """Evaluations `done` ... n_iterations - 1, q at a time in q worker processes (`episodes`,
    else a pool of its own), on the fixed schedule of the module docstring: ask k once
    k - q - 1 is told; tell in index order."""
    q, n = run.settings.concurrent_trials, run.settings.n_iterations
    pending: dict[int, tuple[optuna.trial.Trial, Future]] = {}
    pool = episodes if episodes is not None else episode_pool(task_ref(run.task), min(q, n - done))
    try:
        asked = done
        for told in range(done, n):
            while asked < n and asked - told < q + 1:  # one queued ahead: no process waits for an ask
                trial = run.ask(asked, tuple(t.number for t, _ in pending.values()))
                future = pool.submit(
                    _evaluate_in_worker,
                    run.theta(trial),
                    run.v,
                    run.episode_seed(asked),
                    run.settings.rollouts,
                    run.task.spec,
                )
                pending[asked] = (trial, future)
                asked += 1
            trial, future = pending.pop(told)
            frozen = run.tell(trial, told, future.result())
            if on_trial is not None:
                on_trial(frozen)
    except _TakenOver:  # the run that took over redoes them; they must not linger as running
        for trial, _ in pending.values():
            run.study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
        raise
    finally:  # an interrupted run leaves its trials running: the rerun redoes them, with their θ
        if episodes is None:
            pool.shutdown(wait=True, cancel_futures=True)
        else:  # the caller's pool goes on: this run's queued episodes must not
            for _, future in pending.values():
                future.cancel()
            wait_futures([f for _, f in pending.values()])


def summarize_study(study: optuna.Study, theta_names) -> VariationResult:
    trials = _finished(study)
    if not trials:
        raise BtmgError(f"study {study.study_name!r}: has no finished trial")
    feasible = [t for t in trials if t.user_attrs.get("feasible")]
    pool = feasible or trials
    best = max(pool, key=lambda t: (t.value, -t.number))
    return VariationResult(
        study_name=study.study_name,
        variation=np.asarray(study.user_attrs["variation"], dtype=float),
        n_trials=len(trials),
        best_theta=np.array([best.params[n] for n in theta_names]),
        best_reward=float(best.value),
        best_feasible=bool(feasible),
        n_feasible=len(feasible),
    )
