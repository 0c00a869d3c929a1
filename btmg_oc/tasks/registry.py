"""Find and load the tasks of `problems/`."""

from __future__ import annotations

import importlib.util
import sys
import tomllib
from pathlib import Path

from btmg_oc.errors import BtmgError
from btmg_oc.resources import data_dir
from btmg_oc.tasks.base import Task
from btmg_oc.tasks.robot_setup import split_task_spec, with_robot


def available_tasks() -> list[str]:
    """Names of the folders of `problems/` that hold a `task.py`."""
    root = data_dir("problems")
    return sorted(p.name for p in root.iterdir() if (p / "task.py").is_file())


def _import_file(module_name: str, path: Path):
    """Import the file `path` as module `module_name` (once: later calls get the same module).
    Registered in `sys.modules` so that pickling and dataclasses find it."""
    module = sys.modules.get(module_name)
    if module is None:
        spec = importlib.util.spec_from_file_location(module_name, path)
        if spec is None or spec.loader is None:
            raise BtmgError(f"{path}: cannot be imported as Python")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        try:
            spec.loader.exec_module(module)
        except Exception:
            del sys.modules[module_name]
            raise
    return module


def load_sibling(task_file: str | Path, name: str):
    """Import `<name>.py` from the folder of a task's `task.py` (pass its `__file__`): task
    folders are loaded by path, not as packages, so a plain relative import cannot reach a
    helper module beside `task.py`."""
    folder = Path(task_file).resolve().parent
    path = folder / f"{name}.py"
    if not path.is_file():
        raise BtmgError(f"problems/{folder.name}: no module {name}.py beside task.py")
    return _import_file(f"btmg_oc_problems.{folder.name}_{name}", path)


def get_task(name: str) -> Task:
    """Load `problems/<name>/`: its `task.py` (module attribute `TASK`, a Task subclass) with
    the settings of its `config.toml`. `name` may carry a robot, `TASK@ROBOT` ("push@panda"):
    the task then runs on that robot (its `[robots.<ROBOT>]` table). Each call builds a new
    task object."""
    name, robot = split_task_spec(name)
    tasks = available_tasks()
    if name not in tasks:
        raise BtmgError(f"task: expected one of {tasks}, got {name!r}")
    directory = data_dir("problems") / name
    try:
        config = tomllib.loads((directory / "config.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise BtmgError(f"problems/{name}/config.toml: cannot read it: {exc}") from None
    module = _import_file(f"btmg_oc_problems.{name}", directory / "task.py")
    cls = getattr(module, "TASK", None)
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise BtmgError(f"problems/{name}/task.py: expected a module attribute TASK naming a Task subclass")
    return cls(with_robot(config, robot), directory)
