"""Scenes: the robot on a table with props (fixed) and free bodies, built into a Drake diagram.

Frames and units: `world` has its origin at the robot's base, z up; the table top is the
plane z = 0, so objects resting on the table have their lowest point at z = 0. SI units.

The scene types are plain dataclasses; pydrake is imported by the functions that build a
scene into a plant, so describing a task does not load it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from btmg_oc.errors import BtmgError
from btmg_oc.robot.description import ready_posture

if TYPE_CHECKING:
    from pydrake.geometry import ProximityProperties
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import MultibodyPlant


@dataclass(frozen=True)
class Box:
    """A box of edge lengths `size` (m), centred on its frame."""

    size: tuple[float, float, float]

    def unit_inertia(self) -> np.ndarray:
        x, y, z = self.size
        return np.diag([y * y + z * z, x * x + z * z, x * x + y * y]) / 12.0

    def lowest_z(self) -> float:
        return -0.5 * self.size[2]


@dataclass(frozen=True)
class Cylinder:
    """A cylinder along its frame's z axis, centred on its frame (m)."""

    radius: float
    length: float

    def unit_inertia(self) -> np.ndarray:
        r, h = self.radius, self.length
        a = (3 * r * r + h * h) / 12.0
        return np.diag([a, a, 0.5 * r * r])

    def lowest_z(self) -> float:
        return -0.5 * self.length


@dataclass(frozen=True)
class Sphere:
    radius: float

    def unit_inertia(self) -> np.ndarray:
        return np.eye(3) * 0.4 * self.radius**2

    def lowest_z(self) -> float:
        return -self.radius


@dataclass(frozen=True)
class Prism:
    """A right prism: a convex polygon (x, y vertices in m, counter-clockwise, about the frame
    origin) extruded along z from -height/2 to +height/2."""

    polygon: tuple[tuple[float, float], ...]
    height: float

    def _area_centroid(self) -> tuple[float, np.ndarray]:
        P = np.asarray(self.polygon, dtype=float)
        x, y = P[:, 0], P[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cross = x * yn - xn * y
        area = 0.5 * cross.sum()
        c = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)
        return float(area), c

    def centroid(self) -> np.ndarray:
        """Centroid of the solid (m, in its frame)."""
        return np.r_[self._area_centroid()[1], 0.0]

    def unit_inertia(self) -> np.ndarray:
        """Unit inertia (per kg) of the uniform solid about its centroid, in its frame's axes."""
        P = np.asarray(self.polygon, dtype=float)
        area, c = self._area_centroid()
        x, y = P[:, 0], P[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cross = x * yn - xn * y
        # Second moments of area about the frame origin (polygon shoelace formulas).
        Ixx = ((y * y + y * yn + yn * yn) * cross).sum() / 12.0  # integral y^2 dA
        Iyy = ((x * x + x * xn + xn * xn) * cross).sum() / 12.0  # integral x^2 dA
        Ixy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross).sum() / 24.0  # integral xy dA
        syy = Ixx / area - c[1] ** 2
        sxx = Iyy / area - c[0] ** 2
        sxy = Ixy / area - c[0] * c[1]
        szz = self.height**2 / 12.0
        return np.array([[syy + szz, -sxy, 0.0], [-sxy, sxx + szz, 0.0], [0.0, 0.0, sxx + syy]])

    def lowest_z(self) -> float:
        return -0.5 * self.height

    def obj_text(self) -> str:
        n = len(self.polygon)
        h = 0.5 * self.height
        lines = [f"v {x:.9g} {y:.9g} {-h:.9g}" for x, y in self.polygon]
        lines += [f"v {x:.9g} {y:.9g} {h:.9g}" for x, y in self.polygon]
        lines.append("f " + " ".join(str(i + 1) for i in reversed(range(n))))
        lines.append("f " + " ".join(str(n + i + 1) for i in range(n)))
        for i in range(n):
            j = (i + 1) % n
            lines.append(f"f {i + 1} {j + 1} {n + j + 1} {n + i + 1}")
        return "\n".join(lines) + "\n"


