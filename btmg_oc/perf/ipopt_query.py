"""The IPOPT query: one NLP over all starts of a query, built once per model and reused.

The reward estimate's cap (`min(r̂, cap)`) is a kink: IPOPT's dual infeasibility cannot fall
below the gradient's jump there, so a start that ends on the cap ran to the iteration limit
(5 of 8 starts on the shipped obstacle campaign, smooth mode, 2.1 s a query). The NLP takes
the cap in epigraph form instead, which has the same maximisers and is smooth: a variable t
per start with t <= r̂(θ) as a constraint and t <= cap as its bound (t in units of the
training rewards' range, as the objective: in reward units its gradient would be 1 / range,
which IPOPT's tolerances take for converged at once).

For S starts, θ_u in [0, 1]^d (unit box) and t each, as one NLP (the starts are independent
blocks; one batched evaluation serves all of them at every IPOPT call):
    minimise  Σ_s -t_s + [smooth] mu (1 - f̂(m_s)) / range
    subject to r̂(θ_s) / range - t_s >= 0,   t_s <= cap / range
               m_s >= 0                      (paper mode always; smooth with `constraint`)
with m the SVM margin less the threshold and f̂ = sigmoid(m / tau). The objective is in units
of the training rewards' range, as for L-BFGS, so that IPOPT's tolerances mean the same for
any task. The first and second derivatives come from the model's evaluator (`Parts`: the
batched kernel expansions in NumPy, exact); IPOPT then takes Newton steps on the exact
Hessian of the Lagrangian, block diagonal over the starts, each block made positive definite
(its eigenvalues' absolute values): IPOPT's own correction of an indefinite Hessian adds one
multiple of the identity to all of it, which damps every start's step by the most indefinite
start's (on one variation of the shipped obstacle campaign, smooth mode: 52 IPOPT iterations
against 23). Where the evaluator has no second derivatives (the GP's σ̂ in the estimate),
IPOPT approximates them by limited-memory BFGS. v is fixed during a query (a parameter of the
evaluator, never a decision variable).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from btmg_oc.errors import BtmgError

# IPOPT's own tolerance 1e-6 (objective in units of the reward range), and stop where 3
# iterates in a row are acceptable (error < 1e-3) with a relative objective change < 1e-7,
# the test L-BFGS-B stops on (`ftol`).
IPOPT_DEFAULTS: dict[str, object] = {
    "tol": 1e-6,
    "acceptable_tol": 1e-3,
    "acceptable_iter": 3,
    "acceptable_obj_change_tol": 1e-7,
    "max_iter": 100,
    "mu_strategy": "adaptive",
    "print_level": 0,
    "sb": "yes",
}

# At θ (S, d) on the unit box, with hessian False: (r̂ (S,), dr̂/dθ (S, d), m (S,), dm/dθ (S, d));
# with hessian True: (d²r̂/dθ² (S, d, d), d²m/dθ² (S, d, d)). r̂ in reward units before the
# cap; m the margin less the threshold.
Parts = Callable[[np.ndarray, bool], tuple[np.ndarray, ...]]


@dataclass(frozen=True)
class QueryProblem:
    """What the query's NLP maximises. d: θ's dimension; smooth: the objective carries the
    smooth feasibility penalty mu (1 - f̂); constrained: m >= 0 is a constraint; mu (reward
    units), tau (margin units), cap (reward units, None: no cap); unit: 1 / the training
    rewards' range; exact_hessian: the evaluator gives second derivatives."""

    d: int
    smooth: bool
    constrained: bool
    mu: float
    tau: float
    cap: float | None
    unit: float
    exact_hessian: bool


