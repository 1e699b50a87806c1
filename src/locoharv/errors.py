"""The project's exception hierarchy: one base class, specific subclasses."""

from __future__ import annotations

import enum
from typing import Literal


class FailureKind(enum.StrEnum):
    """Why planning failed, for callers to branch on (never on a message's text).

    - ``unreachable``: no configuration reaches the target within the joint limits;
    - ``collision``: configurations reach it, but every one is in collision (or the path's
      start or goal is);
    - ``no_path``: start and goal are free but no path joins them (or it failed its re-check);
    - ``limits``: a start or goal outside the joint limits;
    - ``timeout``: the planner's time budget ran out.
    """

    UNREACHABLE = "unreachable"
    COLLISION = "collision"
    NO_PATH = "no_path"
    LIMITS = "limits"
    TIMEOUT = "timeout"


class LocoHarvError(Exception):
    """Base class of every error LocoHarv raises on purpose."""


class ConfigError(LocoHarvError):
    """A configuration or scene file is malformed; the message names the field."""


class UnknownNameError(LocoHarvError, KeyError):
    """A name (scene, arm, sensor, ...) is not one of the valid choices."""

    def __init__(self, kind: str, name: str, choices: list[str] | tuple[str, ...]) -> None:
        self.kind = kind
        self.name = name
        self.choices = tuple(choices)
        super().__init__(f"unknown {kind} {name!r}; available: {', '.join(self.choices)}")

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0])


class RenderingError(LocoHarvError):
    """Offscreen rendering is unavailable (no EGL/OSMesa context could be created)."""


class MissingExtraError(LocoHarvError, ImportError):
    """An optional dependency is missing; the message says which extra to install."""

    def __init__(self, package: str, extra: str) -> None:
        super().__init__(
            f"{package} is not installed; install it with: pip install 'locoharv[{extra}]'"
        )


class UnreachableTargetError(LocoHarvError):
    """An IK target has no solution within the joint limits (and collision-free, if checked).

    Attributes:
        closest_distance_m: smallest position error any candidate achieved [m].
        orientation_error_rad: orientation error of that candidate [rad].
        reason: why no solution was returned (out of reach, joint limits, collisions).
    """

    def __init__(
        self, arm: str, closest_distance_m: float, orientation_error_rad: float, reason: str
    ) -> None:
        self.arm = arm
        self.closest_distance_m = closest_distance_m
        self.orientation_error_rad = orientation_error_rad
        self.reason = reason
        super().__init__(
            f"{arm}: target unreachable ({reason}); closest candidate is "
            f"{closest_distance_m * 1e3:.2f} mm and {orientation_error_rad:.4f} rad away"
        )


class SequenceStepError(LocoHarvError):
    """A step of the harvest sequence cannot be planned or executed; names the step and why.

    Attributes:
        step: the step's name.
        reason: why, in words.
        kind: why, as data (:class:`FailureKind`).
        stage: where it failed: ``ik`` (the step's goal) or ``path`` (the motion to it).
    """

    def __init__(
        self,
        step: str,
        reason: str,
        kind: FailureKind = FailureKind.UNREACHABLE,
        stage: Literal["ik", "path"] = "ik",
    ) -> None:
        self.step = step
        self.reason = reason
        self.kind = kind
        self.stage = stage
        super().__init__(f"harvest step {step!r} failed: {reason}")


class NbvInfeasibleError(LocoHarvError):
    """No feasible Spot arm pose lies within the acceptance tolerance of the next-best view.

    Attributes:
        position_error_m: distance of the best feasible hand pose from the goal [m]
            (``inf`` when no configuration was feasible at all).
        orientation_error_rad: its orientation error [rad].
        reason: why (out of reach, exact goals infeasible, every candidate rejected).
        q: the best feasible arm configuration [rad], or None.
    """

    def __init__(
        self,
        position_error_m: float,
        orientation_error_rad: float,
        reason: str,
        q: object = None,
    ) -> None:
        self.position_error_m = position_error_m
        self.orientation_error_rad = orientation_error_rad
        self.reason = reason
        self.q = q
        super().__init__(
            f"no next-best view within tolerance ({reason}); the best feasible pose is "
            f"{position_error_m * 1e3:.1f} mm and {orientation_error_rad:.4f} rad from the goal"
        )


class PathPlanningError(LocoHarvError):
    """No collision-free joint path was found for an arm.

    Attributes:
        arm: the arm that was planned for.
        reason: why no path was returned ("start in collision", "goal in collision",
            "no path found in 0.5 s", ...).
        kind: why, as data (:class:`FailureKind`).
    """

    def __init__(self, arm: str, reason: str, kind: FailureKind = FailureKind.NO_PATH) -> None:
        self.arm = arm
        self.reason = reason
        self.kind = kind
        super().__init__(f"{arm}: {reason}")


class CollisionError(LocoHarvError):
    """A configuration that must be collision-free is not.

    Attributes:
        pairs: the colliding body pairs, robot body first (``(body, "occupancy")`` for a voxel).
    """

    def __init__(self, pairs: list[tuple[str, str]], message: str) -> None:
        self.pairs = list(pairs)
        super().__init__(f"in collision: {message}")


class ServoFaultError(LocoHarvError):
    """A bus servo failed: it stopped answering, answered garbage, or reports an unsafe state.

    Attributes:
        servo_id: bus id of the faulty servo (1-253).
        reason: what went wrong ("no reply after 3 attempts", "voltage 5.2 V below 6.0 V", ...).
    """

    def __init__(self, servo_id: int, reason: str) -> None:
        self.servo_id = servo_id
        self.reason = reason
        super().__init__(f"servo {servo_id}: {reason}")
