"""Motion-skill nodes with a point-mass MotionInterface; XML and Python trees tick alike."""

from __future__ import annotations

import numpy as np
import pytest

from btmg_oc.bt import (
    ROTATION_DOWN,
    BehaviorTree,
    GetTcpPosition,
    MotionInterface,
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


def test_point_motion_is_a_motion_interface():
    assert isinstance(PointMotion([0, 0, 0]), MotionInterface)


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
    move = MoveTo("move", position="0.1;0;0", offset="0;0;0.05", rotation="down",
                  tolerance=0.01)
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
    tree = BehaviorTree(Sequence("s", [MoveTo("m", position="{p}")]), {"p": [0.1, 0, 0]},
                        motion=motion)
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
    tree = BehaviorTree(Sequence("s", [TcpAbove(threshold=0.1), TcpNear(point="0;0;0.5",
                                                                          distance=0.1),
                                       TcpBelow(threshold=1.0)]), motion=motion)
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
        BehaviorTree(TcpNear(point="0;0;0", distance=-1.0),
                     motion=PointMotion([0, 0, 0])).tick(now=0.0)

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
    return ReactiveFallback("avoid", [
        TcpNear("at_goal", point="{goal}", distance=0.005),
        ReactiveSequence("descend", [
            TcpPast("past_2", point="{plane_2}", direction="-y"),
            MoveTo("to_goal", position="{goal}", rotation="down", hold=True),
        ]),
        ReactiveSequence("cross", [
            TcpAbove("above_1", axis="z", threshold="{threshold_1}"),
            Timeout(MoveTo("to_via_2", position="{via_2}", offset=[0, 0, 0.02],
                           tolerance=0.002), "limit", msec=3000),
        ]),
        MoveTo("to_via_1", position="{via_1}", hold=True),
    ])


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
    bb = {"goal": [0.0, 0.0, 0.1], "via_1": [0.0, 0.45, 0.4], "via_2": [0.0, 0.05, 0.38],
          "threshold_1": 0.3, "plane_2": [0.0, 0.1, 0.0]}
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
    assert order == ["avoid/to_via_1", "avoid/cross/limit/to_via_2", "avoid/descend/to_goal",
                     None]
    # the descent takes over (halting to_via_2 under its Timeout) before via 2 is reached
    assert len(targets_xml) == 3
    np.testing.assert_allclose(targets_xml[1][0], [0.0, 0.05, 0.40])  # via_2 + offset
