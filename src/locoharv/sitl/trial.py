"""One vision-assisted harvest on the hardware backend, scored by the SITL rig's twin.

:func:`run_sitl_trial` is the hardware backend's ``trial_fn`` for
``experiments.harvest.run_harvest``, so ``harvest --backend hardware --trials N --seed S``
writes the same run folder and ``summary.json`` as the sim backend. Per trial:

1. the rig's control port is asked for trial ``k``'s world (``SitlClient.trial``): what a person
   setting up the next tree does;
2. the drivers connect (``HardwareRobot.connect``: bosdyn-client to the local Spot, pyserial to
   the LX-16A bus, pyrealsense2 to the wrist camera's stream, the LiDAR's UDP packets), inside
   the safety layer;
3. the station is the one the sim backend builds for a camera trial: the scripted operator
   looks, chooses and walks on LiDAR odometry; the mission perceives with the detector on the
   RealSense frames and plans on the sensed world behind the truth firewall; the operator's
   placement error is drawn from the trial's own seed stream, as on the twin;
4. the rig scores the trial physically from the last attempt's estimate as the mission left the
   world (``TwinRig.score``: the same strict scoring as ``run_trial``, at the same instant: the
   mission's end), and the drivers close (Spot sits and powers off).

The result has ``run_trial``'s keys (``cpu_time_s`` None: the rig's CPU is not the mission's),
plus ``backend`` (``hardware``), ``rig`` (the rig's status:
its lag behind the wall clock) and ``latency`` (command and perception latencies measured
through the stack, :mod:`locoharv.sitl.latency`).
"""

from __future__ import annotations

import io
import json
import logging
import time
from dataclasses import dataclass, field, replace
from typing import Any

from locoharv.mission.outcomes import Outcome
from locoharv.planning.planner import PlannerConfig

__all__ = ["MAX_RIG_LAG_S", "SitlTrialConfig", "run_sitl_trial"]

log = logging.getLogger(__name__)

# A trial whose twin fell further behind the wall clock than this [s] is void: the robot's
# commands were played against a world that did not keep its time (the machine was overloaded),
# and the trial is recorded as ``error`` with the lag, never scored as the robot's failure.
MAX_RIG_LAG_S = 1.0


@dataclass(frozen=True)
class SitlTrialConfig:
    """A hardware-backend trial against the SITL rig.

    Attributes:
        robot_config: the robot YAML (``examples/robot-emulated.yaml``); it names the rig's
            control port (``sitl``).
        scene: the scene the rig plays (checked against the rig's status).
        attempts: attempts per fruit.
        planner: the planner's settings.
        reposition_error_m: the operator's repositioning error [m].
    The mission's settings, the operator's first look and stand-off are the sim backend's
    (``experiments.hardware_harvest.vision_station_config``).
        detector_model: the ONNX model; None: the shipped one.
    """

    robot_config: str
    scene: str = "orchard"
    attempts: int = 1
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    reposition_error_m: float = 0.02
    detector_model: str | None = None


