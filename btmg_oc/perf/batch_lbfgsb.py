"""L-BFGS-B on many independent problems at once: one evaluation call per round for all of them.

Each problem (a query start) runs SciPy's public `scipy.optimize.minimize(method="L-BFGS-B")`
in a greenlet of its own (a coroutine: no thread, no parallelism), so each has its own line
searches, its own iteration count and its own stopping test, and stops alone; only the
function evaluations are batched. A problem's objective hands its point back to the driver
and is suspended; once every problem still running has handed one in, the points go to the
objective in one (S, d) array (ascending problem order), and each problem is resumed with its
own row. A problem's iterates are exactly those `minimize` gives it alone when the
batched objective returns, row for row, what it returns for one row (tests/test_perf_query.py
checks this against `minimize`).

The objective here costs far more per call than per row (a call into NumPy per operation), so
batching S starts costs little more than one: the PerF query's 8 starts in one pass each round.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import greenlet
import numpy as np
from scipy.optimize import Bounds, minimize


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
        (f (k,), g (k, d)). An exception it raises is raised here (the suspended problems are
    dropped with their greenlets)."""
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    S, d = x0.shape
    bounds = Bounds(
        np.broadcast_to(np.asarray(lower, dtype=np.float64), (d,)),
        np.broadcast_to(np.asarray(upper, dtype=np.float64), (d,)),
    )
    options = {"maxiter": maxiter, "ftol": ftol, "gtol": gtol, "maxcor": maxcor, "maxfun": maxfun, "maxls": maxls}
    driver = greenlet.getcurrent()

    def problem(i: int):
        def objective(x: np.ndarray) -> tuple[float, np.ndarray]:
            return driver.switch((i, np.array(x, dtype=np.float64)))  # resumed with (f, g)

        return i, minimize(objective, x0[i], jac=True, method="L-BFGS-B", bounds=bounds, options=options)

    problems = [greenlet.greenlet(problem, parent=driver) for _ in range(S)]
    evaluated: list[list[np.ndarray]] = [[] for _ in range(S)]
    results: list = [None] * S
    wanting: dict[int, np.ndarray] = {}

    def went_on(message) -> None:
        # A problem hands back either (i, point to evaluate) or, once finished, (i, its result).
        i, payload = message
        if isinstance(payload, np.ndarray):
            wanting[i] = payload
        else:
            results[i] = payload

    for i, p in enumerate(problems):
        went_on(p.switch(i))
    while wanting:
        owner = np.array(sorted(wanting))
        X = np.array([wanting[i] for i in owner])
        wanting.clear()
        f, g = fun_and_grad(X, owner)
        for row, i in enumerate(owner):
            evaluated[i].append(X[row].copy())
            went_on(problems[i].switch((float(f[row]), np.array(g[row], dtype=np.float64))))
    final_index = np.empty(S, dtype=int)
    for i, res in enumerate(results):
        hits = [k for k, x in enumerate(evaluated[i]) if np.array_equal(x, res.x)]
        final_index[i] = hits[-1] if hits else len(evaluated[i]) - 1
    return BatchResult(
        np.array([res.x for res in results]),
        np.array([float(res.fun) for res in results]),
        np.array([res.nit for res in results]),
        np.array([res.status == 0 for res in results]),
        final_index,
    )
