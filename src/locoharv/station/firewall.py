"""The truth firewall: what a station hands the robot's own components on the twin.

On the real robot the operator, the mission, the planner and perception know the world only
through the robot's sensors and its interface. In the twin, :class:`RobotPort` is that
boundary: it wraps a :class:`~locoharv.robot.interface.Robot` (``SimRobot``) and forwards the
protocol's methods and nothing else, and the camera frames it passes on carry no true instance
masks (zeros, as the RealSense driver gives them), unless the station was asked for the twin's
masks by name (``--detector-model truth-masks``). The station builds every component of a
firewalled station over the port, so the simulator is reachable from them only through it.

:func:`truth_reachable` audits that: it walks the object graph from the components (attributes,
containers, closures, bound methods), does not pass through a :class:`RobotPort`, and returns
the paths to any simulator state it finds (``MjData``, the twin's ``Simulator``, ``World`` or
fruit handles). Python cannot make an object unreachable by introspection; this makes it
unreachable by the components' own references, which is what a test can hold them to.
"""

from __future__ import annotations

import types
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import replace
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from locoharv.robot.interface import ExecutionReport, Robot
from locoharv.robot.trajectory import JointTrajectory
from locoharv.sim.backend import SimRobot
from locoharv.sim.fruit import FruitHandle
from locoharv.sim.simulator import Simulator
from locoharv.sim.world import World

__all__ = ["TRUTH_TYPES", "RobotPort", "truth_reachable"]

# What the robot's components may not hold: the simulator and its world. (An ``MjData`` is the
# twin's state when its model is a forbidden one; the robot's own model's data, e.g. the self
# filter's, is the robot's.)
TRUTH_TYPES: tuple[type, ...] = (Simulator, World, FruitHandle)


class RobotPort:
    """A :class:`~locoharv.robot.interface.Robot` that is only that (module docstring).

    Args:
        robot: the robot behind the port.
        true_masks: pass the camera frames' true instance masks on (the ``truth-masks``
            detector); False: zeros, as on hardware.
    """

    __slots__ = ("_robot", "_true_masks")

    def __init__(self, robot: Robot, true_masks: bool = False) -> None:
        self._robot = robot
        self._true_masks = true_masks

    def time(self) -> float:
        return self._robot.time()

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        return self._robot.joint_positions(arm)

    def end_effector_position(self, name: str) -> float:
        return self._robot.end_effector_position(name)

    def follow(
        self, arm: str, trajectory: JointTrajectory, rate_hz: float = 10.0
    ) -> ExecutionReport:
        return self._robot.follow(arm, trajectory, rate_hz)

    def follow_arms(
        self, trajectories: Mapping[str, JointTrajectory], rate_hz: float = 10.0
    ) -> dict[str, ExecutionReport]:
        return self._robot.follow_arms(trajectories, rate_hz)

    def command_end_effector(self, name: str, value: float, duration_s: float) -> None:
        self._robot.command_end_effector(name, value, duration_s)

    def command_base(self, vx: float, vy: float, wz: float) -> None:
        self._robot.command_base(vx, vy, wz)

    def wait(self, duration_s: float) -> None:
        self._robot.wait(duration_s)

    def camera_frame(self) -> Any:
        if self._true_masks:
            return self._robot.camera_frame()
        # The twin need not render masks the port blanks (two of a frame's four renders).
        if isinstance(self._robot, SimRobot):
            frame = self._robot.camera_frame(masks=False)
        else:
            frame = self._robot.camera_frame()
        blank = np.zeros_like(frame.segmentation)
        return replace(
            frame, segmentation=blank, depth_segmentation=np.zeros_like(frame.depth_segmentation)
        )

    def lidar_scan(self) -> Any:
        return self._robot.lidar_scan()

    def body_pose(self) -> NDArray[np.float64]:
        return self._robot.body_pose()

    def stop(self) -> None:
        self._robot.stop()


def _children(obj: Any) -> Iterator[tuple[str, Any]]:
    """The objects ``obj`` refers to, with a label for the path."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield f"[{k!r}]", v
        return
    if isinstance(obj, (list, tuple, set, frozenset)):
        for i, v in enumerate(obj):
            yield f"[{i}]", v
        return
    if isinstance(obj, types.MethodType):
        yield ".__self__", obj.__self__
        yield ".__func__", obj.__func__
        return
    if isinstance(obj, types.FunctionType):
        for i, cell in enumerate(obj.__closure__ or ()):
            try:
                yield f".<closure {obj.__code__.co_freevars[i]}>", cell.cell_contents
            except ValueError:  # an empty cell
                continue
        for i, v in enumerate(obj.__defaults__ or ()):
            yield f".<default {i}>", v
        return
    if isinstance(obj, types.GeneratorType):
        frame = obj.gi_frame
        if frame is not None:
            for k, v in frame.f_locals.items():
                yield f".<local {k}>", v
        return
    attributes = getattr(obj, "__dict__", None)
    if isinstance(attributes, dict):
        for k, v in attributes.items():
            yield f".{k}", v
    for slot in getattr(type(obj), "__slots__", ()):
        if hasattr(obj, slot):
            yield f".{slot}", getattr(obj, slot)


_LEAVES = (str, bytes, int, float, complex, bool, type(None), np.generic, type)


def truth_reachable(
    roots: Iterable[tuple[str, Any]], forbidden: Iterable[object] = (), limit: int = 200_000
) -> list[str]:
    """Paths from ``roots`` (name, object) to simulator state (:data:`TRUTH_TYPES`, the
    objects in ``forbidden``, e.g. the twin's ``MjModel``, an ``MjData`` of such a model, and
    arrays that are views of them), not through a :class:`RobotPort`, modules or classes;
    empty when there is none.

    Raises:
        RuntimeError: more than ``limit`` objects were visited (the graph is not the
            components' own).
    """
    found: list[str] = []
    banned = {id(o) for o in forbidden}
    seen: set[int] = set()
    stack: list[tuple[str, Any]] = list(roots)
    while stack:
        path, obj = stack.pop()
        if id(obj) in seen or isinstance(obj, (RobotPort, types.ModuleType, *_LEAVES)):
            continue
        seen.add(id(obj))
        if len(seen) > limit:
            raise RuntimeError(f"more than {limit} objects reachable from the components")
        twin_data = isinstance(obj, mujoco.MjData) and id(obj.model) in banned
        if isinstance(obj, TRUTH_TYPES) or id(obj) in banned or twin_data:
            found.append(f"{path}: {type(obj).__name__}")
            continue
        if isinstance(obj, np.ndarray):
            if obj.base is not None:  # a view: of what?
                stack.append((path + ".base", obj.base))
            continue
        stack.extend((path + label, child) for label, child in _children(obj))
    return sorted(found)
