"""A constrained GP sampler for Optuna written against Optuna's public sampler API only
(`BaseSampler`), in NumPy and SciPy: `BOSettings(sampler="gp-numpy")`.

Each ask after the start-up trials (θ in the unit box of the search space):

1. fits a GP to the standardised objective values and one to each standardised constraint
   value (the trial system attribute "constraints", feasible where <= 0, as Optuna's samplers
   store a `constraints_func`'s values): a Matérn-5/2 kernel with one length scale per
   coordinate, its signal and noise variances, by the maximum of the marginal likelihood
   times weak log-normal priors (L-BFGS-B with the analytic gradient), started from the
   previous ask's fit when one is given (`kernels`) and from fixed defaults otherwise;
2. scores `n_preliminary_samples` Sobol points and the finished trials' θ by the
   acquisition: log expected improvement over the best feasible value plus the log
   probability that every constraint holds (the log probability alone while no trial is
   feasible);
3. refines the best `n_local_search` of them by L-BFGS-B on the acquisition's analytic
   gradient, and returns the best.

The same seed and trials give the same θ. `kernels_` holds the fitted log-hyperparameters
(JSON-ready), for the next ask's warm start.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import optuna
import threadpoolctl
from optuna.distributions import BaseDistribution, FloatDistribution
from optuna.trial import FrozenTrial, TrialState
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize
from scipy.special import erfcx, log_ndtr, ndtr
from scipy.stats import qmc

_SQRT5 = math.sqrt(5.0)
_LOG_2PI = math.log(2.0 * math.pi)
# Log-normal priors (mean, sd) and bounds of the log-hyperparameters, in the unit box and in
# standardised outputs: length scales around half the box, signal variance around 1, noise
# variance around 1e-2 (episodes are noisy, not white noise).
_PRIOR = {"length": (math.log(0.5), 1.0), "signal": (0.0, 1.0), "noise": (math.log(1e-2), 2.0)}
_BOUNDS = {"length": (math.log(1e-2), math.log(10.0)), "signal": (math.log(1e-2), math.log(1e2)), "noise": (-14.0, 0.0)}


def _matern_r(r: np.ndarray) -> np.ndarray:
    """Matérn-5/2 correlation at scaled distance r."""
    return (1.0 + _SQRT5 * r + 5.0 / 3.0 * r * r) * np.exp(-_SQRT5 * r)


def _scaled_distances(x: np.ndarray, y: np.ndarray, inv_length: np.ndarray) -> np.ndarray:
    """r between the rows of x and y, each coordinate divided by its length scale."""
    a, b = x * inv_length, y * inv_length
    r2 = np.sum(a * a, axis=1)[:, None] + np.sum(b * b, axis=1)[None, :] - 2.0 * (a @ b.T)
    return np.sqrt(np.maximum(r2, 0.0))


class _GP:
    """A GP of standardised outputs over the unit box: fitted log-hyperparameters `phi`
    ([log lengths (d), log signal variance, log noise variance]) and its posterior."""

    def __init__(self, X: np.ndarray, y: np.ndarray, start: np.ndarray | None) -> None:
        self.X = X
        self._d2 = (X[:, None, :] - X[None, :, :]) ** 2  # (n, n, d): what r is made of
        self.mean, self.std = float(np.mean(y)), float(np.std(y)) or 1.0
        self.y = (y - self.mean) / self.std
        d = X.shape[1]
        prior = np.r_[np.full(d, _PRIOR["length"][0]), _PRIOR["signal"][0], _PRIOR["noise"][0]]
        x0 = prior if start is None or len(start) != d + 2 else np.asarray(start, dtype=float)
        bounds = [_BOUNDS["length"]] * d + [_BOUNDS["signal"], _BOUNDS["noise"]]
        x0 = np.clip(x0, [b[0] for b in bounds], [b[1] for b in bounds])
        result = minimize(self._objective, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": 100})
        self.phi = result.x if np.isfinite(result.fun) else x0
        self._posterior(self.phi)

    def _parts(self, phi: np.ndarray):
        d = self.X.shape[1]
        inv_length = np.exp(-phi[:d])
        signal, noise = math.exp(phi[d]), math.exp(phi[d + 1])
        r = np.sqrt(self._d2 @ (inv_length * inv_length))
        corr = _matern_r(r)
        K = signal * corr + (noise + 1e-8) * np.eye(len(self.X))
        return inv_length, signal, noise, corr, r, K

    def _objective(self, phi: np.ndarray) -> tuple[float, np.ndarray]:
        """Negative log marginal likelihood plus negative log prior, and its gradient."""
        d, n = self.X.shape[1], len(self.X)
        inv_length, signal, noise, corr, r, K = self._parts(phi)
        try:
            factor = cho_factor(K, lower=True)
        except np.linalg.LinAlgError:
            return float("inf"), np.zeros_like(phi)
        alpha = cho_solve(factor, self.y)
        value = 0.5 * self.y @ alpha + np.sum(np.log(np.diag(factor[0]))) + 0.5 * n * _LOG_2PI
        Kinv = cho_solve(factor, np.eye(n))
        W = Kinv - np.outer(alpha, alpha)  # d value / d K = W / 2
        grad = np.empty_like(phi)
        common = signal * (5.0 / 3.0) * (1.0 + _SQRT5 * r) * np.exp(-_SQRT5 * r)
        grad[:d] = 0.5 * inv_length**2 * np.einsum("ijk,ij->k", self._d2, W * common)
        grad[d] = 0.5 * np.sum(W * signal * corr)
        grad[d + 1] = 0.5 * noise * np.trace(W)
        means = np.r_[np.full(d, _PRIOR["length"][0]), _PRIOR["signal"][0], _PRIOR["noise"][0]]
        sds = np.r_[np.full(d, _PRIOR["length"][1]), _PRIOR["signal"][1], _PRIOR["noise"][1]]
        value += 0.5 * np.sum(((phi - means) / sds) ** 2)
        grad += (phi - means) / sds**2
        return float(value), grad

    def _posterior(self, phi: np.ndarray) -> None:
        d = self.X.shape[1]
        self.inv_length, self.signal, _, _, _, K = self._parts(phi)
        factor = cho_factor(K, lower=True)
        self.alpha = cho_solve(factor, self.y)
        self.Kinv = cho_solve(factor, np.eye(len(self.X)))
        self.d = d

    def predict(self, x: np.ndarray, gradient: bool = False):
        """Posterior mean and standard deviation (standardised) at the rows of x, and with
        `gradient` their derivatives (n, d) in x."""
        r = _scaled_distances(x, self.X, self.inv_length)
        k = self.signal * _matern_r(r)
        mean = k @ self.alpha
        Kk = k @ self.Kinv
        var = np.maximum(self.signal - np.sum(Kk * k, axis=1), 1e-12)
        std = np.sqrt(var)
        if not gradient:
            return mean, std
        # d k_i / d x = -signal (5/3)(1 + sqrt5 r) exp(-sqrt5 r) (x - x_i) / l^2
        factor = -self.signal * (5.0 / 3.0) * (1.0 + _SQRT5 * r) * np.exp(-_SQRT5 * r)
        diff = (x[:, None, :] - self.X[None, :, :]) * self.inv_length**2
        dk = factor[:, :, None] * diff  # (m, n, d)
        dmean = np.einsum("mnd,n->md", dk, self.alpha)
        dvar = -2.0 * np.einsum("mnd,mn->md", dk, Kk)
        return mean, std, dmean, dvar / (2.0 * std[:, None])


def _log_h(z: np.ndarray) -> np.ndarray:
    """log(z Phi(z) + phi(z)), accurate for very negative z too: there it is
    log phi(z) + log(1 - t R(t)), t = -z, with R(t) = Phi(-t) / phi(t) the Mills ratio from the
    scaled complementary error function (beyond t = 40 its series 1/t^2 - 3/t^4 + 15/t^6 - 105/t^8)."""
    z = np.asarray(z, dtype=float)
    out = np.empty_like(z)
    positive = z >= 0.0
    zp = z[positive]
    out[positive] = np.log(zp * ndtr(zp) + np.exp(-0.5 * zp * zp) / math.sqrt(2.0 * math.pi))
    t = -z[~positive]
    log_phi = -0.5 * t * t - 0.5 * _LOG_2PI
    mills = math.sqrt(math.pi / 2.0) * erfcx(t / math.sqrt(2.0))
    far = t > 40.0
    tail = np.where(far, 1.0 / t**2 - 3.0 / t**4 + 15.0 / t**6 - 105.0 / t**8, 1.0 - t * mills)
    out[~positive] = log_phi + np.log(np.maximum(tail, 1e-300))
    return out


class NumpyGPSampler(optuna.samplers.BaseSampler):
    """Constrained GP Bayesian optimisation (see the module docstring) for maximisation or
    minimisation studies over float parameters; other parameters, and the first
    `n_startup_trials` trials, come from a seeded `RandomSampler`.

    `kernels`: {"objective": [phi], "constraints": [phi, ...]} of a previous ask (its
    `kernels_`), where this ask's fits start; None: from the priors' means."""

    def __init__(
        self,
        seed: int | None = None,
        n_startup_trials: int = 10,
        n_preliminary_samples: int = 512,
        n_local_search: int = 5,
        tol: float = 1e-4,
        kernels: dict | None = None,
    ) -> None:
        self.seed = seed
        self.n_startup_trials = n_startup_trials
        self.n_preliminary_samples = n_preliminary_samples
        self.n_local_search = n_local_search
        self.tol = tol
        self.kernels = kernels
        self.kernels_: dict | None = None
        self._independent = optuna.samplers.RandomSampler(seed=seed)

    def reseed_rng(self) -> None:
        self._independent.reseed_rng()

    def infer_relative_search_space(self, study: optuna.Study, trial: FrozenTrial) -> dict[str, BaseDistribution]:
        space = optuna.search_space.intersection_search_space(
            study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        )
        return {
            n: d for n, d in space.items() if isinstance(d, FloatDistribution) and d.step is None and not d.single()
        }

    def sample_independent(self, study, trial, param_name, param_distribution):
        return self._independent.sample_independent(study, trial, param_name, param_distribution)

    def sample_relative(self, study: optuna.Study, trial: FrozenTrial, search_space: dict) -> dict:
        if not search_space:
            return {}
        # Matrices of a few hundred rows: BLAS threads only wait for each other (and for the
        # episode processes beside them).
        with threadpoolctl.threadpool_limits(1):
            return self._sample(study, search_space)

    def _sample(self, study: optuna.Study, search_space: dict) -> dict:
        trials = [
            t
            for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
            if all(n in t.params for n in search_space) and t.value is not None and math.isfinite(t.value)
        ]
        if len(trials) < self.n_startup_trials:
            return {}
        names = list(search_space)
        X = np.array([[_to_unit(t.params[n], search_space[n]) for n in names] for t in trials])
        sign = 1.0 if study.direction == optuna.study.StudyDirection.MAXIMIZE else -1.0
        y = sign * np.array([t.value for t in trials], dtype=float)
        constraints = [_constraints(t) for t in trials]
        if any(c is None for c in constraints) or len({len(c) for c in constraints}) > 1:
            constraints = None
        warm = self.kernels or {}
        objective = _GP(X, y, _first(warm.get("objective")))
        constraint_gps = []
        feasible = np.ones(len(trials), dtype=bool)
        if constraints is not None:
            C = np.array(constraints, dtype=float)
            feasible = np.all(C <= 0.0, axis=1)
            starts = warm.get("constraints") or []
            for j in range(C.shape[1]):
                constraint_gps.append(_GP(X, C[:, j], starts[j] if j < len(starts) else None))
        self.kernels_ = {
            "objective": [objective.phi.tolist()],
            "constraints": [g.phi.tolist() for g in constraint_gps] or None,
        }
        best = float(np.max(objective.y[feasible])) if feasible.any() else None

        def acquisition(x: np.ndarray, gradient: bool = False):
            return _acquisition(objective, constraint_gps, best, x, gradient)

        rng = np.random.default_rng(self.seed)
        with warnings.catch_warnings():  # any count of points, not only powers of 2
            warnings.simplefilter("ignore", UserWarning)
            sobol = qmc.Sobol(len(names), scramble=True, seed=rng).random(self.n_preliminary_samples)
        candidates = np.vstack([sobol, X])
        scores = acquisition(candidates)[0]
        order = np.argsort(-scores, kind="stable")[: self.n_local_search]
        best_x, best_score = candidates[order[0]], scores[order[0]]
        for i in order:

            def negative(x: np.ndarray) -> tuple[float, np.ndarray]:
                value, grad = acquisition(x[None, :], gradient=True)
                return -float(value[0]), -grad[0]

            result = minimize(
                negative, candidates[i], jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0)] * len(names), tol=self.tol
            )
            if np.isfinite(result.fun) and -result.fun > best_score:
                best_x, best_score = np.clip(result.x, 0.0, 1.0), -result.fun
        return {n: _from_unit(float(u), search_space[n]) for n, u in zip(names, best_x)}


def _acquisition(objective: _GP, constraint_gps: list[_GP], best: float | None, x: np.ndarray, gradient: bool = False):
    """log EI over `best` (standardised; None: no feasible trial, no EI term) plus the log
    probability of every constraint <= 0, at the rows of x; with `gradient`, its derivative."""
    value = np.zeros(len(x))
    grad = np.zeros_like(x)
    if best is not None:
        out = objective.predict(x, gradient)
        mean, std = out[0], out[1]
        z = (mean - best) / std
        log_ei = np.log(std) + _log_h(z)
        value += log_ei
        if gradient:
            # d log EI = (Phi(z) dmean + phi(z) dstd) / EI, with EI = std h(z)
            ratio = np.exp(log_ndtr(z) - log_ei)
            density = np.exp(-0.5 * z * z - 0.5 * _LOG_2PI - log_ei)
            grad += ratio[:, None] * out[2] + density[:, None] * out[3]
    for g in constraint_gps:
        out = g.predict(x, gradient)
        zc = (-g.mean / g.std - out[0]) / out[1]
        value += log_ndtr(zc)
        if gradient:
            mills = np.exp(-0.5 * zc * zc - 0.5 * _LOG_2PI - log_ndtr(zc))
            grad += mills[:, None] * (-out[2] - zc[:, None] * out[3]) / out[1][:, None]
    return value, grad


def _first(rows):
    return rows[0] if rows else None


def _constraints(t: FrozenTrial) -> list[float] | None:
    values = t.system_attrs.get("constraints")
    if values is None:
        named = sorted(k for k in t.system_attrs if k.startswith("constraints:"))
        values = [t.system_attrs[k] for k in named] if named else None
    return None if values is None else [float(c) for c in values]


def _to_unit(value: float, dist: FloatDistribution) -> float:
    if dist.log:
        return (math.log(value) - math.log(dist.low)) / (math.log(dist.high) - math.log(dist.low))
    return (value - dist.low) / (dist.high - dist.low)


def _from_unit(u: float, dist: FloatDistribution) -> float:
    u = min(max(u, 0.0), 1.0)
    if dist.log:
        return float(
            min(max(math.exp(math.log(dist.low) + u * (math.log(dist.high) - math.log(dist.low))), dist.low), dist.high)
        )
    return float(min(max(dist.low + u * (dist.high - dist.low), dist.low), dist.high))
