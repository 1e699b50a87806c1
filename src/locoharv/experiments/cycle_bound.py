"""The harvest cycle's physical bound: the least time the motions a trial executed could take.

A trial's cycle (``TrialResult.cycle_time_s``) runs from the start of the last view to the fruit
held with the arms folded. In it the mission runs, one after the other, the Spot arm's move to
the view and the steps of the harvest sequence (a missed pinch's back-off and second pinch
included); each is logged with its timing (``mission.states.nbv``, ``mission.states.harvest``:
the arm or end-effector, start time, planned duration, and the planned joint path or the
end-effector's command). The bound is the sum, in that order, of each motion's least time
under its actuator's limits, where two motions the sequence lets run together
(``Step.with_previous``: the arms' unfold and fold) count as the slower of the two:

* An arm motion along its planned path: each joint must stop where it reverses, so its travel
  splits into monotone pieces of lengths d_k; a piece's least time under a speed limit v and an
  acceleration limit a is the bang-coast-bang profile

      T(d) = d / v + v / a        if d >= v² / a,
      T(d) = 2 √(d / a)           otherwise,          (T(d) = d / v for a = ∞),

  the joint's time is Σ_k T(d_k), and the motion's that of its slowest joint. The path's
  corners are not stopped at (the joints need not move together), so no motion along the
  planned path can be faster.
* An end-effector command: the servo's travel from the last command to that end-effector, at
  the servo's no-load speed (acceleration unbounded, as for the small arms). The travel is the
  commanded one: jaws or fingers stopped by the stem or the fruit travel a little less.
  A command the mission sends without waiting for it (``Step.concurrent``) costs nothing: the
  servo moves while the next steps run. A command whose previous value is unknown counts as no
  travel, so the bound stays a lower bound.
* The twist (the cage's roll step that is waited for): its planned duration. It is not a move
  the servo's speed limits but a load on the stem, timed so that the servo still has torque
  to give (``SequenceConfig.twist_time_s``, 1.2 s; docs/planning.md, "The twist's margin").
  Neither the paper nor REFERENCE.md gives a twist duration; the servo alone would turn the
  180° in 0.48 s.

What the bound leaves out is what the gap holds: the waits for the fruit and the arm to settle,
perception, the steady-state corrections, and the stops at every corner of a planned path.

Figures:

* Spot arm: 10 rad/s per joint ([URDF] ``spot_arm_macro.urdf``,
  ``robot.spot_constants.ARM_JOINTS``), 5 rad/s² (``ARM_JOINT_ACCEL_LIMITS_RAD_S2``: the URDF
  and the SDK give no acceleration limit; this is the limit the planner's trajectories use, a
  torque-budget choice argued in ``spot_constants``, so the bound is relative to it).
* LX-16A (small arms' joints, tandem pairs alike, and the three end-effector servos):
  0.16 s per 60° at 7.4 V, 6.54 rad/s ([LX16A] manual and product sheet,
  ``robot.dual_arm_constants.SERVO_NO_LOAD_SPEED_7V4_RAD_S``); no acceleration figure, so
  none is imposed. (The twin runs the servos at the paper's 7 V, 6.19 rad/s.)
* Pincher: a full close (fraction 1) turns its servo by the jaws' 22 mm travel over the 8 mm
  pinion, 2.75 rad (``PINCHER_CLOSED_M / PINCHER_PINION_RADIUS_M``).
* Cage: a full close turns the fingers through ``CAGE_CLOSE_RANGE_RAD`` (1.25 rad), the servo
  ``CAGE_GEAR_RATIO`` (3) times that: 3.75 rad.
* Roll: the cage's roll is the servo's own angle (1 rad per rad).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from locoharv.errors import LocoHarvError
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc

if TYPE_CHECKING:
    from locoharv.mission.states.context import AttemptRecord

__all__ = [
    "ACTUATOR_LIMITS",
    "END_EFFECTOR_SERVO_RAD",
    "TIMED_EVENTS",
    "StepTiming",
    "cycle_bound",
    "cycle_fields",
    "last_attempt_cycle_fields",
    "min_travel_time",
    "path_min_time",
    "step_timings",
]

# Per arm: each joint's speed [rad/s] and acceleration [rad/s²] limits (module docstring).
ACTUATOR_LIMITS: Mapping[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "spot_arm": (
        tuple(j.velocity for j in sc.ARM_JOINTS),
        tuple(sc.ARM_JOINT_ACCEL_LIMITS_RAD_S2),
    ),
    "left_arm": (
        (dac.SERVO_NO_LOAD_SPEED_7V4_RAD_S,) * dac.LEFT_ARM.dof,
        (math.inf,) * dac.LEFT_ARM.dof,
    ),
    "right_arm": (
        (dac.SERVO_NO_LOAD_SPEED_7V4_RAD_S,) * dac.RIGHT_ARM.dof,
        (math.inf,) * dac.RIGHT_ARM.dof,
    ),
}
# The servo's turn per unit of an end-effector command [rad per unit]: per close fraction for
# the pincher and the cage, per radian of roll (module docstring).
END_EFFECTOR_SERVO_RAD: Mapping[str, float] = {
    "pincher": (dac.PINCHER_CLOSED_M - dac.PINCHER_OPEN_M) / dac.PINCHER_PINION_RADIUS_M,
    "cage": (dac.CAGE_CLOSE_RANGE_RAD[1] - dac.CAGE_CLOSE_RANGE_RAD[0]) * dac.CAGE_GEAR_RATIO,
    "roll": 1.0,
}
# The log events that carry a motion's timing: the view's move and the sequence's steps.
TIMED_EVENTS = ("view_reached", "step")
_TWIST = "roll"
# The log rounds its times to 0.1 ms: a step counts within the window this far outside it [s].
_WINDOW_TOLERANCE_S = 1e-3


@dataclass(frozen=True)
class StepTiming:
    """One motion of a cycle, as executed and as bounded.

    Attributes:
        step: the step's name (``view`` for the Spot arm's move to the view).
        arm: what moved: ``spot_arm``, ``left_arm``, ``right_arm``, or the end-effector
            (``pincher``, ``cage``, ``roll``).
        planned_s: the planned duration [s].
        bound_s: the least time the motion could take (module docstring) [s].
        executed_s: the time the mission took for it, corrections included [s]; None when the
            log does not say.
        start_time_s: robot time the step started [s]; None when the log does not say.
        with_previous: the sequence lets this motion run together with the one before it
            (``Step.with_previous``).
    """

    step: str
    arm: str
    planned_s: float
    bound_s: float
    executed_s: float | None = None
    start_time_s: float | None = None
    with_previous: bool = False

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (times rounded to 0.1 ms)."""
        return {
            "step": self.step,
            "arm": self.arm,
            "planned_s": round(self.planned_s, 4),
            "bound_s": round(self.bound_s, 4),
            "executed_s": None if self.executed_s is None else round(self.executed_s, 4),
            "start_time_s": None if self.start_time_s is None else round(self.start_time_s, 4),
            "with_previous": self.with_previous,
        }


