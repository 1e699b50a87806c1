"""Planning: dual-arm IK (Problem (2)), Spot arm IK, joint trajectories, benchmarks."""

from locoharv.planning.bench import benchmark_ik
from locoharv.planning.collision import (
    AllowedCollisions,
    CollisionChecker,
    OccupancyQuery,
    benchmark_collision,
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
    benchmark_nbv,
    build_nbv,
    camera_pose_in_hand,
    hand_goal,
    line_of_sight_visibility,
    solve_nbv,
)
from locoharv.planning.paths import (
    JointPath,
    PathConfig,
    arm_limits,
    benchmark_paths,
    plan_path,
    plan_trajectory,
)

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
    "benchmark_collision",
    "benchmark_ik",
    "benchmark_nbv",
    "benchmark_paths",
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
