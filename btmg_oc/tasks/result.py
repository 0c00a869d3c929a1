"""What an evaluation of a task gives, and the checks and seeds of its arguments: `TaskResult`
(a scored episode, or K rollouts of one), the record path and rollout-count checks, and the
derived seeds of rollouts i >= 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from btmg_oc.seeds import SALT_ROLLOUT_NOISE, SALT_ROLLOUT_START, derived_seed
from btmg_oc.sim.episode import EpisodeResult, Trace


@dataclass(frozen=True)
class TaskResult:
    """One scored episode: the task's reward, feasibility and metrics, and the episode."""

    reward: float
    feasible: bool
    metrics: dict[str, float]  # names carry their units, e.g. "finish_time_s"
    theta: np.ndarray
    variation: np.ndarray
    shift: str | None
    episode: EpisodeResult = field(repr=False)  # the first rollout's episode
    # K > 1 (`Task.evaluate(..., rollouts=K)`): the K single-rollout results, the first one
    # started as a K = 1 evaluation starts; () for K = 1 (then this result is the rollout).
    rollouts: tuple[TaskResult, ...] = field(default=(), repr=False)

    @property
    def trace(self) -> Trace:
        return self.episode.trace

    @property
    def n_rollouts(self) -> int:
        return max(1, len(self.rollouts))

    @property
    def rollout_rewards(self) -> tuple[float, ...]:
        """Each rollout's reward ((reward,) for K = 1); `reward` is their mean."""
        return tuple(r.reward for r in self.rollouts) if self.rollouts else (self.reward,)

    @property
    def rollout_feasible(self) -> tuple[bool, ...]:
        """Each rollout's feasibility; `feasible` is their AND."""
        return tuple(r.feasible for r in self.rollouts) if self.rollouts else (self.feasible,)

    @property
    def success(self) -> bool:
        return self.episode.success

    @property
    def failure_reason(self) -> str | None:
        return self.episode.failure_reason

    @property
    def wall_time(self) -> float:
        """s of simulation: the episode's, or the sum over the rollouts for K > 1."""
        if self.rollouts:
            return float(sum(r.episode.wall_time for r in self.rollouts))
        return self.episode.wall_time


def rollout_seeds(seed: int, rollout: int) -> tuple[int, np.random.Generator]:
    """(episode seed, start-randomisation generator) of rollout i >= 1 of an evaluation with
    episode seed `seed`; rollout 0 is the plain episode (seed `seed`, nominal start)."""
    noise = derived_seed(seed, rollout, SALT_ROLLOUT_NOISE) % (2**31)
    return noise, np.random.default_rng(np.random.SeedSequence([int(seed), int(rollout), SALT_ROLLOUT_START]))
