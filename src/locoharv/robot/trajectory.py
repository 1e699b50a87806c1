"""Joint trajectories for every arm (Spot arm and small arms) and their time parameterisation.

One type, ``JointTrajectory``, goes to the sim backend and to the Spot and servo drivers alike:
knots (times, positions, velocities), interpolated by cubic Hermite splines. The paper streams
commands at 10 Hz; ``sample`` produces that stream.

``time_parameterize`` follows a piecewise-linear joint path exactly (the path is what the collision
checker validated) in minimum time under per-joint velocity and acceleration limits. With finite
acceleration an exactly followed corner can only be passed at zero speed, so the time-optimal
profile along such a path stops at every corner: on each segment q(s) = q_a + s·Δ, s ∈ [0, 1],
the box limits become |ṡ| ≤ min_j v_j/|Δ_j| and |s̈| ≤ min_j a_j/|Δ_j|, and the optimal s(t) is a
trapezoid (a triangle when the segment is too short to reach cruise speed). Collinear segments
are merged first, so only real corners stop. Knots sit at every phase boundary, where the motion
is piecewise quadratic in t, which cubic Hermite interpolation reproduces exactly: the
trajectory between the knots is the profile itself, never faster than its knots.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["JointTrajectory", "time_parameterize"]

FloatArray = NDArray[np.float64]

# Commands are streamed at 10 Hz in the paper (sec. III).
COMMAND_RATE_HZ = 10.0
# Limits are scaled by this factor so rounding never lands a knot a hair above a limit [1].
_LIMIT_MARGIN = 1.0 - 1e-9
# Segments shorter than this (joint-space max-norm) are dropped [rad].
_MIN_SEGMENT_RAD = 1e-12


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """A joint trajectory: knots interpolated by cubic Hermite splines.

    Attributes:
        joint_names: one name per joint.
        times: knot times [s], strictly increasing, shape ``(n,)``.
        positions: joint positions at the knots [rad], shape ``(n, dof)``.
        velocities: joint velocities at the knots [rad/s], shape ``(n, dof)``.
    """

    joint_names: tuple[str, ...]
    times: FloatArray
    positions: FloatArray
    velocities: FloatArray

    def __post_init__(self) -> None:
        names = tuple(self.joint_names)
        t = np.array(self.times, dtype=float)
        p = np.array(self.positions, dtype=float)
        v = np.array(self.velocities, dtype=float)
        n, dof = len(t), len(names)
        if t.ndim != 1 or n == 0:
            raise ValueError("times must be a non-empty 1-D array [s]")
        if p.shape != (n, dof) or v.shape != (n, dof):
            raise ValueError(
                f"positions and velocities must have shape ({n}, {dof}), got {p.shape}, {v.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            raise ValueError("trajectory values must be finite")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("times must be strictly increasing")
        for a in (t, p, v):
            a.setflags(write=False)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "velocities", v)

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    @property
    def duration(self) -> float:
        """Time from the first to the last knot [s]."""
        return float(self.times[-1] - self.times[0])

    def shifted(self, dt: float) -> JointTrajectory:
        """The same motion, ``dt`` [s] later (for chaining steps on one clock)."""
        return JointTrajectory(self.joint_names, self.times + dt, self.positions, self.velocities)

    def slowed(self, factor: float) -> JointTrajectory:
        """The same path ``factor`` (≥ 1) times slower from the first knot: speeds divided by
        ``factor``, accelerations by its square."""
        if not factor >= 1.0:
            raise ValueError(f"factor must be >= 1, got {factor}")
        t0 = self.times[0]
        return JointTrajectory(
            self.joint_names,
            t0 + (self.times - t0) * factor,
            self.positions,
            self.velocities / factor,
        )

    def _segments(self, t: ArrayLike) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
        """Knot index k, normalised time s in [0, 1] and knot spacing h [s] for each t."""
        tc: FloatArray = np.clip(np.asarray(t, dtype=float), self.times[0], self.times[-1])
        if len(self.times) == 1:
            return np.zeros(tc.shape, dtype=np.intp), np.zeros(tc.shape), np.ones(tc.shape)
        k = np.clip(np.searchsorted(self.times, tc, side="right") - 1, 0, len(self.times) - 2)
        h: FloatArray = self.times[k + 1] - self.times[k]
        return k, (tc - self.times[k]) / h, h

    def at(self, t: ArrayLike) -> FloatArray:
        """Positions at time(s) ``t`` [s], held constant outside the knot range.

        Returns:
            Joint positions [rad], shape ``t.shape + (dof,)``.
        """
        k, s, h = self._segments(t)
        if len(self.times) == 1:
            return np.broadcast_to(self.positions[0], (*np.shape(s), self.dof)).copy()
        s, h = s[..., None], h[..., None]
        s2, s3 = s * s, s * s * s
        p0, p1 = self.positions[k], self.positions[k + 1]
        v0, v1 = self.velocities[k], self.velocities[k + 1]
        return (
            (2 * s3 - 3 * s2 + 1) * p0
            + (s3 - 2 * s2 + s) * h * v0
            + (3 * s2 - 2 * s3) * p1
            + (s3 - s2) * h * v1
        )

    def velocity_at(self, t: ArrayLike) -> FloatArray:
        """Velocities at time(s) ``t`` [s] (zero outside the knot range).

        Returns:
            Joint velocities [rad/s], shape ``t.shape + (dof,)``.
        """
        t_arr = np.asarray(t, dtype=float)
        k, s, h = self._segments(t_arr)
        if len(self.times) == 1:
            return np.zeros((*np.shape(s), self.dof))
        inside = ((t_arr >= self.times[0]) & (t_arr <= self.times[-1]))[..., None]
        s, h = s[..., None], h[..., None]
        p0, p1 = self.positions[k], self.positions[k + 1]
        v0, v1 = self.velocities[k], self.velocities[k + 1]
        v = (
            (6 * s * s - 6 * s) * (p0 - p1) / h
            + (3 * s * s - 4 * s + 1) * v0
            + (3 * s * s - 2 * s) * v1
        )
        return np.where(inside, v, 0.0)

    def sample(self, rate_hz: float = COMMAND_RATE_HZ) -> JointTrajectory:
        """The command stream: knots every 1/rate_hz [s] from the start, plus the final knot.

        The samples carry the exact positions and velocities of this trajectory; the mean
        velocity between two samples is then within the limits too (it is an average of
        velocities that are).

        Args:
            rate_hz: command rate [Hz].
        """
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive [Hz], got {rate_hz}")
        dt = 1.0 / rate_hz
        t0, tf = float(self.times[0]), float(self.times[-1])
        t: FloatArray = t0 + dt * np.arange(math.floor(self.duration * rate_hz + 1e-9) + 1.0)
        if tf - t[-1] > 1e-9:
            t = np.append(t, tf)
        else:
            t[-1] = tf
        return JointTrajectory(self.joint_names, t, self.at(t), self.velocity_at(t))

    def to_json(self) -> str:
        """The trajectory as a JSON object (joint_names, times [s], positions [rad],
        velocities [rad/s])."""
        return json.dumps(
            {
                "joint_names": list(self.joint_names),
                "times": self.times.tolist(),
                "positions": self.positions.tolist(),
                "velocities": self.velocities.tolist(),
            }
        )

    @classmethod
    def from_json(cls, text: str) -> JointTrajectory:
        """Inverse of ``to_json``."""
        d = json.loads(text)
        return cls(
            tuple(d["joint_names"]),
            np.array(d["times"], dtype=float),
            np.array(d["positions"], dtype=float).reshape(-1, len(d["joint_names"])),
            np.array(d["velocities"], dtype=float).reshape(-1, len(d["joint_names"])),
        )

    def to_csv(self, path: str | Path) -> None:
        """Write one row per knot: ``time`` [s], each joint [rad], then each ``<joint>_vel``
        [rad/s]."""
        header = ",".join(["time", *self.joint_names, *(f"{n}_vel" for n in self.joint_names)])
        rows = np.column_stack([self.times, self.positions, self.velocities])
        np.savetxt(path, rows, delimiter=",", header=header, comments="", fmt="%.10g")


def _merge_collinear(path: FloatArray) -> FloatArray:
    keep = [path[0]]
    for q in path[1:]:
        if np.max(np.abs(q - keep[-1])) > _MIN_SEGMENT_RAD:
            keep.append(q)
    out = [keep[0]]
    for i in range(1, len(keep) - 1):
        a, b = keep[i] - out[-1], keep[i + 1] - keep[i]
        cos = float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
        if cos < 1.0 - 1e-12:  # a real corner
            out.append(keep[i])
    if len(keep) > 1:
        out.append(keep[-1])
    return np.array(out)


def time_parameterize(
    path: ArrayLike,
    vel_limits: ArrayLike,
    acc_limits: ArrayLike,
    *,
    joint_names: tuple[str, ...] | None = None,
    t0: float = 0.0,
) -> JointTrajectory:
    """Minimum-time trajectory that follows a piecewise-linear joint path exactly.

    Per segment Δ = q_{k+1} − q_k, with ṡ_max = min_j v_j/|Δ_j| and s̈_max = min_j a_j/|Δ_j|:
    accelerate at s̈_max to ṡ_max (or to √(s̈_max) at s = 1/2 if the segment is short), cruise,
    decelerate; at rest at every corner and at both ends.

    Args:
        path: waypoints [rad], shape ``(m, dof)``, m ≥ 1.
        vel_limits: per-joint speed limits [rad/s], shape ``(dof,)`` (or a scalar).
        acc_limits: per-joint acceleration limits [rad/s²], shape ``(dof,)`` (or a scalar).
        joint_names: names for the trajectory; ``joint_0``, ``joint_1``, ... by default.
        t0: start time [s].

    Returns:
        The trajectory, with knots at every phase boundary; |q̇_j| ≤ v_j and |q̈_j| ≤ a_j
        everywhere.

    Raises:
        ValueError: on shapes, non-finite waypoints or non-positive limits.
    """
    P = np.array(path, dtype=float)
    if P.ndim != 2 or len(P) == 0 or not np.all(np.isfinite(P)):
        raise ValueError("path must be a finite (m, dof) array of waypoints [rad], m >= 1")
    dof = P.shape[1]
    v_max = np.broadcast_to(np.asarray(vel_limits, dtype=float), (dof,)) * _LIMIT_MARGIN
    a_max = np.broadcast_to(np.asarray(acc_limits, dtype=float), (dof,)) * _LIMIT_MARGIN
    if not (np.all(v_max > 0) and np.all(a_max > 0) and np.all(np.isfinite(v_max + a_max))):
        raise ValueError("velocity and acceleration limits must be positive and finite")
    names = joint_names if joint_names is not None else tuple(f"joint_{i}" for i in range(dof))
    if len(names) != dof:
        raise ValueError(f"{len(names)} joint names for {dof} joints")

    W = _merge_collinear(P)
    times, pos, vel = [float(t0)], [W[0]], [np.zeros(dof)]
    for qa, qb in itertools.pairwise(W):
        d = qb - qa
        # Joints moving less than this set no pace (their speed stays ~1e-3 of the limit) [rad].
        moving = np.abs(d) > 1e-3 * _MIN_SEGMENT_RAD
        sd_max = float(np.min(v_max[moving] / np.abs(d[moving])))  # [1/s]
        sdd_max = float(np.min(a_max[moving] / np.abs(d[moving])))  # [1/s²]
        t = times[-1]
        if sd_max * sd_max / sdd_max >= 1.0:  # triangle: peak speed reached at s = 1/2
            t_acc = math.sqrt(1.0 / sdd_max)
            peak = sdd_max * t_acc
            times += [t + t_acc, t + 2 * t_acc]
            pos += [qa + 0.5 * d, qb]
            vel += [peak * d, np.zeros(dof)]
        else:
            t_acc = sd_max / sdd_max
            s_acc = 0.5 * sd_max * t_acc
            t_cruise = (1.0 - 2.0 * s_acc) / sd_max
            times += [t + t_acc, t + t_acc + t_cruise, t + 2 * t_acc + t_cruise]
            pos += [qa + s_acc * d, qb - s_acc * d, qb]
            vel += [sd_max * d, sd_max * d, np.zeros(dof)]
    return JointTrajectory(names, np.array(times), np.array(pos), np.array(vel))
