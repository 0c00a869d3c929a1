"""PerF's fitted surrogate as data: the reward GP and the feasibility SVM as kernel expansions,
in NumPy alone.

    GP mean:     y_mean + y_std * amplitude * sum_i alpha_i k(x, X_i)
    GP variance: (amplitude + noise - |L^-1 amplitude k(x, X)|^2) * y_std^2
    SVM margin:  sum_j a_j exp(-gamma |x - sv_j|^2) + b

`RewardGP.expansion()` and `FeasibilitySVM.expansion()` make them from the fitted
scikit-learn estimators; a model file holds them as arrays, so that loading a PerF and querying
it needs neither scikit-learn nor CasADi (`btmg_oc.perf.fast` evaluates them batched over query
starts, `btmg_oc.perf.export` writes them as CasADi expressions). Inputs are on the unit box
(θ then v) as the models saw them; rewards in the GP's target units. `PerfSurrogate` is the
whole fitted surrogate of a PerF: the two expansions with the training variations, their θ*
and the rewards' scale and warp, which a query policy (`btmg_oc.perf.query_policy`) runs on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The base kernels a `GPExpansion` evaluates (Matérn 5/2 and the squared exponential: what
# `RewardGP` fits).
KERNELS = ("matern52", "rbf")
_CHUNK = 256  # rows per block of the (rows, n, d) differences: a few MB at n = 2400


@dataclass(frozen=True, eq=False)
class GPExpansion:
    """A fitted GP regressor: kernel amplitude * k(x, X_i) (k: `kernel`, of `KERNELS`, with ARD
    `length_scale` (d,)) plus white `noise`, expansion points `X` (n, d) (the training inputs;
    for the inducing-point approximation, the inducing points), weights `alpha` (n,), the
    Cholesky factor `L` (n, n, lower) of the training covariance, and the targets'
    normalisation `y_mean`, `y_std` (the mean and standard deviation a prediction is scaled
    back by). The variance is prior - k^T P k with P the inverse of L L^T, or, where `P` is
    given (the approximation: `L` is then None), that matrix."""

    kernel: str
    X: np.ndarray
    length_scale: np.ndarray
    amplitude: float
    noise: float
    alpha: np.ndarray
    L: np.ndarray | None
    y_mean: float
    y_std: float
    P: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel: expected one of {KERNELS}, got {self.kernel!r}")
        if (self.L is None) == (self.P is None):
            raise ValueError("L, P: expected exactly one of the Cholesky factor and the precision matrix")

    def base(self, Z: np.ndarray) -> np.ndarray:
        """k(z, X_i) (m, n) for the rows of Z (m, d), without the amplitude."""
        Z = np.atleast_2d(np.asarray(Z, dtype=float))
        inv = 1.0 / self.length_scale
        Xs = self.X * inv
        out = np.empty((Z.shape[0], self.X.shape[0]))
        for s in range(0, Z.shape[0], _CHUNK):
            diff = (Z[s : s + _CHUNK] * inv)[:, None, :] - Xs[None, :, :]
            r2 = np.einsum("mnd,mnd->mn", diff, diff)
            if self.kernel == "matern52":
                r = np.sqrt(5.0 * r2)
                out[s : s + _CHUNK] = (1.0 + r + r * r / 3.0) * np.exp(-r)
            else:
                out[s : s + _CHUNK] = np.exp(-0.5 * r2)
        return out

    def predict(self, Z: np.ndarray, return_std: bool = False):
        """The mean (m,) at the rows of Z (m, d), and with `return_std` its standard deviation
        (m,), as scikit-learn's `GaussianProcessRegressor.predict` gives them."""
        k = self.amplitude * self.base(Z)
        mean = self.y_std * (k @ self.alpha) + self.y_mean
        if not return_std:
            return mean
        if self.P is not None:
            quadratic = np.einsum("mn,mn->m", k @ self.P, k)
        else:
            from scipy.linalg import solve_triangular  # only for σ̂

            w = solve_triangular(self.L, k.T, lower=True, check_finite=False)
            quadratic = np.einsum("nm,nm->m", w, w)
        var = self.amplitude + self.noise - quadratic
        return mean, np.sqrt(np.maximum(var, 0.0)) * self.y_std

    def precision(self) -> np.ndarray:
        """(K + noise I)^-1 on the training inputs (n, n; normalised units), from `L`: the
        cached matrix of the standard deviation's O(n^2) quadratic form. Computed at its first
        use (about 2 s at n = 2400) and kept for the life of this object, not saved with it."""
        if self.P is not None:
            return self.P
        cached = self.__dict__.get("_precision")
        if cached is None:
            from scipy.linalg import cho_solve
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1, user_api="blas"):
                cached = cho_solve((self.L, True), np.eye(self.L.shape[0]))
            object.__setattr__(self, "_precision", cached)
        return cached

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "_precision"}

    def __setstate__(self, state: dict) -> None:
        for key, value in state.items():
            object.__setattr__(self, key, value)
        self.__post_init__()


