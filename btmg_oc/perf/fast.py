"""The surrogate's value and θ-gradient in NumPy, batched over query starts.

The kernel expansions of `btmg_oc.perf.surrogate` (as `btmg_oc.perf.export` writes them for
CasADi), for the Matérn 5/2 and RBF kernels of `RewardGP` (the tests check that the mean,
the margin and both θ-gradients agree with the CasADi expressions to 1e-8, for either
kernel), arranged for queries: v is fixed during a query, so its share of every squared
distance to the training points is computed once, and all starts are evaluated in one
vectorised pass, the squared distances and the gradients as matrix products (no (starts x
points x d) temporaries). Its cost is dominated by the kernel's exponentials, one per (start,
training point) and (start, support vector).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from btmg_oc.perf.surrogate import GPExpansion, SVMExpansion

SQRT5 = np.sqrt(5.0)
# Up to this many rows, σ̂'s product with the precision matrix runs a row at a time as a
# symmetric matrix-vector product (one triangle read), above it as one general (S, n) x (n, n)
# product. At n = 2400 on the 2-core machine, rows a time against the general product: 1.0
# against 2.3 ms for 1 row, 3.0 against 4.9 for 3, 3.7 against 4.8 for 4, 7.4 against 5.3
# for 8 (the refinement of `PerF(kappa_refine=...)` runs one row a round).
SYMV_ROWS = 3


class BatchedSurrogate:
    """Mean reward and SVM margin (with θ-gradients) at many θ for one v, on the unit box."""

    def __init__(self, reward: GPExpansion, feasibility: SVMExpansion, d_theta: int) -> None:
        self.amplitude, self.kind = reward.amplitude, reward.kernel
        X, ls = reward.X, reward.length_scale
        self.d = d_theta
        self.Xs = X / ls
        self.Xt = np.ascontiguousarray(self.Xs[:, :d_theta])  # (n, d): the θ part
        self.Xt2 = np.sum(self.Xt**2, axis=1)
        self.inv_ls = 1.0 / ls
        self.alpha = reward.alpha
        self.y_mean, self.y_std = reward.y_mean, reward.y_std
        if feasibility.constant is not None:
            self.constant_margin = float(feasibility.constant)
        else:
            self.constant_margin = None
            self.SV = feasibility.support_vectors
            self.SVt = np.ascontiguousarray(self.SV[:, :d_theta])  # (m, d)
            self.SVt2 = np.sum(self.SVt**2, axis=1)
            self.coef = feasibility.coef
            self.gamma = feasibility.gamma
            self.intercept = feasibility.intercept

    def prepare(self, v_u: np.ndarray) -> None:
        """Fix v (unit box) for the following evaluations."""
        d = self.d
        vs = v_u * self.inv_ls[d:]
        # |x - X_i|^2 = |x_θ|^2 - 2 x_θ.X_iθ + (|X_iθ|^2 + |v - X_iv|^2): the θ-free part once per v.
        self.gp_c = self.Xt2 + np.sum((self.Xs[:, d:] - vs) ** 2, axis=1)  # (n,)
        if self.constant_margin is None:
            self.sv_c = self.SVt2 + np.sum((self.SV[:, d:] - v_u) ** 2, axis=1)  # (m,)

    def enable_std(self, reward: GPExpansion) -> None:
        """Also evaluate the GP's standard deviation (`__call__(..., with_std=True)`), exactly,
        by the cached precision matrix (`GPExpansion.precision`): O(n^2) per row, as one matrix
        product for all rows (a symmetric product a row at a time for up to `SYMV_ROWS`)."""
        self.precision = reward.precision()
        # The Fortran-ordered one of P and P.T (the same matrix, to rounding) for BLAS's
        # symmetric product, which would otherwise copy the n x n matrix at every call.
        P = self.precision
        self._precision_f = P if P.flags.f_contiguous else np.asfortranarray(P) if not P.flags.c_contiguous else P.T
        self.prior = self.amplitude + reward.noise

    def hessians(self, theta_u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d² mean / dθ² (S, d, d), d² margin / dθ² (S, d, d)) at θ (S, d) on the unit box, for
        the IPOPT query's exact Newton steps. For a radial kernel k(ρ) of the scaled distance
        ρ = |z|, z = (θ - X_θ) / ls (v fixed): d²k/dz² = w(ρ) I + u(ρ) z z^T with w = k'(ρ)/ρ
        and u = w'(ρ)/ρ (Matérn 5/2: w = -(5/3)(1 + √5ρ) e^{-√5ρ}, u = (25/3) e^{-√5ρ}; RBF:
        w = -k, u = k), summed over the training points with their weights as one product per
        term (Σ_i c_i z_i z_i^T from precomputed X_i X_i^T). The SVM's RBF in θ itself: w = -2γ
        K, u = 4γ² K."""
        d = self.d
        ts = theta_u * self.inv_ls[:d]
        r2 = self._gp_r2(ts)
        if self.kind == "matern52":
            r = SQRT5 * np.sqrt(r2)
            e = np.exp(-r)
            w = -(5.0 / 3.0) * (1.0 + r) * e
            u = (25.0 / 3.0) * e
        else:
            w = -np.exp(-0.5 * r2)
            u = -w
        scale = self.amplitude * self.y_std
        H = _radial_hessian(ts, self.Xt, self.Xt_outer, w * self.alpha, u * self.alpha)
        hmean = scale * H * (self.inv_ls[:d, None] * self.inv_ls[None, :d])
        S = theta_u.shape[0]
        if self.constant_margin is not None:
            return hmean, np.zeros((S, d, d))
        q = self._svm_q(theta_u)
        ksv = np.exp(-self.gamma * q) * self.coef
        hmargin = _radial_hessian(theta_u, self.SVt, self.SVt_outer, -2.0 * self.gamma * ksv, 4.0 * self.gamma**2 * ksv)
        return hmean, hmargin

    # The rows' outer products for `hessians`, made at its first call (the L-BFGS query
    # never needs them).
    @cached_property
    def Xt_outer(self) -> np.ndarray:
        return _outer_rows(self.Xt)

    @cached_property
    def SVt_outer(self) -> np.ndarray:
        return _outer_rows(self.SVt)

    def _gp_r2(self, ts: np.ndarray) -> np.ndarray:
        """Squared scaled distances (S, n) from θ scaled (S, d) to the training points (v
        prepared)."""
        P = _rows(ts, self.Xt.T)
        P *= 2.0
        r2 = np.subtract(np.sum(ts**2, axis=1)[:, None], P, out=P)
        r2 += self.gp_c[None, :]
        return np.maximum(r2, 0.0, out=r2)

    def _svm_q(self, theta_u: np.ndarray) -> np.ndarray:
        """Squared distances (S, m) from θ (S, d) to the support vectors (v prepared)."""
        Q = _rows(theta_u, self.SVt.T)
        Q *= 2.0
        q = np.subtract(np.sum(theta_u**2, axis=1)[:, None], Q, out=Q)
        q += self.sv_c[None, :]
        return np.maximum(q, 0.0, out=q)

    def __call__(self, theta_u: np.ndarray, with_std: bool = False) -> tuple[np.ndarray, ...]:
        """(mean (S,), d mean / d θ (S, d), margin (S,), d margin / d θ (S, d)) at θ (S, d),
        and with `with_std` (after `enable_std`) (std (S,), d std / d θ (S, d)) too.

        Without `with_std`, row s is bit for bit what θ[s] alone gives: the elementwise work
        runs on all rows at once, the matrix products row by row (a product's rounding depends
        on how many rows BLAS is given, and an optimiser's path on the last bit). The standard
        deviation's (S, n) x (n, n) product takes all rows at once (to about 1e-15)."""
        d = self.d
        ts = theta_u * self.inv_ls[:d]  # (S, d)
        # Squared distances and gradients by matrix products (no (S, n, d) temporaries).
        r2 = self._gp_r2(ts)
        if self.kind == "matern52":
            r = np.sqrt(r2, out=r2)
            r *= SQRT5
            e = np.exp(np.negative(r))
            a = r + 1.0
            k = r * r
            k /= 3.0
            k += a
            k *= e  # (1 + r + r^2 / 3) e^{-r}
            # dk/dθ = -(5/3) (1 + sqrt5 r') e^{-sqrt5 r'} (θ - X)/ls^2 with r' the unscaled distance.
            a *= -(5.0 / 3.0)
            a *= e
            w = a  # (S, n)
        else:
            k = np.exp(-0.5 * r2)
            w = -k
        if with_std:
            std, gstd = self._std(k, w, ts)
        scale = self.amplitude * self.y_std
        k *= scale
        mean = _rows(k, self.alpha) + self.y_mean
        w *= self.alpha[None, :]  # sum_i w_i a_i (ts - X_i) = ts sum_i w_i a_i - (w a) X
        grad = scale * (ts * w.sum(axis=1)[:, None] - _rows(w, self.Xt)) * self.inv_ls[:d]
        extra = (std, gstd) if with_std else ()
        if self.constant_margin is not None:
            S = theta_u.shape[0]
            return mean, grad, np.full(S, self.constant_margin), np.zeros((S, d)), *extra
        q = self._svm_q(theta_u)
        q *= -self.gamma
        ksv = np.exp(q, out=q)
        margin = _rows(ksv, self.coef) + self.intercept
        ksv *= self.coef[None, :]
        gmargin = -2.0 * self.gamma * (theta_u * ksv.sum(axis=1)[:, None] - _rows(ksv, self.SVt))
        return mean, grad, margin, gmargin, *extra

    def _std(self, k: np.ndarray, w: np.ndarray, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(std, d std / d θ) from the base kernel values k (S, n) and their θ-gradient weights
        w (dk_i/dθ = w_i (ts - X_i) / ls): var = (prior - k_a^T P k_a) y_std^2 with k_a =
        amplitude k and P the precision, as scikit-learn's (and the CasADi export's) std."""
        d = self.d
        ka = k * self.amplitude
        if ka.shape[0] <= SYMV_ROWS:  # one triangle of P read per row
            from scipy.linalg import blas

            beta = np.stack([blas.dsymv(1.0, self._precision_f, row, lower=1) for row in ka])
        else:
            beta = ka @ self.precision  # (S, n); P is symmetric
        q = np.einsum("ij,ij->i", ka, beta)
        var = np.maximum(self.prior - q, 0.0) * self.y_std**2
        std = np.sqrt(var + 1e-18)
        bw = beta * w
        dq = 2.0 * self.amplitude * (ts * bw.sum(axis=1)[:, None] - bw @ self.Xt) * self.inv_ls[:d]
        gstd = np.where((var > 0.0)[:, None], -(self.y_std**2) * dq / (2.0 * std[:, None]), 0.0)
        return std, gstd


def _outer_rows(X: np.ndarray) -> np.ndarray:
    """The rows' outer products X_i X_i^T, flattened: (n, d * d)."""
    return np.einsum("ni,nj->nij", X, X).reshape(len(X), -1)


def _radial_hessian(x: np.ndarray, X: np.ndarray, XX: np.ndarray, cw: np.ndarray, cu: np.ndarray) -> np.ndarray:
    """Σ_i (cw_i I + cu_i (x - X_i)(x - X_i)^T) for each row of x (S, d): (S, d, d), with
    cw, cu (S, n) and XX the rows X_i X_i^T flattened (n, d * d)."""
    S, d = x.shape
    total = cu.sum(axis=1)
    cX = cu @ X  # (S, d)
    H = (cu @ XX).reshape(S, d, d)
    H += total[:, None, None] * np.einsum("si,sj->sij", x, x)
    H -= np.einsum("si,sj->sij", x, cX) + np.einsum("si,sj->sij", cX, x)
    H += cw.sum(axis=1)[:, None, None] * np.eye(d)
    return H


def _rows(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B one row of A at a time (each row's product rounded as for that row alone)."""
    if A.shape[0] == 1:
        return A @ B
    out = np.empty((A.shape[0],) + B.shape[1:])
    for s in range(A.shape[0]):
        out[s : s + 1] = A[s : s + 1] @ B
    return out
