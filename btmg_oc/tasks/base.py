"""The task interface: variation and parameter spaces, scene(v), tree(θ, v), reward and
feasibility, and one call that runs an episode and scores it.

A task lives in `problems/<name>/`: `task.py` defines a `Task` subclass named in its module
attribute `TASK`, `config.toml` holds its settings and `tree.xml` its behavior tree.
Frames: `world` (robot base, table top at z = 0) and the task's own `task` frame, which each
task documents. Units SI.
"""

from __future__ import annotations

import dataclasses
import os
from abc import ABC, abstractmethod
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from scipy.stats import qmc

from btmg_oc.bt.parameters import Parameter, ParameterSpace
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.errors import BtmgError
from btmg_oc.mg.impedance import ImpedanceGains
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.episode import EpisodeResult, EpisodeRunner, Trace
from btmg_oc.sim.scene import Friction, Scene
from btmg_oc.validation import check_choice

SAMPLING_METHODS = ("lhs", "uniform")


@dataclass(frozen=True)
class Shift:
    """Perturbations of the shifted simulation ("reality"), applied without retraining.

    friction_scale: factor on every friction coefficient (table, props, objects).
    object_mass_scale: factor on the free objects' masses (inertias scale with them).
    com_offset: m, added to the free objects' centres of mass (body frame).
    stiffness_scale: factor on the impedance law's stiffness (damping follows: critical).
    position_noise, velocity_noise: rad and rad/s, std of the controller's sensing noise.
    actuation_delay: control periods between computing and applying a torque.
    extra_position_tolerance: m added to a task's position-error threshold for feasibility.
    """

    friction_scale: float = 1.0
    object_mass_scale: float = 1.0
    com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    stiffness_scale: float = 1.0
    position_noise: float = 0.0
    velocity_noise: float = 0.0
    actuation_delay: int = 0
    extra_position_tolerance: float = 0.0

    @classmethod
    def from_mapping(cls, values: Mapping[str, object], where: str) -> Shift:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise BtmgError(f"{where}: unknown shift setting {unknown[0]!r}; expected some of {sorted(names)}")
        kwargs = dict(values)
        if "com_offset" in kwargs:
            kwargs["com_offset"] = tuple(float(x) for x in kwargs["com_offset"])  # type: ignore[union-attr]
        return cls(**kwargs)  # type: ignore[arg-type]

    def apply_scene(self, scene: Scene) -> Scene:
        def fr(f: Friction) -> Friction:
            return Friction(f.static * self.friction_scale, f.dynamic * self.friction_scale)

        bodies = []
        for body in scene.bodies:
            com = body.com if body.com is not None else None
            if any(self.com_offset):
                base = np.zeros(3) if com is None else np.asarray(com, dtype=float)
                if com is None and hasattr(body.shape, "centroid"):
                    base = body.shape.centroid()
                com = tuple(base + np.asarray(self.com_offset))
            inertia = body.inertia
            if inertia is not None:
                inertia = tuple(tuple(self.object_mass_scale * x for x in row) for row in inertia)
            bodies.append(
                dataclasses.replace(body, mass=body.mass * self.object_mass_scale, com=com, inertia=inertia, friction=fr(body.friction))
            )
        props = tuple(dataclasses.replace(p, friction=fr(p.friction)) for p in scene.props)
        table = None if scene.table is None else dataclasses.replace(scene.table, friction=fr(scene.table.friction))
        return dataclasses.replace(scene, bodies=tuple(bodies), props=props, table=table)

    def apply_config(self, config: SimConfig) -> SimConfig:
        g = config.gains
        gains = dataclasses.replace(
            g,
            translational_stiffness=g.translational_stiffness * self.stiffness_scale,
            rotational_stiffness=g.rotational_stiffness * self.stiffness_scale,
        )
        return dataclasses.replace(
            config,
            gains=gains,
            position_noise=config.position_noise + self.position_noise,
            velocity_noise=config.velocity_noise + self.velocity_noise,
            actuation_delay=config.actuation_delay + self.actuation_delay,
        )


@dataclass(frozen=True)
class TaskResult:
    """One scored episode: the task's reward, feasibility and metrics, and the episode."""

    reward: float
    feasible: bool
    metrics: dict[str, float]  # names carry their units, e.g. "finish_time_s"
    theta: np.ndarray
    variation: np.ndarray
    shift: str | None
    episode: EpisodeResult = field(repr=False)

    @property
    def trace(self) -> Trace:
        return self.episode.trace

    @property
    def success(self) -> bool:
        return self.episode.success

    @property
    def failure_reason(self) -> str | None:
        return self.episode.failure_reason

    @property
    def wall_time(self) -> float:
        return self.episode.wall_time


RECORD_FORM = "a writable file path for the HTML recording (FILE.html, in a folder)"


