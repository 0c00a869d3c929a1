"""A per-tree blackboard (key -> value), with BehaviorTree.CPP's SubTree scoping.

py_trees' own Blackboard is process-global; two trees in one process (two episodes, two
workers' trees in one test) must never share entries, so each `BehaviorTree` owns one of these.

A SubTree gets a child `Blackboard` whose `remap` sends some of its keys to keys of the parent
(`<SubTree ID="X" a="{b}"/>`: the subtree's `a` is the parent's `b`); with `autoremap` every key
the child does not hold itself is the parent's key of the same name. A key starting with '@'
names an entry of the root blackboard from anywhere (BehaviorTree.CPP v4).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

from btmg_oc.bt.ports import PortType, convert
from btmg_oc.errors import BtmgError


class Blackboard:
    """Typed key -> value store. Missing keys raise `BtmgError`, never return a default."""

    def __init__(
        self,
        initial: Mapping[str, object] | None = None,
        *,
        parent: Blackboard | None = None,
        remap: Mapping[str, str] | None = None,
        autoremap: bool = False,
        name: str = "root",
    ) -> None:
        """`initial`: entries to set now. `parent`, `remap` (own key -> parent key) and
        `autoremap` scope a SubTree's blackboard; `name` only shapes messages."""
        self.name = name
        self._parent = parent
        self._remap = dict(remap or {})
        self._autoremap = bool(autoremap)
        self._entries: dict[str, object] = {}
        self._remap_or_auto = bool(self._remap) or self._autoremap
        if (self._remap or self._autoremap) and parent is None:
            raise BtmgError(f"blackboard {name!r}: remap and autoremap need a parent blackboard")
        for key, value in (initial or {}).items():
            self.set(key, value)

    # ------------------------------------------------------------------ scoping

    @property
    def parent(self) -> Blackboard | None:
        return self._parent

    @property
    def root(self) -> Blackboard:
        board = self
        while board._parent is not None:
            board = board._parent
        return board

    def _owner(self, key: str) -> tuple[Blackboard, str]:
        """The blackboard and key that hold `key` as seen from this scope."""
        _check_key(key)
        if key.startswith("@"):
            return self.root, key[1:]
        board, name = self, key
        while True:
            if name in board._remap:
                board, name = board._parent, board._remap[name]  # type: ignore[assignment]
                if name.startswith("@"):
                    return board.root, name[1:]
                continue
            if name in board._entries or not board._autoremap:
                return board, name
            board = board._parent  # type: ignore[assignment]

    # ------------------------------------------------------------------ access

    def set(
        self,
        key: str,
        value: object,
        type: PortType | type | None = None,  # noqa: A002
    ) -> None:
        """Set `key` to `value`; with `type` the value is first converted (or refused)."""
        if type is not None:
            value = convert(value, type, field=f"blackboard[{key!r}]")
        board, name = self._owner(key)
        board._entries[name] = value

    def set_local(self, key: str, value: object) -> None:
        """Set `key` in this scope itself, ignoring remapping (a SubTree's literal port)."""
        _check_key(key)
        if key.startswith("@"):
            raise BtmgError(f"blackboard key: {key!r} names the root blackboard; use set()")
        self._entries[key] = value

    def get(
        self,
        key: str,
        type: PortType | type | None = None,  # noqa: A002
        *,
        size: int | None = None,
        unit: str = "",
    ) -> object:
        """The value of `key`, converted to `type` when given (a stored string is parsed).

        Raises `BtmgError` when the key was never set or its value does not convert.
        """
        entries = self._entries
        if key in entries and not self._remap_or_auto:  # the common case, read every tick
            value = entries[key]
            return value if type is None else convert(value, type, size=size, unit=unit, field=f"blackboard[{key!r}]")
        board, name = self._owner(key)
        try:
            value = board._entries[name]
        except KeyError:
            same = board is self and name == key
            where = "" if same else f" (entry {name!r} of blackboard {board.name!r})"
            raise BtmgError(f"blackboard key {key!r}{where} was never set") from None
        if type is None:
            return value
        return convert(value, type, size=size, unit=unit, field=f"blackboard[{key!r}]")

    def has(self, key: str) -> bool:
        board, name = self._owner(key)
        return name in board._entries

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and self.has(key)

    def __getitem__(self, key: str) -> object:
        return self.get(key)

    def __setitem__(self, key: str, value: object) -> None:
        self.set(key, value)

    def unset(self, key: str) -> None:
        """Remove `key` (no error when it is absent)."""
        board, name = self._owner(key)
        board._entries.pop(name, None)

    def update(self, entries: Mapping[str, object]) -> None:
        for key, value in entries.items():
            self.set(key, value)

    def keys(self) -> Iterator[str]:
        """The keys held in this scope itself (not the parent's)."""
        return iter(list(self._entries))

    def to_dict(self) -> dict[str, object]:
        """A shallow copy of the entries held in this scope."""
        return dict(self._entries)

    def __repr__(self) -> str:
        return f"Blackboard(name={self.name!r}, keys={sorted(self._entries)})"


def _check_key(key: object) -> None:
    if not isinstance(key, str) or not key or key == "@":
        raise BtmgError(f"blackboard key: expected a non-empty string, got {key!r}")
