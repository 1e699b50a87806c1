"""The twin's robot streams both small arms at once (``SimRobot.follow_arms``): the pair takes
the longer motion's time, not the sum, and each arm arrives as it does alone; an end-effector
command of no duration is sent without stepping the twin and the servo moves meanwhile."""

from __future__ import annotations

import numpy as np
import pytest

from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.arms import arm_joints
from locoharv.robot.trajectory import JointTrajectory, time_parameterize
from locoharv.sim.backend import SimRobot
from locoharv.sim.scene import load_scene
from locoharv.sim.simulator import Simulator
from locoharv.sim.world import build_world


def _robot() -> tuple[Simulator, SimRobot]:
    sim = Simulator(build_world(load_scene("lab"), seed=0))
    robot = SimRobot(sim, np.random.default_rng(0))
    sim.step(0.3)
    return sim, robot


def _unfold(robot: SimRobot, arm: str) -> JointTrajectory:
    design = dac.LEFT_ARM if arm == "left_arm" else dac.RIGHT_ARM
    q0 = robot.joint_positions(arm)
    n = len(q0)
    return time_parameterize(
        np.stack([q0, np.array(design.extended)]),
        np.full(n, 3.0),
        np.full(n, 20.0),
        joint_names=arm_joints(arm),
    )


def test_two_arms_together_take_the_longer_motion_and_each_arrives() -> None:
    sim, robot = _robot()
    moves = {arm: _unfold(robot, arm) for arm in ("left_arm", "right_arm")}
    t0 = sim.time
    reports = robot.follow_arms(moves)
    together = sim.time - t0
    longest = max(m.duration for m in moves.values())
    assert longest <= together < longest + 0.8  # the stream, then at most the settle
    assert together < sum(m.duration for m in moves.values())
    for arm, move in moves.items():
        assert reports[arm].completed, reports[arm].reason
        np.testing.assert_allclose(robot.joint_positions(arm), move.positions[-1], atol=0.05)
    # Alone, each arm ends where it ends together (same twin, same motions).
    _, robot2 = _robot()
    for arm, move in moves.items():
        robot2.follow(arm, move)
        np.testing.assert_allclose(
            robot2.joint_positions(arm), robot.joint_positions(arm), atol=0.02
        )


def test_follow_arms_refuses_wrong_joints_and_nothing() -> None:
    _, robot = _robot()
    left = _unfold(robot, "left_arm")
    with pytest.raises(ValueError, match="right_arm"):
        robot.follow_arms({"right_arm": left})
    with pytest.raises(ValueError, match="no trajectories"):
        robot.follow_arms({})


def test_an_end_effector_command_of_no_duration_is_not_waited_for() -> None:
    sim, robot = _robot()
    t0 = sim.time
    robot.command_end_effector("cage", 1.0, 0.0)
    assert sim.time == t0  # sent, the twin not stepped
    robot.follow("left_arm", _unfold(robot, "left_arm"))  # ... the servo moves meanwhile
    assert robot.end_effector_position("cage") > 0.6  # closed on nothing (0 open, 1 shut)
