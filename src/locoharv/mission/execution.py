"""Executing planned motions on a robot, with steady-state error compensation.

The LX-16A's position loop is proportional, so under the arm's weight each joint settles a
little short of its setpoint (about 2° at the left arm's shoulder, 8 mm at the pincher). The
servos report their position, so the executor corrects that offset: after a motion it measures
e = q_goal − q_measured and re-commands q_goal + e (integral action at the task level, a few
iterations), clipped to the joint limits. Given a ``sag`` memory, the compensation an arm ended
its last motion with is added to the whole of its next one, so that the arm does not drop back
by the sag as that motion starts. This works the same on the twin and on hardware.

Only a motion whose end must be exact (``precise``: the jaws around the stem, the cage around
the fruit) stops for correction moves. After a free-space move the error is measured and
learnt as the sag, without a move: the next motion starts with it fed forward, so it follows
its path as well as after a correction, and the second or so that the correction moves take
(0.2-0.5 s each, one to three a motion) is saved.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, MutableMapping

import numpy as np
from numpy.typing import NDArray

from locoharv.robot.arms import arm_chain, arm_joints
from locoharv.robot.interface import ExecutionReport, Robot
from locoharv.robot.trajectory import JointTrajectory, time_parameterize

__all__ = ["follow_arms_with_correction", "follow_with_correction", "path_record"]

logger = logging.getLogger(__name__)

# Stop correcting when every joint is this close to its goal [rad].
CORRECTION_TOLERANCE_RAD = 0.004
CORRECTION_ITERATIONS = 3
# Only sag-sized errors are corrected, and the total correction is capped [rad]: a larger error
# means the arm is blocked (contact), and pushing harder would wind up against the obstacle.
CORRECTION_MAX_RAD = 0.06
# Correction moves are short: slow and gentle [rad/s], [rad/s²].
CORRECTION_SPEED_RAD_S = 0.5
CORRECTION_ACCEL_RAD_S2 = 5.0


# The planned paths the log keeps are rounded to this [rad] (1e-5 rad moves the pincher's tool
# point under 5 µm at the arm's 0.35 m reach; the cycle's bound changes by microseconds).
PATH_RECORD_DECIMALS = 5


def path_record(trajectory: JointTrajectory) -> list[list[float]]:
    """The planned joint path of ``trajectory`` as the mission's log keeps it: its knots' joint
    positions [rad], rounded to ``PATH_RECORD_DECIMALS``, shape ``(n, dof)``. The knots hold
    every corner and reversal of the path (``time_parameterize`` puts knots at each), which is
    what ``experiments.cycle_bound`` needs for the least time the motion could take."""
    return np.round(np.asarray(trajectory.positions, dtype=float), PATH_RECORD_DECIMALS).tolist()


def _shifted(trajectory: JointTrajectory, offset: NDArray[np.float64], arm: str) -> JointTrajectory:
    """``trajectory`` with every knot moved by ``offset`` [rad], within the joint limits."""
    chain = arm_chain(arm)
    positions = np.clip(np.asarray(trajectory.positions) + offset, chain.lower, chain.upper)
    return JointTrajectory(
        trajectory.joint_names, trajectory.times, positions, trajectory.velocities
    )


def follow_with_correction(
    robot: Robot,
    arm: str,
    trajectory: JointTrajectory,
    rate_hz: float = 10.0,
    correct: bool = True,
    sag: MutableMapping[str, NDArray[np.float64]] | None = None,
    precise: bool = True,
) -> ExecutionReport:
    """Stream ``trajectory`` to ``arm``, then remove the steady-state joint error.

    Args:
        robot: the backend.
        arm: arm name.
        trajectory: the planned motion.
        rate_hz: command rate [Hz].
        correct: apply the steady-state compensation.
        sag: the compensation each arm ended its last motion with, by arm (read and updated).
            It is fed forward into the next motion, commanded as ``trajectory + sag[arm]``:
            the sag changes slowly with the pose, so the arm keeps near the planned path,
            instead of dropping back by the full sag as the motion starts and following the
            path that much low (in the orchard twin up to 15 mm at the pincher: enough to
            brush the stem that the plan cleared by 4 mm).
        precise: the motion's end must be exact: correction moves remove the error there.
            False (a free-space move): no correction move; the error measured at the end
            updates ``sag`` as the first correction would have, so the next motion starts
            with it fed forward.

    Returns:
        The report of the main motion, with the final error after correction.
    """
    return follow_arms_with_correction(robot, {arm: trajectory}, rate_hz, correct, sag, precise)[
        arm
    ]


def follow_arms_with_correction(
    robot: Robot,
    trajectories: Mapping[str, JointTrajectory],
    rate_hz: float = 10.0,
    correct: bool = True,
    sag: MutableMapping[str, NDArray[np.float64]] | None = None,
    precise: bool = True,
) -> dict[str, ExecutionReport]:
    """:func:`follow_with_correction` for arms that move together (``Robot.follow_arms``):
    one stream for all, then each arm's correction (``precise``) or sag update in turn."""
    goals: dict[str, NDArray[np.float64]] = {}
    commands: dict[str, NDArray[np.float64]] = {}
    streamed: dict[str, JointTrajectory] = {}
    for arm, trajectory in trajectories.items():
        feed = None if sag is None or not correct else sag.get(arm)
        goals[arm] = np.asarray(trajectory.positions[-1], dtype=float)
        streamed[arm] = trajectory if feed is None else _shifted(trajectory, feed, arm)
        commands[arm] = np.asarray(streamed[arm].positions[-1], dtype=float)
    if len(streamed) == 1:
        ((arm, trajectory),) = streamed.items()
        reports = {arm: robot.follow(arm, trajectory, rate_hz)}
    else:
        reports = robot.follow_arms(streamed, rate_hz)
    if not correct:
        return reports
    return {
        arm: _finish(robot, arm, goals[arm], commands[arm], reports[arm], rate_hz, sag, precise)
        for arm in streamed
    }


