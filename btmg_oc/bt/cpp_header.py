"""A C++ header for BehaviorTree.CPP v4 users: btmg-oc's node types declared as BT.CPP classes.

`cpp_header(node_types)` returns the text of one header that declares, per node type (tag ->
node class; `registered_node_types(registry)` gives every one a registry holds, `model_node_types`
of `xml_writer` the ones a tree uses), a class `btmg::<Tag>` on the BT.CPP base that fits it, with
`static BT::PortsList providedPorts()` listing each port as the `<TreeNodesModel>` of
`write_tree` does: its direction (`BT::InputPort` / `BT::OutputPort`), C++ type
(`PORT_TYPE_NAMES`), default and description (with the unit). The header also declares the port
types `btmg::Direction` and `btmg::Rotation` with `BT::convertFromString` specialisations that
parse their strings as btmg-oc's loader does (`btmg_oc.bt.ports`), and an inline
`btmg::registerBtmgNodes(factory)` that registers every class under its tag.

The bases: a condition is a `BT::ConditionNode` (`tick()`); an action whose class keeps state
over an activation (it overrides `initialise` or `on_halt`) is a `BT::StatefulActionNode`
(`onStart()`, `onRunning()`, `onHalted()`), any other action a `BT::SyncActionNode` (`tick()`,
never RUNNING); control nodes and decorators of the user's are `BT::ControlNode` /
`BT::DecoratorNode` (`tick()`). Those behaviour methods are only declared: the BT.CPP user
defines them, in a .cpp file that includes the header.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterable, Mapping
from string import Template

from btmg_oc.bt.node import ActionNode, BtNode, NodeKind
from btmg_oc.bt.nodes_model import BUILTIN_TAGS, PORT_TYPE_NAMES, model_default, model_description
from btmg_oc.bt.ports import AXES, ROTATION_DOWN, UNIT_TOLERANCE, Port, PortDirection, PortType
from btmg_oc.bt.registry import NodeRegistry
from btmg_oc.errors import BtmgError

# Names the header itself declares in namespace btmg: no node class may take them.
_HEADER_NAMES = frozenset({"Direction", "Rotation", "detail", "registerBtmgNodes"})
_CPP_KEYWORDS = frozenset(
    "alignas alignof and and_eq asm auto bitand bitor bool break case catch char char8_t char16_t char32_t class "
    "compl concept const consteval constexpr constinit const_cast continue co_await co_return co_yield decltype "
    "default delete do double dynamic_cast else enum explicit export extern false float for friend goto if inline "
    "int long mutable namespace new noexcept not not_eq nullptr operator or or_eq private protected public "
    "register reinterpret_cast requires return short signed sizeof static static_assert static_cast struct switch "
    "template this thread_local throw true try typedef typeid typename union unsigned using virtual void volatile "
    "wchar_t while xor xor_eq".split()
)
# The characters BehaviorTree.CPP refuses in a port name (`findForbiddenChar`).
_FORBIDDEN_IN_PORT = frozenset(" \t\n\r<>&\"'/\\:*?|.")


def registered_node_types(registry: NodeRegistry) -> dict[str, type[BtNode]]:
    """Every node type of `registry` valid in BehaviorTree.CPP v4 that is not one of BT.CPP's own
    (`BUILTIN_TAGS`), by tag (sorted). A tag valid only in v3 (SequenceStar, the v3 spelling
    RetryUntilSuccesful) has no v4 class to declare."""
    if not isinstance(registry, NodeRegistry):
        raise BtmgError(f"registry: expected a NodeRegistry, got {registry!r}")
    out: dict[str, type[BtNode]] = {}
    for tag in registry.tags():
        spec = registry.get(tag)
        if tag not in BUILTIN_TAGS and 4 in spec.formats and not spec.options:
            out[tag] = spec.cls
    return out


# ---------------------------------------------------------------- C++ text


def cpp_string(text: str) -> str:
    """`text` as a C++ string literal (UTF-8 kept; quotes, backslashes, control characters escaped)."""
    out = []
    for char in text:
        if char in '"\\':
            out.append("\\" + char)
        elif char == "\n":
            out.append("\\n")
        elif ord(char) < 32 or ord(char) == 127:
            out.append(f"\\{ord(char):03o}")  # octal: at most 3 digits, so no digit after it is eaten
        else:
            out.append(char)
    return '"' + "".join(out) + '"'


def _number(x: float) -> str:
    """A double as a C++ literal that reads back exactly."""
    text = repr(float(x) + 0.0)
    return text if any(c in text for c in ".e") else text + ".0"


def _check_tag(tag: str, cls: type[BtNode]) -> None:
    ascii_identifier = tag.isascii() and tag.isidentifier() and tag[:1].isalpha()
    if not ascii_identifier or "__" in tag or tag in _CPP_KEYWORDS or tag in _HEADER_NAMES:
        raise BtmgError(
            f"node type {tag!r} ({cls.__name__}): not usable as a C++ class name in namespace btmg "
            f"(expected ASCII letters, digits and '_', starting with a letter, no '__', not a C++ keyword nor "
            f"one of {', '.join(sorted(_HEADER_NAMES))}); register the class under another tag"
        )


def _check_port(tag: str, port: Port) -> None:
    name = port.name
    if not name[:1].isascii() or not name[:1].isalpha() or any(c in _FORBIDDEN_IN_PORT or ord(c) < 32 for c in name):
        raise BtmgError(
            f"node type {tag!r}, port {name!r}: BehaviorTree.CPP refuses the name (expected a first letter a-z or "
            "A-Z and none of space, tab, < > & \" ' / \\ : * ? | .)"
        )


def stateful(cls: type[BtNode]) -> bool:
    """Whether an action class keeps state over an activation (it overrides `initialise` or
    `on_halt`): in BehaviorTree.CPP a `StatefulActionNode`, else a `SyncActionNode`."""
    return any(getattr(cls, name) is not getattr(ActionNode, name) for name in ("initialise", "on_halt"))


def cpp_base(cls: type[BtNode]) -> str:
    """The BehaviorTree.CPP base class the header derives `cls`'s class from."""
    kind = cls.KIND
    if kind is NodeKind.ACTION:
        return "BT::StatefulActionNode" if stateful(cls) else "BT::SyncActionNode"
    if kind is NodeKind.CONDITION:
        return "BT::ConditionNode"
    if kind is NodeKind.CONTROL:
        return "BT::ControlNode"
    if kind is NodeKind.DECORATOR:
        return "BT::DecoratorNode"
    raise BtmgError(f"{cls.__name__}: a {kind.value} node has no class of its own in BehaviorTree.CPP")


