"""Put a robot description into a Drake MultibodyPlant."""

from __future__ import annotations

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from btmg_oc.robot.description import Description


def add_robot(plant: MultibodyPlant, description: Description, model_name: str = "robot") -> ModelInstanceIndex:
    """Parse `description` (arm and tool, one URDF) into `plant`, its `base` welded to `world`.

    The plant must not be finalized yet. Returns the robot's model instance; its frames keep
    the URDF names (`base`, `flange`, `tcp`).
    """
    parser = Parser(plant, model_name)
    (instance,) = parser.AddModelsFromString(description.urdf, "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", instance))
    return instance
