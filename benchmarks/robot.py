"""Kinematics and dynamics of the iiwa 14: Pinocchio, the CasADi rebuild, and IPOPT IK."""

from __future__ import annotations

import numpy as np

from benchmarks.harness import Figure, timed_figure
from btmg_oc.robot import (
    InverseKinematics,
    forward_kinematics_function,
    frame_jacobian_function,
    load_robot,
)


def figures(quick: bool = False) -> list[Figure]:
    robot = load_robot("iiwa14", tool="peg45")
    rng = np.random.default_rng(0)
    q = robot.random_configuration(rng)
    n = 200 if quick else 2000
    fk = forward_kinematics_function(robot)
    jac = frame_jacobian_function(robot)
    out = [
        timed_figure("robot", "FK tcp (Pinocchio)", lambda: robot.frame_pose(q), n),
        timed_figure("robot", "Jacobian tcp (Pinocchio)", lambda: robot.frame_jacobian(q), n),
        timed_figure("robot", "gravity torques (Pinocchio)", lambda: robot.gravity(q), n),
        timed_figure("robot", "FK tcp (CasADi SX function)", lambda: fk(q), n),
        timed_figure("robot", "Jacobian tcp (CasADi SX function)", lambda: jac(q), n),
    ]
    ik = InverseKinematics(robot)
    ik.solve(robot.frame_pose(robot.ready_posture).translation)
    m = 30 if quick else 200
    targets = [robot.frame_pose(robot.random_configuration(rng)) for _ in range(m)]
    down = [np.array([rng.uniform(0.4, 0.75), rng.uniform(-0.3, 0.3), rng.uniform(0.05, 0.4)]) for _ in range(m)]
    it_full, it_down = iter(targets), iter(down)

    def solve_full() -> None:
        target = next(it_full)
        ik.solve(target.translation, target.rotation)

    out.append(
        timed_figure(
            "robot",
            "IK full pose, random reachable target",
            solve_full,
            m - 3,
            unit="ms",
            note="from the posture, with restarts",
        )
    )
    out.append(
        timed_figure(
            "robot", "IK tool down, table-top target", lambda: ik.solve(next(it_down), "down"), m - 3, unit="ms"
        )
    )
    return out
