"""The lab's motion capture in the twin: frames at the system's rate on the simulator's clock,
the fruit located in the robot's frame within the calibration error, and lab missions that
still succeed under it (occlusion itself: tests/sim/test_mocap.py)."""

from __future__ import annotations

import numpy as np
import pytest

from locoharv.sim.backend import SimRobot
from locoharv.sim.fruit import fruit_center_and_axis
from locoharv.sim.scene import load_scene
from locoharv.sim.simulator import Simulator
from locoharv.sim.world import build_world
from locoharv.station.twin import MocapLocator


def _lab(seed: int = 0) -> tuple[Simulator, SimRobot]:
    sim = Simulator(build_world(load_scene("lab"), seed=seed))
    robot = SimRobot(sim, np.random.default_rng(0))
    sim.step(0.5)
    return sim, robot


def test_frames_at_the_rate_and_the_fruit_within_the_calibration() -> None:
    sim, robot = _lab()
    config = sim.world.scene.mocap
    assert config is not None and len(config.cameras_m) == 8
    exact = MocapLocator(sim, np.random.default_rng(1))
    locator = MocapLocator(sim, np.random.default_rng(1), robot)
    handle = sim.world.fruits[0]
    tracker = locator._trackers[0][1]
    frames0 = tracker.frames
    sim.step(1.0)
    assert tracker.frames - frames0 == pytest.approx(config.rate_hz, abs=1)
    assert locator.dropout_fraction == 0.0  # the arms are folded behind the robot
    centre, axis = fruit_center_and_axis(sim.data, handle)
    (mine,) = locator.locate(robot)
    (truth_frame,) = exact.locate(robot)
    assert mine.source == "mocap"
    assert robot.time() - config.latency_s - config.period_s - 0.003 <= mine.time
    # The fruit hangs still: without the calibration error the pose is within the marker
    # noise (and a latency's motion); with it, within a few 1σ of what the calibration leaves
    # over the 1.5 m from the body's origin to the fruit.
    assert np.linalg.norm(truth_frame.center_W - centre) < 0.002
    bound = 4 * (config.calibration_position_m + np.radians(config.calibration_angle_deg) * 1.5)
    assert 0.0 < np.linalg.norm(mine.center_W - centre) < bound * np.sqrt(3)
    assert float(mine.axis_W @ axis) > np.cos(np.radians(4 * config.calibration_angle_deg))
