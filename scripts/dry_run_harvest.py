"""Dry-run the bimanual harvest sequence in the twin and report what the physics did.

A developer tool for the grasp physics (docs/planning.md, "The sequence, and what the twin taught
us"); it is not the mission. It builds a world, frames one fruit with
:func:`locoharv.sim.snapshot.frame_fruit`, plans the pinch phase with straight joint-space paths
(no collision check), executes it with :func:`locoharv.mission.execution.follow_with_correction`
and ``command_end_effector``, re-measures the fruit from ground truth (standing in for motion
capture), plans and executes the harvest phase, and prints per step the tracking error, the
end-effector positions, the detachment monitor's state, loads and peaks, and at the end whether
the fruit is held in the cage.

Run:
    python scripts/dry_run_harvest.py --seeds 0-9                 # lab, one line per seed
    python scripts/dry_run_harvest.py --seeds 3 -v --contacts     # per step, and the contacts
    python scripts/dry_run_harvest.py --seeds 0-49 --unbreakable  # the twist's peak torsion
    python scripts/dry_run_harvest.py --scene orchard --seeds 1 --fruit 2 --render /tmp/dry

``--contacts`` prints the robot-fruit contact forces at the moment the abscission's pull peaked
(the cause of a pull detachment); ``--render DIR`` writes a close-up of the cage after every
harvest step to ``DIR/seed<S>_<k>_<step>.png``; ``--unbreakable`` makes the abscission's torsion
threshold infinite, so that ``peak`` is the most the twist can put on the abscission (its margin
over the 0.4 N·m threshold; docs/planning.md, "The twist's margin").
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
from numpy.typing import NDArray

from locoharv.errors import SequenceStepError
from locoharv.mission.execution import follow_with_correction
from locoharv.planning.sequence import (
    HARVEST_PHASE,
    PINCH_PHASE,
    FruitTarget,
    HarvestPlan,
    SequenceConfig,
    plan_harvest,
)
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.arms import arm_joints
from locoharv.robot.trajectory import JointTrajectory, time_parameterize
from locoharv.sim import Simulator, build_world, fruit_center_and_axis, load_scene
from locoharv.sim.backend import SimRobot
from locoharv.sim.fruit import FruitHandle, FruitState
from locoharv.sim.snapshot import frame_fruit

# A fruit counts as held when its centre, in the ring's frame, lies inside the ring's radius and
# no higher above the ring than this [m] (the fingers reach 5 cm up; the fruit sits on them).
HELD_MAX_HEIGHT_M = 0.12
# Only pull peaks above this are worth a contact snapshot [N].
CONTACT_SNAPSHOT_MIN_PULL_N = 10.0


@dataclass
class ContactProbe:
    """Records the robot-fruit contacts at the step where the abscission's filtered pull peaked."""

    sim: Simulator
    fruit: FruitHandle
    step: str = ""
    peak_pull_n: float = 0.0
    peak_step: str = ""
    peak_time_s: float = 0.0
    contacts: list[tuple[str, str, float, float]] = field(default_factory=list)
    # Per step: the lowest and highest the abscission came below the pincher's tool point [m]
    # (how far the stem slid in the jaws; the lower jaw reaches PINCHER_JAW_HALF_HEIGHT_M down).
    slip: dict[str, tuple[float, float]] = field(default_factory=dict)

    def install(self) -> None:
        """Wrap the detachment monitor's update so that it is observed after every step."""
        monitor = self.sim.detachment
        update = monitor.update

        def observed(data: mujoco.MjData) -> list:
            events = update(data)
            pull = monitor.loads(self.fruit.index)[1]
            X = self.sim.site_pose("left_ee")
            below = float(
                -(X[:3, :3].T @ (data.site(self.fruit.abscission_site).xpos - X[:3, 3]))[2]
            )
            lo, hi = self.slip.get(self.step, (np.inf, -np.inf))
            self.slip[self.step] = (min(lo, below), max(hi, below))
            if pull > max(self.peak_pull_n, CONTACT_SNAPSHOT_MIN_PULL_N) and (
                monitor.state(self.fruit.index) is FruitState.ATTACHED or events
            ):
                self.peak_pull_n, self.peak_step, self.peak_time_s = pull, self.step, data.time
                self.contacts = fruit_contacts(self.sim, self.fruit)
            return events

        monitor.update = observed  # type: ignore[method-assign]


