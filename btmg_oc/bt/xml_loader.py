"""Load trees from BehaviorTree.CPP XML (format 3, the paper's code, and format 4).

Read: `<root main_tree_to_execute="...">` (v3) or `<root BTCPP_format="4">` (v4, where
`main_tree_to_execute` is optional: then the first `<BehaviorTree>` is the main tree), one or
more `<BehaviorTree ID="...">` with exactly one root node each, nodes by tag (`<Sequence>`,
`<MoveTo .../>`) or in the generic v3 form (`<Action ID="MoveTo" .../>`, also Condition,
Control, Decorator), and `<SubTree ID="..."/>`:

- v4 `<SubTree ID="X" a="{b}" c="0.3" _autoremap="true"/>`: port `a` of the subtree is the
  parent's `b`, `c` is a literal, other keys are the parent's when `_autoremap` is true.
- v3 `<SubTree ID="X" a="b"/>`: remapped values are plain parent keys (braces optional);
  `__shared_blackboard="true"` shares the parent's blackboard; `<SubTreePlus>` takes the v4
  form, with `__autoremap`.

`<TreeNodesModel>` (Groot's node declarations) is checked against the node classes when a tree
is built (`btmg_oc.bt.nodes_model.check_model`): a declared port type that does not match the
class's is an error naming the node, the port and the line; the classes' own ports decide how
values are read. Every error is a `BtmgError` naming the file, the tree ID, the node (tag and
name) and the line.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

from py_trees.behaviour import Behaviour

from btmg_oc.bt.blackboard import Blackboard
from btmg_oc.bt.blackboard_io import MotionGoalSink, RobotStateFeed
from btmg_oc.bt.motion_interface import MotionInterface
from btmg_oc.bt.node import NodeKind, NodeSource, node_location
from btmg_oc.bt.nodes_model import check_model
from btmg_oc.bt.ports import PortType, input_port, parse_reference
from btmg_oc.bt.registry import NodeRegistry, default_registry
from btmg_oc.bt.subtree import SubTree
from btmg_oc.bt.tree import BehaviorTree
from btmg_oc.errors import BtmgError
from btmg_oc.limits import MAX_TREE_DEPTH, MAX_TREE_NODES, MAX_XML_DEPTH, MAX_XML_ELEMENTS

GENERIC_TAGS = {
    "Action": NodeKind.ACTION,
    "Condition": NodeKind.CONDITION,
    "Control": NodeKind.CONTROL,
    "Decorator": NodeKind.DECORATOR,
}
# Attributes BehaviorTree.CPP v4 uses for editors and logs; they change nothing when ticking.
IGNORED_ATTRIBUTES = frozenset({"_description", "_uid", "_fullpath"})
_BOOL = input_port("flag", PortType.BOOL)


@dataclass
class XmlElement:
    """A parsed XML element with the line it starts on (xml.etree does not keep lines)."""

    tag: str
    attrib: dict[str, str]
    line: int
    children: list[XmlElement] = field(default_factory=list)


def parse_xml(text: str | bytes, filename: str = "<string>") -> XmlElement:
    """Parse XML text to `XmlElement`s with line numbers. Refuses DTDs and entities, and
    files nested deeper than `MAX_XML_DEPTH` or of more than `MAX_XML_ELEMENTS` elements."""
    parser = expat.ParserCreate()
    stack: list[XmlElement] = []
    top: list[XmlElement] = []
    count = [0]

    def start(tag: str, attrib: dict[str, str]) -> None:
        count[0] += 1
        if len(stack) >= MAX_XML_DEPTH:
            raise BtmgError(
                f"{filename}: line {parser.CurrentLineNumber}: elements nested more than {MAX_XML_DEPTH} deep; "
                f"expected at most {MAX_XML_DEPTH} levels (MAX_XML_DEPTH)"
            )
        if count[0] > MAX_XML_ELEMENTS:
            raise BtmgError(
                f"{filename}: line {parser.CurrentLineNumber}: more than {MAX_XML_ELEMENTS} elements; expected "
                f"at most {MAX_XML_ELEMENTS} (MAX_XML_ELEMENTS)"
            )
        element = XmlElement(tag, dict(attrib), parser.CurrentLineNumber)
        (stack[-1].children if stack else top).append(element)
        stack.append(element)

    def end(tag: str) -> None:
        stack.pop()

    def no_dtd(*_args: object) -> None:
        raise BtmgError(
            f"{filename}: line {parser.CurrentLineNumber}: a DOCTYPE or entity "
            "declaration is not allowed in a tree file"
        )

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.StartDoctypeDeclHandler = no_dtd
    parser.EntityDeclHandler = no_dtd
    try:
        parser.Parse(text, True)
    except expat.ExpatError as exc:
        where = (
            f"{filename}: malformed XML at line {exc.lineno}, column {exc.offset + 1}: {expat.ErrorString(exc.code)}"
        )
        if stack:
            tree_id = next((e.attrib.get("ID") for e in reversed(stack) if e.tag == "BehaviorTree"), None)
            inner = stack[-1]
            opened = node_location(inner.tag, inner.attrib.get("name"), tree_id=tree_id, line=inner.line)
            where += f" (inside {opened}, opened there)"
        raise BtmgError(where) from None
    if not top:
        raise BtmgError(f"{filename}: malformed XML: no document element")
    return top[0]


@dataclass(frozen=True)
class BtDocument:
    """A parsed tree file: its format (3 or 4), trees by ID, and the main tree's ID."""

    format: int
    trees: Mapping[str, XmlElement]
    main_tree_id: str
    filename: str = "<string>"
    models: tuple[XmlElement, ...] = ()  # the <TreeNodesModel> elements

    def build(
        self,
        tree_id: str | None = None,
        *,
        registry: NodeRegistry | None = None,
        blackboard: Blackboard | Mapping[str, object] | None = None,
        motion: MotionInterface | None = None,
        feed: RobotStateFeed | None = None,
        sink: MotionGoalSink | None = None,
    ) -> BehaviorTree:
        """Build the tree `tree_id` (default: the main tree) with fresh nodes; `feed` and
        `sink` as `BehaviorTree`'s."""
        tree_id = self.main_tree_id if tree_id is None else tree_id
        if tree_id not in self.trees:
            raise BtmgError(
                f"{self.filename}: tree_id: no <BehaviorTree ID={tree_id!r}> (trees: {', '.join(self.trees)})"
            )
        registry = registry if registry is not None else default_registry()
        for model in self.models:
            check_model(model, registry, self.format, self.filename)
        builder = _Builder(self, registry)
        root = builder.build_tree(tree_id, ())
        return BehaviorTree(root, blackboard, motion=motion, tree_id=tree_id, feed=feed, sink=sink)


