"""Running a task: episodes on cached Drake runners, rollouts and their start randomisation,
shifts and recordings.

`btmg_oc.tasks.Task` is the contract a task's author writes (spaces, scene, tree, score,
constraint); an `Evaluator` runs it. Every task has one, `task.evaluator`, and
`task.evaluate(...)` is its `evaluate`.
"""

from __future__ import annotations

import itertools
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.episode import EpisodeRunner, StartClearance
from btmg_oc.sim.scene import Scene
from btmg_oc.tasks import contract
from btmg_oc.tasks.result import TaskResult, rollout_seeds
from btmg_oc.validation import check_record_path, check_rollouts

if TYPE_CHECKING:  # pydrake loads when an episode is visual
    from pydrake.geometry import Meshcat

    from btmg_oc.bt.parameters import ParameterSpace

# Runners kept per task: each holds a built Drake diagram (the scenes of the last few variations).
MAX_RUNNERS = 4


class RunnableTask(Protocol):
    """What an `Evaluator` uses of a task (`btmg_oc.tasks.Task` has it all)."""

    duration: float
    sim_config: SimConfig
    reference_theta: np.ndarray
    variation_space: ParameterSpace
    start_jitter: float
    object_jitter: float
    jitter_distribution: str

    def check_theta(self, theta: object) -> np.ndarray: ...
    def check_variation(self, variation: object) -> np.ndarray: ...
    def variation_from_unit(self, u: np.ndarray) -> np.ndarray: ...
    def sample_variations(self, n: int, method: str = "lhs", seed: int = 0) -> np.ndarray: ...
    def shift_named(self, shift: object) -> tuple[str | None, object]: ...
    def check_scene_robot(self, scene: Scene) -> Scene: ...
    def runner_options(self) -> dict[str, object]: ...
    def aggregate_metrics(self, results: Sequence[TaskResult]) -> dict[str, float]: ...


@dataclass(frozen=True)
class StartSurvey:
    """Where a task's robot starts, against many variations: `clearances[i]` is the robot's
    `StartClearance` in the scene of `variations[i]` (None: nothing there to touch)."""

    variations: np.ndarray
    clearances: tuple[StartClearance | None, ...]

    @property
    def n_in_collision(self) -> int:
        return sum(1 for c in self.clearances if c is not None and c.in_collision)

    def closest(self) -> tuple[np.ndarray, StartClearance] | None:
        """(variation, clearance) of the closest start, None when no scene has anything near."""
        found = [(c.distance, i) for i, c in enumerate(self.clearances) if c is not None]
        if not found:
            return None
        i = min(found)[1]
        return self.variations[i], self.clearances[i]  # type: ignore[return-value]


