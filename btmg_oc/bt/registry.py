"""`NodeRegistry`: node classes by XML tag, for the loader (and for building by tag in Python).

No module-level mutable state: `default_registry()` returns a fresh registry holding the
built-in nodes each time; a task adds its own node classes to its own registry.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

from py_trees.behaviour import Behaviour

from btmg_oc.bt import composites, cpp_compat, motion_nodes, plan_nodes
from btmg_oc.bt.node import BtNode, NodeKind, NodeSource
from btmg_oc.errors import BtmgError

# Tags with a fixed meaning in BehaviorTree.CPP XML; no node class may take them.
RESERVED_TAGS = frozenset(
    {
        "root",
        "BehaviorTree",
        "TreeNodesModel",
        "include",
        "SubTree",
        "SubTreePlus",
        "Action",
        "Condition",
        "Control",
        "Decorator",
    }
)
XML_FORMATS = frozenset({3, 4})


@dataclass(frozen=True)
class NodeSpec:
    """One registration. options: fixed constructor keywords for this tag. formats: the
    BehaviorTree.CPP XML formats (3, 4) the tag is valid in. renames: per format, XML
    attribute -> port name (v3 spells some ports differently). hint: shown when the tag is
    used in a format it is not valid in."""

    tag: str
    cls: type[BtNode]
    options: Mapping[str, object] = field(default_factory=lambda: MappingProxyType({}))
    formats: frozenset[int] = XML_FORMATS
    renames: Mapping[int, Mapping[str, str]] = field(default_factory=lambda: MappingProxyType({}))
    hint: str = ""

    @property
    def kind(self) -> NodeKind:
        return self.cls.KIND


class NodeRegistry:
    """Node classes by tag. `register()` to add; `create()` to build one node by tag."""

    def __init__(self) -> None:
        self._specs: dict[str, NodeSpec] = {}

    def register(
        self,
        cls: type[BtNode],
        tag: str | None = None,
        *,
        options: Mapping[str, object] | None = None,
        formats: Sequence[int] | None = None,
        renames: Mapping[int, Mapping[str, str]] | None = None,
        hint: str = "",
        replace: bool = False,
    ) -> NodeSpec:
        """Register `cls` (a BtNode py_trees behaviour) under `tag` (default: `cls.tag()`)."""
        if not (isinstance(cls, type) and issubclass(cls, BtNode) and issubclass(cls, Behaviour)):
            raise BtmgError(
                f"cls: expected a btmg_oc.bt node class (ActionNode, ConditionNode, ControlNode, "
                f"DecoratorNode subclass), got {cls!r}"
            )
        tag = tag or cls.tag()
        if not isinstance(tag, str) or not tag.isidentifier():
            raise BtmgError(f"tag: expected an identifier-like XML tag, got {tag!r}")
        if tag in RESERVED_TAGS:
            raise BtmgError(f"tag: {tag!r} is reserved by the BehaviorTree.CPP format")
        if tag in self._specs and not replace:
            raise BtmgError(f"tag: {tag!r} is already registered (pass replace=True to replace)")
        fmts = frozenset(formats) if formats is not None else XML_FORMATS
        if not fmts or not fmts <= XML_FORMATS:
            raise BtmgError(f"formats: expected a non-empty subset of {{3, 4}}, got {formats!r}")
        spec = NodeSpec(
            tag=tag,
            cls=cls,
            options=MappingProxyType(dict(options or {})),
            formats=fmts,
            renames=MappingProxyType({k: MappingProxyType(dict(v)) for k, v in (renames or {}).items()}),
            hint=hint,
        )
        self._specs[tag] = spec
        return spec

    def get(self, tag: str) -> NodeSpec:
        try:
            return self._specs[tag]
        except (KeyError, TypeError):
            raise BtmgError(f"tag: unknown node type {tag!r} (registered: {self.describe()})") from None

    def __contains__(self, tag: object) -> bool:
        return tag in self._specs

    def tags(self) -> list[str]:
        return sorted(self._specs)

    def describe(self) -> str:
        return ", ".join(self.tags()) or "none"

    def copy(self) -> NodeRegistry:
        other = NodeRegistry()
        other._specs = dict(self._specs)
        return other

    def create(
        self,
        tag: str,
        *,
        name: str | None = None,
        ports: Mapping[str, object] | None = None,
        children: Sequence[Behaviour] = (),
        source: NodeSource | None = None,
    ) -> Behaviour:
        """Build the node registered as `tag`. Leaves take no children, decorators exactly
        one, control nodes one or more."""
        spec = self.get(tag)
        ports = dict(ports or {})
        clash = set(ports) & (set(spec.options) | {"name", "source", "children", "child"})
        if clash:
            raise BtmgError(f"ports: {sorted(clash)[0]!r} of {tag!r} is not a port")
        kwargs = {**spec.options, **ports}
        kind = spec.kind
        label = f"<{tag}" + (f" name={name!r}>" if name else ">")
        if kind in (NodeKind.ACTION, NodeKind.CONDITION):
            if children:
                raise BtmgError(f"{label}: a leaf ({kind.value}) takes no children, got {len(children)}")
            return spec.cls(name, source=source, **kwargs)  # type: ignore[call-arg]
        if kind is NodeKind.CONTROL:
            if not children:
                raise BtmgError(f"{label}: a control node needs at least one child")
            return spec.cls(name, list(children), source=source, **kwargs)  # type: ignore[call-arg]
        if len(children) != 1:
            raise BtmgError(f"{label}: a decorator needs exactly one child, got {len(children)}")
        return spec.cls(children[0], name, source=source, **kwargs)  # type: ignore[call-arg]


def default_registry() -> NodeRegistry:
    """A new registry with the motion-skill nodes and BehaviorTree.CPP's built-in nodes: the
    core ones the tasks' trees use and the rest of the standard library (`cpp_compat`), so
    that any BehaviorTree.CPP XML written against the standard nodes loads."""
    reg = NodeRegistry()
    # core: control nodes
    reg.register(composites.Sequence)
    reg.register(composites.ReactiveSequence)
    reg.register(composites.Fallback)
    reg.register(composites.ReactiveFallback)
    # core: motion skills
    reg.register(motion_nodes.TcpAbove)
    reg.register(motion_nodes.TcpBelow)
    reg.register(motion_nodes.TcpPast)
    reg.register(motion_nodes.TcpNear)
    reg.register(motion_nodes.MoveTo)
    reg.register(motion_nodes.GetTcpPosition)
    reg.register(plan_nodes.PlanMoveTo)  # optimal-control motion (btmg_oc.planning)
    # BehaviorTree.CPP compatibility: control nodes
    reg.register(cpp_compat.SequenceWithMemory, formats=(4,), hint="BehaviorTree.CPP v3 calls it SequenceStar")
    reg.register(
        cpp_compat.SequenceWithMemory,
        "SequenceStar",
        options={"reset_on_halt": True},
        formats=(3,),
        hint="BehaviorTree.CPP v4 renamed it SequenceWithMemory",
    )
    reg.register(
        cpp_compat.Parallel, renames={3: {"success_threshold": "success_count", "failure_threshold": "failure_count"}}
    )
    # BehaviorTree.CPP compatibility: decorators
    reg.register(cpp_compat.Inverter)
    reg.register(cpp_compat.ForceSuccess)
    reg.register(cpp_compat.ForceFailure)
    reg.register(cpp_compat.Repeat)
    reg.register(cpp_compat.RetryUntilSuccessful)
    reg.register(
        cpp_compat.RetryUntilSuccessful,
        "RetryUntilSuccesful",
        formats=(3,),
        hint="the v3 spelling; BehaviorTree.CPP v4 spells it RetryUntilSuccessful",
    )
    reg.register(cpp_compat.Timeout)
    # BehaviorTree.CPP compatibility: generic leaves
    reg.register(cpp_compat.AlwaysSuccess)
    reg.register(cpp_compat.AlwaysFailure)
    reg.register(cpp_compat.Sleep)
    return reg
