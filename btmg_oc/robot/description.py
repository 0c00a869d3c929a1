"""Robot and tool descriptions from `robots/`, merged into one URDF.

A robot lives in `robots/<name>/<name>.urdf` with a `base` root link and a `flange` link; a
tool lives in `robots/tools/<name>.urdf` with its root link mounted on the flange and a link
`tcp`. Merging both into one URDF text gives Pinocchio and Drake the very same model.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from btmg_oc.errors import BtmgError
from btmg_oc.resources import data_dir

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