def parse_document(text: str | bytes, filename: str = "<string>") -> BtDocument:
    """Parse BehaviorTree.CPP XML text; nodes are checked when a tree is built."""
    root = parse_xml(text, filename)
    if root.tag != "root":
        raise BtmgError(f"{filename}: line {root.line}: expected <root> as the document element, got <{root.tag}>")
    allowed = {"main_tree_to_execute", "BTCPP_format"}
    extra = [a for a in root.attrib if a not in allowed]
    if extra:
        raise BtmgError(
            f"{filename}: line {root.line}: unknown attribute {extra[0]!r} of "
            "<root> (expected main_tree_to_execute, BTCPP_format)"
        )
    fmt_text = root.attrib.get("BTCPP_format", "3").strip()
    if fmt_text not in ("3", "4"):
        raise BtmgError(f'{filename}: line {root.line}: BTCPP_format: expected "3" or "4", got {fmt_text!r}')
    fmt = int(fmt_text)
    elements = [c for c in root.children if c.tag == "BehaviorTree"]
    for child in root.children:
        if child.tag == "include":
            raise BtmgError(f"{filename}: line {child.line}: <include> is not supported; put every tree in one file")
        if child.tag not in ("BehaviorTree", "TreeNodesModel"):
            raise BtmgError(
                f"{filename}: line {child.line}: unexpected <{child.tag}> under "
                "<root> (expected <BehaviorTree> or <TreeNodesModel>)"
            )
    if not elements:
        raise BtmgError(f"{filename}: line {root.line}: no <BehaviorTree> in the file")
    trees: dict[str, XmlElement] = {}
    for element in elements:
        tree_id = element.attrib.get("ID")
        if tree_id is None and len(elements) == 1:
            tree_id = "MainTree"
        if not tree_id:
            raise BtmgError(
                f"{filename}: line {element.line}: <BehaviorTree> needs an ID when the file has several trees"
            )
        if tree_id in trees:
            raise BtmgError(
                f"{filename}: line {element.line}: tree {tree_id!r} is defined "
                f"twice (first at line {trees[tree_id].line})"
            )
        bad = [a for a in element.attrib if a != "ID" and a not in IGNORED_ATTRIBUTES]
        if bad:
            raise BtmgError(
                f"{filename}: tree {tree_id!r}, line {element.line}: unknown attribute {bad[0]!r} of <BehaviorTree>"
            )
        if len(element.children) != 1:
            raise BtmgError(
                f"{filename}: tree {tree_id!r}, line {element.line}: a "
                f"<BehaviorTree> needs exactly one root node, got "
                f"{len(element.children)}"
            )
        trees[tree_id] = element
    main = root.attrib.get("main_tree_to_execute")
    if main is not None:
        main = main.strip()
        if main not in trees:
            raise BtmgError(
                f"{filename}: line {root.line}: main_tree_to_execute={main!r} is "
                f"not a tree of this file (trees: {', '.join(trees)})"
            )
    elif fmt == 3 and len(trees) > 1:
        raise BtmgError(
            f"{filename}: line {root.line}: main_tree_to_execute is required in a "
            f"v3 file with several trees (trees: {', '.join(trees)})"
        )
    else:
        main = next(iter(trees))
    models = tuple(c for c in root.children if c.tag == "TreeNodesModel")
    return BtDocument(format=fmt, trees=trees, main_tree_id=main, filename=filename, models=models)


