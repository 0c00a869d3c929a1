"""The study's settings (paper section V), read from a TOML or YAML file.

A config file holds the keys of `StudyConfig` at its top level, for example::

    tasks = ["obstacle", "push"]
    repetitions = 5
    seed = 0
    n_train = 20
    n_test = 20
    n_iterations = 120
    methods = ["learned", "perf", "perf-smooth", "direct", "nn", "single"]  # and "perf+3", ...
    settings = ["nominal", "reality"]
    rollouts = 1

    [bo]                        # the GP sampler of every BO (training campaigns and Learned)
    gp_warm_start = true
    gp_preliminary_samples = 512
    gp_local_searches = 5
    gp_acquisition_tolerance = 1e-4

    [perf]                      # query settings of the study's PerF methods (PerF's own names)
    margin_threshold = 1.0
    reward_cap = "observed"     # "off": no cap (TOML has no null)

    [select]                    # chosen per repetition on its training campaign (selection.py)
    folds = 5
    margin_threshold = [1.0, 0.0]
    n_nearest = [3, 10]

Any key left out takes the paper's value below; an unknown key, a wrong type or a value out
of range is refused with the key's name and the expected form.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from btmg_oc.errors import BtmgError
from btmg_oc.limits import MAX_ROLLOUTS
from btmg_oc.perf.methods import METHOD_NAMES, PAPER_METHODS
from btmg_oc.tasks.registry import available_tasks

# "nominal": the simulation the policies were learned in; "reality": the task's shifted one.
# A study's settings may name any other shift a task defines ([shift.NAME] in its config,
# e.g. the partial shifts "reality-no-geometry", "reality-no-com"); checked against the tasks
# when the study starts (`btmg_oc.study.protocol.task_settings`).
STUDY_SETTINGS = ("nominal", "reality")
# The paper's two tasks, the default; any task of `problems/` can be studied.
PAPER_TASKS = ("obstacle", "push")
# The BO settings a study config may set in its [bo] table (`BOSettings`' names); the study's
# own keys set the rest (n_iterations, n_startup, rollouts). Concurrent trials are not among
# them: the campaigns already run one variation per worker.
BO_KEYS = ("sampler", "gp_warm_start", "gp_preliminary_samples", "gp_local_searches", "gp_acquisition_tolerance")
# The PerF query settings a study config may set in its [perf] table (PerF's names). The
# study's `query_starts` is PerF's n_starts, its methods choose mode and optimiser.
PERF_KEYS = ("mu", "tau", "kappa", "kappa_select", "kappa_refine", "reward_cap", "margin_threshold", "n_nearest")
# The [select] table: `folds` and, for some of `PERF_KEYS`, a list of candidate values; the
# study then chooses each repetition's query settings among them on its training campaign
# alone (`btmg_oc.study.selection`). Empty: the [perf] values as they are.
SELECT_FOLDS = 5
# The keys that decide the campaigns (the BO runs on the training and test variations): a run
# folder keeps them for good. The others decide only the fits, queries and episodes, and are
# kept once the first episode is recorded.
CAMPAIGN_KEYS = (
    "tasks",
    "repetitions",
    "seed",
    "n_train",
    "n_test",
    "n_iterations",
    "n_startup",
    "learned_iterations",
    "rollouts",
    "bo",
)


@dataclass(frozen=True)
class StudyConfig:
    """tasks: problems to study; repetitions with seeds seed, seed + 1, ...; n_train training
    variations (LHS) learned by BO with n_iterations trials each (n_startup random first);
    n_test test variations away from the training ones; methods and settings compared;
    learned_iterations: BO trials of the *Learned* baseline per test variation (None: as
    n_iterations); query_starts: multi-starts of each PerF query; rollouts: K, the rollouts
    every θ is scored over (the training campaigns, Learned's BO, and each answer's episode
    in each setting: `Task.evaluate(..., rollouts=K)`; 1: one episode)."""

    tasks: tuple[str, ...] = PAPER_TASKS
    repetitions: int = 5
    seed: int = 0
    n_train: int = 20
    n_test: int = 20
    n_iterations: int = 120
    n_startup: int = 10
    learned_iterations: int | None = None
    methods: tuple[str, ...] = PAPER_METHODS
    settings: tuple[str, ...] = STUDY_SETTINGS
    query_starts: int = 5
    rollouts: int = 1
    bo: Mapping[str, object] = field(default_factory=dict)
    perf: Mapping[str, object] = field(default_factory=dict)
    select: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("repetitions", "n_train", "n_test", "n_iterations", "n_startup", "query_starts", "rollouts"):
            _positive_int(name, getattr(self, name))
        if self.rollouts > MAX_ROLLOUTS:
            raise BtmgError(f"rollouts: expected an integer in [1, {MAX_ROLLOUTS}] (MAX_ROLLOUTS), got {self.rollouts}")
        if self.learned_iterations is not None:
            _positive_int("learned_iterations", self.learned_iterations)
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise BtmgError(f"seed: expected a non-negative integer, got {self.seed!r}")
        # A task may name its robot, TASK@ROBOT ("push@panda"); its TASK part is checked here.
        _choices("tasks", self.tasks, tuple(available_tasks()), name_of=lambda t: t.partition("@")[0])
        _choices("methods", self.methods, METHOD_NAMES)
        _setting_names(self.settings)
        if self.n_train < 2 and any(m == "direct" or m.startswith("perf") for m in self.methods):
            raise BtmgError(
                f"n_train: expected at least 2 training variations to fit PerF and Direct, got {self.n_train}"
            )
        # Every BO and query setting explicit, so that study.json names all that decided the numbers.
        object.__setattr__(self, "bo", _full_bo(self.bo))
        object.__setattr__(self, "perf", _full_perf(self.perf))
        object.__setattr__(self, "select", _full_select(self.select, self.perf, self.n_train))

    @property
    def select_grid(self) -> dict[str, list]:
        """The [select] table's candidate values (PerF setting -> list), without `folds`."""
        return {k: list(v) for k, v in self.select.items() if k != "folds"}

    def bo_settings(self, n_iterations: int | None = None):
        """The `BOSettings` of the study's campaigns (`n_iterations`: None, the training ones')."""
        from btmg_oc.learn.bo import BOSettings

        n = self.n_iterations if n_iterations is None else n_iterations
        return BOSettings(n, min(self.n_startup, n), rollouts=self.rollouts, **self.bo)

    @property
    def bo_iterations_learned(self) -> int:
        return self.learned_iterations or self.n_iterations

    def repetition_seed(self, repetition: int) -> int:
        return self.seed + repetition

    def with_tasks(self, tasks: tuple[str, ...]) -> StudyConfig:
        return StudyConfig(**{**asdict(self), "tasks": tuple(tasks)})

    def with_robot(self, robot: str) -> StudyConfig:
        """The same study with every task on `robot` ("push" -> "push@panda")."""
        return self.with_tasks(tuple(f"{t.partition('@')[0]}@{robot}" for t in self.tasks))

    def with_methods(self, methods: tuple[str, ...]) -> StudyConfig:
        return StudyConfig(**{**asdict(self), "methods": tuple(methods)})

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    def campaign_dict(self) -> dict:
        """The settings that decide the campaigns (`CAMPAIGN_KEYS`)."""
        return {k: v for k, v in self.to_dict().items() if k in CAMPAIGN_KEYS}