def fruit_contacts(sim: Simulator, fruit: FruitHandle) -> list[tuple[str, str, float, float]]:
    """Robot contacts on the fruit and its peduncle: (robot geom, fruit geom, normal force [N],
    force along the fruit's axis on the fruit [N], positive = pushing it up the stem)."""
    m, d = sim.model, sim.data
    ours = {m.geom(g).id for g in fruit.geoms + fruit.peduncle_geoms}
    _, axis = fruit_center_and_axis(d, fruit)
    out = []
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        if (c.geom1 in ours) == (c.geom2 in ours):
            continue
        mujoco.mj_contactForce(m, d, i, f6)
        frame = c.frame.reshape(3, 3)  # rows: normal, tangent 1, tangent 2 (world)
        f_world = frame.T @ f6[:3]  # force on geom2 from geom1
        fruit_is_2 = c.geom2 in ours
        f_on_fruit = f_world if fruit_is_2 else -f_world
        robot, ours_g = (c.geom1, c.geom2) if fruit_is_2 else (c.geom2, c.geom1)
        out.append(
            (m.geom(robot).name, m.geom(ours_g).name, float(f6[0]), float(f_on_fruit @ axis))
        )
    return out


@dataclass
class DryRunResult:
    """The outcome of one dry run."""

    seed: int
    state: FruitState
    events: list[tuple[str, float, float]]
    in_cage: bool
    fruit_to_cage_m: float
    peak_torsion_nm: float
    peak_pull_n: float
    duration_s: float
    probe: ContactProbe | None = None
    by_twist: bool = False
    error: str = ""

    @property
    def success(self) -> bool:
        """Detached by twist (not pull) and held in the cage at the end."""
        return self.state is FruitState.DETACHED and self.by_twist and self.in_cage


def straight_path(
    arm: str,
    q_a: NDArray[np.float64],
    q_b: NDArray[np.float64],
    is_valid: object,
    q_by_arm: object,
) -> JointTrajectory:
    """A straight joint-space segment, time-parameterised within the servo limits."""
    n = len(q_a)
    return time_parameterize(
        np.linspace(q_a, q_b, 2),
        np.full(n, 0.8 * dac.SERVO.max_speed),
        np.full(n, dac.SERVO_MAX_ACCEL_RAD_S2),
        joint_names=arm_joints(arm),
    )


def _no_check(
    arm: str, allow: tuple[str, ...], q_by_arm: Mapping[str, NDArray[np.float64]]
) -> Callable[[NDArray[np.float64]], bool]:
    """No collision check: the dry run is about the grasp physics, not the planner."""
    return lambda q: True


def _render(sim: Simulator, path: Path) -> None:
    from PIL import Image

    with mujoco.Renderer(sim.model, 480, 640) as r:
        cam = mujoco.MjvCamera()
        cam.lookat[:] = sim.data.body("right_ring").xpos
        cam.distance, cam.azimuth, cam.elevation = 0.3, 120.0, -5.0
        r.update_scene(sim.data, cam)
        Image.fromarray(r.render()).save(path)


