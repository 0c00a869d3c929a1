"""Robot and tool descriptions from `robots/`, merged into one URDF.

A robot lives in `robots/<name>/<name>.urdf` with a `base` root link and a `flange` link; a
tool lives in `robots/tools/<name>.urdf` with its root link mounted on the flange and a link
`tcp`. Merging both into one URDF text gives Pinocchio and Drake the very same model.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.resources import data_dir
from btmg_oc.rotations import rpy_to_matrix

DRAKE_NAMESPACE = "http://drake.mit.edu"


@dataclass(frozen=True)
class Description:
    """A robot with its tool as one URDF text. `name` is e.g. "iiwa14+peg45"."""

    robot: str
    tool: str | None
    urdf: str

    @property
    def name(self) -> str:
        return self.robot if self.tool is None else f"{self.robot}+{self.tool}"


def available_robots() -> list[str]:
    """Names of the robots in `robots/` (folders holding `<name>/<name>.urdf`)."""
    root = data_dir("robots")
    return sorted(p.name for p in root.iterdir() if (p / f"{p.name}.urdf").is_file())


def available_tools() -> list[str]:
    """Names of the tools in `robots/tools/`."""
    return sorted(p.stem for p in (data_dir("robots") / "tools").glob("*.urdf"))


def _parse(path: Path, field: str) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise BtmgError(f"{field}: cannot read URDF {path}: {exc}") from None


def load_description(robot: str = "iiwa14", tool: str | None = "peg45") -> Description:
    """Merge `robots/<robot>/<robot>.urdf` and `robots/tools/<tool>.urdf` into one URDF.

    With `tool=None` a massless `tcp` link is put on the flange, so that every description
    has the frames `base`, `flange` and `tcp`.
    """
    robots = available_robots()
    if robot not in robots:
        raise BtmgError(f"robot: expected one of {robots}, got {robot!r}")
    arm = _parse(data_dir("robots") / robot / f"{robot}.urdf", "robot")
    links = {link.get("name") for link in arm.iter("link")}
    for needed in ("base", "flange"):
        if needed not in links:
            raise BtmgError(f"robot {robot!r}: its URDF has no link {needed!r}")

    if tool is None:
        ET.SubElement(arm, "link", name="tcp")
        tool_root = "tcp"
    else:
        tools = available_tools()
        if tool not in tools:
            raise BtmgError(f"tool: expected one of {tools} or None, got {tool!r}")
        tool_xml = _parse(data_dir("robots") / "tools" / f"{tool}.urdf", "tool")
        tool_links = [link.get("name") for link in tool_xml.findall("link")]
        if "tcp" not in tool_links:
            raise BtmgError(f"tool {tool!r}: its URDF has no link 'tcp'")
        clash = links.intersection(tool_links)
        if clash:
            raise BtmgError(f"tool {tool!r}: link names {sorted(clash)} clash with the robot's")
        children = {j.find("child").get("link") for j in tool_xml.findall("joint")}
        roots = [name for name in tool_links if name not in children]
        if len(roots) != 1:
            raise BtmgError(f"tool {tool!r}: expected one root link, found {roots}")
        tool_root = roots[0]
        for element in tool_xml:
            if element.tag in ("link", "joint", "material"):
                arm.append(element)
    mount = ET.SubElement(arm, "joint", name="tool_mount", type="fixed")
    ET.SubElement(mount, "parent", link="flange")
    ET.SubElement(mount, "child", link=tool_root)
    ET.SubElement(mount, "origin", xyz="0 0 0", rpy="0 0 0")
    arm.set("name", robot if tool is None else f"{robot}_{tool}")
    # Drake reads its URDF extensions by the literal prefix `drake:`, not by namespace URI.
    ET.register_namespace("drake", DRAKE_NAMESPACE)
    return Description(robot=robot, tool=tool, urdf=ET.tostring(arm, encoding="unicode"))


@dataclass(frozen=True)
class ToolBox:
    """A tool's collision box, read from its URDF: `centre` (m) and `half` extents (m) in
    the `tcp` frame, the box's axes those of `tcp`; `links` the tool's link names (its
    bodies in the merged model)."""

    centre: np.ndarray
    half: np.ndarray
    links: tuple[str, ...]


def tool_links(tool: str | None) -> tuple[str, ...]:
    """The link names of `robots/tools/<tool>.urdf` (its bodies in the merged model); () for None."""
    if tool is None:
        return ()
    tools = available_tools()
    if tool not in tools:
        raise BtmgError(f"tool: expected one of {tools} or None, got {tool!r}")
    return tuple(
        link.get("name") for link in _parse(data_dir("robots") / "tools" / f"{tool}.urdf", "tool").findall("link")
    )


def _origin(element: ET.Element | None) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, translation) of a URDF <origin> (identity where absent)."""
    if element is None:
        return np.eye(3), np.zeros(3)
    xyz = np.array([float(x) for x in element.get("xyz", "0 0 0").split()])
    rpy = [float(x) for x in element.get("rpy", "0 0 0").split()]
    return rpy_to_matrix(*rpy), xyz


def tool_box(tool: str) -> ToolBox:
    """The collision box of `robots/tools/<tool>.urdf` in its `tcp` frame. The tool must
    have exactly one collision geometry, a box whose axes are parallel to those of `tcp`."""
    tools = available_tools()
    if tool not in tools:
        raise BtmgError(f"tool: expected one of {tools}, got {tool!r}")
    root = _parse(data_dir("robots") / "tools" / f"{tool}.urdf", "tool")
    links = {link.get("name"): link for link in root.findall("link")}
    # Each link's pose in the tool's root link: walk the fixed joints from the root.
    parent_of = {j.find("child").get("link"): j for j in root.findall("joint")}
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def pose(name: str) -> tuple[np.ndarray, np.ndarray]:
        if name not in poses:
            joint = parent_of.get(name)
            if joint is None:
                poses[name] = (np.eye(3), np.zeros(3))
            else:
                R_p, p_p = pose(joint.find("parent").get("link"))
                R_j, p_j = _origin(joint.find("origin"))
                poses[name] = (R_p @ R_j, p_p + R_p @ p_j)
        return poses[name]

    boxes = [(name, c) for name, link in links.items() for c in link.findall("collision")]
    if len(boxes) != 1 or boxes[0][1].find("geometry/box") is None:
        raise BtmgError(f"tool {tool!r}: expected exactly one collision geometry, a box, in its URDF")
    name, collision = boxes[0]
    R_l, p_l = pose(name)
    R_c, p_c = _origin(collision.find("origin"))
    R_box, p_box = R_l @ R_c, p_l + R_l @ p_c
    if "tcp" not in links:
        raise BtmgError(f"tool {tool!r}: its URDF has no link 'tcp'")
    R_t, p_t = pose("tcp")
    R = R_t.T @ R_box
    if np.abs(np.abs(R) - np.eye(3)).max() > 1e-9 or not np.allclose(np.abs(R).sum(axis=0), 1.0):
        raise BtmgError(f"tool {tool!r}: its collision box's axes must be parallel to those of 'tcp'")
    size = np.array([float(x) for x in collision.find("geometry/box").get("size").split()])
    return ToolBox(centre=R_t.T @ (p_box - p_t), half=np.abs(R) @ (0.5 * size), links=tuple(links))
