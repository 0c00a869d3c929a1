"""The episodes behind tests/data/reference_traces.npz, the controller's traces as they were
before the runtime was made faster (commit 2282444). `python -m tests.reference_traces OUT`
writes them again; only do so for a deliberate change of the controller's results.

Each case is a 12 s episode whose tree keeps running to the time limit: a reach and hold in an
empty scene, a push of a box with contact, the reach with sensing noise and a one-period
actuation delay (the random and delayed paths of the law), and the obstacle task's reference
θ on its nominal variation with the goal never reached (its XML tree, reactive conditions and
the obstacle's contact checks).
"""

from __future__ import annotations

import sys

import numpy as np

from btmg_oc.bt.composites import Sequence
from btmg_oc.bt.motion_nodes import MoveTo
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.episode import EpisodeRunner, Trace
from btmg_oc.sim.scene import Box, FreeBody, Scene

DURATION = 12.0

PUSH_SCENE = Scene(
    bodies=(FreeBody("box", Box((0.15, 0.15, 0.07)), mass=2.5, position=(0.6, 0.0, 0.035), com=(0.03, 0.03, 0.0)),)
)


def reach_and_hold() -> BehaviorTree:
    return BehaviorTree(
        Sequence(
            "reach",
            children=[
                MoveTo("first", position="0.55;0.15;0.25", tolerance=0.003),
                MoveTo("hold", position="0.65;-0.2;0.1", hold=True),
            ],
        )
    )


def push_and_hold() -> BehaviorTree:
    y = 0.07
    return BehaviorTree(
        Sequence(
            "push",
            children=[
                MoveTo("above", position=f"0.48;{y};0.15"),
                MoveTo("descend", position=f"0.48;{y};0.025"),
                MoveTo("push", position=f"0.70;{y};0.025", timeout=6.0),
                MoveTo("retreat", position=f"0.70;{y};0.15", hold=True),
            ],
        )
    )


def obstacle_trace() -> Trace:
    from btmg_oc.tasks import get_task

    task = get_task("obstacle")
    theta, v = task.reference_theta, task.nominal_variation
    tree = task.tree(theta, v)
    tree.blackboard.set("goal_tolerance", 0.0)  # never reached: the tree runs to the limit
    runner = EpisodeRunner(task.scene(v), task.sim_config)
    return runner.run(tree, duration=DURATION).trace


def traces() -> dict[str, Trace]:
    """Case name -> trace of its 12 s episode."""
    noisy = SimConfig(position_noise=1e-4, velocity_noise=1e-3, actuation_delay=1)
    return {
        "reach": EpisodeRunner(Scene()).run(reach_and_hold(), duration=DURATION).trace,
        "push": EpisodeRunner(PUSH_SCENE).run(push_and_hold(), duration=DURATION).trace,
        "reach_noisy": EpisodeRunner(Scene(), noisy).run(reach_and_hold(), duration=DURATION, seed=3).trace,
        "obstacle": obstacle_trace(),
    }


def arrays(trace: Trace) -> dict[str, np.ndarray]:
    """The trace's numeric rows by field (object poses as `pose:NAME`)."""
    out = {
        "t": trace.t,
        "q": trace.q,
        "v": trace.v,
        "setpoint_position": trace.setpoint_position,
    }
    out.update({f"pose:{name}": pose for name, pose in trace.object_poses.items()})
    return out


def main() -> None:
    rows = {}
    for case, trace in traces().items():
        rows.update({f"{case}/{key}": value for key, value in arrays(trace).items()})
        rows[f"{case}/status"] = np.array(trace.tree_status)
        rows[f"{case}/node"] = np.array([n or "" for n in trace.active_node])
    np.savez_compressed(sys.argv[1], **rows)


if __name__ == "__main__":
    main()
