"""An optimal-control motion generator: joint trajectories planned by IPOPT, tracked by the
impedance law.

The problem (frame `world`, SI units). From the current joint state (q0, qd0, qdd0) to a TCP
goal position, optionally through via targets, over N equal intervals of length h = T / N
with the duration T free:

    minimise   w_T T  +  sum_k h |u_k / j_max|^2  +  w_v sum_k h |qd_k / qd_max|^2
    subject to (q, qd, qdd)_{k+1} = exact integration of the jerk u_k over h (a triple
                   integrator: q_k + h qd_k + h^2/2 qdd_k + h^3/6 u_k, ...)
               joint position, velocity, acceleration bounds at the knots, jerk bounds on u;
               at S check points (the knots and `samples` points inside each interval):
                 joint velocity bounds, the TCP speed limit (chord / time between points),
                 the tool's z axis within `tilt_tolerance` of world -z,
                 the tool box above the floor by `floor_clearance`,
                 for each obstacle box: a separating plane (n, c), |n| <= 1, with every
                 tool-box vertex on one side (n.a - c >= d / 2) and every obstacle vertex
                 on the other (c - n.b >= d / 2): the two boxes are then at least d apart,
                 d = sqrt(clearance^2 + L^2 / 4), L the longest chord between check
                 points, so that the motion between them keeps the clearance too;
               p_tcp(q_N) = goal, qd_N = qdd_N = 0; |p_tcp(q_k_i) - via_i| <= via_tolerance.

Why direct transcription with piecewise-constant jerk. The jerk limit is a simple bound on
the controls, and the integration is exact (a polynomial), so the knots carry no integration
error and the continuity constraints are sparse and polynomial: what multiple shooting gives
without an integrator inside the NLP. Collocation would need more points per interval for
the same path accuracy, and a free-time problem stays bilinear in h. The separating-plane
clearance is exact for two convex boxes (it holds iff they are at least m apart) and smooth
(bilinear), unlike the box-to-box distance, whose gradient jumps between features.
Kinematics: `btmg_oc.robot.symbolic.forward_kinematics_function`, the CasADi expansion of the
robot's Pinocchio model. No dynamics: the impedance law turns the planned TCP motion into
torques, and the joint limits here are kinematic.

Speed. The NLP is built once per structure (robot, number of obstacles and vias, settings)
and kept in an `OcpSolverCache` (owned by whoever plans: a task, a benchmark); obstacles,
goal, vias, clearance, floor and weights are NLP parameters, so a new scene reuses the solver.
With a C compiler, the NLP's functions are generated as C, compiled once into a shared
library in a cache folder (keyed by a hash of the source) and loaded by IPOPT; without one
(or with `codegen="none"`), CasADi's virtual machine evaluates them: the same problem, slower.
Each solve is warm-started from the previous solution of the same solver (primal and dual).

Execution. `PlannedMotionGenerator` samples the plan at the control period and hands its TCP
pose and velocity (Pinocchio forward kinematics of the planned joints) to the impedance law;
Ruckig's Cartesian generator takes over for ordinary targets and after a plan, so that set
points stay jerk limited between plans. A failed or timed-out solve starts no motion: the set
point stays where it is and the caller gets the reason.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from btmg_oc.errors import BtmgError
from btmg_oc.mg.codegen import cache_folder, compiled_library, find_compiler
from btmg_oc.mg.trajectory import CartesianMotionGenerator, SetPoint
from btmg_oc.planning import PlanOutcome, PlanRequest
from btmg_oc.robot.description import tool_box
from btmg_oc.robot.model import Robot
from btmg_oc.robot.symbolic import forward_kinematics_function

CODEGEN_MODES = ("auto", "c", "none")
_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
# IPOPT statuses that count as a solution (after our own check of the constraints).
_ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# IPOPT options of the warm-started solver: start at the previous solution with its
# multipliers (warm_start_init_point), pushed only 1e-3 into the interior, and a monotone
# barrier from mu = 3e-3 (the adaptive strategy's quality-function search costs extra linear
# solves each iteration, and from a near-optimal point it saved no iterations). Measured on
# the obstacle-ocp task's test variations (LHS seed 7), each solve warm from the previous
# variation's plan, the variants alternated in one run (the machine busy; CPU time): on 20,
# the former options (`FORMER_WARM_START_OPTIONS`) 24 iterations, 51 ms (medians), these with
# mu_init 1e-3 and tol 1e-6 18, 31 ms (with `OcpSettings.knot_variables_at_knots`; without it
# 23 -> 18 iterations, 116 -> 72 ms). On 40, mu_init 1e-3 / 3e-3 / 1e-2 (tol 1e-7): medians
# 18 / 19 / 22 iterations, 33 / 35 / 38 ms, but the slowest plans 52 / 35 / 27 iterations and
# 5 / 2 / 0 of 39 over 50 ms; 3e-3 took the fewest iterations in all (769, 1e-3 817).
# The overall tolerance is tightened to 1e-7 (cold: 1e-6; the constraint tolerances as they
# were): the monotone barrier from a pushed optimum otherwise stops at another point within
# 1e-6, and a repeated request's plan moved by up to 1e-4 rad (1e-6 with 1e-7, for about
# one more iteration).
WARM_START_OPTIONS: dict[str, object] = {
    "ipopt.tol": 1e-7,
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-3,
    "ipopt.warm_start_bound_frac": 1e-3,
    "ipopt.warm_start_slack_bound_push": 1e-3,
    "ipopt.warm_start_slack_bound_frac": 1e-3,
    "ipopt.warm_start_mult_bound_push": 1e-3,
    "ipopt.mu_strategy": "monotone",
    "ipopt.mu_init": 3e-3,
}
# The warm options before this change (primal point only, adaptive barrier from IPOPT's
# default mu_init 0.1): `OcpSettings.warm_options` can restore them, for comparison.
FORMER_WARM_START_OPTIONS: tuple[tuple[str, object], ...] = (
    ("tol", 1e-6),
    ("warm_start_init_point", "no"),
    ("mu_strategy", "adaptive"),
    ("mu_init", 0.1),
)


@dataclass(frozen=True)
class OcpSettings:
    """The structure and limits of the motion problem (changing any of these builds a new
    solver; everything per plan is in `PlanRequest`).

    knots: intervals N. samples: check points inside each interval (besides the knots).
    velocity_scale: fraction of the robot's joint velocity limits the plan may use.
    max_acceleration (rad/s^2), max_jerk (rad/s^3): per joint. max_tcp_speed: m/s.
    tilt_tolerance: rad between the tool's z axis and world -z. floor_clearance: m.
    min_duration, max_duration: bounds of T (s). velocity_weight: w_v in the cost.
    joint_margin: rad kept from the joint position limits. goal_tolerance: m, the final
    constraint violation accepted in the check after the solve. max_iterations: IPOPT's.
    max_wall_time: s, IPOPT stops there (a time-out). codegen: "auto" (C when a compiler is
    found), "c" (C, an error without a compiler), "none" (CasADi's virtual machine).
    cache_dir: where compiled solvers are kept (None: $BTMG_OC_CACHE or ~/.cache/btmg-oc,
    subfolder ocp). ipopt_options: (name, value) pairs passed to IPOPT (without the "ipopt."
    prefix), over the defaults; warm_options: the same for warm-started solves only, over
    `WARM_START_OPTIONS`. warm_start: start each solve from the solver's previous solution
    (False: every solve cold, so a plan never depends on the solves before it; with warm
    starts it can differ from a cold one's by IPOPT's tolerance, or reach another local
    optimum).
    knot_variables_at_knots: the check point at each interval's end (a knot) evaluated at
    the knot's variables (True), or at the interval's jerk polynomial (False, the former
    formulation: the same constraints at every feasible point, with denser derivatives and
    a slower solve; kept for comparison).
    """

    knots: int = 8
    samples: int = 1
    velocity_scale: float = 0.6
    max_acceleration: float = 4.0
    max_jerk: float = 40.0
    max_tcp_speed: float = 0.5
    tilt_tolerance: float = 0.08
    floor_clearance: float = 0.01
    min_duration: float = 0.3
    max_duration: float = 8.0
    velocity_weight: float = 0.05
    joint_margin: float = 0.05
    goal_tolerance: float = 1e-3
    max_iterations: int = 200
    max_wall_time: float = 2.0
    codegen: str = "auto"
    cache_dir: str | None = None
    ipopt_options: tuple[tuple[str, object], ...] = ()
    warm_options: tuple[tuple[str, object], ...] = ()
    warm_start: bool = True
    knot_variables_at_knots: bool = True

    def __post_init__(self) -> None:
        for name in ("knots", "max_iterations"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise BtmgError(f"OcpSettings.{name}: expected an integer >= 1, got {value!r}")
        if not (isinstance(self.samples, int) and self.samples >= 0):
            raise BtmgError(f"OcpSettings.samples: expected an integer >= 0, got {self.samples!r}")
        for name in (
            "velocity_scale",
            "max_acceleration",
            "max_jerk",
            "max_tcp_speed",
            "tilt_tolerance",
            "min_duration",
            "max_duration",
            "goal_tolerance",
            "max_wall_time",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise BtmgError(f"OcpSettings.{name}: expected a positive number, got {value!r}")
        for name in ("floor_clearance", "velocity_weight", "joint_margin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise BtmgError(f"OcpSettings.{name}: expected a non-negative number, got {value!r}")
        if self.velocity_scale > 1:
            raise BtmgError(f"OcpSettings.velocity_scale: expected a fraction in (0, 1], got {self.velocity_scale!r}")
        if self.min_duration >= self.max_duration:
            raise BtmgError("OcpSettings.min_duration: expected less than max_duration")
        for name in ("warm_start", "knot_variables_at_knots"):
            if not isinstance(getattr(self, name), bool):
                raise BtmgError(f"OcpSettings.{name}: expected True or False, got {getattr(self, name)!r}")
        if self.codegen not in CODEGEN_MODES:
            raise BtmgError(f"OcpSettings.codegen: expected one of {CODEGEN_MODES}, got {self.codegen!r}")


@dataclass(frozen=True)
class JointPlan:
    """A planned joint trajectory: knot states (N + 1, nq) (rad, rad/s, rad/s^2) and the
    constant jerk of each interval (N, nq) rad/s^3, intervals of `duration / N` s."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray
    duration: float

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) at time t (s) from the plan's start; held at the end after it."""
        n = self.jerk.shape[0]
        h = self.duration / n
        if t >= self.duration:
            return self.q[-1].copy(), self.qd[-1].copy(), self.qdd[-1].copy()
        t = max(t, 0.0)
        k = min(int(t / h), n - 1)
        s = t - k * h
        q, qd, a, u = self.q[k], self.qd[k], self.qdd[k], self.jerk[k]
        return (
            q + s * qd + s * s / 2 * a + s**3 / 6 * u,
            qd + s * a + s * s / 2 * u,
            a + s * u,
        )


