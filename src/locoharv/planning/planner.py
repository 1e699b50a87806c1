"""The hierarchical tri-manual planner: NBV for the Spot arm, then the dual-arm sequence.

:class:`TriManualPlanner` ties the parts together over one collision checker:

1. :meth:`plan_view`: Problem (1) (``planning.nbv``) for the fruit seen from the body, then a
   collision-checked, time-parameterised Spot arm trajectory to it (``planning.paths``);
2. :meth:`plan_harvest`: the predefined sequence (``planning.sequence``) for the fruit in the
   mount frame, every arm step from Problem (2) and a checked path, with the step's grasp
   contacts allowed.

It takes a compiled model and a :class:`~locoharv.robot.spec.HarvesterSpec` (the arms, tool
bodies and camera; LocoHarv-3 by default), never the simulator. Every call takes a
:class:`~locoharv.planning.scene.PlanningScene` (robot joints and body pose, the obstacle world,
the target's bodies): nothing about the world persists between calls. ``plan_view`` returns a
view whose ``scene`` already has the Spot arm at the view, for ``plan_harvest``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import NbvInfeasibleError
from locoharv.planning.collision import AllowedCollisions, CollisionChecker
from locoharv.planning.dual_arm_ik import build_ik, solve_ik
from locoharv.planning.nbv import NbvConfig, NbvSolution, build_nbv, solve_nbv
from locoharv.planning.paths import PathConfig, arm_limits, plan_path
from locoharv.planning.scene import FruitBodies, PlanningScene
from locoharv.planning.sequence import (
    HARVEST_SEQUENCE,
    FruitTarget,
    HarvestPlan,
    SequenceConfig,
    Step,
    harvest_targets,
    plan_harvest,
)
from locoharv.robot.spec import LOCOHARV3, HarvesterSpec
from locoharv.robot.trajectory import JointTrajectory, time_parameterize

__all__ = ["PlannerConfig", "TriManualPlanner", "ViewPlan"]

logger = logging.getLogger(__name__)

IsValid = Callable[[NDArray[np.float64]], bool]


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the whole planner.

    Attributes:
        nbv: next-best-view settings.
        paths: path planner settings.
        sequence: harvest sequence geometry and timing.
        clearance_m: every planned configuration keeps this far from obstacles [m] (the
            allowed grasp contacts excepted). Paths are checked at discrete steps
            (``PathConfig.max_step_rad``): a point that moves at most δ between two checks, both
            at least this clear, comes at most δ / 2 closer in between, and at 0.5° per joint
            the pincher moves under 8 mm (without a clearance, re-checks at 0.25° found its pads
            grazing the stem by 0.2 mm between two 1° checks).
        neighbour_push_m: how deep an arm may press into a neighbouring fruit or stem
            (``FruitBodies.neighbours``) [m]. A 0.2 kg avocado on a 7 cm stem hangs as a
            pendulum: pushing it 2 cm aside takes m·g·(2/7) ≈ 0.6 N, far below what the small
            arms' servos give, while sweeping through it would not be a push. The twin
            simulates the push (and any damage to the neighbour's stem).
        start_repair_rad: how far a path may first move a start that is inside the clearance
            (or resting on a surface), to reach a configuration that keeps it, or a measured
            start past a joint limit (a servo settles there: left_j3 at 2.0010 rad against its
            2.0 limit in an orchard trial), to the limit [rad per joint].
        start_repair_depth_m: the deepest contact such a start may be in [m].
    """

    nbv: NbvConfig = field(default_factory=NbvConfig)
    paths: PathConfig = field(default_factory=PathConfig)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)
    clearance_m: float = 0.004
    neighbour_push_m: float = 0.02
    start_repair_rad: float = math.radians(3.0)
    start_repair_depth_m: float = 0.002


@dataclass(frozen=True)
class ViewPlan:
    """The NBV solution and the Spot arm trajectory that reaches it.

    Attributes:
        nbv: Problem (1)'s solution.
        trajectory: the Spot arm's collision-checked trajectory to it.
        planning_time_s: wall time of the call [s].
        scene: the call's scene with the Spot arm at the view (for ``plan_harvest``).
    """

    nbv: NbvSolution
    trajectory: JointTrajectory
    planning_time_s: float
    scene: PlanningScene


