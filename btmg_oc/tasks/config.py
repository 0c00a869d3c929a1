"""The one reader of a task's `config.toml`: typed look-ups whose errors name the file, the
table and the key, and the expected form.

    root = ConfigTable.of_task(config, "push")
    mass = root.table("object").number("mass", positive=True)   # kg
    # problems/push/config.toml [object].mass: expected a positive number, got -1
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from btmg_oc.errors import BtmgError

_MISSING: Any = object()


class ConfigTable:
    """One table of a config (a mapping of keys to TOML values); `where` names it in errors,
    e.g. ``problems/push/config.toml [object]``."""

    def __init__(self, values: Mapping[str, object], where: str) -> None:
        if not isinstance(values, Mapping):
            raise BtmgError(f"{where}: expected a table, got {values!r}")
        self.values = values
        self.where = where

    @classmethod
    def of_task(cls, config: Mapping[str, object], task: str) -> ConfigTable:
        """The top level of `problems/<task>/config.toml`."""
        return cls(config, f"problems/{task}/config.toml")

    def _sub_where(self, name: str) -> str:
        file, _, path = self.where.partition(" [")
        return f"{file} [{path[:-1]}.{name}]" if path else f"{file} [{name}]"

    def has(self, key: str) -> bool:
        return key in self.values

    def raw(self, key: str, default: object = _MISSING) -> object:
        """The value of `key` as TOML gave it; a missing key without a default is an error."""
        if key in self.values:
            return self.values[key]
        if default is _MISSING:
            raise BtmgError(f"{self.where}: missing {key!r}")
        return default

    def table(self, name: str, required: bool = True) -> ConfigTable:
        """The sub-table `name` (an empty one when it is absent and not `required`)."""
        if name not in self.values:
            if required:
                raise BtmgError(f"{self.where}: missing {name!r}")
            return ConfigTable({}, self._sub_where(name))
        return ConfigTable(self.values[name], self._sub_where(name))  # type: ignore[arg-type]

    def tables(self) -> dict[str, ConfigTable]:
        """Every entry as a sub-table, by name (for tables of tables, e.g. [shift.reality])."""
        return {name: self.table(name) for name in self.values}

    def number(self, key: str, default: float = _MISSING, positive: bool = False, non_negative: bool = False) -> float:
        value = self.raw(key, default)
        kind = "a positive number" if positive else "a non-negative number" if non_negative else "a number"
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            raise BtmgError(f"{self.where}.{key}: expected {kind}, got {value!r}")
        if (positive and not value > 0) or (non_negative and not value >= 0):
            raise BtmgError(f"{self.where}.{key}: expected {kind}, got {value!r}")
        return float(value)

    def vector(self, key: str, size: int, unit: str = "", default: object = _MISSING) -> np.ndarray:
        """A list of `size` finite numbers as a float vector."""
        value = self.raw(key, default)
        expected = f"{size} finite numbers" + (f" ({unit})" if unit else "")
        try:
            arr = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise BtmgError(f"{self.where}.{key}: expected {expected}, got {value!r}") from None
        if arr.size != size or not np.all(np.isfinite(arr)):
            raise BtmgError(f"{self.where}.{key}: expected {expected}, got {value!r}")
        return arr

    def string(self, key: str, default: str | None = _MISSING, choices: tuple[str, ...] | None = None) -> str | None:
        value = self.raw(key, default)
        if value is None and default is None:
            return None
        if not isinstance(value, str):
            raise BtmgError(f"{self.where}.{key}: expected a string, got {value!r}")
        if choices is not None and value not in choices:
            raise BtmgError(f"{self.where}.{key}: expected one of {', '.join(choices)}, got {value!r}")
        return value

    def mapping(self) -> dict[str, object]:
        """The table's values as a plain dict."""
        return dict(self.values)
