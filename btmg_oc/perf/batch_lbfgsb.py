"""L-BFGS-B on many independent problems at once: one evaluation call per round for all of them.

Each problem (a query start) keeps its own L-BFGS-B state (SciPy's `setulb`, the routine behind
`scipy.optimize.minimize(method="L-BFGS-B")`, driven by reverse communication), so each has its
own line searches, its own iteration count and its own stopping test, and stops alone; only the
function evaluations are batched: in each round every problem still running asks for f and g at
one point, and all those points go to the objective in one (S, d) array. A problem's iterates
are exactly those `minimize` gives it alone when the batched objective returns, row for row,
what it returns for one row (tests/test_perf_query.py checks this against `minimize`).

The objective here costs far more per call than per row (a call into NumPy per operation), so
batching S starts costs little more than one: the PerF query's 8 starts in one pass each round.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import _lbfgsb

# setulb's task codes (scipy >= 1.15): 3 = wants f and g at x, 1 = a new iterate, 4 = converged;
# its task[1] codes 504 / 502 stop on the iteration / evaluation limit (as `minimize` sets them).
_FG, _NEW_X, _STOP = 3, 1, 5
_STOP_MAXITER, _STOP_MAXFUN = 504, 502


@dataclass(frozen=True)
class BatchResult:
    """Per problem: `x` (S, d) the final iterate, `fun` (S,) its objective, `nit` (S,) the
    iterations, `converged` (S,) whether its stopping test (not an iteration, evaluation or
    line-search limit) ended it, `final_index` (S,) the index of `x` among the evaluations of
    that problem (its evaluations in order: `points[owner == i]`)."""

    x: np.ndarray
    fun: np.ndarray
    nit: np.ndarray
    converged: np.ndarray
    final_index: np.ndarray


class _Problem:
    """One problem's L-BFGS-B workspace (as `scipy.optimize._lbfgsb_py._minimize_lbfgsb`)."""

    def __init__(self, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, m: int) -> None:
        n = x0.size
        self.x = np.clip(np.array(x0, dtype=np.float64), lower, upper)
        self.f = np.array(0.0, dtype=np.float64)
        self.g = np.zeros(n, dtype=np.float64)
        self.wa = np.zeros(2 * m * n + 5 * n + 11 * m * m + 8 * m, np.float64)
        self.iwa = np.zeros(3 * n, dtype=np.int32)
        self.task = np.zeros(2, dtype=np.int32)
        self.ln_task = np.zeros(2, dtype=np.int32)
        self.lsave = np.zeros(4, dtype=np.int32)
        self.isave = np.zeros(44, dtype=np.int32)
        self.dsave = np.zeros(29, dtype=np.float64)
        self.nit = 0
        self.nfev = 0
        self.last_x: np.ndarray | None = None  # the last point evaluated, and its f, g
        self.last_fg: tuple[float, np.ndarray] | None = None
        self.evaluated: list[np.ndarray] = []


def minimize_batched(
    fun_and_grad: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    maxiter: int = 15000,
    ftol: float = 2.2204460492503131e-09,
    gtol: float = 1e-5,
    maxcor: int = 10,
    maxfun: int = 15000,
    maxls: int = 20,
) -> BatchResult:
    """Minimise S independent problems of d variables from x0 (S, d) within [lower, upper]
    (d,) by L-BFGS-B, with `minimize(method="L-BFGS-B")`'s options and defaults.

    `fun_and_grad(X, owner)` gets the points X (k, d) of the k <= S problems still running
    that want an evaluation, `owner` (k,) their problem indices (ascending), and returns
    (f (k,), g (k, d))."""
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    S, d = x0.shape
    lower = np.broadcast_to(np.asarray(lower, dtype=np.float64), (d,)).copy()
    upper = np.broadcast_to(np.asarray(upper, dtype=np.float64), (d,)).copy()
    nbd = np.full(d, 2, dtype=np.int32)  # both bounds finite
    nbd[np.isinf(lower) & np.isinf(upper)] = 0
    nbd[~np.isinf(lower) & np.isinf(upper)] = 1
    nbd[np.isinf(lower) & ~np.isinf(upper)] = 3
    low, upp = np.where(np.isinf(lower), 0.0, lower), np.where(np.isinf(upper), 0.0, upper)
    factr = ftol / np.finfo(float).eps
    problems = [_Problem(x, lower, upper, maxcor) for x in x0]
    running = list(range(S))
    while running:
        wanting = []
        for i in running:
            p = problems[i]
            while True:
                _lbfgsb.setulb(
                    maxcor,
                    p.x,
                    low,
                    upp,
                    nbd,
                    p.f,
                    p.g,
                    factr,
                    gtol,
                    p.wa,
                    p.iwa,
                    p.task,
                    p.lsave,
                    p.isave,
                    p.dsave,
                    maxls,
                    p.ln_task,
                )
                if p.task[0] == _FG:
                    # `minimize` evaluates each distinct point once (its first request, x0, was
                    # evaluated when it set up): a repeated point gets the stored values.
                    if p.last_x is not None and (p.x == p.last_x).all():
                        p.f, p.g = p.last_fg[0], p.last_fg[1].copy()
                        continue
                    wanting.append(i)
                    break
                if p.task[0] == _NEW_X:
                    p.nit += 1
                    if p.nit >= maxiter:
                        p.task[0], p.task[1] = _STOP, _STOP_MAXITER
                    elif p.nfev > maxfun:
                        p.task[0], p.task[1] = _STOP, _STOP_MAXFUN
                    continue
                break  # converged, stopped or failed
        if not wanting:
            break
        X = np.array([problems[i].x for i in wanting])
        f, g = fun_and_grad(X, np.array(wanting))
        for row, i in enumerate(wanting):
            p = problems[i]
            p.last_x = X[row].copy()
            p.last_fg = (float(f[row]), np.array(g[row], dtype=np.float64))
            p.f, p.g = p.last_fg[0], p.last_fg[1].copy()
            p.nfev += 1
            p.evaluated.append(p.last_x)
        running = wanting
    final_index = np.empty(S, dtype=int)
    for i, p in enumerate(problems):
        hits = [k for k, x in enumerate(p.evaluated) if np.array_equal(x, p.x)]
        final_index[i] = hits[-1] if hits else len(p.evaluated) - 1
    return BatchResult(
        np.array([p.x for p in problems]),
        np.array([float(p.f) for p in problems]),
        np.array([p.nit for p in problems]),
        np.array([p.task[0] == 4 for p in problems]),
        final_index,
    )
