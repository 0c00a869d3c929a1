"""What a task is, as one value: its name, the robot it runs on and where it came from.

`Task.identity` gives it; its string form is the task's spec ("push@panda"; "push" on the
task's default robot). Campaigns, study attributes, datasets, model headers, study folders
and records carry it (`TaskId.to_record`); the bare `name` is for display only.

Where a task came from (`source`):

- "shipped": the package's own `problems/<name>`;
- "folder": a task folder of the user's (`location`: the folder's path when it was loaded);
- "entry_point": an installed plugin's `btmg_oc.tasks` entry point (`location`: its name);
- "class": a `Task` object built directly (`location`: "module:qualname" of its class);
- None: not recorded (a file written before identities were): looked up by name.

A file's record is read back by `btmg_oc.tasks.registry.resolve_task`, which looks the task
up by name among the sources the user enabled and never imports from a path in the file.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from btmg_oc.errors import BtmgError
from btmg_oc.tasks.robot_setup import split_task_spec, task_spec

TASK_SOURCES = ("shipped", "folder", "entry_point", "class")
# The characters a task or robot name may hold in a record: a name is looked up, never a path.
_NAME_FORBIDDEN = ("/", "\\", "\x00")


def _check_name(value: object, field: str) -> str:
    if not isinstance(value, str) or not value or any(c in value for c in _NAME_FORBIDDEN) or value in (".", ".."):
        raise BtmgError(f"{field}: expected a task or robot name (no path separators), got {value!r}")
    return value


@dataclass(frozen=True)
class TaskId:
    """One task on one robot from one source. `robot` None: the task's default robot (its
    first [robots.*] table); `location`: the folder (source "folder"), the entry point's name
    ("entry_point"), "module:qualname" ("class"), None otherwise."""

    name: str
    robot: str | None = None
    source: str | None = "shipped"
    location: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not (self.robot is None or isinstance(self.robot, str)):
            raise BtmgError(f"task: expected a name and a robot name (or None), got {self.name!r}, {self.robot!r}")
        if self.source is not None and self.source not in TASK_SOURCES:
            raise BtmgError(f"task source: expected one of {', '.join(TASK_SOURCES)} or None, got {self.source!r}")
        if self.location is not None and not isinstance(self.location, str):
            raise BtmgError(f"task location: expected a string or None, got {self.location!r}")

    @property
    def spec(self) -> str:
        """ "push@panda", or "push" on the default robot: what `get_task` takes."""
        return task_spec(self.name, self.robot)

    def __str__(self) -> str:
        return self.spec

    def describe(self) -> str:
        """The spec with where it came from, for messages: "shelf@panda (folder /home/me/tasks/shelf)"."""
        if self.source is None:
            return self.spec
        return f"{self.spec} ({self.source}{'' if self.location is None else ' ' + self.location})"

    def to_record(self) -> dict[str, str | None]:
        """{"spec", "source", "location"}: what a file keeps (JSON)."""
        return {"spec": self.spec, "source": self.source, "location": self.location}

    @classmethod
    def from_spec(cls, spec: str, source: str | None = None, location: str | None = None) -> TaskId:
        """The identity of `spec` ("push@panda") from `source` (None: not recorded)."""
        name, robot = split_task_spec(spec)
        _check_name(name, "task")  # a record names a task, never a path to import from
        if robot is not None:
            _check_name(robot, "robot")
        return cls(name, robot, source, location)

    @classmethod
    def from_record(cls, record: object, where: str = "task") -> TaskId:
        """The identity a file kept: a `to_record` mapping, or a bare spec string (a file
        written before identities were: source None)."""
        if isinstance(record, TaskId):
            return record
        if isinstance(record, str):
            return cls.from_spec(record, None)
        if not isinstance(record, Mapping) or not isinstance(record.get("spec"), str):
            raise BtmgError(f"{where}: expected a task record {{spec, source, location}} or a spec, got {record!r}")
        try:
            return cls.from_spec(record["spec"], record.get("source"), record.get("location"))
        except BtmgError as exc:
            raise BtmgError(f"{where}: {exc}") from None