Shape = Box | Cylinder | Sphere | Prism


@dataclass(frozen=True)
class Friction:
    """Coulomb friction coefficients (dimensionless); Drake combines two bodies' coefficients."""

    static: float = 0.5
    dynamic: float = 0.4


@dataclass(frozen=True)
class Prop:
    """A fixed scene object (welded to `world`): an obstacle, a fixture."""

    name: str
    shape: Shape
    position: tuple[float, float, float]  # m, `world`
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad
    color: tuple[float, float, float, float] = (0.35, 0.45, 0.75, 1.0)
    friction: Friction = Friction()


@dataclass(frozen=True)
class FreeBody:
    """A free-floating rigid body with its own mass properties.

    `com` is the centre of mass in the body frame (m; default: the shape's centroid) and
    `inertia` the 3x3 rotational inertia about the COM (kg*m^2; default: the uniform solid's
    inertia about its centroid, moved unchanged to the COM).
    """

    name: str
    shape: Shape
    mass: float  # kg
    position: tuple[float, float, float]  # m, `world`, of the body frame
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    com: tuple[float, float, float] | None = None
    inertia: tuple[tuple[float, float, float], ...] | None = None
    friction: Friction = Friction()
    color: tuple[float, float, float, float] = (0.85, 0.6, 0.2, 1.0)


@dataclass(frozen=True)
class Table:
    """The table: a box whose top is the plane z = 0, centred at `center` (x, y) m."""

    size: tuple[float, float, float] = (1.6, 1.6, 0.1)
    center: tuple[float, float] = (0.45, 0.0)
    friction: Friction = Friction(0.5, 0.4)
    color: tuple[float, float, float, float] = (0.55, 0.42, 0.3, 1.0)


@dataclass(frozen=True)
class Scene:
    """Everything that is physically present in an episode. The robot `robots/<robot>` with
    `tool` stands with its `base` at `base_position` (m) and `base_rpy` (rad) in `world`."""

    robot: str = "iiwa14"
    tool: str | None = "peg45"
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    table: Table | None = Table()
    props: tuple[Prop, ...] = ()
    bodies: tuple[FreeBody, ...] = ()
    q0: tuple[float, ...] | None = None  # rad, the robot's initial joints; None: its ready posture
    hydroelastic_modulus: float = 5e7  # Pa, for compliant bodies under hydroelastic contact
    point_stiffness: float = 1e6  # N/m, per contact point under point contact
    dissipation: float = 10.0  # s/m, Hunt-Crossley dissipation of the contacts
    names: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = [p.name for p in self.props] + [b.name for b in self.bodies]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise BtmgError(f"scene: prop and body names must be unique, repeated: {dup}")
        for body in self.bodies:
            if not (np.isfinite(body.mass) and body.mass > 0):
                raise BtmgError(f"scene body {body.name!r}: mass expected a positive number of kg, got {body.mass!r}")
        object.__setattr__(self, "names", tuple(names))
        if self.q0 is None:  # the robot file's ready posture (robots/<robot>/robot.toml)
            object.__setattr__(self, "q0", ready_posture(self.robot))


def _drake_shape(shape: Shape, name: str):
    from pydrake.common import MemoryFile
    from pydrake.geometry import Box as DrakeBox
    from pydrake.geometry import Convex, InMemoryMesh
    from pydrake.geometry import Cylinder as DrakeCylinder
    from pydrake.geometry import Sphere as DrakeSphere

    if isinstance(shape, Box):
        return DrakeBox(*shape.size)
    if isinstance(shape, Cylinder):
        return DrakeCylinder(shape.radius, shape.length)
    if isinstance(shape, Sphere):
        return DrakeSphere(shape.radius)
    if isinstance(shape, Prism):
        return Convex(InMemoryMesh(mesh_file=MemoryFile(shape.obj_text(), ".obj", f"{name}.obj")))
    raise BtmgError(f"shape of {name!r}: expected Box, Cylinder, Sphere or Prism, got {type(shape).__name__}")