class Evaluator:
    """Runs episodes of one task and scores them (see the module docstring). Holds the
    task's last `MAX_RUNNERS` runners and its start-randomisation IK solvers."""

    def __init__(self, task: RunnableTask) -> None:
        self.task = task
        self._runners: OrderedDict[tuple, EpisodeRunner] = OrderedDict()
        self._start_ik: dict[tuple, tuple] = {}

    def runner(self, scene: Scene, config: SimConfig, visual: bool = False) -> EpisodeRunner:
        """A cached `EpisodeRunner` for the scene (the last few scenes are kept)."""
        key = (scene, config, visual)
        if key in self._runners:
            self._runners.move_to_end(key)
            return self._runners[key]
        meshcat = None
        if visual:
            from btmg_oc.sim.recording import recording_meshcat

            meshcat = recording_meshcat()
        runner = EpisodeRunner(scene, config, meshcat=meshcat, **self.task.runner_options())
        self._runners[key] = runner
        while len(self._runners) > MAX_RUNNERS:
            self._runners.popitem(last=False)
        return runner

    def evaluate(
        self,
        theta: object,
        variation: object,
        seed: int = 0,
        shift: object = None,
        record: str | Path | None = None,
        meshcat: Meshcat | None = None,
        *,
        rollouts: int = 1,
    ) -> TaskResult:
        """Run θ on variation v and score it. `shift` (None: nominal; a name among the task's
        shifts, or a `btmg_oc.tasks.Shift`): `shift="reality"` applies the shifted setting;
        `record` writes a Meshcat HTML recording (its path is checked before the episode
        runs); `meshcat` shows it live (real time).

        `rollouts=K` scores θ over K rollouts (robust scoring, as SkiREIL's
        `evals_per_param_config`): rollout 0 is the K = 1 episode (episode seed `seed`,
        nominal start); rollout i >= 1 has the episode seed and start randomisation of
        `rollout_seeds(seed, i)` ([episode] start_jitter / object_jitter), so the same seed
        gives the same result and the rollouts of K are the first K of K + 1. The result: reward
        the mean, feasible the AND, metrics `aggregate_metrics` (means, with worst cases),
        `episode` the first rollout's (the one recorded or shown), `rollouts` all K. K = 1 is
        exactly the single episode of before."""
        rollouts = check_rollouts(rollouts)
        task = self.task
        th = task.check_theta(theta)
        v = task.check_variation(variation)
        shift_name, perturbation = task.shift_named(shift)
        record = check_record_path(record)
        scene = perturbation.apply_scene(task.check_scene_robot(contract.scene_of(task, v, perturbation, th)))
        config = perturbation.apply_config(task.sim_config)
        if meshcat is not None:
            runner = EpisodeRunner(scene, config, meshcat=meshcat, **self.task.runner_options())
            tree = contract.tree_of(task, th, v)
            episode = runner.run(tree, duration=task.duration, seed=seed, record=record, realtime=True)
        else:
            runner = self.runner(scene, config, visual=record is not None)
            episode = runner.run(contract.tree_of(task, th, v), duration=task.duration, seed=seed, record=record)
        reward, feasible, metrics = contract.score_of(task, episode, v, perturbation, th)
        first = TaskResult(float(reward), bool(feasible), metrics, th, v, shift_name, episode)
        if rollouts == 1:
            return first
        results = [first]
        if meshcat is not None or record is not None:  # only the first rollout is shown or recorded
            runner = self.runner(scene, config, visual=False)
        for i in range(1, rollouts):
            noise_seed, rng = rollout_seeds(seed, i)
            q0, bodies = self.start_randomisation(scene, runner, rng)
            tree = contract.tree_of(task, th, v)
            ep = runner.run(tree, duration=task.duration, seed=noise_seed, q0=q0, body_positions=bodies)
            r, f, m = contract.score_of(task, ep, v, perturbation, th)
            results.append(TaskResult(float(r), bool(f), m, th, v, shift_name, ep))
        return TaskResult(
            float(np.mean([r.reward for r in results])),
            all(r.feasible for r in results),
            task.aggregate_metrics(results),
            th,
            v,
            shift_name,
            episode,
            rollouts=tuple(results),
        )

    def start_clearance(self, variation: object, shift: object = None, theta: object = None) -> StartClearance | None:
        """The robot's clearance at its start (m, `EpisodeRunner.start_clearance`) in the scene
        of variation v (with `shift`: the shifted scene); `theta` (default: the reference θ)
        matters only to a task whose scene depends on it. Nothing is simulated."""
        task = self.task
        th = task.check_theta(task.reference_theta if theta is None else theta)
        v = task.check_variation(variation)
        _, perturbation = task.shift_named(shift)
        scene = perturbation.apply_scene(task.check_scene_robot(contract.scene_of(task, v, perturbation, th)))
        return self.runner(scene, perturbation.apply_config(task.sim_config)).start_clearance()

    def start_survey(self, n: int = 200, seed: int = 0, progress: bool = True) -> StartSurvey:
        """`start_clearance` of the corners of the variation box (those inside the task's
        domain) and of `n` variations of a Latin hypercube (`seed`): where the robot would
        start inside a prop or a free body."""
        from btmg_oc.progress import progress_bar

        if int(n) != n or n < 0:
            raise BtmgError(f"n: expected a whole number of variations >= 0, got {n!r}")
        task = self.task
        corners = []
        for unit in itertools.product((0.0, 1.0), repeat=task.variation_space.dim):
            try:
                corners.append(task.check_variation(task.variation_from_unit(np.array([unit]))[0]))
            except BtmgError:  # a corner outside the task's domain
                continue
        sampled = list(task.sample_variations(int(n), "lhs", seed=seed)) if n else []
        variations = np.array(corners + sampled).reshape(-1, task.variation_space.dim)
        clearances = []
        with progress_bar(total=len(variations), desc="start poses", unit="scene", enabled=progress) as bar:
            for v in variations:
                clearances.append(self.start_clearance(v))
                bar.update(1)
        return StartSurvey(variations, tuple(clearances))

    def _jitter(self, rng: np.random.Generator, size: float) -> np.ndarray:
        """An (x, y) offset of at most `size` m per axis: uniform in [-size, size], or (as
        SkiREIL) normal with std `size` clipped to [-size, size]."""
        if self.task.jitter_distribution == "uniform":
            return rng.uniform(-size, size, 2)
        return np.clip(rng.normal(0.0, size, 2), -size, size)

    def start_randomisation(
        self, scene: Scene, runner: EpisodeRunner, rng: np.random.Generator
    ) -> tuple[np.ndarray | None, dict[str, tuple[float, float, float]]]:
        """(q0 or None, {free body: start position}) of a randomised rollout: the TCP start of
        `scene.q0` moved by an offset of [episode] start_jitter in x and y, same orientation
        (tool down as at q0), solved by the project's IK (warm start and posture q0); each
        free body's start moved by an offset of object_jitter in x and y. Zero settings leave
        that part nominal; the draws are made in this order whatever is zero, so setting one
        does not change the other's offsets."""
        task = self.task
        dq = self._jitter(rng, task.start_jitter)
        q0 = None
        if task.start_jitter > 0:
            robot = runner.robot
            key = (scene.robot, scene.tool, scene.base_position, scene.base_rpy, tuple(scene.q0))
            if key not in self._start_ik:
                from btmg_oc.robot.ik import InverseKinematics

                base = np.asarray(scene.q0, dtype=float)
                pose = robot.frame_pose(base)
                self._start_ik[key] = (
                    InverseKinematics(robot, posture=base),
                    base,
                    pose.translation.copy(),
                    pose.rotation.copy(),
                )
            ik, base, p0, R0 = self._start_ik[key]
            q0 = ik.solve(p0 + np.r_[dq, 0.0], R0, q0=base).q
        bodies = {}
        for body in scene.bodies:
            d = self._jitter(rng, task.object_jitter)
            if task.object_jitter > 0:
                x, y, z = body.position
                bodies[body.name] = (float(x + d[0]), float(y + d[1]), float(z))
        return q0, bodies
