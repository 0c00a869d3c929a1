"""The Cartesian impedance law of `btmg_oc.mg.impedance` as generated C, for the control loop.

The per-step torque before its limits,

    tau = J^T (K e - D (J v - xdot_d)) + g(q) + N^T (K_n (q_n - q) - D_n v),

is one CasADi expression of the robot's kinematics and gravity (`btmg_oc.robot.symbolic`),
generated as C, compiled once per robot into the cache folder (`btmg_oc.mg.codegen`) and
called through ctypes on buffers allocated once per controller: 4.3 us a call against 14.9 us
of the NumPy/Pinocchio law in a tight loop (`python -m benchmarks --only sim`, which also
times both in whole episodes). Everything else is the NumPy law's own code: the damping D and the projector N
refreshed every `damping_update_steps` calls, the rate and torque limits, and the steps whose
rotation error is within 0.01 rad of pi (where the axis of log3 is ill-conditioned) computed by
the NumPy law.

The two agree to about 1e-13 N*m per step, not to the last bit, so an episode run with one
is not the record of the other: `SimConfig.impedance_code` chooses ("numpy", the default, or
"c"), and the study's records say which.
"""

from __future__ import annotations

import ctypes
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.mg.codegen import cache_folder, compiled_library
from btmg_oc.mg.impedance import CartesianImpedanceController, ImpedanceGains
from btmg_oc.robot.model import Robot
from btmg_oc.robot.symbolic import frame_pose_and_jacobian, gravity_expression

# Rotation errors beyond this (rad) are left to the NumPy law's log3.
_NEAR_PI = np.pi - 0.01
_PTR = ctypes.c_void_p


def _inputs(nq: int) -> dict[str, tuple[int, int]]:
    """(offset, size) of each input in the law's one input vector."""
    sizes = {
        "q": nq,
        "v": nq,
        "position": 3,
        "rotation": 9,
        "velocity": 6,
        "D": 36,
        "N": nq * nq,
        "posture": nq,
        "K": 6,
        "kn": 1,
        "dn": 1,
        "tau_prev": nq,
        "step": 1,
        "tau_max": nq,
    }
    layout, offset = {}, 0
    for name, size in sizes.items():
        layout[name] = (offset, size)
        offset += size
    return layout


def impedance_function(robot: Robot) -> ca.Function:
    """`casadi.Function` "impedance": x -> [tau (nq, N*m); angle (1, rad)], the law's torque
    within its limits and the rotation error's angle. x stacks, in this order: q, v (rad,
    rad/s), the set point's position (m, `world`) and rotation (3 x 3, row by row), its
    velocity (m/s then rad/s), D (6 x 6) and N^T (nq x nq), row by row, the posture q_n (rad),
    diag K (N/m then N*m/rad), K_n, D_n, the previous torque, the largest change from it (N*m;
    inf: none) and the torque limits (N*m, symmetric)."""
    nq = robot.nq
    layout = _inputs(nq)
    x = ca.SX.sym("x", sum(size for _, size in layout.values()))

    def part(name: str) -> ca.SX:
        offset, size = layout[name]
        return x[offset : offset + size]

    def matrix(name: str, rows: int) -> ca.SX:
        return ca.reshape(part(name), -1, rows).T  # rows given one after the other

    q, v = part("q"), part("v")
    p, R, J = frame_pose_and_jacobian(robot, q)
    # log3(R_d R^T): angle from atan2 (accurate near 0), axis * angle from the skew part.
    M = matrix("rotation", 3) @ R.T
    w = 0.5 * ca.vertcat(M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1])
    s = ca.norm_2(w)
    angle = ca.atan2(s, 0.5 * (ca.trace(M) - 1.0))
    scale = ca.if_else(angle < 1e-4, 1.0 + angle**2 / 6.0 + 7.0 * angle**4 / 360.0, angle / s)
    error = ca.vertcat(part("position") - p, scale * w)
    xdot = J @ v - part("velocity")
    tau = J.T @ (part("K") * error - matrix("D", 6) @ xdot) + gravity_expression(robot, q)
    tau += matrix("N", nq) @ (part("kn") * (part("posture") - q) - part("dn") * v)
    previous, step, limit = part("tau_prev"), part("step"), part("tau_max")
    tau = ca.fmin(ca.fmax(tau, previous - step), previous + step)
    tau = ca.fmin(ca.fmax(tau, -limit), limit)
    return ca.Function("impedance", [x], [ca.vertcat(tau, angle)], ["x"], ["y"])


