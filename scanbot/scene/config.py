"""The scene stage's settings: the walls a map is extruded to, and how a scene is sliced into a map."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from scanbot.errors import ConfigError
from scanbot.plan.config import PlanConfig

WALL_HEIGHT_M = 2.6
"""The height map walls are extruded to (scanbot scene, plan-and-scan), unless one is given."""


@dataclass(frozen=True)
class SliceConfig:
    """How ``scanbot map`` slices a scene into a map for this robot (scanbot/scene/slicer.py). Every
    field is an option of ``scanbot map`` (options.py; the flags in ``FLAGS``)."""

    FLAGS: ClassVar[dict] = {"resolution_m": "resolution", "floor_z_m": "floor-z", "floor_clearance_m": "floor-clearance",
                             "robot_height_m": "robot-height", "robot_radius_m": "robot-radius",
                             "floor_tolerance_m": "floor-tolerance"}

    resolution_m: float = 0.05
    floor_z_m: float = 0.0
    """Height of the floor in the scene (Gazebo's ground is z = 0)."""
    floor_clearance_m: float = 0.05
    """Surfaces lower than this above the floor are driven over (rugs, thresholds, cables)."""
    robot_height_m: float = 1.6
    """Surfaces higher than this above the floor pass over the robot (its mast and panoramic camera
    reach about 1.5 m; tables, shelves and half-open doors lower than this block it)."""
    robot_radius_m: float = PlanConfig.robot_radius_m
    """Free pockets with no cell this far from a non-free cell are filled (the planner's robot radius)."""
    floor_tolerance_m: float = 0.25
    """A floor is no lower than this under ``floor_z_m``."""

    def validate(self) -> None:
        if not (self.resolution_m > 0 and math.isfinite(self.resolution_m)):
            raise ConfigError(f"resolution must be a positive number of metres, got {self.resolution_m}")
        if not (0 <= self.floor_clearance_m < self.robot_height_m):
            raise ConfigError(f"need 0 <= floor clearance ({self.floor_clearance_m}) < robot height "
                              f"({self.robot_height_m})")
