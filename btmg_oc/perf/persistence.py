"""Save and load fitted models (PerF, the baselines, a `MethodSet` of them): files of data,
never code.

A model file (format "btmg-oc model v3") has three parts:

    BTMGOC-MODEL             the magic line (the old v1 and v2 files start with it too)
    {"format": ...}          one line of JSON: the header (see `read_header`)
    PK...                    the fitted object: a zip of `state.json` (deflated) and arrays
                             `arrays/N.npy` (stored)

`state.json` is a tree of JSON nodes: JSON values as they are, and objects tagged by `kind`:
`list`, `tuple`, `dict` (keys and values), `float` (NaN and infinities), `array` (the index of
an `.npy` member; with `lower`, the member holds the lower triangle of a square array whose
strict upper triangle is zero, as a GP's Cholesky factor, rebuilt in its memory order),
`scalar` (a NumPy scalar of an allowed dtype), `random_state` (a NumPy `RandomState`'s state),
`object` (a class of `TRUSTED_TYPES` and its `__getstate__`) and `ref` (an object or array
stored once and shared, as fitted models share their GP).

Loading runs no code from the file. Every class the tree names is checked against the
allow-list `TRUSTED_TYPES` before anything is built, and a class is found in a table made
from that list, never by a name from the file. Objects are rebuilt with `cls.__new__` and
`__setstate__`; arrays are read with `allow_pickle=False`. The old v1 files (a pickle) and v2
files (skops) are refused without being read.
skops, which v2 used, cost every `query` about 7.6 s of imports (torch among them) on the
2-core development machine.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import io
import json
import math
import zipfile
from pathlib import Path

import numpy as np

from btmg_oc import __version__
from btmg_oc.errors import BtmgError
from btmg_oc.files import atomic_open
from btmg_oc.limits import MAX_MODEL_UNPACKED_BYTES
from btmg_oc.perf.methods import FITTED_TYPES, METHOD_NAMES, METHODS, MethodSet, method_spec

FORMAT = "btmg-oc model v3"
_ENCODING = "btmg-oc state v1"
_MAGIC = b"BTMGOC-MODEL\n"
_PICKLE_PROTO = b"\x80"  # the first byte of a pickle of protocol 2 or later: what v1 files hold
_MAX_HEADER = 1 << 20  # bytes: the header line is a few hundred; more means not a model file
# Nesting of the state tree: a MethodSet's deepest kernel is about 12 levels down; a deeper
# file is refused before it could exhaust the interpreter's stack.
_MAX_DEPTH = 64


def _sklearn_version() -> str:
    """The installed scikit-learn's version, read without importing it (seconds): the header
    and the method checks before a load need no estimator."""
    return importlib.metadata.version("scikit-learn")


# The classes a model file may rebuild: each registered method's fitted classes and the
# `MethodSet` holding them, from the method registry (`MethodSpec.fitted_types`), each
# `module.class` of its defining module (private ones included). A new kind of fitted object
# (a kernel, an estimator) is added to its method's entry there.
TRUSTED_TYPES: frozenset[str] = FITTED_TYPES
# NumPy scalars (a fitted estimator keeps some numbers as these) and arrays may have these dtypes.
_DTYPES = frozenset({"float64", "float32", "int64", "int32", "bool", "uint32"})


def save_model(model: object, path: str | Path) -> Path:
    """Write a fitted model (it must have `task_`: a PerF, a baseline or a `MethodSet`) to
    `path`, atomically: a failed write leaves the old file as it was. The same model gives the
    same bytes."""
    task = getattr(model, "task_", None)
    if task is None:
        raise BtmgError(f"model: expected a fitted btmg-oc model (with task_), got {type(model).__name__}")
    path = Path(path)
    if not path.parent.exists():
        raise BtmgError(f"path: the folder {str(path.parent)!r} does not exist")
    encoder = _Encoder()
    state = encoder.node(model, 0)
    if encoder.refused:  # it could not be loaded back: refuse it now, not when it is needed
        raise BtmgError(
            f"model: a {type(model).__name__} holds {', '.join(sorted(encoder.refused))}, which a model file may not "
            "hold (btmg_oc.perf.persistence.TRUSTED_TYPES lists the classes it may)"
        )
    payload = _archive(state, encoder.arrays)
    header = {
        "format": FORMAT,
        "class": type(model).__name__,
        "task": task,
        # where the task came from ({spec, source, location}); `resolve_task` reads it by name
        "task_id": getattr(model, "task_id_", None),
        "spaces": _spaces(model),
        "methods": list(model.models) if isinstance(getattr(model, "models", None), dict) else None,
        "versions": {"btmg-oc": __version__, "scikit-learn": _sklearn_version(), "numpy": np.__version__},
        "payload": {"encoding": _ENCODING, "bytes": len(payload), "sha256": hashlib.sha256(payload).hexdigest()},
    }
    with atomic_open(path, "wb") as f:
        f.write(_MAGIC)
        f.write(json.dumps(header, sort_keys=True).encode() + b"\n")
        f.write(payload)
    return path


def read_header(path: str | Path) -> dict:
    """The header of a model file, read without loading the model: `format` ("btmg-oc model
    v3"), `class` (e.g. "MethodSet"), `task` (its spec), `task_id` (the task's identity record
    {spec, source, location}; None in a file written before it), `spaces` ({"variation": [...], "theta": [...]},
    each entry {"name", "lower", "upper"} in the task's units; None for a set without
    methods), `methods` (a `MethodSet`'s method names, else None), `versions` (of btmg-oc,
    scikit-learn and NumPy that wrote it) and `payload` (encoding, size in bytes,
    SHA-256). An old v1 or v2 file or any other gives `BtmgError` naming it."""
    return _read(Path(path))[0]


def load_model(
    path: str | Path,
    task: str | None = None,
    expected: type | tuple[type, ...] | None = None,
    methods: list[str] | tuple[str, ...] | None = None,
) -> object:
    """Read a model written by `save_model`; `task` (if given) must match the model's task and
    `expected` (if given, a class or classes) the kind of object the file holds. `methods`
    (a `MethodSet` file only): build only these of its methods, the others left out of the set
    it returns (a query of one method then imports what that method needs, no more). Anything but
    such a file (an old v1 or v2 file, a damaged one, one naming a class outside
    `TRUSTED_TYPES`, one written with another scikit-learn) gives `BtmgError` naming it, with
    nothing in it run."""
    path = Path(path)
    header, payload = _read(path)
    name = f"model {str(path)!r}"
    if task is not None and header["task"] != task:
        raise BtmgError(f"{name}: fitted for task {header['task']!r}, not {task!r}")
    written = (header.get("versions") or {}).get("scikit-learn")
    if written != _sklearn_version():  # its estimators' private state may differ between versions
        raise BtmgError(
            f"{name}: written with scikit-learn {written}, this is {_sklearn_version()}; "
            "fit it again with `btmg-oc fit` (or install that version)"
        )
    try:
        state, arrays = _unarchive(payload)
        untrusted = _untrusted(state)
    except BtmgError as exc:
        raise BtmgError(f"{name}: {exc}") from None
    except Exception as exc:  # a damaged archive, JSON or array raises many types
        raise BtmgError(f"{name}: corrupted ({_one_line(exc)})") from None
    if untrusted:
        raise BtmgError(
            f"{name}: refers to {', '.join(untrusted)}, which a model file may not hold; "
            "refused without loading it (a hostile or foreign file)"
        )
    try:
        index = None
        if methods is not None:
            index, state = _ids(state), _only_methods(state, methods)
        model = _Decoder(arrays, index).node(state, 0)
    except BtmgError as exc:  # raised by a model's own __setstate__: say which file
        raise BtmgError(f"{name}: {exc}") from None
    except Exception as exc:  # the rebuilt objects raise many types for damaged data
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
        raise BtmgError(
            f"{name}: format {header.get('format')!r}, expected {FORMAT!r}"
            + ("; fit it again with `btmg-oc fit`" if header.get("format") == "btmg-oc model v2" else "")
        )
    meta = header.get("payload")
    if not (
        isinstance(header.get("class"), str)
        and isinstance(header.get("task"), str)
        and isinstance(meta, dict)
        and meta.get("encoding") == _ENCODING
        and isinstance(meta.get("bytes"), int)
        and isinstance(meta.get("sha256"), str)
    ):
        raise BtmgError(f"{name}: corrupted (the header lacks its class, task or payload fields)")
    if len(payload) != meta["bytes"]:
        raise BtmgError(f"{name}: corrupted (the model data is {len(payload)} bytes, the header says {meta['bytes']})")
    if hashlib.sha256(payload).hexdigest() != meta["sha256"]:
        raise BtmgError(f"{name}: corrupted (the model data does not match the header's SHA-256)")
    return header, payload


class _Encoder:
    """Turns a fitted object into a state tree (see the module docstring), collecting its
    arrays and the classes it may not hold (`refused`)."""

    def __init__(self) -> None:
        self.arrays: list[np.ndarray] = []
        self.refused: set[str] = set()
        self._seen: dict[int, tuple[int, object]] = {}  # id(obj) -> (ref number, obj kept alive)

    def node(self, value: object, depth: int) -> object:
        if depth > _MAX_DEPTH:
            raise BtmgError(f"model: nested deeper than {_MAX_DEPTH} levels, which a model file may not be")
        if isinstance(value, np.generic):  # before float: np.float64 is a float, and stays a np.float64
            if value.dtype.name not in _DTYPES:
                self.refused.add(f"a NumPy {value.dtype.name} scalar")
            return {"kind": "scalar", "dtype": value.dtype.name, "value": self.node(value.item(), depth + 1)}
        if value is None or isinstance(value, (bool, int, str)):
            return value
        if isinstance(value, float):
            return value if math.isfinite(value) else {"kind": "float", "value": repr(value)}
        if isinstance(value, (list, tuple)):
            items = [self.node(v, depth + 1) for v in value]
            return {"kind": "list" if isinstance(value, list) else "tuple", "items": items}
        if isinstance(value, dict):
            keys = [self.node(k, depth + 1) for k in value]
            return {"kind": "dict", "keys": keys, "values": [self.node(v, depth + 1) for v in value.values()]}
        if id(value) in self._seen:
            return {"kind": "ref", "id": self._seen[id(value)][0]}
        ref = len(self._seen)
        self._seen[id(value)] = (ref, value)
        if isinstance(value, np.ndarray):
            if type(value) is not np.ndarray or value.dtype.name not in _DTYPES:
                self.refused.add(f"a NumPy {type(value).__name__} of {value.dtype.name}")
            packed = _packed_lower(value)
            self.arrays.append(value if packed is None else packed)
            node = {"kind": "array", "id": ref, "index": len(self.arrays) - 1}
            if packed is not None:  # a Cholesky factor: its lower triangle, half the bytes
                node["lower"] = {"n": value.shape[0], "order": "F" if np.isfortran(value) else "C"}
            return node
        if type(value) is np.random.RandomState:
            return {"kind": "random_state", "id": ref, "state": self.node(value.get_state(), depth + 1)}
        name = f"{type(value).__module__}.{type(value).__qualname__}"
        if name not in TRUSTED_TYPES:
            self.refused.add(name)
            return None
        return {"kind": "object", "id": ref, "type": name, "state": self.node(value.__getstate__(), depth + 1)}


def _ids(state: object) -> dict[int, dict]:
    """Every object and array node of a state tree by its id (iterative)."""
    found: dict[int, dict] = {}
    stack = [state]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            if item.get("kind") in ("object", "array", "random_state") and isinstance(item.get("id"), int):
                found.setdefault(item["id"], item)
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return found


def _only_methods(state: object, methods) -> object:
    """The state tree of a `MethodSet` with only `methods` in its `models` (a copy of the
    nodes it changes); `BtmgError` where the file holds no such set or lacks a method."""
    if not (isinstance(state, dict) and state.get("type") == "btmg_oc.perf.methods.MethodSet"):
        raise BtmgError("holds no set of fitted methods (written by `btmg-oc fit`)")
    fields = state["state"]
    keys = list(fields["keys"])
    models = fields["values"][keys.index("models")]
    fitted = models["keys"]
    missing = [m for m in methods if m not in fitted]
    if missing:
        raise BtmgError(f"method: expected one of the fitted methods {', '.join(map(str, fitted))}, got {missing[0]!r}")
    kept = [i for i, m in enumerate(fitted) if m in methods]
    only = {**models, "keys": [fitted[i] for i in kept], "values": [models["values"][i] for i in kept]}
    values = list(fields["values"])
    values[keys.index("models")] = only
    return {**state, "state": {**fields, "values": values}}


class _Decoder:
    """Rebuilds the object of a state tree whose classes are all trusted (`_untrusted` first).
    With `index` (every node by id, `_ids`), a reference to a node outside the tree decoded
    (a method left out by `load_model(methods=...)` that held it first) builds that node."""

    def __init__(self, arrays: list[np.ndarray], index: dict[int, dict] | None = None) -> None:
        self.arrays = arrays
        self._index = index or {}
        self._built: dict[int, object] = {}
        # Bytes the rebuilt arrays may hold in all (packed triangles grow to their square).
        self._room = MAX_MODEL_UNPACKED_BYTES - sum(a.nbytes for a in arrays)

    def node(self, node: object, depth: int) -> object:
        if depth > _MAX_DEPTH:
            raise BtmgError(f"corrupted (nested deeper than {_MAX_DEPTH} levels)")
        if node is None or isinstance(node, (bool, int, float, str)):
            return node
        if isinstance(node, list):
            raise ValueError("state.json: a bare JSON list (lists are tagged nodes)")
        kind = node["kind"]
        if kind == "float":
            if node["value"] not in ("nan", "inf", "-inf"):
                raise ValueError(f"state.json: float {node['value']!r}")
            return float(node["value"])
        if kind in ("list", "tuple"):
            items = [self.node(v, depth + 1) for v in node["items"]]
            return items if kind == "list" else tuple(items)
        if kind == "dict":
            if len(node["keys"]) != len(node["values"]):
                raise ValueError("state.json: a dict with more keys than values, or fewer")
            return {self.node(k, depth + 1): self.node(v, depth + 1) for k, v in zip(node["keys"], node["values"])}
        if kind == "scalar":
            if node["dtype"] not in _DTYPES:
                raise ValueError(f"state.json: a scalar of dtype {node['dtype']!r}")
            return np.dtype(node["dtype"]).type(self.node(node["value"], depth + 1))
        if kind == "ref":
            ref = node["id"]
            if ref not in self._built and ref in self._index:
                return self.node(self._index[ref], depth + 1)
            return self._built[ref]
        ref = node["id"]
        if not isinstance(ref, int) or ref in self._built:
            raise ValueError(f"state.json: object id {ref!r} repeated")
        if kind == "array":
            array = self.arrays[node["index"]]
            if "lower" in node:
                array = self._unpacked(array, node["lower"])
            self._built[ref] = array
        elif kind == "random_state":
            rng = self._built[ref] = np.random.RandomState()
            rng.set_state(self.node(node["state"], depth + 1))
        elif kind == "object":
            cls = _trusted_class(node["type"])
            obj = self._built[ref] = cls.__new__(cls)
            state = self.node(node["state"], depth + 1)
            if hasattr(obj, "__setstate__"):
                obj.__setstate__(state)
            else:
                obj.__dict__.update(state)
        else:
            raise ValueError(f"state.json: a node of kind {kind!r}")
        return self._built[ref]

    def _unpacked(self, packed: np.ndarray, shape: object) -> np.ndarray:
        """A packed triangle rebuilt, its growth counted against MAX_MODEL_UNPACKED_BYTES."""
        n = shape.get("n") if isinstance(shape, dict) else None
        if isinstance(n, int) and n > 0:
            self._room -= (n * n - packed.size) * packed.dtype.itemsize
            if self._room < 0:
                raise BtmgError(
                    f"unpacks to more than MAX_MODEL_UNPACKED_BYTES ({MAX_MODEL_UNPACKED_BYTES}, btmg_oc.limits) "
                    "once its packed triangles are rebuilt; refused"
                )
        return _unpacked_lower(packed, shape)


# Square arrays from this size on are checked for a zero upper triangle (the GP's Cholesky
# factor, n x n for n training points: 46 MB at n = 2400), and stored as their lower triangle.
_PACK_FROM = 64


def _packed_lower(array: np.ndarray) -> np.ndarray | None:
    """The lower triangle (row by row) of a square float array whose strict upper triangle is
    all +0.0, else None."""
    if array.ndim != 2 or array.shape[0] != array.shape[1] or array.shape[0] < _PACK_FROM:
        return None
    if array.dtype.kind != "f":
        return None
    n = array.shape[0]
    # Row by row (index arrays of the n^2 / 2 entries cost most of a save at n = 2400).
    rows = []
    for i in range(n):
        above = array[i, i + 1 :]
        if (above != 0).any() or np.signbit(above).any():  # exactly +0.0: -0.0 is not packed away
            return None
        rows.append(array[i, : i + 1])
    return np.concatenate(rows)


def _unpacked_lower(packed: np.ndarray, shape: object) -> np.ndarray:
    """The square array `_packed_lower` packed, in its memory order."""
    if not (isinstance(shape, dict) and isinstance(shape.get("n"), int) and shape.get("order") in ("C", "F")):
        raise ValueError(f"state.json: a packed triangle {shape!r}")
    n = shape["n"]
    if packed.ndim != 1 or n < 1 or packed.size != n * (n + 1) // 2:
        raise ValueError(f"state.json: a packed triangle of {packed.size} values for n = {n}")
    out = np.zeros((n, n), dtype=packed.dtype, order=shape["order"])
    start = 0
    for i in range(n):  # row by row, as `_packed_lower` wrote it
        out[i, : i + 1] = packed[start : start + i + 1]
        start += i + 1
    return out


def _trusted_class(name: str) -> type:
    """The class `name` of `TRUSTED_TYPES`, imported from the allow-list's own entry."""
    if name not in TRUSTED_TYPES:  # checked by _untrusted before; kept here for any other caller
        raise BtmgError(f"model: {name} is not a class a model file may hold")
    module, _, cls = name.rpartition(".")
    return getattr(importlib.import_module(module), cls)