def _table(name: str, values: object, keys: tuple[str, ...]) -> dict:
    if not isinstance(values, Mapping):
        raise BtmgError(f"{name}: expected a table of settings ({', '.join(keys)}), got {values!r}")
    unknown = sorted(set(values) - set(keys))
    if unknown:
        raise BtmgError(f"{name}: unknown key(s) {', '.join(unknown)}; expected keys from {', '.join(keys)}")
    return dict(values)


def _full_bo(values: object) -> dict:
    """The [bo] table with every key of `BO_KEYS`, checked by `BOSettings` (its messages name the key)."""
    from btmg_oc.learn.bo import BOSettings

    settings = BOSettings(**_table("bo", values, BO_KEYS))
    return {k: getattr(settings, k) for k in BO_KEYS}


_OFF_KEYS = ("reward_cap", "kappa_refine")


def _full_perf(values: object) -> dict:
    """The [perf] table with every key of `PERF_KEYS`, checked by `PerF`'s own query check."""
    from btmg_oc.perf.perf import PerF

    given = _table("perf", values, PERF_KEYS)
    # TOML has no null: "off" stands for None (no cap; no refinement).
    given = {k: (None if k in _OFF_KEYS and v == "off" else v) for k, v in given.items()}
    model = PerF(**given)
    model.check_query_settings()
    return {k: getattr(model, k) for k in PERF_KEYS}


