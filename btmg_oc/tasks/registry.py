"""Find and load tasks: the shipped `problems/`, the user's own folders and installed plugins.

A task is found by name, in this order (the first match wins):

1. the folders given as `problems_dirs` (the CLI's `--problems-dir DIR`, repeatable);
2. the folders of the environment variable `BTMG_PROBLEMS` (`os.pathsep`-separated);
3. the entry points of group `btmg_oc.tasks` of the installed packages: each names a `Task`
   subclass (its config is the `config.toml` beside its module) or a callable returning a
   `Task`, e.g. in a plugin's pyproject.toml::

       [project.entry-points."btmg_oc.tasks"]
       sorting = "my_lab.sorting:SortingTask"

4. the shipped `problems/`.

A task folder holds `task.py` (a `Task` subclass: the module attribute `TASK`, or the one
`Task` subclass the module defines), `config.toml` and whatever else the task reads (its
`tree.xml`). A path to such a folder is accepted wherever a task name is.

Work sent to other processes (a campaign's workers) names its task by a `TaskRef`, which
each worker loads again; `task_ref(task)` makes one for any task object.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import os
import sys
import tomllib
import traceback
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from btmg_oc.errors import BtmgError
from btmg_oc.resources import data_dir
from btmg_oc.tasks.identity import TaskId
from btmg_oc.tasks.robot_setup import split_task_spec, with_robot

if TYPE_CHECKING:  # the task base (trees, motion generators) loads with the first task
    from btmg_oc.tasks.base import Task

PROBLEMS_ENV = "BTMG_PROBLEMS"
ENTRY_POINT_GROUP = "btmg_oc.tasks"
# The methods a Task subclass must define (`Task`'s abstract methods), as a message shows them.
_REQUIRED_FORMS = {
    "scene": "scene(self, variation, shift=None) returning a Scene",
    "tree": "tree(self, theta, variation) returning a BehaviorTree",
    "score": "score(self, episode, variation, shift) returning (reward, feasible, metrics)",
}
FOLDER_FORM = "a folder holding task.py (a Task subclass) and config.toml"


# ---------------------------------------------------------------- where tasks are


def _check_folder(path: object, field: str) -> Path:
    folder = Path(os.fspath(path)).expanduser()  # type: ignore[arg-type]
    if not folder.is_dir():
        raise BtmgError(f"{field} {str(path)!r}: no such folder; expected a folder of task folders")
    return folder.resolve()


def problem_folders(
    problems_dirs: Sequence[str | os.PathLike[str]] | str | os.PathLike[str] | None = None,
) -> list[Path]:
    """The folders searched for task folders, in order: `problems_dirs`, `BTMG_PROBLEMS`, then
    the shipped `problems/`. A folder that does not exist is refused by name."""
    if isinstance(problems_dirs, str | os.PathLike):
        problems_dirs = [problems_dirs]
    folders = [_check_folder(d, "problems_dirs") for d in problems_dirs or ()]
    for entry in os.environ.get(PROBLEMS_ENV, "").split(os.pathsep):
        if entry.strip():
            folders.append(_check_folder(entry.strip(), PROBLEMS_ENV))
    folders.append(data_dir("problems"))
    unique: list[Path] = []
    for folder in folders:
        if folder not in unique:
            unique.append(folder)
    return unique


def _folder_tasks(folders: list[Path]) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for root in folders:
        for child in sorted(root.iterdir()):
            if (child / "task.py").is_file() and child.name not in found:
                found[child.name] = child
    return found


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, ep)
    return found


def available_tasks(
    problems_dirs: Sequence[str | os.PathLike[str]] | str | os.PathLike[str] | None = None,
) -> list[str]:
    """Names of every task that `get_task` finds (folders with a `task.py` and entry points)."""
    folders = problem_folders(problems_dirs)
    return sorted(set(_folder_tasks(folders)) | set(_entry_points()))


# ---------------------------------------------------------------- importing task files


def _module_name(folder: Path) -> str:
    """The module name of a task folder's task.py: `btmg_oc_problems.<name>` for the shipped
    tasks, `btmg_oc_user_tasks.<name>_<hash of the path>` for the others (two folders of one
    name in different places stay two modules)."""
    folder = folder.resolve()
    if folder.parent == data_dir("problems").resolve():
        return f"btmg_oc_problems.{folder.name}"
    digest = hashlib.sha1(str(folder).encode()).hexdigest()[:8]
    return f"btmg_oc_user_tasks.{folder.name}_{digest}"


def _import_file(module_name: str, path: Path):
    """Import the file `path` as module `module_name` (once: later calls get the same module).
    Registered in `sys.modules` so that pickling and dataclasses find it. An exception raised
    by the file itself becomes a `BtmgError` naming the file and the line."""
    module = sys.modules.get(module_name)
    if module is None:
        spec = importlib.util.spec_from_file_location(module_name, path)
        if spec is None or spec.loader is None:
            raise BtmgError(f"{path}: cannot be imported as Python")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        try:
            spec.loader.exec_module(module)
        except BtmgError:
            del sys.modules[module_name]
            raise
        except Exception as exc:  # the user's code: say where, without a traceback
            del sys.modules[module_name]
            frames = [f for f in traceback.extract_tb(exc.__traceback__) if Path(f.filename) == path]
            line = getattr(exc, "lineno", None) if isinstance(exc, SyntaxError) else None
            if line is None and frames:
                line = frames[-1].lineno
            at = f", line {line}" if line else ""
            raise BtmgError(
                f"{path}{at}: importing it failed: {type(exc).__name__}: {exc}; expected a Python module "
                "defining a Task subclass"
            ) from None
    return module


def load_sibling(task_file: str | Path, name: str):
    """Import `<name>.py` from the folder of a task's `task.py` (pass its `__file__`): task
    folders are loaded by path, not as packages, so a plain relative import cannot reach a
    helper module beside `task.py`."""
    folder = Path(task_file).resolve().parent
    path = folder / f"{name}.py"
    if not path.is_file():
        raise BtmgError(f"{folder}: no module {name}.py beside task.py")
    return _import_file(f"{_module_name(folder)}_{name}", path)


def _task_class(module, path: Path) -> type[Task]:
    """The module's `TASK`, or the one Task subclass it defines."""
    from btmg_oc.tasks.base import Task

    cls = getattr(module, "TASK", None)
    if cls is None:
        own = [
            c
            for c in vars(module).values()
            if isinstance(c, type) and issubclass(c, Task) and c.__module__ == module.__name__
        ]
        if len(own) == 1:
            cls = own[0]
        elif len(own) > 1:
            names = ", ".join(sorted(c.__name__ for c in own))
            raise BtmgError(f"{path}: defines several Task subclasses ({names}); expected TASK = <the task's class>")
        else:
            raise BtmgError(
                f"{path}: no Task found; expected a subclass of btmg_oc.tasks.Task (and, if the module "
                "defines several, TASK = <the task's class>)"
            )
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise BtmgError(f"{path}: TASK = {cls!r}; expected TASK to name a subclass of btmg_oc.tasks.Task")
    return cls