def _untrusted(state: object) -> list[str]:
    """The classes and dtypes of a state tree outside `TRUSTED_TYPES` / the allowed dtypes,
    sorted (empty: all trusted). Iterative: a deep file raises no RecursionError."""
    found: set[str] = set()
    stack = [state]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            if item.get("kind") == "object" and item.get("type") not in TRUSTED_TYPES:
                found.add(str(item.get("type")))
            if item.get("kind") == "scalar" and item.get("dtype") not in _DTYPES:
                found.add(f"a NumPy {item.get('dtype')} scalar")
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return sorted(found)


# Fixed member dates: the same model gives the same file.
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def _archive(state: object, arrays: list[np.ndarray]) -> bytes:
    """The payload: a zip of state.json (deflated) and arrays/N.npy (stored: doubles barely
    deflate, and deflating a GP's factor took most of a `fit`'s saving time)."""
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        members = [("state.json", json.dumps(state, allow_nan=False).encode())]
        for i, array in enumerate(arrays):
            buffer = io.BytesIO()
            np.save(buffer, array, allow_pickle=False)
            members.append((f"arrays/{i}.npy", buffer.getvalue()))
        for name, data in members:
            method = zipfile.ZIP_DEFLATED if name == "state.json" else zipfile.ZIP_STORED
            archive.writestr(zipfile.ZipInfo(name, _ZIP_DATE), data, method)
    return out.getvalue()