def _finish(
    robot: Robot,
    arm: str,
    goal: NDArray[np.float64],
    command: NDArray[np.float64],
    report: ExecutionReport,
    rate_hz: float,
    sag: MutableMapping[str, NDArray[np.float64]] | None,
    precise: bool,
) -> ExecutionReport:
    """After ``arm``'s motion to ``goal`` (commanded to ``command``): the correction moves
    (``precise``) or none, and the sag learnt."""
    chain = arm_chain(arm)
    error = goal - robot.joint_positions(arm)
    for _ in range(CORRECTION_ITERATIONS if precise else 0):
        worst = float(np.abs(error).max())
        if worst < CORRECTION_TOLERANCE_RAD:
            break
        if worst > CORRECTION_MAX_RAD:
            # The caller judges a blocked arm (the mission's collision_abort); this is detail.
            logger.info("%s: %.1f° from its goal, blocked? not correcting", arm, np.degrees(worst))
            break
        start = robot.joint_positions(arm)
        offset = np.clip(command + error - goal, -CORRECTION_MAX_RAD, CORRECTION_MAX_RAD)
        command = np.clip(goal + offset, chain.lower, chain.upper)
        n = len(goal)
        fix = time_parameterize(
            np.stack([start, command]),
            np.full(n, CORRECTION_SPEED_RAD_S),
            np.full(n, CORRECTION_ACCEL_RAD_S2),
            joint_names=arm_joints(arm),
        )
        robot.follow(arm, fix, rate_hz)
        error = goal - robot.joint_positions(arm)
    final = float(np.abs(error).max())
    logger.debug("%s: residual error %.2f° after correction", arm, np.degrees(final))
    if sag is not None:
        if precise and final < 5 * CORRECTION_TOLERANCE_RAD:
            sag[arm] = command - goal
        elif not precise and final <= CORRECTION_MAX_RAD:
            # What the first correction would have commanded: the sag at this pose.
            offset = np.clip(command + error - goal, -CORRECTION_MAX_RAD, CORRECTION_MAX_RAD)
            sag[arm] = np.clip(goal + offset, chain.lower, chain.upper) - goal
        else:
            sag.pop(arm, None)  # blocked or far off: nothing to learn from
    done = final < 5 * CORRECTION_TOLERANCE_RAD or (not precise and report.completed)
    return ExecutionReport(
        report.completed or done,
        report.commands,
        report.duration_s,
        report.max_tracking_error_rad,
        "" if done else report.reason,
    )
