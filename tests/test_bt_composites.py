"""Core control nodes against BehaviorTree.CPP's documented semantics (scripted children)."""

from __future__ import annotations

import pytest
from py_trees.behaviour import Behaviour

from btmg_oc.bt import (
    BehaviorTree,
    Fallback,
    ReactiveFallback,
    ReactiveSequence,
    Sequence,
    Status,
)
from btmg_oc.bt.testing import ScriptedAction
from btmg_oc.errors import BtmgError

S, F, R, INVALID = Status.SUCCESS, Status.FAILURE, Status.RUNNING, Status.INVALID


def run(tree: BehaviorTree, n: int, dt: float = 0.01) -> list[Status]:
    """Tick `n` times, `dt` s apart, continuing the tree's clock."""
    out = []
    for _ in range(n):
        out.append(tree.tick(now=tree.now + dt if tree.tick_count else 0.0))
    return out


def leaves(log: list[str], **scripts: str) -> list[ScriptedAction]:
    return [ScriptedAction(name, script, log) for name, script in scripts.items()]


# ---------------------------------------------------------------- Sequence


def test_sequence_ticks_children_in_order_and_succeeds_in_one_tick():
    log: list[str] = []
    a, b, c = leaves(log, a="S", b="S", c="S")
    tree = BehaviorTree(Sequence("seq", [a, b, c]))
    assert run(tree, 1) == [S]
    assert log == ["tick:a", "tick:b", "tick:c"]
    # finishing resets every child (BT.CPP resetChildren)
    assert [x.status for x in (a, b, c)] == [INVALID] * 3


def test_sequence_resumes_running_child_without_reticking_earlier_ones():
    log: list[str] = []
    a, b, c = leaves(log, a="S", b="RRS", c="S")
    tree = BehaviorTree(Sequence("seq", [a, b, c]))
    assert run(tree, 3) == [R, R, S]
    assert (a.ticks, b.ticks, c.ticks) == (1, 3, 1)
    assert b.starts == 1  # resumed, not restarted
    assert tree.active_node is None


def test_sequence_failure_restarts_from_first_child():
    a = ScriptedAction("a", "S")
    b = ScriptedAction("b", "FS")
    c = ScriptedAction("c", "S")
    tree = BehaviorTree(Sequence("seq", [a, b, c]))
    assert run(tree, 1) == [F]
    assert c.ticks == 0
    assert run(tree, 1) == [S]
    assert (a.ticks, b.ticks, c.ticks) == (2, 2, 1)


def test_sequence_halt_stops_running_child_and_resets_index():
    a, b = ScriptedAction("a", "S"), ScriptedAction("b", "R")
    tree = BehaviorTree(Sequence("seq", [a, b]))
    run(tree, 1)
    tree.halt()
    assert b.halts == 1 and tree.status == INVALID
    run(tree, 1)
    assert a.ticks == 2  # restarted at child 0


# ---------------------------------------------------------------- ReactiveSequence


def test_reactive_sequence_reticks_from_first_child_every_tick():
    cond, act = ScriptedAction("cond", "S"), ScriptedAction("act", "R")
    tree = BehaviorTree(ReactiveSequence("rs", [cond, act]))
    assert run(tree, 3) == [R, R, R]
    assert (cond.ticks, act.ticks, act.starts, act.halts) == (3, 3, 1, 0)
    assert tree.active_node == "rs/act"


def test_reactive_sequence_failure_of_earlier_child_halts_running_child():
    log: list[str] = []
    cond, act = leaves(log, cond="SSF", act="R")
    tree = BehaviorTree(ReactiveSequence("rs", [cond, act]))
    assert run(tree, 3) == [R, R, F]
    assert act.halts == 1 and act.ticks == 2
    assert log[-2:] == ["tick:cond", "halt:act"]  # the condition is checked, then act halted


def test_reactive_sequence_earlier_child_running_halts_later_running_child():
    first, second = ScriptedAction("first", "SR"), ScriptedAction("second", "R")
    tree = BehaviorTree(ReactiveSequence("rs", [first, second]))
    assert run(tree, 2) == [R, R]
    assert second.halts == 1 and second.ticks == 1
    assert tree.active_node == "rs/first"