def _unarchive(payload: bytes) -> tuple[object, list[np.ndarray]]:
    """(state tree, arrays) of a payload, read as data: JSON and `.npy` without pickles."""
    with zipfile.ZipFile(io.BytesIO(payload)) as archive:
        names = archive.namelist()
        n = len(names) - 1
        if names[:1] != ["state.json"] or names[1:] != [f"arrays/{i}.npy" for i in range(n)]:
            raise ValueError("expected state.json and arrays/0.npy ... in order")
        unpacked = sum(info.file_size for info in archive.infolist())
        if unpacked > MAX_MODEL_UNPACKED_BYTES:  # a deflate bomb, or a model past any fit's size
            raise BtmgError(
                f"unpacks to {unpacked} bytes, more than MAX_MODEL_UNPACKED_BYTES "
                f"({MAX_MODEL_UNPACKED_BYTES}, btmg_oc.limits); refused unread"
            )
        state = json.loads(archive.read("state.json"))
        arrays = [np.load(io.BytesIO(archive.read(f"arrays/{i}.npy")), allow_pickle=False) for i in range(n)]
    for array in arrays:
        if array.dtype.name not in _DTYPES:
            raise ValueError(f"an array of dtype {array.dtype.name}")
    return state, arrays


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


def check_query(path: str | Path, method: str, optimizer: str | None = None) -> dict:
    """The header of the model file `path` (`persistence.read_header`), once it is checked,
    without loading the model (seconds), that the file holds the fitted `method` and that a
    query of it may choose its `optimizer` (None: its own)."""
    header = read_header(path)
    fitted = header["methods"]
    if fitted is not None and method not in fitted:
        fittable = method in METHOD_NAMES and method_spec(method).fitted_on_campaign
        raise BtmgError(
            f"method: expected one of the fitted methods {', '.join(fitted)}, got {method!r}"
            + (f" (fit it with `btmg-oc fit STORAGE --method {method}`)" if fittable else "")
        )
    if optimizer is not None and not method_spec(method).optimizer:
        chosen = ", ".join(s.name for s in METHODS if s.optimizer)
        raise BtmgError(f"--optimizer: only for the PerF methods ({chosen}), not --method {method}")
    return header


def load_methods(path, task: str | None = None, methods: list[str] | tuple[str, ...] | None = None) -> MethodSet:
    """The `MethodSet` in a file written by `btmg-oc fit` (`save_model(fit_methods(...))`),
    with only `methods` of it where given (`load_model`); any other file, a single saved model
    included, gives `BtmgError` naming it."""
    return load_model(path, task, expected=MethodSet, methods=methods)
