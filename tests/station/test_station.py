"""The station's world selection: the twin's state, or the world from the robot's sensors."""

from __future__ import annotations

import numpy as np
import pytest

from locoharv.errors import ConfigError, UnknownNameError
from locoharv.mission.sensed_world import SensedWorld
from locoharv.planning.planner import TriManualPlanner
from locoharv.robot.model import robot_spec
from locoharv.station.station import StationConfig, TwinBackend, build_station
from locoharv.station.twin import TwinWorld


@pytest.fixture(scope="module")
def backend() -> TwinBackend:
    from locoharv.sim import Simulator, build_world, load_scene
    from locoharv.sim.backend import SimRobot

    sim = Simulator(build_world(load_scene("lab"), seed=0))
    return TwinBackend(sim, SimRobot(sim, np.random.default_rng(0)), 1, 2)


def test_the_world_is_the_twin_by_default(backend: TwinBackend) -> None:
    station = build_station(StationConfig(), backend)
    assert isinstance(station.world, TwinWorld)
    assert station.planner.model.nbody == backend.sim.model.nbody


def test_the_sensed_world_plans_on_the_robot_alone(backend: TwinBackend) -> None:
    station = build_station(StationConfig(world="sensed"), backend)
    assert isinstance(station.world, SensedWorld)
    own = robot_spec().compile()
    names = {station.planner.model.body(i).name for i in range(station.planner.model.nbody)}
    assert names == {own.body(i).name for i in range(own.nbody)}
    # A planner over the twin's world would see every body of it: refused.
    with pytest.raises(ConfigError, match="robot's own model"):
        build_station(
            StationConfig(world="sensed"), backend, planner=TriManualPlanner(backend.sim.model)
        )


def test_an_unknown_world_names_the_choices() -> None:
    with pytest.raises(UnknownNameError, match="twin, sensed"):
        StationConfig(world="truth")  # type: ignore[arg-type]


def test_the_scorer_finds_the_fruit_where_it_hung_when_the_estimate_was_taken(
    backend: TwinBackend, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The sensed world never asks the associator at planning time; after the harvest the fruit
    # is in the cage, so the scorer looks it up where it was at the estimate's time.
    from locoharv.sim.fruit import fruit_center_and_axis

    sim, associate = backend.sim, backend.associate
    associate.record()
    sim.step(0.25)
    t = sim.time
    sim.step(0.25)
    hung = associate._centres_at(t)[0]
    assert associate.nearest(hung, time=t) is sim.world.fruits[0]
    centre_now, _ = fruit_center_and_axis(sim.data, sim.world.fruits[0])
    assert float(np.linalg.norm(centre_now - hung)) < 0.15  # it hangs on: found either way
    # Moved away (into the cage, say): gone now, found at the estimate's time.
    monkeypatch.setattr(
        associate, "_centres_now", lambda: np.array([hung + np.array([0.0, 0.0, 1.0])])
    )
    assert associate.nearest(hung) is None
    assert associate.nearest(hung, time=t) is sim.world.fruits[0]
