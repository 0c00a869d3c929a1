"""The task interface, the contract a task's author writes: variation and parameter spaces,
scene(v), tree(θ, v), reward and feasibility (`score`) and the BO constraint. Running it
(runners, rollouts, shifts, recordings) is `btmg_oc.tasks.evaluator.Evaluator`'s;
`Task.evaluate` hands over to the task's evaluator.

A task lives in `problems/<name>/`: `task.py` defines a `Task` subclass named in its module
attribute `TASK`, `config.toml` holds its settings and `tree.xml` its behavior tree.
Frames: `world` (robot base, table top at z = 0) and the task's own `task` frame, which each
task documents. Units SI.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from btmg_oc.bt.parameters import Parameter, ParameterSpace
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.errors import BtmgError
from btmg_oc.mg.impedance import ImpedanceGains
from btmg_oc.seeds import latin_hypercube
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.episode import EpisodeResult
from btmg_oc.sim.scene import Friction, Scene
from btmg_oc.tasks import contract
from btmg_oc.tasks.config import ConfigTable
from btmg_oc.tasks.evaluator import Evaluator
from btmg_oc.tasks.identity import TaskId
from btmg_oc.tasks.result import TaskResult
from btmg_oc.tasks.robot_setup import RobotSetup
from btmg_oc.validation import check_choice

if TYPE_CHECKING:  # pydrake loads when an episode is visual
    from pydrake.geometry import Meshcat

SAMPLING_METHODS = ("lhs", "uniform")
JITTER_DISTRIBUTIONS = ("uniform", "clipped-normal")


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
        """A shift from a config table ({name: value} of the fields above; absent ones keep
        their defaults), with errors naming `where` and the key."""
        table = ConfigTable(values, where)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise BtmgError(f"{where}: unknown shift setting {unknown[0]!r}; expected some of {sorted(names)}")
        kwargs: dict[str, object] = {}
        for name in values:
            if name == "com_offset":
                kwargs[name] = tuple(float(x) for x in table.vector(name, 3, "m"))
            elif name == "actuation_delay":
                delay = table.raw(name)
                if isinstance(delay, bool) or not isinstance(delay, int) or delay < 0:
                    raise BtmgError(f"{where}.{name}: expected a non-negative integer (control periods), got {delay!r}")
                kwargs[name] = delay
            else:
                kwargs[name] = table.number(name, non_negative=True)
        return cls(**kwargs)  # type: ignore[arg-type]  # the keys are the fields, checked above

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
                dataclasses.replace(
                    body, mass=body.mass * self.object_mass_scale, com=com, inertia=inertia, friction=fr(body.friction)
                )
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


def space_from_config(table: ConfigTable, label: str) -> ParameterSpace:
    """A ParameterSpace from a config table {name: {lower, upper, unit?, key?, description?}}."""
    params = []
    for name, spec in table.tables().items():
        params.append(
            Parameter(
                name=name,
                lower=spec.number("lower"),
                upper=spec.number("upper"),
                unit=spec.string("unit", default=""),
                key=spec.string("key", default=None),
                description=spec.string("description", default=""),
            )
        )
    return ParameterSpace(tuple(params), label=label)


def sim_config_from(table: ConfigTable, robot_gains: Mapping[str, object] | None = None) -> SimConfig:
    """The simulation settings of a [sim] table (its [sim.gains] the impedance gains, over
    `robot_gains`, the robot's own); absent keys keep `SimConfig`'s defaults, unknown ones are
    refused by name."""
    values = table.mapping()
    gains = {**(robot_gains or {}), **table.table("gains", required=False).mapping()}
    values.pop("gains", None)
    for cls, given, where in ((ImpedanceGains, gains, f"{table.where[:-1]}.gains]"), (SimConfig, values, table.where)):
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(given) - known)
        if unknown:
            raise BtmgError(
                f"{where}: unknown key {unknown[0]!r}; expected some of {', '.join(sorted(known - {'gains'}))}"
            )
    try:
        return SimConfig(gains=ImpedanceGains(**gains), **values)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, BtmgError):
            raise
        raise BtmgError(f"{table.where}: {exc}") from None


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
        root = ConfigTable.of_task(config, self.name)
        self.variation_space = space_from_config(root.table("variation"), "variation")
        self.parameter_space = space_from_config(root.table("theta"), "theta")
        episode = root.table("episode")
        self.duration = episode.number("duration", positive=True)
        nominal = root.table("nominal")
        self.nominal_variation = self.check_variation(nominal.raw("variation"))
        self.reference_theta = self.check_theta(nominal.raw("theta"))
        # The robot (`robot` and [robots.<name>]: where it stands, how it starts) and its gains.
        self.robot_setup = RobotSetup.from_config(root)
        self._config_where = root.where  # for messages about the robot's start
        self.sim_config = sim_config_from(root.table("sim", required=False), self._robot_gains())
        self.shifts = {
            name: Shift.from_mapping(t.mapping(), t.where)
            for name, t in root.table("shift", required=False).tables().items()
        }
        # Start randomisation of rollouts 1..K-1 of `evaluate(..., rollouts=K)` ([episode]):
        # start_jitter (m) offsets the robot's TCP start in x and y, object_jitter (m) the free
        # bodies' start positions in x and y; jitter_distribution says how each offset is drawn.
        self.start_jitter = episode.number("start_jitter", 0.0, non_negative=True)
        self.object_jitter = episode.number("object_jitter", 0.0, non_negative=True)
        self.jitter_distribution = episode.string("jitter_distribution", "uniform", choices=JITTER_DISTRIBUTIONS)

    def _robot_gains(self) -> dict[str, object]:
        from btmg_oc.robot.description import robot_source

        return dict(robot_source(self.robot_setup.robot).gains)

    @property
    def identity(self) -> TaskId:
        """The task as one value: name, chosen robot (None: the default one) and where it came
        from (set by `get_task`; a task object built directly is of source "class")."""
        robot = None if self.robot_setup.default else self.robot_setup.robot
        known = getattr(self, "_btmg_source", None)
        if known is not None:
            return TaskId(self.name, robot, *known)
        cls = type(self)
        return TaskId(self.name, robot, "class", f"{cls.__module__}:{cls.__qualname__}")

    @property
    def spec(self) -> str:
        """The task as `get_task` takes it: its name, with `@ROBOT` when a robot was chosen
        ("push@panda"; a bare name runs on the task's default robot); `identity`'s string form."""
        return self.identity.spec

    # -- spaces and sampling -----------------------------------------------------------
    def check_theta(self, theta: object) -> np.ndarray:
        """θ as a vector within the parameter bounds (a mapping by name is accepted)."""
        return self.parameter_space.validate(theta)

    def check_variation(self, variation: object) -> np.ndarray:
        """v as a vector within the variation bounds and the task's domain."""
        v = self.variation_space.validate(variation)
        self.check_variation_domain(v)
        return v

    def check_variation_domain(self, v: np.ndarray) -> None:  # noqa: B027  (a hook: the box is the default domain)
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
            return latin_hypercube(d, int(n), np.random.default_rng(seed))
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

    # -- the robot's part of a scene ---------------------------------------------------
    def robot_start_position(self) -> np.ndarray | None:
        """The TCP start (m, `world`, tool down) whose IK gives the start joints when the
        robot's [robots.<name>] table has no start_position of its own; None (the default):
        the table's start_q, else the robot's ready posture. A task overrides it when its
        start depends on its own settings."""
        return None

    def robot_start(self) -> np.ndarray:
        """The robot's start joints (rad): `RobotSetup.start_configuration` of the task's
        robot at `robot_start_position()`, solved once."""
        q = self.__dict__.get("_robot_start_q")
        if q is None:
            setup = self.robot_setup
            q = setup.start_configuration(
                setup.load(), self.robot_start_position(), where=f"{self._config_where} [robots.{setup.robot}].start_q"
            )
            self._robot_start_q = q
        return np.array(q, dtype=float)

    def robot_scene_fields(self, q0: object = None) -> dict[str, object]:
        """The `Scene` fields of the task's robot: robot, tool, base placement (its
        [robots.<name>] table, chosen by `--robot` / `TASK@ROBOT`) and start joints `q0`
        (rad; None: `robot_start()`). Every task builds its scene with them,
        ``Scene(props=..., **self.robot_scene_fields())``; `evaluate` refuses a scene whose
        robot part is another robot's."""
        return self.robot_setup.scene_fields(self.robot_start() if q0 is None else np.asarray(q0, dtype=float))

    def check_scene_robot(self, scene: Scene) -> Scene:
        """`scene` when its robot, tool and base placement are the task's robot setup's; else
        `BtmgError` naming both (a scene built without `robot_scene_fields` stands the default
        iiwa 14 in it, whatever robot the task was asked to run on)."""
        setup = self.robot_setup
        same = (
            scene.robot == setup.robot
            and scene.tool == setup.tool
            and np.allclose(scene.base_position, setup.base_position, rtol=0.0, atol=1e-12)
            and np.allclose(scene.base_rpy, setup.base_rpy, rtol=0.0, atol=1e-12)
        )
        if not same:

            def what(robot, tool, position, rpy) -> str:
                return f"{robot}{'' if tool is None else '+' + str(tool)} at {list(position)} m, rpy {list(rpy)} rad"

            raise BtmgError(
                f"task {self.spec!r}: {type(self).__name__}.scene(v) stands "
                f"{what(scene.robot, scene.tool, scene.base_position, scene.base_rpy)}, but the task runs on "
                f"{what(setup.robot, setup.tool, setup.base_position, setup.base_rpy)}; expected a scene built "
                "with Scene(..., **self.robot_scene_fields())"
            )
        return scene

    # -- what a task defines -----------------------------------------------------------
    @abstractmethod
    def scene(self, variation: np.ndarray, shift: Shift | None = None) -> Scene:
        """The physical scene of variation v (validated) in the setting `shift` (None: the
        nominal one), its robot part `**self.robot_scene_fields()`. A task puts its own part
        of a shift here (the obstacle task: the real obstacle's size and place); `evaluate`
        then applies the shift's generic perturbations (friction, masses, centres of mass) on
        top."""

    @abstractmethod
    def tree(self, theta: np.ndarray, variation: np.ndarray) -> BehaviorTree:
        """The BTMG with θ (validated) bound for variation v."""

    @abstractmethod
    def score(
        self, episode: EpisodeResult, variation: np.ndarray, shift: Shift
    ) -> tuple[float, bool, dict[str, float]]:
        """(reward, feasible, metrics) of an episode."""

    def constraint(self, result: TaskResult) -> float:
        """The feasibility as a constraint value for constrained BO: <= 0 feasible, > 0 not.

        Tasks override it with a graded margin (how far from feasible) where they have one,
        which a constraint model can learn from; it must agree in sign with `feasible`.
        """
        return -1.0 if result.feasible else 1.0

    def infeasibility(self, result: TaskResult) -> str | None:
        """Why `result` is infeasible, in words a user acts on (which limit, by how much); None
        when it is feasible. For K > 1 rollouts, the first infeasible rollout's reason. Tasks
        override `infeasibility_of` with their own limits; the default names a failed tree."""
        if result.feasible:
            return None
        for r in result.rollouts or (result,):
            if not r.feasible:
                reason = self.infeasibility_of(r)
                prefix = f"rollout {result.rollouts.index(r)}: " if result.rollouts else ""
                return prefix + (reason or "the task's score says infeasible")
        return "the task's score says infeasible"

    def infeasibility_of(self, result: TaskResult) -> str | None:  # noqa: B027  (a hook)
        """The reason one infeasible single-rollout `result` is infeasible (see `infeasibility`)."""
        if not result.success:
            return f"the tree did not succeed ({result.failure_reason or 'no reason given'})"
        return None

    def rollout_constraint(self, result: TaskResult) -> float:
        """`constraint` of a result of any K: for K > 1 the largest over its rollouts (the
        worst rollout), which is <= 0 exactly when every rollout, so the result, is feasible."""
        if result.rollouts:
            return float(max(contract.constraint_of(self, r) for r in result.rollouts))
        return contract.constraint_of(self, result)

    def aggregate_metrics(self, results: Sequence[TaskResult]) -> dict[str, float]:
        """The metrics of a K-rollout result: each metric's mean over the rollouts (tasks add
        worst cases, e.g. the push task's `max_position_error_m`)."""
        return {k: float(np.mean([r.metrics[k] for r in results])) for k in results[0].metrics}

    # -- running -----------------------------------------------------------------------
    def runner_options(self) -> dict[str, object]:
        """Extra keywords of the task's `EpisodeRunner`s (a task that plans gives its
        `planner`, `btmg_oc.mg.ocp`); none by default."""
        return {}

    @property
    def evaluator(self) -> Evaluator:
        """What runs this task's episodes: its cached Drake runners, rollouts and their start
        randomisation, shifts and recordings (`btmg_oc.tasks.evaluator.Evaluator`)."""
        evaluator = self.__dict__.get("_evaluator")
        if evaluator is None:
            evaluator = self._evaluator = Evaluator(self)
        return evaluator

    def evaluate(
        self,
        theta: object,
        variation: object,
        seed: int = 0,
        shift: str | Shift | None = None,
        record: str | Path | None = None,
        meshcat: Meshcat | None = None,
        *,
        rollouts: int = 1,
    ) -> TaskResult:
        """Run θ on variation v and score it: `Evaluator.evaluate` of `self.evaluator` (its
        docstring says what each argument does)."""
        return self.evaluator.evaluate(theta, variation, seed, shift, record, meshcat, rollouts=rollouts)

    def describe(self) -> str:
        """The spaces with bounds and units, as text."""
        lines = [f"task {self.name}: episode limit {self.duration:g} s"]
        setup = self.robot_setup
        tool = "" if setup.tool is None else f"+{setup.tool}"
        lines.append(
            f"robot {setup.robot}{tool}: base at {list(setup.base_position)} m, rpy {list(setup.base_rpy)} rad "
            f"(task spec {self.spec!r})"
        )
        for title, space in (("variation v", self.variation_space), ("parameters theta", self.parameter_space)):
            lines.append(f"{title} ({space.dim}-D):")
            for p in space.extrinsic:
                lines.append(f"  {p.name:<18} [{p.lower:g}, {p.upper:g}] {p.unit:<4} {p.description}")
        lines.append(
            "nominal variation: "
            + ", ".join(f"{n}={x:g}" for n, x in zip(self.variation_space.names, self.nominal_variation))
        )
        lines.append(
            "reference theta:   "
            + ", ".join(f"{n}={x:g}" for n, x in zip(self.parameter_space.names, self.reference_theta))
        )
        if self.shifts:
            lines.append("shifts: " + ", ".join(sorted(self.shifts)))
        return "\n".join(lines)
