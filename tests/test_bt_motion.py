"""Motion-skill nodes with a point-mass MotionInterface; XML and Python trees tick alike."""

from __future__ import annotations

import numpy as np
import pytest

from btmg_oc.bt import (
    ROTATION_DOWN,
    BehaviorTree,
    GetTcpPosition,
    MoveTo,
    ReactiveFallback,
    ReactiveSequence,
    Sequence,
    Status,
    TcpAbove,
    TcpBelow,
    TcpNear,
    TcpPast,
    Timeout,
    load_tree_from_string,
)
from btmg_oc.bt.testing import PointMotion, ScriptedAction
from btmg_oc.errors import BtmgError

S, F, R = Status.SUCCESS, Status.FAILURE, Status.RUNNING


@pytest.mark.parametrize(
    ("node", "position", "expected"),
    [
        (TcpAbove(threshold=0.3), [0, 0, 0.31], S),
        (TcpAbove(threshold=0.3), [0, 0, 0.3], F),  # strict
        (TcpAbove(threshold=0.1, origin="0;0;0.2"), [0, 0, 0.35], S),
        (TcpAbove(axis="-y", threshold=0.0), [0, -0.1, 0], S),
        (TcpBelow(axis="y", threshold=0.2), [0, 0.19, 1.0], S),
        (TcpBelow(axis="y", threshold=0.2), [0, 0.2, 1.0], F),
        (TcpBelow(axis="0;0.6;0.8", threshold=1.0), [0, 1.0, 1.0], F),  # 0.6 + 0.8 = 1.4
        (TcpPast(point="0;0.3;0", direction="-y"), [0, 0.29, 0.5], S),
        (TcpPast(point="0;0.3;0", direction="-y", threshold=0.05), [0, 0.29, 0.5], F),
        (TcpNear(point="0.1;0;0", distance=0.05), [0.1, 0.05, 0], S),  # inclusive
        (TcpNear(point="0.1;0;0", distance=0.05), [0.1, 0.051, 0], F),
    ],
)
def test_tcp_conditions(node, position, expected):
    tree = BehaviorTree(node, motion=PointMotion(position))
    assert tree.tick(now=0.0) == expected


def test_move_to_sets_target_once_and_succeeds_within_tolerance():
    motion = PointMotion([0, 0, 0], speed=1.0)
    move = MoveTo("move", position="0.1;0;0", offset="0;0;0.05", rotation="down", tolerance=0.01)
    tree = BehaviorTree(move, motion=motion)
    statuses = []
    for k in range(20):
        statuses.append(tree.tick(now=k * 0.01))
        if statuses[-1] != R:
            break
        motion.step(0.01)
    assert statuses[-1] == S
    assert len(motion.targets) == 1  # the target is set on the first tick only
    target, rotation = motion.targets[0]
    np.testing.assert_allclose(target, [0.1, 0, 0.05])
    np.testing.assert_allclose(rotation, ROTATION_DOWN)
    # 0.1118 m at 0.01 m per step: within 0.01 m after 11 steps, on the 12th tick
    assert len(statuses) == 12
    assert np.linalg.norm(motion.position - target) <= 0.01


def test_move_to_fails_after_timeout_on_tree_clock():
    motion = PointMotion([0, 0, 0], speed=0.01)
    tree = BehaviorTree(MoveTo(position="1;0;0", timeout=0.5), motion=motion)
    assert [tree.tick(now=t) for t in (0.0, 0.25, 0.49)] == [R, R, R]
    assert tree.tick(now=0.5) == F
    assert motion.targets[0][1] is None  # rotation "keep" by default


def test_move_to_hold_stays_running_after_arrival():
    motion = PointMotion([0, 0, 0])
    move = MoveTo(position="0;0;0", hold=True, timeout=0.1)
    tree = BehaviorTree(move, motion=motion)
    assert [tree.tick(now=t) for t in (0.0, 1.0, 2.0)] == [R, R, R]  # no timeout once there
    assert move.arrived


def test_move_to_halt_does_not_touch_the_motion_generator():
    motion = PointMotion([0, 0, 0], speed=0.1)
    cond = ScriptedAction("cond", "SF")
    tree = BehaviorTree(ReactiveSequence("rs", [cond, MoveTo(position="1;0;0")]), motion=motion)
    assert tree.tick(now=0.0) == R
    assert tree.tick(now=0.1) == F  # MoveTo halted
    assert len(motion.targets) == 1
    np.testing.assert_allclose(motion.target, [1, 0, 0])


