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

Any key left out takes the paper's value below; an unknown key, a wrong type or a value out
of range is refused with the key's name and the expected form.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from btmg_oc.errors import BtmgError
from btmg_oc.perf.methods import METHOD_NAMES, PAPER_METHODS
from btmg_oc.tasks.registry import available_tasks

# "nominal": the simulation the policies were learned in; "reality": the task's shifted one.
# A study's settings may name any other shift a task defines ([shift.NAME] in its config,
# e.g. the partial shifts "reality-no-geometry", "reality-no-com"); checked against the tasks
# when the study starts (`btmg_oc.study.protocol.task_settings`).
STUDY_SETTINGS = ("nominal", "reality")
# The paper's two tasks, the default; any task of `problems/` can be studied.
PAPER_TASKS = ("obstacle", "push")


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

    def __post_init__(self) -> None:
        for name in ("repetitions", "n_train", "n_test", "n_iterations", "n_startup", "query_starts", "rollouts"):
            _positive_int(name, getattr(self, name))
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
