"""SubTree: a node that runs another tree's root under its own, scoped blackboard.

As in BehaviorTree.CPP v4, a subtree does not see its parent's entries unless they are
remapped: `remap={"target": "{goal}"}` makes the subtree's `target` the parent's `goal`; a
value that is not a `{key}` reference is a literal the subtree sees as its entry (a string is
parsed by the port that reads it); `autoremap=True` makes every other key the parent's key of
the same name. `shared=True` (BehaviorTree.CPP v3's `__shared_blackboard`) gives the subtree
the parent's blackboard itself.
"""

from __future__ import annotations

from collections.abc import Mapping

from py_trees.behaviour import Behaviour

from btmg_oc.bt.blackboard import Blackboard
from btmg_oc.bt.decorators import DecoratorNode
from btmg_oc.bt.node import NodeKind, NodeSource, TickGen
from btmg_oc.bt.ports import parse_reference
from btmg_oc.errors import BtmgError


class SubTree(DecoratorNode):
    """Tick the subtree's root and return its status; halting it halts the subtree."""

    KIND = NodeKind.SUBTREE

    def __init__(
        self,
        child: Behaviour,
        name: str | None = None,
        *,
        tree_id: str,
        remap: Mapping[str, object] | None = None,
        autoremap: bool = False,
        shared: bool = False,
        source: NodeSource | None = None,
    ) -> None:
        """`child`: the subtree's root. `tree_id`: the subtree's ID (its nodes' messages name
        it). `remap`: subtree key -> "{parent_key}" or a literal. See the module docstring."""
        if not isinstance(tree_id, str) or not tree_id:
            raise BtmgError(f"SubTree: tree_id: expected a non-empty string, got {tree_id!r}")
        self.subtree_id = tree_id
        self.autoremap = bool(autoremap)
        self.shared = bool(shared)
        super().__init__(child, name or tree_id, source=source)
        self.remap_refs: dict[str, str] = {}
        self.remap_literals: dict[str, object] = {}
        for key, value in (remap or {}).items():
            if not isinstance(key, str) or not key or key.startswith("_"):
                raise self.error(f"remapped port: expected a name not starting with '_', got {key!r}")
            try:
                ref = parse_reference(value, key)
            except BtmgError as exc:
                raise self.error(f"port {key!r}: {exc}") from None
            if ref is not None:
                self.remap_refs[key] = ref
            else:
                self.remap_literals[key] = value
        if self.shared and (self.remap_refs or self.remap_literals or self.autoremap):
            raise self.error("a shared-blackboard SubTree takes no remapping")

    def make_scope(self, parent: Blackboard) -> Blackboard:
        """The blackboard the subtree's nodes use, given the parent tree's blackboard."""
        if self.shared:
            return parent
        board = Blackboard(
            parent=parent,
            remap=self.remap_refs,
            autoremap=self.autoremap,
            name=f"{parent.name}/{self.name}",
        )
        for key, value in self.remap_literals.items():
            board.set_local(key, value)
        return board

    def _tick_decorated(self) -> TickGen:
        status = yield from self._tick_child()
        return status
