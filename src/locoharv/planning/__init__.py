"""Planning: NBV (Problem (1)), dual-arm IK (Problem (2)), collision checks, joint paths."""

from locoharv.planning.collision import (
    AllowedCollisions,
    CollisionChecker,
    OccupancyQuery,
)
from locoharv.planning.dual_arm_ik import (
    IkProblem,
    IkSolution,
    PlanarGeometry,
    approach_pitch,
    build_ik,
    solve_ik,
    solve_ik_or_raise,
)
from locoharv.planning.nbv import (
    NbvConfig,
    NbvProblem,
    NbvSolution,
    build_nbv,
    hand_goal,
    solve_nbv,
)
from locoharv.planning.paths import (
    JointPath,
    PathConfig,
    arm_limits,
    plan_path,
    plan_trajectory,
)
from locoharv.planning.visibility import camera_pose_in_hand, line_of_sight_visibility

__all__ = [
    "AllowedCollisions",
    "CollisionChecker",
    "IkProblem",
    "IkSolution",
    "JointPath",
    "NbvConfig",
    "NbvProblem",
    "NbvSolution",
    "OccupancyQuery",
    "PathConfig",
    "PlanarGeometry",
    "approach_pitch",
    "arm_limits",
    "build_ik",
    "build_nbv",
    "camera_pose_in_hand",
    "hand_goal",
    "line_of_sight_visibility",
    "plan_path",
    "plan_trajectory",
    "solve_ik",
    "solve_ik_or_raise",
    "solve_nbv",
]