@dataclass(frozen=True)
class PlanResult:
    """One solve. plan: None on failure. status: IPOPT's return status (or why no solve ran).
    reason: a sentence on a failure, "" on success. solve_time: wall time of IPOPT (s);
    cpu_time: the CPU time of this process over the solve (s; on a busy machine the wall time
    also counts waiting for a core).
    iterations: IPOPT's. warm: started from a previous solution. build_time: s spent building
    (and compiling) the solver for this call, 0 when it came from the cache. min_clearance:
    the plan's least separating-plane gap (m) over the check points, inf without obstacles.
    max_violation: the largest constraint violation of the returned point."""

    success: bool
    plan: JointPlan | None
    status: str
    reason: str
    solve_time: float
    iterations: int
    warm: bool
    build_time: float
    min_clearance: float
    max_violation: float
    cost: float
    cpu_time: float = float("nan")


@dataclass
class _Built:
    """A built solver with its bounds layout and its last solution (for warm starts)."""

    solver: ca.Function
    warm_solver: ca.Function
    constraints: ca.Function  # (z, p) -> g, for the check after the solve
    n_z: int
    lbg: np.ndarray
    ubg: np.ndarray
    layout: dict[str, slice]
    codegen: str
    last: dict[str, np.ndarray] | None = None


def _cache_folder(settings: OcpSettings) -> Path:
    return cache_folder("ocp", settings.cache_dir)