def test_move_to_reads_ports_from_blackboard_and_restarts_with_new_target():
    motion = PointMotion([0, 0, 0], speed=100.0)
    tree = BehaviorTree(Sequence("s", [MoveTo("m", position="{p}")]), {"p": [0.1, 0, 0]}, motion=motion)
    assert tree.tick(now=0.0) == R
    motion.step(0.01)
    assert tree.tick(now=0.01) == S
    tree.blackboard.set("p", np.array([0.2, 0.0, 0.0]))
    assert tree.tick(now=0.02) == R
    np.testing.assert_allclose(motion.targets[-1][0], [0.2, 0, 0])


def test_tcp_position_is_read_once_per_tick():
    class Counting(PointMotion):
        calls = 0

        def tcp_position(self) -> np.ndarray:
            Counting.calls += 1
            return super().tcp_position()

    motion = Counting([0, 0, 0.5])
    tree = BehaviorTree(
        Sequence("s", [TcpAbove(threshold=0.1), TcpNear(point="0;0;0.5", distance=0.1), TcpBelow(threshold=1.0)]),
        motion=motion,
    )
    assert tree.tick(now=0.0) == S and Counting.calls == 1
    motion.position = np.array([0.0, 0.0, 0.05])
    assert tree.tick(now=0.1) == F and Counting.calls == 2  # a new tick reads it again


def test_get_tcp_position_writes_output():
    tree = BehaviorTree(GetTcpPosition(position="{p}"), motion=PointMotion([0.1, 0.2, 0.3]))
    assert tree.tick(now=0.0) == S
    np.testing.assert_allclose(tree.blackboard.get("p"), [0.1, 0.2, 0.3])


def test_motion_node_errors():
    with pytest.raises(BtmgError, match=r"node <MoveTo name='MoveTo'>: needs a MotionInterface"):
        BehaviorTree(MoveTo(position="0;0;0")).tick(now=0.0)
    with pytest.raises(BtmgError, match=r"port 'position': expected 3 floats"):
        MoveTo(position="0;0")
    with pytest.raises(BtmgError, match=r"port 'distance': expected a value >= 0"):
        BehaviorTree(TcpNear(point="0;0;0", distance=-1.0), motion=PointMotion([0, 0, 0])).tick(now=0.0)

    class Broken(PointMotion):
        def tcp_position(self) -> np.ndarray:
            return np.array([0.0, np.nan, 0.0])

    with pytest.raises(BtmgError, match=r"tcp_position\(\): expected 3 finite values"):
        BehaviorTree(TcpAbove(threshold=0.0), motion=Broken([0, 0, 0])).tick(now=0.0)


# ---------------------------------------------------------------- XML == Python

XML = """<root BTCPP_format="4" main_tree_to_execute="Avoid">
  <BehaviorTree ID="Avoid">
    <ReactiveFallback name="avoid">
      <TcpNear name="at_goal" point="{goal}" distance="0.005"/>
      <ReactiveSequence name="descend">
        <TcpPast name="past_2" point="{plane_2}" direction="-y"/>
        <MoveTo name="to_goal" position="{goal}" rotation="down" hold="true"/>
      </ReactiveSequence>
      <ReactiveSequence name="cross">
        <TcpAbove name="above_1" axis="z" threshold="{threshold_1}"/>
        <Timeout name="limit" msec="3000">
          <MoveTo name="to_via_2" position="{via_2}" offset="0;0;0.02" tolerance="0.002"/>
        </Timeout>
      </ReactiveSequence>
      <MoveTo name="to_via_1" position="{via_1}" hold="true"/>
    </ReactiveFallback>
  </BehaviorTree>
</root>"""


def python_tree() -> ReactiveFallback:
    return ReactiveFallback(
        "avoid",
        [
            TcpNear("at_goal", point="{goal}", distance=0.005),
            ReactiveSequence(
                "descend",
                [
                    TcpPast("past_2", point="{plane_2}", direction="-y"),
                    MoveTo("to_goal", position="{goal}", rotation="down", hold=True),
                ],
            ),
            ReactiveSequence(
                "cross",
                [
                    TcpAbove("above_1", axis="z", threshold="{threshold_1}"),
                    Timeout(
                        MoveTo("to_via_2", position="{via_2}", offset=[0, 0, 0.02], tolerance=0.002), "limit", msec=3000
                    ),
                ],
            ),
            MoveTo("to_via_1", position="{via_1}", hold=True),
        ],
    )


