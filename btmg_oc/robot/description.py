"""Robot and tool descriptions, merged into one URDF.

A robot lives in `robots/<name>/`: its `robot.toml` says where the arm's URDF is (a file
beside it, or one shipped by an installed Python package such as example-robot-data) and which
of its links are the `base` and the `flange`, and holds the settings that go with the arm (its
ready posture, its impedance gains). A folder with only `<name>.urdf` is a robot whose URDF has
links named `base` and `flange`. A tool lives in `robots/tools/<name>.urdf` with its root link
mounted on the flange and a link `tcp`. Merging arm and tool into one URDF text gives Pinocchio
and Drake the very same model; meshes keep their `package://` URIs, which Drake resolves through
the description's `packages` (a package name and its folder on this machine).

Frames: the arm's `base` stands in `world` at the description's base placement (identity:
`world` is `base`); `flange` is the mechanical interface; `tcp` is the tool's tip. Units: m, rad.
"""

from __future__ import annotations

import importlib.metadata
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.resources import data_dir
from btmg_oc.rotations import rpy_to_matrix

DRAKE_NAMESPACE = "http://drake.mit.edu"
ROBOT_FILE = "robot.toml"
# URDF elements that neither Pinocchio nor Drake reads (Drake warns about each one).
_IGNORED_TAGS = ("safety_controller",)


@dataclass(frozen=True)
class Description:
    """A robot with its tool as one URDF text. `name` is e.g. "iiwa14+peg45".

    packages: (package name, folder) pairs that resolve the URDF's `package://` URIs (meshes).
    base_position (m) and base_rpy (rad): the placement of `base` in `world`.
    ready_posture: the arm's relaxed joint configuration (rad), the IK's default preference.
    gains: the Cartesian impedance gains that go with the arm ((name, value) pairs of
    `btmg_oc.mg.ImpedanceGains` fields; tasks start from them).
    """

    robot: str
    tool: str | None
    urdf: str
    packages: tuple[tuple[str, str], ...] = ()
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ready_posture: tuple[float, ...] | None = None
    gains: tuple[tuple[str, float], ...] = field(default=(), compare=False)

    @property
    def name(self) -> str:
        return self.robot if self.tool is None else f"{self.robot}+{self.tool}"

    @property
    def placed(self) -> bool:
        """True when `base` is not at the `world` origin: the URDF then holds a link `world`
        and a fixed joint `world_to_base`, and both parsers place the arm from it."""
        return any(self.base_position) or any(self.base_rpy)


@dataclass(frozen=True)
class RobotSource:
    """What `robots/<name>/robot.toml` says: the arm's URDF file, the packages its meshes come
    from, the names of its base and flange links, and the settings that go with the arm."""

    name: str
    urdf: Path
    packages: tuple[tuple[str, str], ...]
    base_link: str
    flange_link: str
    tool_mount_rpy: tuple[float, float, float]
    joint_damping: float | None
    ready_posture: tuple[float, ...] | None
    gains: tuple[tuple[str, float], ...]


def _robot_folders() -> dict[str, Path]:
    root = data_dir("robots")
    return {
        p.name: p
        for p in sorted(root.iterdir())
        if p.is_dir() and ((p / ROBOT_FILE).is_file() or (p / f"{p.name}.urdf").is_file())
    }


def available_robots() -> list[str]:
    """Names of the robots in `robots/` (folders holding a `robot.toml` or `<name>.urdf`)."""
    return sorted(_robot_folders())


def available_tools() -> list[str]:
    """Names of the tools in `robots/tools/`."""
    return sorted(p.stem for p in (data_dir("robots") / "tools").glob("*.urdf"))


def _parse(path: Path, field: str) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise BtmgError(f"{field}: cannot read URDF {path}: {exc}") from None


def package_folder(distribution: str, package: str, where: str) -> Path:
    """The folder of ROS-style package `package` that the installed Python distribution
    `distribution` ships (cmeel wheels put it in `<site-packages>/cmeel.prefix/share/<package>`;
    any `share/<package>/` among the distribution's files is found)."""
    try:
        dist = importlib.metadata.distribution(distribution)
    except importlib.metadata.PackageNotFoundError:
        raise BtmgError(
            f"{where}: needs the Python package {distribution!r}, which is not installed (pip install {distribution})"
        ) from None
    cmeel = Path(str(dist.locate_file(f"cmeel.prefix/share/{package}")))
    if cmeel.is_dir():
        return cmeel
    for file in dist.files or ():  # another layout: the first share/<package>/ among its files
        parts = file.parts
        for i in range(len(parts) - 1):
            if parts[i] == "share" and parts[i + 1] == package:
                folder = Path(str(dist.locate_file(Path(*parts[: i + 2]))))
                if folder.is_dir():
                    return folder
    raise BtmgError(f"{where}: the package {distribution!r} has no folder share/{package}; reinstall it")