def _full_select(values: object, perf: dict, n_train: int) -> dict:
    """The [select] table checked: `folds` (default `SELECT_FOLDS`, at most n_train) and
    non-empty lists of values each of which `PerF` accepts for its key."""
    table = _table("select", values, ("folds", *PERF_KEYS))
    grid = {k: v for k, v in table.items() if k != "folds"}
    if not grid:
        return {}
    folds = table.get("folds", min(SELECT_FOLDS, n_train))
    if isinstance(folds, bool) or not isinstance(folds, int) or not 2 <= folds <= n_train:
        raise BtmgError(f"select.folds: expected an integer in [2, n_train = {n_train}], got {folds!r}")
    for key, options in grid.items():
        if not (isinstance(options, list) and options):
            raise BtmgError(f"select.{key}: expected a non-empty list of candidate values, got {options!r}")
        for option in options:
            _full_perf({**perf, key: option})
        if key in _OFF_KEYS:
            grid[key] = [None if option == "off" else option for option in options]
    return {"folds": folds, **grid}


def _positive_int(name: str, value: object) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise BtmgError(f"{name}: expected a positive integer, got {value!r}")


def _choices(name: str, values: object, allowed: tuple[str, ...], name_of=lambda v: v) -> None:
    if not isinstance(values, tuple) or not values or not all(isinstance(v, str) for v in values):
        raise BtmgError(f"{name}: expected a non-empty list of names from {', '.join(allowed)}, got {values!r}")
    bad = [v for v in values if name_of(v) not in allowed]
    if bad:
        raise BtmgError(f"{name}: unknown {', '.join(map(repr, bad))}; expected names from {', '.join(allowed)}")
    if len(set(values)) != len(values):
        raise BtmgError(f"{name}: each name at most once, got {list(values)}")


def _setting_names(values: object) -> None:
    """A non-empty list of distinct setting names: "nominal" or a shift's name (letters,
    digits, "_" and "-", as a TOML bare key)."""
    if not isinstance(values, tuple) or not values or not all(isinstance(v, str) for v in values):
        raise BtmgError(
            f"settings: expected a non-empty list of names (nominal, or a task's shift such as reality), got {values!r}"
        )
    bad = [v for v in values if not re.fullmatch(r"[A-Za-z0-9_-]+", v)]
    if bad:
        raise BtmgError(f"settings: expected names of letters, digits, '_' and '-', got {', '.join(map(repr, bad))}")
    if len(set(values)) != len(values):
        raise BtmgError(f"settings: each name at most once, got {list(values)}")


def config_from_dict(data: object, source: str = "config") -> StudyConfig:
    """A `StudyConfig` from a mapping of its keys (lists for the tuple fields)."""
    if not isinstance(data, dict):
        raise BtmgError(
            f"{source}: expected a table of settings ({', '.join(f.name for f in fields(StudyConfig))}), "
            f"got {type(data).__name__}"
        )
    known = {f.name for f in fields(StudyConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise BtmgError(f"{source}: unknown key(s) {', '.join(unknown)}; expected keys from {', '.join(sorted(known))}")
    values = {}
    for key, value in data.items():
        if key in ("tasks", "methods", "settings"):
            if isinstance(value, str):
                value = [value]
            if not isinstance(value, list):
                raise BtmgError(f"{source}: {key}: expected a list of names, got {value!r}")
            value = tuple(value)
        values[key] = value
    return StudyConfig(**values)


def load_config(path: str | Path) -> StudyConfig:
    """Read a study config from a `.toml`, `.yaml` or `.yml` file."""
    path = Path(path)
    if not path.is_file():
        raise BtmgError(f"--config: no such file {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise BtmgError(f"--config {path}: expected a text file (TOML or YAML, UTF-8), got binary data") from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            data = tomllib.loads(text)
        elif suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            raise BtmgError(f"--config {path}: expected a .toml, .yaml or .yml file")
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        if isinstance(exc, BtmgError):
            raise
        raise BtmgError(f"--config {path}: not valid {suffix[1:].upper()}: {exc}") from None
    except Exception as exc:  # yaml.YAMLError and its subclasses
        raise BtmgError(f"--config {path}: not valid YAML: {exc}") from None
    return config_from_dict(data, source=str(path))
