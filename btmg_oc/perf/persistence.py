"""Save and load fitted models (PerF and the baselines) with a format version and the task."""

from __future__ import annotations

import pickle
from pathlib import Path

import sklearn

from btmg_oc.errors import BtmgError

FORMAT = "btmg-oc model v1"
_MAGIC = b"BTMGOC-MODEL\n"


def save_model(model: object, path: str | Path) -> Path:
    """Write a fitted model (it must have `task_`) to `path`."""
    task = getattr(model, "task_", None)
    if task is None:
        raise BtmgError(f"model: expected a fitted btmg-oc model (with task_), got {type(model).__name__}")
    path = Path(path)
    if not path.parent.exists():
        raise BtmgError(f"path: the folder {str(path.parent)!r} does not exist")
    header = {"format": FORMAT, "task": task, "class": type(model).__name__, "sklearn": sklearn.__version__}
    with path.open("wb") as f:
        f.write(_MAGIC)
        pickle.dump({"header": header, "model": model}, f, protocol=pickle.HIGHEST_PROTOCOL)
    return path


def load_model(path: str | Path, task: str | None = None, expected: type | tuple[type, ...] | None = None) -> object:
    """Read a model written by `save_model`; `task` (if given) must match the model's task and
    `expected` (if given, a class or classes) the kind of object the file holds."""
    path = Path(path)
    if not path.is_file():
        raise BtmgError(f"model: no such file {str(path)!r}")
    with path.open("rb") as f:
        if f.read(len(_MAGIC)) != _MAGIC:
            raise BtmgError(f"model {str(path)!r}: not a btmg-oc model file")
        try:
            payload = pickle.load(f)
            header, model = payload["header"], payload["model"]
        except Exception as exc:  # unpickling a damaged file raises many types
            raise BtmgError(f"model {str(path)!r}: corrupted ({type(exc).__name__}: {exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        found = header.get("format") if isinstance(header, dict) else None
        raise BtmgError(f"model {str(path)!r}: format {found!r}, expected {FORMAT!r}")
    if header.get("class") != type(model).__name__:
        raise BtmgError(
            f"model {str(path)!r}: corrupted (the header names a {header.get('class')}, "
            f"the file holds a {type(model).__name__})"
        )
    if expected is not None:
        kinds = expected if isinstance(expected, tuple) else (expected,)
        if not isinstance(model, kinds):
            names = " or ".join(k.__name__ for k in kinds)
            raise BtmgError(f"model {str(path)!r}: holds a {header['class']}, expected a {names}")
    if task is not None and header.get("task") != task:
        raise BtmgError(f"model {str(path)!r}: fitted for task {header.get('task')!r}, not {task!r}")
    return model