def _check_methods(cls: type[Task], where: str) -> None:
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    if missing:
        forms = "; ".join(_REQUIRED_FORMS.get(m, m) for m in missing)
        raise BtmgError(f"{where}: {cls.__name__} does not define {', '.join(missing)}; expected {forms}")


def _read_config(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise BtmgError(f"{path}: no such file; expected the task's config.toml beside task.py") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise BtmgError(f"{path}: cannot read it as TOML: {exc}") from None


def _build(
    cls: type[Task], config: Mapping[str, object], directory: Path, name: str, where: str, robot: str | None = None
) -> Task:
    """An instance of `cls` on `robot` (None: the task's default robot); a class without a
    `name` takes the folder's (or entry point's)."""
    _check_methods(cls, where)
    task = cls.__new__(cls)
    if not cls.name:
        task.name = name  # before __init__, which reads the config under this name
    task.__init__(with_robot(config, robot), directory)  # type: ignore[misc]
    return task


def load_task_folder(directory: str | os.PathLike[str], robot: str | None = None) -> Task:
    """The task of a folder (`FOLDER_FORM`), wherever it is, on `robot` (None: its default)."""
    folder = Path(os.fspath(directory)).expanduser()
    if not folder.is_dir():
        raise BtmgError(f"task {str(directory)!r}: no such folder; expected {FOLDER_FORM}")
    folder = folder.resolve()
    path = folder / "task.py"
    if not path.is_file():
        raise BtmgError(f"{folder}: no task.py; expected {FOLDER_FORM}")
    config = _read_config(folder / "config.toml")
    module = _import_file(_module_name(folder), path)
    cls = _task_class(module, path)
    if cls.name and cls.name != folder.name:
        raise BtmgError(
            f"{path}: {cls.__name__}.name = {cls.name!r}, but the folder is {folder.name!r}; expected them equal "
            "(or no name: it is then the folder's)"
        )
    task = _build(cls, config, folder, folder.name, str(path), robot)
    shipped = folder.parent == data_dir("problems").resolve()  # found by name everywhere
    ref = TaskRef("shipped", folder.name, robot=robot) if shipped else TaskRef("folder", str(folder), robot=robot)
    task._btmg_ref = ref  # type: ignore[attr-defined]
    task._btmg_source = ("shipped", None) if shipped else ("folder", str(folder))  # type: ignore[attr-defined]
    return task


def _load_entry_point(ep: importlib.metadata.EntryPoint, robot: str | None = None) -> Task:
    from btmg_oc.tasks.base import Task

    where = f"entry point {ep.name!r} ({ENTRY_POINT_GROUP}: {ep.value})"
    try:
        obj = ep.load()
    except Exception as exc:
        raise BtmgError(f"{where}: cannot be loaded: {type(exc).__name__}: {exc}") from None
    if isinstance(obj, type) and issubclass(obj, Task):
        directory = Path(inspect.getfile(obj)).resolve().parent
        task = _build(obj, _read_config(directory / "config.toml"), directory, ep.name, where, robot)
    elif callable(obj) and not isinstance(obj, type):
        if robot is not None:
            raise BtmgError(f"{where}: a callable entry point builds its own task; expected no @ROBOT, got {robot!r}")
        task = obj()
        if not isinstance(task, Task):
            raise BtmgError(f"{where}: returned {task!r}; expected a Task subclass or a callable returning a Task")
    else:
        raise BtmgError(f"{where}: names {obj!r}; expected a Task subclass or a callable returning a Task")
    task._btmg_ref = TaskRef("entry_point", ep.name, robot=robot)  # type: ignore[attr-defined]
    task._btmg_source = ("entry_point", ep.name)  # type: ignore[attr-defined]
    return task


def get_task(
    name: str | os.PathLike[str] | Task,
    problems_dirs: Sequence[str | os.PathLike[str]] | str | os.PathLike[str] | None = None,
) -> Task:
    """The task called `name` (see the module doc for where it is looked for), or the task of
    the folder `name` when it is a path (it contains a path separator, or is a `Path`). A
    `Task` object is returned as it is. Each call by name builds a new task object. A name may
    carry a robot, `TASK@ROBOT` ("push@panda"): the task then runs on that robot (its
    `[robots.<ROBOT>]` table)."""
    from btmg_oc.tasks.base import Task

    if isinstance(name, Task):
        return name
    if isinstance(name, os.PathLike) or (isinstance(name, str) and ("/" in name or os.sep in name)):
        return load_task_folder(name)
    if not isinstance(name, str) or not name:
        raise BtmgError(f"task: expected a task name, a task folder or a Task object, got {name!r}")
    name, robot = split_task_spec(name)
    folders = problem_folders(problems_dirs)
    found = _folder_tasks(folders)
    shipped = folders[-1]
    if name in found and found[name].parent != shipped:  # the user's folders come before the plugins
        return load_task_folder(found[name], robot)
    points = _entry_points()
    if name in points:
        return _load_entry_point(points[name], robot)
    if name in found:
        return load_task_folder(found[name], robot)
    tasks = sorted(set(found) | set(points))
    searched = ", ".join(str(f) for f in folders)
    raise BtmgError(
        f"task: expected one of {', '.join(tasks)} (or a task folder), got {name!r}; searched {searched} "
        f"and the {ENTRY_POINT_GROUP} entry points (add folders with --problems-dir or {PROBLEMS_ENV})"
    )


# ---------------------------------------------------------------- tasks for other processes


@dataclass(frozen=True)
class TaskRef:
    """How another process (started by this one: never read from a file) loads a task again:
    kind "shipped" (value: the name of a task of the package's problems/), "folder" (value:
    the folder), "entry_point" (the entry point's name), "name" (looked up by `get_task`
    there) or "class" (value: "module:qualname" of an importable class, built from `config`
    and `directory`); `robot` the robot chosen (None: the task's default)."""

    kind: str
    value: str
    config: Mapping[str, object] | None = None
    directory: str | None = None
    robot: str | None = None

    def load(self) -> Task:
        if self.kind == "shipped":
            return load_task_folder(data_dir("problems") / self.value, self.robot)
        if self.kind == "folder":
            return load_task_folder(self.value, self.robot)
        if self.kind == "entry_point":
            points = _entry_points()
            if self.value not in points:
                raise BtmgError(f"task: no {ENTRY_POINT_GROUP} entry point {self.value!r} in this environment")
            return _load_entry_point(points[self.value], self.robot)
        if self.kind == "name":
            return get_task(self.value)
        module_name, _, qualname = self.value.partition(":")
        obj: object = importlib.import_module(module_name)
        for part in qualname.split("."):
            obj = getattr(obj, part)
        assert isinstance(obj, type) and issubclass(obj, Task)
        return obj(self.config or {}, Path(self.directory or "."))


def task_ref(task: str | Task, field: str = "task") -> TaskRef:
    """A `TaskRef` for `task` (a name or a task object) that another process can load.

    A task object not loaded by `get_task` is sent by its class, which must be importable
    there: a class defined in `__main__` (a notebook, an interactive session) is not; put it in
    a task folder (`load_task_folder`) or run in this process (executor "serial")."""
    from btmg_oc.tasks.base import Task

    if isinstance(task, str):
        return TaskRef("name", task)
    if not isinstance(task, Task):
        raise BtmgError(f"{field}: expected a task name or a Task object, got {task!r}")
    ref = getattr(task, "_btmg_ref", None)
    if isinstance(ref, TaskRef):
        return ref
    cls = type(task)
    if cls.__module__ in ("__main__", "__mp_main__") or "<locals>" in cls.__qualname__:
        raise BtmgError(
            f"{field}: {cls.__qualname__} is defined in {cls.__module__} and cannot be loaded in a worker "
            "process; expected a task folder (btmg_oc.tasks.load_task_folder) or executor='serial'"
        )
    return TaskRef("class", f"{cls.__module__}:{cls.__qualname__}", dict(task.config), str(task.directory))


# ---------------------------------------------------------------- tasks named by a file


def resolve_task(
    identity: TaskId | str | Mapping[str, object],
    problems_dirs: Sequence[str | os.PathLike[str]] | str | os.PathLike[str] | None = None,
    where: str = "task",
) -> Task:
    """The task a file names (a dataset's, a model's, a study's: a `TaskId`, its record or a
    bare spec), looked up by name among the sources the user enabled: the shipped problems/,
    `problems_dirs` (--problems-dir), `BTMG_PROBLEMS` and the entry points. Nothing is ever
    imported from a path the file holds: a recorded folder is only a hint for the message
    when no enabled folder has a task of that name. `where` names the file in messages."""
    task_id = TaskId.from_record(identity, where)
    name, robot = task_id.name, task_id.robot
    if task_id.source == "shipped":
        folder = data_dir("problems") / name
        if not (folder / "task.py").is_file():
            raise BtmgError(f"{where}: names the shipped task {name!r}, which this btmg-oc does not have")
        return load_task_folder(folder, robot)
    folders = problem_folders(problems_dirs)
    own = {n: f for n, f in _folder_tasks(folders[:-1]).items()}  # the user's folders, in order
    if task_id.source == "folder":
        if name in own:
            return load_task_folder(own[name], robot)
        recorded = Path(task_id.location) if task_id.location else None
        hint = f"{recorded.parent}" if recorded is not None else "DIR"
        searched = ", ".join(str(f) for f in folders[:-1]) or "none"
        raise BtmgError(
            f"{where}: its task {task_id.spec!r} came from the task folder "
            f"{str(recorded) if recorded else '(not recorded)'!r}, which is not among the enabled task folders "
            f"(enabled: {searched}); enable it with --problems-dir {hint} or {PROBLEMS_ENV}={hint}"
        )
    if task_id.source == "entry_point":
        points = _entry_points()
        if name in points:
            return _load_entry_point(points[name], robot)
        raise BtmgError(
            f"{where}: its task {task_id.spec!r} came from the {ENTRY_POINT_GROUP} entry point {task_id.location!r}, "
            "which no installed package provides here; install the plugin that defines it"
        )
    if task_id.source == "class":
        raise BtmgError(
            f"{where}: its task {task_id.spec!r} was a Task object of class {task_id.location}, which a file "
            "cannot load again; pass the task object itself (task=...) or put the task in a task folder"
        )
    return get_task(task_id.spec, problems_dirs)  # not recorded: by name (checked above: no path)


@contextlib.contextmanager
def problems_dirs_enabled(dirs: Sequence[str | Path] | None, field: str = "problems_dirs") -> Iterator[None]:
    """A context in which `BTMG_PROBLEMS` starts with `dirs` (each checked to be a folder), so
    that this process and the worker processes it starts find the tasks there; the variable is
    as before afterwards. `field` names the option in errors."""
    if not dirs:
        yield
        return
    for d in dirs:
        if not os.path.isdir(d):
            raise BtmgError(f"{field} {str(d)!r}: no such folder; expected a folder of task folders")
    before = os.environ.get(PROBLEMS_ENV)
    parts = [os.path.abspath(d) for d in dirs] + ([before] if before else [])
    os.environ[PROBLEMS_ENV] = os.pathsep.join(parts)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(PROBLEMS_ENV, None)
        else:
            os.environ[PROBLEMS_ENV] = before
