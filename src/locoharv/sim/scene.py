"""Scenes as data: the YAML description of a lab or orchard world, with typed validation.

A scene file names every physical parameter of a world (terrain, trees, fruit, wind, sensors,
the robot's base); a seed then draws one concrete world from it (:mod:`locoharv.sim.world`).
Built-in scenes live in ``locoharv/sim/scenes/*.yaml``; any other path works too. A wrong field
fails with the file and the field named::

    ConfigError: orchard.yaml: wind.mean_speed_m_s: expected a number, got 'breezy'
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from locoharv.config import load_yaml
from locoharv.errors import UnknownNameError
from locoharv.sim.base import BaseConfig
from locoharv.sim.camera import CameraConfig
from locoharv.sim.fruit import FruitConfig
from locoharv.sim.lab import FrameConfig, RoomConfig
from locoharv.sim.lidar import LidarConfig
from locoharv.sim.mocap import MocapConfig
from locoharv.sim.orchard import TreeConfig
from locoharv.sim.terrain import TerrainConfig
from locoharv.sim.wind import WindConfig

__all__ = ["LightingConfig", "SceneConfig", "available_scenes", "load_scene"]


@dataclass(frozen=True)
class LightingConfig:
    """Lighting, randomised per seed (varied lighting helps the detector generalise).

    Attributes:
        sun_azimuth_deg: direction of the sun in the world xy-plane [deg].
        sun_elevation_deg: sun elevation range [deg].
        sun_intensity: diffuse intensity range of the sun [0-1].
        ambient: ambient intensity range of the headlight [0-1].
        sky: ``indoor`` (plain walls) or ``outdoor`` (gradient sky box).
    """

    sun_azimuth_deg: tuple[float, float] = (0.0, 360.0)
    sun_elevation_deg: tuple[float, float] = (35.0, 75.0)
    sun_intensity: tuple[float, float] = (0.55, 0.85)
    ambient: tuple[float, float] = (0.25, 0.4)
    sky: Literal["indoor", "outdoor"] = "indoor"


@dataclass(frozen=True)
class SceneConfig:
    """A world description; see ``locoharv/sim/scenes/*.yaml`` for documented examples.

    Attributes:
        name: scene name.
        description: one line for humans.
        terrain: the ground.
        robot: base start pose, motion limits and sway.
        fruit: fruit and peduncle model, detachment thresholds.
        frame: the lab rig the fruit hang from (lab scenes).
        room: walls and clutter (indoor scenes).
        trees: the tree row (orchard scenes).
        rocks: number of rocks scattered on the ground.
        wind: the wind field.
        camera: the wrist RGB-D camera.
        lidar: the body LiDAR.
        mocap: motion capture of the fruit (lab scenes), or none.
        lighting: lights and sky.
        approach: how the robot comes to stand in front of the fruit: ``walk`` (the operator
            walks it to a stand-off pose and aims the camera, the orchard) or ``placed`` (it
            stands there from the start, the lab rig).
        perception: the perception a run of this scene uses unless told otherwise (the
            console): ``mocap`` (the lab's motion capture) or ``camera``.
    """

    name: str
    description: str = ""
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    robot: BaseConfig = field(default_factory=BaseConfig)
    fruit: FruitConfig = field(default_factory=FruitConfig)
    frame: FrameConfig | None = None
    room: RoomConfig | None = None
    trees: TreeConfig | None = None
    rocks: int = 0
    wind: WindConfig = field(default_factory=WindConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    mocap: MocapConfig | None = None
    lighting: LightingConfig = field(default_factory=LightingConfig)
    approach: Literal["walk", "placed"] = "walk"
    perception: Literal["mocap", "camera"] = "camera"

    def __post_init__(self) -> None:
        if self.frame is None and self.trees is None:
            raise ValueError("a scene needs fruit to hang somewhere: give `frame` or `trees`")
        if self.rocks < 0:
            raise ValueError("rocks must be >= 0")


def _builtin_dir() -> Path:
    return Path(str(resources.files("locoharv.sim") / "scenes"))


def available_scenes() -> tuple[str, ...]:
    """Names of the built-in scenes."""
    return tuple(sorted(p.stem for p in _builtin_dir().glob("*.yaml")))


def scene_path(name_or_path: str | Path) -> Path:
    """The YAML file of a built-in scene name, or the given path if it is a file.

    Raises:
        UnknownNameError: neither a built-in scene nor an existing file.
    """
    candidate = _builtin_dir() / f"{name_or_path}.yaml"
    if candidate.is_file():
        return candidate
    path = Path(name_or_path)
    if path.is_file():
        return path
    raise UnknownNameError("scene", str(name_or_path), available_scenes())


def load_scene(name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> SceneConfig:
    """Load a scene by built-in name (``lab``, ``orchard``) or YAML path.

    Args:
        name_or_path: built-in scene name or path to a YAML file.
        overrides: nested mapping merged over the file, e.g. ``{"wind": {"gust_speed_m_s": 4}}``.

    Raises:
        UnknownNameError: no such scene.
        ConfigError: the file is malformed; the message names the field.
    """
    return load_yaml(scene_path(name_or_path), SceneConfig, overrides)
