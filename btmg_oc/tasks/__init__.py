"""Tasks: variation and parameter spaces, scenes, trees, rewards and feasibility, loaded from
`problems/`, the user's own task folders and the `btmg_oc.tasks` entry points.

Names are imported on first use (as in `btmg_oc.perf` and `btmg_oc.learn`), so that a module
that needs one small part (`btmg_oc.tasks.identity`, `btmg_oc.tasks.result`'s checks) does not
load the task base, its trees and the motion generators with it: a `btmg-oc query` that
simulates nothing loads no task.
"""

from btmg_oc.lazy import lazy_exports

_EXPORTS = {
    "SAMPLING_METHODS": "base",
    "Shift": "base",
    "Task": "base",
    "space_from_config": "base",
    "Evaluator": "evaluator",
    "TASK_SOURCES": "identity",
    "TaskId": "identity",
    "TaskRef": "registry",
    "available_tasks": "registry",
    "get_task": "registry",
    "load_task_folder": "registry",
    "problem_folders": "registry",
    "resolve_task": "registry",
    "task_ref": "registry",
    "TaskResult": "result",
}

__all__ = sorted(_EXPORTS)

__getattr__ = lazy_exports(__name__, _EXPORTS)
