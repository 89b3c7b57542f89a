"""The software-in-the-loop plant: physics of the team, the object and the world, and its sensors."""

from qmhil.plant.physics import (
    ContactState,
    GroundPoint,
    ObjectMocap,
    ObjectState,
    Plant,
    PlantState,
    VehicleSensors,
    VehicleState,
    arm_ik,
    initial_configuration,
    state_is_sane,
)

__all__ = [
    "ContactState",
    "GroundPoint",
    "ObjectMocap",
    "ObjectState",
    "Plant",
    "PlantState",
    "VehicleSensors",
    "VehicleState",
    "arm_ik",
    "initial_configuration",
    "state_is_sane",
]
