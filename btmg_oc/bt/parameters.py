"""`ParameterSpace`: the BTMG's parameters and the binding of θ_e to blackboard entries.

Intrinsic parameters (tree structure, motion-generator type) are fixed per task and listed
for the record; extrinsic ones, in the order given, form the vector θ (the learner's search
space). `bind(theta, blackboard)` writes each extrinsic value to its blackboard key, where
nodes read it through `{key}` ports. A key "name[i]" sets element i of the vector entry
`name` (e.g. one coordinate of a via point that a `MoveTo` reads whole); the task sets that
entry's other elements first. Every refusal is a `BtmgError` naming the entry and the
expected form, e.g. ``theta[2] (threshold_1): expected a value in [0.05, 0.4] m, got 0.5``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from btmg_oc.bt.blackboard import Blackboard
from btmg_oc.errors import BtmgError

KINDS = ("intrinsic", "extrinsic")
_ELEMENT = re.compile(r"^(?P<key>[^\[\]]+)\[(?P<index>\d+)\]$")


@dataclass(frozen=True)
class Parameter:
    """One parameter: bounds [lower, upper] (inclusive) in `unit` (SI), its kind, and the
    blackboard key it is bound to (default: its name)."""

    name: str
    lower: float
    upper: float
    unit: str = ""
    kind: Literal["intrinsic", "extrinsic"] = "extrinsic"
    key: str | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise BtmgError(f"parameter name: expected a non-empty string, got {self.name!r}")
        for bound in ("lower", "upper"):
            value = getattr(self, bound)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float | np.number)
                or not math.isfinite(float(value))
            ):
                raise BtmgError(f"parameter {self.name!r}: {bound}: expected a finite number, got {value!r}")
            object.__setattr__(self, bound, float(value))
        if self.lower > self.upper:
            raise BtmgError(f"parameter {self.name!r}: expected lower <= upper, got [{self.lower:g}, {self.upper:g}]")
        if self.kind not in KINDS:
            raise BtmgError(f"parameter {self.name!r}: kind: expected 'intrinsic' or 'extrinsic', got {self.kind!r}")
        if self.key is not None and (not isinstance(self.key, str) or not self.key):
            raise BtmgError(f"parameter {self.name!r}: key: expected a non-empty string or None, got {self.key!r}")

    @property
    def blackboard_key(self) -> str:
        return self.key if self.key is not None else self.name

    def element(self) -> tuple[str, int | None]:
        """(entry key, element index) of the binding; index None for a whole entry."""
        match = _ELEMENT.match(self.blackboard_key)
        if match is None:
            return self.blackboard_key, None
        return match.group("key"), int(match.group("index"))

    def bounds_text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"[{self.lower:g}, {self.upper:g}]{unit}"


@dataclass(frozen=True)
class ParameterSpace:
    """The parameters of a BTMG; θ is the vector of the extrinsic ones, in order."""

    parameters: tuple[Parameter, ...]
    # The name of the vector in messages: "theta" for a skill's parameters, "variation" for a
    # task's variation space (which reuses this class).
    label: str = "theta"
    extrinsic: tuple[Parameter, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        params = tuple(self.parameters)
        for p in params:
            if not isinstance(p, Parameter):
                raise BtmgError(f"parameters: expected Parameter entries, got {p!r}")
        names = [p.name for p in params]
        dup = next((n for n in names if names.count(n) > 1), None)
        if dup is not None:
            raise BtmgError(f"parameters: the name {dup!r} appears twice")
        keys = [p.blackboard_key for p in params if p.kind == "extrinsic"]
        dup = next((k for k in keys if keys.count(k) > 1), None)
        if dup is not None:
            raise BtmgError(f"parameters: two extrinsic parameters bind the blackboard key {dup!r}")
        whole = {p.element()[0] for p in params if p.kind == "extrinsic" and p.element()[1] is None}
        both = next(
            (p for p in params if p.kind == "extrinsic" and p.element()[1] is not None and p.element()[0] in whole),
            None,
        )
        if both is not None:
            raise BtmgError(
                f"parameters: {both.name!r} binds an element of "
                f"{both.element()[0]!r}, which another parameter binds whole"
            )
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "extrinsic", tuple(p for p in params if p.kind == "extrinsic"))

    @classmethod
    def of(cls, *parameters: Parameter) -> ParameterSpace:
        return cls(tuple(parameters))

    @property
    def intrinsic(self) -> tuple[Parameter, ...]:
        return tuple(p for p in self.parameters if p.kind == "intrinsic")

    @property
    def dim(self) -> int:
        """Length of θ (the number of extrinsic parameters)."""
        return len(self.extrinsic)

    @property
    def names(self) -> tuple[str, ...]:
        """Names of θ's entries, in order."""
        return tuple(p.name for p in self.extrinsic)

    @property
    def keys(self) -> tuple[str, ...]:
        """Blackboard keys of θ's entries, in order."""
        return tuple(p.blackboard_key for p in self.extrinsic)

    @property
    def bounds(self) -> np.ndarray:
        """(dim, 2) array of [lower, upper] per θ entry."""
        return np.array([[p.lower, p.upper] for p in self.extrinsic], dtype=float).reshape(-1, 2)

    @property
    def lower(self) -> np.ndarray:
        return self.bounds[:, 0]

    @property
    def upper(self) -> np.ndarray:
        return self.bounds[:, 1]

    def __getitem__(self, name: str) -> Parameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise BtmgError(f"name: no parameter {name!r} (parameters: {', '.join(p.name for p in self.parameters)})")

    def validate(self, theta: object) -> np.ndarray:
        """θ as a float array of length `dim`, checked; a mapping is taken by name."""
        expected = f"{self.dim} values ({', '.join(self.names)})"
        if isinstance(theta, Mapping):
            return self._from_mapping(theta)
        if isinstance(theta, str | bytes):
            raise BtmgError(f"{self.label}: expected {expected}, got {theta!r}")
        try:
            arr = np.asarray(theta, dtype=object)
        except (TypeError, ValueError):
            raise BtmgError(f"{self.label}: expected {expected}, got {theta!r}") from None
        if arr.ndim != 1:
            raise BtmgError(f"{self.label}: expected a flat sequence of {expected}, got shape {arr.shape}")
        if arr.shape[0] != self.dim:
            raise BtmgError(f"{self.label}: expected {expected}, got {arr.shape[0]} values")
        return np.array([self._check(i, p, arr[i], self.label) for i, p in enumerate(self.extrinsic)], dtype=float)

    def _from_mapping(self, theta: Mapping[str, float]) -> np.ndarray:
        unknown = [k for k in theta if k not in self.names]
        if unknown:
            intrinsic = {p.name for p in self.intrinsic}
            why = "is intrinsic, not part of θ" if unknown[0] in intrinsic else "is unknown"
            raise BtmgError(f"{self.label}: {unknown[0]!r} {why}; expected the keys {', '.join(self.names)}")
        missing = [n for n in self.names if n not in theta]
        if missing:
            raise BtmgError(f"{self.label}: missing {missing[0]!r}; expected the keys {', '.join(self.names)}")
        return np.array(
            [self._check(i, p, theta[p.name], self.label) for i, p in enumerate(self.extrinsic)], dtype=float
        )

    @staticmethod
    def _check(index: int, p: Parameter, value: object, label: str = "theta") -> float:
        field_name = f"{label}[{index}] ({p.name})"
        expected = f"a value in {p.bounds_text()}"
        if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.number):
            raise BtmgError(f"{field_name}: expected {expected}, got {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise BtmgError(f"{field_name}: expected a finite value in {p.bounds_text()}, got {x}")
        if not p.lower <= x <= p.upper:
            raise BtmgError(f"{field_name}: expected {expected}, got {x:g}")
        return x

    def to_dict(self, theta: Sequence[float] | np.ndarray | Mapping[str, float]) -> dict[str, float]:
        """{name: value} for θ (checked)."""
        values = self.validate(theta)
        return {p.name: float(v) for p, v in zip(self.extrinsic, values, strict=True)}

    def from_dict(self, values: Mapping[str, float]) -> np.ndarray:
        """θ from {name: value} (checked; every name needed, no others)."""
        if not isinstance(values, Mapping):
            raise BtmgError(f"values: expected a mapping name -> value, got {values!r}")
        return self.validate(values)

    def bind(
        self, theta: Sequence[float] | np.ndarray | Mapping[str, float], blackboard: Blackboard
    ) -> dict[str, float]:
        """Check θ and write each value to its blackboard key; returns {key: value}.

        Nothing is written when θ is refused."""
        if not isinstance(blackboard, Blackboard):
            raise BtmgError(f"blackboard: expected a btmg_oc.bt.Blackboard, got {blackboard!r}")
        values = self.validate(theta)
        # vectors whose elements θ sets: check them all before writing anything
        vectors: dict[str, np.ndarray] = {}
        for p in self.extrinsic:
            key, index = p.element()
            if index is None:
                continue
            if key not in vectors:
                if not blackboard.has(key):
                    raise BtmgError(
                        f"blackboard[{key!r}]: parameter {p.name!r} sets element {index}; set the whole vector first"
                    )
                try:
                    vectors[key] = np.array(blackboard.get(key), dtype=float).reshape(-1)
                except (TypeError, ValueError):
                    raise BtmgError(
                        f"blackboard[{key!r}]: parameter {p.name!r} sets element "
                        f"{index}: expected a vector of floats, got "
                        f"{blackboard.get(key)!r}"
                    ) from None
            if index >= vectors[key].size:
                raise BtmgError(
                    f"blackboard[{key!r}]: parameter {p.name!r} sets element "
                    f"{index}, but the vector has {vectors[key].size} elements"
                )
        written: dict[str, float] = {}
        for p, v in zip(self.extrinsic, values, strict=True):
            key, index = p.element()
            if index is None:
                blackboard.set(key, float(v))
            else:
                vectors[key][index] = float(v)
            written[p.blackboard_key] = float(v)
        for key, vec in vectors.items():
            blackboard.set(key, vec)  # a new array: readers never see a half-bound vector
        return written

    def center(self) -> np.ndarray:
        """The midpoint of the bounds, a valid θ."""
        return self.bounds.mean(axis=1)