@dataclass(frozen=True, eq=False)
class SVMExpansion:
    """A fitted RBF SVM's decision function: `coef` (m,) times exp(-`gamma` |x - sv_j|^2) over
    the `support_vectors` (m, d), plus `intercept`; or, fitted on one class, the `constant`
    margin +1 or -1 (then `support_vectors` is empty)."""

    support_vectors: np.ndarray
    coef: np.ndarray
    intercept: float
    gamma: float
    constant: float | None = None

    def decision_function(self, Z: np.ndarray) -> np.ndarray:
        """The signed margin (m,) at the rows of Z (m, d); > 0 predicted feasible."""
        Z = np.atleast_2d(np.asarray(Z, dtype=float))
        if self.constant is not None:
            return np.full(Z.shape[0], self.constant)
        out = np.empty(Z.shape[0])
        for s in range(0, Z.shape[0], _CHUNK):
            diff = Z[s : s + _CHUNK][:, None, :] - self.support_vectors[None, :, :]
            out[s : s + _CHUNK] = np.exp(-self.gamma * np.einsum("mnd,mnd->mn", diff, diff)) @ self.coef
        return out + self.intercept


def apply_knots(knots: np.ndarray | None, x: np.ndarray, inverse: bool = False) -> np.ndarray:
    """The monotone piecewise-linear map of `knots` ((2, m): inputs ascending, their images) at
    x, clamped to its range; `inverse`: images back to inputs; identity where `knots` is None."""
    if knots is None:
        return np.asarray(x, dtype=float)
    return np.interp(x, knots[1], knots[0]) if inverse else np.interp(x, knots[0], knots[1])


@dataclass(frozen=True, eq=False)
class PerfSurrogate:
    """PerF's fitted surrogate on the unit box (θ then v, as the models saw them).

    `reward` the reward GP and `feasibility` the SVM as kernel expansions; `warp` the reward
    warp's knots ((2, m): rewards, then the GP's units) or None (the GP learnt the rewards);
    `reward_range`, `reward_std`, `reward_max` the scale of the GP's targets (the training
    rewards, or the warped targets), which a named infeasibility penalty and the cap are taken
    from; `train_variations` (k, d_v) and `train_theta_star` (k, d_θ) the training variations
    and their best θ (unit box), a query's nearest starts; `n_train` the trials fitted on."""

    reward: GPExpansion
    feasibility: SVMExpansion
    train_variations: np.ndarray
    train_theta_star: np.ndarray
    reward_range: float
    reward_std: float
    reward_max: float
    n_train: int
    warp: np.ndarray | None = None

    @property
    def d_theta(self) -> int:
        return self.train_theta_star.shape[1]

    @property
    def d_variation(self) -> int:
        return self.train_variations.shape[1]

    def warp_reward(self, reward: np.ndarray) -> np.ndarray:
        """Rewards (reward units) to the GP's units (clamped to the warped range)."""
        return apply_knots(self.warp, reward)

    def unwarp(self, value: np.ndarray) -> np.ndarray:
        """The GP's units back to reward units (clamped to the training rewards' range)."""
        return apply_knots(self.warp, value, inverse=True)

    def unwarp_std(self, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
        """A standard deviation in the GP's units at `mean` to reward units, by the inverse
        map's slope there (a central difference over +-std, at least 1e-3: the map is
        piecewise linear)."""
        if self.warp is None:
            return std
        h = np.maximum(std, 1e-3)
        return std * (self.unwarp(mean + h) - self.unwarp(mean - h)) / (2.0 * h)