# What the user defines, per base, with the btmg-oc method each one plays.
_TICK = "BT::NodeStatus tick() override;"
_METHODS = {
    "BT::StatefulActionNode": (
        "// btmg-oc's initialise() and first update(): start; SUCCESS, FAILURE or RUNNING",
        "BT::NodeStatus onStart() override;",
        "// btmg-oc's update() on the next ticks, while RUNNING",
        "BT::NodeStatus onRunning() override;",
        "// btmg-oc's on_halt(): halted while RUNNING",
        "void onHalted() override;",
    ),
    "BT::SyncActionNode": ("// btmg-oc's update(): SUCCESS or FAILURE, never RUNNING", _TICK),
    "BT::ConditionNode": ("// btmg-oc's check(): SUCCESS when it holds, else FAILURE", _TICK),
    "BT::ControlNode": ("// ticks the children (children_nodes_)", _TICK),
    "BT::DecoratorNode": ("// ticks the child (child_node_)", _TICK),
}


def port_declaration(port: Port) -> str:
    """One entry of `providedPorts()`, e.g. `BT::InputPort<double>("tolerance", "0.005", "arrival
    radius [m]")`. Defaults are given as text, which BT.CPP parses like an XML attribute: a typed
    double default would be kept as `std::to_string(x)` (6 decimals)."""
    function = "BT::InputPort" if port.direction is PortDirection.INPUT else "BT::OutputPort"
    args = [cpp_string(port.name)]
    default = model_default(port)
    if default is not None:
        # a bool is constructible from a string literal (a pointer: always true), so BT.CPP would take
        # "false" as true; a std::string is kept as the text
        args.append(f"std::string({cpp_string(default)})" if port.type is PortType.BOOL else cpp_string(default))
    args.append(cpp_string(model_description(port)))
    return f"{function}<{PORT_TYPE_NAMES[port.type]}>({', '.join(args)})"


def _doc_lines(cls: type[BtNode]) -> list[str]:
    doc = inspect.getdoc(cls) or ""
    first = doc.split("\n\n", 1)[0].replace("`", "")
    # a trailing backslash would splice the next line into the comment
    lines = [line.rstrip().rstrip("\\") for line in first.splitlines() if line.strip()]
    return [f"/// {line}" for line in lines] + [f"/// btmg-oc: {cls.__module__}.{cls.__qualname__}, {cls.KIND.value}"]