class OcpSolverCache:
    """Built IPOPT solvers by problem structure, each with its last solution (warm starts).

    Owned by whoever plans (a task, a benchmark, a test); nothing is shared between caches.
    """

    def __init__(self) -> None:
        self._solvers: dict[tuple, _Built] = {}

    def __len__(self) -> int:
        return len(self._solvers)

    def get(self, key: tuple) -> _Built | None:
        return self._solvers.get(key)

    def put(self, key: tuple, built: _Built) -> None:
        self._solvers[key] = built

    def forget_solutions(self) -> None:
        """Drop the stored solutions: the next solve of each solver starts cold."""
        for built in self._solvers.values():
            built.last = None

    def __getstate__(self) -> dict:
        # CasADi functions that load a compiled library do not pickle; a copy starts empty.
        return {"_solvers": {}}


class OcpPlanner:
    """Plans joint trajectories for one robot and tool (see the module docstring).

    Parameters
    ----------
    robot: the arm (its joint limits bound the plan) and `tool` the tool whose collision
        box (`btmg_oc.robot.description.tool_box`) keeps clear of the obstacles.
    settings: the problem's structure and limits.
    cache: where built solvers are kept; a new one by default.
    history: how many of the latest (request, result) pairs `history` keeps.
    """

    def __init__(
        self,
        robot: Robot,
        tool: str | None,
        settings: OcpSettings | None = None,
        cache: OcpSolverCache | None = None,
        history: int = 1000,
    ) -> None:
        self.robot = robot
        self.tool = tool
        self.settings = settings or OcpSettings()
        self.cache = cache if cache is not None else OcpSolverCache()
        if tool is None:
            self._tool_vertices = np.zeros((1, 3))
        else:
            box = tool_box(tool)
            self._tool_vertices = box.centre + _SIGNS * box.half  # (8, 3) in the tcp frame
        self._fk = forward_kinematics_function(robot)
        self._ik = None  # built on the first cold start
        # (request, result) of the latest solves, for timing reports (bounded)
        self.history: deque[tuple[PlanRequest, PlanResult]] = deque(maxlen=history)

    # -- building ----------------------------------------------------------------------
    def codegen_mode(self) -> str:
        """ "c" or "none": what this planner's settings resolve to on this machine."""
        mode = self.settings.codegen
        if mode == "auto":
            return "c" if find_compiler() is not None else "none"
        if mode == "c" and find_compiler() is None:
            raise BtmgError('OcpSettings.codegen: "c" needs a C compiler (gcc, cc or clang, or $CC); none was found')
        return mode

    def _key(self, n_obstacles: int, n_vias: int, mode: str) -> tuple:
        return (self.robot.name, self.tool, n_obstacles, n_vias, replace(self.settings, cache_dir=None), mode)

    def solver_for(self, n_obstacles: int, n_vias: int) -> tuple[_Built, float]:
        """The solver of this structure, built (and compiled) on first use: (it, build s)."""
        mode = self.codegen_mode()
        key = self._key(n_obstacles, n_vias, mode)
        built = self.cache.get(key)
        if built is not None:
            return built, 0.0
        t0 = time.perf_counter()
        built = self._build(n_obstacles, n_vias, mode)
        self.cache.put(key, built)
        return built, time.perf_counter() - t0

    def _build(self, n_obstacles: int, n_vias: int, mode: str) -> _Built:
        s, robot = self.settings, self.robot
        nq, N, m = robot.nq, s.knots, s.samples + 1
        lim = robot.limits
        vmax = s.velocity_scale * lim.velocity
        # decision vector z = [T, X (N+1 x 3nq), U (N x nq), planes (S x B x 4)]
        S = N * m  # check points after the start: m per interval, the last one the knot
        n_planes = S * n_obstacles * 4
        # One SX graph for both forms: the kinematics inlined at every check point. (An MX
        # graph calling the kinematics as a function gave no smaller C, 7.5 MB against 11 MB,
        # and solved slower; measured while building this module.)
        Sym = ca.SX
        layout = {
            "T": slice(0, 1),
            "X": slice(1, 1 + 3 * nq * (N + 1)),
            "U": slice(1 + 3 * nq * (N + 1), 1 + 3 * nq * (N + 1) + nq * N),
        }
        layout["planes"] = slice(layout["U"].stop, layout["U"].stop + n_planes)
        z = Sym.sym("z", layout["planes"].stop)
        T = z[0]
        X = ca.reshape(z[layout["X"]], 3 * nq, N + 1)
        U = ca.reshape(z[layout["U"]], nq, N)
        planes = ca.reshape(z[layout["planes"]], 4, S * n_obstacles)
        # parameters p = [goal (3), vias (3 n_vias), obstacle vertices (24 B), clearance,
        # floor, time weight, via tolerance]
        p = Sym.sym("p", 3 + 3 * n_vias + 24 * n_obstacles + 4)
        goal = p[:3]
        vias = ca.reshape(p[3 : 3 + 3 * n_vias], 3, n_vias)
        boxes = ca.reshape(p[3 + 3 * n_vias : 3 + 3 * n_vias + 24 * n_obstacles], 24, n_obstacles)
        clearance, floor, w_time, via_tol = (p[-4 + i] for i in range(4))
        h = T / N
        # Between two check points the tool moves along a chord of at most L = v_max h / m; a
        # chord whose ends are d from a convex obstacle comes no closer than sqrt(d^2 - L^2/4)
        # (the worst case: an edge or corner in the chord's bisecting plane), so the check
        # points keep d = sqrt(clearance^2 + L^2 / 4) and the whole motion keeps about the
        # clearance asked for (the path is a curve, not the chord: tested to 2 mm).
        chord = s.max_tcp_speed * h / m
        margin = ca.sqrt(clearance**2 + chord**2 / 4)
        g: list = []
        lbg: list[np.ndarray] = []
        ubg: list[np.ndarray] = []

        def add(expr, lo: float | np.ndarray, hi: float | np.ndarray) -> None:
            n = expr.numel()
            g.append(ca.vec(expr))
            lbg.append(np.broadcast_to(np.asarray(lo, dtype=float), (n,)).copy())
            ubg.append(np.broadcast_to(np.asarray(hi, dtype=float), (n,)).copy())

        inf = np.inf
        tool = ca.DM(self._tool_vertices.T)  # (3, 8) tcp frame
        prev_p = None
        cost = w_time * T
        for k in range(N):
            q, qd, a, u = X[:nq, k], X[nq : 2 * nq, k], X[2 * nq :, k], U[:, k]
            nxt = ca.vertcat(
                q + h * qd + h**2 / 2 * a + h**3 / 6 * u,
                qd + h * a + h**2 / 2 * u,
                a + h * u,
            )
            add(X[:, k + 1] - nxt, 0.0, 0.0)
            cost += h * ca.sumsqr(u / s.max_jerk) + s.velocity_weight * h * ca.sumsqr(qd / vmax)
            if k == 0:
                prev_p, _ = self._fk(q)
            for j in range(1, m + 1):
                tau = h * j / m
                if j == m and s.knot_variables_at_knots:
                    # the interval's end is the next knot: its variables equal the
                    # polynomial there (the continuity constraint), and the kinematics then
                    # depend on 7 variables instead of 29 (q, qd, qdd, u and T)
                    qs = X[:nq, k + 1]
                else:
                    qs = q + tau * qd + tau**2 / 2 * a + tau**3 / 6 * u
                if j < m:
                    qds = qd + tau * a + tau**2 / 2 * u
                    add(qds, -vmax, vmax)
                    add(qs, lim.lower + s.joint_margin, lim.upper - s.joint_margin)
                p_s, R_s = self._fk(qs)
                add(ca.sumsqr(p_s - prev_p) - (s.max_tcp_speed * h / m) ** 2, -inf, 0.0)
                prev_p = p_s
                add(-R_s[2, 2], np.cos(s.tilt_tolerance), inf)
                verts = ca.repmat(p_s, 1, tool.shape[1]) + R_s @ tool  # (3, 8) world
                add(verts[2, :].T - floor, s.floor_clearance, inf)
                index = k * m + (j - 1)
                for b in range(n_obstacles):
                    col = index * n_obstacles + b
                    n_vec, c = planes[:3, col], planes[3, col]
                    add(ca.sumsqr(n_vec), -inf, 1.0)
                    add((n_vec.T @ verts).T - c - margin / 2, 0.0, inf)
                    corners = ca.reshape(boxes[:, b], 3, 8)
                    add(c - (n_vec.T @ corners).T - margin / 2, 0.0, inf)
        p_end, _ = self._fk(X[:nq, N])
        add(p_end - goal, 0.0, 0.0)
        for i in range(n_vias):
            k_i = self.via_knot(i, n_vias)
            p_i, _ = self._fk(X[:nq, k_i])
            add(ca.sumsqr(p_i - vias[:, i]) - via_tol**2, -inf, 0.0)
        G = ca.vertcat(*g)
        nlp = {"x": z, "p": p, "f": cost, "g": G}
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-6,
            "ipopt.acceptable_tol": 1e-4,
            "ipopt.acceptable_iter": 5,
            "ipopt.max_iter": s.max_iterations,
            "ipopt.mu_strategy": "adaptive",
            "ipopt.max_wall_time": float(s.max_wall_time),
            "error_on_fail": False,
        }
        opts.update({f"ipopt.{k}": v for k, v in s.ipopt_options})
        warm_opts = dict(opts)
        warm_opts.update(WARM_START_OPTIONS)
        warm_opts.update({f"ipopt.{k}": v for k, v in s.warm_options})
        solver = ca.nlpsol("ocp", "ipopt", nlp, opts)
        if mode == "c":
            library = str(self._compile(solver))
            solver = ca.nlpsol("ocp", "ipopt", library, opts)
            warm_solver = ca.nlpsol("ocp_warm", "ipopt", library, warm_opts)
        else:
            warm_solver = ca.nlpsol("ocp_warm", "ipopt", nlp, warm_opts)
        constraints = ca.Function("g", [z, p], [G])
        return _Built(
            solver, warm_solver, constraints, z.numel(), np.concatenate(lbg), np.concatenate(ubg), layout, mode
        )

    def _compile(self, solver: ca.Function) -> Path:
        """The solver's functions as C, compiled into a shared library in the cache folder
        (reused when the generated source is the same)."""
        with tempfile.TemporaryDirectory() as tmp:
            cwd = os.getcwd()
            try:
                os.chdir(tmp)
                solver.generate_dependencies("ocp_nlp.c")
            finally:
                os.chdir(cwd)
            return compiled_library(
                Path(tmp) / "ocp_nlp.c", "ocp", _cache_folder(self.settings), what="OCP code generation"
            )

    def via_knot(self, i: int, n_vias: int) -> int:
        """The knot at which via target i of n is reached: evenly spread over the motion."""
        return int(round((i + 1) * self.settings.knots / (n_vias + 1)))

    # -- solving -----------------------------------------------------------------------
    def plan(
        self,
        q0: object,
        request: PlanRequest,
        qd0: object | None = None,
        qdd0: object | None = None,
        warm: bool = True,
    ) -> PlanResult:
        """Solve the problem from joint state (q0, qd0, qdd0) (rad, rad/s, rad/s^2; default
        at rest) for `request`. `warm` starts from the solver's previous solution when it has
        one. Never raises for a failed solve: the result says why (`reason`)."""
        result = self._plan(q0, request, qd0, qdd0, warm)
        self.history.append((request, result))
        return result

    def _plan(
        self,
        q0: object,
        request: PlanRequest,
        qd0: object | None = None,
        qdd0: object | None = None,
        warm: bool = True,
    ) -> PlanResult:
        nq = self.robot.nq
        q0 = self.robot.check_q(q0, "q0")
        qd0 = np.zeros(nq) if qd0 is None else np.asarray(qd0, dtype=float).reshape(nq)
        qdd0 = np.zeros(nq) if qdd0 is None else np.asarray(qdd0, dtype=float).reshape(nq)
        s = self.settings
        built, build_time = self.solver_for(len(request.obstacles), len(request.vias))
        B = len(request.obstacles)
        params = np.concatenate(
            [
                request.goal,
                np.concatenate(request.vias) if request.vias else np.zeros(0),
                np.concatenate([b.vertices().T.reshape(-1, order="F") for b in request.obstacles])
                if B
                else np.zeros(0),
                [request.clearance, request.floor, request.time_weight, request.via_tolerance],
            ]
        )
        lbx, ubx = self._bounds(built, q0, qd0, qdd0)
        use_warm = warm and s.warm_start and built.last is not None
        if use_warm:
            x0 = built.last["x"].copy()
            # the start differs from the last one: move the first knot there (bounds fix it)
            x0[built.layout["X"]][: 3 * nq] = np.r_[q0, qd0, qdd0]
            args = {"x0": np.clip(x0, lbx, ubx), "lam_x0": built.last["lam_x"], "lam_g0": built.last["lam_g"]}
        else:
            args = {"x0": np.clip(self._initial_guess(built, q0, qd0, qdd0, request), lbx, ubx)}
        # IPOPT stops at OcpSettings.max_wall_time (an option of the built solver); the
        # request's own budget is checked against the wall clock after the solve.
        solver = built.warm_solver if use_warm else built.solver
        c0 = time.process_time()
        t0 = time.perf_counter()
        try:
            sol = solver(p=params, lbx=lbx, ubx=ubx, lbg=built.lbg, ubg=built.ubg, **args)
        except RuntimeError as exc:  # a NaN in the evaluation, a failed factorisation
            return self._failure(
                f"IPOPT stopped with an error: {str(exc).splitlines()[0]}", "error", t0, use_warm, build_time
            )
        solve_time = time.perf_counter() - t0
        cpu_time = time.process_time() - c0
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", -1))
        x = np.asarray(sol["x"]).reshape(-1)
        g = np.asarray(built.constraints(x, params)).reshape(-1)
        violation = float(
            max(
                np.max(built.lbg - g, initial=0.0),
                np.max(g - built.ubg, initial=0.0),
                np.max(lbx - x, initial=0.0),
                np.max(x - ubx, initial=0.0),
            )
        )
        plan = self._unpack(built, x)
        clearance = self._planned_clearance(built, x, request)
        ok = status in _ACCEPTED and violation <= s.goal_tolerance and np.all(np.isfinite(x))
        reason = ""
        if not ok:
            what = {
                "Infeasible_Problem_Detected": "no motion satisfies the constraints (locally infeasible)",
                "Maximum_Iterations_Exceeded": f"no solution within {s.max_iterations} iterations",
                "Restoration_Failed": "the solver could not restore feasibility",
                "Maximum_WallTime_Exceeded": f"the solve timed out ({s.max_wall_time:g} s)",
                "Maximum_CpuTime_Exceeded": "the solve timed out",
            }.get(status, f"IPOPT returned {status}")
            reason = f"the optimal-control plan failed: {what} (max constraint violation {violation:.2g})"
        elif solve_time > request.max_solve_time:
            ok = False
            reason = (
                f"the optimal-control plan timed out: {solve_time:.3f} s > max_solve_time {request.max_solve_time:g} s"
            )
            status = "time-out"
        if ok:
            built.last = {
                "x": x,
                "lam_x": np.asarray(sol["lam_x"]).reshape(-1),
                "lam_g": np.asarray(sol["lam_g"]).reshape(-1),
            }
        return PlanResult(
            ok,
            plan if ok else None,
            status,
            reason,
            solve_time,
            iterations,
            use_warm,
            build_time,
            clearance,
            violation,
            float(sol["f"]),
            cpu_time,
        )

    def _failure(self, reason: str, status: str, t0: float, warm: bool, build_time: float) -> PlanResult:
        return PlanResult(
            False,
            None,
            status,
            f"the optimal-control plan failed: {reason}",
            time.perf_counter() - t0,
            0,
            warm,
            build_time,
            np.nan,
            np.inf,
            np.nan,
        )

    def _bounds(self, built: _Built, q0, qd0, qdd0) -> tuple[np.ndarray, np.ndarray]:
        s, lim, nq, N = self.settings, self.robot.limits, self.robot.nq, self.settings.knots
        vmax = s.velocity_scale * lim.velocity
        lo_state = np.r_[lim.lower + s.joint_margin, -vmax, -np.full(nq, s.max_acceleration)]
        hi_state = np.r_[lim.upper - s.joint_margin, vmax, np.full(nq, s.max_acceleration)]
        Xlo = np.tile(lo_state[:, None], (1, N + 1))
        Xhi = np.tile(hi_state[:, None], (1, N + 1))
        Xlo[:, 0] = Xhi[:, 0] = np.r_[q0, qd0, qdd0]  # the start state is fixed
        Xlo[nq:, N] = Xhi[nq:, N] = 0.0  # at rest at the goal
        lbx = np.full(built.n_z, -np.inf)
        ubx = np.full(built.n_z, np.inf)
        lbx[built.layout["T"]], ubx[built.layout["T"]] = s.min_duration, s.max_duration
        lbx[built.layout["X"]], ubx[built.layout["X"]] = Xlo.reshape(-1, order="F"), Xhi.reshape(-1, order="F")
        lbx[built.layout["U"]], ubx[built.layout["U"]] = -s.max_jerk, s.max_jerk
        lbx[built.layout["planes"]], ubx[built.layout["planes"]] = -1.0, 1.0
        planes_lo = lbx[built.layout["planes"]].reshape(4, -1, order="F")
        planes_hi = ubx[built.layout["planes"]].reshape(4, -1, order="F")
        planes_lo[3], planes_hi[3] = -10.0, 10.0  # plane offsets (m)
        lbx[built.layout["planes"]] = planes_lo.reshape(-1, order="F")
        ubx[built.layout["planes"]] = planes_hi.reshape(-1, order="F")
        return lbx, ubx

    def _initial_guess(self, built: _Built, q0, qd0, qdd0, request: PlanRequest) -> np.ndarray:
        """A cold start: a smooth joint path (3 s^2 - 2 s^3) from the start to an IK solution
        of the goal with the tool down, T from the distance at a third of the TCP speed
        limit, each separating plane horizontal above its obstacle (over the top)."""
        s, nq, N = self.settings, self.robot.nq, self.settings.knots
        p0 = self.robot.frame_pose(q0).translation
        T = float(np.clip(3.0 * np.linalg.norm(request.goal - p0) / s.max_tcp_speed, s.min_duration, s.max_duration))
        x = np.zeros(built.n_z)
        x[built.layout["T"]] = T
        if self._ik is None:
            from btmg_oc.robot.ik import InverseKinematics

            self._ik = InverseKinematics(self.robot, posture=q0)
        try:
            q_goal = self._ik.solve(request.goal, "down", q0=q0).q
        except BtmgError:  # unreachable: IPOPT will say so; start from the joints held
            q_goal = q0
        sigma = np.linspace(0.0, 1.0, N + 1)
        shape = np.stack([3 * sigma**2 - 2 * sigma**3, (6 * sigma - 6 * sigma**2) / T, (6 - 12 * sigma) / T**2])
        dq = q_goal - q0
        X = np.concatenate([q0[:, None] + dq[:, None] * shape[0], dq[:, None] * shape[1], dq[:, None] * shape[2]])
        X[:, 0] = np.r_[q0, qd0, qdd0]
        X[nq:, N] = 0.0
        x[built.layout["X"]] = X.reshape(-1, order="F")
        if request.obstacles:
            S = N * (s.samples + 1)
            tops = np.array([b.vertices()[:, 2].max() for b in request.obstacles])
            P = np.zeros((4, S, len(request.obstacles)))
            P[2] = 1.0
            P[3] = tops[None, :] + 0.5 * request.clearance
            x[built.layout["planes"]] = P.reshape(4, -1, order="F").reshape(-1, order="F")
        return x

    def _unpack(self, built: _Built, x: np.ndarray) -> JointPlan:
        nq, N = self.robot.nq, self.settings.knots
        X = x[built.layout["X"]].reshape(3 * nq, N + 1, order="F")
        U = x[built.layout["U"]].reshape(nq, N, order="F")
        return JointPlan(X[:nq].T.copy(), X[nq : 2 * nq].T.copy(), X[2 * nq :].T.copy(), U.T.copy(), float(x[0]))

    def _planned_clearance(self, built: _Built, x: np.ndarray, request: PlanRequest) -> float:
        """The least gap (m) the separating planes certify over the check points."""
        B = len(request.obstacles)
        if B == 0:
            return float("inf")
        plan = self._unpack(built, x)
        P = x[built.layout["planes"]].reshape(4, -1, order="F")
        m = self.settings.samples + 1
        h = plan.duration / self.settings.knots
        least = np.inf
        for index in range(P.shape[1] // B):
            k, j = divmod(index, m)
            pose = self.robot.frame_pose(plan.sample(k * h + h * (j + 1) / m)[0])
            verts = pose.translation + self._tool_vertices @ pose.rotation.T
            for b, box in enumerate(request.obstacles):
                n = P[:3, index * B + b]
                norm = max(np.linalg.norm(n), 1e-12)
                gap = (np.min(verts @ n) - np.max(box.vertices() @ n)) / norm
                least = min(least, gap)
        return float(least)


@dataclass
class _Execution:
    plan: JointPlan
    started: float  # s, the generator's clock at the plan's start


class PlannedMotionGenerator:
    """Set points from optimal-control plans, with Ruckig between them.

    The same stepping interface as `CartesianMotionGenerator` (`reset`, `set_target`,
    `step`, `target`), plus `plan(q, v, request)`. While a plan runs, `step` returns the
    planned TCP pose and velocity at the generator's clock (Pinocchio forward kinematics and
    Jacobian of the planned joints); `set_target` hands control back to Ruckig, which then
    moves jerk limited from the current set point, with its velocity and acceleration. When a
    plan ends, Ruckig holds its final pose. `results` keeps each solve's `PlanResult`.
    """

    def __init__(self, planner: OcpPlanner, fallback: CartesianMotionGenerator) -> None:
        self.planner = planner
        self.ruckig = fallback
        self.period = fallback.period
        self.clock = 0.0
        self._execution: _Execution | None = None
        self._data = planner.robot.create_data()
        self._last: SetPoint | None = None
        self.results: list[PlanResult] = []

    def reset(self, position: object, rotation: object) -> None:
        self.ruckig.reset(position, rotation)
        self._execution = None
        self.clock = 0.0

    def set_target(self, position: object, rotation: object | None = None) -> None:
        if self._execution is not None:
            self._handover()
        self.ruckig.set_target(position, rotation)

    def _handover(self) -> None:
        """Ruckig takes over from the plan's current set point with its velocity and
        acceleration, so that the set points stay continuous and jerk limited."""
        ex, sp = self._execution, self._last
        self._execution = None
        if sp is None or ex is None:
            return
        q, qd, qdd = ex.plan.sample(self.clock - ex.started)
        model, data = self.planner.robot.model, self._data
        fid = self.planner.robot.tcp_frame_id
        pin.forwardKinematics(model, data, q, qd, qdd)
        pin.updateFramePlacement(model, data, fid)
        acc = pin.getFrameClassicalAcceleration(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        self.ruckig.reset_moving(sp.position, sp.rotation, sp.velocity, sp.angular_velocity, acc.linear)

    @property
    def active(self) -> bool:
        return self._execution is not None and self.clock - self._execution.started < self._execution.plan.duration

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray]:
        return self.ruckig.target

    def plan(self, q: np.ndarray, v: np.ndarray, request: PlanRequest) -> PlanOutcome:
        """Solve for `request` from the current state and start executing the plan. The start
        state: the running plan's state now when one runs (continuous joint motion), else the
        measured q and v (rad, rad/s) at zero acceleration."""
        if self._execution is not None and self.active:
            q0, qd0, qdd0 = self._execution.plan.sample(self.clock - self._execution.started)
        else:
            q0, qd0, qdd0 = np.asarray(q, dtype=float), np.asarray(v, dtype=float), None
            vmax = self.planner.settings.velocity_scale * self.planner.robot.limits.velocity
            qd0 = np.clip(qd0, -vmax, vmax)
        result = self.planner.plan(q0, request, qd0=qd0, qdd0=qdd0)
        self.results.append(result)
        if not result.success:
            # no motion toward the goal: hold the current set point
            if self._execution is not None:
                self._handover()
            return PlanOutcome(False, result.reason, 0.0, result.solve_time, result.min_clearance)
        self._execution = _Execution(result.plan, self.clock)
        return PlanOutcome(True, "", result.plan.duration, result.solve_time, result.min_clearance)

    def step(self) -> SetPoint:
        self.clock += self.period
        ex = self._execution
        if ex is None:
            self._last = self.ruckig.step()
            return self._last
        t = self.clock - ex.started
        q, qd, _ = ex.plan.sample(t)
        model, data = self.planner.robot.model, self._data
        fid = self.planner.robot.tcp_frame_id
        pin.forwardKinematics(model, data, q, qd)
        pose = pin.updateFramePlacement(model, data, fid)
        twist = pin.getFrameVelocity(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        done = t >= ex.plan.duration
        sp = SetPoint(pose.translation.copy(), pose.rotation.copy(), twist.linear.copy(), twist.angular.copy(), done)
        self._last = sp
        if done:  # the plan has ended: Ruckig holds its final pose from here on
            self._execution = None
            self.ruckig.reset(sp.position, sp.rotation)
        return sp