def read_document(path: str | os.PathLike[str]) -> BtDocument:
    """Read and parse a tree file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BtmgError(f"path: cannot read tree file {str(path)!r}: {exc.strerror}") from None
    return parse_document(data, str(path))


def load_tree_from_string(
    text: str | bytes,
    *,
    tree_id: str | None = None,
    registry: NodeRegistry | None = None,
    blackboard: Blackboard | Mapping[str, object] | None = None,
    motion: MotionInterface | None = None,
    filename: str = "<string>",
    feed: RobotStateFeed | None = None,
    sink: MotionGoalSink | None = None,
) -> BehaviorTree:
    """Build a `BehaviorTree` from XML text (the main tree unless `tree_id` is given)."""
    return parse_document(text, filename).build(
        tree_id, registry=registry, blackboard=blackboard, motion=motion, feed=feed, sink=sink
    )


def load_tree_from_file(
    path: str | os.PathLike[str],
    *,
    tree_id: str | None = None,
    registry: NodeRegistry | None = None,
    blackboard: Blackboard | Mapping[str, object] | None = None,
    motion: MotionInterface | None = None,
    feed: RobotStateFeed | None = None,
    sink: MotionGoalSink | None = None,
) -> BehaviorTree:
    """Build a `BehaviorTree` from an XML file (the main tree unless `tree_id` is given)."""
    return read_document(path).build(
        tree_id, registry=registry, blackboard=blackboard, motion=motion, feed=feed, sink=sink
    )


def load_tree(
    source: str | bytes | os.PathLike[str],
    *,
    tree_id: str | None = None,
    registry: NodeRegistry | None = None,
    blackboard: Blackboard | Mapping[str, object] | None = None,
    motion: MotionInterface | None = None,
    feed: RobotStateFeed | None = None,
    sink: MotionGoalSink | None = None,
    filename: str | None = None,
) -> BehaviorTree:
    """Build a tree from XML text (a string starting with '<') or from a file path; `feed`
    and `sink` (`btmg_oc.bt.blackboard_io`) connect a BehaviorTree.CPP-style tree to the robot.
    `filename`: the file XML text came from, for its errors (default "<string>")."""
    kwargs = {"tree_id": tree_id, "registry": registry, "blackboard": blackboard, "motion": motion}
    if isinstance(source, bytes) or (isinstance(source, str) and source.lstrip().startswith("<")):
        return load_tree_from_string(source, **kwargs, feed=feed, sink=sink, filename=filename or "<string>")  # type: ignore[arg-type]
    if not isinstance(source, str | os.PathLike):
        raise BtmgError(f"source: expected XML text or a file path, got {source!r}")
    return load_tree_from_file(source, **kwargs, feed=feed, sink=sink)  # type: ignore[arg-type]


class _Builder:
    """Turns the XML elements of one document into fresh node instances."""

    def __init__(self, document: BtDocument, registry: NodeRegistry) -> None:
        self.doc = document
        self.registry = registry
        self.nodes = 0  # built so far (SubTrees expanded): bounded by MAX_TREE_NODES
        self.depth = 0  # of the node being built: bounded by MAX_TREE_DEPTH

    def _error(self, element: XmlElement, tag: str, tree_id: str, message: str) -> BtmgError:
        # the name the node would get: its name attribute, else (as BT.CPP) its type or the
        # SubTree's ID
        default = element.attrib.get("ID", tag) if tag in ("SubTree", "SubTreePlus") else tag
        where = node_location(
            tag, element.attrib.get("name", default), tree_id=tree_id, line=element.line, file=self.doc.filename
        )
        return BtmgError(f"{where}: {message}")

    def build_tree(self, tree_id: str, expanding: tuple[str, ...]) -> Behaviour:
        element = self.doc.trees[tree_id]
        return self.build_node(element.children[0], tree_id, (*expanding, tree_id))

    def build_node(self, element: XmlElement, tree_id: str, expanding: tuple[str, ...]) -> Behaviour:
        self.nodes += 1
        if self.nodes > MAX_TREE_NODES:
            raise self._error(
                element,
                element.tag,
                tree_id,
                f"the tree has more than {MAX_TREE_NODES} nodes with its SubTrees expanded; expected at most "
                f"{MAX_TREE_NODES} (MAX_TREE_NODES)",
            )
        if self.depth >= MAX_TREE_DEPTH:
            raise self._error(
                element,
                element.tag,
                tree_id,
                f"nodes nested more than {MAX_TREE_DEPTH} deep with the SubTrees expanded; expected at most "
                f"{MAX_TREE_DEPTH} levels (MAX_TREE_DEPTH)",
            )
        self.depth += 1
        try:
            return self._build_node(element, tree_id, expanding)
        finally:
            self.depth -= 1

    def _build_node(self, element: XmlElement, tree_id: str, expanding: tuple[str, ...]) -> Behaviour:
        tag = element.tag
        attrib = dict(element.attrib)
        if tag in GENERIC_TAGS:
            type_id = attrib.pop("ID", None)
            if not type_id:
                raise self._error(element, tag, tree_id, f'the generic <{tag}> form needs ID="<node type>"')
            if type_id in ("SubTree", "SubTreePlus"):
                raise self._error(element, tag, tree_id, "write <SubTree ID=...> directly")
            tag = type_id
        if tag in ("SubTree", "SubTreePlus"):
            return self._build_subtree(element, tag, attrib, tree_id, expanding)
        name = attrib.pop("name", None)
        ports: dict[str, str] = {}
        for key, value in attrib.items():
            if key.startswith("_"):
                if key in IGNORED_ATTRIBUTES:
                    continue
                raise self._error(
                    element,
                    tag,
                    tree_id,
                    f"unsupported attribute {key!r} "
                    "(BehaviorTree.CPP pre/post conditions and scripts are not "
                    "supported)",
                )
            ports[key] = value
        if tag not in self.registry:
            raise self._error(
                element,
                tag,
                tree_id,
                f"unknown node type {tag!r} (registered: {self.registry.describe()}; or a <SubTree ID=...>)",
            )
        spec = self.registry.get(tag)
        if self.doc.format not in spec.formats:
            hint = f" ({spec.hint})" if spec.hint else ""
            raise self._error(element, tag, tree_id, f"<{tag}> is not a BehaviorTree.CPP v{self.doc.format} node{hint}")
        renames = spec.renames.get(self.doc.format, {})
        if renames:
            for key in list(ports):
                if key in renames:
                    ports[renames[key]] = ports.pop(key)
                elif key in renames.values():
                    old = next(k for k, v in renames.items() if v == key)
                    raise self._error(
                        element, tag, tree_id, f"unknown port {key!r} (a v{self.doc.format} file calls it {old!r})"
                    )
        kind = spec.kind
        if element.children and kind in (NodeKind.ACTION, NodeKind.CONDITION):
            raise self._error(
                element, tag, tree_id, f"a leaf ({kind.value}) takes no children, got {len(element.children)}"
            )
        if kind is NodeKind.CONTROL and not element.children:
            raise self._error(element, tag, tree_id, "a control node needs at least one child")
        if kind is NodeKind.DECORATOR and len(element.children) != 1:
            raise self._error(
                element, tag, tree_id, f"a decorator needs exactly one child, got {len(element.children)}"
            )
        generic = GENERIC_TAGS.get(element.tag)
        if generic is not None and _leafish(generic) != _leafish(kind):
            raise self._error(element, tag, tree_id, f"{tag!r} is a {kind.value} node, not a <{element.tag}>")
        children = [self.build_node(child, tree_id, expanding) for child in element.children]
        source = NodeSource(tag=tag, tree_id=tree_id, line=element.line, file=self.doc.filename)
        return self.registry.create(tag, name=name, ports=ports, children=children, source=source)

    def _build_subtree(
        self, element: XmlElement, tag: str, attrib: dict[str, str], tree_id: str, expanding: tuple[str, ...]
    ) -> Behaviour:
        fmt = self.doc.format
        if tag == "SubTreePlus" and fmt != 3:
            raise self._error(
                element, tag, tree_id, "<SubTreePlus> is BehaviorTree.CPP v3; in v4 <SubTree> takes the same remapping"
            )
        sub_id = attrib.pop("ID", None)
        name = attrib.pop("name", None)
        if not sub_id:
            raise self._error(element, tag, tree_id, 'needs ID="<tree ID>"')
        if element.children:
            raise self._error(element, tag, tree_id, "a <SubTree> takes no child elements")
        if sub_id not in self.doc.trees:
            raise self._error(
                element, tag, tree_id, f"unknown SubTree ID {sub_id!r} (trees: {', '.join(self.doc.trees)})"
            )
        if sub_id in expanding:
            chain = " -> ".join((*expanding, sub_id))
            raise self._error(element, tag, tree_id, f"SubTree {sub_id!r} includes itself ({chain})")
        autoremap = False
        shared = False
        v3_plain = fmt == 3 and tag == "SubTree"
        flags = {"_autoremap": fmt == 4, "__autoremap": tag == "SubTreePlus", "__shared_blackboard": v3_plain}
        remap: dict[str, object] = {}
        for key, value in attrib.items():
            if key in IGNORED_ATTRIBUTES:
                continue
            if key in flags:
                if not flags[key]:
                    raise self._error(
                        element, tag, tree_id, f"attribute {key!r} is not valid for <{tag}> in a v{fmt} file"
                    )
                try:
                    flag = bool(_BOOL.parse(value))
                except BtmgError as exc:
                    raise self._error(element, tag, tree_id, f"{key}: {exc}") from None
                if key == "__shared_blackboard":
                    shared = flag
                else:
                    autoremap = flag
                continue
            if key.startswith("_"):
                raise self._error(element, tag, tree_id, f"unsupported attribute {key!r}")
            if v3_plain:
                # v3 <SubTree> remaps to plain parent keys: a="b" means {b}
                try:
                    ref = parse_reference(value, key)
                except BtmgError as exc:
                    raise self._error(element, tag, tree_id, f"port {key!r}: {exc}") from None
                plain = value.strip()
                if ref is None and (not plain or any(c in plain for c in " {}")):
                    raise self._error(
                        element,
                        tag,
                        tree_id,
                        f"port {key!r}: expected a blackboard key of the parent tree, got {value!r}",
                    )
                value = "{" + (ref if ref is not None else plain) + "}"
            remap[key] = value
        child = self.build_tree(sub_id, expanding)
        source = NodeSource(tag="SubTree", tree_id=tree_id, line=element.line, file=self.doc.filename)
        return SubTree(
            child, name or sub_id, tree_id=sub_id, remap=remap, autoremap=autoremap, shared=shared, source=source
        )


def _leafish(kind: NodeKind) -> bool:
    return kind in (NodeKind.ACTION, NodeKind.CONDITION)
