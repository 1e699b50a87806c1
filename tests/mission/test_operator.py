"""The scripted operator drives from its localisation estimate and reacts to prompts; the
keyboard teleop maps keys to base commands."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from locoharv.mission import (
    DriveConfig,
    FruitEstimate,
    KeyboardTeleop,
    Operator,
    Prompt,
    Reaction,
    ScriptedKeys,
    ScriptedOperator,
    TargetHint,
    TeleopConfig,
    planar_pose,
)
from locoharv.mission.operator import CLEAR_CONFIDENCE, nearest_fruit


class BaseRobot:
    """Just a base: integrates body-frame velocity commands over ``wait``."""

    def __init__(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> None:
        self.t, self.x, self.y, self.yaw = 0.0, x, y, yaw
        self.cmd = (0.0, 0.0, 0.0)
        self.max_speed = 0.0

    def time(self) -> float:
        return self.t

    def command_base(self, vx: float, vy: float, wz: float) -> None:
        self.cmd = (vx, vy, wz)
        self.max_speed = max(self.max_speed, math.hypot(vx, vy))

    def wait(self, duration_s: float) -> None:
        vx, vy, wz = self.cmd
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        self.x += (c * vx - s * vy) * duration_s
        self.y += (s * vx + c * vy) * duration_s
        self.yaw += wz * duration_s
        self.t += duration_s

    def body_pose(self) -> NDArray[np.float64]:
        X = np.eye(4)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        X[:2, :2] = [[c, -s], [s, c]]
        X[:2, 3] = (self.x, self.y)
        return X


def _prompt(dx: float, dy: float) -> Prompt:
    return Prompt("workspace", "target off", np.array([dx, dy, 0.0]), (dx, dy, 0.0))


def test_scripted_operator_drives_to_the_standoff_from_its_estimate() -> None:
    robot = BaseRobot(0.0, 0.0, 0.0)
    # The localisation is biased by 10 cm in y: the operator trusts it, not the truth.
    bias = np.eye(4)
    bias[1, 3] = 0.1

    def localization() -> NDArray[np.float64]:
        return bias @ robot.body_pose()

    operator = ScriptedOperator(localization=localization)
    assert isinstance(operator, Operator)
    tree = np.array([3.0, 1.0, 1.2])
    operator.drive_to_standoff(robot, TargetHint(tree, standoff_m=1.2, label="tree 0"))
    x, y, yaw = planar_pose(localization())
    # 1.2 m from the tree (estimated), facing it, on the side the robot came from.
    assert abs(math.hypot(tree[0] - x, tree[1] - y) - 1.2) < 0.04
    assert abs(math.atan2(tree[1] - y, tree[0] - x) - yaw) < math.radians(3.0)
    assert x < tree[0]
    # ... so the truth is off by the localisation's error.
    assert abs((robot.y + 0.1) - y) < 1e-9
    assert robot.max_speed <= DriveConfig().max_speed_m_s + 1e-9


def test_scripted_operator_stays_without_a_hint() -> None:
    robot = BaseRobot(1.0, 2.0, 0.3)
    ScriptedOperator(localization=robot.body_pose).drive_to_standoff(robot, None)
    assert (robot.x, robot.y, robot.yaw, robot.t) == (1.0, 2.0, 0.3, 0.0)


def test_scripted_operator_repositions_by_the_prompt_then_gives_up() -> None:
    robot = BaseRobot(0.0, 0.0, math.pi / 2)  # facing +y
    operator = ScriptedOperator(localization=robot.body_pose, max_repositions=1)
    reaction = operator.on_prompt(robot, _prompt(0.0, 0.31))  # 0.31 m to the robot's left
    assert reaction == Reaction.reposition(0.0, 0.31, 0.0)
    # Left of a robot facing +y is -x in the world.
    assert abs(robot.x + 0.31) < 0.03 and abs(robot.y) < 0.03
    assert operator.on_prompt(robot, _prompt(0.0, 0.31)).kind == "give_up"


def test_scripted_operator_error_is_drawn_from_its_generator() -> None:
    def run(seed: int) -> Reaction:
        robot = BaseRobot()
        rng = np.random.default_rng(seed)
        op = ScriptedOperator(robot.body_pose, rng=rng, reposition_error_m=0.02)
        return op.on_prompt(robot, _prompt(0.2, 0.0))

    assert run(1) == run(1)
    assert run(1) != run(2)


def _estimate(x: float, y: float, z: float, confidence: float = 0.9) -> FruitEstimate:
    return FruitEstimate(np.array([x, y, z]), np.array([0.0, 0.0, 1.0]), 0.1, confidence, "t")


def test_the_operator_goes_for_the_nearest_clearly_seen_fruit() -> None:
    X = np.eye(4)
    far, near = _estimate(3.0, 0.0, 1.1), _estimate(2.5, 0.3, 1.2)
    assert nearest_fruit([far, near], X) is near
    # Within the 10 cm a person judges by eye, the lower one.
    level, low = _estimate(2.5, 0.0, 1.2), _estimate(2.52, 0.03, 1.0)
    assert nearest_fruit([level, low], X) is low
    # A doubtful detection is passed over while a clear one is in view, taken when it is all.
    doubtful = _estimate(2.0, 0.0, 1.1, confidence=CLEAR_CONFIDENCE - 0.2)
    assert nearest_fruit([far, doubtful], X) is far
    assert nearest_fruit([doubtful], X) is doubtful
    assert nearest_fruit([], X) is None
    hint = ScriptedOperator(lambda: X).choose(BaseRobot(), [far, near], 1.15)
    assert hint is not None and hint.standoff_m == 1.15
    np.testing.assert_allclose(hint.position_W, near.center_W)


def test_the_operator_stops_the_robot_with_a_persons_placement_error() -> None:
    def stop(seed: int) -> tuple[float, float, float]:
        robot = BaseRobot()
        op = ScriptedOperator(
            robot.body_pose,
            rng=np.random.default_rng(seed),
            placement_error_m=0.05,
            placement_error_rad=math.radians(3.0),
        )
        op.drive_to_standoff(robot, TargetHint(np.array([3.0, 0.0, 1.2]), 1.15))
        return robot.x, robot.y, robot.yaw

    stops = np.array([stop(seed) for seed in range(24)])
    # Exact: 1.85 m along x, facing +x. The spread is the error's, not the drive's 3 cm.
    off = stops - [1.85, 0.0, 0.0]
    assert 0.02 < float(np.std(off[:, 0])) < 0.09 and 0.02 < float(np.std(off[:, 1])) < 0.09
    assert math.radians(1.0) < float(np.std(off[:, 2])) < math.radians(6.0)
    assert stop(3) == stop(3)


def test_keyboard_teleop_maps_keys_to_base_commands() -> None:
    robot = BaseRobot()
    shown: list[str] = []
    config = TeleopConfig(speed_m_s=0.3, period_s=0.1)
    # 10 polls walking forward, stop, then harvest.
    keys = ScriptedKeys(["w", *[None] * 9, " ", "h"])
    teleop = KeyboardTeleop(keys, config, show=shown.append)
    assert isinstance(teleop, Operator)
    teleop.drive_to_standoff(robot, None)
    assert abs(robot.x - 0.3) < 1e-9 and robot.y == 0.0
    assert robot.cmd == (0.0, 0.0, 0.0)
    assert "press h" in shown[0]


def test_keyboard_teleop_prompt_reactions() -> None:
    robot = BaseRobot()
    shown: list[str] = []
    prompt = _prompt(0.0, 0.2)
    left = KeyboardTeleop(ScriptedKeys(["a", None, None, None, " ", "h"]), show=shown.append)
    reaction = left.on_prompt(robot, prompt)
    assert reaction.kind == "reposition" and reaction.dy > 0.1
    assert shown[0].startswith("target off")
    assert KeyboardTeleop(ScriptedKeys(["h"])).on_prompt(robot, prompt) == Reaction.rerun()
    assert KeyboardTeleop(ScriptedKeys(["g"])).on_prompt(robot, prompt).kind == "give_up"
    # No key at all: the interaction times out and counts as given up.
    idle = KeyboardTeleop(ScriptedKeys([]), TeleopConfig(timeout_s=1.0))
    assert idle.on_prompt(robot, prompt).kind == "give_up"