def _proximity(
    friction: Friction, compliant: float | None, hydroelastic: bool, shape: Shape, stiffness: float, dissipation: float
) -> ProximityProperties:
    from pydrake.geometry import (
        AddCompliantHydroelasticProperties,
        AddContactMaterial,
        AddRigidHydroelasticProperties,
        ProximityProperties,
    )
    from pydrake.multibody.plant import CoulombFriction

    props = ProximityProperties()
    AddContactMaterial(
        dissipation=dissipation,
        point_stiffness=stiffness,
        friction=CoulombFriction(friction.static, friction.dynamic),
        properties=props,
    )
    if hydroelastic:
        size = min(shape.size) if isinstance(shape, Box) else 0.05
        if compliant is None:
            AddRigidHydroelasticProperties(size, props)
        else:
            AddCompliantHydroelasticProperties(resolution_hint=size, hydroelastic_modulus=compliant, properties=props)
    return props


@dataclass(frozen=True)
class SceneHandles:
    """What `add_scene_objects` registered: the free bodies by name and the geometry that the
    collision filters need."""

    bodies: dict[str, object]
    table_geometry: object | None
    body_geometries: tuple[object, ...]  # the free bodies' main collision shapes


def support_points(shape: Shape) -> np.ndarray:
    """Points of the shape's bottom face (m, shape frame) on which it rests on the table.

    Point contact between two flat faces yields one contact point (the deepest), which lets a
    box rock and turn about it; small spheres at these points give the table a contact
    distribution like a real object's footprint.
    """
    z = shape.lowest_z()
    if isinstance(shape, Box):
        x, y = 0.5 * shape.size[0], 0.5 * shape.size[1]
        return np.array([[sx * x, sy * y, z] for sx in (-1, 1) for sy in (-1, 1)])
    if isinstance(shape, Prism):
        return np.array([[px, py, z] for px, py in shape.polygon])
    if isinstance(shape, Cylinder):
        a = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
        return np.c_[shape.radius * np.cos(a), shape.radius * np.sin(a), np.full(8, z)]
    return np.zeros((0, 3))


SUPPORT_RADIUS = 0.001  # m, radius of the support spheres


