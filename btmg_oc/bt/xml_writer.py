"""Write trees as BehaviorTree.CPP v4 XML, with a `<TreeNodesModel>` from the nodes' ports.

`write_tree(tree)` returns (and with `path` writes) the XML of a `BehaviorTree`: the main tree
and one `<BehaviorTree ID=...>` per SubTree it uses, every node by its v4 tag, and the ports
that differ from their defaults, as `{key}` references or literals (a literal read from XML
keeps its text; one set in Python is written in the form the loader reads: "x;y;z" vectors,
"down"/"keep"/roll;pitch;yaw rotations, "true"/"false"). `inline=True` writes, instead of a
reference, the value the tree's blackboard holds for it now (a tree bound to θ then carries θ in
the file itself). Groot2 opens the result; `load_tree` reads it back to an equal tree
(`tree_structure` is the same).

`<TreeNodesModel>` declares every node type the tree uses that is not one of BehaviorTree.CPP's
own: its kind (Action, Condition, Control, Decorator), and per port the direction, the type
(`PORT_TYPE_NAMES`), the default and a description ending in the unit, e.g. "[m]". The loader
checks a file's model against the node classes: a type that does not match is an error naming
the node, the port and the line.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from xml.sax.saxutils import quoteattr

from py_trees.behaviour import Behaviour

from btmg_oc.bt.node import BtNode
from btmg_oc.bt.nodes_model import BUILTIN_TAGS, model_port
from btmg_oc.bt.ports import BlackboardRef, Port, PortBinding, PortDirection, format_literal
from btmg_oc.bt.registry import NodeRegistry, default_registry
from btmg_oc.bt.subtree import SubTree
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.errors import BtmgError
from btmg_oc.files import atomic_write_text


def _binding_text(port: Port, binding: PortBinding) -> str:
    if isinstance(binding, BlackboardRef):
        return "{" + binding.key + "}"
    if binding.text is not None:
        return binding.text
    return format_literal(port, binding.value)


def _canonical(port: Port, binding: PortBinding) -> tuple[str, str]:
    """A binding as comparable text: ("ref", key) or ("literal", formatted value)."""
    if isinstance(binding, BlackboardRef):
        return ("ref", binding.key)
    return ("literal", format_literal(port, binding.value))


def _is_default(port: Port, binding: PortBinding) -> bool:
    if port.required:
        return False
    return _canonical(port, binding) == _canonical(port, port.bind(port.default))


# ---------------------------------------------------------------- tags


def v4_tag(node: BtNode, registry: NodeRegistry) -> str:
    """The tag `node` is written with in a v4 file: the tag of its registration valid in v4."""
    cls = type(node)
    if getattr(node, "reset_on_halt", False):
        raise node.error(
            "a v3 SequenceStar (which forgets its index on a halt) has no BehaviorTree.CPP v4 form; "
            "expected SequenceWithMemory"
        )
    tag = node.source.tag if node.source is not None else cls.tag()
    if tag in registry:
        spec = registry.get(tag)
        if spec.cls is cls and 4 in spec.formats and not spec.options:
            return tag
    for candidate in registry.tags():
        spec = registry.get(candidate)
        if spec.cls is cls and 4 in spec.formats and not spec.options:
            return candidate
    return tag  # a node class of the user's, not in `registry`: the tag it was built under


# ---------------------------------------------------------------- structure (for equality)


def tree_structure(tree: BehaviorTree) -> tuple:
    """The tree as nested tuples (kind, tag, name, ports, children), ports as
    (name, ("ref", key) | ("literal", text)) with literals written in one canonical form:
    two trees with equal structures tick alike on equal blackboards."""
    registry = default_registry()

    def visit(node: Behaviour) -> tuple:
        if isinstance(node, SubTree):
            remap = tuple(
                sorted(
                    {
                        **{k: "{" + v + "}" for k, v in node.remap_refs.items()},
                        **{k: str(v) for k, v in node.remap_literals.items()},
                    }.items()
                )
            )
            return ("SubTree", node.subtree_id, node.name, remap, node.autoremap, node.shared, visit(node.children[0]))
        if not isinstance(node, BtNode):
            return ("py_trees", type(node).__qualname__, node.name, (), tuple(visit(c) for c in node.children))
        ports = tuple(
            (p.name, _canonical(p, node.port_binding(p.name)))
            for p in node.PORTS
            if not _is_default(p, node.port_binding(p.name))
        )
        try:
            tag = v4_tag(node, registry)
        except BtmgError:  # a v3 SequenceStar: no v4 tag, compared by its own
            tag = node.node_tag
        return (type(node).KIND.value, tag, node.name, ports, tuple(visit(c) for c in node.children))

    return (tree.tree_id, visit(tree.root))


# ---------------------------------------------------------------- writing


class _Writer:
    def __init__(self, registry: NodeRegistry, inline: bool) -> None:
        self.registry = registry
        self.inline = inline
        self.subtrees: dict[str, list[str]] = {}
        self.models: dict[str, BtNode] = {}

    def node(self, node: Behaviour, depth: int) -> list[str]:
        pad = "  " * depth
        if isinstance(node, SubTree):
            return [pad + self._subtree(node)]
        if not isinstance(node, BtNode):
            raise BtmgError(
                f"node {node.name!r}: a plain py_trees {type(node).__name__} has no BehaviorTree.CPP form; "
                "expected btmg_oc.bt nodes"
            )
        tag = v4_tag(node, self.registry)
        if tag not in BUILTIN_TAGS:
            self.models.setdefault(tag, node)
        attrs = []
        if node.name != tag:
            attrs.append(f"name={quoteattr(node.name)}")
        for port in node.PORTS:
            binding = node.port_binding(port.name)
            if self.inline and isinstance(binding, BlackboardRef) and port.direction is PortDirection.INPUT:
                if node.blackboard.has(binding.key):
                    value = port.parse(node.blackboard.get(binding.key))
                    attrs.append(f"{port.name}={quoteattr(format_literal(port, value))}")
                    continue
            if _is_default(port, binding):
                continue
            attrs.append(f"{port.name}={quoteattr(_binding_text(port, binding))}")
        head = f"{pad}<{tag}" + "".join(" " + a for a in attrs)
        if not node.children:
            return [head + "/>"]
        lines = [head + ">"]
        for child in node.children:
            lines.extend(self.node(child, depth + 1))
        lines.append(f"{pad}</{tag}>")
        return lines

    def _subtree(self, node: SubTree) -> str:
        if node.shared:
            raise node.error(
                "a shared-blackboard SubTree (v3 __shared_blackboard) has no BehaviorTree.CPP v4 form; "
                "expected remapped ports or _autoremap"
            )
        attrs = [f"ID={quoteattr(node.subtree_id)}"]
        if node.name != node.subtree_id:
            attrs.append(f"name={quoteattr(node.name)}")
        for key, ref in node.remap_refs.items():
            attrs.append(f"{key}={quoteattr('{' + ref + '}')}")
        for key, value in node.remap_literals.items():
            attrs.append(f"{key}={quoteattr(str(value))}")
        if node.autoremap:
            attrs.append('_autoremap="true"')
        if node.subtree_id not in self.subtrees:
            self.subtrees[node.subtree_id] = []  # reserved first: a recursive SubTree stops here
            self.subtrees[node.subtree_id] = self.node(node.children[0], 2)
        return "<SubTree " + " ".join(attrs) + "/>"

    def model(self) -> list[str]:
        if not self.models:
            return []
        lines = ["  <TreeNodesModel>"]
        for tag in sorted(self.models):
            node = self.models[tag]
            kind = type(node).KIND.value
            ports = type(node).PORTS
            if not ports:
                lines.append(f"    <{kind} ID={quoteattr(tag)}/>")
                continue
            lines.append(f"    <{kind} ID={quoteattr(tag)}>")
            for port in ports:
                lines.append("      " + model_port(port))
            lines.append(f"    </{kind}>")
        lines.append("  </TreeNodesModel>")
        return lines


def model_node_types(tree: BehaviorTree, *, registry: NodeRegistry | None = None) -> dict[str, type[BtNode]]:
    """The node types the `<TreeNodesModel>` of `write_tree(tree)` declares, by v4 tag (sorted):
    every type the tree and its SubTrees use that is not one of BehaviorTree.CPP's own. Found by
    the writer itself, so that what `cpp_header` declares for a tree is what its model lists."""
    if not isinstance(tree, BehaviorTree):
        raise BtmgError(f"tree: expected a BehaviorTree, got {tree!r}")
    writer = _Writer(registry if registry is not None else default_registry(), inline=False)
    writer.node(tree.root, 2)
    return {tag: type(writer.models[tag]) for tag in sorted(writer.models)}


def write_tree(
    tree: BehaviorTree,
    path: str | os.PathLike[str] | None = None,
    *,
    registry: NodeRegistry | None = None,
    inline: bool = False,
    comment: str | Iterable[str] | None = None,
) -> str:
    """The BehaviorTree.CPP v4 XML of `tree` (see the module doc); written to `path` too when
    given (atomically; missing folders are made). `registry`: where the nodes' v4 tags are found (default: the built-in
    nodes; pass the registry a tree with its own nodes was loaded with). `inline`: write the
    blackboard's current values instead of the input ports' references. `comment`: lines
    put in an XML comment at the top."""
    if not isinstance(tree, BehaviorTree):
        raise BtmgError(f"tree: expected a BehaviorTree, got {tree!r}")
    writer = _Writer(registry if registry is not None else default_registry(), inline)
    main = writer.node(tree.root, 2)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>']
    if comment:
        text = [comment] if isinstance(comment, str) else list(comment)
        body = "\n".join("  " + line.replace("--", "- -") for line in text)
        lines.append("<!--\n" + body + "\n-->")
    lines.append(f'<root BTCPP_format="4" main_tree_to_execute={quoteattr(tree.tree_id)}>')
    trees = [(tree.tree_id, main)] + [(k, v) for k, v in writer.subtrees.items() if k != tree.tree_id]
    for tree_id, body_lines in trees:
        lines.append(f"  <BehaviorTree ID={quoteattr(tree_id)}>")
        lines.extend(body_lines)
        lines.append("  </BehaviorTree>")
    lines.extend(writer.model())
    lines.append("</root>")
    text = "\n".join(lines) + "\n"
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(path), text)
    return text