def scripted_run(tree: BehaviorTree, motion: PointMotion, steps: int = 600):
    trace = []
    for k in range(steps):
        status = tree.tick(now=k * 0.01)
        trace.append((status, tree.active_node, tuple(np.round(motion.position, 9))))
        if status != R:
            break
        motion.step(0.01)
    return trace, [(tuple(t), None if r is None else tuple(r.ravel())) for t, r in motion.targets]


def test_xml_and_python_trees_tick_identically():
    # the TCP starts 0.6 m from the goal along +y; via 2 lies past the plane y = 0.1
    bb = {
        "goal": [0.0, 0.0, 0.1],
        "via_1": [0.0, 0.45, 0.4],
        "via_2": [0.0, 0.05, 0.38],
        "threshold_1": 0.3,
        "plane_2": [0.0, 0.1, 0.0],
    }
    m_xml, m_py = PointMotion([0, 0.6, 0.1], speed=0.6), PointMotion([0, 0.6, 0.1], speed=0.6)
    from_xml = load_tree_from_string(XML, blackboard=bb, motion=m_xml)
    from_py = BehaviorTree(python_tree(), bb, motion=m_py, tree_id="Avoid")
    trace_xml, targets_xml = scripted_run(from_xml, m_xml)
    trace_py, targets_py = scripted_run(from_py, m_py)
    assert trace_xml == trace_py
    assert targets_xml == targets_py
    assert trace_xml[-1][0] == S
    active = [a for _, a, _ in trace_xml]
    order = [a for i, a in enumerate(active) if i == 0 or a != active[i - 1]]
    assert order == ["avoid/to_via_1", "avoid/cross/limit/to_via_2", "avoid/descend/to_goal", None]
    # the descent takes over (halting to_via_2 under its Timeout) before via 2 is reached
    assert len(targets_xml) == 3
    np.testing.assert_allclose(targets_xml[1][0], [0.0, 0.05, 0.40])  # via_2 + offset


# ---------------------------------------------------------------- MoveTo.rotation_tolerance


def rotation_about(axis, angle: float) -> np.ndarray:
    """Rodrigues' formula, written out here so the test does not lean on the code under test."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


class TurningMotion(PointMotion):
    """A PointMotion whose TCP orientation does not jump to the target: each `step` turns it
    by `turn` rad about the remaining error's axis (world frame), as a slow wrist would."""

    def __init__(self, start, rotation, turn: float) -> None:
        super().__init__(start, rotation=rotation)
        self.turn = turn
        self.target_rotation: np.ndarray | None = None
        self.rotation_reads = 0

    def tcp_rotation(self) -> np.ndarray:
        self.rotation_reads += 1
        return super().tcp_rotation()

    def set_target(self, position, rotation) -> None:
        keep = self.rotation.copy()
        super().set_target(position, rotation)
        self.rotation = keep  # undo PointMotion's jump
        if rotation is not None:
            self.target_rotation = np.asarray(rotation, dtype=float).copy()

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.target_rotation is not None:
            E = self.target_rotation @ self.rotation.T  # world-frame error
            angle = np.arccos(np.clip((np.trace(E) - 1) / 2, -1, 1))
            if angle <= self.turn:
                self.rotation = self.target_rotation.copy()
            else:
                axis = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
                self.rotation = rotation_about(axis, self.turn) @ self.rotation


def tick_until_done(tree: BehaviorTree, motion: PointMotion, steps: int = 50) -> list[Status]:
    statuses = []
    for k in range(steps):
        statuses.append(tree.tick(now=k * 0.01))
        if statuses[-1] != R:
            break
        motion.step(0.01)
    return statuses


