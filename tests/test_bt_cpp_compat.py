"""BehaviorTree.CPP compatibility nodes (`btmg_oc.bt.cpp_compat`) against BehaviorTree.CPP's
documented semantics (scripted children), and their registration for XML loading."""

from __future__ import annotations

import pytest

from btmg_oc.bt import (
    BehaviorTree,
    ForceFailure,
    ForceSuccess,
    Inverter,
    Parallel,
    ReactiveSequence,
    Repeat,
    RetryUntilSuccessful,
    SequenceWithMemory,
    Status,
    Timeout,
    default_registry,
)
from btmg_oc.bt.testing import ScriptedAction
from btmg_oc.errors import BtmgError

S, F, R, INVALID = Status.SUCCESS, Status.FAILURE, Status.RUNNING, Status.INVALID

# The tags of BehaviorTree.CPP's standard nodes that are not core (v3 spellings included).
COMPAT_TAGS = (
    "SequenceWithMemory",
    "SequenceStar",
    "Parallel",
    "Inverter",
    "ForceSuccess",
    "ForceFailure",
    "Repeat",
    "RetryUntilSuccessful",
    "RetryUntilSuccesful",
    "Timeout",
    "AlwaysSuccess",
    "AlwaysFailure",
    "Sleep",
)


def tick_at(tree: BehaviorTree, *times: float) -> list[Status]:
    return [tree.tick(now=t) for t in times]


def run(tree: BehaviorTree, n: int, dt: float = 0.01) -> list[Status]:
    """Tick `n` times, `dt` s apart, continuing the tree's clock."""
    out = []
    for _ in range(n):
        out.append(tree.tick(now=tree.now + dt if tree.tick_count else 0.0))
    return out


# ---------------------------------------------------------------- registration


def test_default_registry_registers_the_compat_nodes_from_cpp_compat():
    reg = default_registry()
    for tag in COMPAT_TAGS:
        assert reg.get(tag).cls.__module__ == "btmg_oc.bt.cpp_compat", tag
    core = set(reg.tags()) - set(COMPAT_TAGS)
    assert core == {
        "Sequence",
        "ReactiveSequence",
        "Fallback",
        "ReactiveFallback",
        "TcpAbove",
        "TcpBelow",
        "TcpPast",
        "TcpNear",
        "MoveTo",
        "PlanMoveTo",
        "GetTcpPosition",
    }
    assert all(reg.get(tag).cls.__module__ != "btmg_oc.bt.cpp_compat" for tag in core)


# ---------------------------------------------------------------- SequenceWithMemory


def test_sequence_with_memory_failure_retries_same_child():
    a = ScriptedAction("a", "S")
    b = ScriptedAction("b", "FS")
    c = ScriptedAction("c", "S")
    tree = BehaviorTree(SequenceWithMemory("seq", [a, b, c]))
    assert run(tree, 2) == [F, S]
    assert (a.ticks, b.ticks, c.ticks) == (1, 2, 1)  # a, already done, is not ticked again


def test_sequence_with_memory_resumes_running_child():
    a, b = ScriptedAction("a", "S"), ScriptedAction("b", "RS")
    tree = BehaviorTree(SequenceWithMemory("seq", [a, b]))
    assert run(tree, 2) == [R, S]
    assert (a.ticks, b.ticks) == (1, 2)
    run(tree, 1)  # after SUCCESS the index is reset
    assert a.ticks == 2


@pytest.mark.parametrize(("reset_on_halt", "a_ticks"), [(False, 1), (True, 2)])
def test_sequence_with_memory_halt_keeps_index_unless_asked(reset_on_halt, a_ticks):
    # BT.CPP v4 SequenceWithMemory keeps the index on halt; v3 SequenceStar resets it.
    a, b = ScriptedAction("a", "S"), ScriptedAction("b", "R")
    tree = BehaviorTree(SequenceWithMemory("seq", [a, b], reset_on_halt=reset_on_halt))
    run(tree, 1)
    tree.halt()
    assert b.halts == 1
    run(tree, 1)
    assert a.ticks == a_ticks


# ---------------------------------------------------------------- Parallel


def test_parallel_default_needs_all_successes_and_skips_completed_children():
    a, b = ScriptedAction("a", "S"), ScriptedAction("b", "RRS")
    tree = BehaviorTree(Parallel("par", [a, b]))
    assert run(tree, 3) == [R, R, S]
    assert (a.ticks, b.ticks) == (1, 3)  # a completed: not ticked again


def test_parallel_runs_children_concurrently():
    a, b = ScriptedAction("a", "R"), ScriptedAction("b", "R")
    tree = BehaviorTree(Parallel("par", [a, b]))
    run(tree, 2)
    assert (a.ticks, b.ticks) == (2, 2)
    assert [n.name for n in tree.running_leaves()] == ["a", "b"]
    assert tree.active_node == "par/a"


