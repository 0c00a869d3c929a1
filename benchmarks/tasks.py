"""Episode wall time of each task, nominal and shifted (the project's budgets: obstacle
<= 0.25 s, push <= 1.0 s for a 12 s episode).

Two kinds of rows per task and setting, both the reference θ on the nominal variation:
- "reference θ": as `task.evaluate` runs it; the tree succeeds early (about 3.1 s simulated
  obstacle, 3.6 s push) and the simulation stops there: the typical cost of a good θ, not the
  budget case.
- "full 12 s episode": the same scene, shift, θ and v, with the task's own tree changed only so
  that it never finishes, so that tree, controller and Drake run to the episode limit: the
  budget case. Obstacle: the goal tolerance is 0 (the `goal reached?` condition is never met;
  the reactive fallback keeps ticking its conditions and holding the goal). Push: the last
  node (`retreat`) holds its target (hold="true") instead of succeeding. Also given as wall
  time per simulated second.
Each row's label gives the simulated time (median), its note the budget.
"""

from __future__ import annotations

import numpy as np

from benchmarks.harness import Figure, samples_figure
from btmg_oc.bt.xml_loader import parse_document
from btmg_oc.tasks import Task, available_tasks, get_task

#: The project's wall-time budget (s) of one 12 s episode (tasks not named: no budget).
BUDGET = {"obstacle": 0.25, "push": 1.0}


def _obstacle_never_done(task: Task) -> None:
    tree = task.tree

    def never_reached(theta, variation):
        built = tree(theta, variation)
        built.blackboard.set("goal_tolerance", 0.0)  # |p_tcp - goal| <= 0 is never met
        return built

    task.tree = never_reached  # type: ignore[method-assign]


def _push_never_done(task: Task) -> None:
    xml = (task.directory / "tree.xml").read_text()
    held = xml.replace('name="retreat"', 'name="retreat" hold="true"')
    if held.count('hold="true"') != 1:
        raise RuntimeError("benchmarks.tasks: problems/push/tree.xml has no single retreat node to hold")
    task.document = parse_document(held, "tree.xml, retreat held")  # type: ignore[attr-defined]


#: Per task: how its tree is kept running to the episode limit (changes only the copy built here).
NEVER_DONE = {"obstacle": _obstacle_never_done, "push": _push_never_done}


def full_length(name: str) -> Task | None:
    """A fresh task `name` whose trees never finish (None: no such variant for this task)."""
    if name not in NEVER_DONE:
        return None
    task = get_task(name)
    NEVER_DONE[name](task)
    return task


def _rows(name: str, task: Task, shift: str | None, repeat: int, full: bool) -> list[Figure]:
    """Rows of the reference θ on the nominal variation: wall time (and, when `full`, wall
    per simulated second), labelled with the simulated time, the budget in the note."""
    task.evaluate(task.reference_theta, task.nominal_variation, shift=shift)  # builds the runner
    results = [task.evaluate(task.reference_theta, task.nominal_variation, seed=i, shift=shift) for i in range(repeat)]
    walls = np.array([r.wall_time for r in results])
    simulated = np.array([r.episode.duration for r in results])
    setting = shift or "nominal"
    budget = BUDGET.get(name)
    limit = f"budget {budget:g} s for {task.duration:g} s simulated" if budget is not None else "no budget"
    if full:
        if np.any(simulated < task.duration - 1e-6):  # the row would not be the budget case
            reasons = sorted({r.episode.detail for r in results if r.episode.duration < task.duration - 1e-6})
            raise RuntimeError(f"benchmarks.tasks: the {name} tree kept running stopped early: {reasons[0]}")
        label, note = f"full {task.duration:g} s episode (tree kept running)", limit
    else:
        label = "reference θ"
        note = f"{limit}; this run stops at success; feasible {sum(r.feasible for r in results)}/{repeat}"
    out = [
        samples_figure(
            "tasks", f"{name} episode, {label}, {setting}, {np.median(simulated):.2f} s simulated", walls, "s", note
        )
    ]
    if full:
        per = walls / simulated
        per_note = (
            f"budget {budget / task.duration:.4g} s/s ({budget:g} s / {task.duration:g} s)"
            if budget is not None
            else "no budget"
        )
        out.append(
            samples_figure(
                "tasks", f"{name} episode, {label}, {setting}: wall per simulated second", per, "s/s", per_note
            )
        )
    return out


def figures(quick: bool = False) -> list[Figure]:
    repeat = 1 if quick else 5
    out = []
    for name in available_tasks():
        task = get_task(name)
        full = full_length(name)
        # the shifts but reality's parts ("reality-no-...": the same cost as reality)
        for shift in (None, *(s for s in sorted(task.shifts) if not s.startswith("reality-"))):
            out += _rows(name, task, shift, repeat, full=False)
            if full is not None:
                out += _rows(name, full, shift, repeat, full=True)
    return out
