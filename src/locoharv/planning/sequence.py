"""The predefined bimanual harvest sequence, as data, planned step by step.

The paper's sequence (sec. III-B, VI-A): both small arms unfold from their folded, rear-pointing
pose and extend horizontally; the left arm moves to X_L^G = T(X_R^G) and pinches the peduncle;
the right arm reaches X_R^G, encircles the fruit and rotates to detach it while the left arm
damps the peduncle's elastic energy; both arms fold back with the fruit.

Here the sequence is a tuple of :class:`Step` records (:data:`HARVEST_SEQUENCE`), each either an
arm motion to a named target or an end-effector command. :func:`plan_harvest` turns it into
timed joint trajectories. Every arm motion comes from Problem (2) (:mod:`planning.dual_arm_ik`,
nearest solution to the arm's current joints, candidates rejected by the collision checker) and
from a collision-checked path (:mod:`planning.paths`), with the allowed-collision matrix of the
step: pincher–peduncle while pinching, cage–fruit while encircling. A step that fails raises
:class:`~locoharv.errors.SequenceStepError` naming the step and the reason.

Task-space targets (all in the mount frame M, the fruit hanging along −axis):
- ``grasp``: the peduncle, ``grasp_above_fruit_m`` above the fruit's top: X_L^G = T(X_R^G) is
  this translation along the fruit axis from the cage target, with a horizontal approach;
- ``pregrasp``: straight behind the grasp along the pincher's approach (the open jaws take the
  stem between their tips);
- ``cage``: just above the fruit's centre, on its axis (X_R^G), where the fingertips close;
- ``pre_encircle``: below the fruit on its axis, clear of it;
- ``retract``: the right arm lowered and pulled back with the fruit; the left arm backed off
  along its approach.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import FailureKind, LocoHarvError, PathPlanningError, SequenceStepError
from locoharv.planning.dual_arm_ik import build_ik, solve_ik
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.arms import arm_chain
from locoharv.robot.trajectory import JointTrajectory

__all__ = [
    "HARVEST_PHASE",
    "HARVEST_SEQUENCE",
    "PINCH_PHASE",
    "FruitTarget",
    "HarvestPlan",
    "PlannedStep",
    "SequenceConfig",
    "Step",
    "fruit_below_pinch",
    "harvest_targets",
    "plan_harvest",
    "plan_harvest_at",
    "reach_problem",
]

logger = logging.getLogger(__name__)

SmallArm = Literal["left_arm", "right_arm"]


@dataclass(frozen=True)
class Step:
    """One step of the sequence.

    Attributes:
        name: step name (used in logs, failures and the trajectory files).
        arm: the small arm that moves, or ``None`` for an end-effector command.
        target: ``folded``, ``carry`` (folded with a fruit in the cage), ``extended`` (joint
            space) or a task-space target name.
        end_effector: ``pincher``, ``cage`` or ``roll`` for end-effector steps.
        value: end-effector command: close fraction in [0, 1], or roll angle [rad].
        detach_fraction: for a roll step instead of ``value``: the command as a fraction of
            ``SequenceConfig.detach_roll_rad`` (``ready_roll`` −½, ``rotate`` +½, so the twist
            is the whole configured angle).
        allow: which grasp contacts the collision checker allows during this step.
        concurrent: an end-effector command that is sent without waiting for it: the servo
            moves while the next steps run (opening the end effectors during the unfold,
            turning the cage to its start angle while it travels under the fruit).
        carrying: an arm motion with the detached fruit in the cage: it runs at
            ``SequenceConfig.carry_speed_fraction`` of the servos' speed.
    """

    name: str
    arm: SmallArm | None = None
    target: str | None = None
    end_effector: Literal["pincher", "cage", "roll"] | None = None
    value: float | None = None
    detach_fraction: float | None = None
    allow: tuple[Literal["pincher_peduncle", "pincher_fruit", "cage_fruit"], ...] = ()
    concurrent: bool = False
    carrying: bool = False


# While the pincher holds the stem, its pads may touch the fruit's neck below (a short
# pedicel): allowed until the pincher has backed off; the cage may touch the fruit once it
# encircles it.
_PINCHED: tuple[Literal["pincher_peduncle", "pincher_fruit", "cage_fruit"], ...] = (
    "pincher_peduncle",
    "pincher_fruit",
)
_HOLDING_BOTH = (*_PINCHED, "cage_fruit")

HARVEST_SEQUENCE: tuple[Step, ...] = (
    Step("open_pincher", end_effector="pincher", value=0.0, concurrent=True),
    Step("open_cage", end_effector="cage", value=0.0, concurrent=True),
    Step("unfold_left", arm="left_arm", target="extended"),
    Step("unfold_right", arm="right_arm", target="extended"),
    Step("left_pregrasp", arm="left_arm", target="pregrasp"),
    Step("left_to_peduncle", arm="left_arm", target="grasp", allow=("pincher_peduncle",)),
    Step("pinch", end_effector="pincher", value=1.0, allow=("pincher_peduncle",)),
    Step("ready_roll", end_effector="roll", detach_fraction=-0.5, concurrent=True),
    Step(
        "right_pre_encircle",
        arm="right_arm",
        target="pre_encircle",
        allow=_PINCHED,
    ),
    Step(
        "right_encircle",
        arm="right_arm",
        target="cage",
        allow=_HOLDING_BOTH,
    ),
    Step(
        "close_cage",
        end_effector="cage",
        value=1.0,
        allow=_HOLDING_BOTH,
    ),
    Step(
        "rotate",
        end_effector="roll",
        detach_fraction=0.5,
        allow=_HOLDING_BOTH,
    ),
    Step(
        "release_peduncle",
        end_effector="pincher",
        value=0.0,
        allow=_HOLDING_BOTH,
    ),
    Step(
        "left_retract",
        arm="left_arm",
        target="retract",
        allow=_HOLDING_BOTH,
    ),
    Step("right_retract", arm="right_arm", target="retract", allow=("cage_fruit",), carrying=True),
    Step("fold_left", arm="left_arm", target="folded", allow=("cage_fruit",)),
    Step("fold_right", arm="right_arm", target="carry", allow=("cage_fruit",), carrying=True),
)


# How much closer each further try puts the pre-grasp, and how much higher the cage's start,
# when the arm cannot reach them (plan_harvest; reach_problem tries the same) [m].
_PREGRASP_STEP_M = 0.01
_PRE_ENCIRCLE_STEP_M = 0.005

# The left arm's steps whose targets move with the grasp height.
_LEFT_GRASP_STEPS = frozenset(
    s.name
    for s in HARVEST_SEQUENCE
    if s.arm == "left_arm" and s.target in ("grasp", "pregrasp", "retract")
)

# The sequence in two phases. Once the pincher holds the peduncle, the fruit hangs from the pinch
# point; the right arm's targets are then derived from where the pincher really is (measured),
# X_R^G = T⁻¹(X_L), instead of from the fruit pose seen before the pinch (the paper: the held
# peduncle "provides a relative fixed position for the right arm's target").
_PINCH_END = next(i for i, s in enumerate(HARVEST_SEQUENCE) if s.name == "pinch") + 1
PINCH_PHASE: tuple[Step, ...] = HARVEST_SEQUENCE[:_PINCH_END]
HARVEST_PHASE: tuple[Step, ...] = HARVEST_SEQUENCE[_PINCH_END:]


@dataclass(frozen=True)
class SequenceConfig:
    """Geometry and timing of the sequence.

    Attributes:
        grasp_above_fruit_m: pincher target above the fruit's top, on its axis [m]: the
            preferred height. With an exact fruit pose 30 mm keeps the pads' lower edges 22 mm
            above the fruit's top, clear of its neck as Spot sways; the camera's estimate of
            the top errs by about 8 mm (σ), and pinches 14 mm low put the pads on the neck
            (pull detachments), so the grasp aims 38 mm up, within the 7-12 cm peduncle.
        grasp_above_fruit_min_m: the lowest grasp tried when the pincher collides higher up
            (the pads then clear the fruit's top by 10 mm) [m].
        grasp_step_m: how much lower each further try grasps [m].
        pregrasp_backoff_m: pre-grasp distance behind the grasp, along the pincher's approach
            [m]: the pads' tips (19 mm ahead of the tool point) 6 cm clear of the stem, so that
            the arm's swing there cannot knock a swaying stem (from a 6 cm pre-grasp, tracking
            errors and sway let a pad graze it and set a lab fruit swinging by ±4 cm).
        pregrasp_backoff_min_m: the closest pre-grasp tried when the arm cannot reach that far
            back (a fruit near the mount) [m].
        left_retract_m: how far the opened pincher backs off the stem after the twist [m].
        pre_encircle_below_m: cage tool point below the fruit's bottom before encircling [m]:
            the open fingers reach 3.6 cm above it, so their tips start 2.4 cm below the fruit.
        pre_encircle_below_min_m: the highest start tried when that is out of reach (the
            splayed fingers' tips then pass beside the fruit's narrow bottom) [m].
        cage_grip_above_centre_fraction: where the cage's fingertips close, above the fruit's
            centre, as a fraction of its length. The pear-shaped avocado is widest 0.13 L below
            its centre; fingertips closing on or below that section squeeze the fruit up and out
            of the cage once it is free (the dry runs lost it from the tips as the arm folded),
            while tips closing above it hold it better. (Claw-tipped fingers that reach over
            the fruit were tried: their tips met the fruit's bottom on the way up too often.)
        retract_m: how far the cage moves down and back with the fruit [m].
        detach_roll_rad: cage roll that twists the fruit off [rad]. The stem twists until it
            slips in the pincher's pads, at the pads' torsional hold (0.45-0.52 N·m in the
            twin); at ``twist_time_s``'s speed the torsion passes the abscission's 0.4 N·m
            within 110° of roll (docs/planning.md, "The twist's margin"). 180° of the roll
            servo's 240° leave 70° to load the stem again after a slip in the cage (160° left
            one lab seed of 50 under 0.4) and end the cage at its folded roll.
        end_effector_time_s: time allowed for an end-effector command [s].
        twist_time_s: time of the twist (the ``rotate`` step) [s]; the roll's setpoint ramps
            over the first 1.0 s of it (80 % in 10 Hz steps, ``command_end_effector``), at
            3.1 rad/s. The LX-16A's torque falls linearly with speed,
            τ = τ_stall (1 − ω/ω_max) (``ServoSpec.back_emf_damping``): at 3.1 rad/s it still
            gives 0.84 N·m, 2.1× the abscission's 0.4 N·m. The twist used to take
            ``end_effector_time_s``: 200° ramped over 0.6 s is 5.8 rad/s, 94 % of the servo's
            no-load 6.2 rad/s, where it has 0.1 N·m to give; the cage's fingers then lost the
            fruit as they turned, and the peak came from transients (0.37-0.54 N·m over lab
            seeds 0-49, two of them under 0.4).
        rate_hz: command stream rate [Hz] (the paper streams at 10 Hz).
        reach_tolerance_m: an arm target reached this closely counts as reached [m]. The IK
            solver's own tolerance is 0.1 mm; the grasp does not need it: the open jaws take the
            stem anywhere within ±20 mm across and ±19 mm along them, and the ring clears the
            widest fruit by 19 mm. 3 mm keeps a fruit at the edge of the arms' reach (seen:
            2.0-2.4 mm short) harvestable.
        reach_tolerance_rad: the same for the pincher's pitch [rad]: 2° tilts the jaws' 16 mm
            height by under 0.6 mm at the stem.
        carry_speed_fraction: the right arm's steps with the fruit in the cage (``carrying``)
            are this much slower than the servos allow [-]. The fingers hold a detached fruit by
            friction alone; at full speed (6.2 rad/s, 20 rad/s²) the fold swings the cage 0.2 m
            about right_j1 at up to 0.8 g centripetal, and the twin's lab slips (2 of 50) were
            fruit flung out there. At half speed (a quarter of that) they stayed in.
    """

    grasp_above_fruit_m: float = 0.038
    grasp_above_fruit_min_m: float = 0.018
    grasp_step_m: float = 0.004
    pregrasp_backoff_m: float = 0.08
    pregrasp_backoff_min_m: float = 0.05
    left_retract_m: float = 0.04
    pre_encircle_below_m: float = 0.06
    pre_encircle_below_min_m: float = 0.025
    cage_grip_above_centre_fraction: float = 0.05
    retract_m: float = 0.08
    detach_roll_rad: float = math.radians(180.0)
    end_effector_time_s: float = 0.8
    twist_time_s: float = 1.2
    rate_hz: float = 10.0
    reach_tolerance_m: float = 0.003
    reach_tolerance_rad: float = math.radians(2.0)
    carry_speed_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not self.twist_time_s > 0:
            raise ValueError(f"twist_time_s must be > 0, got {self.twist_time_s}")
        if not 0 < self.carry_speed_fraction <= 1:
            raise ValueError(
                f"carry_speed_fraction must be in (0, 1], got {self.carry_speed_fraction}"
            )

    def grasp_heights(self) -> tuple[float, ...]:
        """The grasp heights tried, highest first: ``grasp_above_fruit_m`` down to
        ``grasp_above_fruit_min_m`` in ``grasp_step_m`` steps [m]."""
        span = self.grasp_above_fruit_m - self.grasp_above_fruit_min_m
        n = max(math.floor(span / self.grasp_step_m + 1e-9), 0)
        return tuple(self.grasp_above_fruit_m - k * self.grasp_step_m for k in range(n + 1))


@dataclass(frozen=True)
class FruitTarget:
    """The fruit as the planner sees it, in the mount frame M.

    Attributes:
        center_M: fruit centre (midpoint of its long axis) [m].
        axis_M: unit long axis, pointing up towards the peduncle.
        length_m: fruit length [m].
    """

    center_M: NDArray[np.float64]
    axis_M: NDArray[np.float64]
    length_m: float

    @classmethod
    def hanging(cls, center_M: ArrayLike, length_m: float) -> FruitTarget:
        """A fruit hanging straight down (axis = +z of M) — the ideal pose's orientation."""
        return cls(np.asarray(center_M, dtype=float), np.array([0.0, 0.0, 1.0]), length_m)