class _Cache:
    """The evaluator's parts at the last point, shared by every function IPOPT calls there."""

    def __init__(self, problem: QueryProblem, n: int) -> None:
        self.problem, self.n = problem, n
        self.parts: Parts | None = None
        self._x = self._first = self._hx = self._second = None

    def set(self, parts: Parts) -> None:
        self.parts, self._x, self._hx = parts, None, None
        self.visited: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def split(self, x) -> tuple[np.ndarray, np.ndarray]:
        X = np.asarray(x, dtype=float).reshape(self.n, self.problem.d + 1)
        return X[:, :-1], X[:, -1]

    def first(self, x) -> tuple[np.ndarray, ...]:
        x = np.asarray(x, dtype=float).reshape(-1)
        if self._x is None or not np.array_equal(x, self._x):
            self.store(x, self.parts(self.split(x)[0], False))
        return self._first

    def store(self, x: np.ndarray, first: tuple[np.ndarray, ...]) -> None:
        """Keep the first-order parts `first` evaluated at x (and x among the visited points)."""
        self._x, self._first = np.array(x, dtype=float).reshape(-1), first
        self.visited.append((self.split(self._x)[0].copy(), first[0], first[2]))

    def second(self, x) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float).reshape(-1)
        if self._hx is None or not np.array_equal(x, self._hx):
            self._hx, self._second = x.copy(), self.parts(self.split(x)[0], True)
        return self._second