def test_parallel_failure_count_reached_halts_running_children():
    a, b = ScriptedAction("a", "RF"), ScriptedAction("b", "R")
    tree = BehaviorTree(Parallel("par", [a, b]))
    assert run(tree, 2) == [R, F]
    assert b.halts == 1
    assert b.ticks == 1  # thresholds are checked after each child: b is not ticked again


def test_parallel_success_count_one_halts_the_rest():
    a, b = ScriptedAction("a", "R"), ScriptedAction("b", "RS")
    tree = BehaviorTree(Parallel("par", [a, b], success_count=1))
    assert run(tree, 2) == [R, S]
    assert a.halts == 1


def test_parallel_fails_when_success_becomes_impossible():
    a, b, c = ScriptedAction("a", "F"), ScriptedAction("b", "RF"), ScriptedAction("c", "R")
    tree = BehaviorTree(Parallel("par", [a, b, c], success_count=2, failure_count=3))
    assert run(tree, 2) == [R, F]  # 2 failed of 3: two successes can no longer happen
    assert c.halts == 1


def test_parallel_negative_counts_count_from_the_number_of_children():
    a, b, c = ScriptedAction("a", "S"), ScriptedAction("b", "S"), ScriptedAction("c", "R")
    tree = BehaviorTree(Parallel("par", [a, b, c], success_count=-2))  # 3 - 2 + 1 = 2
    assert run(tree, 1) == [S]
    assert c.ticks == 0  # the threshold was met after b, before c's turn


def test_parallel_counts_from_the_blackboard():
    a, b = ScriptedAction("a", "S"), ScriptedAction("b", "R")
    tree = BehaviorTree(Parallel("par", [a, b], success_count="{need}"), {"need": "1"})
    assert run(tree, 1) == [S]


def test_parallel_threshold_above_children_is_refused_naming_node():
    tree = BehaviorTree(Parallel("par", [ScriptedAction("a", "S")], success_count=2))
    with pytest.raises(BtmgError, match=r"node <Parallel name='par'>.*success_count"):
        run(tree, 1)


# ------------------------------------------------ Inverter, ForceSuccess, ForceFailure


@pytest.mark.parametrize(
    ("cls", "child", "expected"),
    [
        (Inverter, "S", F),
        (Inverter, "F", S),
        (Inverter, "R", R),
        (ForceSuccess, "S", S),
        (ForceSuccess, "F", S),
        (ForceSuccess, "R", R),
        (ForceFailure, "S", F),
        (ForceFailure, "F", F),
        (ForceFailure, "R", R),
    ],
)
def test_status_mapping_decorators(cls, child, expected):
    leaf = ScriptedAction("leaf", child)
    tree = BehaviorTree(cls(leaf, "deco"))
    assert tick_at(tree, 0.0) == [expected]
    # a completed child is reset; a running one is left running
    assert leaf.status == (R if child == "R" else INVALID)


def test_inverter_halt_halts_running_child():
    leaf = ScriptedAction("leaf", "R")
    tree = BehaviorTree(Inverter(leaf))
    tick_at(tree, 0.0)
    tree.halt()
    assert leaf.halts == 1


# ---------------------------------------------------------------- Repeat


def test_repeat_runs_synchronous_cycles_within_one_tick():
    leaf = ScriptedAction("leaf", "S")
    tree = BehaviorTree(Repeat(leaf, num_cycles=3))
    assert tick_at(tree, 0.0) == [S]
    assert (leaf.ticks, leaf.starts) == (3, 3)  # reset between cycles


def test_repeat_pauses_on_running_and_counts_across_ticks():
    leaf = ScriptedAction("leaf", "RSRSRS")
    tree = BehaviorTree(Repeat(leaf, num_cycles=3))
    assert tick_at(tree, 0.0, 0.1, 0.2) == [R, R, R]
    assert tick_at(tree, 0.3) == [S]
    assert leaf.ticks == 6


def test_repeat_failure_fails_and_resets_count():
    leaf = ScriptedAction("leaf", "SFSSS")
    tree = BehaviorTree(Repeat(leaf, num_cycles=2))
    assert tick_at(tree, 0.0) == [F]
    assert leaf.ticks == 2
    assert tick_at(tree, 0.1) == [S]  # the count restarted at 0: two more cycles
    assert leaf.ticks == 4


def test_repeat_forever_runs_one_cycle_per_tick():
    leaf = ScriptedAction("leaf", "S")
    tree = BehaviorTree(Repeat(leaf, num_cycles=-1))
    assert tick_at(tree, 0.0, 0.1, 0.2) == [R, R, R]
    assert leaf.ticks == 3


def test_repeat_zero_cycles_succeeds_without_ticking():
    leaf = ScriptedAction("leaf", "F")
    tree = BehaviorTree(Repeat(leaf, num_cycles=0))
    assert tick_at(tree, 0.0) == [S]
    assert leaf.ticks == 0


def test_repeat_halt_resets_count():
    leaf = ScriptedAction("leaf", "SRSRSR")
    tree = BehaviorTree(Repeat(leaf, num_cycles=2))
    assert tick_at(tree, 0.0) == [R]  # one cycle done, second running
    tree.halt()
    assert leaf.halts == 1
    # the count starts again from 0: S (1), R; without the reset S would make it 2 -> SUCCESS
    assert tick_at(tree, 0.1) == [R]
    assert tick_at(tree, 0.2) == [S]


