"""The surrogate's value and θ-gradient in NumPy, batched over query starts.

The same kernel expansions as `btmg_oc.perf.export`, for the Matérn 5/2 and RBF kernels of
`RewardGP` (the tests check that the mean, the margin and both θ-gradients agree with the
CasADi expressions to 1e-8, for either kernel), arranged for queries: v is fixed during a
query, so its share of every squared distance to the training points is computed once, and
all starts are evaluated in one vectorised pass. On the obstacle campaign (2400 points) one
pass over all 8 starts of a query costs about what one call of the CasADi function for a
single start costs from Python (about 1.5 ms each, measured).
"""

from __future__ import annotations

import numpy as np
from sklearn.gaussian_process.kernels import RBF, Matern

from btmg_oc.perf.export import _split_kernel
from btmg_oc.perf.models import FeasibilitySVM, RewardGP

SQRT5 = np.sqrt(5.0)


class BatchedSurrogate:
    """Mean reward and SVM margin (with θ-gradients) at many θ for one v, on the unit box."""

    def __init__(self, reward: RewardGP, feasibility: FeasibilitySVM, d_theta: int) -> None:
        gp = reward.gp_
        self.amplitude, base = _split_kernel(gp.kernel_)
        if isinstance(base, Matern) and base.nu == 2.5:
            self.kind = "matern52"
        elif isinstance(base, RBF) and not isinstance(base, Matern):
            self.kind = "rbf"
        else:
            raise ValueError(f"BatchedSurrogate: unsupported kernel {base!r}")
        X = np.asarray(gp.X_train_, dtype=float)
        ls = np.array(np.broadcast_to(np.asarray(base.length_scale, dtype=float), (X.shape[1],)))
        self.d = d_theta
        self.Xs = X / ls
        self.inv_ls = 1.0 / ls
        self.alpha = np.asarray(gp.alpha_, dtype=float).reshape(-1)
        self.y_mean = float(np.atleast_1d(gp._y_train_mean)[0])
        self.y_std = float(np.atleast_1d(gp._y_train_std)[0])
        svc = feasibility.svc_
        if svc is None:
            self.constant_margin = float(feasibility.constant_)
        else:
            self.constant_margin = None
            self.SV = np.asarray(svc.support_vectors_, dtype=float)
            self.coef = np.asarray(svc.dual_coef_, dtype=float).reshape(-1)
            self.gamma = float(svc._gamma)
            self.intercept = float(svc.intercept_[0])

    def prepare(self, v_u: np.ndarray) -> None:
        """Fix v (unit box) for the following evaluations."""
        d = self.d
        vs = v_u * self.inv_ls[d:]
        self.gp_v = np.sum((self.Xs[:, d:] - vs) ** 2, axis=1)  # (n,)
        if self.constant_margin is None:
            self.sv_v = np.sum((self.SV[:, d:] - v_u) ** 2, axis=1)  # (m,)

    def __call__(self, theta_u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(mean (S,), d mean / d θ (S, d), margin (S,), d margin / d θ (S, d)) at θ (S, d)."""
        d = self.d
        ts = theta_u * self.inv_ls[:d]  # (S, d)
        diff = ts[:, None, :] - self.Xs[None, :, :d]  # (S, n, d)
        r2 = np.einsum("snd,snd->sn", diff, diff) + self.gp_v[None, :]
        if self.kind == "matern52":
            r = np.sqrt(r2) * SQRT5
            e = np.exp(-r)
            k = (1.0 + r + r * r / 3.0) * e
            # dk/dθ = -(5/3) (1 + sqrt5 r') e^{-sqrt5 r'} (θ - X)/ls^2 with r' the unscaled distance.
            w = -(5.0 / 3.0) * (1.0 + r) * e  # (S, n)
        else:
            k = np.exp(-0.5 * r2)
            w = -k
        scale = self.amplitude * self.y_std
        mean = self.y_mean + scale * k @ self.alpha
        grad = scale * np.einsum("sn,snd->sd", w * self.alpha[None, :], diff) * self.inv_ls[:d]
        if self.constant_margin is not None:
            S = theta_u.shape[0]
            return mean, grad, np.full(S, self.constant_margin), np.zeros((S, d))
        dsv = theta_u[:, None, :] - self.SV[None, :, :d]  # (S, m, d)
        ksv = np.exp(-self.gamma * (np.einsum("smd,smd->sm", dsv, dsv) + self.sv_v[None, :]))
        margin = ksv @ self.coef + self.intercept
        gmargin = -2.0 * self.gamma * np.einsum("sm,smd->sd", ksv * self.coef[None, :], dsv)
        return mean, grad, margin, gmargin