def ready_posture(name: str) -> tuple[float, ...]:
    """The ready posture (rad) that `robots/<name>/robot.toml` names: where a scene's robot
    starts when the scene gives no start joints."""
    posture = robot_source(name).ready_posture
    if posture is None:
        raise BtmgError(
            f"robots/{name}/{ROBOT_FILE} names no ready_posture; expected the scene's start joints q0 (rad)"
        )
    return tuple(float(x) for x in posture)


def robot_source(name: str) -> RobotSource:
    """Read `robots/<name>/robot.toml` (or take `robots/<name>/<name>.urdf` as it is)."""
    folders = _robot_folders()
    if name not in folders:
        raise BtmgError(f"robot: expected one of {sorted(folders)}, got {name!r}")
    folder = folders[name]
    where = f"robots/{name}/{ROBOT_FILE}"
    if not (folder / ROBOT_FILE).is_file():
        return RobotSource(name, folder / f"{name}.urdf", (), "base", "flange", (0.0, 0.0, 0.0), None, None, ())
    try:
        config = tomllib.loads((folder / ROBOT_FILE).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise BtmgError(f"{where}: cannot read it: {exc}") from None
    known = {"urdf", "ready_posture", "gains"}
    unknown = sorted(set(config) - known)
    if unknown:
        raise BtmgError(f"{where}: unknown entry {unknown[0]!r}; expected some of {sorted(known)}")
    urdf = config.get("urdf", {})
    if not isinstance(urdf, Mapping):
        raise BtmgError(f"{where} [urdf]: expected a table (file, and distribution/package for a packaged URDF)")
    keys = ("file", "distribution", "package", "base_link", "flange_link", "tool_mount_rpy", "joint_damping")
    unknown = sorted(set(urdf) - set(keys))
    if unknown:
        raise BtmgError(f"{where} [urdf]: unknown key {unknown[0]!r}; expected some of {', '.join(keys)}")
    for key in keys[:5]:
        if key in urdf and not (isinstance(urdf[key], str) and urdf[key]):
            raise BtmgError(f"{where} [urdf].{key}: expected a non-empty string, got {urdf[key]!r}")
    packages: tuple[tuple[str, str], ...] = ()
    if "distribution" in urdf:
        package = urdf.get("package", urdf["distribution"])
        share = package_folder(urdf["distribution"], package, where)
        packages = ((package, str(share)),)
        path = share / urdf.get("file", "")
    else:
        path = folder / urdf.get("file", f"{name}.urdf")
    if not path.is_file():
        raise BtmgError(f"{where} [urdf].file: no URDF at {path}")
    damping = urdf.get("joint_damping")
    if damping is not None and (isinstance(damping, bool) or not isinstance(damping, int | float) or damping < 0):
        raise BtmgError(f"{where} [urdf].joint_damping: expected a non-negative number (N*m*s/rad), got {damping!r}")
    posture = config.get("ready_posture")
    if posture is not None:
        if not (isinstance(posture, list) and posture and all(isinstance(x, int | float) for x in posture)):
            raise BtmgError(f"{where}.ready_posture: expected a list of joint positions (rad), got {posture!r}")
        posture = tuple(float(x) for x in posture)
    gains = config.get("gains", {})
    if not (
        isinstance(gains, Mapping)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in gains.values())
    ):
        raise BtmgError(f"{where} [gains]: expected a table of numbers (ImpedanceGains fields), got {gains!r}")
    return RobotSource(
        name=name,
        urdf=path,
        packages=packages,
        base_link=urdf.get("base_link", "base"),
        flange_link=urdf.get("flange_link", "flange"),
        tool_mount_rpy=_placement(urdf.get("tool_mount_rpy"), f"{where} [urdf].tool_mount_rpy", "rad"),
        joint_damping=None if damping is None else float(damping),
        ready_posture=posture,
        gains=tuple(gains.items()),
    )