def add_scene_objects(plant: MultibodyPlant, scene: Scene, hydroelastic: bool, supports: bool) -> SceneHandles:
    """Add the table, props and free bodies of `scene` to `plant` (not yet finalized).

    With `hydroelastic`, props and the table get rigid and free bodies compliant hydroelastic
    properties (modulus `scene.hydroelastic_modulus`). With `supports` (point contact only)
    each free body also gets support spheres (see `support_points`), and its main shape stops
    touching the table (`apply_collision_filters` with the same `supports`).
    """
    from pydrake.geometry import Sphere as DrakeSphere
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.multibody.tree import RotationalInertia, SpatialInertia

    world = plant.world_body()
    contact = (scene.point_stiffness, scene.dissipation)
    table_geometry = None
    if scene.table is not None:
        t = scene.table
        X = RigidTransform([t.center[0], t.center[1], -0.5 * t.size[2]])
        box = Box(t.size)
        table_geometry = plant.RegisterCollisionGeometry(
            world, X, _drake_shape(box, "table"), "table", _proximity(t.friction, None, hydroelastic, box, *contact)
        )
        plant.RegisterVisualGeometry(world, X, _drake_shape(box, "table"), "table_visual", np.array(t.color))
    for prop in scene.props:
        X = RigidTransform(RollPitchYaw(prop.rpy), np.asarray(prop.position, dtype=float))
        shape = _drake_shape(prop.shape, prop.name)
        plant.RegisterCollisionGeometry(
            world, X, shape, prop.name, _proximity(prop.friction, None, hydroelastic, prop.shape, *contact)
        )
        plant.RegisterVisualGeometry(world, X, shape, f"{prop.name}_visual", np.array(prop.color))
    bodies = {}
    main_geometries = []
    for spec in scene.bodies:
        instance = plant.AddModelInstance(spec.name)
        centroid = spec.shape.centroid() if isinstance(spec.shape, Prism) else np.zeros(3)
        com = centroid if spec.com is None else np.asarray(spec.com, dtype=float)
        if spec.inertia is None:
            I = spec.mass * spec.shape.unit_inertia()
        else:
            I = np.asarray(spec.inertia, dtype=float)
            if I.shape != (3, 3) or not np.allclose(I, I.T) or np.any(np.linalg.eigvalsh(I) <= 0):
                raise BtmgError(
                    f"scene body {spec.name!r}: inertia expected a symmetric positive-definite 3x3 (kg*m^2)"
                )
        rot = RotationalInertia(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])
        body = plant.AddRigidBody(spec.name, instance, SpatialInertia.MakeFromCentralInertia(spec.mass, com, rot))
        shape = _drake_shape(spec.shape, spec.name)
        props = _proximity(spec.friction, scene.hydroelastic_modulus, hydroelastic, spec.shape, *contact)
        main_geometries.append(plant.RegisterCollisionGeometry(body, RigidTransform(), shape, spec.name, props))
        if supports:
            centre = np.r_[centroid[:2], 0.0]
            for i, point in enumerate(support_points(spec.shape)):
                inward = centre - np.r_[point[:2], 0.0]
                norm = np.linalg.norm(inward)
                offset = (SUPPORT_RADIUS * inward / norm if norm > 0 else 0.0) + np.array([0.0, 0.0, SUPPORT_RADIUS])
                plant.RegisterCollisionGeometry(
                    body,
                    RigidTransform(point + offset),
                    DrakeSphere(SUPPORT_RADIUS),
                    f"{spec.name}_support_{i}",
                    _proximity(spec.friction, None, False, spec.shape, *contact),
                )
        plant.RegisterVisualGeometry(body, RigidTransform(), shape, f"{spec.name}_visual", np.array(spec.color))
        bodies[spec.name] = body
    return SceneHandles(bodies, table_geometry, tuple(main_geometries))


def apply_collision_filters(
    plant: MultibodyPlant, scene_graph, robot_instance, handles: SceneHandles, supports: bool
) -> None:
    """Filter contacts that the scene does not model (call after `plant.Finalize()`).

    No contact among the robot's own links (self-collision is the real arm's safety layer's
    business, not the task's) nor between its base and first link and the table they stand
    on; with support spheres, no contact between a free body's main shape and the table.
    """
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    manager = scene_graph.collision_filter_manager()
    robot_bodies = [plant.get_body(i) for i in plant.GetBodyIndices(robot_instance)]
    manager.Apply(CollisionFilterDeclaration().ExcludeWithin(plant.CollectRegisteredGeometries(robot_bodies)))
    base = plant.GetBodyByName("base", robot_instance)
    near_base = [base] + [
        plant.get_joint(j).child_body()
        for j in plant.GetJointIndices(robot_instance)
        if plant.get_joint(j).parent_body().index() == base.index()
    ]
    manager.Apply(
        CollisionFilterDeclaration().ExcludeBetween(
            plant.CollectRegisteredGeometries(near_base), plant.CollectRegisteredGeometries([plant.world_body()])
        )
    )
    if supports and handles.table_geometry is not None and handles.body_geometries:
        manager.Apply(
            CollisionFilterDeclaration().ExcludeBetween(
                GeometrySet(list(handles.body_geometries)), GeometrySet([handles.table_geometry])
            )
        )


def initial_body_pose(spec: FreeBody) -> RigidTransform:
    from pydrake.math import RigidTransform, RollPitchYaw

    return RigidTransform(RollPitchYaw(spec.rpy), np.asarray(spec.position, dtype=float))


__all__ = [
    "Box",
    "Cylinder",
    "Friction",
    "FreeBody",
    "Prism",
    "Prop",
    "Scene",
    "Shape",
    "Sphere",
    "Table",
    "SceneHandles",
    "add_scene_objects",
    "apply_collision_filters",
    "initial_body_pose",
    "support_points",
]
