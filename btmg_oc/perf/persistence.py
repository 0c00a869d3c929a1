"""Save and load fitted models (PerF, the baselines, a `MethodSet` of them): files of data,
never code.

A model file (format "btmg-oc model v2") has three parts:

    BTMGOC-MODEL             the magic line (the old v1 files start with it too)
    {"format": ...}          one line of JSON: the header (see `read_header`)
    PK...                    the fitted object in skops' format: a zip of a JSON schema and .npy arrays

Loading runs no code from the file. The header is JSON. Before skops builds anything, every
type the archive names, and every kind of skops node, is checked against the allow-lists
`TRUSTED_TYPES` and `TRUSTED_NODES`; a file naming anything else is refused, with the name.
skops then rebuilds the objects with `cls.__new__` and `__setstate__` (only the trusted
classes) and reads the arrays with `allow_pickle=False`. The old v1 files (the magic line, then
a pickle) are recognised by their first byte and refused without being unpickled.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import sklearn

from btmg_oc import __version__
from btmg_oc.errors import BtmgError
from btmg_oc.files import atomic_open

FORMAT = "btmg-oc model v2"
_MAGIC = b"BTMGOC-MODEL\n"
_PICKLE_PROTO = b"\x80"  # the first byte of a pickle of protocol 2 or later: what v1 files hold
_MAX_HEADER = 1 << 20  # bytes: the header line is a few hundred; more means not a model file

# The types a model file may hold: btmg-oc's fitted objects and what they are made of. Each name
# is `module.class` as skops writes it (the defining module, private ones included). A new
# kind of fitted object (a kernel, an estimator) must be added here to be saved and loaded.
TRUSTED_TYPES: frozenset[str] = frozenset(
    {
        "btmg_oc.perf.methods.MethodSet",
        "btmg_oc.perf.perf.PerF",
        "btmg_oc.perf.perfk.PerFK",
        "btmg_oc.perf.baselines.Direct",
        "btmg_oc.perf.baselines.NearestNeighbor",
        "btmg_oc.perf.baselines.SinglePolicy",
        "btmg_oc.perf.models.RewardGP",
        "btmg_oc.perf.models.FeasibilitySVM",
        "sklearn.gaussian_process._gpr.GaussianProcessRegressor",
        "sklearn.gaussian_process.kernels.ConstantKernel",
        "sklearn.gaussian_process.kernels.Matern",
        "sklearn.gaussian_process.kernels.RBF",
        "sklearn.gaussian_process.kernels.WhiteKernel",
        "sklearn.gaussian_process.kernels.Product",
        "sklearn.gaussian_process.kernels.Sum",
        "sklearn.svm._classes.SVC",
        "numpy.ndarray",
        "numpy.float64",
        "numpy.int64",
        "numpy.random.mtrand.RandomState",  # the GP's random generator (its state: arrays and numbers)
        "builtins.dict",
        "builtins.list",
        "builtins.tuple",
        "builtins.str",
        "builtins.int",
        "builtins.float",
        "builtins.bool",
    }
)
# The kinds of skops node a model file may hold: containers, JSON values, arrays, objects
# rebuilt from their state, a random state and dict key types. Not those that call a
# constructor with arguments from the file or fetch a function or method by name
# (ConstructorFromReduceNode, ReduceNode, FunctionNode, MethodNode, PartialNode, ...).
TRUSTED_NODES: frozenset[str] = frozenset(
    {"DictNode", "ListNode", "TupleNode", "JsonNode", "NdArrayNode", "ObjectNode", "RandomStateNode", "TypeNode"}
)


def save_model(model: object, path: str | Path) -> Path:
    """Write a fitted model (it must have `task_`: a PerF, a baseline or a `MethodSet`) to
    `path`, atomically: a failed write leaves the old file as it was."""
    # Imported here: skops lists every scikit-learn estimator on import (seconds), which only
    # reading or writing a model file should cost.
    import skops
    import skops.io

    task = getattr(model, "task_", None)
    if task is None:
        raise BtmgError(f"model: expected a fitted btmg-oc model (with task_), got {type(model).__name__}")
    path = Path(path)
    if not path.parent.exists():
        raise BtmgError(f"path: the folder {str(path.parent)!r} does not exist")
    try:
        payload = skops.io.dumps(model)
    except Exception as exc:  # skops raises several types for an object it cannot store
        raise BtmgError(f"model: a {type(model).__name__} cannot be saved ({_one_line(exc)})") from None
    untrusted = _untrusted(_schema(payload))
    if untrusted:  # it could not be loaded back: refuse it now, not when it is needed
        raise BtmgError(
            f"model: a {type(model).__name__} holds {', '.join(untrusted)}, which a model file may not hold "
            "(btmg_oc.perf.persistence.TRUSTED_TYPES lists what it may)"
        )
    header = {
        "format": FORMAT,
        "class": type(model).__name__,
        "task": task,
        # where the task came from ({spec, source, location}); `resolve_task` reads it by name
        "task_id": getattr(model, "task_id_", None),
        "spaces": _spaces(model),
        "methods": list(model.models) if isinstance(getattr(model, "models", None), dict) else None,
        "versions": {
            "btmg-oc": __version__,
            "scikit-learn": sklearn.__version__,
            "skops": skops.__version__,
            "numpy": np.__version__,
        },
        "payload": {"encoding": "skops", "bytes": len(payload), "sha256": hashlib.sha256(payload).hexdigest()},
    }
    with atomic_open(path, "wb") as f:
        f.write(_MAGIC)
        f.write(json.dumps(header, sort_keys=True).encode() + b"\n")
        f.write(payload)
    return path


def read_header(path: str | Path) -> dict:
    """The header of a model file, read without loading the model: `format` ("btmg-oc model
    v2"), `class` (e.g. "MethodSet"), `task` (its spec), `task_id` (the task's identity record
    {spec, source, location}; None in a file written before it), `spaces` ({"variation": [...], "theta": [...]},
    each entry {"name", "lower", "upper"} in the task's units; None for a set without
    methods), `methods` (a `MethodSet`'s method names, else None), `versions` (of btmg-oc,
    scikit-learn, skops and NumPy that wrote it) and `payload` (encoding, size in bytes,
    SHA-256). An old v1 file or any other gives `BtmgError` naming it."""
    return _read(Path(path))[0]


def load_model(path: str | Path, task: str | None = None, expected: type | tuple[type, ...] | None = None) -> object:
    """Read a model written by `save_model`; `task` (if given) must match the model's task and
    `expected` (if given, a class or classes) the kind of object the file holds. Anything but
    such a file (an old v1 file, a damaged one, one naming a type outside `TRUSTED_TYPES`)
    gives `BtmgError` naming it, with nothing in it run."""
    import skops.io  # here, not at the top: see save_model

    path = Path(path)
    header, payload = _read(path)
    name = f"model {str(path)!r}"
    if task is not None and header["task"] != task:
        raise BtmgError(f"{name}: fitted for task {header['task']!r}, not {task!r}")
    try:
        schema = _schema(payload)
        untrusted = _untrusted(schema)
    except Exception as exc:  # a damaged archive or schema raises many types
        raise BtmgError(f"{name}: corrupted ({_one_line(exc)})") from None
    if untrusted:
        raise BtmgError(
            f"{name}: refers to {', '.join(untrusted)}, which a model file may not hold; "
            "refused without loading it (a hostile or foreign file)"
        )
    try:
        model = skops.io.loads(payload, trusted=sorted(TRUSTED_TYPES))
    except BtmgError as exc:  # raised by a model's own __setstate__: say which file
        raise BtmgError(f"{name}: {exc}") from None
    except Exception as exc:  # skops and the rebuilt objects raise many types for damaged data
        raise BtmgError(f"{name}: corrupted ({_one_line(exc)})") from None
    if type(model).__name__ != header["class"]:
        raise BtmgError(
            f"{name}: corrupted (the header names a {header['class']}, the file holds a {type(model).__name__})"
        )
    if (
        getattr(model, "task_", None) != header["task"]
        or getattr(model, "task_id_", None) != header.get("task_id")
        or _spaces(model) != header["spaces"]
    ):
        raise BtmgError(f"{name}: corrupted (the header's task or spaces differ from the model's)")
    if expected is not None:
        kinds = expected if isinstance(expected, tuple) else (expected,)
        if not isinstance(model, kinds):
            names = " or ".join(k.__name__ for k in kinds)
            raise BtmgError(f"{name}: holds a {type(model).__name__}, expected a {names}")
    return model


def _read(path: Path) -> tuple[dict, bytes]:
    """(header, payload) of the model file `path`, both checked: the magic line, the format,
    the header's fields and the payload's size and checksum. Nothing is unpickled or loaded."""
    if not path.is_file():
        raise BtmgError(f"model: no such file {str(path)!r}")
    name = f"model {str(path)!r}"
    with path.open("rb") as f:
        if f.read(len(_MAGIC)) != _MAGIC:
            raise BtmgError(f"{name}: not a btmg-oc model file")
        line = f.readline(_MAX_HEADER)
        if line.startswith(_PICKLE_PROTO):
            raise BtmgError(
                f"{name}: an old btmg-oc model file (pickle, format v1), which this version does not load because "
                "unpickling can run code; fit it again with `btmg-oc fit`"
            )
        payload = f.read()
    try:
        header = json.loads(line)
    except ValueError:  # JSONDecodeError and UnicodeDecodeError
        header = None
    if not line.endswith(b"\n") or not isinstance(header, dict):
        raise BtmgError(f"{name}: corrupted (expected a JSON header on the second line)")
    if header.get("format") != FORMAT:
        raise BtmgError(f"{name}: format {header.get('format')!r}, expected {FORMAT!r}")
    meta = header.get("payload")
    if not (
        isinstance(header.get("class"), str)
        and isinstance(header.get("task"), str)
        and isinstance(meta, dict)
        and meta.get("encoding") == "skops"
        and isinstance(meta.get("bytes"), int)
        and isinstance(meta.get("sha256"), str)
    ):
        raise BtmgError(f"{name}: corrupted (the header lacks its class, task or payload fields)")
    if len(payload) != meta["bytes"]:
        raise BtmgError(f"{name}: corrupted (the model data is {len(payload)} bytes, the header says {meta['bytes']})")
    if hashlib.sha256(payload).hexdigest() != meta["sha256"]:
        raise BtmgError(f"{name}: corrupted (the model data does not match the header's SHA-256)")
    return header, payload


def _schema(payload: bytes) -> dict:
    """The JSON schema of a skops archive (zip member schema.json), parsed as data."""
    with zipfile.ZipFile(io.BytesIO(payload)) as archive:
        schema = json.loads(archive.read("schema.json"))
    if not isinstance(schema, dict):
        raise ValueError("schema.json: expected a JSON object")
    return schema


def _nodes(schema: dict) -> Iterator[dict]:
    """Every node of a skops schema: each JSON object, at any depth, with a "__loader__" key
    (skops builds its objects from those only). Iterative: a deep file raises no RecursionError."""
    stack: list[object] = [schema]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            if "__loader__" in item:
                yield item
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)


def _untrusted(schema: dict) -> list[str]:
    """The types and node kinds of a skops schema outside `TRUSTED_TYPES` / `TRUSTED_NODES`,
    sorted (empty: all trusted)."""
    found = set()
    for node in _nodes(schema):
        loader, module, cls = node.get("__loader__"), node.get("__module__"), node.get("__class__")
        if not (isinstance(loader, str) and isinstance(module, str) and isinstance(cls, str)):
            raise ValueError("schema.json: a node without a string __loader__, __module__ and __class__")
        if f"{module}.{cls}" not in TRUSTED_TYPES:
            found.add(f"{module}.{cls}")
        if loader not in TRUSTED_NODES:
            found.add(f"a skops {loader} (for {module}.{cls})")
    return sorted(found)


def _spaces(model: object) -> dict | None:
    """The task's spaces a model was fitted on, as JSON data: {"variation": [...], "theta":
    [...]}, each entry {"name", "lower", "upper"} (the task's units); a `MethodSet` gives its
    methods' (they share one dataset), None where it holds none."""
    models = getattr(model, "models", None)
    if isinstance(models, dict):
        model = next(iter(models.values()), None)
    if model is None or not hasattr(model, "theta_names_"):
        return None

    def space(names, bounds) -> list[dict]:
        return [{"name": n, "lower": float(lo), "upper": float(hi)} for n, (lo, hi) in zip(names, bounds)]

    return {
        "variation": space(model.variation_names_, model.variation_bounds_),
        "theta": space(model.theta_names_, model.theta_bounds_),
    }


def _one_line(exc: BaseException) -> str:
    """`Type: message` of an exception on one line, at most 200 characters (the CLI prints one line)."""
    text = " ".join(f"{type(exc).__name__}: {exc}".split())
    return text if len(text) <= 200 else text[:197] + "..."