def min_travel_time(distance: float, speed: float, accel: float = math.inf) -> float:
    """Least time to travel ``distance`` from rest to rest under ``speed`` and ``accel``.

    T(d) = d/v + v/a when the joint reaches v (d >= v²/a), else 2 √(d/a); d/v for a = ∞.

    Args:
        distance: travel [rad] (or [m]), >= 0.
        speed: speed limit [rad/s], > 0.
        accel: acceleration limit [rad/s²], > 0 (``math.inf``: none).

    Returns:
        The time [s].

    Raises:
        ValueError: a negative distance or a non-positive limit.
    """
    if not distance >= 0.0:
        raise ValueError(f"distance must be >= 0, got {distance}")
    if not (speed > 0.0 and accel > 0.0):
        raise ValueError(f"speed and accel must be > 0, got {speed} and {accel}")
    if distance == 0.0:
        return 0.0
    if math.isinf(accel):
        return distance / speed
    if distance >= speed * speed / accel:
        return distance / speed + speed / accel
    return 2.0 * math.sqrt(distance / accel)


def _monotone_pieces(q: np.ndarray) -> list[float]:
    """The lengths of the monotone runs of the 1-D sequence ``q`` (split at reversals) [rad]."""
    steps = np.diff(q)
    steps = steps[steps != 0.0]
    if steps.size == 0:
        return []
    pieces: list[float] = []
    run = 0.0
    sign = np.sign(steps[0])
    for s in steps:
        if np.sign(s) != sign:
            pieces.append(run)
            run, sign = 0.0, np.sign(s)
        run += abs(float(s))
    pieces.append(run)
    return pieces


def path_min_time(path: ArrayLike, speeds: Sequence[float], accels: Sequence[float]) -> float:
    """Least time any motion along ``path`` could take: its slowest joint's Σ_k T(d_k) over the
    joint's monotone pieces (module docstring).

    Args:
        path: the path's knots [rad], shape ``(n, dof)``.
        speeds: per-joint speed limits [rad/s], length ``dof``.
        accels: per-joint acceleration limits [rad/s²] (``math.inf``: none), length ``dof``.

    Returns:
        The time [s] (0 for a path that does not move).

    Raises:
        ValueError: the limits do not match the path's joints.
    """
    q = np.asarray(path, dtype=float)
    if q.ndim != 2:
        raise ValueError(f"path must have shape (n, dof), got {q.shape}")
    dof = q.shape[1]
    if len(speeds) != dof or len(accels) != dof:
        raise ValueError(
            f"a {dof}-joint path needs {dof} speed and acceleration limits, "
            f"got {len(speeds)} and {len(accels)}"
        )
    worst = 0.0
    for j in range(dof):
        t = sum(min_travel_time(d, speeds[j], accels[j]) for d in _monotone_pieces(q[:, j]))
        worst = max(worst, t)
    return worst