@dataclass(frozen=True)
class ImpedanceLibrary:
    """The compiled law of one robot: made once (by whoever runs episodes, e.g. an
    `EpisodeRunner`) and shared, read-only, by the controllers of its episodes. `nq`: the
    robot's joints; `n_iw`, `n_w`: the integer and float work the C function needs."""

    path: Path
    nq: int
    n_iw: int
    n_w: int

    @classmethod
    def build(cls, robot: Robot, cache_dir: str | Path | None = None) -> ImpedanceLibrary:
        """Generate the law's C for `robot` and compile it (or find it compiled) in the
        "impedance" cache folder. Raises `BtmgError` without a C compiler."""
        function = impedance_function(robot)
        with tempfile.TemporaryDirectory() as tmp:
            generator = ca.CodeGenerator("impedance.c", {"with_header": False})
            generator.add(function)
            source = Path(generator.generate(tmp + "/"))
            path = compiled_library(
                source, "impedance", cache_folder("impedance", cache_dir), ("-O2",), "SimConfig.impedance_code"
            )
        return cls(path, robot.nq, int(function.sz_iw()), int(function.sz_w()))

    def entry(self):
        """The C function `impedance(arg, res, iw, w, mem)` of the loaded library."""
        function = ctypes.CDLL(str(self.path)).impedance
        function.restype = ctypes.c_int
        function.argtypes = [_PTR, _PTR, _PTR, _PTR, ctypes.c_int]
        return function


class CompiledImpedanceController(CartesianImpedanceController):
    """`CartesianImpedanceController` whose per-step torque runs as C (`ImpedanceLibrary`);
    the same contract: one per episode, or `reset` between episodes."""

    def __init__(
        self,
        robot: Robot,
        library: ImpedanceLibrary,
        gains: ImpedanceGains | None = None,
        posture: object | None = None,
    ) -> None:
        super().__init__(robot, gains, posture)
        if library.nq != robot.nq:
            raise BtmgError(f"the impedance library is for {library.nq} joints, the robot has {robot.nq}")
        self._call = library.entry()
        layout = _inputs(robot.nq)
        self._x = np.zeros(sum(size for _, size in layout.values()))
        self._y = np.zeros(robot.nq + 1)
        self._iw = np.zeros(max(library.n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(library.n_w, 1))
        self._arg = (_PTR * 1)(self._x.ctypes.data)
        self._res = (_PTR * 1)(self._y.ctypes.data)
        self._pointers = (
            ctypes.addressof(self._arg),
            ctypes.addressof(self._res),
            self._iw.ctypes.data,
            self._w.ctypes.data,
        )
        self._views = {name: self._x[offset : offset + size] for name, (offset, size) in layout.items()}
        self._views["K"][:] = self._K
        self._views["kn"][:] = self._kn
        self._views["dn"][:] = self._dn
        self._views["tau_max"][:] = self._tau_max
        self.reset()

    def reset(self, posture: object | None = None) -> None:
        super().reset(posture)
        self._views["posture"][:] = self.posture

    def _refresh(self, J: np.ndarray, q: np.ndarray) -> None:
        super()._refresh(J, q)
        self._views["D"][:] = self._D.reshape(-1)
        self._views["N"][:] = self._N.reshape(-1)

    def torque(
        self,
        q: np.ndarray,
        v: np.ndarray,
        position: np.ndarray,
        rotation: np.ndarray,
        velocity: np.ndarray | None = None,
        angular_velocity: np.ndarray | None = None,
        dt: float | None = None,
    ) -> np.ndarray:
        """As `CartesianImpedanceController.torque`."""
        if self._calls % self._update_steps == 0:
            self._refresh(self._tcp_jacobian(q)[0], q)
        self._calls += 1
        views = self._views
        views["q"][:] = q
        views["v"][:] = v
        views["position"][:] = position
        views["rotation"][:] = rotation.reshape(-1)
        xdot = views["velocity"]
        xdot[:3] = 0.0 if velocity is None else velocity
        xdot[3:] = 0.0 if angular_velocity is None else angular_velocity
        limited = self._tau_prev is not None and dt is not None
        if limited:
            views["tau_prev"][:] = self._tau_prev
        views["step"][0] = self._rate * dt if limited else np.inf
        self._call(*self._pointers, 0)
        if self._y[-1] > _NEAR_PI:
            return self._limited(
                self._unlimited(*self._task_error(q, v, position, rotation, velocity, angular_velocity), q, v), dt
            )
        self._tau_prev = tau = self._y[:-1].copy()
        return tau
