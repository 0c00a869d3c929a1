"""CasADi expressions of the fitted models, written from their kernel expansions.

GP mean: y_mean + y_std * sum_i alpha_i k(x, X_i); GP variance: k(x, x) - |L^-1 k(x, X)|^2
(times y_std^2); SVM decision: sum_i a_i exp(-gamma |x - sv_i|^2) + b. Built with MX over the
training matrices (one vectorised node per operation, not n scalar nodes), so first and
second derivatives are exact and cheap. Inputs are on the unit box, as the models saw them.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from btmg_oc.perf.surrogate import GPExpansion, SVMExpansion

_EPS = 1e-30  # inside sqrt: keeps the derivative of r finite at a training point


def _kernel_vector(gp: GPExpansion, x: ca.MX) -> ca.MX:
    """k(x, X_i) for all rows i (without the amplitude), as an (n, 1) MX."""
    X, ls = gp.X, np.ascontiguousarray(gp.length_scale)  # contiguous: DM misreads broadcast views
    Xs = ca.DM(X / ls)
    xs = x / ca.DM(ls)
    diff = Xs - ca.repmat(xs.T, X.shape[0], 1)
    r2 = ca.sum2(diff * diff)
    if gp.kernel == "matern52":
        r = ca.sqrt(r2 + _EPS) * np.sqrt(5.0)
        return (1.0 + r + r * r / 3.0) * ca.exp(-r)
    return ca.exp(-0.5 * r2)


def gp_expressions(gp: GPExpansion, x: ca.MX, with_std: bool = True) -> tuple[ca.MX, ca.MX | None]:
    """(mean, standard deviation) of the GP's prediction at x (d, 1), in reward units; the
    standard deviation (O(n^2) per evaluation) only `with_std`."""
    k = gp.amplitude * _kernel_vector(gp, x)
    mean = gp.y_mean + gp.y_std * ca.dot(ca.DM(gp.alpha), k)
    if not with_std:
        return mean, None
    if gp.P is not None:  # the inducing-point approximation: k^T P k
        quadratic = ca.dot(k, ca.mtimes(ca.DM(gp.P), k))
    else:
        # L^-1 k by a triangular solve inside the graph would need MX solves; the explicit
        # inverse of the (fixed) Cholesky factor keeps it a matrix-vector product.
        L_inv = np.linalg.solve(gp.L, np.eye(gp.L.shape[0]))
        w = ca.mtimes(ca.DM(L_inv), k)
        quadratic = ca.dot(w, w)
    # As scikit-learn's predict(return_std=True): the prior variance includes the white noise.
    var = ca.fmax(gp.amplitude + gp.noise - quadratic, 0.0) * gp.y_std**2
    return mean, ca.sqrt(var + 1e-18)


def svm_expression(svm: SVMExpansion, x: ca.MX) -> ca.MX:
    """The SVM's decision function (signed margin; > 0 feasible) at x (d, 1)."""
    if svm.constant is not None:
        return ca.MX(svm.constant)
    SV = svm.support_vectors
    diff = ca.DM(SV) - ca.repmat(x.T, SV.shape[0], 1)
    k = ca.exp(-svm.gamma * ca.sum2(diff * diff))
    return ca.dot(ca.DM(svm.coef), k) + svm.intercept


def model_function(reward: GPExpansion, feasibility: SVMExpansion, d: int, with_std: bool = True) -> ca.Function:
    """casadi.Function "perf_models": x (d, unit box) -> (r_mean, r_std, margin); r_std is 0
    unless `with_std`."""
    x = ca.MX.sym("x", d)
    mean, std = gp_expressions(reward, x, with_std)
    margin = svm_expression(feasibility, x)
    return ca.Function(
        "perf_models", [x], [mean, std if std is not None else ca.MX(0.0), margin], ["x"], ["r_mean", "r_std", "margin"]
    )