def _arm_tree(source: RobotSource) -> ET.Element:
    """The arm's URDF with its base link named `base`, its flange link `flange`, and nothing
    beyond the flange (a shipped gripper: the tool takes its place)."""
    arm = _parse(source.urdf, "robot")
    links = {link.get("name") for link in arm.findall("link")}
    for role, link in (("base", source.base_link), ("flange", source.flange_link)):
        if link not in links:
            raise BtmgError(f"robot {source.name!r}: its URDF has no link {link!r} (its {role})")
        if link != role and role in links:
            raise BtmgError(f"robot {source.name!r}: its URDF already has a link {role!r} besides {link!r}")
    joints = arm.findall("joint")
    children: dict[str, list[ET.Element]] = {}
    for joint in joints:
        children.setdefault(joint.find("parent").get("link"), []).append(joint)
    beyond: set[str] = set()
    stack = [source.flange_link]
    while stack:
        for joint in children.get(stack.pop(), []):
            child = joint.find("child").get("link")
            beyond.add(child)
            stack.append(child)
            arm.remove(joint)
    for link in arm.findall("link"):
        if link.get("name") in beyond:
            arm.remove(link)
    rename = {source.base_link: "base", source.flange_link: "flange"}
    for element in arm.iter():
        if element.tag == "link" and element.get("name") in rename:
            element.set("name", rename[element.get("name")])
        elif element.tag in ("parent", "child") and element.get("link") in rename:
            element.set("link", rename[element.get("link")])
    for joint in arm.findall("joint"):
        for tag in _IGNORED_TAGS:
            for element in joint.findall(tag):
                joint.remove(element)
        if source.joint_damping is not None and joint.get("type") in ("revolute", "continuous", "prismatic"):
            dynamics = joint.find("dynamics")
            if dynamics is None:
                dynamics = ET.SubElement(joint, "dynamics")
            dynamics.set("damping", repr(source.joint_damping))
    # Drake makes an actuator per <transmission>; a URDF written for ROS control may have none
    # (example-robot-data's Panda): then every moving joint gets a direct drive.
    if arm.find("transmission") is None:
        for joint in arm.findall("joint"):
            if joint.get("type") in ("revolute", "continuous", "prismatic"):
                name = joint.get("name")
                transmission = ET.SubElement(
                    arm, "transmission", name=f"{name}_transmission", type="SimpleTransmission"
                )
                ET.SubElement(transmission, "joint", name=name)
                ET.SubElement(transmission, "actuator", name=f"{name}_motor")
                ET.SubElement(transmission, "mechanicalReduction").text = "1"
    return arm


def _placement(value: object, field: str, unit: str) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=float) if value is not None else np.zeros(3)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise BtmgError(f"{field}: expected 3 finite numbers ({unit}), got {value!r}")
    return (float(array[0]), float(array[1]), float(array[2]))


def load_description(
    robot: str = "iiwa14",
    tool: str | None = "peg45",
    base_position: object = None,
    base_rpy: object = None,
) -> Description:
    """Merge the arm of `robots/<robot>/` and `robots/tools/<tool>.urdf` into one URDF.

    With `tool=None` a massless `tcp` link is put on the flange, so that every description
    has the frames `base`, `flange` and `tcp`. `base_position` (m) and `base_rpy` (rad) place
    `base` in `world` (default: at the origin).
    """
    source = robot_source(robot)
    position = _placement(base_position, "base_position", "m, world")
    rpy = _placement(base_rpy, "base_rpy", "rad, roll pitch yaw")
    arm = _arm_tree(source)
    links = {link.get("name") for link in arm.iter("link")}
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
    # A tool stands on the flange turned by the arm's tool_mount_rpy (the Panda's by 135 deg
    # about z, so that its tool axes at the ready posture are those of the iiwa's).
    mount_rpy = " ".join(repr(x) for x in source.tool_mount_rpy) if any(source.tool_mount_rpy) else "0 0 0"
    ET.SubElement(mount, "origin", xyz="0 0 0", rpy=mount_rpy)
    if any(position) or any(rpy):
        # A link named `world` is the world body to Drake and the root frame to Pinocchio.
        if "world" in links:
            raise BtmgError(f"robot {robot!r}: its URDF has a link 'world'; it cannot be placed")
        ET.SubElement(arm, "link", name="world")
        placement = ET.SubElement(arm, "joint", name="world_to_base", type="fixed")
        ET.SubElement(placement, "parent", link="world")
        ET.SubElement(placement, "child", link="base")
        ET.SubElement(placement, "origin", xyz=" ".join(repr(x) for x in position), rpy=" ".join(repr(x) for x in rpy))
    arm.set("name", robot if tool is None else f"{robot}_{tool}")
    # Drake reads its URDF extensions by the literal prefix `drake:`, not by namespace URI.
    ET.register_namespace("drake", DRAKE_NAMESPACE)
    return Description(
        robot=robot,
        tool=tool,
        urdf=ET.tostring(arm, encoding="unicode"),
        packages=source.packages,
        base_position=position,
        base_rpy=rpy,
        ready_posture=source.ready_posture,
        gains=source.gains,
    )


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