def class_declaration(tag: str, cls: type[BtNode]) -> list[str]:
    """The lines declaring `cls` as the class `<tag>` (in namespace btmg)."""
    _check_tag(tag, cls)
    base = cpp_base(cls)
    for port in cls.PORTS:
        _check_port(tag, port)
    lines = _doc_lines(cls)
    lines += [f"class {tag} : public {base}", "{", "public:"]
    lines.append(f"  {tag}(const std::string& name, const BT::NodeConfig& config) : {base}(name, config)")
    lines += ["  {", "  }", "", "  static BT::PortsList providedPorts()", "  {"]
    if cls.PORTS:
        lines.append("    return {")
        lines += [f"      {port_declaration(port)}," for port in cls.PORTS]
        lines.append("    };")
    else:
        lines.append("    return {};")
    lines += ["  }", ""]
    lines += [f"  {line}" for line in _METHODS[base]]
    lines.append("};")
    return lines


# The port types and the helpers that parse them ($-fields filled from `btmg_oc.bt.ports`).
_PORT_TYPES = Template("""\
/// A direction in world: a unit 3-vector, written as an axis ($axes, optionally signed: "-z") or as
/// "a;b;c" (or "a,b,c") whose norm is 1 within $tolerance_text.
struct Direction
{
  std::array<double, 3> xyz{ 0.0, 0.0, 1.0 };
};

/// A target orientation in world: "keep" (or empty; keep == true: the motion generator keeps its own),
/// "down" (the tool pointing down) or "roll;pitch;yaw" (rad; R = Rz(yaw) Ry(pitch) Rx(roll)).
struct Rotation
{
  bool keep = true;
  /// row-major; the columns are the tool's axes in world
  std::array<double, 9> matrix{ 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0 };
};

namespace detail
{
inline constexpr double kUnitTolerance = $tolerance;
inline constexpr std::array<double, 9> kRotationDown{ $down };

inline BT::StringView trimmed(BT::StringView text)
{
  const auto first = text.find_first_not_of(" \\t\\n\\r\\f\\v");
  if(first == BT::StringView::npos)
  {
    return {};
  }
  return text.substr(first, text.find_last_not_of(" \\t\\n\\r\\f\\v") - first + 1);
}

inline std::string lowered(BT::StringView text)
{
  std::string out(text);
  for(char& c : out)
  {
    c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  }
  return out;
}

// One number as btmg-oc reads it (Python's float()): blanks around it, an optional sign, "inf".
inline bool parseNumber(BT::StringView text, double& out)
{
  text = trimmed(text);
  if(!text.empty() && text.front() == '+')
  {
    text.remove_prefix(1);
    if(!text.empty() && text.front() == '-')
    {
      return false;
    }
  }
  const char* end = text.data() + text.size();
  const auto result = std::from_chars(text.data(), end, out);
  return !text.empty() && result.ec == std::errc() && result.ptr == end;
}

// Finite numbers separated by ';' (by ',' when there is no ';'), as btmg-oc splits vectors.
inline bool parseFiniteNumbers(BT::StringView text, std::vector<double>& out)
{
  const char separator = text.find(';') != BT::StringView::npos ? ';' : ',';
  out.clear();
  while(true)
  {
    const auto end = text.find(separator);
    double value = 0.0;
    if(!parseNumber(text.substr(0, end), value) || !std::isfinite(value))
    {
      return false;
    }
    out.push_back(value);
    if(end == BT::StringView::npos)
    {
      return true;
    }
    text.remove_prefix(end + 1);
  }
}
}  // namespace detail""")

# BT::convertFromString of the port types: the loader's rules (`_to_direction`, `_to_rotation`
# of `btmg_oc.bt.ports`) and its messages; $axes: one `if` per axis name.
_CONVERTERS = Template("""\
template <>
inline btmg::Direction convertFromString<btmg::Direction>(StringView str)
{
  const std::string text = btmg::detail::lowered(btmg::detail::trimmed(str));
  const double sign = !text.empty() && text.front() == '-' ? -1.0 : 1.0;
  const auto start = text.find_first_not_of("+-");
  const std::string axis = start == std::string::npos ? std::string() : text.substr(start);
$axes
  std::vector<double> v;
  if(btmg::detail::parseFiniteNumbers(str, v) && v.size() == 3 &&
     std::abs(std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) - 1.0) <=
         btmg::detail::kUnitTolerance)
  {
    return btmg::Direction{ { v[0], v[1], v[2] } };
  }
  throw RuntimeError($direction_message, str, "'");
}

template <>
inline btmg::Rotation convertFromString<btmg::Rotation>(StringView str)
{
  const std::string text = btmg::detail::lowered(btmg::detail::trimmed(str));
  btmg::Rotation r;
  if(text.empty() || text == "keep")
  {
    return r;
  }
  r.keep = false;
  if(text == "down")
  {
    r.matrix = btmg::detail::kRotationDown;
    return r;
  }
  std::vector<double> rpy;
  if(!btmg::detail::parseFiniteNumbers(text, rpy) || rpy.size() != 3)
  {
    throw RuntimeError($rotation_message, str, "'");
  }
  const double cr = std::cos(rpy[0]), sr = std::sin(rpy[0]);
  const double cp = std::cos(rpy[1]), sp = std::sin(rpy[1]);
  const double cy = std::cos(rpy[2]), sy = std::sin(rpy[2]);
  r.matrix = { cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
               sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
               -sp,     cp * sr,                cp * cr };
  return r;
}""")


