"""The order of a stance's targets (``mission.states.survey.order``) and the walk along the row
(``mission.row``): what the robot remembers of the fruit it tried, the looks a stance starts
with, and the stances a run makes."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest
from test_state_machine import Q_VIEW, FakePlanner, FakeRobot, FakeWorld, ideal_fruit_W

from locoharv.mission import MissionConfig, Outcome
from locoharv.mission import row as row_module
from locoharv.mission.locator import FruitEstimate
from locoharv.mission.operator import Prompt, Reaction, TargetHint
from locoharv.mission.row import (
    ExcludingLocator,
    RowConfig,
    RowOperator,
    TriedFruit,
    harvest_row,
    stance_config,
)
from locoharv.mission.states import AttemptRecord, MissionContext, MissionResult
from locoharv.mission.states.survey import order, within_reach
from locoharv.mission.world import RobotOnlyWorld
from locoharv.robot import spot_constants as sc


def _estimate(x: float, y: float, z: float, t: float = 0.0) -> FruitEstimate:
    return FruitEstimate(np.array([x, y, z]), np.array([0.0, 0.0, 1.0]), 0.1, 0.9, "fake", t)


def _ctx(robot: FakeRobot, hint: TargetHint | None = None, **config: Any) -> MissionContext:
    return MissionContext(
        robot, FakePlanner(), FakeWorld(robot, []), _Chooser(), MissionConfig(**config),
        RobotOnlyWorld(robot), hint=hint,
    )  # fmt: skip


class _Chooser:
    """An operator that goes for the first estimate it is shown and drives nowhere."""

    def __init__(self) -> None:
        self.shown: list[list[FruitEstimate]] = []
        self.drives: list[TargetHint | None] = []
        self.repositions = 2

    def choose(self, robot: Any, estimates: Any, standoff_m: float) -> TargetHint | None:
        self.shown.append(list(estimates))
        if not estimates:
            return None
        return TargetHint(np.asarray(estimates[0].center_W), standoff_m, "first")

    def drive_to_standoff(self, robot: Any, target_hint: TargetHint | None) -> None:
        self.drives.append(target_hint)

    def on_prompt(self, robot: Any, prompt: Prompt) -> Reaction:
        return Reaction.give_up()


# --------------------------------------------------------------------------------- the order
def test_nearest_orders_by_distance_from_the_base_and_lowest_by_height() -> None:
    robot = FakeRobot()  # the base at the origin
    high_near = _estimate(1.0, 0.0, 1.4)
    low_far = _estimate(1.6, 0.3, 0.9)
    mid = _estimate(1.3, -0.2, 1.1)
    seen = [low_far, high_near, mid]
    assert order(_ctx(robot, order="nearest"), seen) == [high_near, mid, low_far]
    assert order(_ctx(robot, order="lowest"), seen) == [low_far, mid, high_near]


def test_the_fruit_the_operator_chose_comes_first_whatever_the_order() -> None:
    robot = FakeRobot()
    high_near, low_far, mid = (
        _estimate(1.0, 0, 1.4),
        _estimate(1.6, 0.3, 0.9),
        _estimate(1.3, -0.2, 1.1),
    )
    hint = TargetHint(mid.center_W + np.array([0.05, 0.0, 0.0]), 1.15, "mid")  # within 0.15 m
    for key in ("nearest", "lowest"):
        ranked = order(_ctx(robot, hint, order=key), [low_far, high_near, mid])
        assert ranked[0] is mid and set(map(id, ranked)) == {id(low_far), id(high_near), id(mid)}
    # A hint that matches nothing leaves the order alone.
    far_hint = TargetHint(np.array([5.0, 5.0, 1.0]), 1.15, "far")
    assert order(_ctx(robot, far_hint, order="lowest"), [high_near, low_far]) == [
        low_far,
        high_near,
    ]


def test_targets_after_the_first_beyond_the_stance_reach_are_left_for_later() -> None:
    robot = FakeRobot()  # the base at the origin
    chosen_far, near, deep = (
        _estimate(1.6, 0.0, 1.2),
        _estimate(1.2, 0.3, 1.2),
        _estimate(1.7, 0.2, 1.0),
    )
    hint = TargetHint(chosen_far.center_W, 1.15, "chosen")
    ctx = _ctx(robot, hint, order="nearest", stance_reach_m=1.4)
    # The operator's choice stays first, however far; the deep one is left out.
    assert within_reach(ctx, order(ctx, [deep, near, chosen_far])) == [chosen_far, near]
    unlimited = _ctx(robot, hint, order="nearest")
    assert within_reach(unlimited, [chosen_far, near, deep]) == [chosen_far, near, deep]


# -------------------------------------------------------------------------- what it remembers
def test_the_fruit_tried_are_left_out_and_so_are_fruit_below_the_body() -> None:
    robot = FakeRobot()  # body at the standing height
    z_body = float(robot.body_pose()[2, 3])
    tried = TriedFruit(0.1)
    tried.add([1.0, 0.0, z_body + 0.6])
    again = _estimate(1.05, 0.0, z_body + 0.6)  # 5 cm from a fruit tried: that fruit
    neighbour = _estimate(1.0, 0.18, z_body + 0.6)  # the orchard's least spacing away
    on_ground = _estimate(0.8, 0.1, 0.05)
    assert tried.tried(again) and not tried.tried(neighbour)

    class Seen:
        def locate(self, robot: Any) -> list[FruitEstimate]:
            return [again, neighbour, on_ground]

    assert ExcludingLocator(Seen(), tried).locate(robot) == [neighbour, on_ground]
    person = RowOperator(_Chooser(), tried, min_above_body_m=0.0)
    assert person.candidates(robot, [again, neighbour, on_ground]) == [neighbour]
    hint = person.choose(robot, [again, on_ground], 1.15)
    assert hint is None and person.chosen is None
    person.choose(robot, [neighbour], 1.15)
    assert person.chosen is not None
    person.new_stance()
    assert person.chosen is None and person.base.repositions == 0


def test_a_result_adds_every_target_attempted_at_its_last_estimate() -> None:
    result = MissionResult()
    a, b, c = _estimate(1, 0, 1), _estimate(1, 0.3, 1), _estimate(1, -0.3, 1)
    result.targets = [a, b, c]
    planned = _estimate(1.02, 0.3, 1.0)
    result.attempts = [AttemptRecord(0, 1), AttemptRecord(1, 1, estimate=planned)]
    tried = TriedFruit(0.01)
    tried.add_result(result)
    assert tried.tried(a) and tried.tried(planned) and not tried.tried(c)


def test_stance_config_looks_from_the_backed_off_pose_and_takes_several_targets() -> None:
    base = MissionConfig(look_at_B_m=(3.0, 0.0, 0.7), standoff_fruit_B_m=(1.15, 0.0))
    row = RowConfig(max_fruits=4, row_standoff_m=2.5)
    start = stance_config(base, "start", row)
    assert start.look_at_B_m == (3.0, 0.0, 0.7) and start.max_fruits == 4
    assert start.stance_reach_m == row.stance_reach_m == 1.4
    along = stance_config(base, "row", row)
    assert along.look_at_B_m == (2.5, 0.0, 0.7) and along.look_advance_m == base.look_advance_m
    placed = stance_config(MissionConfig(), "row", row)  # no look: the robot was placed
    assert placed.look_at_B_m is None
    with pytest.raises(ValueError, match="available: start, row"):
        stance_config(base, "tree", row)
    with pytest.raises(ValueError, match="max_stances"):
        RowConfig(max_stances=0)


# --------------------------------------------------------------------------------- the stances
class _ScriptedMission:
    """Stands in for ``Mission``: each run chooses from a scripted look and reports a result."""

    looks: ClassVar[list[list[FruitEstimate]]] = []
    outcomes: ClassVar[list[list[Outcome]]] = []
    configs: ClassVar[list[MissionConfig]] = []

    def __init__(self, robot, planner, locator, operator, config, world) -> None:
        self.robot, self.operator, self.config = robot, operator, config
        self.log: list[dict[str, Any]] = []
        self.state = None
        _ScriptedMission.configs.append(config)

    def run(self, hint: Any = None) -> MissionResult:
        seen = _ScriptedMission.looks.pop(0)
        chosen = self.operator.choose(self.robot, seen, self.config.standoff_fruit_B_m[0])
        result = MissionResult(log=self.log)
        if chosen is None:
            result.outcomes = [Outcome.PERCEPTION_FAILURE]
            return result
        outcomes = _ScriptedMission.outcomes.pop(0)
        result.targets = [_estimate(*chosen.position_W)] + [
            _estimate(1.0, 0.3 * (k + 1), 1.2) for k in range(len(outcomes) - 1)
        ]
        for k, o in enumerate(outcomes):
            result.attempts.append(AttemptRecord(k, 1, outcome=o))
        result.outcomes = list(outcomes)
        self.robot.t += 30.0
        self.robot.q["spot_arm"] = np.array(Q_VIEW)  # left at the view (a survey's end)
        return result


def test_the_row_goes_stance_after_stance_until_no_fruit_is_left_to_try(monkeypatch) -> None:
    monkeypatch.setattr(row_module, "Mission", _ScriptedMission)
    z = float(FakeRobot().body_pose()[2, 3]) + 0.6
    f1, f2, f3 = _estimate(3.0, 0.0, z), _estimate(3.1, 0.4, z), _estimate(3.0, 3.5, z)
    # Start: f1 chosen, harvested with one more; then f2 (f1 again is left out), then the next
    # tree's f3 (a failure), then a look showing only fruit tried: the row is done.
    _ScriptedMission.looks = [[f1, f2], [f1, f2], [f1, f2, f3], [f1, f2, f3]]
    _ScriptedMission.outcomes = [
        [Outcome.SUCCESS, Outcome.SUCCESS], [Outcome.SUCCESS], [Outcome.UNREACHABLE],
    ]  # fmt: skip
    _ScriptedMission.configs = []
    robot, chooser = FakeRobot(), _Chooser()
    config = MissionConfig(look_at_B_m=(3.0, 0.0, 0.7))
    stances: list[int] = []
    out = harvest_row(
        robot, FakePlanner(), FakeWorld(robot, []), chooser, RobotOnlyWorld(robot), config,
        RowConfig(max_fruits=3), on_stance=lambda i, r: stances.append(i),
    )  # fmt: skip
    assert stances == [0, 1, 2, 3] and out.looks == ["start", "row", "row", "row"]
    assert [c.max_fruits for c in _ScriptedMission.configs] == [3, 3, 3, 3]
    # The operator was shown only fruit it had not tried.
    assert [len(s) for s in chooser.shown] == [2, 1, 1, 0]
    assert out.harvested == 3
    # A held fruit is released after a successful stance, never after a failed one.
    releases = [e for e in out.log if e["event"] == "release"]
    assert len(releases) == 2 and robot.commands.count(("cage", 0.0)) == 2
    # Between stances the operator backed off to the row look's distance.
    walks = [d for d in chooser.drives if d is not None and d.label == "the tree"]
    assert len(walks) == 3 and all(d.standoff_m == 3.0 for d in walks)
    assert out.log[-1]["event"] == "row_done"
    # Before each walk the Spot arm went back to its rest pose (planned, where it started).
    assert [e["event"] for e in out.log].count("stowed") == 3
    np.testing.assert_allclose(robot.q["spot_arm"], sc.ARM_READY_Q)


def test_the_stances_are_bounded(monkeypatch) -> None:
    monkeypatch.setattr(row_module, "Mission", _ScriptedMission)
    z = float(FakeRobot().body_pose()[2, 3]) + 0.6
    fruit = [_estimate(3.0, 0.2 * k, z) for k in range(10)]
    _ScriptedMission.looks = [list(fruit) for _ in range(10)]
    _ScriptedMission.outcomes = [[Outcome.SUCCESS] for _ in range(10)]
    robot = FakeRobot()
    out = harvest_row(
        robot, FakePlanner(), FakeWorld(robot, []), _Chooser(), RobotOnlyWorld(robot),
        MissionConfig(look_at_B_m=(3.0, 0.0, 0.7)), RowConfig(max_stances=3),
    )  # fmt: skip
    assert len(out.stances) == 3
    assert out.log[-1]["message"] == "stance limit (3) reached"


def test_a_real_mission_at_a_placed_robot_makes_one_stance_and_releases_the_fruit() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    out = harvest_row(
        robot, FakePlanner(), world, _Chooser(), RobotOnlyWorld(robot), MissionConfig(),
        RowConfig(max_fruits=3),
    )  # fmt: skip
    assert len(out.stances) == 1 and out.stances[0].outcomes == [Outcome.SUCCESS]
    assert robot.ee["cage"] == 0.0 and [e["event"] for e in out.log] == ["release"]