def _sigmoid(m: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f̂ = sigmoid(m / tau) and its first and second derivatives in m."""
    f = 1.0 / (1.0 + np.exp(-m / tau))
    d1 = f * (1.0 - f) / tau
    return f, d1, d1 * (1.0 - 2.0 * f) / tau


def _absolute(H: np.ndarray) -> np.ndarray:
    """Each symmetric block of H (S, d, d) with its eigenvalues replaced by their absolute
    values (floored at 1e-8 of the largest): positive definite, the same where it was."""
    lam, V = np.linalg.eigh(H)
    size = np.abs(lam)
    floor = 1e-8 * np.maximum(size.max(axis=1, keepdims=True), 1e-12)
    return np.einsum("sij,sj,skj->sik", V, np.maximum(size, floor), V)


class _Oracle:
    """The NLP's values and derivatives (see the module's docstring) from the cache, with
    their CasADi sparsity patterns; x = (θ_1, t_1, ..., θ_S, t_S)."""

    def __init__(self, problem: QueryProblem, n: int, convexify: bool = True) -> None:
        self.p, self.n, self.cache = problem, n, _Cache(problem, n)
        self.convexify = convexify
        d, w = problem.d, problem.d + 1
        self.nx = n * w
        self.rows_per_start = 2 if problem.constrained else 1
        self.ng = n * self.rows_per_start
        rows, cols = [], []
        for s in range(n):
            r = s * self.rows_per_start
            rows += [r] * w
            cols += list(range(s * w, s * w + w))  # r̂ - t: θ_s and t_s
            if problem.constrained:
                rows += [r + 1] * d
                cols += list(range(s * w, s * w + d))
        self.jac_sparsity = ca.Sparsity.triplet(self.ng, self.nx, rows, cols)
        hr, hc = [], []
        for s in range(n):
            for j in range(d):
                for i in range(j + 1):  # the upper triangle of each θ block
                    hr.append(s * w + i)
                    hc.append(s * w + j)
        self.hess_sparsity = ca.Sparsity.triplet(self.nx, self.nx, hr, hc)
        # Each pattern's nonzeros (CasADi's order) as indices into the blocks they come from.
        self._jac_index = tuple(np.array(a) for a in self.jac_sparsity.get_triplet())
        self._hess_index = hrow, hcol = tuple(np.array(a) for a in self.hess_sparsity.get_triplet())
        start = hcol // w
        self._hess_block = (start, hrow - start * w, hcol - start * w)  # (s, i, j) of H[s, i, j]

    def f(self, x) -> float:
        _, t = self.cache.split(x)
        value = -t.sum()
        if self.p.smooth:
            margin = self.cache.first(x)[2]
            value += self.p.unit * self.p.mu * (1.0 - _sigmoid(margin, self.p.tau)[0]).sum()
        return float(value)

    def grad_f(self, x) -> np.ndarray:
        G = np.zeros((self.n, self.p.d + 1))
        G[:, -1] = -1.0
        if self.p.smooth:
            _, _, margin, gmargin = self.cache.first(x)
            G[:, :-1] = -self.p.unit * self.p.mu * _sigmoid(margin, self.p.tau)[1][:, None] * gmargin
        return G.reshape(-1)

    def g(self, x) -> np.ndarray:
        _, t = self.cache.split(x)
        mean, _, margin, _ = self.cache.first(x)
        columns = [self.p.unit * mean - t] + ([margin] if self.p.constrained else [])
        return np.stack(columns, axis=1).reshape(-1)

    def jac_g(self, x) -> np.ndarray:
        _, gmean, _, gmargin = self.cache.first(x)
        n, d, k = self.n, self.p.d, self.rows_per_start
        J = np.zeros((n, k, n, d + 1))
        s = np.arange(n)
        J[s, 0, s, :d] = self.p.unit * gmean
        J[s, 0, s, d] = -1.0
        if self.p.constrained:
            J[s, 1, s, :d] = gmargin
        J = J.reshape(self.ng, self.nx)
        return J[self._jac_index]

    def hess_lag(self, x, lam_f: float, lam_g: np.ndarray) -> np.ndarray:
        hmean, hmargin = self.cache.second(x)
        lam = np.asarray(lam_g, dtype=float).reshape(self.n, self.rows_per_start)
        H = self.p.unit * lam[:, 0, None, None] * hmean
        if self.p.constrained:
            H += lam[:, 1, None, None] * hmargin
        if self.p.smooth:
            _, _, margin, gmargin = self.cache.first(x)
            _, d1, d2 = _sigmoid(margin, self.p.tau)
            outer = np.einsum("si,sj->sij", gmargin, gmargin)
            H -= (lam_f * self.p.unit * self.p.mu) * (d1[:, None, None] * hmargin + d2[:, None, None] * outer)
        if self.convexify:
            H = _absolute(H)
        return H[self._hess_block]


class _Function(ca.Callback):
    """A CasADi function computed in Python: `compute(*inputs)` -> outputs (arrays of each
    output's nonzeros, in CasADi's order), with its Jacobian (for the NLP's own derivative checks) from `jacobian(name,
    opts)` where given."""

    def __init__(self, name, sp_in, sp_out, compute, names_in=None, names_out=None, jacobian=None, opts=None):
        ca.Callback.__init__(self)
        self.sp_in, self.sp_out, self.compute, self.jacobian = sp_in, sp_out, compute, jacobian
        self.names_in = names_in or [f"i{i}" for i in range(len(sp_in))]
        self.names_out = names_out or [f"o{i}" for i in range(len(sp_out))]
        self.construct(name, opts or {})

    def get_n_in(self) -> int:
        return len(self.sp_in)

    def get_n_out(self) -> int:
        return len(self.sp_out)

    def get_name_in(self, i: int) -> str:
        return self.names_in[i]

    def get_name_out(self, i: int) -> str:
        return self.names_out[i]

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return self.sp_in[i]

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self.sp_out[i]

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg, res) -> int:
        # The buffers hold the nonzeros (column-major), read and written in place: no DM is
        # made (a DM conversion costs about as much as the kernel expansion at one point).
        inputs = [np.frombuffer(a, dtype=float) if a is not None else None for a in arg]
        for buffer, value in zip(res, self.compute(*inputs)):
            if buffer is not None:
                np.frombuffer(buffer, dtype=float)[:] = value
        return 0

    def has_jacobian(self) -> bool:
        return self.jacobian is not None

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = self.jacobian(name, opts)  # kept alive with self
        return self._jacobian


class IpoptQuery:
    """The query's NLP (see the module's docstring) for `n_starts` starts, built once:
    `solve(parts, starts)` solves it for the evaluator of one v.

    options: IPOPT options over `IPOPT_DEFAULTS` (names as IPOPT's own, values numbers or
    strings)."""

    def __init__(self, problem: QueryProblem, n_starts: int, options: dict | None = None) -> None:
        self.problem, self.n_starts = problem, int(n_starts)
        self.requested = dict(options or {})
        defaults = dict(IPOPT_DEFAULTS)
        if not problem.exact_hessian:
            defaults["hessian_approximation"] = "limited-memory"
        self.options = {**defaults, **self.requested}
        self.oracle = oracle = _Oracle(problem, self.n_starts)
        dense = ca.Sparsity.dense
        x_sp, empty, scalar = dense(oracle.nx, 1), ca.Sparsity(0, 0), dense(1, 1)
        g_sp = dense(oracle.ng, 1)

        def jacobian_of(compute, out_sp, jac_sp):
            return lambda name, opts: _Function(name, [x_sp, out_sp], [jac_sp], compute, opts=opts)

        self._f = _Function(
            "perf_query_f",
            [x_sp],
            [scalar],
            lambda x: [oracle.f(x)],
            jacobian=jacobian_of(lambda x, _: [oracle.grad_f(x)[None, :]], scalar, dense(1, oracle.nx)),
        )
        self._g = _Function(
            "perf_query_g",
            [x_sp],
            [g_sp],
            lambda x: [oracle.g(x)],
            jacobian=jacobian_of(lambda x, _: [oracle.jac_g(x)], g_sp, oracle.jac_sparsity),
        )
        self._grad_f = _Function(
            "perf_query_grad_f",
            [x_sp, empty],
            [scalar, x_sp],
            lambda x, p: [oracle.f(x), oracle.grad_f(x)],
            ["x", "p"],
            ["f", "grad_f_x"],
        )
        self._jac_g = _Function(
            "perf_query_jac_g",
            [x_sp, empty],
            [g_sp, oracle.jac_sparsity],
            lambda x, p: [oracle.g(x), oracle.jac_g(x)],
            ["x", "p"],
            ["g", "jac_g_x"],
        )
        x = ca.MX.sym("x", oracle.nx)
        nlp = {"x": x, "f": self._f(x), "g": self._g(x)}
        opts = {"print_time": False, "ipopt": self.options, "grad_f": self._grad_f, "jac_g": self._jac_g}
        if problem.exact_hessian:
            self._hess = _Function(
                "perf_query_hess_lag",
                [x_sp, empty, scalar, g_sp],
                [oracle.hess_sparsity],
                lambda x, p, lam_f, lam_g: [oracle.hess_lag(x, float(lam_f[0]), lam_g)],
                ["x", "p", "lam_f", "lam_g"],
                ["hess_gamma_x_x"],
            )
            opts["hess_lag"] = self._hess
        try:
            self.solver = ca.nlpsol("perf_query", "ipopt", nlp, opts)
        except RuntimeError as exc:
            reason = str(exc).strip().splitlines()[-1].rpartition(".cpp:")[2].partition(": ")[2] or str(exc)
            raise BtmgError(f"ipopt_options: IPOPT refused the options {options!r}: {reason}") from None
        self.stats: list[dict] = []
        w = problem.d + 1
        lbx, ubx = np.zeros((self.n_starts, w)), np.ones((self.n_starts, w))
        lbx[:, -1] = -np.inf
        ubx[:, -1] = np.inf if problem.cap is None else problem.unit * problem.cap
        self._bounds = {"lbx": lbx.reshape(-1), "ubx": ubx.reshape(-1), "lbg": 0.0, "ubg": np.inf}

    def solve(self, parts: Parts, starts: np.ndarray) -> tuple[np.ndarray, list[tuple[np.ndarray, ...]]]:
        """(the solution from each start (n_starts, d; unit box, clipped to it), the points
        IPOPT evaluated on the way: (θ (n_starts, d), r̂ (n_starts,), m (n_starts,)) per
        evaluation, in order, starts included) for this evaluator, all starts in one solve."""
        starts = np.asarray(starts, dtype=float)
        if starts.shape != (self.n_starts, self.problem.d):
            raise ValueError(f"IpoptQuery.solve: expected starts of shape {(self.n_starts, self.problem.d)}")
        cache = self.oracle.cache
        cache.set(parts)
        first = parts(starts, False)
        mean = first[0]
        t0 = self.problem.unit * (mean if self.problem.cap is None else np.minimum(mean, self.problem.cap))
        x0 = np.hstack([starts, t0[:, None]]).reshape(-1)
        cache.store(x0, first)  # IPOPT's first evaluation is at x0: it is this one
        sol = self.solver(x0=x0, **self._bounds)
        stats = self.solver.stats()
        if stats.get("return_status") in ("Invalid_Option", "Invalid_Problem_Definition"):
            raise BtmgError(f"ipopt_options: IPOPT refused the options {self.options!r}")
        self.stats = [stats]
        X = np.asarray(sol["x"]).reshape(self.n_starts, self.problem.d + 1)
        return np.clip(X[:, :-1], 0.0, 1.0), cache.visited
