"""Next-best view for the Spot arm: Problem (1) of the paper, solved by closed-form IK and refined.

Given the target fruit centre f (and optionally its long axis) in the Spot body frame B, find the
arm joints q_S (the hand frame H is the dual-arm mount frame M) that solve

    minimise   A·|P_S(q) − P_S^G(ψ)|² + B·|Φ_S(q) ⊖ Φ_S^G(ψ)|²
    subject to |P_S(q) − f| ≥ d_min,   lower ≤ q ≤ upper,   is_valid(q)    (collision-free)

with |Φ ⊖ Φ^G| = |log(R_Gᵀ R)|, the angle of the rotation between the two orientations [rad].
The goal X_S^G(ψ) = ``hand_goal(f, R_WB, ψ)`` puts the fruit at ``IDEAL_FRUIT_IN_MOUNT_M`` in M
with the hand level: its z axis is the world's up direction expressed in B (u = R_WBᵀ e_z), so a
body tilted by rough terrain still gets a world-level hand, and its x axis is horizontal and
points at the fruit. Roll and pitch of the goal are fixed, as in the paper; its yaw is not
controlled (a hanging fruit looks the same from any side), so the goal is a family over a yaw
offset ψ ∈ [−w, w] about the vertical through the fruit, measured from the direction shoulder →
fruit. A cost of zero means the fruit sits exactly at the dual arm's ideal target, hand level.

Why B = 4 A (A = 1 [1/m²], B = 4 [1/rad²], i.e. √(B/A) = 2 m/rad): a position error of the hand is
absorbed by Problem (2) (the small arms solve their IK to wherever the fruit actually is, within a
few centimetres of the ideal pose), while an orientation error is not: the 3-DoF right arm has no
orientation freedom and the 4-DoF left arm controls pitch only, so a tilted hand tilts the cage's
roll axis off the peduncle and the detaching twist becomes a bend. With these weights the
optimiser gives up 2 cm of position to remove 10 mrad (0.57°) of tilt.

Solution (``solve_nbv``): for every yaw offset ψ_i on a grid over the window (and the preferred
yaw) and every standoff s_j along the approach ray (the fruit at ideal + s_j·x in M), the exact
goal pose is built and all closed-form IK branches within the joint limits are taken
(``spot_arm_ik``, about 0.1 ms each). Every candidate is scored by

    score = cost + W_v·(1 − v) + W_ψ·(ψ − ψ_pref)² + W_q·|q − q_current|²

where v ∈ [0, 1] is the camera's line-of-sight visibility of the fruit through the occupancy map
(``line_of_sight_visibility``, zero when the fruit leaves the colour camera's field of view), and
the last two terms are small tie-breakers: the preferred yaw (straight from the shoulder, or
aligned with the fruit's tilt) and the shortest arm motion. Candidates violating d_min or the
minimum visibility are dropped, and ``is_valid`` is called lazily in score order, so the first
candidate it accepts is the best. Only when no exact goal (s = 0, any ψ in the window) is feasible
(out of reach, beyond the limits, in collision) the best few feasible candidates, plus seeds
reaching towards the goal, are refined by SciPy's bounded trust-region least squares over (q, ψ)
on the weighted residual

    r = [√A·(p − p_G(ψ));  √B·log(R_G(ψ)ᵀ R);  √W_ψ·(ψ − ψ_pref);  √W_q·(q − q_current);
         √W_d·max(0, d_min + margin − |p − f|)]

with its exact Jacobian: ∂p/∂q = J_v, ∂e/∂q = J_l⁻¹(e) R_Gᵀ J_ω (J_l the left Jacobian of SO(3)),
∂p_G/∂ψ = −u × (f − p_G), ∂e/∂ψ = −J_l⁻¹(e) R_Gᵀ u. The best feasible result is returned when it
is within the acceptance tolerance of the goal; otherwise ``NbvInfeasibleError`` says how far the
best feasible pose is from it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from locoharv.errors import NbvInfeasibleError
from locoharv.planning.bench import timing_stats
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import sensor_constants as sens
from locoharv.robot import spot_constants as sc
from locoharv.robot.kinematics import spot_arm_chain
from locoharv.robot.spot_ik import spot_arm_ik

__all__ = [
    "NbvConfig",
    "NbvProblem",
    "NbvSolution",
    "Occupancy",
    "benchmark_nbv",
    "build_nbv",
    "camera_pose_in_hand",
    "hand_goal",
    "line_of_sight_visibility",
    "solve_nbv",
]

_log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
# Occupancy query: world points [m], shape (n, 3) -> occupied flags, shape (n,).
Occupancy = Callable[[FloatArray], NDArray[np.bool_]]
IsValid = Callable[[FloatArray], bool]

_CHAIN = spot_arm_chain("hand")
_SHOULDER_B = np.array(sc.ARM_JOINTS[0].offset)  # sh0/sh1 origin in B [m]
_HAND_OFFSET_M = sc.HAND_FRAME_OFFSET_M[0]  # wrist centre -> hand origin, along hand x [m]
# Farthest the wrist centre gets from the shoulder: sh1 -> el0 plus el0 -> wrist centre [m].
_WRIST_REACH_M = sc.ARM_JOINTS[2].offset[0] + math.hypot(
    sc.ARM_JOINTS[3].offset[0], sc.ARM_JOINTS[3].offset[2]
)
_IDEAL_M = np.array(dac.IDEAL_FRUIT_IN_MOUNT_M)
_UP_W = np.array([0.0, 0.0, 1.0])
# A fruit axis tilted less than this from vertical carries no usable yaw [rad].
_AXIS_MIN_TILT_RAD = math.radians(5.0)
# A closed-form candidate must reproduce its goal pose this well (a guard, it is ~1e-12) [m, rad].
_EXACT_TOL = 1e-6
# The refinement's d_min penalty acts from this far outside d_min, so the result clears it [m].
_DMIN_MARGIN_M = 1e-3
# Weight of the d_min penalty residual [1/m²]: 1 mm of violation costs like 3 cm of position.
_DMIN_WEIGHT = 1e3


@dataclass(frozen=True)
class NbvConfig:
    """Weights, constraints and sampling of the NBV problem (loadable with ``config.from_dict``).

    Attributes:
        position_weight: A, weight of the squared hand position error [1/m²].
        orientation_weight: B, weight of the squared hand orientation error [1/rad²]; 4·A, see
            the module docstring for why orientation weighs more.
        d_min_m: least distance between the hand origin and the fruit centre [m] (the paper's
            "minimum distance from the target set empirically"; the ideal pose has 0.30 m).
        yaw_window_rad: half-width w of the window the goal yaw may vary in about the direction
            shoulder → fruit [rad].
        yaw_samples: yaw offsets sampled evenly over [−w, w] (odd, so that 0 is one of them).
        standoff_offsets_m: shifts s of the goal along the approach ray (the fruit at
            ideal + s·x in M) [m]; only s = 0 is the exact goal, the others cost A·s² and are
            fall-backs and refinement seeds.
        visibility_weight: W_v, score of a fully occluded view [1]: 0.01 equals the cost of a
            10 cm position error, so a clear view is worth more than a 4 cm standoff (0.0016)
            only when the exact views are more than 16 % occluded.
        yaw_weight: W_ψ, preference for the preferred yaw [1/rad²]; a tie-breaker (the edge of a
            30° window costs 0.00027, 2.7 % of visibility).
        joint_weight: W_q, preference for short arm motions [1/rad²]; a tie-breaker.
        min_visibility: candidates whose visibility is below this are infeasible [1].
        visibility_step_m: sample spacing along the camera → fruit ray [m].
        visibility_exclude_m: length of the ray's end, at the fruit, not checked [m]: the fruit
            itself (up to 12 cm long, so 6 cm from its centre) plus a 2 cm voxel.
        max_position_error_m: largest position error from the goal counted as success [m].
        max_orientation_error_rad: largest orientation error counted as success [rad].
        refine_seeds: local refinements at most, when the exact goal is infeasible.
    """

    position_weight: float = 1.0
    orientation_weight: float = 4.0
    d_min_m: float = 0.25
    yaw_window_rad: float = math.pi / 6.0
    yaw_samples: int = 7
    standoff_offsets_m: tuple[float, ...] = (0.0, -0.04, 0.04)
    visibility_weight: float = 0.01
    yaw_weight: float = 1e-3
    joint_weight: float = 2e-5
    min_visibility: float = 0.0
    visibility_step_m: float = 0.01
    visibility_exclude_m: float = 0.08
    max_position_error_m: float = 0.05
    max_orientation_error_rad: float = math.radians(2.0)
    refine_seeds: int = 3

    def __post_init__(self) -> None:
        positive = ("position_weight", "orientation_weight", "visibility_step_m")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"nbv.{name}: expected > 0, got {getattr(self, name)}")
        for name in (
            "d_min_m",
            "yaw_window_rad",
            "visibility_weight",
            "yaw_weight",
            "joint_weight",
            "visibility_exclude_m",
            "max_position_error_m",
            "max_orientation_error_rad",
        ):
            if not getattr(self, name) >= 0:
                raise ValueError(f"nbv.{name}: expected >= 0, got {getattr(self, name)}")
        if self.yaw_window_rad >= math.pi:
            raise ValueError(f"nbv.yaw_window_rad: expected < pi, got {self.yaw_window_rad}")
        if self.yaw_samples < 1:
            raise ValueError(f"nbv.yaw_samples: expected >= 1, got {self.yaw_samples}")
        if not self.standoff_offsets_m or 0.0 not in self.standoff_offsets_m:
            raise ValueError(
                f"nbv.standoff_offsets_m: must contain 0 (the exact goal), "
                f"got {self.standoff_offsets_m}"
            )
        if not 0.0 <= self.min_visibility <= 1.0:
            raise ValueError(f"nbv.min_visibility: expected in [0, 1], got {self.min_visibility}")
        if self.refine_seeds < 0:
            raise ValueError(f"nbv.refine_seeds: expected >= 0, got {self.refine_seeds}")


@dataclass(frozen=True, eq=False)
class NbvProblem:
    """One instance of Problem (1): data only, so tests can assert on it.

    Attributes:
        X_BH_goal: the exact goal hand pose at the preferred yaw, in B, shape ``(4, 4)`` [m].
        fruit_B: fruit centre in B [m], shape ``(3,)``.
        X_WB: body pose in the world, shape ``(4, 4)`` [m].
        q_current: current arm joints [rad], shape ``(6,)``.
        config: the weights and sampling.
        up_B: the world's up direction in B (the goal's hand z axis), shape ``(3,)``.
        heading_B: horizontal unit vector shoulder → fruit in B (the goal's hand x at ψ = 0).
        yaw_preferred_rad: ψ_pref in [−w, w]: 0, or the yaw aligning the hand's x-z plane with
            the fruit's tilt when its axis is given [rad].
        fruit_axis_B: the fruit's long axis in B (unit), or None.
        goal_poses: every candidate goal, shape ``(n, 4, 4)``.
        goal_yaw_offsets: ψ of each candidate goal [rad], shape ``(n,)``.
        goal_standoffs: s of each candidate goal [m], shape ``(n,)``.
        occupied: occupancy query of the map in the world frame, or None (no map).
    """

    X_BH_goal: FloatArray
    fruit_B: FloatArray
    X_WB: FloatArray
    q_current: FloatArray
    config: NbvConfig
    up_B: FloatArray
    heading_B: FloatArray
    yaw_preferred_rad: float
    fruit_axis_B: FloatArray | None
    goal_poses: FloatArray
    goal_yaw_offsets: FloatArray
    goal_standoffs: FloatArray
    occupied: Occupancy | None = field(default=None)

    @property
    def fruit_W(self) -> FloatArray:
        """Fruit centre in the world [m], shape ``(3,)``."""
        return self.X_WB[:3, :3] @ self.fruit_B + self.X_WB[:3, 3]

    def goal_at(self, yaw_offset: float) -> FloatArray:
        """The exact goal (standoff 0) at yaw offset ψ [rad], shape ``(4, 4)``."""
        R = _goal_rotation(self.heading_B, self.up_B, yaw_offset)
        return _pose(R, self.fruit_B - R @ _IDEAL_M)


@dataclass(frozen=True, eq=False)
class NbvSolution:
    """The result of ``solve_nbv``.

    Attributes:
        success: the pose is feasible and within the acceptance tolerance of the goal.
        q: arm joints [rad], shape ``(6,)``.
        X_BH: hand pose FK(q) in B, shape ``(4, 4)`` [m].
        cost: A·|ΔP|² + B·|ΔΦ|² from the goal at the solution's yaw [1].
        position_error_m: |P_S − P_S^G(ψ)| [m].
        orientation_error_rad: angle of R_G(ψ)ᵀ R_S [rad].
        visibility: line-of-sight visibility of the fruit from the camera, in [0, 1].
        candidates: closed-form and refined configurations evaluated.
        feasible: of those, within the limits, clear of d_min and of the minimum visibility
            (``is_valid`` is called lazily, best first: see ``collision_checks``).
        solve_time_s: wall time of ``solve_nbv`` [s].
        yaw_offset_rad: ψ of the solution's goal [rad].
        standoff_m: the candidate's standoff [m] (NaN for a refined pose).
        exact: the goal is met to 1e-6 m and 1e-6 rad.
        refined: the pose came from the least-squares refinement.
        score: cost plus the visibility, yaw and motion terms [1].
        collision_checks: ``is_valid`` calls made.
        rejected: candidates ``is_valid`` rejected.
        hand_fruit_distance_m: |P_S − f| [m] (≥ d_min).
    """

    success: bool
    q: FloatArray
    X_BH: FloatArray
    cost: float
    position_error_m: float
    orientation_error_rad: float
    visibility: float
    candidates: int
    feasible: int
    solve_time_s: float
    yaw_offset_rad: float = 0.0
    standoff_m: float = 0.0
    exact: bool = False
    refined: bool = False
    score: float = math.inf
    collision_checks: int = 0
    rejected: int = 0
    hand_fruit_distance_m: float = math.nan


# --- geometry ---------------------------------------------------------------------------------


def _pose(R: FloatArray, p: FloatArray) -> FloatArray:
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def _unit(v: FloatArray, what: str) -> FloatArray:
    n = float(np.linalg.norm(v))
    if not n > 1e-12 or not math.isfinite(n):
        raise ValueError(f"{what} must be a finite non-zero vector, got {v}")
    return v / n


def _heading(fruit_B: FloatArray, up_B: FloatArray) -> FloatArray:
    """Horizontal (⟂ up) unit vector from the shoulder towards the fruit, in B."""
    d = fruit_B - _SHOULDER_B
    d_h = d - float(d @ up_B) * up_B
    if np.linalg.norm(d_h) < 1e-9:  # fruit right above or below the shoulder: face forward
        d_h = np.array([1.0, 0.0, 0.0]) - up_B[0] * up_B
    return _unit(d_h, "the horizontal direction to the fruit")


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """a × b of two 3-vectors (``np.cross`` costs tens of µs in its axis handling)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _goal_rotation(heading_B: FloatArray, up_B: FloatArray, yaw: float) -> FloatArray:
    """R_BH with z = up and x = heading turned by ``yaw`` about up (Rodrigues, heading ⟂ up)."""
    side = _cross(up_B, heading_B)
    c, s = math.cos(yaw), math.sin(yaw)
    x = c * heading_B + s * side
    y = c * side - s * heading_B  # = up × x
    return np.column_stack([x, y, up_B])


def _rotation(R: FloatArray, what: str) -> FloatArray:
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        raise ValueError(f"{what} must be a (3, 3) rotation matrix")
    if np.linalg.det(R) < 0:
        raise ValueError(f"{what} must be a proper rotation (det = +1)")
    return R


def hand_goal(
    fruit_B: ArrayLike, R_WB: ArrayLike, yaw_offset: float = 0.0, *, standoff_m: float = 0.0
) -> FloatArray:
    """The level hand pose that puts the fruit at the dual arm's ideal target.

    With u = R_WBᵀ e_z (world up in B) and h the unit projection of f − p_shoulder onto the
    plane ⟂ u, the goal rotation has columns

        x = cos ψ · h + sin ψ · (u × h),   y = u × x,   z = u,

    and its origin is p = f − R_BH (m + s e_x), m = ``IDEAL_FRUIT_IN_MOUNT_M``: the fruit lies on
    the hand's x axis, ``0.30 + s`` m ahead, whatever ψ.

    Args:
        fruit_B: fruit centre in the body frame [m], shape ``(3,)``.
        R_WB: body orientation in the world, shape ``(3, 3)`` (a tilted body is handled).
        yaw_offset: ψ, rotation of the approach about the vertical through the fruit, from the
            direction shoulder → fruit [rad].
        standoff_m: s, extra distance of the hand from the fruit along the approach ray [m].

    Returns:
        X_BH, the goal hand (= mount M) pose in B, shape ``(4, 4)`` [m].
    """
    f = np.asarray(fruit_B, dtype=float)
    if f.shape != (3,) or not np.all(np.isfinite(f)):
        raise ValueError(f"fruit_B must be 3 finite numbers [m], got {f}")
    up_B = _rotation(np.asarray(R_WB, dtype=float), "R_WB").T @ _UP_W
    R = _goal_rotation(_heading(f, up_B), up_B, float(yaw_offset))
    return _pose(R, f - R @ (_IDEAL_M + np.array([standoff_m, 0.0, 0.0])))


def camera_pose_in_hand() -> FloatArray:
    """Pose X_HC of the D435i's depth optical frame in the hand frame, shape ``(4, 4)`` [m].

    Optical convention (RealSense, OpenCV): z forward along the line of sight, x right, y down
    in the image. The camera looks along the hand's x axis pitched down by θ =
    ``D435I.pitch_down_deg``, so z_C = (cos θ, 0, −sin θ), x_C = (0, −1, 0) and
    y_C = z_C × x_C = (−sin θ, 0, −cos θ); its origin is ``D435I.depth_position_in_hand_m``
    (the same mounting as the twin's ``wrist_depth`` camera).
    """
    th = math.radians(sens.D435I.pitch_down_deg)
    z = np.array([math.cos(th), 0.0, -math.sin(th)])
    x = np.array([0.0, -1.0, 0.0])
    return _pose(
        np.column_stack([x, np.cross(z, x), z]), np.array(sens.D435I.depth_position_in_hand_m)
    )


_X_HC = camera_pose_in_hand()
# Half field of view of the colour imager, where the detector runs [rad].
_HALF_FOVY = math.radians(sens.D435I.color_fovy_deg) / 2.0
_HALF_FOVX = math.atan(sens.D435I.width / sens.D435I.height * math.tan(_HALF_FOVY))


def line_of_sight_visibility(
    camera_W: ArrayLike,
    target_W: ArrayLike,
    occupied: Occupancy,
    step_m: float = 0.01,
    *,
    exclude_end_m: float = 0.08,
) -> float:
    """Fraction of the camera → target ray that is free in the occupancy map.

    The ray is sampled at n = ⌈(L − e)/Δ⌉ points at the centres of equal steps over its first
    L − e metres (L = |target − camera|, e = ``exclude_end_m``, Δ = ``step_m``); the last e
    metres, where the fruit itself is, are not checked. Visibility = 1 − (occupied samples)/n,
    and 1 when nothing of the ray is left to check.

    Args:
        camera_W: camera optical centre in the world [m], shape ``(3,)``.
        target_W: fruit centre in the world [m], shape ``(3,)``.
        occupied: vectorised occupancy query, points ``(n, 3)`` [m] -> flags ``(n,)``.
        step_m: sample spacing [m].
        exclude_end_m: unchecked length at the target end [m].

    Returns:
        Visibility in [0, 1].
    """
    if not step_m > 0:
        raise ValueError(f"step_m must be > 0 [m], got {step_m}")
    c = np.asarray(camera_W, dtype=float)
    t = np.asarray(target_W, dtype=float)
    length = float(np.linalg.norm(t - c))
    usable = length - exclude_end_m
    if usable <= 0.0:
        return 1.0
    n = max(1, math.ceil(usable / step_m))
    s = (np.arange(n) + 0.5) * (usable / n)  # (n,) distances from the camera [m]
    points = c + s[:, None] * ((t - c) / length)  # (n, 3)
    hits = np.asarray(occupied(points), dtype=bool)
    if hits.shape != (n,):
        raise ValueError(f"occupied must return shape ({n},) for {n} points, got {hits.shape}")
    return 1.0 - float(np.count_nonzero(hits)) / n


def _visibility(problem: NbvProblem, X_BH: FloatArray, occupied: Occupancy | None) -> float:
    """Visibility of the fruit from the camera at hand pose X_BH: 0 outside the colour FOV."""
    X_WC = problem.X_WB @ X_BH @ _X_HC
    target = problem.fruit_W
    p_C = X_WC[:3, :3].T @ (target - X_WC[:3, 3])
    if p_C[2] < sens.D435I.min_depth_m or p_C[2] > sens.D435I.max_depth_m:
        return 0.0
    if abs(math.atan2(p_C[0], p_C[2])) > _HALF_FOVX or abs(math.atan2(p_C[1], p_C[2])) > _HALF_FOVY:
        return 0.0
    if occupied is None:
        return 1.0
    cfg = problem.config
    return line_of_sight_visibility(
        X_WC[:3, 3],
        target,
        occupied,
        cfg.visibility_step_m,
        exclude_end_m=cfg.visibility_exclude_m,
    )


# --- SO(3) helpers ----------------------------------------------------------------------------


def _vee(M: FloatArray) -> FloatArray:
    return np.stack(
        [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]],
        axis=-1,
    )


