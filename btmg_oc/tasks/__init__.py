"""Tasks: variation and parameter spaces, scenes, trees, rewards and feasibility, loaded from
`problems/`."""

from btmg_oc.tasks.base import SAMPLING_METHODS, Shift, Task, TaskResult, check_record_path, space_from_config
from btmg_oc.tasks.registry import available_tasks, get_task

__all__ = [
    "SAMPLING_METHODS",
    "Shift",
    "Task",
    "TaskResult",
    "available_tasks",
    "check_record_path",
    "get_task",
    "space_from_config",
]
