"""The registry of adaptation methods (one table: name, factory, labels, fitted on a campaign or
not) and a fitted set of them kept in one file."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import import_module
from typing import TYPE_CHECKING

from btmg_oc.errors import BtmgError

if TYPE_CHECKING:  # annotations only: the registry itself loads no model code (a fast CLI)
    from btmg_oc.learn.dataset import Dataset
    from btmg_oc.learn.method import AdaptationMethod
    from btmg_oc.tasks.identity import TaskId

# The study's two PerF methods ("perf", "perf-smooth") and the PerF inside PerF+K take PerF's
# own defaults (mu "auto" = `btmg_oc.perf.perf.MU_AUTO` = 2*std, reward_cap "observed",
# margin_threshold 1, kappa_select 0, all measured by `python -m benchmarks.query_choice`:
# docs/perf_query.md), which are the one place to switch them. They act only at query time,
# so both methods share one fit.
# PerF+K: how many of its K trials on the new variation are PerF's candidates (the rest the
# GP sampler's), measured on the study's repetition 0 (docs/results/README.md, "PerF+K").
PERFK_CANDIDATES = 3
# The K of the registry's PerF+K methods ("perf+3", ...).
PERFK_TRIALS = (3, 5, 10)


# The factories import their method's module when called: the table (names, labels) is read
# by the CLI's parser and the report, which need neither scikit-learn, CasADi nor Drake.
def _learned() -> AdaptationMethod:
    from btmg_oc.learn.learned import Learned  # it imports the tasks (and Drake)

    return Learned()


def _perf(mode: str) -> Callable[[], AdaptationMethod]:
    def make() -> AdaptationMethod:
        from btmg_oc.perf.perf import PerF

        return PerF(mode=mode, optimizer="lbfgs")

    return make


# PerF as the paper writes it: L-BFGS from one initial estimate (here the θ* of the nearest
# training variation), the binary f̂ of the SVM's own boundary, the small penalty mu, no cap.
PERF_PAPER = {"n_starts": 0, "n_nearest": 1, "margin_threshold": 0.0, "reward_cap": None, "mu": "2*std"}


def _perf_paper() -> AdaptationMethod:
    from btmg_oc.perf.perf import PerF

    return PerF(mode="paper", optimizer="lbfgs", **PERF_PAPER)


def _perfk(k: int) -> Callable[[], AdaptationMethod]:
    def make() -> AdaptationMethod:
        from btmg_oc.perf.perfk import PerFK

        return PerFK(k=k, n_candidates=PERFK_CANDIDATES)

    return make


def _baseline(cls: str) -> Callable[[], AdaptationMethod]:
    return lambda: getattr(import_module("btmg_oc.perf.baselines"), cls)()


@dataclass(frozen=True)
class MethodSpec:
    """One adaptation method of the registry: its `name` (CLI and records), a `factory` of a
    fresh unfitted instance, its `label` (tables) and `short_label` (plot axes), and whether it
    is `fitted_on_campaign` (False: Learned, which runs BO per query instead), and the
    `robot_trials` each query spends on the new variation (0: a model-only answer), and whether
    a study's query settings (its `query_starts` and [perf] table) apply (`study_settings`;
    False: a method whose settings are its definition), and whether a query may choose its
    optimiser (`optimizer`: the PerF methods, L-BFGS or IPOPT), whether it is one of the
    paper's methods (`paper`: the study's default list), and the classes its fitted object is
    made of (`fitted_types`, "module.Class": a model file may rebuild these and no others)."""

    name: str
    factory: Callable[[], AdaptationMethod]
    label: str
    short_label: str
    fitted_on_campaign: bool = True
    robot_trials: int = 0
    study_settings: bool = True
    optimizer: bool = False
    paper: bool = False
    fitted_types: tuple[str, ...] = ()


# What the fitted methods are made of (`MethodSpec.fitted_types`): PerF keeps its models as
# kernel expansions (arrays: no scikit-learn object; its estimator settings, where given, are
# unfitted), Direct scikit-learn's GP with its kernel.
_GP_TYPES = (
    "sklearn.gaussian_process._gpr.GaussianProcessRegressor",
    "sklearn.gaussian_process.kernels.ConstantKernel",
    "sklearn.gaussian_process.kernels.Matern",
    "sklearn.gaussian_process.kernels.WhiteKernel",
    "sklearn.gaussian_process.kernels.Product",
    "sklearn.gaussian_process.kernels.Sum",
)
_PERF_TYPES = (
    "btmg_oc.perf.perf.PerF",
    "btmg_oc.perf.surrogate.PerfSurrogate",
    "btmg_oc.perf.surrogate.GPExpansion",
    "btmg_oc.perf.surrogate.SVMExpansion",
    # PerF's `reward_model` / `feasibility_model` settings, where given (unfitted: settings only)
    "btmg_oc.perf.models.RewardGP",
    "btmg_oc.perf.models.FeasibilitySVM",
)

# The registry, in the order of every table and plot.
METHODS: tuple[MethodSpec, ...] = (
    # BO on the queried variation itself (a full study of simulated trials per query).
    MethodSpec("learned", _learned, "Learned", "Learned", fitted_on_campaign=False, paper=True),
    MethodSpec("perf", _perf("paper"), "PerF", "PerF", optimizer=True, paper=True, fitted_types=_PERF_TYPES),
    MethodSpec(
        "perf-paper",
        _perf_paper,
        "PerF (paper's recipe)",
        "PerF-P",
        study_settings=False,
        optimizer=True,
        fitted_types=_PERF_TYPES,
    ),
    # The smooth surrogate (sigmoid of the SVM margin), by L-BFGS, without the LCB term: on a
    # 2400-point campaign IPOPT with exact Hessians took up to 166 s per query (kappa=0) and
    # the O(n^2) GP standard deviation about a minute per start (measured); both stay options.
    MethodSpec(
        "perf-smooth", _perf("smooth"), "PerF (smooth)", "PerF-S", optimizer=True, paper=True, fitted_types=_PERF_TYPES
    ),
    MethodSpec(
        "direct",
        _baseline("Direct"),
        "Direct",
        "Direct",
        paper=True,
        fitted_types=("btmg_oc.perf.baselines.Direct", *_GP_TYPES),
    ),
    MethodSpec(
        "nn",
        _baseline("NearestNeighbor"),
        "Nearest Neighbor",
        "NN",
        paper=True,
        fitted_types=("btmg_oc.perf.baselines.NearestNeighbor",),
    ),
    MethodSpec(
        "single",
        _baseline("SinglePolicy"),
        "Single Policy",
        "Single",
        paper=True,
        fitted_types=("btmg_oc.perf.baselines.SinglePolicy",),
    ),
    # PerF's candidates as the first of K trials of a BO on the new variation (perf/perfk.py).
    *(
        MethodSpec(
            f"perf+{k}",
            _perfk(k),
            f"PerF+{k}",
            f"PerF+{k}",
            robot_trials=k,
            fitted_types=("btmg_oc.perf.perfk.PerFK", *_PERF_TYPES),
        )
        for k in PERFK_TRIALS
    ),
)
METHOD_NAMES = tuple(m.name for m in METHODS)
# The paper's methods (the study's default): those without a trial on the new variation, and Learned.
PAPER_METHODS = tuple(m.name for m in METHODS if m.paper)
# The classes a model file may rebuild: every method's fitted classes and the set holding them.
FITTED_TYPES: frozenset[str] = frozenset(
    {"btmg_oc.perf.methods.MethodSet", *(t for m in METHODS for t in m.fitted_types)}
)
# Fitted on a campaign and answering with no trial (`btmg-oc fit --method all`).
CAMPAIGN_METHODS = tuple(m.name for m in METHODS if m.fitted_on_campaign and m.robot_trials == 0)
METHOD_LABELS = {m.name: m.label for m in METHODS}
SHORT_LABELS = {m.name: m.short_label for m in METHODS}


def method_spec(name: str) -> MethodSpec:
    for spec in METHODS:
        if spec.name == name:
            return spec
    raise BtmgError(f"method: expected one of {', '.join(METHOD_NAMES)}, got {name!r}")


def make_method(name: str) -> AdaptationMethod:
    """A fresh unfitted instance of the method `name`."""
    return method_spec(name).factory()


@dataclass
class MethodSet:
    """Fitted methods of one task, by name, with their training times (s). A method in
    `shared` took its fitted models from the method named there (PerF variants that differ
    only in their query settings); its fit time is that method's."""

    task_: str
    models: dict[str, AdaptationMethod] = field(default_factory=dict)
    fit_times: dict[str, float] = field(default_factory=dict)
    n_train: int = 0
    shared: dict[str, str] = field(default_factory=dict)
    task_id_: dict | None = None  # the task's identity record ({spec, source, location})
    # θ's units by name, from the task at fit time (a query prints them without loading it)
    units: dict[str, str] = field(default_factory=dict)

    def task_identity(self) -> TaskId:
        """The task's identity (`TaskId`; source None for a set fitted before it)."""
        from btmg_oc.tasks.identity import TaskId

        return TaskId.from_record(self.task_id_ or self.task_, "model task")

    def resolve_task(self, problems_dirs=None):
        """The set's task, looked up among the enabled sources (never from a recorded path)."""
        from btmg_oc.tasks.registry import resolve_task

        return resolve_task(self.task_identity(), problems_dirs, where=f"model of task {self.task_!r}")

    def notes(self) -> list[str]:
        """What a user should know of the fits, one line each (in place of library warnings)."""
        out = []
        for name, model in self.models.items():
            short = getattr(model, "short_scales_", ())
            if short:
                out.append(
                    f"{name}: θ* changes between neighbouring training variations faster than its GP follows "
                    f"along {', '.join(short)} (length scale at its lower bound), so between them it answers "
                    "close to the mean θ*"
                )
        return out

    def get(self, name: str) -> AdaptationMethod:
        if name not in self.models:
            raise BtmgError(f"method: expected one of the fitted methods {', '.join(self.models)}, got {name!r}")
        return self.models[name]