def run_dry(
    seed: int,
    scene: str = "lab",
    fruit_index: int = 0,
    config: SequenceConfig | None = None,
    verbose: bool = False,
    contacts: bool = False,
    render_dir: Path | None = None,
    unbreakable: bool = False,
) -> DryRunResult:
    """Run the whole sequence on one fruit of one world; see the module docstring."""
    config = config or SequenceConfig()
    overrides = {"fruit": {"detach_torsion_nm": float("inf")}} if unbreakable else None
    world = build_world(load_scene(scene, overrides), seed)
    sim = Simulator(world)
    sim.step(0.5)
    frame_fruit(sim, fruit_index)
    sim.step(1.0)
    robot = SimRobot(sim, np.random.default_rng(seed))
    handle = world.fruits[fruit_index]
    probe = ContactProbe(sim, handle) if contacts else None
    if probe is not None:
        probe.install()

    def measure() -> FruitTarget:
        X = sim.site_pose("hand")
        c, a = fruit_center_and_axis(sim.data, handle)
        R = X[:3, :3]
        return FruitTarget(R.T @ (c - X[:3, 3]), R.T @ a, handle.length_m)

    def in_mount(p: NDArray[np.float64]) -> NDArray[np.float64]:
        X = sim.site_pose("hand")
        return X[:3, :3].T @ (p - X[:3, 3])

    def execute(plan: HarvestPlan, first: int) -> None:
        for k, p in enumerate(plan.steps):
            if probe is not None:
                probe.step = p.step.name
            if p.trajectory is not None and p.step.arm is not None:
                rep = follow_with_correction(robot, p.step.arm, p.trajectory, config.rate_hz)
                what = f"err {np.degrees(rep.max_tracking_error_rad):4.1f}°"
            elif p.step.end_effector is not None and p.end_effector_value is not None:
                robot.command_end_effector(
                    p.step.end_effector, p.end_effector_value, p.duration_s, config.rate_hz
                )
                what = (
                    f"{p.step.end_effector}={robot.end_effector_position(p.step.end_effector):.2f}"
                )
            if render_dir is not None:
                _render(sim, render_dir / f"seed{seed}_{first + k:02d}_{p.step.name}.png")
            if verbose:
                mon = sim.detachment
                left = in_mount(sim.site_pose("left_ee")[:3, 3])
                right = in_mount(sim.site_pose("right_ee")[:3, 3])
                tors, pull = mon.loads(handle.index)
                pt, pp = mon.peak_loads(handle.index)
                print(
                    f"  {p.step.name:20s} t={sim.time:6.2f} {what:14s} "
                    f"L={np.round(left, 3)} R={np.round(right, 3)} "
                    f"{mon.state(handle.index).name:9s} load {tors:.3f} N·m {pull:5.1f} N "
                    f"peak {pt:.3f} N·m {pp:5.1f} N"
                )
                if probe is not None and p.step.name in probe.slip:
                    lo, hi = probe.slip[p.step.name]
                    print(f"      abscission below the pincher {lo * 1e3:.1f}-{hi * 1e3:.1f} mm")

    q0 = {arm: sim.joint_positions(arm) for arm in ("left_arm", "right_arm")}
    plan = plan_harvest(measure(), q0, _no_check, straight_path, config, PINCH_PHASE)
    execute(plan, 0)
    q1 = {arm: sim.joint_positions(arm) for arm in ("left_arm", "right_arm")}
    error = ""
    try:
        # A fruit that fell during the pinch re-measures out of reach: that is a failure to
        # report, not a crash.
        plan = plan_harvest(measure(), q1, _no_check, straight_path, config, HARVEST_PHASE)
        execute(plan, len(PINCH_PHASE))
    except SequenceStepError as exc:
        error = str(exc)
    # Held: the fruit sits inside the ring, within the fingers' reach above it.
    c, _ = fruit_center_and_axis(sim.data, handle)
    ring = sim.data.body("right_ring")
    p_ring = ring.xmat.reshape(3, 3).T @ (c - ring.xpos)
    dist = float(np.linalg.norm(c - ring.xpos))
    held = float(np.hypot(p_ring[0], p_ring[1])) < dac.CAGE_RING_RADIUS_M and (
        0.0 < p_ring[2] < HELD_MAX_HEIGHT_M
    )
    peak_t, peak_p = sim.detachment.peak_loads(handle.index)
    fc = world.scene.fruit
    # By twist: the torsion, not the pull, reached its threshold (the monitor breaks the weld
    # whose load/threshold ratio passed 1).
    by_twist = any(
        e.kind is FruitState.DETACHED
        and e.torsion_nm / fc.detach_torsion_nm >= e.pull_n / fc.detach_pull_n
        for e in sim.events
    )
    return DryRunResult(
        seed,
        sim.detachment.state(handle.index),
        [(e.kind.name, e.torsion_nm, e.pull_n) for e in sim.events],
        held,
        dist,
        peak_t,
        peak_p,
        sim.time,
        probe,
        by_twist,
        error,
    )


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the number of failed seeds."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="lab", choices=("lab", "orchard"))
    parser.add_argument("--seeds", default="0", help="e.g. 0-9 or 1,4,7")
    parser.add_argument("--fruit", type=int, default=0, help="fruit index in the world")
    parser.add_argument("-v", "--verbose", action="store_true", help="print every step")
    parser.add_argument("--contacts", action="store_true", help="contacts at the peak pull")
    parser.add_argument("--render", type=Path, default=None, help="write close-ups here")
    parser.add_argument(
        "--unbreakable", action="store_true", help="no torsion detachment: the twist's peak"
    )
    args = parser.parse_args(argv)
    if args.render is not None:
        args.render.mkdir(parents=True, exist_ok=True)
    failures = 0
    for seed in _seeds(args.seeds):
        r = run_dry(
            seed,
            args.scene,
            args.fruit,
            None,
            args.verbose,
            args.contacts,
            args.render,
            args.unbreakable,
        )
        failures += not r.success
        print(
            f"seed {seed}: {'OK  ' if r.success else 'FAIL'} {r.state.name:15s} "
            f"events {[(k, round(t, 3), round(p, 1)) for k, t, p in r.events]} "
            f"peak {r.peak_torsion_nm:.3f} N·m {r.peak_pull_n:.1f} N "
            f"fruit-ring {r.fruit_to_cage_m * 100:.1f} cm t={r.duration_s:.1f} s {r.error}"
        )
        if r.probe is not None and r.probe.contacts:
            p = r.probe
            print(f"  pull peak {p.peak_pull_n:.1f} N at t={p.peak_time_s:.3f} s in {p.peak_step}:")
            for robot_geom, fruit_geom, normal, along in p.contacts:
                print(
                    f"    {robot_geom:24s} {fruit_geom:22s} N={normal:6.1f} axial {along:+.1f} [N]"
                )
    return failures


if __name__ == "__main__":
    sys.exit(main())
