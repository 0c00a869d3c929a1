"""CasADi expressions of the fitted models, written from their kernel expansions.

GP mean: y_mean + y_std * sum_i alpha_i k(x, X_i); GP variance: k(x, x) - |L^-1 k(x, X)|^2
(times y_std^2); SVM decision: sum_i a_i exp(-gamma |x - sv_i|^2) + b. Built with MX over the
training matrices (one vectorised node per operation, not n scalar nodes), so first and
second derivatives are exact and cheap. Inputs are on the unit box, as the models saw them.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, Product, Sum, WhiteKernel

from btmg_oc.errors import BtmgError
from btmg_oc.perf.models import FeasibilitySVM, RewardGP

_EPS = 1e-30  # inside sqrt: keeps the derivative of r finite at a training point


def white_noise(kernel) -> float:
    """The WhiteKernel's noise level in a Sum kernel (0 without one)."""
    if isinstance(kernel, Sum):
        return sum(k.noise_level for k in (kernel.k1, kernel.k2) if isinstance(k, WhiteKernel))
    return 0.0


def split_kernel(kernel) -> tuple[float, object]:
    """(signal variance, stationary base kernel) of ConstantKernel * base [+ WhiteKernel]."""
    if isinstance(kernel, Sum):
        parts = [k for k in (kernel.k1, kernel.k2) if not isinstance(k, WhiteKernel)]
        if len(parts) != 1:
            raise BtmgError("CasADi export: expected the kernel ConstantKernel * (Matern | RBF) + WhiteKernel")
        kernel = parts[0]
    if isinstance(kernel, Product) and isinstance(kernel.k1, ConstantKernel):
        return float(kernel.k1.constant_value), kernel.k2
    raise BtmgError("CasADi export: expected the kernel ConstantKernel * (Matern | RBF) + WhiteKernel")


def _kernel_vector(base, x: ca.MX, X: np.ndarray) -> ca.MX:
    """k(x, X_i) for all rows i, as an (n, 1) MX."""
    ls = np.array(
        np.broadcast_to(np.asarray(base.length_scale, dtype=float), (X.shape[1],))
    )  # a contiguous copy: DM misreads broadcast views
    Xs = ca.DM(X / ls)
    xs = x / ca.DM(ls)
    diff = Xs - ca.repmat(xs.T, X.shape[0], 1)
    r2 = ca.sum2(diff * diff)
    # Matern subclasses RBF in scikit-learn: test it first.
    if isinstance(base, Matern) and base.nu == 2.5:
        r = ca.sqrt(r2 + _EPS) * np.sqrt(5.0)
        return (1.0 + r + r * r / 3.0) * ca.exp(-r)
    if isinstance(base, Matern) and base.nu == 1.5:
        r = ca.sqrt(r2 + _EPS) * np.sqrt(3.0)
        return (1.0 + r) * ca.exp(-r)
    if isinstance(base, RBF) and not isinstance(base, Matern):
        return ca.exp(-0.5 * r2)
    raise BtmgError(f"CasADi export: unsupported kernel {base!r} (RBF or Matern 1.5 / 2.5)")


def gp_expressions(model: RewardGP, x: ca.MX, with_std: bool = True) -> tuple[ca.MX, ca.MX | None]:
    """(mean, standard deviation) of the GP's prediction at x (d, 1), in reward units; the
    standard deviation (O(n^2) per evaluation) only `with_std`."""
    gp = model.gp_
    amplitude, base = split_kernel(gp.kernel_)
    X = np.asarray(gp.X_train_, dtype=float)
    k = amplitude * _kernel_vector(base, x, X)
    alpha = np.asarray(gp.alpha_, dtype=float).reshape(-1)
    y_mean, y_std = model.y_mean_, model.y_std_
    mean = y_mean + y_std * ca.dot(ca.DM(alpha), k)
    if not with_std:
        return mean, None
    # L^-1 k by a triangular solve inside the graph would need MX solves; the explicit inverse
    # of the (fixed) Cholesky factor keeps it a matrix-vector product.
    L_inv = np.linalg.solve(gp.L_, np.eye(gp.L_.shape[0]))
    w = ca.mtimes(ca.DM(L_inv), k)
    # As scikit-learn's predict(return_std=True): the prior variance includes the white noise.
    var = ca.fmax(amplitude + white_noise(gp.kernel_) - ca.dot(w, w), 0.0) * y_std**2
    return mean, ca.sqrt(var + 1e-18)


def svm_expression(model: FeasibilitySVM, x: ca.MX) -> ca.MX:
    """The SVM's decision function (signed margin; > 0 feasible) at x (d, 1)."""
    if model.svc_ is None:
        return ca.MX(model.constant_)
    svc = model.svc_
    SV = np.asarray(svc.support_vectors_, dtype=float)
    diff = ca.DM(SV) - ca.repmat(x.T, SV.shape[0], 1)
    k = ca.exp(-model.gamma_ * ca.sum2(diff * diff))
    return ca.dot(ca.DM(np.asarray(svc.dual_coef_, dtype=float).reshape(-1)), k) + float(svc.intercept_[0])


def model_function(reward: RewardGP, feasibility: FeasibilitySVM, d: int, with_std: bool = True) -> ca.Function:
    """casadi.Function "perf_models": x (d, unit box) -> (r_mean, r_std, margin); r_std is 0
    unless `with_std`."""
    x = ca.MX.sym("x", d)
    mean, std = gp_expressions(reward, x, with_std)
    margin = svm_expression(feasibility, x)
    return ca.Function(
        "perf_models", [x], [mean, std if std is not None else ca.MX(0.0), margin], ["x"], ["r_mean", "r_std", "margin"]
    )
