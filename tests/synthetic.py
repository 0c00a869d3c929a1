"""A synthetic contextual problem with a known optimum per variation (no simulator), shaped
like a campaign: per training variation, random θ and θ near the optimum (as BO would
concentrate them), with noisy rewards, so that θ* of a variation is itself a noisy pick."""

import numpy as np
import pandas as pd
from scipy.stats import qmc

from btmg_oc.learn.dataset import Dataset

BOUNDS = np.array([[0.0, 1.0], [0.0, 1.0]])


def theta_star(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return np.stack([0.3 + 0.4 * v[..., 0], 0.7 - 0.3 * v[..., 1] - 0.1 * v[..., 0] * v[..., 1]], -1)


def theta_star_outside(v: np.ndarray) -> np.ndarray:
    """An optimum beyond the upper bound of x (x* = 1.05 .. 1.1): the best θ in the box lies
    on that bound, at y = y*."""
    v = np.asarray(v, dtype=float)
    return np.stack([1.05 + 0.05 * v[..., 0], 0.45 + 0.2 * v[..., 1]], -1)


def reward(theta: np.ndarray, v: np.ndarray, optimum=theta_star) -> np.ndarray:
    return 100.0 * np.exp(-np.sum((np.asarray(theta) - optimum(v)) ** 2, -1) / (2 * 0.15**2))


def feasible(theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta)
    return theta[..., 1] >= 0.15 + 0.2 * theta[..., 0]


def synthetic_dataset(
    n_variations: int = 10,
    n_random: int = 40,
    n_local: int = 80,
    noise: float = 20.0,
    seed: int = 0,
    optimum=theta_star,
) -> Dataset:
    """`optimum(v)`: where the reward peaks (local samples gather around it, clipped to the box)."""
    rng = np.random.default_rng(seed)
    V = qmc.LatinHypercube(d=2, seed=seed).random(n_variations)
    rows = []
    for i, v in enumerate(V):
        th = np.vstack(
            [rng.random((n_random, 2)), np.clip(optimum(v) + 0.12 * rng.standard_normal((n_local, 2)), 0, 1)]
        )
        for k, t in enumerate(th):
            rows.append(
                {
                    "variation_index": i,
                    "study": f"synthetic-v{i:03d}",
                    "trial_index": k,
                    "v:a": v[0],
                    "v:b": v[1],
                    "theta:x": t[0],
                    "theta:y": t[1],
                    "reward": float(reward(t, v, optimum) + rng.normal(0.0, noise)),
                    "feasible": bool(feasible(t, v)),
                    "wall_time_s": 0.0,
                    "failure_reason": "",
                }
            )
    return Dataset.from_table("synthetic", ("a", "b"), ("x", "y"), pd.DataFrame(rows), BOUNDS.copy(), BOUNDS.copy())