def test_repeat_refuses_bad_count():
    tree = BehaviorTree(Repeat(ScriptedAction("leaf", "S"), "rep", num_cycles=-2))
    with pytest.raises(BtmgError, match=r"node <Repeat name='rep'>.*num_cycles.*-2"):
        tick_at(tree, 0.0)


def test_repeat_requires_num_cycles():
    with pytest.raises(BtmgError, match="missing required port 'num_cycles'"):
        Repeat(ScriptedAction("leaf", "S"))


# ---------------------------------------------------------------- RetryUntilSuccessful


def test_retry_retries_synchronous_failures_within_one_tick():
    leaf = ScriptedAction("leaf", "FFS")
    tree = BehaviorTree(RetryUntilSuccessful(leaf, num_attempts=3))
    assert tick_at(tree, 0.0) == [S]
    assert leaf.ticks == 3


def test_retry_gives_up_after_num_attempts():
    leaf = ScriptedAction("leaf", "F")
    tree = BehaviorTree(RetryUntilSuccessful(leaf, num_attempts=3))
    assert tick_at(tree, 0.0) == [F]
    assert leaf.ticks == 3
    assert tick_at(tree, 0.1) == [F]  # counter was reset: three more attempts
    assert leaf.ticks == 6


def test_retry_pauses_on_running():
    leaf = ScriptedAction("leaf", "FRS")
    tree = BehaviorTree(RetryUntilSuccessful(leaf, num_attempts=2))
    assert tick_at(tree, 0.0, 0.1) == [R, S]
    assert leaf.ticks == 3


def test_retry_forever_runs_one_attempt_per_tick():
    leaf = ScriptedAction("leaf", "F")
    tree = BehaviorTree(RetryUntilSuccessful(leaf, num_attempts=-1))
    assert tick_at(tree, 0.0, 0.1) == [R, R]
    assert leaf.ticks == 2


# ---------------------------------------------------------------- Timeout


def test_timeout_fails_and_halts_child_on_tree_clock():
    leaf = ScriptedAction("leaf", "R")
    tree = BehaviorTree(Timeout(leaf, "limit", msec=100))
    # the ticks come at once in wall time: only the tree clock counts
    assert tick_at(tree, 0.0, 0.05, 0.09) == [R, R, R]
    assert tick_at(tree, 0.1) == [F]
    assert leaf.halts == 1
    assert leaf.ticks == 3  # a timed-out child is not ticked again


def test_timeout_float_sums_reach_the_deadline():
    leaf = ScriptedAction("leaf", "R")
    tree = BehaviorTree(Timeout(leaf, msec=100))
    t, statuses = 0.0, []
    for _ in range(11):  # 0.0, 0.01, ... 0.1 as float sums (0.09999999999999999)
        statuses.append(tree.tick(now=t))
        t += 0.01
    assert statuses == [R] * 10 + [F]


def test_timeout_passes_child_result_and_restarts_timer():
    leaf = ScriptedAction("leaf", "RSRRR")
    tree = BehaviorTree(Timeout(leaf, msec=100))
    assert tick_at(tree, 0.0, 0.05) == [R, S]
    # the next activation starts a new timer at its first tick
    assert tick_at(tree, 1.0, 1.09) == [R, R]
    assert tick_at(tree, 1.1) == [F]


def test_timeout_zero_never_times_out():
    leaf = ScriptedAction("leaf", "R")
    tree = BehaviorTree(Timeout(leaf, msec=0))
    assert tick_at(tree, 0.0, 100.0) == [R, R]


def test_timeout_halt_stops_the_timer():
    cond = ScriptedAction("cond", "SFS")
    leaf = ScriptedAction("leaf", "R")
    timeout = Timeout(leaf, msec=100)
    tree = BehaviorTree(ReactiveSequence("rs", [cond, timeout]))
    assert tick_at(tree, 0.0) == [R]
    assert tick_at(tree, 0.05) == [F]  # cond fails: the Timeout is halted
    assert timeout.deadline is None and leaf.halts == 1
    assert tick_at(tree, 0.12, 0.2) == [R, R]  # a new timer from 0.12 s
    assert tick_at(tree, 0.22) == [F]


def test_timeout_from_blackboard_and_bad_value():
    tree = BehaviorTree(Timeout(ScriptedAction("leaf", "R"), msec="{t}"), {"t": 50})
    assert tick_at(tree, 0.0, 0.05) == [R, F]
    bad = BehaviorTree(Timeout(ScriptedAction("leaf", "R"), msec="{t}"), {"t": -5})
    with pytest.raises(BtmgError, match=r"msec.*-5"):
        tick_at(bad, 0.0)


def test_decorator_needs_a_node_child():
    with pytest.raises(BtmgError, match="child: expected a py_trees Behaviour"):
        Inverter("not a node")  # type: ignore[arg-type]
