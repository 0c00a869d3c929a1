"""Put a robot description into a Drake MultibodyPlant."""

from __future__ import annotations

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from btmg_oc.robot.description import Description


def add_robot(plant: MultibodyPlant, description: Description, model_name: str = "robot") -> ModelInstanceIndex:
    """Parse `description` (arm and tool, one URDF) into `plant`, its `base` welded to `world`
    (at the description's base placement, which its URDF carries as the joint `world_to_base`).

    The URDF's `package://` URIs (meshes) resolve through a package map of the description's
    packages alone, folders on this machine: nothing is downloaded. The plant must not be
    finalized yet. Returns the robot's model instance; its frames keep the URDF names (`base`,
    `flange`, `tcp`).
    """
    parser = Parser(plant, model_name)
    for package, folder in description.packages:
        parser.package_map().Add(package, folder)
    (instance,) = parser.AddModelsFromString(description.urdf, "urdf")
    if not description.placed:
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", instance))
    return instance