def test_reactive_sequence_all_success():
    a, b = ScriptedAction("a", "S"), ScriptedAction("b", "RS")
    tree = BehaviorTree(ReactiveSequence("rs", [a, b]))
    assert run(tree, 2) == [R, S]
    assert (a.ticks, b.ticks) == (2, 2)
    assert a.status == INVALID and b.status == INVALID


# ---------------------------------------------------------------- Fallback


def test_fallback_stops_at_first_success():
    a, b, c = ScriptedAction("a", "F"), ScriptedAction("b", "S"), ScriptedAction("c", "S")
    tree = BehaviorTree(Fallback("fb", [a, b, c]))
    assert run(tree, 1) == [S]
    assert (a.ticks, b.ticks, c.ticks) == (1, 1, 0)


def test_fallback_resumes_running_child_without_reticking_earlier_ones():
    a, b = ScriptedAction("a", "F"), ScriptedAction("b", "RRF")
    c = ScriptedAction("c", "S")
    tree = BehaviorTree(Fallback("fb", [a, b, c]))
    assert run(tree, 3) == [R, R, S]
    assert (a.ticks, b.ticks, c.ticks) == (1, 3, 1)


def test_fallback_all_fail_then_restarts_from_first_child():
    a, b = ScriptedAction("a", "F"), ScriptedAction("b", "F")
    tree = BehaviorTree(Fallback("fb", [a, b]))
    assert run(tree, 2) == [F, F]
    assert (a.ticks, b.ticks) == (2, 2)


def test_fallback_halt_resets_index():
    a, b = ScriptedAction("a", "F"), ScriptedAction("b", "R")
    tree = BehaviorTree(Fallback("fb", [a, b]))
    run(tree, 1)
    tree.halt()
    assert b.halts == 1
    run(tree, 1)
    assert a.ticks == 2


# ---------------------------------------------------------------- ReactiveFallback


def test_reactive_fallback_reticks_from_first_child_every_tick():
    cond, act = ScriptedAction("cond", "F"), ScriptedAction("act", "R")
    tree = BehaviorTree(ReactiveFallback("rf", [cond, act]))
    assert run(tree, 3) == [R, R, R]
    assert (cond.ticks, act.ticks, act.starts) == (3, 3, 1)


def test_reactive_fallback_success_of_earlier_child_halts_running_child():
    log: list[str] = []
    cond, act = leaves(log, cond="FFS", act="R")
    tree = BehaviorTree(ReactiveFallback("rf", [cond, act]))
    assert run(tree, 3) == [R, R, S]
    assert act.halts == 1 and act.ticks == 2
    assert log[-2:] == ["tick:cond", "halt:act"]


def test_reactive_fallback_earlier_child_running_halts_later_running_child():
    # the obstacle tree's switching: a higher-priority branch takes over the running one
    high, low = ScriptedAction("high", "FR"), ScriptedAction("low", "R")
    tree = BehaviorTree(ReactiveFallback("rf", [high, low]))
    assert run(tree, 2) == [R, R]
    assert low.halts == 1 and tree.active_node == "rf/high"


def test_reactive_fallback_all_fail():
    a, b = ScriptedAction("a", "F"), ScriptedAction("b", "RF")
    tree = BehaviorTree(ReactiveFallback("rf", [a, b]))
    assert run(tree, 2) == [R, F]
    assert (a.ticks, b.ticks) == (2, 2)


# ---------------------------------------------------------------- structure, bad children


def test_control_node_without_children_is_refused():
    with pytest.raises(BtmgError, match="at least one child"):
        BehaviorTree(Sequence("empty"))


class _ReturnsInvalid(Behaviour):
    def update(self) -> Status:
        return Status.INVALID


def test_child_returning_invalid_is_an_error():
    tree = BehaviorTree(Sequence("seq", [_ReturnsInvalid("bad")]))
    with pytest.raises(BtmgError, match=r"child 'bad' returned INVALID"):
        run(tree, 1)
