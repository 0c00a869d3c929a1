"""Find and load the tasks of `problems/`."""

from __future__ import annotations

import importlib.util
import sys
import tomllib

from btmg_oc.errors import BtmgError
from btmg_oc.resources import data_dir
from btmg_oc.tasks.base import Task


def available_tasks() -> list[str]:
    """Names of the folders of `problems/` that hold a `task.py`."""
    root = data_dir("problems")
    return sorted(p.name for p in root.iterdir() if (p / "task.py").is_file())


def get_task(name: str) -> Task:
    """Load `problems/<name>/`: its `task.py` (module attribute `TASK`, a Task subclass) with
    the settings of its `config.toml`. Each call builds a new task object."""
    tasks = available_tasks()
    if name not in tasks:
        raise BtmgError(f"task: expected one of {tasks}, got {name!r}")
    directory = data_dir("problems") / name
    try:
        config = tomllib.loads((directory / "config.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise BtmgError(f"problems/{name}/config.toml: cannot read it: {exc}") from None
    module_name = f"btmg_oc_problems.{name}"
    module = sys.modules.get(module_name)
    if module is None:
        spec = importlib.util.spec_from_file_location(module_name, directory / "task.py")
        module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
        sys.modules[module_name] = module  # so that pickling and dataclasses find it
        try:
            spec.loader.exec_module(module)  # type: ignore[union-attr]
        except Exception:
            del sys.modules[module_name]
            raise
    cls = getattr(module, "TASK", None)
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise BtmgError(f"problems/{name}/task.py: expected a module attribute TASK naming a Task subclass")
    return cls(config, directory)