def fruit_below_pinch(
    pincher_M: ArrayLike, up_M: ArrayLike, length_m: float, config: SequenceConfig
) -> FruitTarget:
    """The fruit hanging from a pinched peduncle: straight below the pinch point ``pincher_M``
    [m] along ``−up_M`` (gravity up, in M), by the grasp height plus half its length."""
    up = np.asarray(up_M, dtype=float)
    up = up / np.linalg.norm(up)
    center = np.asarray(pincher_M, dtype=float) - up * (config.grasp_above_fruit_m + 0.5 * length_m)
    return FruitTarget(center, up, length_m)


@dataclass(frozen=True)
class TaskTarget:
    """A small arm's task-space goal: a position in M and, for the left arm, an approach pitch."""

    position_M: NDArray[np.float64]
    pitch: float | None


def harvest_targets(fruit: FruitTarget, config: SequenceConfig) -> dict[str, dict[str, TaskTarget]]:
    """The task-space targets of both arms for a fruit (module docstring).

    X_L^G = T(X_R^G): the pincher target is the cage target translated along the fruit axis by
    (cage offset + half length + grasp height), approached horizontally from the left shoulder.
    """
    a = fruit.axis_M / np.linalg.norm(fruit.axis_M)
    L = fruit.length_m
    grip = fruit.center_M + a * config.cage_grip_above_centre_fraction * L
    cage = grip - a * dac.CAGE_FINGERTIP_ABOVE_TOOL_M
    grasp = fruit.center_M + a * (L / 2 + config.grasp_above_fruit_m)
    shoulder = np.array(dac.LEFT_SHOULDER_M)
    approach = grasp - shoulder
    approach[2] = 0.0
    approach /= max(float(np.linalg.norm(approach)), 1e-9)
    # The open jaws take the stem between their tips as the pincher moves forward along its tool
    # x (horizontal, away from the shoulder): the pre-grasp is straight behind the grasp
    # (dual_arm_constants, "Left pincher").
    pregrasp = grasp - config.pregrasp_backoff_m * approach
    # Below the fruit's bottom, clear of it by pre_encircle_below_m (the fingers reach 2 cm above
    # the cage's tool point).
    pre_encircle = fruit.center_M - a * (L / 2 + config.pre_encircle_below_m)
    right_shoulder = np.array(dac.RIGHT_SHOULDER_M)
    back = right_shoulder - cage
    back[2] = 0.0
    back /= max(float(np.linalg.norm(back)), 1e-9)
    retract = cage + config.retract_m * (back - a) / math.sqrt(2.0)
    return {
        "left_arm": {
            "grasp": TaskTarget(grasp, 0.0),
            "pregrasp": TaskTarget(pregrasp, 0.0),
            "retract": TaskTarget(grasp - config.left_retract_m * approach, 0.0),
        },
        "right_arm": {
            "cage": TaskTarget(cage, None),
            "pre_encircle": TaskTarget(pre_encircle, None),
            "retract": TaskTarget(retract, None),
        },
    }


