"""A constrained GP sampler for Optuna written against Optuna's public sampler API only
(`BaseSampler`), in NumPy and SciPy: the BO's default, `BOSettings(sampler="gp-numpy")`.

Each ask after the start-up trials (θ in the unit box of the search space):

1. fits a GP to the standardised objective values and one to each standardised constraint
   value (the trial system attribute "constraints", feasible where <= 0, as Optuna's samplers
   store a `constraints_func`'s values): a Matérn-5/2 kernel with one length scale per
   coordinate, its signal and noise variances, by the maximum of the marginal likelihood
   times weak log-normal priors (L-BFGS-B with the analytic gradient, to a gradient of 1e-2
   in the log-hyperparameters as Optuna's own fit, or a relative change of 1e-6), started
   from the previous ask's fit when one is given (`kernels`) and from fixed defaults otherwise;
2. scores `n_preliminary_samples` Sobol points and the finished trials' θ by the
   acquisition: log expected improvement over the best feasible value plus the log
   probability that every constraint holds (the log probability alone while no trial is
   feasible);
3. refines the best `n_local_search` of them by L-BFGS-B on the acquisition's analytic
   gradient (all of them at once, as one separable problem: one evaluation scores every
   search's point), and returns the best.

The same seed and trials give the same θ. `kernels_` holds the fitted log-hyperparameters
(JSON-ready), for the next ask's warm start.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
import optuna
import threadpoolctl
from optuna.distributions import BaseDistribution, FloatDistribution
from optuna.trial import FrozenTrial, TrialState
from scipy.linalg.lapack import dpotrf, dpotri, dpotrs, dtrtrs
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
        n, d = X.shape
        # (n * n, d): the squared coordinate differences r is made of, one row per pair
        self._d2 = ((X[:, None, :] - X[None, :, :]) ** 2).reshape(n * n, d)
        self.mean, self.std = float(np.mean(y)), float(np.std(y)) or 1.0
        self.y = (y - self.mean) / self.std
        prior = np.r_[np.full(d, _PRIOR["length"][0]), _PRIOR["signal"][0], _PRIOR["noise"][0]]
        self._prior_mean = prior
        self._prior_sd = np.r_[np.full(d, _PRIOR["length"][1]), _PRIOR["signal"][1], _PRIOR["noise"][1]]
        x0 = prior if start is None or len(start) != d + 2 else np.asarray(start, dtype=float)
        bounds = [_BOUNDS["length"]] * d + [_BOUNDS["signal"], _BOUNDS["noise"]]
        x0 = np.clip(x0, [b[0] for b in bounds], [b[1] for b in bounds])
        options = {"maxiter": 100, "ftol": 1e-6, "gtol": 1e-2}
        result = minimize(self._objective, x0, jac=True, method="L-BFGS-B", bounds=bounds, options=options)
        self.phi = result.x if np.isfinite(result.fun) else x0
        self._posterior(self.phi)

    def _parts(self, phi: np.ndarray):
        n, d = self.X.shape
        inv_length = np.exp(-phi[:d])
        signal, noise = math.exp(phi[d]), math.exp(phi[d + 1])
        r = np.sqrt(self._d2 @ (inv_length * inv_length)).reshape(n, n)
        decay = np.exp(-_SQRT5 * r)
        corr = (1.0 + _SQRT5 * r + 5.0 / 3.0 * r * r) * decay
        K = signal * corr
        K.flat[:: n + 1] += noise + 1e-8
        return inv_length, signal, noise, corr, r, decay, K

    def _objective(self, phi: np.ndarray) -> tuple[float, np.ndarray]:
        """Negative log marginal likelihood plus negative log prior, and its gradient."""
        d, n = self.X.shape[1], len(self.X)
        inv_length, signal, noise, corr, r, decay, K = self._parts(phi)
        factor = _cholesky(K)
        if factor is None:
            return float("inf"), np.zeros_like(phi)
        alpha = dpotrs(factor, self.y, lower=1)[0]
        value = 0.5 * self.y @ alpha + np.sum(np.log(np.diag(factor))) + 0.5 * n * _LOG_2PI
        W = _inverse(factor) - np.outer(alpha, alpha)  # d value / d K = W / 2
        grad = np.empty_like(phi)
        common = signal * (5.0 / 3.0) * (1.0 + _SQRT5 * r) * decay
        grad[:d] = 0.5 * inv_length**2 * ((W * common).ravel() @ self._d2)
        grad[d] = 0.5 * signal * np.vdot(W, corr)
        grad[d + 1] = 0.5 * noise * np.trace(W)
        z = (phi - self._prior_mean) / self._prior_sd
        value += 0.5 * z @ z
        grad += z / self._prior_sd
        return float(value), grad

    def _posterior(self, phi: np.ndarray) -> None:
        d = self.X.shape[1]
        self.inv_length, self.signal, _, _, _, _, K = self._parts(phi)
        factor = _cholesky(K)
        if factor is None:
            raise np.linalg.LinAlgError("the kernel matrix is not positive definite")
        self.alpha = dpotrs(factor, self.y, lower=1)[0]
        self.Kinv = _inverse(factor)
        self._factor = factor
        self.d = d

    def predict(self, x: np.ndarray, gradient: bool = False):
        """Posterior mean and standard deviation (standardised) at the rows of x, and with
        `gradient` their derivatives (n, d) in x."""
        r = _scaled_distances(x, self.X, self.inv_length)
        decay = np.exp(-_SQRT5 * r)
        k = self.signal * (1.0 + _SQRT5 * r + 5.0 / 3.0 * r * r) * decay
        mean = k @ self.alpha
        if not gradient:  # k K^-1 k as |L^-1 k|^2: half the work of k K^-1 for many rows
            V = dtrtrs(self._factor, k.T, lower=1)[0]
            return mean, np.sqrt(np.maximum(self.signal - np.sum(V * V, axis=0), 1e-12))
        Kk = k @ self.Kinv
        var = np.maximum(self.signal - np.sum(Kk * k, axis=1), 1e-12)
        std = np.sqrt(var)
        # d k_i / d x = -signal (5/3)(1 + sqrt5 r) exp(-sqrt5 r) (x - x_i) / l^2
        factor = -self.signal * (5.0 / 3.0) * (1.0 + _SQRT5 * r) * decay
        scale = self.inv_length**2
        # sum_i c_i dk_i/dx = scale * (x sum_i c_i f_i - sum_i c_i f_i X_i), for c = alpha, Kk
        fa, fk = factor * self.alpha, factor * Kk
        dmean = scale * (x * fa.sum(axis=1)[:, None] - fa @ self.X)
        dvar = -2.0 * scale * (x * fk.sum(axis=1)[:, None] - fk @ self.X)
        return mean, std, dmean, dvar / (2.0 * std[:, None])


def _cholesky(K: np.ndarray) -> np.ndarray | None:
    """The lower Cholesky factor of K (LAPACK potrf; its upper triangle is left as K's), or
    None where K is not positive definite."""
    factor, info = dpotrf(K, lower=1, clean=0)
    return None if info != 0 else factor


def _inverse(factor: np.ndarray) -> np.ndarray:
    """K^-1 from K's lower Cholesky factor (LAPACK potri fills the lower triangle)."""
    inv, info = dpotri(factor, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("the kernel matrix is singular")
    lower = np.tril(inv)
    return lower + np.tril(inv, -1).T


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
    `kernels_`), where this ask's fits start; None: from the priors' means.
    `threadpools`: the process's `ThreadpoolController`, through which each ask runs BLAS on
    one thread (found once by the caller that makes a sampler per ask: finding the loaded
    libraries costs a few milliseconds); None: found at each ask."""

    def __init__(
        self,
        seed: int | None = None,
        n_startup_trials: int = 10,
        n_preliminary_samples: int = 512,
        n_local_search: int = 5,
        tol: float = 1e-4,
        kernels: dict | None = None,
        threadpools: threadpoolctl.ThreadpoolController | None = None,
    ) -> None:
        self.seed = seed
        self.n_startup_trials = n_startup_trials
        self.n_preliminary_samples = n_preliminary_samples
        self.n_local_search = n_local_search
        self.tol = tol
        self.kernels = kernels
        self.threadpools = threadpools
        self.kernels_: dict | None = None
        self._independent = optuna.samplers.RandomSampler(seed=seed)

    def reseed_rng(self) -> None:
        self._independent.reseed_rng()

    def infer_relative_search_space(self, study: optuna.Study, trial: FrozenTrial) -> dict[str, BaseDistribution]:
        return _float_space(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))

    def sample_independent(self, study, trial, param_name, param_distribution):
        return self._independent.sample_independent(study, trial, param_name, param_distribution)

    def sample_relative(self, study: optuna.Study, trial: FrozenTrial, search_space: dict) -> dict:
        if not search_space:
            return {}
        trials = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        return self._propose(trials, search_space, study.direction)

    def propose(self, trials: Sequence[FrozenTrial], direction: optuna.study.StudyDirection) -> dict:
        """The float parameters (by name) that this sampler's ask would propose in a study of
        `direction` whose complete trials are `trials` (other states are left out), without a
        study: what `sample_relative` computes, for callers that add trials of their own (a
        believer for a running trial) and would otherwise copy every trial into a study.
        {} while fewer than `n_startup_trials` trials are complete. Sets `kernels_`."""
        complete = [t for t in trials if t.state == TrialState.COMPLETE]
        space = _float_space(complete)
        return self._propose(complete, space, direction) if space else {}

    def _propose(self, trials: Sequence[FrozenTrial], search_space: dict, direction) -> dict:
        # Matrices of a few hundred rows: BLAS threads only wait for each other (and for the
        # episode processes beside them).
        with (self.threadpools or threadpoolctl.ThreadpoolController()).limit(limits=1):
            return self._sample(trials, search_space, direction)

    def _sample(self, trials: Sequence[FrozenTrial], search_space: dict, direction) -> dict:
        trials = [
            t
            for t in trials
            if all(n in t.params for n in search_space) and t.value is not None and math.isfinite(t.value)
        ]
        if len(trials) < self.n_startup_trials:
            return {}
        names = list(search_space)
        X = np.array([[_to_unit(t.params[n], search_space[n]) for n in names] for t in trials])
        sign = 1.0 if direction == optuna.study.StudyDirection.MAXIMIZE else -1.0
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
        starts = candidates[order]
        m, d = starts.shape

        def negative(flat: np.ndarray) -> tuple[float, np.ndarray]:
            # The m searches as one separable problem: one call scores all m points.
            value, grad = acquisition(flat.reshape(m, d), gradient=True)
            return -float(np.sum(value)), -grad.ravel()

        result = minimize(
            negative, starts.ravel(), jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0)] * (m * d), tol=self.tol
        )
        ends = np.clip(result.x.reshape(m, d), 0.0, 1.0)
        values = acquisition(ends)[0]
        best_x, best_score = starts[0], scores[order[0]]
        if np.isfinite(values).any() and np.nanmax(values) > best_score:
            best_x = ends[int(np.nanargmax(values))]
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


def _float_space(trials: Sequence[FrozenTrial]) -> dict[str, BaseDistribution]:
    """The float parameters (continuous, not fixed) that every one of `trials` has."""
    space = optuna.search_space.intersection_search_space(list(trials))
    return {n: d for n, d in space.items() if isinstance(d, FloatDistribution) and d.step is None and not d.single()}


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