def check_record_path(record: object, field: str = "record") -> Path | None:
    """`record` as a `Path` a recording can be written to, checked before an episode runs (so
    a bad path fails at once, not after the simulation): not a folder, its nearest existing
    parent a writable folder (missing folders below it are made when the recording is
    written). None stays None. Raises `BtmgError` naming `field` otherwise."""
    if record is None:
        return None
    if not isinstance(record, str | os.PathLike) or not str(record).strip():
        raise BtmgError(f"{field}: expected {RECORD_FORM}, got {record!r}")
    path = Path(record)
    if path.is_dir():
        raise BtmgError(f"{field}: expected {RECORD_FORM}, got {str(record)!r}: it is a folder")
    if path.exists() and not os.access(path, os.W_OK):
        raise BtmgError(f"{field}: expected {RECORD_FORM}, got {str(record)!r}: the file is not writable")
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise BtmgError(f"{field}: expected {RECORD_FORM}, got {str(record)!r}: {str(parent)!r} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise BtmgError(f"{field}: expected {RECORD_FORM}, got {str(record)!r}: folder {str(parent)!r} is not writable")
            break
    return path


def space_from_config(entries: Mapping[str, Mapping[str, object]], label: str, where: str) -> ParameterSpace:
    """A ParameterSpace from a config table {name: {lower, upper, unit, key?, description?}}."""
    params = []
    for name, spec in entries.items():
        try:
            params.append(
                Parameter(
                    name=name,
                    lower=float(spec["lower"]),  # type: ignore[arg-type]
                    upper=float(spec["upper"]),  # type: ignore[arg-type]
                    unit=str(spec.get("unit", "")),
                    key=spec.get("key"),  # type: ignore[arg-type]
                    description=str(spec.get("description", "")),
                )
            )
        except KeyError as exc:
            raise BtmgError(f"{where}.{name}: missing {exc.args[0]!r} (expected lower, upper, unit)") from None
    return ParameterSpace(tuple(params), label=label)


class Task(ABC):
    """A BTMG task: what varies (v), what is learned (θ_e), and how an episode is scored.

    Subclasses set the spaces and implement `scene`, `tree` and `score`; they may restrict
    the variation domain (`check_variation_domain`) and map unit-cube samples into it
    (`variation_from_unit`). Built by `get_task(name)` from `problems/<name>/`.
    """

    name: str = ""
    # The metrics a study reports (Table I columns), names as in `TaskResult.metrics`.
    report_metrics: tuple[str, ...] = ("total_reward",)

    def __init__(self, config: Mapping[str, object], directory: Path) -> None:
        self.config = config
        self.directory = directory
        where = f"problems/{self.name}/config.toml"
        try:
            self.variation_space = space_from_config(config["variation"], "variation", f"{where} [variation]")  # type: ignore[arg-type]
            self.parameter_space = space_from_config(config["theta"], "theta", f"{where} [theta]")  # type: ignore[arg-type]
            self.duration = float(config["episode"]["duration"])  # type: ignore[index]
            self.nominal_variation = self.check_variation(config["nominal"]["variation"])  # type: ignore[index]
            self.reference_theta = self.check_theta(config["nominal"]["theta"])  # type: ignore[index]
        except KeyError as exc:
            raise BtmgError(f"{where}: missing {exc.args[0]!r}") from None
        sim = dict(config.get("sim", {}))  # type: ignore[arg-type]
        gains = ImpedanceGains(**sim.pop("gains", {}))
        self.sim_config = SimConfig(gains=gains, **sim)
        self.shifts = {name: Shift.from_mapping(values, f"{where} [shift.{name}]") for name, values in config.get("shift", {}).items()}  # type: ignore[union-attr]
        self._runners: OrderedDict[tuple, EpisodeRunner] = OrderedDict()

    # -- spaces and sampling -----------------------------------------------------------
    def check_theta(self, theta: object) -> np.ndarray:
        """θ as a vector within the parameter bounds (a mapping by name is accepted)."""
        return self.parameter_space.validate(theta)  # type: ignore[arg-type]

    def check_variation(self, variation: object) -> np.ndarray:
        """v as a vector within the variation bounds and the task's domain."""
        v = self.variation_space.validate(variation)  # type: ignore[arg-type]
        self.check_variation_domain(v)
        return v

    def check_variation_domain(self, v: np.ndarray) -> None:
        """Raise `BtmgError` when v is inside the bounds but outside the task's domain."""

    def variation_from_unit(self, u: np.ndarray) -> np.ndarray:
        """Map points of the unit cube (n, d) into the variation domain (default: the box)."""
        space = self.variation_space
        return space.lower + u * (space.upper - space.lower)

    @staticmethod
    def _unit_samples(n: int, d: int, method: str, seed: int) -> np.ndarray:
        check_choice(method, SAMPLING_METHODS, "method")
        if not isinstance(n, int | np.integer) or n < 1:
            raise BtmgError(f"n: expected a positive integer, got {n!r}")
        if method == "lhs":
            return qmc.LatinHypercube(d=d, seed=np.random.default_rng(seed)).random(int(n))
        return np.random.default_rng(seed).random((int(n), d))

    def sample_variations(self, n: int, method: str = "lhs", seed: int = 0) -> np.ndarray:
        """n variations (n, d_v): Latin hypercube (stratified per dimension) or uniform."""
        return self.variation_from_unit(self._unit_samples(n, self.variation_space.dim, method, seed))

    def sample_parameters(self, n: int, method: str = "uniform", seed: int = 0) -> np.ndarray:
        """n parameter vectors (n, d_θ) within the parameter bounds."""
        space = self.parameter_space
        return space.lower + self._unit_samples(n, space.dim, method, seed) * (space.upper - space.lower)

    def shift_named(self, shift: str | Shift | None) -> tuple[str | None, Shift]:
        if shift is None:
            return None, Shift()
        if isinstance(shift, Shift):
            return "custom", shift
        if shift not in self.shifts:
            raise BtmgError(f"shift: expected None or one of {sorted(self.shifts)}, got {shift!r}")
        return shift, self.shifts[shift]

    # -- what a task defines -----------------------------------------------------------
    @abstractmethod
    def scene(self, variation: np.ndarray) -> Scene:
        """The physical scene of variation v (validated)."""

    @abstractmethod
    def tree(self, theta: np.ndarray, variation: np.ndarray) -> BehaviorTree:
        """The BTMG with θ (validated) bound for variation v."""

    @abstractmethod
    def score(self, episode: EpisodeResult, variation: np.ndarray, shift: Shift) -> tuple[float, bool, dict[str, float]]:
        """(reward, feasible, metrics) of an episode."""

    def constraint(self, result: TaskResult) -> float:
        """The feasibility as a constraint value for constrained BO: <= 0 feasible, > 0 not.

        Tasks override it with a graded margin (how far from feasible) where they have one,
        which a constraint model can learn from; it must agree in sign with `feasible`.
        """
        return -1.0 if result.feasible else 1.0

    # -- running -----------------------------------------------------------------------
    def runner(self, scene: Scene, config: SimConfig, visual: bool = False) -> EpisodeRunner:
        """A cached `EpisodeRunner` for the scene (the last few scenes are kept)."""
        key = (scene, config, visual)
        if key in self._runners:
            self._runners.move_to_end(key)
            return self._runners[key]
        runner = EpisodeRunner(scene, config, meshcat=Meshcat() if visual else None)
        self._runners[key] = runner
        while len(self._runners) > 4:
            self._runners.popitem(last=False)
        return runner

    def evaluate(
        self,
        theta: object,
        variation: object,
        seed: int = 0,
        shift: str | Shift | None = None,
        record: str | Path | None = None,
        meshcat: Meshcat | None = None,
    ) -> TaskResult:
        """Run θ on variation v and score it. `shift="reality"` applies the shifted setting;
        `record` writes a Meshcat HTML recording (its path is checked before the episode
        runs); `meshcat` shows it live (real time)."""
        th = self.check_theta(theta)
        v = self.check_variation(variation)
        shift_name, perturbation = self.shift_named(shift)
        record = check_record_path(record)
        scene = perturbation.apply_scene(self.scene(v))
        config = perturbation.apply_config(self.sim_config)
        if meshcat is not None:
            runner = EpisodeRunner(scene, config, meshcat=meshcat)
            episode = runner.run(self.tree(th, v), duration=self.duration, seed=seed, record=record, realtime=True)
        else:
            runner = self.runner(scene, config, visual=record is not None)
            episode = runner.run(self.tree(th, v), duration=self.duration, seed=seed, record=record)
        reward, feasible, metrics = self.score(episode, v, perturbation)
        return TaskResult(float(reward), bool(feasible), metrics, th, v, shift_name, episode)

    def describe(self) -> str:
        """The spaces with bounds and units, as text."""
        lines = [f"task {self.name}: episode limit {self.duration:g} s"]
        for title, space in (("variation v", self.variation_space), ("parameters theta", self.parameter_space)):
            lines.append(f"{title} ({space.dim}-D):")
            for p in space.extrinsic:
                lines.append(f"  {p.name:<18} [{p.lower:g}, {p.upper:g}] {p.unit:<4} {p.description}")
        lines.append("nominal variation: " + ", ".join(f"{n}={x:g}" for n, x in zip(self.variation_space.names, self.nominal_variation)))
        lines.append("reference theta:   " + ", ".join(f"{n}={x:g}" for n, x in zip(self.parameter_space.names, self.reference_theta)))
        if self.shifts:
            lines.append("shifts: " + ", ".join(sorted(self.shifts)))
        return "\n".join(lines)
