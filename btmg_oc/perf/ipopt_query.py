"""The IPOPT query: one NLP per model, over θ (unit box) for a fixed v, built once and reused
across starts and queries.

The objective (and, where asked, the SVM-margin constraint) is a CasADi callback onto the
NumPy evaluator of the query (`PerF._evaluator`: the batched kernel expansions, exact first
derivatives), not a CasADi graph over the 2400 training points: evaluating that graph, its
gradient and its Hessian cost 0.35, 1.2 and 3.9 ms a point on the shipped obstacle campaign
(measured on this 2-core machine), against 0.07 ms for value and gradient in NumPy. v is a
fixed parameter of the evaluator (its share of every kernel distance computed once per query,
as for L-BFGS), never a decision variable. With first derivatives only, IPOPT approximates the
Hessian by limited-memory BFGS (`hessian_approximation = limited-memory`), which also spares
the exact Hessian's cost of about 3 gradients.

The NLP for θ_u in [0, 1]^d:
    minimise  -s(θ_u) / range           (s: the smooth surrogate, or the capped reward
                                         estimate in paper mode, see `PerF`)
    subject to margin(θ_u) >= 0          (margin less the threshold; paper mode always, smooth
                                         mode with `constraint=True`)
The objective is divided by the training rewards' range, as for L-BFGS, so that IPOPT's
tolerances mean the same for any task.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from btmg_oc.errors import BtmgError

# The defaults, measured on the shipped obstacle campaign (smooth mode, 6 test variations, 8
# starts; machine busy): a limited-memory Hessian; IPOPT's own tolerance 1e-6 (objective in
# units of the reward range), and stop where 3 iterates in a row are acceptable (dual
# infeasibility < 1e-3) with a relative objective change < 1e-7, the test L-BFGS-B stops on
# (`ftol`). With the acceptable-level stop, IPOPT took a median 24 iterations a start and
# 1.4-2.1 s a query (the surrogate value at its answer within -11 .. +1 reward units of
# L-BFGS's, median +0.2); without it, 100 iterations (the limit) for most starts and 5.7 s.
IPOPT_DEFAULTS: dict[str, object] = {
    "hessian_approximation": "limited-memory",
    "tol": 1e-6,
    "acceptable_tol": 1e-3,
    "acceptable_iter": 3,
    "acceptable_obj_change_tol": 1e-7,
    "max_iter": 100,
    "mu_strategy": "adaptive",
    "print_level": 0,
    "sb": "yes",
}

# (value (S,), gradient (S, d), margin (S,), margin gradient (S, d)) at θ_u (S, d).
Evaluate = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


class _Cache:
    """The last point's evaluation, shared by the objective and its Jacobian (IPOPT asks for
    the value and the gradient at the same point one after the other)."""

    def __init__(self, d: int) -> None:
        self.d = d
        self.evaluate: Evaluate | None = None
        self.x: np.ndarray | None = None
        self.out: tuple | None = None
        self.calls = 0

    def set(self, evaluate: Evaluate) -> None:
        self.evaluate, self.x, self.out = evaluate, None, None

    def at(self, x) -> tuple[float, np.ndarray, float, np.ndarray]:
        x = np.asarray(x, dtype=float).reshape(-1)
        if self.x is None or not np.array_equal(x, self.x):
            value, grad, margin, gmargin = self.evaluate(x[None, :])
            self.x, self.out = x.copy(), (float(value[0]), grad[0], float(margin[0]), gmargin[0])
            self.calls += 1
        return self.out


class _Jacobian(ca.Callback):
    """d(objective, margin) / dθ_u: inputs θ_u and the nominal outputs, outputs 1 x d each."""

    def __init__(self, name: str, cache: _Cache, n_out: int, opts: dict) -> None:
        ca.Callback.__init__(self)
        self.cache, self.n_outputs = cache, n_out
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 1 + self.n_outputs

    def get_n_out(self) -> int:
        return self.n_outputs

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.cache.d, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, self.cache.d)

    def eval(self, arg):
        _, grad, _, gmargin = self.cache.at(arg[0])
        return [ca.DM(grad).T, ca.DM(gmargin).T][: self.n_outputs]


class _Surrogate(ca.Callback):
    """θ_u -> (objective[, margin]) from the cache's evaluator."""

    def __init__(self, name: str, cache: _Cache, with_margin: bool, opts: dict | None = None) -> None:
        ca.Callback.__init__(self)
        self.cache, self.n_outputs = cache, 2 if with_margin else 1
        self.construct(name, opts or {})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return self.n_outputs

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.cache.d, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg):
        value, _, margin, _ = self.cache.at(arg[0])
        return [value, margin][: self.n_outputs]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = _Jacobian(name, self.cache, self.n_outputs, opts)  # kept alive with self
        return self._jacobian


class IpoptQuery:
    """The query's NLP (see the module's docstring), built once: `solve(evaluate, starts)`
    solves it from each start for the evaluator of one v.

    d: θ's dimension; with_margin: the constraint margin >= 0; options: IPOPT options over
    `IPOPT_DEFAULTS` (names as IPOPT's own, values numbers or strings)."""

    def __init__(self, d: int, with_margin: bool, options: dict | None = None) -> None:
        self.requested = dict(options or {})
        self.options = {**IPOPT_DEFAULTS, **self.requested}
        self.cache = _Cache(d)
        self.with_margin = with_margin
        self._surrogate = _Surrogate("perf_surrogate", self.cache, with_margin)
        x = ca.MX.sym("theta_u", d)
        out = self._surrogate(x)
        out = out if isinstance(out, (list, tuple)) else [out]
        nlp = {"x": x, "f": out[0]}
        if with_margin:
            nlp["g"] = out[1]
        try:
            self.solver = ca.nlpsol("perf_query", "ipopt", nlp, {"print_time": False, "ipopt": self.options})
        except RuntimeError as exc:
            reason = str(exc).strip().splitlines()[-1].rpartition(".cpp:")[2].partition(": ")[2] or str(exc)
            raise BtmgError(f"ipopt_options: IPOPT refused the options {options!r}: {reason}") from None
        self.stats: list[dict] = []

    def solve(self, evaluate: Evaluate, starts: np.ndarray) -> np.ndarray:
        """The solution (unit box, clipped to it) from each start (S, d) for this evaluator."""
        self.cache.set(evaluate)
        self.stats = []
        kwargs = {"lbg": 0.0, "ubg": np.inf} if self.with_margin else {}
        out = []
        for x0 in starts:
            sol = self.solver(x0=x0, lbx=0.0, ubx=1.0, **kwargs)
            stats = self.solver.stats()
            if stats.get("return_status") in ("Invalid_Option", "Invalid_Problem_Definition"):
                raise BtmgError(f"ipopt_options: IPOPT refused the options {self.options!r}")
            self.stats.append(stats)
            out.append(np.clip(np.asarray(sol["x"]).ravel(), 0.0, 1.0))
        return np.array(out)