def fit_methods(
    dataset: Dataset,
    names: list[str] | tuple[str, ...] = CAMPAIGN_METHODS,
    params: dict | None = None,
    units: dict[str, str] | None = None,
) -> MethodSet:
    """Fit each named method on `dataset`; PerF variants with the same fit settings ("perf"
    and "perf-smooth", and the PerF inside "perf+K") are fitted once and share the models.
    `params`: method name -> PerF settings (PerF's names, e.g. margin_threshold) set on that
    method over the registry's; for a PerF+K, on the PerF inside it. `units`: θ's units by
    name (the task's parameter space), kept with the set."""
    out = MethodSet(
        dataset.task, n_train=len(dataset.table), task_id_=dataset.identity.to_record(), units=dict(units or {})
    )
    for name in names:
        model = make_method(name)
        given = (params or {}).get(name)
        if given:
            model.set_perf_params(**given)
        key = model.fit_key()
        twin = None
        if key is not None:  # the first method fitted with the same key lends its models
            twin = next((n for n, m in out.models.items() if n not in out.shared and m.fit_key() == key), None)
        if twin is not None:
            out.models[name] = model.fit_like(out.models[twin])
            out.fit_times[name] = out.fit_times[twin]
            out.shared[name] = twin
            continue
        t0 = time.perf_counter()
        out.models[name] = model.fit(dataset)
        out.fit_times[name] = time.perf_counter() - t0
    return out
