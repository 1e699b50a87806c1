"""``locoharv plan``: NBV, the dual-arm plan and the whole sequence for one fruit, from truth.

The fruit's pose comes from the scene's motion capture (the lab) or, where a scene has none,
from the twin's ground truth. Nothing is executed: the output is the plan, its timing, and a
picture of the robot at the grasp (the planned configurations set kinematically).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from PIL import Image

from locoharv.planning.planner import TriManualPlanner
from locoharv.planning.scene import PlanningScene
from locoharv.planning.sequence import FruitTarget, HarvestPlan
from locoharv.robot.arms import arm_chain, arm_joints
from locoharv.robot.trajectory import JointTrajectory
from locoharv.sim.fruit import fruit_center_and_axis
from locoharv.sim.mocap import MotionCapture
from locoharv.sim.scene import load_scene
from locoharv.sim.simulator import Simulator
from locoharv.sim.world import build_world
from locoharv.station.twin import fruit_bodies

__all__ = ["PlanReport", "run_plan"]

logger = logging.getLogger(__name__)

_SETTLE_S = 0.5


@dataclass
class PlanReport:
    """What ``locoharv plan`` produced."""

    timing: list[dict[str, Any]]
    files: list[Path]
    plan: HarvestPlan
    fruit_index: int


def _fruit_estimate(
    sim: Simulator, fruit: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, str]:
    """Fruit centre and axis in the world: motion capture where the scene has it."""
    handle = sim.world.fruits[fruit]
    if sim.world.scene.mocap is None:
        c, a = fruit_center_and_axis(sim.data, handle)
        return c, a, "ground truth"
    mocap = MotionCapture(sim.model, handle.body, sim.world.scene.mocap)
    sample = None
    while sample is None:
        sample = mocap.poll(sim.data, rng)
        if sample is None:
            sim.step()
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, sample.quat)
    axis = R.reshape(3, 3)[:, 2]
    return sample.position - axis * 0.5 * handle.length_m, axis, "motion capture"


def _write_trajectory(traj: JointTrajectory, path: Path) -> None:
    traj.sample(10.0).to_csv(path)


def _render_at(sim: Simulator, q: dict[str, np.ndarray], path: Path) -> None:
    m, d = sim.model, sim.data
    for arm, values in q.items():
        for name, value in zip(arm_joints(arm), values):
            d.qpos[m.joint(name).qposadr[0]] = value
    mujoco.mj_forward(m, d)
    with mujoco.Renderer(m, height=720, width=960) as r:
        cam = mujoco.MjvCamera()
        cam.lookat[:] = d.site("hand").xpos + 0.2 * d.site("hand").xmat.reshape(3, 3)[:, 0]
        cam.distance = 1.1
        cam.azimuth = math.degrees(sim.base.pose.yaw) + 130.0
        cam.elevation = -15.0
        r.update_scene(d, camera=cam)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        Image.fromarray(r.render()).save(path)


def run_plan(scene: str, seed: int, out: Path, fruit: int = 0) -> PlanReport:
    """Plan the view and the harvest of ``fruit`` in the ``scene`` world of ``seed``.

    Writes ``plan.json`` (every trajectory, the NBV solution, the fruit estimate),
    ``trajectories/<step>.csv`` (commands at 10 Hz), ``timing.csv`` and ``grasp.png``.
    """
    out.mkdir(parents=True, exist_ok=True)
    world = build_world(load_scene(scene), seed)
    if not world.fruits:
        raise ValueError(f"scene {scene!r} (seed {seed}) has no fruit")
    sim = Simulator(world)
    sim.step(_SETTLE_S)
    rng = np.random.default_rng(seed)
    c_W, a_W, source = _fruit_estimate(sim, fruit, rng)
    X_WB = sim.body_pose("body")
    R_WB, p_WB = X_WB[:3, :3], X_WB[:3, 3]

    planner = TriManualPlanner(world.model)
    arms = {arm: sim.joint_positions(arm) for arm in ("spot_arm", "left_arm", "right_arm")}
    start = PlanningScene(arms=arms, X_WB=X_WB, world_qpos=sim.data.qpos)
    view = planner.plan_view(start, R_WB.T @ (c_W - p_WB), R_WB.T @ a_W)
    # The dual arm plans with the Spot arm at its view (view.scene), the fruit in the mount frame.
    X_BM = arm_chain("spot_arm").fk(view.nbv.q)
    X_WM = X_WB @ X_BM
    R_WM, p_WM = X_WM[:3, :3], X_WM[:3, 3]
    handle = world.fruits[fruit]
    target = FruitTarget(R_WM.T @ (c_W - p_WM), R_WM.T @ a_W, handle.length_m)
    plan = planner.plan_harvest(view.scene.with_fruit(fruit_bodies(world, handle)), target)

    files: list[Path] = []
    traj_dir = out / "trajectories"
    traj_dir.mkdir(exist_ok=True)
    _write_trajectory(view.trajectory, traj_dir / "00_nbv_spot_arm.csv")
    files.append(traj_dir / "00_nbv_spot_arm.csv")
    timing: list[dict[str, Any]] = [
        {
            "stage": "nbv (Problem 1) + Spot arm path",
            "arm": "spot_arm",
            "planning_ms": 1e3 * view.planning_time_s,
            "duration_s": view.trajectory.duration,
        }
    ]
    for k, step in enumerate(plan.steps, start=1):
        if step.trajectory is not None:
            path = traj_dir / f"{k:02d}_{step.step.name}.csv"
            _write_trajectory(step.trajectory, path)
            files.append(path)
        timing.append(
            {
                "stage": step.step.name,
                "arm": step.step.arm or step.step.end_effector,
                "planning_ms": 1e3 * step.planning_time_s,
                "duration_s": step.duration_s,
            }
        )
    payload = {
        "scene": scene,
        "seed": seed,
        "fruit": fruit,
        "fruit_source": source,
        "fruit_W": {"center": c_W.tolist(), "axis": a_W.tolist(), "length_m": handle.length_m},
        "fruit_M": {"center": target.center_M.tolist(), "axis": target.axis_M.tolist()},
        "nbv": {
            "q": view.nbv.q.tolist(),
            "position_error_m": view.nbv.position_error_m,
            "orientation_error_rad": view.nbv.orientation_error_rad,
            "visibility": view.nbv.visibility,
            "solve_time_s": view.nbv.solve_time_s,
        },
        "trajectories": {"nbv": json.loads(view.trajectory.to_json())}
        | {
            p.step.name: json.loads(p.trajectory.to_json())
            for p in plan.steps
            if p.trajectory is not None
        },
        "end_effector_commands": [
            {
                "step": p.step.name,
                "end_effector": p.step.end_effector,
                "value": p.end_effector_value,
                "start_s": p.start_time_s,
                "duration_s": p.duration_s,
            }
            for p in plan.steps
            if p.trajectory is None
        ],
        "timing": timing,
        "sequence_duration_s": plan.duration_s,
        "planning_time_s": view.planning_time_s + plan.planning_time_s,
    }
    (out / "plan.json").write_text(json.dumps(payload, indent=1))
    files.append(out / "plan.json")
    with (out / "timing.csv").open("w") as fh:
        fh.write("stage,arm,planning_ms,duration_s\n")
        for row in timing:
            fh.write(
                f"{row['stage']},{row['arm']},{row['planning_ms']:.3f},{row['duration_s']:.3f}\n"
            )
    files.append(out / "timing.csv")
    grasp = {p.step.name: p.trajectory for p in plan.steps if p.trajectory is not None}
    q_grasp = {
        "spot_arm": view.nbv.q,
        "left_arm": grasp["left_to_peduncle"].positions[-1],
        "right_arm": grasp["right_encircle"].positions[-1],
    }
    _render_at(sim, q_grasp, out / "grasp.png")
    files.append(out / "grasp.png")
    return PlanReport(timing, files, plan, fruit)