def reach_problem(fruit: FruitTarget, config: SequenceConfig | None = None) -> str | None:
    """Why the small arms cannot reach the sequence's targets for ``fruit``, or None.

    The workspace check before the harvest: each task-space target of :func:`harvest_targets`
    must have an inverse-kinematics solution within the joint limits (collisions are the
    planner's concern), the pre-grasp and the cage's start at any of the alternatives that
    :func:`plan_harvest` tries. The arms' common workspace is small: a fruit 1-2 cm off the
    ideal target can already be out of it (``docs/planning.md`` has the map).
    """
    config = config or SequenceConfig()

    def reached(arm: SmallArm, target: TaskTarget) -> bool:
        q_ref = dac.RIGHT_ARM_LEVEL_Q if arm == "right_arm" else dac.LEFT_ARM.extended
        problem = build_ik(
            arm_chain(arm),
            target.position_M,
            np.array(q_ref),
            target_pitch=target.pitch,
            position_tol_m=config.reach_tolerance_m,
            orientation_tol_rad=config.reach_tolerance_rad,
        )
        return solve_ik(problem).success

    alternatives: dict[tuple[SmallArm, str], list[SequenceConfig]] = {
        ("left_arm", "pregrasp"): [
            replace(config, pregrasp_backoff_m=b)
            for b in np.arange(
                config.pregrasp_backoff_m, config.pregrasp_backoff_min_m - 1e-9, -_PREGRASP_STEP_M
            )
        ],
        ("right_arm", "pre_encircle"): [
            replace(config, pre_encircle_below_m=b)
            for b in np.arange(
                config.pre_encircle_below_m,
                config.pre_encircle_below_min_m - 1e-9,
                -_PRE_ENCIRCLE_STEP_M,
            )
        ],
    }
    nominal = harvest_targets(fruit, config)
    arms: tuple[SmallArm, ...] = ("left_arm", "right_arm")
    for arm in arms:
        for name, target in nominal[arm].items():
            options = alternatives.get((arm, name))
            candidates = (
                [harvest_targets(fruit, c)[arm][name] for c in options] if options else [target]
            )
            if not any(reached(arm, t) for t in candidates):
                where = np.round(target.position_M, 3).tolist()
                return f"{arm} cannot reach its {name} target {where} m in M"
    return None


