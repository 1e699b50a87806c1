"""APPROACH: the operator chooses a fruit and drives the base to the stand-off pose in front of
it (teleoperation through the robot's base velocity commands); where the Spot arm then is
becomes its rest pose.

With no target given (``ctx.hint`` None) and ``look_at_B_m`` set, the operator first looks: the
Spot arm aims the wrist camera at the tree ahead (a planned move), the locator lists the fruit
in view (when it shows none, the camera turns to the sides, ``look_yaws_deg``, as a person pans
it along the row; when still none, the operator walks ``look_advance_m`` towards the row and
looks again), the operator chooses one
(:meth:`~locoharv.mission.operator.Operator.choose`), and the arm goes back before the walk.
What the operator knows of the fruit is that estimate.
"""

from __future__ import annotations

import math

import numpy as np

from locoharv.mission.aim import survey_poses
from locoharv.mission.locator import FruitEstimate
from locoharv.mission.operator import TargetHint
from locoharv.mission.outcomes import Outcome
from locoharv.mission.states.context import MissionContext
from locoharv.mission.states.table import MissionState, Transition
from locoharv.robot.transforms import rot_z

# Candidate look poses tried, best first, before the operator gives up aiming [-].
AIM_TRIES = 4


def aim(ctx: MissionContext, point_W: np.ndarray, what: str) -> bool:
    """Point the wrist camera at ``point_W`` (W, [m]) from the body's pose now: the best
    reachable of :func:`~locoharv.mission.aim.survey_poses` (at most :data:`AIM_TRIES`
    planned moves); False when none could be planned."""
    X_WB = ctx.X_WB()
    point_B = X_WB[:3, :3].T @ (np.asarray(point_W, dtype=float) - X_WB[:3, 3])
    for q in survey_poses(point_B, spec=ctx.spec)[:AIM_TRIES]:
        if ctx.move("spot_arm", q, what, sag=False):
            return True
    return False


def look(ctx: MissionContext) -> TargetHint | None:
    """The operator's look at the tree (module docstring): the hint it chooses, or None."""
    c = ctx.config
    assert c.look_at_B_m is not None
    q_start = ctx.robot.joint_positions("spot_arm").copy()
    estimates = _pan(ctx)
    if not estimates and c.look_advance_m > 0:
        # Nothing in view from here: walk towards the row and look again.
        X_WB = ctx.X_WB()
        ahead_B = np.asarray(c.look_at_B_m, dtype=float)
        ahead_W = X_WB[:3, :3] @ ahead_B + X_WB[:3, 3]
        left = max(float(np.hypot(ahead_B[0], ahead_B[1])) - c.look_advance_m, 0.0)
        ctx.move("spot_arm", q_start, "stow", sag=False)
        ctx.emit("look", f"no fruit in view; walking {c.look_advance_m:.1f} m closer")
        ctx.operator.drive_to_standoff(ctx.robot, TargetHint(ahead_W, left, "the row"))
        estimates = _pan(ctx, ahead_W)
    hint = ctx.operator.choose(ctx.robot, estimates, c.standoff_fruit_B_m[0])
    ctx.emit(
        "look",
        f"{len(estimates)} fruit in view; "
        + (f"the operator chose {hint.label}" if hint else "none chosen"),
        estimates=[e.to_dict() for e in estimates],
    )
    ctx.move("spot_arm", q_start, "stow", sag=False)
    return hint


def _pan(ctx: MissionContext, ahead_W: np.ndarray | None = None) -> list[FruitEstimate]:
    """Aim the camera ahead (``look_at_B_m``, or at ``ahead_W``), then to the sides
    (``look_yaws_deg``), until the locator shows a fruit; what it showed (maybe nothing)."""
    c = ctx.config
    assert c.look_at_B_m is not None
    X_WB = ctx.X_WB()
    p_B = np.asarray(c.look_at_B_m, dtype=float)
    if ahead_W is not None:
        p_B = X_WB[:3, :3].T @ (np.asarray(ahead_W, dtype=float) - X_WB[:3, 3])
    for yaw_deg in c.look_yaws_deg:
        # The look point turned about the body's vertical: ahead first, then to the sides.
        point_W = X_WB[:3, :3] @ (rot_z(math.radians(yaw_deg)) @ p_B) + X_WB[:3, 3]
        if not aim(ctx, point_W, "look"):
            ctx.emit("look", f"no clear pose to aim the camera {yaw_deg:+.0f}° off ahead")
            continue
        ctx.robot.wait(c.settle_s)
        estimates = ctx.locate()
        if estimates:
            return estimates
    return []


def run(ctx: MissionContext) -> Transition:
    """Choose a fruit if none was given, then drive to its stand-off (``ctx.hint``; None: the
    robot is there already)."""
    if ctx.hint is None and ctx.config.look_at_B_m is not None:
        ctx.hint = look(ctx)
        if ctx.hint is None:
            ctx.result.outcomes.append(Outcome.PERCEPTION_FAILURE)
            return Transition(MissionState.DONE, "the operator sees no fruit to go for")
    hint = ctx.hint
    ctx.emit(
        "operator", "operator drives to the stand-off pose" if hint else "stand-off pose given"
    )
    ctx.operator.drive_to_standoff(ctx.robot, hint)
    ctx.robot.command_base(0.0, 0.0, 0.0)
    ctx.q_rest = ctx.robot.joint_positions("spot_arm").copy()
    return Transition(MissionState.SURVEY)