def test_move_to_rotation_tolerance_waits_for_the_orientation():
    # The TCP is at the target position from the start, turned 0.3 rad about world z from the
    # target orientation (roll;pitch;yaw = 0;0;0, the identity); it turns 0.05 rad per step.
    start = rotation_about([0, 0, 1], 0.3)
    # Position only (the default): SUCCESS at once, the orientation is never even read.
    motion = TurningMotion([0.5, 0, 0.3], start, turn=0.05)
    tree = BehaviorTree(MoveTo(position="0.5;0;0.3", rotation="0;0;0"), motion=motion)
    assert tick_until_done(tree, motion) == [S]
    assert motion.rotation_reads == 0
    # With rotation_tolerance = 0.12 rad: errors 0.30, 0.25, 0.20, 0.15 are too large, 0.10 is in.
    motion = TurningMotion([0.5, 0, 0.3], start, turn=0.05)
    move = MoveTo(position="0.5;0;0.3", rotation="0;0;0", rotation_tolerance=0.12)
    tree = BehaviorTree(move, motion=motion)
    assert tick_until_done(tree, motion) == [R, R, R, R, S]
    np.testing.assert_allclose(move.target_rotation, np.eye(3))
    # Both must hold: far in position but well aligned is not arrival.
    motion = PointMotion([0.5, 0.1, 0.3], speed=1e-3, rotation=np.eye(3))
    tree = BehaviorTree(MoveTo(position="0.5;0;0.3", rotation="0;0;0", rotation_tolerance=0.5), motion=motion)
    assert [tree.tick(now=t) for t in (0.0, 0.01)] == [R, R]


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0.3, -0.5, 0.8]])
def test_move_to_rotation_error_is_the_angle_between_orientations(axis):
    # TCP = target turned by 0.2 rad about an axis of the TCP's own frame (R_target @ exp):
    # the angle is the same whichever frame the difference is written in (inclusive bound).
    target = rotation_about([1, 1, 0], 0.7)  # any orientation, world frame
    tcp = target @ rotation_about(axis, 0.2)
    for tolerance, expected in ((0.19, R), (0.2 + 1e-9, S), (0.21, S)):
        motion = PointMotion([0, 0, 0], rotation=tcp)
        motion.set_target = lambda position, rotation: None  # hold the TCP where it is
        move = MoveTo(position="0;0;0", rotation=target, rotation_tolerance=tolerance)
        assert BehaviorTree(move, motion=motion).tick(now=0.0) == expected, tolerance


def test_move_to_rotation_tolerance_in_xml_from_blackboard_and_timeout():
    xml = """<root BTCPP_format="4"><BehaviorTree ID="T">
      <MoveTo name="align" position="0.5;0;0.3" rotation="down" rotation_tolerance="{rot_tol}"
              timeout="0.05"/>
    </BehaviorTree></root>"""
    start = rotation_about([1, 0, 0], 0.4) @ ROTATION_DOWN  # 0.4 rad off "down"
    motion = TurningMotion([0.5, 0, 0.3], start, turn=0.05)
    tree = load_tree_from_string(xml, blackboard={"rot_tol": 0.01}, motion=motion)
    statuses = tick_until_done(tree, motion)
    assert statuses == [R] * 5 + [F]  # 0.4 rad at 0.05 rad per step: not there by 0.05 s
    assert tree.find("align").feedback_message == "not within 0.005 m and 0.01 rad after 0.05 s"
    motion = TurningMotion([0.5, 0, 0.3], start, turn=0.05)
    tree = load_tree_from_string(xml, blackboard={"rot_tol": 0.21}, motion=motion)
    assert tick_until_done(tree, motion) == [R, R, R, R, S]  # 0.40, 0.35, 0.30, 0.25 rad, then 0.20


def test_move_to_rotation_tolerance_errors():
    motion = PointMotion([0, 0, 0])
    with pytest.raises(
        BtmgError,
        match=r"<MoveTo name='m'>: port 'rotation_tolerance': needs an "
        r"explicit target orientation in port 'rotation'",
    ):
        BehaviorTree(MoveTo("m", position="0;0;0", rotation_tolerance=0.1), motion=motion).tick(now=0.0)
    with pytest.raises(BtmgError, match=r"port 'rotation_tolerance': expected a value >= 0"):
        BehaviorTree(MoveTo(position="0;0;0", rotation="down", rotation_tolerance=-0.1), motion=motion).tick(now=0.0)
    with pytest.raises(BtmgError, match=r"port 'rotation_tolerance': expected a float \(rad\)"):
        MoveTo(position="0;0;0", rotation="down", rotation_tolerance="small")

    class Broken(PointMotion):
        def tcp_rotation(self) -> np.ndarray:
            return np.full((3, 3), np.nan)

    with pytest.raises(BtmgError, match=r"tcp_rotation\(\): expected a finite 3x3 rotation matrix"):
        BehaviorTree(MoveTo(position="0;0;0", rotation="down", rotation_tolerance=0.1), motion=Broken([0, 0, 0])).tick(
            now=0.0
        )