def _angle(R: FloatArray) -> FloatArray:
    """Rotation angles of R [rad], accurate near 0 and π: atan2(|vee(R − Rᵀ)|/2, (tr R − 1)/2)."""
    tr = np.trace(R, axis1=-2, axis2=-1)
    return np.arctan2(0.5 * np.linalg.norm(_vee(R), axis=-1), 0.5 * (tr - 1.0))


def _so3_log(R: FloatArray) -> FloatArray:
    """Rotation vector of one rotation matrix [rad], shape ``(3,)``."""
    th = float(_angle(R))
    w = 0.5 * _vee(R)
    if th < 1e-6:
        return w * (1.0 + th * th / 6.0)
    if th < math.pi - 1e-6:
        return w * (th / math.sin(th))
    # Near π: the axis from the symmetric part, R + I ≈ 2 a aᵀ.
    B = 0.5 * (R + np.eye(3))
    k = int(np.argmax(np.diag(B)))
    a = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
    if float(a @ w) < 0:
        a = -a
    return th * a


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _left_jacobian_inv(e: FloatArray) -> FloatArray:
    """J_l⁻¹(e) = I − ½[e]× + (1/θ² − (1 + cos θ)/(2θ sin θ)) [e]×² (→ 1/12 as θ → 0)."""
    th = float(np.linalg.norm(e))
    E = _skew(e)
    if th < 1e-4:
        coef = 1.0 / 12.0 + th * th / 720.0
    else:
        coef = 1.0 / (th * th) - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    return np.eye(3) - 0.5 * E + coef * (E @ E)


