"""NBV: Problem (1) for the target and the Spot arm's path to the view, streamed at 10 Hz. No
view within tolerance (out of the Spot arm's reach) prompts the operator (WAIT)."""

from __future__ import annotations

import math

import numpy as np

from locoharv.errors import NbvInfeasibleError, PathPlanningError
from locoharv.mission.execution import path_record
from locoharv.mission.operator import Prompt
from locoharv.mission.outcomes import Outcome
from locoharv.mission.states.context import AttemptFailed, MissionContext
from locoharv.mission.states.table import MissionState, Transition
from locoharv.planning.tool_paths import view_tool_path


def run(ctx: MissionContext) -> Transition:
    """Plan and go to the view; PERCEIVE there, or WAIT on a reach prompt."""
    assert ctx.target is not None and ctx.record is not None
    ctx.check_timeout()
    robot, c = ctx.robot, ctx.config
    ctx.record.nbv_start_time = robot.time()
    if robot.time() - ctx.target.time > c.refresh_after_s:
        fresh = ctx.match(ctx.locate(), ctx.target.center_W)
        if fresh is not None:
            ctx.target = fresh
            ctx.emit("refresh", "target estimate refreshed", estimate=fresh.to_dict())
    X_WB = ctx.X_WB()
    R, p = X_WB[:3, :3], X_WB[:3, 3]
    fruit_B = R.T @ (ctx.target.center_W - p)
    axis_B = R.T @ ctx.target.axis_W
    try:
        view = ctx.planner.plan_view(ctx.scene(ctx.target), fruit_B, axis_B, ctx.target.length_m)
    except NbvInfeasibleError as exc:
        offset = fruit_B - np.array([*c.standoff_fruit_B_m, fruit_B[2]])
        suggested = (float(offset[0]), float(offset[1]), math.atan2(fruit_B[1], fruit_B[0]))
        d = float(np.hypot(fruit_B[0], fruit_B[1]))
        message = (
            f"target {d:.2f} m away is out of the Spot arm's reach ({exc.reason}): "
            "reposition the robot"
        )
        ctx.emit("nbv_infeasible", str(exc))
        ctx.prompt = Prompt("reach", message, offset, suggested, robot.time())
        return Transition(MissionState.WAIT, message)
    except PathPlanningError as exc:
        raise AttemptFailed(Outcome.PLANNING_FAILURE, f"Spot arm path to the view: {exc}") from exc
    ctx.view = view
    ctx.emit(
        "nbv_planned",
        f"view {view.nbv.position_error_m * 1e3:.1f} mm / "
        f"{math.degrees(view.nbv.orientation_error_rad):.2f}° from the goal, "
        f"{view.trajectory.duration:.1f} s motion",
        exact=bool(view.nbv.exact),
        planning_s=round(view.planning_time_s, 3),
        phase="view",
        paths=[view_tool_path(view.scene, view, ctx.spec).to_dict()],
    )
    start_time = robot.time()
    # The view is exact on either schedule: it puts the fruit at the small arms' ideal target
    # in the mount frame, and their common workspace is a few centimetres deep. (Uncorrected,
    # the Spot arm settles about 1° short: 2 cm at the mount.)
    ctx.follow("spot_arm", view.trajectory, "view")
    # The move's timing, for the cycle's bound (experiments.cycle_bound), as a step's entry.
    ctx.emit(
        "view_reached",
        "the Spot arm is at the view",
        step="view",
        arm="spot_arm",
        start_time=round(float(start_time), 4),
        planned_s=round(float(view.trajectory.duration), 4),
        path_rad=path_record(view.trajectory),
    )
    robot.wait(c.settle_s)
    return Transition(MissionState.PERCEIVE)
