"""Typed node ports: declaration, literal parsing and `{blackboard_key}` references.

A node class declares its ports as a tuple of `Port`. In XML (and in Python) a port takes either
a literal, parsed once to the declared type when the tree is built, or a reference `{key}` to a
blackboard entry, read (and converted) each time the node asks for it. BehaviorTree.CPP's forms
are kept: `{key}` is a reference, `{=}` means "the key named like the port", `{@key}` reaches
the root blackboard from inside a SubTree, and vectors are written "x;y;z" (or "x,y,z").

All vectors are numpy float arrays, read-only, in the frame named by the port (`world` unless a
port says otherwise); units are SI and written in `Port.unit`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.rotations import matrix_to_rpy, rpy_to_matrix


class PortType(Enum):
    """The value types a port can declare."""

    FLOAT = "float"
    INT = "int"
    BOOL = "bool"
    STR = "str"
    VECTOR = "vector"  # floats, "x;y;z" or "x,y,z"
    DIRECTION = "direction"  # "x", "-y", ... or a unit 3-vector
    ROTATION = "rotation"  # "keep", "down" or roll;pitch;yaw (rad) -> 3x3 matrix or None


class PortDirection(Enum):
    """Whether the node reads the port (input) or writes it (output, a blackboard key)."""

    INPUT = "input"
    OUTPUT = "output"


class _Required:
    """Marker for a port without default; a single instance, `REQUIRED`."""

    _instance: _Required | None = None

    def __new__(cls) -> _Required:
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED = _Required()

# Rotation of a tool pointing straight down: tcp z along world -z and tcp x along world -x (a
# half turn about world y). That is the iiwa's tool orientation with J7 = 0 in its ready
# posture, so "down" needs no turn of the last joint (a half turn about x would need 180 deg
# of J7, beyond its 175 deg limit).
ROTATION_DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
ROTATION_DOWN.setflags(write=False)

# How far from 1 the norm of a direction given as a vector may be; the axis names a direction
# may be written as. Public: the C++ header (`cpp_header`) parses directions with the same.
UNIT_TOLERANCE = 1e-6
AXES = {
    "x": (1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 1.0),
}
_TRUE = {"true", "1"}
_FALSE = {"false", "0"}
_REF = re.compile(r"^\s*\{(.*)\}\s*$", re.DOTALL)


@dataclass(frozen=True)
class BlackboardRef:
    """A port bound to a blackboard entry. `key` may start with '@' (the root blackboard)."""

    key: str


@dataclass(frozen=True)
class LiteralValue:
    """A port bound to a constant, already parsed to the port's type. `text`: the string it
    was parsed from (None when given as a Python value), kept so a written tree repeats it."""

    value: object
    text: str | None = field(default=None, compare=False)


PortBinding = BlackboardRef | LiteralValue


def parse_reference(text: object, port_name: str = "") -> str | None:
    """The key of a `{key}` reference, or None when `text` is not a reference.

    `{=}` stands for the port's own name (as in BehaviorTree.CPP). An empty `{}` is refused.
    """
    if not isinstance(text, str):
        return None
    match = _REF.match(text)
    if match is None:
        return None
    key = match.group(1).strip()
    if key == "=" and port_name:
        return port_name
    if not key or key == "@" or any(c in key for c in "{} \t\n"):
        raise BtmgError(f"expected a blackboard reference like '{{key}}', got {text!r}")
    return key


@dataclass(frozen=True)
class Port:
    """One port of a node class.

    name: the XML attribute / Python keyword. type: a `PortType`. unit: SI unit of the value
    ("m", "s", "rad", "" when none). default: a value (or a "{key}" string), or `REQUIRED`.
    direction: input (read) or output (written; must be bound to a blackboard key).
    size: for vectors, the required length (None: any length >= 1).
    """

    name: str
    type: PortType
    unit: str = ""
    default: object = REQUIRED
    direction: PortDirection = PortDirection.INPUT
    size: int | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.type, PortType):
            raise BtmgError(f"port {self.name!r}: type must be a PortType, got {self.type!r}")
        if not isinstance(self.direction, PortDirection):
            raise BtmgError(f"port {self.name!r}: direction must be a PortDirection, got {self.direction!r}")
        if not self.name or not isinstance(self.name, str) or self.name.startswith("_"):
            raise BtmgError(f"port name: expected a non-empty name not starting with '_', got {self.name!r}")
        if self.name in ("name", "ID", "source"):
            raise BtmgError(f"port name: {self.name!r} is reserved")

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    def expected(self) -> str:
        """The expected form, for messages, e.g. "3 floats as 'x;y;z' (m)"."""
        unit = f" ({self.unit})" if self.unit else ""
        if self.type is PortType.FLOAT:
            return f"a float{unit}"
        if self.type is PortType.INT:
            return f"an integer{unit}"
        if self.type is PortType.BOOL:
            return "a boolean ('true' or 'false')"
        if self.type is PortType.STR:
            return "a string"
        if self.type is PortType.VECTOR:
            count = f"{self.size} floats" if self.size else "floats"
            form = ";".join("xyz"[: self.size]) if self.size and self.size <= 3 else "a;b;..."
            return f"{count} as '{form}'{unit}"
        if self.type is PortType.DIRECTION:
            return "'x', 'y', 'z' (optionally signed, e.g. '-z') or a unit vector 'a;b;c'"
        return "'keep', 'down' or roll;pitch;yaw (rad)"

    def parse(self, value: object) -> object:
        """Convert a literal (a string from XML, or a Python value) to this port's type.

        Raises `BtmgError` "expected <form>, got <value>" (the caller adds the node context).
        """
        try:
            return _CONVERTERS[self.type](self, value)
        except BtmgError:
            raise
        except (TypeError, ValueError, OverflowError):
            raise BtmgError(f"expected {self.expected()}, got {value!r}") from None

    def bind(self, raw: object) -> PortBinding:
        """Bind the port to `raw`: a `{key}` reference or a literal parsed now."""
        key = parse_reference(raw, self.name)
        if key is not None:
            return BlackboardRef(key)
        if self.direction is PortDirection.OUTPUT:
            raise BtmgError(f"an output port must name a blackboard entry like '{{key}}', got {raw!r}")
        return LiteralValue(self.parse(raw), raw if isinstance(raw, str) else None)


def input_port(
    name: str,
    type: PortType,  # noqa: A002 - mirrors BehaviorTree.CPP's InputPort<T>(name)
    unit: str = "",
    default: object = REQUIRED,
    size: int | None = None,
    description: str = "",
) -> Port:
    """Declare an input port."""
    return Port(name, type, unit, default, PortDirection.INPUT, size, description)


def output_port(
    name: str,
    type: PortType,  # noqa: A002
    unit: str = "",
    default: object = REQUIRED,
    size: int | None = None,
    description: str = "",
) -> Port:
    """Declare an output port; `default` (if any) must be a "{key}" reference."""
    return Port(name, type, unit, default, PortDirection.OUTPUT, size, description)


# ---------------------------------------------------------------- converters (one per type)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)  # a copy: a literal must not alias the caller's array
    arr.setflags(write=False)
    return arr


def _to_float(port: Port, value: object) -> float:
    if isinstance(value, bool | np.bool_):
        raise BtmgError(f"expected {port.expected()}, got {value!r}")
    if isinstance(value, str):
        value = value.strip()
    out = float(value)  # type: ignore[arg-type]
    if math.isnan(out):
        raise BtmgError(f"expected {port.expected()}, got NaN")
    return out


def _to_int(port: Port, value: object) -> int:
    if isinstance(value, bool | np.bool_):
        raise BtmgError(f"expected {port.expected()}, got {value!r}")
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, str):
        return int(value.strip(), 10)
    if isinstance(value, float) and value.is_integer():
        return int(value)
    raise BtmgError(f"expected {port.expected()}, got {value!r}")


def _to_bool(port: Port, value: object) -> bool:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
        return value.strip().lower() in _TRUE
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    raise BtmgError(f"expected {port.expected()}, got {value!r}")


def _to_str(port: Port, value: object) -> str:
    if not isinstance(value, str):
        raise BtmgError(f"expected {port.expected()}, got {value!r}")
    return value


def _split_floats(port: Port, text: str) -> list[float]:
    sep = ";" if ";" in text else ","
    parts = [p.strip() for p in text.split(sep)]
    if not parts or any(p == "" for p in parts):
        raise BtmgError(f"expected {port.expected()}, got {text!r}")
    try:
        return [float(p) for p in parts]
    except ValueError:
        raise BtmgError(f"expected {port.expected()}, got {text!r}") from None


def _to_vector(port: Port, value: object) -> np.ndarray:
    if (
        isinstance(value, np.ndarray)
        and value.ndim == 1
        and value.size > 0
        and (port.size is None or value.size == port.size)
    ):  # fast path: blackboard entries are read on every tick
        arr = value.astype(float)  # a copy
        if not math.isfinite(float(arr.sum())):
            raise BtmgError(f"expected {port.expected()} (finite), got {value!r}")
        arr.setflags(write=False)
        return arr
    if isinstance(value, str):
        values: object = _split_floats(port, value)
    elif isinstance(value, np.ndarray | Sequence):
        values = value
    else:
        raise BtmgError(f"expected {port.expected()}, got {value!r}")
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1 or arr.size == 0 or (port.size is not None and arr.size != port.size):
        raise BtmgError(f"expected {port.expected()}, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise BtmgError(f"expected {port.expected()} (finite), got {value!r}")
    return _frozen(arr)


def _to_direction(port: Port, value: object) -> np.ndarray:
    if isinstance(value, str):
        text = value.strip().lower()
        sign = -1.0 if text.startswith("-") else 1.0
        axis = text.lstrip("+-")
        if axis in AXES:
            return _frozen(sign * np.asarray(AXES[axis]))
    try:
        vec = _to_vector(Port(port.name, PortType.VECTOR, size=3), value)
    except (BtmgError, TypeError, ValueError):
        vec = None
    if vec is None or abs(float(np.linalg.norm(vec)) - 1.0) > UNIT_TOLERANCE:
        raise BtmgError(f"expected {port.expected()}, got {value!r}")
    return vec


def _to_rotation(port: Port, value: object) -> np.ndarray | None:
    if value is None:
        return None
    if isinstance(value, str):
        text = value.strip().lower()
        if text in ("", "keep"):
            return None
        if text == "down":
            return ROTATION_DOWN
        rpy = _split_floats(port, text)
        if len(rpy) != 3 or not all(math.isfinite(a) for a in rpy):
            raise BtmgError(f"expected {port.expected()}, got {value!r}")
        return _frozen(rpy_to_matrix(*rpy))
    arr = np.asarray(value, dtype=float)
    if arr.shape == (3,) and np.all(np.isfinite(arr)):
        return _frozen(rpy_to_matrix(*arr))
    if arr.shape == (3, 3) and np.all(np.isfinite(arr)):
        if np.abs(arr.T @ arr - np.eye(3)).max() < 1e-6 and np.linalg.det(arr) > 0:
            return _frozen(arr)
    raise BtmgError(f"expected {port.expected()} or a 3x3 rotation matrix, got {value!r}")


# ---------------------------------------------------------------- writing literals back
_AXIS_NAMES = {(1.0, 0.0, 0.0): "x", (0.0, 1.0, 0.0): "y", (0.0, 0.0, 1.0): "z"}


def _number(x: float) -> str:
    x = float(x) + 0.0  # -0.0 -> 0.0
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    text = repr(x)
    return text[:-2] if text.endswith(".0") else text  # "0.5", "3" (both read back exactly)


def format_literal(port: Port, value: object) -> str:
    """`value` (of `port`'s type) as the text the loader parses back to it."""
    kind = port.type
    if kind is PortType.BOOL:
        return "true" if value else "false"
    if kind is PortType.INT:
        return str(int(value))  # type: ignore[call-overload]
    if kind is PortType.FLOAT:
        return _number(value)  # type: ignore[arg-type]
    if kind is PortType.STR:
        return str(value)
    if kind is PortType.ROTATION:
        if value is None:
            return "keep"
        R = np.asarray(value, dtype=float)
        if np.array_equal(R, ROTATION_DOWN):
            return "down"
        return ";".join(_number(a) for a in matrix_to_rpy(R))
    vec = np.asarray(value, dtype=float).ravel()
    if kind is PortType.DIRECTION:
        key = tuple(abs(float(x)) for x in vec)
        if key in _AXIS_NAMES and np.count_nonzero(vec) == 1:
            return ("-" if vec.sum() < 0 else "") + _AXIS_NAMES[key]
    return ";".join(_number(x) for x in vec)


_CONVERTERS = {
    PortType.FLOAT: _to_float,
    PortType.INT: _to_int,
    PortType.BOOL: _to_bool,
    PortType.STR: _to_str,
    PortType.VECTOR: _to_vector,
    PortType.DIRECTION: _to_direction,
    PortType.ROTATION: _to_rotation,
}

_PY_TYPES: dict[object, PortType] = {
    float: PortType.FLOAT,
    int: PortType.INT,
    bool: PortType.BOOL,
    str: PortType.STR,
    np.ndarray: PortType.VECTOR,
    list: PortType.VECTOR,
}


def as_port_type(kind: PortType | type) -> PortType:
    """`kind` as a PortType: a PortType, or one of float, int, bool, str, np.ndarray."""
    if isinstance(kind, PortType):
        return kind
    try:
        return _PY_TYPES[kind]
    except (KeyError, TypeError):
        raise BtmgError(
            f"type: expected a PortType or one of float, int, bool, str, np.ndarray, got {kind!r}"
        ) from None


def convert(
    value: object, kind: PortType | type, *, size: int | None = None, unit: str = "", field: str = "value"
) -> object:
    """Convert `value` (a Python value or a string) to `kind`; `BtmgError` names `field`."""
    port = Port("value", as_port_type(kind), unit=unit, size=size)
    try:
        return port.parse(value)
    except BtmgError as exc:
        raise BtmgError(f"{field}: {exc}") from None