def run_sitl_trial(config: SitlTrialConfig, seed: int, trial: int) -> dict[str, Any]:
    """Trial ``trial`` of seed ``seed`` on the hardware backend against the rig (module
    docstring); the result as ``TrialResult.to_dict`` has it, plus the SITL's keys."""
    from locoharv.drivers.hardware import HardwareRobot, load_robot_config
    from locoharv.errors import ConfigError, LocoHarvError
    from locoharv.experiments.cycle_bound import last_attempt_cycle_fields
    from locoharv.experiments.hardware_harvest import vision_station_config
    from locoharv.experiments.productivity import time_split
    from locoharv.experiments.trial import last_attempt_twisted, trial_seeds
    from locoharv.mission.safety import SafeRobot
    from locoharv.robot.model import robot_spec
    from locoharv.sim.scene import load_scene
    from locoharv.sitl.control import SitlClient
    from locoharv.sitl.latency import LatencyProbe
    from locoharv.station.station import HardwareBackend, build_station, detector_identity

    wall0 = time.perf_counter()
    robot_cfg = load_robot_config(config.robot_config)
    if robot_cfg.sitl is None:
        raise ConfigError(
            f"{config.robot_config}: no `sitl:` control address; trials need the SITL rig "
            "(`locoharv emulate --twin`); on the robot, run one harvest at a time"
        )
    rig = SitlClient(robot_cfg.sitl)
    status = rig.trial(seed, trial)
    if status["scene"] != config.scene:
        raise ConfigError(
            f"the rig plays scene {status['scene']!r}, the run asks for {config.scene!r}: "
            f"restart `locoharv emulate --twin --scene {config.scene}`"
        )
    sim_start = float(status["sim_time_s"])
    _, sequence = trial_seeds(seed, trial)
    _, _, operator_seq, _ = sequence.spawn(4)

    robot = HardwareRobot.connect(robot_cfg)
    probe = LatencyProbe(robot)
    commands = io.StringIO()  # the safety layer's command log, for the latencies
    try:
        walk = load_scene(config.scene).approach == "walk"
        station_config = replace(
            vision_station_config(robot.lidar is not None, config.attempts, walk),
            planner=config.planner,
            detector_model=config.detector_model,
            reposition_error_m=config.reposition_error_m,
        )
        with SafeRobot(robot, log=commands) as safe:
            backend = HardwareBackend(
                safe,
                robot_spec().compile(),
                lidar=robot.lidar is not None,
                operator_seed=operator_seq,
            )
            station = build_station(station_config, backend, wrap_locator=probe.wrap_locator)
            result = station.mission.run(None)
        record = result.attempts[-1] if result.attempts else None
        estimate = record.estimate if record is not None else None
        if estimate is None and result.targets:
            estimate = result.targets[0]
        mission_outcome = result.outcomes[0] if result.outcomes else Outcome.ABORTED
        # The twin judges the world as the mission left it, as run_trial does on the sim
        # backend: before the drivers close (Spot sitting down and powering off takes seconds
        # in which a fruit held loosely at the end of a harvest would go on sliding).
        score = rig.score(
            {
                "mission_outcome": mission_outcome.value,
                "estimate_center_W": None
                if estimate is None
                else [float(v) for v in estimate.center_W],
                "estimate_time": None if estimate is None else float(estimate.time),
                "twisted": last_attempt_twisted(result),
            }
        )
    finally:
        robot.close()
    lag = float(score["status"]["max_lag_s"])
    if lag > MAX_RIG_LAG_S:
        raise LocoHarvError(
            f"the SITL rig fell {lag:.1f} s behind real time (more than {MAX_RIG_LAG_S:g} s): "
            "the machine is overloaded and the trial is void; run the rig and the harvest alone"
        )
    success = bool(score["success"])
    cycle = record.cycle_time_s if (record is not None and success) else None
    # The last attempt's motions against their bound, on the robot's clock, as run_trial has
    # them (``experiments.cycle_bound``).
    timing = last_attempt_cycle_fields(result.log, record, cycle)
    # The mission's time by activity on the robot's clock (monotonic: from its first entry).
    t0 = float(result.log[0]["time"]) if result.log else 0.0
    relative = [{**e, "time": float(e["time"]) - t0} for e in result.log]
    split = time_split(relative, relative[-1]["time"] if relative else 0.0)
    log_rows = station.log + result.log
    log_rows.append(
        {
            "time": round(time.monotonic(), 4),
            "state": "done",
            "event": "truth",
            "message": f"{score['outcome']} (lenient: {score['outcome_lenient']}; mission: "
            f"{mission_outcome.value}; scored by the SITL rig)",
        }
    )
    wall = time.perf_counter() - wall0
    rows = [json.loads(line) for line in commands.getvalue().splitlines() if line]
    latency = probe.summary(rig_log=score.get("commands", []), commands=rows)
    log.info("SITL trial %d (seed %d): %s in %.1f s", trial, seed, score["outcome"], wall)
    return {
        "trial": trial,
        "seed": seed,
        "world_seed": status["world_seed"],
        "scene": config.scene,
        "perception": "camera",
        "method": "locoharv",  # the paper's method is refused on the hardware backend
        "backend": "hardware",
        "outcome": score["outcome"],
        "mission_outcome": mission_outcome.value,
        "success": success,
        "outcome_lenient": score["outcome_lenient"],
        "success_lenient": bool(score["success_lenient"]),
        "attempts": len(result.attempts),
        "cycle_time_s": cycle,
        "cycle_bound_s": timing["cycle_bound_s"],
        "cycle_over_bound": timing["cycle_over_bound"],
        "sim_time_s": float(score["sim_time_s"]) - sim_start,
        "wall_time_s": wall,
        # The mission's CPU alone would leave out the rig's (the twin, the devices), which
        # a robot does not spend: no trials-per-CPU-hour figure for SITL.
        "cpu_time_s": None,
        "timing": timing["timing"],
        "time_split_s": split,
        "row": None,  # one fruit: the row is the sim backend's (--fruits all)
        "log": log_rows,
        "recording": {},
        "target_fruit": score["target_fruit"],
        "events": score["events"],
        "prompts": sum(a.prompts for a in result.attempts),
        "collateral": score["collateral"],
        "cage": score["cage"],
        "detector": detector_identity(config.detector_model),
        "peak_torsion_nm": score["peak_torsion_nm"],
        "rig": score["status"],
        "latency": latency,
    }
