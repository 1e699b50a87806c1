"""What the robot knows of the world, as planning scenes for the planner.

The mission asks a :class:`WorldModel` for a :class:`~locoharv.planning.scene.PlanningScene`
before every planning call; it never reaches into the planner. Whoever owns the world supplies
the model: :class:`RobotOnlyWorld` knows only the robot (its measured joints and body pose, the
floor of the planning model); the station gives the twin's world model
(:mod:`locoharv.station.twin`).
"""

from __future__ import annotations

from typing import Protocol

from locoharv.mission.locator import FruitEstimate
from locoharv.planning.scene import PlanningScene
from locoharv.robot.arms import ARMS
from locoharv.robot.interface import Robot

__all__ = ["RobotOnlyWorld", "WorldModel", "measured_scene"]


class WorldModel(Protocol):
    """The world as a planning scene, for a target estimate (or none)."""

    def planning_scene(self, target: FruitEstimate | None) -> PlanningScene:
        """The scene now: the robot as measured, the obstacles known, ``target``'s bodies."""
        ...


def measured_scene(robot: Robot) -> PlanningScene:
    """The robot alone: every arm's measured joints [rad] and the reported body pose."""
    return PlanningScene(
        arms={arm: robot.joint_positions(arm) for arm in ARMS}, X_WB=robot.body_pose()
    )


class RobotOnlyWorld:
    """A world of the robot alone (no obstacles but the planning model's floor)."""

    def __init__(self, robot: Robot) -> None:
        self._robot = robot

    def planning_scene(self, target: FruitEstimate | None) -> PlanningScene:
        """The robot as measured; no target bodies (the model has none)."""
        return measured_scene(self._robot)