class TriManualPlanner:
    """Plans the Spot arm's view and the dual arm's harvest, each call on the scene it is given.

    Args:
        model: the planning model (robot and the obstacle world whose state scenes give); its
            robot is ``spec``'s (``robot_spec(harvester=spec)`` for a variant).
        config: planner settings.
        spec: the harvester: arm chains, tool bodies, camera, ideal fruit pose, arm poses.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        config: PlannerConfig | None = None,
        spec: HarvesterSpec = LOCOHARV3,
    ) -> None:
        self.config = config or PlannerConfig()
        self.spec = spec
        self._checker = CollisionChecker(model, margin_m=self.config.clearance_m, spec=spec)
        self._base_acm = self._checker.acm
        self._qpos0 = np.array(model.qpos0, dtype=float)
        self._applied: PlanningScene | None = None

    @property
    def model(self) -> mujoco.MjModel:
        """The planning model (a private copy; scenes give its configuration)."""
        return self._checker.model

    @property
    def sequence_config(self) -> SequenceConfig:
        """The harvest sequence's geometry and timing."""
        return self.config.sequence

    def _apply(self, scene: PlanningScene, force: bool = False) -> None:
        """Put the checker in ``scene``'s state (the only way state reaches it)."""
        if scene is self._applied and not force:
            return
        c = self._checker
        c.set_state(self._qpos0 if scene.world_qpos is None else scene.world_qpos)
        for arm, q in scene.arms.items():
            if arm in c.arms:
                c.set_arm(arm, q)
        if scene.joints:
            c.set_joints(scene.joints)
        if scene.occupancy is not c.occupancy:
            c.set_occupancy(scene.occupancy)
        c.set_acm(self._base_acm)
        c.set_compliant((), 0.0)
        self._applied = scene

    def arm_validity(self, scene: PlanningScene, arm: str) -> IsValid:
        """``is_valid(q)``: whether ``arm`` at ``q`` is collision-free in ``scene`` (the other
        arms where the scene has them), with the planner's clearance."""
        check = self._checker.arm_validity(arm)

        def is_valid(q: NDArray[np.float64]) -> bool:
            self._apply(scene)
            return check(q)

        return is_valid

    # ------------------------------------------------------------------ NBV
    def plan_view(
        self,
        scene: PlanningScene,
        fruit_B: ArrayLike,
        fruit_axis_B: ArrayLike | None = None,
        fruit_length_m: float | None = None,
    ) -> ViewPlan:
        """Problem (1) and the Spot arm's path to it, from the scene's Spot arm and body pose.

        With ``fruit_length_m``, a view is only taken if the pincher can also reach its
        pre-grasp and grasp from it, collision-free (at one of the grasp heights
        :func:`~locoharv.planning.sequence.plan_harvest` tries, the scene's ``fruit`` bodies
        allowed): among the NBV's yaw and standoff candidates, the first in score order that
        leaves the stem reachable. If none does, the plain NBV is returned (the harvest plan
        then reports why).

        Raises:
            NbvInfeasibleError: no feasible view close enough to the goal.
            PathPlanningError: no collision-free path to it.
        """
        t0 = time.perf_counter()
        self._apply(scene, force=True)
        self._checker.set_compliant(scene.fruit.neighbours, self.config.neighbour_push_m)
        try:
            return self._plan_view(scene, fruit_B, fruit_axis_B, fruit_length_m, t0)
        finally:
            self._checker.set_compliant((), 0.0)

    def _plan_view(
        self,
        scene: PlanningScene,
        fruit_B: ArrayLike,
        fruit_axis_B: ArrayLike | None,
        fruit_length_m: float | None,
        t0: float,
    ) -> ViewPlan:
        spot_ok = self._checker.arm_validity("spot_arm")
        q_spot = scene.arm("spot_arm")
        problem = build_nbv(
            fruit_B, scene.X_WB, q_spot, self.config.nbv, fruit_axis_B, spec=self.spec
        )
        occ = self._checker.occupancy
        occupied = None if occ is None else occ.occupied
        solution = None
        if fruit_length_m is not None:
            fruit = (np.asarray(fruit_B, dtype=float), fruit_axis_B, float(fruit_length_m))

            def harvestable(q: np.ndarray) -> bool:
                return spot_ok(q) and self._pinch_feasible(q, *fruit, scene.fruit)

            try:
                solution = solve_nbv(problem, is_valid=harvestable, occupied=occupied)
            except NbvInfeasibleError:
                logger.info("no view leaves the stem reachable; taking the plain NBV")
        if solution is None:
            solution = solve_nbv(problem, is_valid=spot_ok, occupied=occupied)
        traj = self._path("spot_arm", np.asarray(q_spot, dtype=float), solution.q, spot_ok)
        elapsed = time.perf_counter() - t0
        return ViewPlan(solution, traj, elapsed, scene.with_arm("spot_arm", solution.q))

    def _pinch_feasible(
        self,
        q_spot: np.ndarray,
        fruit_B: NDArray[np.float64],
        axis_B: ArrayLike | None,
        length_m: float,
        bodies: FruitBodies,
    ) -> bool:
        """Whether, with the Spot arm at ``q_spot``, the left arm reaches its pre-grasp and
        grasp collision-free (the right arm extended), at some grasp height."""
        c, spec = self._checker, self.spec
        saved = {arm: c.arm_q(arm) for arm in ("spot_arm", "left_arm", "right_arm")}
        X_BM = spec.chain("spot_arm").fk(q_spot)
        R, p = X_BM[:3, :3], X_BM[:3, 3]
        a_B = np.array([0.0, 0.0, 1.0]) if axis_B is None else np.asarray(axis_B, dtype=float)
        fruit = FruitTarget(R.T @ (fruit_B - p), R.T @ a_B, length_m)
        cfg = self.config.sequence
        pinch_acm = self._base_acm.allow_all(spec.pincher_bodies, bodies.peduncle)
        chain = spec.chain("left_arm")
        try:
            c.set_arm("spot_arm", q_spot)
            c.set_arm("right_arm", spec.right_arm.extended)
            for height in cfg.grasp_heights():
                targets = harvest_targets(fruit, replace(cfg, grasp_above_fruit_m=height), spec)
                left = targets["left_arm"]
                q_ref = np.array(spec.left_arm.extended)
                ok = True
                for name, acm in (("pregrasp", self._base_acm), ("grasp", pinch_acm)):
                    c.set_acm(acm)
                    problem = build_ik(
                        chain,
                        left[name].position_M,
                        q_ref,
                        target_pitch=left[name].pitch,
                        position_tol_m=cfg.reach_tolerance_m,
                        orientation_tol_rad=cfg.reach_tolerance_rad,
                        spec=spec,
                    )
                    sol = solve_ik(problem, is_valid=c.arm_validity("left_arm"))
                    if not sol.success:
                        ok = False
                        break
                    q_ref = sol.q
                if ok:
                    return True
            return False
        finally:
            c.set_acm(self._base_acm)
            for arm, q in saved.items():
                c.set_arm(arm, q)

    # ------------------------------------------------------------- harvest
    def plan_harvest(
        self,
        scene: PlanningScene,
        fruit: FruitTarget,
        sequence: Sequence[Step] = HARVEST_SEQUENCE,
    ) -> HarvestPlan:
        """The harvest sequence for ``fruit`` (in the mount frame M, with the Spot arm where
        ``scene`` has it), from the scene's small-arm joints, the scene's ``fruit`` bodies
        allowed as grasp contacts.

        Raises:
            SequenceStepError: a step cannot be planned; names the step, why and its ``kind``.
        """
        self._apply(scene, force=True)
        fruit_bodies = scene.fruit
        q_small = {arm: scene.arm(arm) for arm in ("left_arm", "right_arm")}
        pincher, cage = self.spec.pincher_bodies, self.spec.cage_bodies
        grasp_acm = {
            "pincher_peduncle": self._base_acm.allow_all(pincher, fruit_bodies.peduncle),
            "pincher_fruit": self._base_acm.allow_all(
                pincher, tuple(b for b in (fruit_bodies.fruit,) if b)
            ),
            # A fruit without a body in the model (hardware: FruitBodies("", ())) adds none.
            "cage_fruit": self._base_acm.allow_all(
                cage, tuple(b for b in (fruit_bodies.fruit, *fruit_bodies.peduncle) if b)
            ),
        }

        def validity(
            arm: str, allow: tuple[str, ...], q_by_arm: Mapping[str, NDArray[np.float64]]
        ) -> IsValid:
            acm = self._base_acm
            for name in allow:
                acm = AllowedCollisions(acm.pairs | grasp_acm[name].pairs)
            self._checker.set_acm(acm)
            for other, q in q_by_arm.items():
                if other != arm:
                    self._checker.set_arm(other, q)
            return self._checker.arm_validity(arm)

        def path(
            arm: str,
            q_a: NDArray[np.float64],
            q_b: NDArray[np.float64],
            is_valid: IsValid,
            q_by_arm: Mapping[str, NDArray[np.float64]],
        ) -> JointTrajectory:
            return self._path(arm, q_a, q_b, is_valid)

        def pair_validity(allow: tuple[str, ...]) -> Callable[[Mapping[str, NDArray]], bool]:
            acm = self._base_acm
            for name in allow:
                acm = AllowedCollisions(acm.pairs | grasp_acm[name].pairs)
            self._checker.set_acm(acm)
            # Each path was checked against everything else on its own; together, the arms
            # may only meet each other.
            return self._checker.arms_apart

        # The cage moves open (fingers splayed) in every arm step up to the encircle; it is
        # checked so (splayed fingers reach wider than straight ones).
        fingers = self.spec.cage_finger_joints
        saved = self._checker.qpos
        if any(s.name in ("right_pre_encircle", "right_encircle") for s in sequence):
            self._checker.set_joints({f: self.spec.cage_open_rad for f in fingers})
        self._checker.set_compliant(fruit_bodies.neighbours, self.config.neighbour_push_m)
        try:
            return plan_harvest(
                fruit,
                q_small,
                validity,
                path,
                self.config.sequence,
                tuple(sequence),
                spec=self.spec,
                pair_validity=pair_validity,
                max_step_rad=self.config.paths.max_step_rad,
            )
        finally:
            self._checker.set_acm(self._base_acm)
            self._checker.set_compliant((), 0.0)
            m = self._checker.model
            self._checker.set_joints(
                {f: float(saved[m.jnt_qposadr[m.joint(f).id]]) for f in fingers}
            )

    # -------------------------------------------------------------- motions
    def plan_motion(
        self,
        scene: PlanningScene,
        arm: str,
        q_goal: ArrayLike,
        *,
        speed_fraction: float = 1.0,
        hold_fruit: bool = False,
    ) -> JointTrajectory:
        """One arm from where ``scene`` has it to ``q_goal``, checked like every planned motion:
        the straight joint move when it is free, else a searched path (``planning.paths``),
        the other arms where the scene has them and the neighbours compliant.

        This is what the mission's own moves (survey, return to rest, fold, carry) are.

        Args:
            scene: the world and the robot's joints now.
            arm: ``spot_arm``, ``left_arm`` or ``right_arm``.
            q_goal: the goal [rad].
            speed_fraction: of the arm's speed and acceleration limits, in (0, 1] (a fruit in
                the cage is carried slower).
            hold_fruit: the scene's target fruit and its stem may touch the pincher and the
                cage (a fruit held, a stem still pinched).

        Raises:
            PathPlanningError: no collision-free motion (its ``kind`` says why).
            ValueError: ``speed_fraction`` outside (0, 1].
        """
        if not 0.0 < speed_fraction <= 1.0:
            raise ValueError(f"speed_fraction must be in (0, 1], got {speed_fraction}")
        self._apply(scene, force=True)
        c = self._checker
        if hold_fruit:
            bodies = tuple(b for b in (scene.fruit.fruit, *scene.fruit.peduncle) if b)
            c.set_acm(
                AllowedCollisions(
                    self._base_acm.allow_all(self.spec.pincher_bodies, bodies).pairs
                    | self._base_acm.allow_all(self.spec.cage_bodies, bodies).pairs
                )
            )
        c.set_compliant(scene.fruit.neighbours, self.config.neighbour_push_m)
        try:
            check = c.arm_validity(arm)
            q_goal = np.asarray(q_goal, dtype=float)
            return self._path(arm, scene.arm(arm), q_goal, check, speed_fraction)
        finally:
            c.set_acm(self._base_acm)
            c.set_compliant((), 0.0)

    def _path(
        self,
        arm: str,
        q_a: NDArray[np.float64],
        q_b: NDArray[np.float64],
        is_valid: IsValid,
        speed_fraction: float = 1.0,
    ) -> JointTrajectory:
        chain = self.spec.chain(arm)
        vel, acc = arm_limits(arm, self.spec)
        if speed_fraction != 1.0:
            vel, acc = speed_fraction * vel, speed_fraction * acc
        paths = self.config.paths
        check = self._checker.motion_validity(arm, paths.max_step_rad)
        # A measured start a hair past a joint limit (a servo settles a milliradian beyond
        # it) starts from the limit; further out than a repair may move it, the path is refused.
        start = inside = np.clip(q_a, chain.lower, chain.upper)
        if float(np.max(np.abs(inside - q_a))) > self.config.start_repair_rad:
            start = inside = q_a
        if not is_valid(inside):
            start = self._repair_start(arm, inside, is_valid)
        path = plan_path(
            arm, start, q_b, is_valid, chain.lower, chain.upper, paths, check, spec=self.spec
        )
        waypoints = path.waypoints
        if start is not inside:
            waypoints = np.vstack([inside, waypoints])
        return time_parameterize(waypoints, vel, acc, joint_names=path.joint_names)

    def _repair_start(
        self, arm: str, q_a: NDArray[np.float64], is_valid: IsValid
    ) -> NDArray[np.float64]:
        """A valid configuration near a start that is only too close to an obstacle.

        The arm may stop inside its clearance, or resting against a branch (the base stands a
        centimetre off where the plan assumed, sag, sway). When it is no deeper than
        ``PlannerConfig.start_repair_depth_m`` in anything, configurations up to
        ``PlannerConfig.start_repair_rad`` away are sampled, nearest first, for one that keeps
        the clearance and is reached by a straight move no deeper than that (as MoveIt's
        start-state repair). Returns ``q_a`` when there is none, for the path planner to report.
        """
        c = self._checker
        # The physics holds a touching arm within a millimetre or two of a surface; deeper
        # is not a state an arm gets into by itself.
        touch = -self.config.start_repair_depth_m
        if not c.is_valid({arm: q_a}, moving_only=True, margin_m=touch):
            return q_a
        rng = np.random.default_rng(0)
        limit = self.config.start_repair_rad
        chain = self.spec.chain(arm)
        step = self.config.paths.max_step_rad
        for radius in (0.25 * limit, 0.5 * limit, limit):
            for _ in range(20):
                q = np.clip(q_a + rng.uniform(-radius, radius, len(q_a)), chain.lower, chain.upper)
                if not is_valid(q):
                    continue
                n = max(1, math.ceil(float(np.max(np.abs(q - q_a))) / step))
                if all(
                    c.is_valid({arm: q_a + (k / n) * (q - q_a)}, moving_only=True, margin_m=touch)
                    for k in range(1, n)
                ):
                    logger.info(
                        "%s: start within the clearance; leaving it by %.2f°",
                        arm, math.degrees(float(np.max(np.abs(q - q_a)))),
                    )  # fmt: skip
                    return q
        return q_a
