"""Episode wall time of each task's reference θ on its nominal variation, nominal and shifted
(DESIGN section 8 budgets: obstacle <= 0.25 s, push <= 1.0 s for a 12 s limit)."""

from __future__ import annotations

import numpy as np

from benchmarks.harness import Figure
from btmg_oc.tasks import available_tasks, get_task


def figures(quick: bool = False) -> list[Figure]:
    repeat = 1 if quick else 5
    out = []
    for name in available_tasks():
        task = get_task(name)
        for shift in (None, *sorted(task.shifts)):
            task.evaluate(task.reference_theta, task.nominal_variation, shift=shift)  # builds the runner
            results = [task.evaluate(task.reference_theta, task.nominal_variation, seed=i, shift=shift) for i in range(repeat)]
            walls = np.array([r.wall_time for r in results])
            simulated = np.median([r.episode.duration for r in results])
            note = f"{simulated:.2f} s simulated, feasible {sum(r.feasible for r in results)}/{repeat}"
            out.append(Figure("tasks", f"{name} episode, reference θ, {shift or 'nominal'}", float(np.median(walls)), float(np.percentile(walls, 25)), float(np.percentile(walls, 75)), "s", repeat, note))
    return out