def _bound(entry: Mapping[str, Any], last_value: dict[str, float]) -> float:
    """The least time of the motion ``entry`` logs; ``last_value`` (each end-effector's last
    command) is read and updated."""
    arm = str(entry["arm"])
    if "path_rad" in entry:
        if arm not in ACTUATOR_LIMITS:
            raise LocoHarvError(
                f"step {entry.get('step')!r}: no actuator limits for {arm!r}; "
                f"available: {', '.join(ACTUATOR_LIMITS)}"
            )
        speeds, accels = ACTUATOR_LIMITS[arm]
        return path_min_time(entry["path_rad"], speeds, accels)
    if arm not in END_EFFECTOR_SERVO_RAD:
        raise LocoHarvError(
            f"step {entry.get('step')!r}: no servo for {arm!r}; "
            f"available: {', '.join(END_EFFECTOR_SERVO_RAD)}"
        )
    value = entry.get("value")
    previous = last_value.get(arm)
    if value is not None:
        last_value[arm] = float(value)
    if entry.get("concurrent"):
        return 0.0  # not waited for: it runs while the next steps do
    if arm == _TWIST:
        return float(entry["planned_s"])  # the twist, at its own duration
    if value is None or previous is None:
        return 0.0  # the travel is unknown: none, so that the bound stays a bound
    travel = abs(float(value) - previous) * END_EFFECTOR_SERVO_RAD[arm]
    return min_travel_time(travel, dac.SERVO_NO_LOAD_SPEED_7V4_RAD_S)


def step_timings(
    log: Iterable[Mapping[str, Any]], start_s: float, end_s: float
) -> list[StepTiming]:
    """The timed motions the mission logged between robot times ``start_s`` and ``end_s`` [s]
    (a step counts when it started and ended within them), in the order it ran them.

    Entries of :data:`TIMED_EVENTS` without timing (a log written before the mission kept it)
    are skipped. Every end-effector command in the log, inside the window or before it, sets
    that end-effector's last value, from which the next command's travel is measured.

    Args:
        log: the mission's log entries, in order.
        start_s: the cycle's start (``AttemptRecord.nbv_start_time``) [s].
        end_s: its end (``held_time``, or the attempt's ``end_time``) [s].
    """
    last_value: dict[str, float] = {}
    rows: list[StepTiming] = []
    for entry in log:
        if entry.get("event") not in TIMED_EVENTS or "planned_s" not in entry:
            continue
        bound = _bound(entry, last_value)
        done = float(entry["time"])
        started = entry.get("start_time")
        begin = done if started is None else float(started)
        if begin < start_s - _WINDOW_TOLERANCE_S or done > end_s + _WINDOW_TOLERANCE_S:
            continue
        rows.append(
            StepTiming(
                step=str(entry.get("step", "")),
                arm=str(entry["arm"]),
                planned_s=float(entry["planned_s"]),
                bound_s=bound,
                executed_s=None if started is None else done - begin,
                start_time_s=None if started is None else begin,
                with_previous=bool(entry.get("with_previous", False)),
            )
        )
    return rows


def cycle_bound(timings: Iterable[StepTiming]) -> float:
    """The cycle's bound: the motions' least times summed in the order the mission runs them,
    a motion the sequence lets run with the one before it (``with_previous``, whether or not
    the mission ran them together) counting only where it outlasts that one [s]."""
    total = group = 0.0
    for t in timings:
        if t.with_previous:
            group = max(group, t.bound_s)
        else:
            total += group
            group = t.bound_s
    return float(total + group)


def cycle_fields(
    log: Iterable[Mapping[str, Any]],
    start_s: float | None,
    end_s: float | None,
    cycle_time_s: float | None,
) -> dict[str, Any]:
    """A trial result's timing keys, from its mission's log and its last attempt.

    Args:
        log: the mission's log.
        start_s: the last attempt's view start [s], None without an attempt.
        end_s: when its cycle ended: the fruit held, or the attempt's end [s].
        cycle_time_s: the trial's cycle time [s], None unless it succeeded.

    Returns:
        ``timing`` (the rows of :func:`step_timings`, as dicts), ``cycle_bound_s`` (their
        :func:`cycle_bound`, None unless the trial has a cycle time and a positive bound) and
        ``cycle_over_bound`` (``cycle_time_s / cycle_bound_s``, None likewise) [s, s, 1].
    """
    rows = [] if start_s is None or end_s is None else step_timings(log, start_s, end_s)
    bound = cycle_bound(rows)
    fields: dict[str, Any] = {
        "timing": [r.to_dict() for r in rows],
        "cycle_bound_s": None,
        "cycle_over_bound": None,
    }
    if cycle_time_s is not None and bound > 0.0:
        fields["cycle_bound_s"] = round(bound, 4)
        fields["cycle_over_bound"] = round(float(cycle_time_s) / bound, 4)
    return fields


def last_attempt_cycle_fields(
    log: Iterable[Mapping[str, Any]], record: AttemptRecord | None, cycle_time_s: float | None
) -> dict[str, Any]:
    """:func:`cycle_fields` of a mission's last attempt (None without one): its cycle runs
    from the view's start to the fruit held, or to the attempt's end."""
    if record is None:
        return cycle_fields(log, None, None, cycle_time_s)
    end = record.held_time or record.end_time
    return cycle_fields(log, record.nbv_start_time, end, cycle_time_s)
