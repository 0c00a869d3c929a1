"""The `<TreeNodesModel>` of BehaviorTree.CPP XML: the declarations of a file's node types.

A model declares, per node type (`<Action ID="MoveTo">`, also Condition, Control, Decorator),
its ports (`<input_port>`, `<output_port>`, `<inout_port>`) with a name, a type, a default and
a description. `model_port` writes one port from a node class's `Port` (type name from
`PORT_TYPE_NAMES`, description ending in the unit, e.g. "[m]"); `check_model` compares the
model of a file read against the registered node classes: a port whose type (or direction)
does not match its class's declaration, or is a type name the project does not know for it,
is an error naming the node, the port and the line. Node types that are not registered (a C++
class of the user's) are not judged.
"""

from __future__ import annotations

from xml.sax.saxutils import escape, quoteattr

from btmg_oc.bt.node import NodeKind
from btmg_oc.bt.ports import Port, PortDirection, PortType, format_literal
from btmg_oc.bt.registry import NodeRegistry
from btmg_oc.errors import BtmgError

# The type each PortType is declared with in a <TreeNodesModel> (BehaviorTree.CPP's C++ names
# for the scalars; the loader parses vectors, directions and rotations from these strings).
PORT_TYPE_NAMES = {
    PortType.FLOAT: "double",
    PortType.INT: "int",
    PortType.BOOL: "bool",
    PortType.STR: "std::string",
    PortType.VECTOR: "std::vector<double>",
    PortType.DIRECTION: "btmg::Direction",
    PortType.ROTATION: "btmg::Rotation",
}
# Other spellings a model written elsewhere may use, per type.
PORT_TYPE_ALIASES = {
    PortType.FLOAT: {"double", "float"},
    PortType.INT: {"int", "int32_t", "int64_t", "unsigned", "unsigned int", "uint32_t", "uint64_t", "long", "size_t"},
    PortType.BOOL: {"bool"},
    PortType.STR: {"std::string", "string", "std::string_view", "BT::StringView"},
    PortType.VECTOR: {"std::vector<double>", "std::vector<float>", "Eigen::Vector3d", "Vector3"},
    PortType.DIRECTION: {"btmg::Direction"},
    PortType.ROTATION: {"btmg::Rotation"},
}
# Types that declare nothing about the value.
ANY_TYPE_NAMES = frozenset({"", "AnyTypeAllowed", "BT::AnyTypeAllowed"})
# BehaviorTree.CPP's own node types: Groot2 knows them, the model leaves them out.
BUILTIN_TAGS = frozenset(
    {
        "Sequence",
        "ReactiveSequence",
        "SequenceWithMemory",
        "Fallback",
        "ReactiveFallback",
        "Parallel",
        "Inverter",
        "ForceSuccess",
        "ForceFailure",
        "Repeat",
        "RetryUntilSuccessful",
        "Timeout",
        "AlwaysSuccess",
        "AlwaysFailure",
        "Sleep",
    }
)


def port_type_of(type_name: str) -> PortType | None:
    """The PortType a model's type name stands for; None for "any" or an unknown name."""
    name = type_name.strip()
    for kind, names in PORT_TYPE_ALIASES.items():
        if name in names:
            return kind
    return None


def model_default(port: Port) -> str | None:
    """The default of `port` as a model (and the loader) writes it; None for a required port."""
    if port.required:
        return None
    default = port.default
    if isinstance(default, str):
        return default
    return format_literal(port, port.parse(default))


def model_description(port: Port) -> str:
    """The description of `port` in a model: its text, the vector length, the unit, e.g.
    "target, world (3 values) [m]"."""
    description = port.description.replace("`", "")
    if port.type is PortType.VECTOR and port.size:
        description = f"{description} ({port.size} values)" if description else f"{port.size} values"
    if port.unit:
        description = f"{description} [{port.unit}]" if description else f"[{port.unit}]"
    return description


def model_port(port: Port) -> str:
    """One port's `<input_port>` / `<output_port>` line of a `<TreeNodesModel>`."""
    element = "input_port" if port.direction is PortDirection.INPUT else "output_port"
    attrs = [f"name={quoteattr(port.name)}", f"type={quoteattr(PORT_TYPE_NAMES[port.type])}"]
    default = model_default(port)
    if default is not None:
        attrs.append(f"default={quoteattr(default)}")
    return f"<{element} " + " ".join(attrs) + f">{escape(model_description(port))}</{element}>"


_MODEL_KINDS = {
    "Action": NodeKind.ACTION,
    "Condition": NodeKind.CONDITION,
    "Control": NodeKind.CONTROL,
    "Decorator": NodeKind.DECORATOR,
    "SubTree": NodeKind.SUBTREE,
}
_PORT_ELEMENTS = {"input_port": PortDirection.INPUT, "output_port": PortDirection.OUTPUT, "inout_port": None}


def check_model(model, registry: NodeRegistry, fmt: int, filename: str) -> None:
    """Check a file's `<TreeNodesModel>` element (an `XmlElement`) against the registered node
    classes. Node types that are not registered are left alone (the file may declare more)."""
    for decl in model.children:
        kind = _MODEL_KINDS.get(decl.tag)
        type_id = decl.attrib.get("ID")
        if kind is None or not type_id:
            raise BtmgError(
                f"{filename}: line {decl.line}: <TreeNodesModel>: expected <Action|Condition|Control|Decorator|"
                f'SubTree ID="...">, got <{decl.tag}>'
            )
        if type_id not in registry:
            continue
        spec = registry.get(type_id)
        cls = spec.cls
        if kind is not NodeKind.SUBTREE and kind is not cls.KIND:
            raise BtmgError(
                f"{filename}: line {decl.line}: <TreeNodesModel> declares {type_id!r} as a {kind.value} node; "
                f"its class {cls.__name__} is a {cls.KIND.value} node"
            )
        renames = spec.renames.get(fmt, {})
        ports = {p.name: p for p in cls.PORTS}
        for element in decl.children:
            if element.tag not in _PORT_ELEMENTS:
                continue  # <description>, <MetadataFields>: for editors
            raw = element.attrib.get("name", "")
            name = renames.get(raw, raw)
            where = f"{filename}: line {element.line}: <TreeNodesModel> node {type_id!r}, port {raw!r}"
            if name not in ports:
                known = ", ".join(ports) or "none"
                raise BtmgError(f"{where}: the node class {cls.__name__} has no such port (ports: {known})")
            port = ports[name]
            direction = _PORT_ELEMENTS[element.tag]
            if direction is not None and direction is not port.direction:
                raise BtmgError(
                    f"{where}: declared as <{element.tag}>, but the node reads it as an {port.direction.value} port"
                )
            declared = element.attrib.get("type", "").strip()
            if declared in ANY_TYPE_NAMES:
                continue
            kind_of = port_type_of(declared)
            if kind_of is None:  # a type this port cannot be read as: the file means another node
                spellings = ", ".join(repr(n) for n in sorted(PORT_TYPE_ALIASES[port.type]))
                raise BtmgError(
                    f"{where}: unknown type {declared!r} for a {port.type.value} port (expected one of {spellings}, "
                    "or no type)"
                )
            if kind_of is not port.type:
                raise BtmgError(
                    f"{where}: type {declared!r} does not match the node's declaration "
                    f"({port.type.value}, written {PORT_TYPE_NAMES[port.type]!r}: {port.expected()})"
                )