def _port_types() -> list[str]:
    """The port types btmg::Direction and btmg::Rotation, and the helpers that parse them."""
    text = _PORT_TYPES.substitute(
        axes=", ".join(f'"{name}"' for name in AXES),
        tolerance_text=f"{UNIT_TOLERANCE:g}",
        tolerance=_number(UNIT_TOLERANCE),
        down=", ".join(_number(x) for x in ROTATION_DOWN.ravel()),
    )
    return text.splitlines()


def _converters() -> list[str]:
    """The `BT::convertFromString` specialisations of the port types."""
    axes = []
    for name, vector in AXES.items():
        values = ", ".join(f"sign * {_number(x)}" for x in vector)
        axes += [f'  if(axis == "{name}")', "  {", f"    return btmg::Direction{{ {{ {values} }} }};", "  }"]
    text = _CONVERTERS.substitute(
        axes="\n".join(axes),
        # the loader's own messages: "expected <form>, got '<text>'"
        direction_message=cpp_string(f"expected {Port('direction', PortType.DIRECTION).expected()}, got '"),
        rotation_message=cpp_string(f"expected {Port('rotation', PortType.ROTATION).expected()}, got '"),
    )
    return text.splitlines()


_PREAMBLE = """\
// What it declares: per btmg-oc node type a class in namespace btmg on the BehaviorTree.CPP base
// that fits it, with providedPorts() as the <TreeNodesModel> of `btmg-oc tree export` lists
// them (names, directions, types, defaults, descriptions with units); the port types
// btmg::Direction and btmg::Rotation with the BT::convertFromString that reads them as
// btmg-oc does; and btmg::registerBtmgNodes(factory), which registers every class under its ID.
//
// What you write: the behaviour methods each class declares (tick(), or onStart(), onRunning()
// and onHalted()), in a .cpp file that includes this header, reaching your robot by your own
// means (a blackboard entry, a pointer you set up before ticking). The btmg-oc class named
// above each class documents the semantics to keep.
//
// Defaults are written as text, which BT.CPP parses like an XML attribute."""


def cpp_header(node_types: Mapping[str, type[BtNode]], *, comment: str | Iterable[str] | None = None) -> str:
    """The C++ header (BehaviorTree.CPP v4, C++17) declaring `node_types` (tag -> node class, in
    the order given; see the module doc). `comment`: lines put at the top. Raises `BtmgError`
    for a type with no C++ form (a tag or port name C++ or BT.CPP cannot take, a SubTree)."""
    if not isinstance(node_types, Mapping):
        raise BtmgError(f"node_types: expected a mapping of tag -> node class, got {node_types!r}")
    classes = []
    for tag, cls in node_types.items():
        if not (isinstance(cls, type) and issubclass(cls, BtNode)):
            raise BtmgError(f"node type {tag!r}: expected a btmg_oc.bt node class, got {cls!r}")
        classes += class_declaration(tag, cls) + [""]
    head = "\n".join([comment] if isinstance(comment, str) else list(comment or [])).splitlines()
    lines = [f"// {line}".rstrip() for line in head] + (["//"] if head else [])
    lines += _PREAMBLE.splitlines()
    lines += ["#pragma once", ""]
    includes = ["array", "charconv", "cctype", "cmath", "string", "system_error", "vector"]
    lines += ["#include <behaviortree_cpp/bt_factory.h>", ""] + [f"#include <{name}>" for name in includes]
    lines += ["", "namespace btmg", "{", *_port_types(), "}  // namespace btmg", ""]
    lines += ["namespace BT", "{"] + _converters() + ["}  // namespace BT", ""]
    lines += ["namespace btmg", "{", *classes]
    lines += [
        "/// Registers every class above under its btmg-oc ID (the tag in the XML).",
        "inline void registerBtmgNodes([[maybe_unused]] BT::BehaviorTreeFactory& factory)",
        "{",
    ]
    lines += [f"  factory.registerNodeType<btmg::{tag}>({cpp_string(tag)});" for tag in node_types]
    lines += ["}", "}  // namespace btmg", ""]
    return "\n".join(lines)