@dataclass(frozen=True)
class PlannedStep:
    """A planned step: an arm trajectory or a timed end-effector command."""

    step: Step
    start_time_s: float
    duration_s: float
    trajectory: JointTrajectory | None = None
    end_effector_value: float | None = None
    planning_time_s: float = 0.0
    method: str = ""


@dataclass(frozen=True)
class HarvestPlan:
    """The whole sequence, planned; times are relative to the start of the sequence."""

    steps: tuple[PlannedStep, ...]
    fruit: FruitTarget
    planning_time_s: float
    final_q: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Execution time of the whole sequence [s]."""
        last = self.steps[-1]
        return last.start_time_s + last.duration_s

    def trajectories(self) -> dict[str, JointTrajectory]:
        """Arm trajectories by step name."""
        return {p.step.name: p.trajectory for p in self.steps if p.trajectory is not None}


# The planner is given these by the caller (the mission) so that this module depends on
# callables, not on the collision checker's or path planner's classes.
ValidityFactory = Callable[
    [str, tuple[str, ...], Mapping[str, NDArray[np.float64]]], Callable[[NDArray[np.float64]], bool]
]
PathFunction = Callable[..., JointTrajectory]


def _joint_goal(
    step: Step,
    arm: SmallArm,
    q_now: NDArray[np.float64],
    targets: Mapping[str, Mapping[str, TaskTarget]],
    is_valid: Callable[[NDArray[np.float64]], bool],
    tolerance_m: float,
    tolerance_rad: float,
) -> NDArray[np.float64]:
    design = dac.LEFT_ARM if arm == "left_arm" else dac.RIGHT_ARM
    if step.target == "folded":
        return np.array(design.folded)
    if step.target == "carry":
        # Lowered where that is free (it can meet the Spot forearm at some views), else level.
        carry = np.array(dac.RIGHT_ARM_CARRY_Q if arm == "right_arm" else design.folded)
        return carry if is_valid(carry) else np.array(design.folded)
    if step.target == "extended":
        return np.array(design.extended)
    if step.target is None or step.target not in targets[arm]:
        raise SequenceStepError(
            step.name,
            f"unknown target {step.target!r} for {arm}; "
            f"available: folded, carry, extended, {', '.join(targets[arm])}",
        )
    goal = targets[arm][step.target]
    # The right arm's cage targets are solved nearest the level-cage configuration: its 3 DoF
    # cannot hold the cage level, and the nearest-to-current branch can tilt it by 50°.
    q_ref = np.array(dac.RIGHT_ARM_LEVEL_Q) if arm == "right_arm" else q_now
    problem = build_ik(
        arm_chain(arm),
        goal.position_M,
        q_ref,
        target_pitch=goal.pitch,
        position_tol_m=tolerance_m,
        orientation_tol_rad=tolerance_rad,
    )
    solution = solve_ik(problem, is_valid=is_valid)
    if not solution.success:
        raise SequenceStepError(
            step.name,
            f"{arm} cannot reach its {step.target} target "
            f"{np.round(goal.position_M, 3).tolist()} m in M: {solution.reason} "
            f"(closest {solution.position_error_m * 1e3:.1f} mm, "
            f"{math.degrees(solution.orientation_error_rad):.1f}°)",
            FailureKind.COLLISION if solution.rejected else FailureKind.UNREACHABLE,
        )
    return solution.q


def plan_harvest(
    fruit: FruitTarget,
    q_start: Mapping[str, ArrayLike],
    validity: ValidityFactory,
    plan_path: PathFunction,
    config: SequenceConfig | None = None,
    sequence: tuple[Step, ...] = HARVEST_SEQUENCE,
) -> HarvestPlan:
    """Plan every step of ``sequence`` for ``fruit``, grasping the peduncle as high as it can.

    The pincher's grasp height starts at ``config.grasp_above_fruit_m``; when the pincher
    collides there (a short peduncle under a thick branch), the plan is repeated with the grasp
    ``config.grasp_step_m`` lower, down to ``config.grasp_above_fruit_min_m``. Likewise, when
    the cage cannot reach below the fruit (a fruit at the far edge of the right arm's reach),
    it starts 5 mm higher, up to ``config.pre_encircle_below_min_m``; and when the pre-grasp is
    out of the left arm's reach, it comes 1 cm closer, down to ``config.pregrasp_backoff_min_m``.
    Any other failure is raised at once (the first failure, if every retry fails too).
    Arguments and errors: :func:`plan_harvest_at`.
    """
    config = config or SequenceConfig()
    first: SequenceStepError | None = None
    cfg = config
    while True:
        try:
            return plan_harvest_at(fruit, q_start, validity, plan_path, cfg, sequence)
        except SequenceStepError as exc:
            first = first or exc
            # A grasp in collision (IK solutions exist, all blocked): try a lower grasp.
            blocked = exc.stage == "ik" and exc.kind is FailureKind.COLLISION
            if exc.step in _LEFT_GRASP_STEPS and blocked:
                lower = cfg.grasp_heights()[1:]
                if not lower:
                    raise first from None
                cfg = replace(cfg, grasp_above_fruit_m=lower[0])
                what = f"the grasp {cfg.grasp_above_fruit_m * 1e3:.0f} mm above the fruit"
            elif exc.step == "left_pregrasp" and not blocked:
                cfg = replace(cfg, pregrasp_backoff_m=cfg.pregrasp_backoff_m - _PREGRASP_STEP_M)
                if cfg.pregrasp_backoff_m < cfg.pregrasp_backoff_min_m - 1e-9:
                    raise first from None
                what = f"the pre-grasp {cfg.pregrasp_backoff_m * 1e2:.0f} cm behind the stem"
            elif exc.step == "right_pre_encircle":
                cfg = replace(
                    cfg, pre_encircle_below_m=cfg.pre_encircle_below_m - _PRE_ENCIRCLE_STEP_M
                )
                if cfg.pre_encircle_below_m < cfg.pre_encircle_below_min_m - 1e-9:
                    raise first from None
                what = f"the cage {cfg.pre_encircle_below_m * 1e3:.0f} mm below the fruit"
            else:
                raise first from None
            logger.info("%s; trying %s", exc, what)


def plan_harvest_at(
    fruit: FruitTarget,
    q_start: Mapping[str, ArrayLike],
    validity: ValidityFactory,
    plan_path: PathFunction,
    config: SequenceConfig | None = None,
    sequence: tuple[Step, ...] = HARVEST_SEQUENCE,
) -> HarvestPlan:
    """Plan every step of ``sequence`` for ``fruit`` with the configured grasp height.

    Args:
        fruit: the fruit in the mount frame M.
        q_start: current joints of ``left_arm`` and ``right_arm`` [rad].
        validity: ``validity(arm, allow, q_by_arm) -> is_valid(q)``: the collision check of
            ``arm``'s configuration with the other arm at ``q_by_arm`` (the plan's current
            state) and the grasp contacts named in ``allow`` permitted.
        plan_path: ``plan_path(arm, q_a, q_b, is_valid, q_by_arm) -> JointTrajectory``: a
            collision-free, time-parameterised trajectory from ``q_a`` to ``q_b``.
        config: sequence geometry and timing.
        sequence: the steps.

    Raises:
        SequenceStepError: a step cannot be planned; the message names the step and why.
    """
    config = config or SequenceConfig()
    t_plan = time.perf_counter()
    targets = harvest_targets(fruit, config)
    q = {arm: np.asarray(q_start[arm], dtype=float).copy() for arm in ("left_arm", "right_arm")}
    planned: list[PlannedStep] = []
    t = 0.0
    for step in sequence:
        t0 = time.perf_counter()
        if step.end_effector is not None:
            value = step.value
            if step.detach_fraction is not None:  # the twist's roll steps
                value = step.detach_fraction * config.detach_roll_rad
            # A concurrent command is sent and not waited for (its servo moves meanwhile); the
            # twist takes its own, slower time.
            if step.concurrent:
                duration = 0.0
            elif step.end_effector == "roll":
                duration = config.twist_time_s
            else:
                duration = config.end_effector_time_s
            planned.append(
                PlannedStep(step, t, duration, end_effector_value=value, method="end_effector")
            )
            t += duration
            continue
        if step.arm is None:
            raise SequenceStepError(step.name, "a step needs an arm or an end-effector")
        arm = step.arm
        is_valid = validity(arm, step.allow, dict(q))
        goal = _joint_goal(
            step,
            arm,
            q[arm],
            targets,
            is_valid,
            config.reach_tolerance_m,
            config.reach_tolerance_rad,
        )
        if step.target == "extended" and not is_valid(goal.copy()):
            # The extended pose is only a way point out of the fold: where a leaf or the next
            # fruit occupies it, the arm goes to its next target straight from where it is.
            logger.info("%s: the extended pose is occupied here; skipped", step.name)
            continue
        try:
            traj = plan_path(arm, q[arm], goal, is_valid, dict(q))
        except LocoHarvError as exc:
            kind = exc.kind if isinstance(exc, PathPlanningError) else FailureKind.NO_PATH
            raise SequenceStepError(
                step.name, f"no collision-free path for {arm}: {exc}", kind, "path"
            ) from exc
        if step.carrying:
            traj = traj.slowed(1.0 / config.carry_speed_fraction)
        traj = traj.shifted(t - float(traj.times[0]))
        planned.append(
            PlannedStep(
                step,
                t,
                traj.duration,
                trajectory=traj,
                planning_time_s=time.perf_counter() - t0,
                method="path",
            )
        )
        t += traj.duration
        q[arm] = goal
        logger.debug("planned %s: %.2f s", step.name, traj.duration)
    return HarvestPlan(tuple(planned), fruit, time.perf_counter() - t_plan, final_q=q)
