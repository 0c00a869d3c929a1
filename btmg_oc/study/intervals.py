"""Two-level bootstrap intervals of a study's rates: repetitions, then test variations.

A study's episodes are grouped: repetition k holds one value per test variation (1.0 / 0.0
for a success, or the paired difference of two methods' successes on the same variation).
Both levels vary from one study to the next (a repetition draws its own training and test
variations), so an interval resamples both: R repetitions with replacement, then within each
resampled repetition its T_k values with replacement; the statistic is the mean of all the
values drawn (the pooled rate, each repetition weighted by its count). The interval is the
percentile interval of that statistic over the resamples, and the estimate the pooled mean
of the data itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from btmg_oc.errors import BtmgError

N_RESAMPLES = 10_000  # Table I's and the differences' resamples
BOOTSTRAP_SEED = 0  # their seed (written in each table's header line)
LEVEL = 0.95


@dataclass(frozen=True)
class Interval:
    """A pooled mean and its two-level bootstrap percentile interval (the values' units)."""

    estimate: float
    low: float
    high: float
    level: float
    n_resamples: int
    seed: int

    def scaled(self, factor: float) -> Interval:
        """The same interval in other units (e.g. 100 for a rate in %)."""
        return Interval(
            self.estimate * factor, self.low * factor, self.high * factor, self.level, self.n_resamples, self.seed
        )


def _groups(groups: Sequence[Sequence[float]]) -> list[np.ndarray]:
    out = [np.asarray(g, dtype=float).ravel() for g in groups]
    if not out or any(g.size == 0 for g in out):
        raise BtmgError("groups: expected one or more repetitions, each with one or more values")
    if any(not np.all(np.isfinite(g)) for g in out):
        raise BtmgError("groups: expected finite values")
    return out


def bootstrap_means(groups: Sequence[Sequence[float]], n_resamples: int = N_RESAMPLES, seed: int = BOOTSTRAP_SEED):
    """The pooled mean of each of `n_resamples` two-level resamples of `groups` (one sequence
    of values per repetition): (n_resamples,) floats, the same for the same seed."""
    data = _groups(groups)
    if not isinstance(n_resamples, int) or isinstance(n_resamples, bool) or n_resamples < 1:
        raise BtmgError(f"n_resamples: expected a positive integer, got {n_resamples!r}")
    rng = np.random.default_rng(seed)
    sizes = np.array([g.size for g in data])
    width = int(sizes.max())
    padded = np.zeros((len(data), width))
    for k, g in enumerate(data):
        padded[k, : g.size] = g
    means = np.empty(n_resamples)
    # In chunks: a chunk's draws are (chunk, R, T_max) floats.
    chunk = max(1, 2_000_000 // (len(data) * width))
    for start in range(0, n_resamples, chunk):
        b = min(chunk, n_resamples - start)
        reps = rng.integers(len(data), size=(b, len(data)))  # the repetitions drawn
        n = sizes[reps]  # (b, R): their counts
        # Within a drawn repetition of T values: T indices uniform in 0..T-1 (slots beyond T unused).
        idx = np.floor(rng.random((b, len(data), width)) * n[..., None]).astype(int)
        used = np.arange(width) < n[..., None]
        values = padded[reps[..., None], np.where(used, idx, 0)]
        means[start : start + b] = (values * used).sum(axis=(1, 2)) / n.sum(axis=1)
    return means


def two_level_interval(
    groups: Sequence[Sequence[float]],
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    level: float = LEVEL,
) -> Interval:
    """The pooled mean of `groups` (one sequence of values per repetition) and its `level`
    two-level bootstrap percentile interval (`bootstrap_means`)."""
    if not 0.0 < level < 1.0:
        raise BtmgError(f"level: expected a number in (0, 1), got {level!r}")
    data = _groups(groups)
    means = bootstrap_means(data, n_resamples, seed)
    low, high = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    estimate = float(np.concatenate(data).mean())
    return Interval(estimate, float(low), float(high), level, n_resamples, seed)
