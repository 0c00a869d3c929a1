"""The BTMG runtime: episodes against Drake stepping the same plant, tree ticks, control calls.

Episode figures are 12 s of simulated time with the tree kept running to the end (a holding
final node), so the controller runs for the whole episode; "ratio" is the episode's wall time
over Drake stepping the same plant and scene for the same 12 s without the controller, two
ways: holding a constant input (the gravity torques at the start; the arm stays still, so
Drake's solver has the least to do), and replaying the torques the episode applied, one per
control period (the same motion as the episode, checked: the final state is the episode's
bit for bit; the fairer floor, since a moving arm costs Drake more per step). Where a C compiler
is found, the same episodes run with the impedance law as generated C (`SimConfig.impedance_code
= "c"`), in the same loop of repetitions, with the largest joint-position difference of its
trace from the NumPy law's.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from benchmarks.harness import Figure, samples_figure, time_calls, timed_figure
from btmg_oc.bt.composites import ReactiveFallback, Sequence
from btmg_oc.bt.motion_nodes import MoveTo, TcpAbove, TcpNear
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.mg import CartesianImpedanceController, CartesianMotionGenerator
from btmg_oc.mg.codegen import find_compiler
from btmg_oc.mg.impedance_c import CompiledImpedanceController, ImpedanceLibrary
from btmg_oc.robot import load_robot
from btmg_oc.robot.description import ready_posture
from btmg_oc.sim.config import SimConfig
from btmg_oc.sim.controller import ControlLaw
from btmg_oc.sim.episode import EpisodeRunner
from btmg_oc.sim.scene import Box, FreeBody, Scene

IIWA_READY_POSTURE = np.asarray(ready_posture("iiwa14"))  # robots/iiwa14/robot.toml

DURATION = 12.0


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


PUSH_SCENE = Scene(
    bodies=(FreeBody("box", Box((0.15, 0.15, 0.07)), mass=2.5, position=(0.6, 0.0, 0.035), com=(0.03, 0.03, 0.0)),)
)


@contextmanager
def _recorded_torques():
    """Every torque a `ControlLaw` returns while inside, in call order (a list, filled)."""
    torques: list[np.ndarray] = []
    step = ControlLaw.step

    def recording(self, t, q, v):
        tau = step(self, t, q, v)
        torques.append(np.array(tau))
        return tau

    ControlLaw.step = recording
    try:
        yield torques
    finally:
        ControlLaw.step = step


def _episode_figures(label: str, scene: Scene, tree_factory, repeat: int, config: SimConfig) -> list[Figure]:
    stepped = EpisodeRunner(scene, config)
    system = EpisodeRunner(scene, config, controller="system")
    stepped.run(tree_factory(), duration=1.0)
    with _recorded_torques() as torques:
        episode = stepped.run(tree_factory(), duration=DURATION)
    replayed = np.asarray(torques)
    stepped.run_open_loop(DURATION, replayed)
    state = stepped.plant.GetPositionsAndVelocities(
        stepped.plant.GetMyContextFromRoot(stepped._simulator.get_context())
    )
    nq = stepped.robot.nq
    if not np.array_equal(state[:nq], episode.trace.q[-1]):
        raise RuntimeError(f"benchmarks.sim: {label}: replaying the episode's torques did not repeat its motion")
    walls = {"stepped": [], "system": [], "open": [], "replay": []}
    compiled = None
    if find_compiler() is not None:
        compiled = EpisodeRunner(scene, replace(config, impedance_code="c"))
        walls["compiled"] = []
        c_episode = compiled.run(tree_factory(), duration=DURATION)
        difference = float(np.abs(c_episode.trace.q - episode.trace.q).max())
    for _ in range(repeat):
        if compiled is not None:
            walls["compiled"].append(compiled.run(tree_factory(), duration=DURATION).wall_time)
        walls["stepped"].append(stepped.run(tree_factory(), duration=DURATION).wall_time)
        walls["system"].append(system.run(tree_factory(), duration=DURATION).wall_time)
        walls["open"].append(stepped.run_open_loop(DURATION))
        walls["replay"].append(stepped.run_open_loop(DURATION, replayed))
    note = (
        f"dt {1e3 * config.time_step:g} ms, control {1e3 * config.control_period:g} ms, {config.contact_approximation}"
    )
    figs = []
    for key, name in (
        ("stepped", "episode, stepped controller"),
        ("system", "episode, controller as Drake system"),
        ("open", "Drake alone, constant input"),
        ("replay", "Drake alone, the episode's torques replayed"),
    ):
        figs.append(samples_figure("sim", f"{label}: {name}", walls[key], "s", note))
    if compiled is not None:
        c_note = f"{note}; trace q within {difference:.1e} rad of the NumPy law's"
        figs.append(
            samples_figure("sim", f"{label}: episode, stepped controller, C law", walls["compiled"], "s", c_note)
        )
    for key in ("stepped", "system", "compiled")[: 3 if compiled is not None else 2]:
        for ref, what in (("open", "Drake alone"), ("replay", "Drake replaying")):
            ratios = np.asarray(walls[key]) / np.asarray(walls[ref])
            figs.append(samples_figure("sim", f"{label}: ratio {key} / {what}", ratios, "x", "budget 1.5x"))
    return figs


def figures(quick: bool = False) -> list[Figure]:
    repeat = 1 if quick else 5
    config = SimConfig()
    out = _episode_figures("reach 12 s (no contact)", Scene(), reach_and_hold, repeat, config)
    out += _episode_figures("push 12 s (contact)", PUSH_SCENE, push_and_hold, repeat, config)

    robot = load_robot()
    n = 200 if quick else 3000
    # One control call: tree tick (every tenth call), Ruckig set point and impedance torques.
    law = ControlLaw(robot, config, reach_and_hold(), posture=IIWA_READY_POSTURE)
    q, v = IIWA_READY_POSTURE.copy(), np.zeros(7)
    counter = iter(range(10**9))
    out.append(
        timed_figure(
            "sim", "ControlLaw.step (tree + Ruckig + impedance)", lambda: law.step(next(counter) * 0.002, q, v), n
        )
    )
    imp = CartesianImpedanceController(robot, config.gains, posture=IIWA_READY_POSTURE)
    pose = robot.frame_pose(q)
    out.append(
        timed_figure("sim", "impedance torque", lambda: imp.torque(q, v, pose.translation, pose.rotation, dt=0.002), n)
    )
    if find_compiler() is not None:
        c_imp = CompiledImpedanceController(robot, ImpedanceLibrary.build(robot), config.gains, IIWA_READY_POSTURE)
        out.append(
            timed_figure(
                "sim",
                "impedance torque, C law",
                lambda: c_imp.torque(q, v, pose.translation, pose.rotation, dt=0.002),
                n,
            )
        )
    gen = CartesianMotionGenerator(0.002)
    gen.reset(pose.translation, pose.rotation)
    targets = iter([pose.translation + np.array([0.2 * np.sin(k), 0.1, 0.0]) for k in range(n + 10)])

    def moving_setpoint() -> None:
        gen.set_target(next(targets))
        gen.step()

    out.append(timed_figure("sim", "Ruckig set point, re-planned each call", moving_setpoint, n))

    # Tree tick: a reactive tree of the obstacle task's shape (conditions guard three moves).
    class Fixed:
        def tcp_position(self):
            return np.array([0.5, 0.0, 0.2])

        def tcp_rotation(self):
            return np.eye(3)

        def set_target(self, position, rotation):
            pass

    tree = BehaviorTree(
        ReactiveFallback(
            "root",
            children=[
                TcpNear("at_goal", point="0.7;0;0.05", distance=0.01),
                Sequence(
                    "to_goal",
                    children=[
                        TcpAbove("past", axis="x", threshold=0.65),
                        MoveTo("goal", position="0.7;0;0.05", hold=True),
                    ],
                ),
                Sequence(
                    "to_via2",
                    children=[
                        TcpAbove("high", axis="z", threshold=0.3),
                        MoveTo("via2", position="0.6;0;0.35", hold=True),
                    ],
                ),
                MoveTo("via1", position="0.45;0;0.35", hold=True),
            ],
        ),
        motion=Fixed(),
    )
    clock = iter(range(10**9))
    med, p25, p75, m = time_calls(lambda: tree.tick(now=next(clock) * 0.02), n)
    out.append(Figure("sim", "tree tick (4 branches, reactive)", med, p25, p75, "us", m))
    return out
