"""Pictures of a world: the wrist camera's RGB-D frame and an overview (``locoharv twin render``).

To frame a fruit the robot is placed at a stand-off pose in front of it and the Spot arm is posed
so that the fruit sits at the dual arm's ideal target in front of the mount, hand level (as the
NBV planner does, but from ground truth and without obstacle checks: this is a photo, not a plan).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray
from PIL import Image
from scipy.optimize import least_squares

from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc
from locoharv.robot.kinematics import spot_arm_chain
from locoharv.robot.sensors import RgbdFrame
from locoharv.sim.camera import RgbdCamera
from locoharv.sim.fruit import fruit_center_and_axis
from locoharv.sim.simulator import Simulator

__all__ = [
    "Snapshot",
    "colorize_depth",
    "colorize_segmentation",
    "frame_fruit",
    "take_snapshot",
    "write_snapshot",
]

# Distance from the fruit to the base centre when posing for a picture [m] (fruit in reach).
STANDOFF_M = 1.05
_SETTLE_S = 0.6  # let fruit and leaves come to rest after placing the robot [s]


@dataclass
class Snapshot:
    """A rendered wrist-camera frame plus an overview picture."""

    frame: RgbdFrame
    overview: NDArray[np.uint8]
    fruit: int


def _hand_goal(X_WB: NDArray[np.float64], fruit_W: NDArray[np.float64]) -> NDArray[np.float64]:
    """Hand pose in the body frame that puts the fruit at the ideal target, hand level."""
    R_WB = X_WB[:3, :3]
    f_B = R_WB.T @ (fruit_W - X_WB[:3, 3])
    heading = math.atan2(f_B[1] - sc.ARM_JOINTS[0].offset[1], f_B[0] - sc.ARM_JOINTS[0].offset[0])
    # Hand x horizontal towards the fruit, z up (in the world, through the body's tilt).
    x_W = R_WB @ np.array([math.cos(heading), math.sin(heading), 0.0])
    x_W[2] = 0.0
    x_W /= np.linalg.norm(x_W)
    z_W = np.array([0.0, 0.0, 1.0])
    R_WH = np.column_stack([x_W, np.cross(z_W, x_W), z_W])
    p_WH = fruit_W - R_WH @ np.array(dac.IDEAL_FRUIT_IN_MOUNT_M)
    X = np.eye(4)
    X[:3, :3] = R_WB.T @ R_WH
    X[:3, 3] = R_WB.T @ (p_WH - X_WB[:3, 3])
    return X


def _pose_arm(X_BH: NDArray[np.float64]) -> NDArray[np.float64]:
    """Spot arm joints reaching hand pose X_BH (least squares over a few seeds)."""
    chain = spot_arm_chain("hand")

    def residual(q: NDArray[np.float64]) -> NDArray[np.float64]:
        X = chain.fk(q)
        dR = X_BH[:3, :3].T @ X[:3, :3]
        return np.concatenate([X[:3, 3] - X_BH[:3, 3], 0.3 * (dR - np.eye(3)).ravel()])

    best: NDArray[np.float64] | None = None
    best_cost = math.inf
    for seed in (sc.ARM_READY_Q, (0.0, -1.5, 1.8, 0.0, -0.3, 0.0), (0.0, -0.6, 0.9, 0, -0.3, 0)):
        sol = least_squares(residual, np.array(seed), bounds=(chain.lower, chain.upper))
        if sol.cost < best_cost:
            best, best_cost = sol.x, sol.cost
    assert best is not None
    return best


def frame_fruit(sim: Simulator, fruit: int) -> None:
    """Place the robot in front of ``fruit`` and pose its arm to look at it; settle."""
    d = sim.data
    p_fruit, _ = fruit_center_and_axis(d, sim.world.fruits[fruit])
    x0, y0, _ = sim.world.robot_start
    heading = math.atan2(p_fruit[1] - y0, p_fruit[0] - x0)
    bx = p_fruit[0] - STANDOFF_M * math.cos(heading)
    by = p_fruit[1] - STANDOFF_M * math.sin(heading)
    sim.base.teleport(bx, by, heading)
    sim.base.apply(d)
    mujoco.mj_forward(sim.model, d)
    X_WB = sim.body_pose("body")
    q = _pose_arm(_hand_goal(X_WB, p_fruit))
    for name, value in zip(sc.ARM_JOINT_NAMES, q):
        d.qpos[sim.model.joint(name).qposadr[0]] = value
    d.qvel[:] = 0.0
    mujoco.mj_forward(sim.model, d)
    sim.set_arm_target("spot_arm", q)
    sim.data.ctrl[[sim.model.actuator(n).id for n in sc.ARM_JOINT_NAMES]] = q
    sim.step(_SETTLE_S)


def _overview(sim: Simulator, width: int = 960, height: int = 720) -> NDArray[np.uint8]:
    m, d = sim.model, sim.data
    with mujoco.Renderer(m, height=height, width=width) as r:
        cam = mujoco.MjvCamera()
        # From behind the robot's right shoulder, looking at the hand and what it frames.
        cam.lookat[:] = 0.6 * d.site("hand").xpos + 0.4 * d.body("body").xpos
        cam.distance = 2.6
        cam.azimuth = math.degrees(sim.base.pose.yaw) - 35.0
        cam.elevation = -20.0
        r.update_scene(d, camera=cam)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return r.render().copy()


def take_snapshot(sim: Simulator, rng: np.random.Generator, fruit: int | None = None) -> Snapshot:
    """Frame a fruit and render the wrist RGB-D frame (noisy depth) and an overview.

    Args:
        sim: the simulator (its state is changed: the robot is moved).
        rng: randomness of the depth noise.
        fruit: index of the fruit to frame; ``None`` picks, among the fruit nearest the robot's
            start, the one least hidden by leaves once framed.
    """
    n = len(sim.world.fruits)
    if n == 0:
        raise ValueError("the world has no fruit to frame")
    if fruit is not None and not 0 <= fruit < n:
        raise ValueError(f"fruit {fruit} out of range; the world has {n} fruit (0-{n - 1})")
    with RgbdCamera(sim.model, sim.world.scene.camera, sim.world.instance_of_geom) as camera:
        if fruit is None:
            fruit = _least_hidden_fruit(sim, camera)
        frame_fruit(sim, fruit)
        frame = camera.render(sim.data, rng)
    return Snapshot(frame, _overview(sim), fruit)


def _least_hidden_fruit(sim: Simulator, camera: RgbdCamera, candidates: int = 6) -> int:
    x0, y0, _ = sim.world.robot_start
    start = np.array([x0, y0])
    dist = [float(np.linalg.norm(sim.data.body(f.body).xpos[:2] - start)) for f in sim.world.fruits]
    best, best_pixels = 0, -1
    for index in np.argsort(dist)[:candidates]:
        sim.reset()
        frame_fruit(sim, int(index))
        pixels = int(np.count_nonzero(camera.render_segmentation(sim.data) == index + 1))
        if pixels > best_pixels:
            best, best_pixels = int(index), pixels
    sim.reset()
    return best


def colorize_depth(depth: NDArray[np.floating], max_depth_m: float = 3.0) -> NDArray[np.uint8]:
    """Turbo-coloured depth for looking at, near = red, far = blue; no data = black."""
    from matplotlib import colormaps

    valid = depth > 0
    t = np.clip(depth / max_depth_m, 0.0, 1.0)
    rgb = (colormaps["turbo"](1.0 - t)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def colorize_segmentation(seg: NDArray[np.integer]) -> Image.Image:
    """Palette PNG whose pixel values are the instance ids (0 = background), in distinct colours."""
    palette = [0, 0, 0]
    rng = np.random.default_rng(7)  # fixed palette: the same id always gets the same colour
    for _ in range(255):
        palette += rng.integers(60, 256, size=3).tolist()
    img = Image.fromarray(seg.astype(np.uint8), mode="P")
    img.putpalette(palette)
    return img


def write_snapshot(snapshot: Snapshot, out_dir: Path) -> list[Path]:
    """Write ``rgb.png``, ``depth.npy``, ``depth.png``, ``segmentation.png``, ``camera.json`` and
    ``overview.png`` into ``out_dir``; returns the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    f = snapshot.frame
    paths = {
        name: out_dir / name
        for name in (
            "rgb.png",
            "depth.npy",
            "depth.png",
            "segmentation.png",
            "camera.json",
            "overview.png",
        )
    }
    Image.fromarray(f.rgb).save(paths["rgb.png"])
    np.save(paths["depth.npy"], f.depth.astype(np.float32))
    Image.fromarray(colorize_depth(f.depth)).save(paths["depth.png"])
    colorize_segmentation(f.segmentation).save(paths["segmentation.png"])
    info = f.camera_json()
    info["fruit_instances_in_view"] = sorted(int(i) for i in np.unique(f.segmentation) if i > 0)
    info["framed_fruit_instance"] = snapshot.fruit + 1
    paths["camera.json"].write_text(json.dumps(info, indent=2))
    Image.fromarray(snapshot.overview).save(paths["overview.png"])
    return list(paths.values())
