"""The person in the loop: the :class:`Operator` seam, prompts, reactions, a scripted operator.

The paper's framework is semi-autonomous (sec. V): a person teleoperates Spot to the tree,
watching the LiDAR localisation and the cameras; the robot plans and harvests; when the target
lies outside the dual arm's workspace, "a message is sent to the operator, prompting to
teleoperate the robot and re-initiate the framework". The mission talks to that person through
this protocol:

- :meth:`Operator.choose`: the fruit to go for, from what the robot's camera shows (the
  estimates the mission's locator gives from a look at the tree);
- :meth:`Operator.drive_to_standoff`: the approach, with base velocity commands;
- :meth:`Operator.on_prompt`: a :class:`Prompt` (message and the offset it is about) in, a
  :class:`Reaction` out: the operator repositioned the robot (and by how much), re-runs without
  moving, or gives up on this fruit.

:class:`ScriptedOperator` plays the person in unattended runs. It drives from its *localisation
estimate* (a callable returning the estimated base pose, e.g. LiDAR odometry), not from the
robot's ground truth, chooses the nearest fruit the camera shows (:func:`nearest_fruit`), stops
the robot with a person's placement error, and answers a prompt as a person reading it would:
it drives the base by the prompted offset and re-runs.
:class:`~locoharv.mission.teleop.KeyboardTeleop` is the interactive one.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.mission.locator import FruitEstimate
from locoharv.robot.interface import Robot

__all__ = [
    "CLEAR_CONFIDENCE",
    "PLACEMENT_ERROR_DEG",
    "PLACEMENT_ERROR_M",
    "DriveConfig",
    "Operator",
    "Prompt",
    "Reaction",
    "ScriptedOperator",
    "TargetHint",
    "UnattendedOperator",
    "drive_to_pose",
    "nearest_fruit",
    "nearest_fruit_hint",
    "planar_pose",
]

logger = logging.getLogger(__name__)

Localization = Callable[[], NDArray[np.float64]]

# Where a person stops the robot at the stand-off, steering by eye on the camera and the LiDAR
# map: 1-σ 5 cm per axis of the body frame and 3° of heading. An assumption (no measurement of
# Spot teleoperation accuracy at hand), about a hand's width at a metre's stand-off; the
# mission's NBV and workspace check are what absorb it, as on the robot.
PLACEMENT_ERROR_M = 0.05
PLACEMENT_ERROR_DEG = 3.0
# A person goes for a fruit they see clearly on the camera view, not for a doubtful blob: a
# detection at this confidence or more (the detector's own scale; the locator keeps down to
# 0.2) [-]. A choice of the operator's behaviour, not a measured figure.
CLEAR_CONFIDENCE = 0.5


@dataclass(frozen=True, eq=False)
class TargetHint:
    """Where the operator should take the robot: a point to stand in front of.

    Attributes:
        position_W: the tree's or fruit's position in the localisation (map) frame, (3,) [m].
        standoff_m: horizontal distance to keep from it [m].
        label: what it is (for the log), e.g. ``tree 1``.
    """

    position_W: NDArray[np.float64]
    standoff_m: float
    label: str = "target"


@dataclass(frozen=True, eq=False)
class Prompt:
    """A message to the operator and the numbers behind it.

    Attributes:
        kind: ``workspace`` (target outside the dual-arm workspace after the view) or ``reach``
            (no next-best view: the target is out of the Spot arm's reach).
        message: what the operator reads, e.g. "target 0.31 m left of the dual-arm workspace:
            reposition the robot".
        offset_B: the target's offset from where it should be, in the body frame
            (x forward, y left, z up), (3,) [m].
        suggested: the base motion that would fix it, (dx [m], dy [m], dyaw [rad]) in the body
            frame.
        time: robot time of the prompt [s].
    """

    kind: Literal["workspace", "reach"]
    message: str
    offset_B: NDArray[np.float64]
    suggested: tuple[float, float, float]
    time: float = 0.0


@dataclass(frozen=True)
class Reaction:
    """The operator's answer to a prompt.

    Attributes:
        kind: ``reposition`` (the base was moved; re-run), ``rerun`` (re-run without moving) or
            ``give_up`` (skip this fruit).
        dx, dy: the base motion made, body frame at the prompt [m] (``reposition`` only).
        dyaw: the heading change made [rad] (``reposition`` only).
    """

    kind: Literal["reposition", "rerun", "give_up"]
    dx: float = 0.0
    dy: float = 0.0
    dyaw: float = 0.0

    @classmethod
    def reposition(cls, dx: float, dy: float, dyaw: float) -> Reaction:
        """The operator moved the base by (dx, dy) [m] and dyaw [rad]."""
        return cls("reposition", dx, dy, dyaw)

    @classmethod
    def rerun(cls) -> Reaction:
        """Re-run from the view without moving."""
        return cls("rerun")

    @classmethod
    def give_up(cls) -> Reaction:
        """Leave this fruit."""
        return cls("give_up")


@runtime_checkable
class Operator(Protocol):
    """The teleoperator (a person at a keyboard, or a script playing one)."""

    def choose(
        self, robot: Robot, estimates: Sequence[FruitEstimate], standoff_m: float
    ) -> TargetHint | None:
        """The fruit to go for among ``estimates`` (in W, from the camera's look at the tree),
        as a hint ``standoff_m`` [m] in front of it; None: none worth going for."""
        ...

    def drive_to_standoff(self, robot: Robot, target_hint: TargetHint | None) -> None:
        """Drive the base to a stand-off pose in front of ``target_hint`` (None: stay)."""
        ...

    def on_prompt(self, robot: Robot, prompt: Prompt) -> Reaction:
        """React to ``prompt`` (possibly driving the base) and say what was done."""
        ...


def planar_pose(X: ArrayLike) -> tuple[float, float, float]:
    """(x [m], y [m], yaw [rad]) of a 4×4 pose, yaw about the world z axis."""
    X = np.asarray(X, dtype=float)
    return float(X[0, 3]), float(X[1, 3]), math.atan2(float(X[1, 0]), float(X[0, 0]))


def standoff_goal(
    from_xy: ArrayLike, target_W: ArrayLike, standoff_m: float
) -> tuple[float, float, float]:
    """The stand-off pose (x [m], y [m], yaw [rad]) ``standoff_m`` from ``target_W``
    horizontally, on the line towards ``from_xy``, facing the target (where the scripted
    operator drives)."""
    x, y = (float(v) for v in np.asarray(from_xy, dtype=float)[:2])
    tx, ty = (float(v) for v in np.asarray(target_W, dtype=float)[:2])
    dx, dy = x - tx, y - ty
    distance = math.hypot(dx, dy)
    if distance < 1e-6:
        dx, dy, distance = -1.0, 0.0, 1.0
    gx = tx + standoff_m * dx / distance
    gy = ty + standoff_m * dy / distance
    return gx, gy, math.atan2(ty - gy, tx - gx)


def nearest_fruit(
    estimates: Sequence[FruitEstimate], X_WB: ArrayLike, clear_confidence: float = CLEAR_CONFIDENCE
) -> FruitEstimate | None:
    """The fruit a person walks to: among the clearly seen ones (detector confidence at least
    ``clear_confidence``; all of them when none is), the estimate nearest the body
    horizontally (to 10 cm, what a person judges by eye), the lowest among near ties; None when
    there is none."""
    p = np.asarray(X_WB, dtype=float)[:2, 3]
    clear = [e for e in estimates if e.confidence >= clear_confidence]
    best, best_key = None, (math.inf, math.inf)
    for e in clear or estimates:
        d = float(np.linalg.norm(np.asarray(e.center_W, dtype=float)[:2] - p))
        key = (round(d, 1), float(e.center_W[2]))
        if key < best_key:
            best, best_key = e, key
    return best


def nearest_fruit_hint(
    robot: Robot, estimates: Sequence[FruitEstimate], standoff_m: float
) -> TargetHint | None:
    """:func:`nearest_fruit` as a :class:`TargetHint` ``standoff_m`` in front of it."""
    fruit = nearest_fruit(estimates, robot.body_pose())
    if fruit is None:
        return None
    centre = np.asarray(fruit.center_W, dtype=float)
    return TargetHint(centre, standoff_m, f"the fruit at {np.round(centre, 2).tolist()} m")


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class DriveConfig:
    """How the scripted operator drives (a careful person with a gamepad).

    Attributes:
        max_speed_m_s: walking speed cap [m/s] (Spot walks at up to 1.6 m/s; an operator
            near a tree walks slowly).
        max_yaw_rate_rad_s: turning rate cap [rad/s].
        gain: proportional gain on the position error [1/s].
        yaw_gain: proportional gain on the heading error [1/s].
        position_tolerance_m: close enough [m].
        yaw_tolerance_rad: close enough [rad].
        period_s: command period [s] (the localisation updates at the LiDAR's 10 Hz).
        timeout_s: give up driving after this long [s].
        settle_s: standing still after arriving, before the robot plans [s].
    """

    max_speed_m_s: float = 0.4
    max_yaw_rate_rad_s: float = 0.5
    gain: float = 1.0
    yaw_gain: float = 1.5
    position_tolerance_m: float = 0.03
    yaw_tolerance_rad: float = math.radians(2.0)
    period_s: float = 0.1
    timeout_s: float = 40.0
    settle_s: float = 0.5


def drive_to_pose(
    robot: Robot,
    goal: tuple[float, float, float],
    localization: Localization,
    config: DriveConfig | None = None,
) -> bool:
    """Drive the base to ``goal`` = (x [m], y [m], yaw [rad]) in the localisation frame with
    body-frame velocity commands, closing the loop on ``localization()``.

    A proportional law on the error expressed in the body frame, speeds capped: the way a person
    steers towards a mark on the localisation display.

    Returns:
        Whether the goal was reached within the tolerances before the timeout.
    """
    c = config or DriveConfig()
    t_end = robot.time() + c.timeout_s
    reached = False
    while robot.time() < t_end:
        x, y, yaw = planar_pose(localization())
        ex_w, ey_w = goal[0] - x, goal[1] - y
        e_yaw = _wrap(goal[2] - yaw)
        if math.hypot(ex_w, ey_w) < c.position_tolerance_m and abs(e_yaw) < c.yaw_tolerance_rad:
            reached = True
            break
        cy, sy = math.cos(yaw), math.sin(yaw)
        ex, ey = cy * ex_w + sy * ey_w, -sy * ex_w + cy * ey_w
        vx, vy = c.gain * ex, c.gain * ey
        speed = math.hypot(vx, vy)
        if speed > c.max_speed_m_s:
            vx, vy = vx * c.max_speed_m_s / speed, vy * c.max_speed_m_s / speed
        wz = float(np.clip(c.yaw_gain * e_yaw, -c.max_yaw_rate_rad_s, c.max_yaw_rate_rad_s))
        robot.command_base(vx, vy, wz)
        robot.wait(c.period_s)
    robot.command_base(0.0, 0.0, 0.0)
    robot.wait(c.settle_s)
    if not reached:
        logger.warning("drive: goal (%.2f, %.2f, %.1f°) not reached in %.0f s", *goal[:2],
                       math.degrees(goal[2]), c.timeout_s)  # fmt: skip
    return reached


@dataclass
class ScriptedOperator:
    """Plays the teleoperator in unattended runs, from a localisation estimate.

    Args:
        localization: returns the estimated base pose in the map frame, 4×4 [m] (the twin's
            trials use LiDAR odometry over ``robot.lidar_scan()``); it is called once per
            command period while driving, so it may update a filter.
        drive: driving behaviour.
        max_repositions: prompts answered by repositioning; the next one is given up [-].
        rng: draws the operator's execution error; None: exact.
        reposition_error_m: 1-σ error of a repositioning per axis [m] (a person eyeballing
            "0.3 m to the left").
        placement_error_m: 1-σ error per axis of where the person stops the robot at the
            stand-off [m], in the body frame (``PLACEMENT_ERROR_M``).
        placement_error_rad: 1-σ error of its heading there [rad].
    """

    localization: Localization
    drive: DriveConfig = field(default_factory=DriveConfig)
    max_repositions: int = 3
    rng: np.random.Generator | None = None
    reposition_error_m: float = 0.0
    placement_error_m: float = 0.0
    placement_error_rad: float = 0.0
    repositions: int = 0

    def choose(
        self, robot: Robot, estimates: Sequence[FruitEstimate], standoff_m: float
    ) -> TargetHint | None:
        """The nearest fruit the camera shows (:func:`nearest_fruit`)."""
        return nearest_fruit_hint(robot, estimates, standoff_m)

    def drive_to_standoff(self, robot: Robot, target_hint: TargetHint | None) -> None:
        """Walk to ``target_hint.standoff_m`` in front of the target, facing it, coming from
        the robot's side of it; stay when there is no hint."""
        if target_hint is None:
            return
        x, y, _ = planar_pose(self.localization())
        gx, gy, yaw = standoff_goal((x, y), target_hint.position_W, target_hint.standoff_m)
        if self.rng is not None and (self.placement_error_m > 0 or self.placement_error_rad > 0):
            # Where a person stops the robot by eye: off in its own frame, and turned.
            ex, ey = self.rng.normal(0.0, self.placement_error_m, 2)
            gx += math.cos(yaw) * ex - math.sin(yaw) * ey
            gy += math.sin(yaw) * ex + math.cos(yaw) * ey
            yaw = _wrap(yaw + float(self.rng.normal(0.0, self.placement_error_rad)))
        logger.info(
            "operator: driving to (%.2f, %.2f, %.0f°), %.2f m from %s",
            gx, gy, math.degrees(yaw), target_hint.standoff_m, target_hint.label,
        )  # fmt: skip
        drive_to_pose(robot, (gx, gy, yaw), self.localization, self.drive)

    def on_prompt(self, robot: Robot, prompt: Prompt) -> Reaction:
        """Reposition by the prompt's suggested motion (with the operator's error) and re-run;
        give up after ``max_repositions``."""
        if self.repositions >= self.max_repositions:
            logger.info("operator: giving up after %d repositionings", self.repositions)
            return Reaction.give_up()
        self.repositions += 1
        dx, dy, dyaw = prompt.suggested
        if self.rng is not None and self.reposition_error_m > 0:
            dx += float(self.rng.normal(0.0, self.reposition_error_m))
            dy += float(self.rng.normal(0.0, self.reposition_error_m))
        x, y, yaw = planar_pose(self.localization())
        goal = (
            x + math.cos(yaw) * dx - math.sin(yaw) * dy,
            y + math.sin(yaw) * dx + math.cos(yaw) * dy,
            _wrap(yaw + dyaw),
        )
        logger.info("operator: %s -> moving (%.2f m, %.2f m, %.0f°)", prompt.message, dx, dy,
                    math.degrees(dyaw))  # fmt: skip
        drive_to_pose(robot, goal, self.localization, self.drive)
        return Reaction.reposition(dx, dy, dyaw)


@dataclass
class UnattendedOperator:
    """No one at the console: the robot stays where it was placed; a prompt ends the attempt."""

    prompts: int = 0

    def choose(
        self, robot: Robot, estimates: Sequence[FruitEstimate], standoff_m: float
    ) -> TargetHint | None:
        """The nearest fruit the camera shows (no one walks there: the robot stays)."""
        return nearest_fruit_hint(robot, estimates, standoff_m)

    def drive_to_standoff(self, robot: Robot, hint: TargetHint | None) -> None:
        """Nothing to drive: the robot was placed in front of the fruit by hand."""

    def on_prompt(self, robot: Robot, prompt: Prompt) -> Reaction:
        """Log the prompt and give up on this fruit."""
        self.prompts += 1
        logger.warning("operator prompt (unattended, giving up): %s", prompt.message)
        return Reaction.give_up()
