"""The hierarchical tri-manual planner: NBV for the Spot arm, then the dual-arm sequence.

:class:`TriManualPlanner` ties the parts together over one collision checker:

1. :meth:`plan_view`: Problem (1) (``planning.nbv``) for the fruit seen from the body, then a
   collision-checked, time-parameterised Spot arm trajectory to it (``planning.paths``);
2. :meth:`plan_harvest`: the predefined sequence (``planning.sequence``) for the fruit in the
   mount frame, every arm step from Problem (2) and a checked path, with the step's grasp
   contacts allowed.

It takes a compiled model and plain names, never the simulator: the mission gives it the
current state (``set_state``) and the fruit from motion capture or perception.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.planning.collision import (
    CAGE_BODIES,
    PINCHER_BODIES,
    AllowedCollisions,
    CollisionChecker,
    OccupancyQuery,
)
from locoharv.planning.nbv import NbvConfig, NbvSolution, build_nbv, solve_nbv
from locoharv.planning.paths import PathConfig, arm_limits, plan_trajectory
from locoharv.planning.sequence import (
    HARVEST_SEQUENCE,
    FruitTarget,
    HarvestPlan,
    SequenceConfig,
    Step,
    plan_harvest,
)
from locoharv.planning.trajectory import JointTrajectory
from locoharv.robot.arms import arm_chain

__all__ = ["FruitBodies", "PlannerConfig", "TriManualPlanner", "ViewPlan"]

IsValid = Callable[[NDArray[np.float64]], bool]


@dataclass(frozen=True)
class FruitBodies:
    """Names of the target fruit's bodies in the model, for the grasp's allowed contacts."""

    fruit: str
    peduncle: tuple[str, ...]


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
    """

    nbv: NbvConfig = field(default_factory=NbvConfig)
    paths: PathConfig = field(default_factory=PathConfig)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)
    clearance_m: float = 0.004


@dataclass(frozen=True)
class ViewPlan:
    """The NBV solution and the Spot arm trajectory that reaches it."""

    nbv: NbvSolution
    trajectory: JointTrajectory
    planning_time_s: float


class TriManualPlanner:
    """Plans the Spot arm's view and the dual arm's harvest over one collision checker."""

    def __init__(
        self,
        model: mujoco.MjModel,
        config: PlannerConfig | None = None,
        occupancy: OccupancyQuery | None = None,
    ) -> None:
        self.config = config or PlannerConfig()
        self.checker = CollisionChecker(
            model, occupancy=occupancy, margin_m=self.config.clearance_m
        )
        self._base_acm = self.checker.acm

    def set_state(
        self,
        qpos: ArrayLike,
        mocap_pos: ArrayLike | None = None,
        mocap_quat: ArrayLike | None = None,
    ) -> None:
        """Copy the robot's and the world's current state into the checker."""
        self.checker.set_state(np.asarray(qpos, dtype=float), mocap_pos, mocap_quat)

    # ------------------------------------------------------------------ NBV
    def plan_view(
        self,
        fruit_B: ArrayLike,
        X_WB: ArrayLike,
        q_spot: ArrayLike,
        fruit_axis_B: ArrayLike | None = None,
    ) -> ViewPlan:
        """Problem (1) and the Spot arm's path to it.

        Raises:
            NbvInfeasibleError: no feasible view close enough to the goal.
            PathPlanningError: no collision-free path to it.
        """
        t0 = time.perf_counter()
        self.checker.set_acm(self._base_acm)
        is_valid = self.checker.arm_validity("spot_arm")
        problem = build_nbv(fruit_B, X_WB, q_spot, self.config.nbv, fruit_axis_B)
        occ = self.checker.occupancy
        solution = solve_nbv(
            problem, is_valid=is_valid, occupied=None if occ is None else occ.occupied
        )
        traj = self._path("spot_arm", np.asarray(q_spot, dtype=float), solution.q, is_valid)
        return ViewPlan(solution, traj, time.perf_counter() - t0)

    # ------------------------------------------------------------- harvest
    def plan_harvest(
        self,
        fruit: FruitTarget,
        fruit_bodies: FruitBodies,
        q_small: Mapping[str, ArrayLike],
        sequence: Sequence[Step] = HARVEST_SEQUENCE,
    ) -> HarvestPlan:
        """The harvest sequence for ``fruit`` (in the mount frame M, with the Spot arm where the
        checker's state has it), from the small arms' joints ``q_small``.

        Raises:
            SequenceStepError: a step cannot be planned; names the step and why.
        """
        grasp_acm = {
            "pincher_peduncle": self._base_acm.allow_all(PINCHER_BODIES, fruit_bodies.peduncle),
            # A fruit without a body in the model (hardware: FruitBodies("", ())) adds none.
            "cage_fruit": self._base_acm.allow_all(
                CAGE_BODIES, tuple(b for b in (fruit_bodies.fruit, *fruit_bodies.peduncle) if b)
            ),
        }

        def validity(
            arm: str, allow: tuple[str, ...], q_by_arm: Mapping[str, NDArray[np.float64]]
        ) -> IsValid:
            acm = self._base_acm
            for name in allow:
                acm = AllowedCollisions(acm.pairs | grasp_acm[name].pairs)
            self.checker.set_acm(acm)
            for other, q in q_by_arm.items():
                if other != arm:
                    self.checker.set_arm(other, q)
            return self.checker.arm_validity(arm)

        def path(
            arm: str,
            q_a: NDArray[np.float64],
            q_b: NDArray[np.float64],
            is_valid: IsValid,
            q_by_arm: Mapping[str, NDArray[np.float64]],
        ) -> JointTrajectory:
            return self._path(arm, q_a, q_b, is_valid)

        try:
            return plan_harvest(
                fruit,
                q_small,
                validity,
                path,
                self.config.sequence,
                tuple(sequence),
            )
        finally:
            self.checker.set_acm(self._base_acm)

    def _path(
        self, arm: str, q_a: NDArray[np.float64], q_b: NDArray[np.float64], is_valid: IsValid
    ) -> JointTrajectory:
        chain = arm_chain(arm)
        vel, acc = arm_limits(arm)
        return plan_trajectory(
            arm,
            q_a,
            q_b,
            is_valid,
            chain.lower,
            chain.upper,
            vel,
            acc,
            self.config.paths,
            check_motion=self.checker.motion_validity(arm, self.config.paths.max_step_rad),
        )