# --- build ------------------------------------------------------------------------------------


def _preferred_yaw(
    axis_B: FloatArray | None, heading_B: FloatArray, up_B: FloatArray, window: float
) -> float:
    """Yaw that puts the fruit's tilt in the hand's x-z plane (0 without a usable axis).

    The peduncle of a tilted fruit then stays in the mount's plane of symmetry, between the two
    small arms' mirrored shoulders. The axis is a line, so the turn is taken modulo π.
    """
    if axis_B is None:
        return 0.0
    a_h = axis_B - float(axis_B @ up_B) * up_B
    if np.linalg.norm(a_h) < math.sin(_AXIS_MIN_TILT_RAD):
        return 0.0
    phi = math.atan2(float(np.cross(heading_B, a_h) @ up_B), float(heading_B @ a_h))
    return float(np.clip(math.remainder(phi, math.pi), -window, window))


def build_nbv(
    fruit_B: ArrayLike,
    X_WB: ArrayLike,
    q_current: ArrayLike,
    config: NbvConfig | None = None,
    fruit_axis_B: ArrayLike | None = None,
    *,
    occupied: Occupancy | None = None,
) -> NbvProblem:
    """Build Problem (1): the goal family and every candidate goal pose.

    Args:
        fruit_B: fruit centre in the Spot body frame [m], shape ``(3,)``.
        X_WB: body pose in the world, shape ``(4, 4)`` [m]; its rotation sets the goal's up.
        q_current: current Spot arm joints [rad], shape ``(6,)``.
        config: weights and sampling; defaults to ``NbvConfig()``.
        fruit_axis_B: the fruit's long axis in B (any length), or None.
        occupied: occupancy query of the 3D map in the world frame, points ``(n, 3)`` [m] ->
            flags ``(n,)``; None when there is no map.

    Returns:
        The problem, ready for ``solve_nbv``.

    Raises:
        ValueError: on shapes, non-finite values or a non-rotation in X_WB.
    """
    cfg = NbvConfig() if config is None else config
    f = np.array(fruit_B, dtype=float)
    if f.shape != (3,) or not np.all(np.isfinite(f)):
        raise ValueError(f"fruit_B must be 3 finite numbers [m], got {f}")
    X = np.array(X_WB, dtype=float)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        raise ValueError(f"X_WB must be a finite (4, 4) pose, got shape {X.shape}")
    R_WB = _rotation(X[:3, :3], "X_WB's rotation")
    q = np.array(q_current, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q_current must be 6 finite joint values [rad], got {q}")
    axis = None
    if fruit_axis_B is not None:
        axis = _unit(np.array(fruit_axis_B, dtype=float), "fruit_axis_B")
    up_B = R_WB.T @ _UP_W
    heading = _heading(f, up_B)
    w = cfg.yaw_window_rad
    yaw_pref = _preferred_yaw(axis, heading, up_B, w)
    yaws = list(np.linspace(-w, w, cfg.yaw_samples)) if cfg.yaw_samples > 1 else [0.0]
    if not any(abs(y - yaw_pref) < 1e-12 for y in yaws):
        yaws.append(yaw_pref)
    yaws.sort(key=lambda y: abs(y - yaw_pref))  # preferred first: it wins ties
    poses, yaw_of, standoff_of = [], [], []
    for s in sorted(cfg.standoff_offsets_m, key=abs):
        for yaw in yaws:
            R = _goal_rotation(heading, up_B, float(yaw))
            poses.append(_pose(R, f - R @ (_IDEAL_M + np.array([s, 0.0, 0.0]))))
            yaw_of.append(float(yaw))
            standoff_of.append(float(s))
    R_pref = _goal_rotation(heading, up_B, yaw_pref)
    arrays = [
        _pose(R_pref, f - R_pref @ _IDEAL_M),
        f,
        X,
        q,
        up_B,
        heading,
        np.array(poses),
        np.array(yaw_of),
        np.array(standoff_of),
    ]
    if axis is not None:
        arrays.append(axis)
    for a in arrays:
        a.setflags(write=False)
    return NbvProblem(
        X_BH_goal=arrays[0],
        fruit_B=f,
        X_WB=X,
        q_current=q,
        config=cfg,
        up_B=up_B,
        heading_B=heading,
        yaw_preferred_rad=yaw_pref,
        fruit_axis_B=axis,
        goal_poses=arrays[6],
        goal_yaw_offsets=arrays[7],
        goal_standoffs=arrays[8],
        occupied=occupied,
    )


# --- solve ------------------------------------------------------------------------------------


@dataclass
class _Candidate:
    q: FloatArray
    X: FloatArray
    yaw: float
    standoff: float
    cost: float
    pos_err: float
    ori_err: float
    visibility: float
    score: float
    refined: bool


def _errors(problem: NbvProblem, X: FloatArray, yaws: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Position [m] and orientation [rad] errors of poses ``(k, 4, 4)`` from the goal at ψ_k."""
    goals = {float(y): problem.goal_at(float(y)) for y in np.unique(yaws)}
    G = np.array([goals[float(y)] for y in yaws])  # (k, 4, 4)
    pos = np.linalg.norm(X[:, :3, 3] - G[:, :3, 3], axis=-1)
    ori = _angle(np.swapaxes(G[:, :3, :3], -1, -2) @ X[:, :3, :3])
    return pos, ori


def _score(problem: NbvProblem, cost: float, vis: float, yaw: float, q: FloatArray) -> float:
    cfg = problem.config
    dq = q - problem.q_current
    return (
        cost
        + cfg.visibility_weight * (1.0 - vis)
        + cfg.yaw_weight * (yaw - problem.yaw_preferred_rad) ** 2
        + cfg.joint_weight * float(dq @ dq)
    )


def _closed_form_candidates(
    problem: NbvProblem, occupied: Occupancy | None
) -> tuple[list[_Candidate], int]:
    """Every closed-form IK branch of every candidate goal that meets d_min and min visibility.

    Returns:
        The candidates, and how many IK solutions there were in all.
    """
    cfg = problem.config
    Qs, yaws, standoffs, vis_of = [], [], [], []
    for X_goal, yaw, s in zip(problem.goal_poses, problem.goal_yaw_offsets, problem.goal_standoffs):
        if np.linalg.norm(X_goal[:3, 3] - problem.fruit_B) < cfg.d_min_m:
            continue
        Q = spot_arm_ik(X_goal, q_ref=problem.q_current)
        if not len(Q):
            continue
        v = _visibility(problem, X_goal, occupied)
        Qs.append(Q)
        yaws += [float(yaw)] * len(Q)
        standoffs += [float(s)] * len(Q)
        vis_of += [v] * len(Q)
    if not Qs:
        return [], 0
    Q_all = np.concatenate(Qs)  # (k, 6)
    X_all = _CHAIN.fk(Q_all)  # (k, 4, 4)
    yaw_arr = np.array(yaws)
    s_arr = np.array(standoffs)
    pos, ori = _errors(problem, X_all, yaw_arr)
    cfg = problem.config
    cost = cfg.position_weight * pos**2 + cfg.orientation_weight * ori**2
    out = []
    for i in range(len(Q_all)):
        # Guard: a closed-form branch must reproduce its own goal (|s| from the s = 0 goal).
        if abs(pos[i] - abs(s_arr[i])) > _EXACT_TOL or ori[i] > _EXACT_TOL:
            _log.warning("spot_arm_ik branch misses its goal by %.3g m, %.3g rad", pos[i], ori[i])
            continue
        if vis_of[i] < cfg.min_visibility:
            continue
        out.append(
            _Candidate(
                Q_all[i],
                X_all[i],
                yaw_arr[i],
                s_arr[i],
                float(cost[i]),
                float(pos[i]),
                float(ori[i]),
                vis_of[i],
                _score(problem, float(cost[i]), vis_of[i], yaw_arr[i], Q_all[i]),
                False,
            )
        )
    return out, len(Q_all)


def _reach_seeds(problem: NbvProblem) -> list[FloatArray]:
    """IK of the preferred goal pulled into reach along shoulder → wrist centre (same rotation)."""
    X = problem.X_BH_goal.copy()
    W = X[:3, 3] - _HAND_OFFSET_M * X[:3, 0]
    v = W - _SHOULDER_B
    r = float(np.linalg.norm(v))
    if r > 0.995 * _WRIST_REACH_M:
        X[:3, 3] = _SHOULDER_B + v * (0.995 * _WRIST_REACH_M / r) + _HAND_OFFSET_M * X[:3, 0]
    Q = spot_arm_ik(X, q_ref=problem.q_current)
    return [q for q in Q[:2]]


Residual = Callable[[FloatArray], FloatArray]


def _weighted_residual(problem: NbvProblem) -> tuple[Residual, Residual]:
    """The refinement's residual r(x) ``(14,)`` and Jacobian ∂r/∂x ``(14, 7)``, x = (q, ψ).

    Rows: √A·(p − p_G(ψ)) [3], √B·log(R_G(ψ)ᵀ R) [3], √W_ψ·(ψ − ψ_pref) [1],
    √W_q·(q − q_current) [6] and the d_min hinge [1] (module docstring).
    """
    cfg = problem.config
    wa, wb = math.sqrt(cfg.position_weight), math.sqrt(cfg.orientation_weight)
    wy, wq = math.sqrt(cfg.yaw_weight), math.sqrt(cfg.joint_weight)
    wd = math.sqrt(_DMIN_WEIGHT)
    f, u = problem.fruit_B, problem.up_B
    d_act = cfg.d_min_m + _DMIN_MARGIN_M
    cache: dict[bytes, tuple] = {}

    def parts(x: FloatArray) -> tuple:
        key = x.tobytes()
        if key in cache:  # least_squares asks for r and J at the same x
            return cache[key]
        q, yaw = x[:6], float(x[6])
        X, J = _CHAIN.fk_and_jacobian(q)
        G = problem.goal_at(yaw)
        R_G = G[:3, :3]
        e = _so3_log(R_G.T @ X[:3, :3])
        p = X[:3, 3]
        dp = p - G[:3, 3]
        rel = p - f
        dist = float(np.linalg.norm(rel))
        cache.clear()
        cache[key] = (q, yaw, J, G, R_G, e, dp, rel, dist)
        return cache[key]

    def residual(x: FloatArray) -> FloatArray:
        q, yaw, _, _, _, e, dp, _, dist = parts(x)
        return np.concatenate(
            [
                wa * dp,
                wb * e,
                [wy * (yaw - problem.yaw_preferred_rad)],
                wq * (q - problem.q_current),
                [wd * max(0.0, d_act - dist)],
            ]
        )

    def jacobian(x: FloatArray) -> FloatArray:
        _, _, J, G, R_G, e, _, rel, dist = parts(x)
        Jli = _left_jacobian_inv(e) @ R_G.T
        out = np.zeros((14, 7))
        out[0:3, :6] = wa * J[:3]
        out[0:3, 6] = wa * _cross(u, f - G[:3, 3])
        out[3:6, :6] = wb * (Jli @ J[3:])
        out[3:6, 6] = -wb * (Jli @ u)
        out[6, 6] = wy
        out[7:13, :6] = wq * np.eye(6)
        if dist < d_act and dist > 1e-12:
            out[13, :6] = -wd * (rel / dist) @ J[:3]
        return out

    return residual, jacobian


def _refine(problem: NbvProblem, q0: FloatArray, yaw0: float) -> tuple[FloatArray, float]:
    """Bounded trust-region least squares over (q, ψ) from (q0, ψ0): joint limits, yaw window."""
    residual, jacobian = _weighted_residual(problem)
    w = problem.config.yaw_window_rad
    lo = np.append(_CHAIN.lower, -w)
    hi = np.append(_CHAIN.upper, w)
    x0 = np.clip(np.append(q0, yaw0), lo, hi)
    res = least_squares(
        residual,
        x0,
        jac=jacobian,
        bounds=(lo, hi),
        method="trf",
        xtol=1e-10,
        ftol=1e-12,
        gtol=1e-10,
        max_nfev=100,
    )
    x = np.clip(res.x, lo, hi)
    return x[:6], float(x[6])


def _refined_candidates(
    problem: NbvProblem, seeds: list[tuple[FloatArray, float]], occupied: Occupancy | None
) -> list[_Candidate]:
    cfg = problem.config
    out = []
    for q0, yaw0 in seeds:
        q, yaw = _refine(problem, q0, yaw0)
        X = _CHAIN.fk(q)
        pos, ori = (float(v[0]) for v in _errors(problem, X[None], np.array([yaw])))
        cost = cfg.position_weight * pos**2 + cfg.orientation_weight * ori**2
        v = _visibility(problem, X, occupied)
        if np.linalg.norm(X[:3, 3] - problem.fruit_B) < cfg.d_min_m or v < cfg.min_visibility:
            continue
        out.append(
            _Candidate(
                q, X, yaw, math.nan, cost, pos, ori, v, _score(problem, cost, v, yaw, q), True
            )
        )
    return out


def solve_nbv(
    problem: NbvProblem,
    is_valid: IsValid | None = None,
    occupied: Occupancy | None = None,
    *,
    raise_on_failure: bool = True,
) -> NbvSolution:
    """Solve Problem (1): the best feasible Spot arm configuration for the view.

    Args:
        problem: from ``build_nbv``.
        is_valid: collision check ``is_valid(q_spot) -> bool`` (self-collision and the occupancy
            map); called lazily, best candidate first. None accepts every configuration.
        occupied: occupancy query for the visibility score; overrides ``problem.occupied``.
        raise_on_failure: raise ``NbvInfeasibleError`` (default) or return the best feasible
            pose with ``success=False`` when it is beyond the acceptance tolerance.

    Returns:
        The solution; with ``raise_on_failure`` its ``success`` is always True.

    Raises:
        NbvInfeasibleError: no feasible pose lies within ``max_position_error_m`` and
            ``max_orientation_error_rad`` of the goal; it carries the best feasible pose's errors
            (infinite when no configuration was feasible at all).
    """
    t0 = time.perf_counter()
    cfg = problem.config
    occ = occupied if occupied is not None else problem.occupied
    cands, n_ik = _closed_form_candidates(problem, occ)
    n_total = n_ik
    checks = rejected = 0
    valid_cache: dict[bytes, bool] = {}

    def check(c: _Candidate) -> bool:
        nonlocal checks, rejected
        if is_valid is None:
            return True
        key = c.q.tobytes()
        if key not in valid_cache:
            checks += 1
            valid_cache[key] = bool(is_valid(c.q))
            rejected += not valid_cache[key]
        return valid_cache[key]

    cands.sort(key=lambda c: c.score)
    best = next((c for c in cands if check(c)), None)
    n_feasible = len(cands)
    if best is None or best.standoff != 0.0:
        # No exact goal is feasible: refine from the best feasible candidates and reach seeds.
        seeds: list[tuple[FloatArray, float]] = []
        if best is not None:
            seeds.append((best.q, best.yaw))
            seeds += [(c.q, c.yaw) for c in cands if c is not best][: cfg.refine_seeds - 1]
        seeds += [(q, problem.yaw_preferred_rad) for q in _reach_seeds(problem)]
        seeds.append((problem.q_current, problem.yaw_preferred_rad))
        refined = _refined_candidates(problem, seeds[: max(cfg.refine_seeds, 1)], occ)
        n_total += len(refined)
        n_feasible += len(refined)
        for c in sorted(refined, key=lambda c: c.score):
            if best is not None and c.score >= best.score:
                break
            if check(c):
                best = c
                break
    elapsed = time.perf_counter() - t0
    if best is None:
        reason = (
            f"all {rejected} candidate configurations rejected by is_valid"
            if rejected
            else "no configuration within the joint limits, d_min and the minimum visibility"
        )
        _log.info("NBV infeasible: %s", reason)
        if raise_on_failure:
            raise NbvInfeasibleError(math.inf, math.inf, reason)
        nan6 = np.full(6, np.nan)
        return NbvSolution(
            False,
            nan6,
            np.full((4, 4), np.nan),
            math.inf,
            math.inf,
            math.inf,
            0.0,
            n_total,
            n_feasible,
            elapsed,
            collision_checks=checks,
            rejected=rejected,
        )
    success = (
        best.pos_err <= cfg.max_position_error_m and best.ori_err <= cfg.max_orientation_error_rad
    )
    sol = NbvSolution(
        success=success,
        q=best.q,
        X_BH=best.X,
        cost=best.cost,
        position_error_m=best.pos_err,
        orientation_error_rad=best.ori_err,
        visibility=best.visibility,
        candidates=n_total,
        feasible=n_feasible,
        solve_time_s=elapsed,
        yaw_offset_rad=best.yaw,
        standoff_m=best.standoff,
        exact=best.pos_err <= _EXACT_TOL and best.ori_err <= _EXACT_TOL,
        refined=best.refined,
        score=best.score,
        collision_checks=checks,
        rejected=rejected,
        hand_fruit_distance_m=float(np.linalg.norm(best.X[:3, 3] - problem.fruit_B)),
    )
    if not success:
        reason = "the goal is out of reach" if not n_ik else "the exact goals are infeasible"
        _log.info(
            "NBV: best feasible pose is %.1f mm, %.2f deg from the goal (%s)",
            best.pos_err * 1e3,
            math.degrees(best.ori_err),
            reason,
        )
        if raise_on_failure:
            raise NbvInfeasibleError(best.pos_err, best.ori_err, reason, q=best.q)
    return sol


# --- benchmark --------------------------------------------------------------------------------


def _exactly_reachable(problem: NbvProblem) -> bool:
    """Whether some exact goal (standoff 0, any sampled yaw) has a closed-form solution."""
    return any(
        len(spot_arm_ik(X)) > 0
        for X, s in zip(problem.goal_poses, problem.goal_standoffs)
        if s == 0.0
    )


def benchmark_nbv(n: int = 200, seed: int = 0) -> dict[str, object]:
    """Time ``build_nbv`` + ``solve_nbv`` over random reachable fruit in front of the robot.

    The body stands level at ``STANDING_HEIGHT_M`` at the world origin, the arm in its ready
    pose; fruit are drawn uniformly 0.8–1.6 m ahead of the body origin, ±0.3 m to the side and
    0.7–1.6 m above the ground, and kept when some candidate goal has a closed-form solution
    (reachable), until ``n`` are kept. The rejected ones (the box's far, high corners) are timed
    too, as the refinement path (``out_of_reach``). A ground-plane occupancy (z < 0) exercises
    the visibility rays; no collision check is passed.

    Args:
        n: reachable targets to time.
        seed: seed of the ``numpy`` generator drawing the fruit.

    Returns:
        ``{"median_ms", "p95_ms", "success_rate", "n", "box_reachable_fraction",
        "out_of_reach": {"median_ms", "p95_ms", "success_rate"}}``; times in [ms], success of
        an out-of-reach fruit meaning a feasible pose within the acceptance tolerance.
    """
    rng = np.random.default_rng(seed)
    X_WB = np.eye(4)
    X_WB[2, 3] = sc.STANDING_HEIGHT_M
    q0 = np.array(sc.ARM_READY_Q)

    def ground(points: FloatArray) -> NDArray[np.bool_]:
        return points[:, 2] < 0.0

    times: list[float] = []
    far_times: list[float] = []
    ok = far_ok = 0
    drawn = 0
    while len(times) < n and drawn < 20 * n:
        drawn += 1
        fruit_W = np.array([rng.uniform(0.8, 1.6), rng.uniform(-0.3, 0.3), rng.uniform(0.7, 1.6)])
        fruit_B = fruit_W - X_WB[:3, 3]
        t0 = time.perf_counter()
        problem = build_nbv(fruit_B, X_WB, q0, occupied=ground)
        sol = solve_nbv(problem, raise_on_failure=False)
        dt = time.perf_counter() - t0
        if _exactly_reachable(problem):
            times.append(dt)
            ok += sol.success and sol.exact
        elif len(far_times) < n:
            far_times.append(dt)
            far_ok += sol.success
    out: dict[str, object] = dict(timing_stats(times, ok))
    out["n"] = len(times)
    out["box_reachable_fraction"] = len(times) / max(drawn, 1)
    out["out_of_reach"] = timing_stats(far_times, far_ok)
    return out
