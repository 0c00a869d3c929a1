"""Tasks: variation and parameter spaces, scenes, trees, rewards and feasibility, loaded from
`problems/`, the user's own task folders and the `btmg_oc.tasks` entry points."""

from btmg_oc.tasks.base import SAMPLING_METHODS, Shift, Task, space_from_config
from btmg_oc.tasks.evaluator import Evaluator
from btmg_oc.tasks.identity import TASK_SOURCES, TaskId
from btmg_oc.tasks.registry import (
    TaskRef,
    available_tasks,
    get_task,
    load_task_folder,
    problem_folders,
    resolve_task,
    task_ref,
)
from btmg_oc.tasks.result import TaskResult, check_record_path

__all__ = [
    "SAMPLING_METHODS",
    "TASK_SOURCES",
    "Shift",
    "Task",
    "TaskId",
    "TaskRef",
    "TaskResult",
    "Evaluator",
    "available_tasks",
    "check_record_path",
    "get_task",
    "load_task_folder",
    "problem_folders",
    "resolve_task",
    "space_from_config",
    "task_ref",
]
