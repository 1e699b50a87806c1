"""NBV (Problem (1)): level hand, fruit at the ideal target, constraints, failures, visibility."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from locoharv.config import from_dict, to_dict
from locoharv.errors import NbvInfeasibleError
from locoharv.experiments.bench_planning_parts import exactly_reachable as reachable
from locoharv.planning import nbv_candidates
from locoharv.planning.nbv import NbvConfig, build_nbv, hand_goal, solve_nbv
from locoharv.planning.visibility import camera_pose_in_hand, line_of_sight_visibility
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc
from locoharv.robot.kinematics import spot_arm_chain
from locoharv.robot.model import robot_spec
from locoharv.robot.transforms import rot_x, rot_y, rot_z

CHAIN = spot_arm_chain("hand")
IDEAL = np.array(dac.IDEAL_FRUIT_IN_MOUNT_M)
Q_READY = np.array(sc.ARM_READY_Q)
SHOULDER = np.array(sc.ARM_JOINTS[0].offset)
# Farthest the hand origin gets from the shoulder: upper arm + forearm to the wrist centre + hand.
WRIST_REACH_M = sc.ARM_JOINTS[2].offset[0] + math.hypot(
    sc.ARM_JOINTS[3].offset[0], sc.ARM_JOINTS[3].offset[2]
)
HAND_REACH_M = WRIST_REACH_M + sc.HAND_FRAME_OFFSET_M[0]
UP = np.array([0.0, 0.0, 1.0])
HYP = settings(derandomize=True, database=None, deadline=None)


def standing(R_WB: np.ndarray | None = None) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = (0.0, 0.0, sc.STANDING_HEIGHT_M)
    if R_WB is not None:
        X[:3, :3] = R_WB
    return X


def tilt_from_up(R_WH: np.ndarray) -> float:
    """Angle between the hand's z axis and the world's up [rad]."""
    z = R_WH[:, 2]
    return math.atan2(np.linalg.norm(np.cross(z, UP)), float(z @ UP))


def fruit_in_mount(X_BH: np.ndarray, fruit_B: np.ndarray) -> np.ndarray:
    return X_BH[:3, :3].T @ (fruit_B - X_BH[:3, 3])


def box(center, half):
    c, h = np.asarray(center, float), np.asarray(half, float)
    return lambda p: np.all(np.abs(p - c) <= h, axis=1)


_tilt = st.floats(-math.radians(10), math.radians(10))
_fruits = st.tuples(st.floats(0.6, 1.2), st.floats(-0.35, 0.35), st.floats(0.1, 0.9)).map(np.array)


# --- the goal ---------------------------------------------------------------------------------


@HYP
@given(
    fruit=_fruits,
    roll=_tilt,
    pitch=_tilt,
    yaw_body=st.floats(-math.pi, math.pi),
    psi=st.floats(-0.6, 0.6),
    standoff=st.floats(-0.04, 0.08),
)
def test_hand_goal_is_level_and_holds_the_fruit_at_the_ideal_target(
    fruit, roll, pitch, yaw_body, psi, standoff
) -> None:
    R_WB = rot_z(yaw_body) @ rot_y(pitch) @ rot_x(roll)
    X = hand_goal(fruit, R_WB, psi, standoff_m=standoff)
    R = X[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    R_WH = R_WB @ R
    assert tilt_from_up(R_WH) < 1e-9  # hand z along gravity-up: roll and pitch are zero
    assert abs(R_WH[2, 0]) < 1e-12  # hand x horizontal
    np.testing.assert_allclose(
        fruit_in_mount(X, fruit), IDEAL + np.array([standoff, 0.0, 0.0]), atol=1e-12
    )
    # ψ = 0 points the hand's x along the horizontal direction shoulder -> fruit; ψ turns it.
    d_W = R_WB @ (fruit - SHOULDER)
    heading = math.atan2(d_W[1], d_W[0])
    x_heading = math.atan2(R_WH[1, 0], R_WH[0, 0])
    assert math.remainder(x_heading - heading - psi, 2 * math.pi) == pytest.approx(0, abs=1e-9)


def test_camera_pose_in_hand_is_the_twins_depth_camera() -> None:
    model = robot_spec().compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    R_WS = data.site("hand").xmat.reshape(3, 3)
    R_WC = data.cam("wrist_depth").xmat.reshape(3, 3)
    p_SC = R_WS.T @ (data.cam("wrist_depth").xpos - data.site("hand").xpos)
    # MuJoCo cameras look along −z with +y up; the optical frame looks along +z with +y down.
    R_SC_optical = R_WS.T @ R_WC @ np.diag([1.0, -1.0, -1.0])
    X = camera_pose_in_hand()
    np.testing.assert_allclose(X[:3, :3], R_SC_optical, atol=1e-9)
    np.testing.assert_allclose(X[:3, 3], p_SC, atol=1e-9)
    # At the ideal pose the fruit is ahead of the camera, near its optical axis.
    p_C = X[:3, :3].T @ (IDEAL - X[:3, 3])
    assert p_C[2] > 0.3 and math.degrees(math.atan2(abs(p_C[1]), p_C[2])) < 3.0


# --- the problem ------------------------------------------------------------------------------


def test_build_nbv_enumerates_level_goals_over_the_yaw_window_and_standoffs() -> None:
    cfg = NbvConfig(yaw_samples=5, yaw_window_rad=0.4, standoff_offsets_m=(0.0, -0.03, 0.05))
    R_WB = rot_x(math.radians(5))
    fruit = np.array([1.0, 0.2, 0.5])
    problem = build_nbv(fruit, standing(R_WB), Q_READY, cfg)
    n = len(problem.goal_poses)
    assert n == 5 * 3
    assert set(np.round(problem.goal_standoffs, 9)) == {0.0, -0.03, 0.05}
    assert np.all(np.abs(problem.goal_yaw_offsets) <= 0.4 + 1e-12)
    assert problem.goal_standoffs[0] == 0.0 and problem.goal_yaw_offsets[0] == 0.0
    for X, psi, s in zip(problem.goal_poses, problem.goal_yaw_offsets, problem.goal_standoffs):
        np.testing.assert_allclose(X, hand_goal(fruit, R_WB, psi, standoff_m=s), atol=1e-12)
        assert tilt_from_up(R_WB @ X[:3, :3]) < 1e-9
    np.testing.assert_allclose(problem.X_BH_goal, hand_goal(fruit, R_WB), atol=1e-12)
    np.testing.assert_allclose(problem.up_B, R_WB.T @ UP)
    np.testing.assert_allclose(problem.fruit_W, R_WB @ fruit + standing()[:3, 3])
    assert not problem.goal_poses.flags.writeable


def test_build_nbv_rejects_malformed_input() -> None:
    with pytest.raises(ValueError, match="fruit_B"):
        build_nbv([1.0, 0.0], standing(), Q_READY)
    with pytest.raises(ValueError, match="q_current"):
        build_nbv([1.0, 0.0, 0.5], standing(), Q_READY[:5])
    bad = standing()
    bad[:3, :3] *= 2.0
    with pytest.raises(ValueError, match="rotation"):
        build_nbv([1.0, 0.0, 0.5], bad, Q_READY)
    with pytest.raises(ValueError, match="standoff_offsets_m"):
        NbvConfig(standoff_offsets_m=(0.05,))
    with pytest.raises(ValueError, match="orientation_weight"):
        NbvConfig(orientation_weight=0.0)


def test_config_round_trips_through_plain_data() -> None:
    cfg = NbvConfig(yaw_window_rad=0.3, standoff_offsets_m=(0.0, 0.05), min_visibility=0.5)
    assert from_dict(NbvConfig, to_dict(cfg)) == cfg
    assert NbvConfig().orientation_weight > NbvConfig().position_weight  # the paper's priority


def test_fruit_axis_turns_the_preferred_yaw_towards_its_tilt() -> None:
    fruit = np.array([1.0, 0.0, 0.5])
    # Long axis tilted 30° from vertical, its horizontal part 20° left of the heading (+x here).
    a = math.radians(20)
    axis = np.array(
        [
            math.sin(math.radians(30)) * math.cos(a),
            math.sin(math.radians(30)) * math.sin(a),
            -math.cos(math.radians(30)),
        ]
    )
    problem = build_nbv(fruit, standing(), Q_READY, fruit_axis_B=axis)
    assert problem.yaw_preferred_rad == pytest.approx(a)
    sol = solve_nbv(problem)
    assert sol.yaw_offset_rad == pytest.approx(a)
    # A nearly vertical axis says nothing about the yaw.
    vertical = build_nbv(fruit, standing(), Q_READY, fruit_axis_B=[0.01, 0.0, -1.0])
    assert vertical.yaw_preferred_rad == 0.0


# --- solving ----------------------------------------------------------------------------------


def _assert_feasible(problem, sol) -> None:
    X = CHAIN.fk(sol.q)
    np.testing.assert_allclose(X, sol.X_BH, atol=1e-12)
    assert bool(CHAIN.within_limits(sol.q))
    assert np.linalg.norm(X[:3, 3] - problem.fruit_B) >= problem.config.d_min_m
    assert sol.hand_fruit_distance_m >= problem.config.d_min_m


@settings(HYP, max_examples=60)
@given(fruit=_fruits, roll=_tilt, pitch=_tilt, q_current=st.sampled_from([0, 1, 2]))
def test_reachable_fruit_gets_a_level_hand_with_the_fruit_at_the_ideal_target(
    fruit, roll, pitch, q_current
) -> None:
    R_WB = rot_y(pitch) @ rot_x(roll)
    q0 = (Q_READY, np.zeros(6), np.array(sc.ARM_STOW_Q))[q_current]
    problem = build_nbv(fruit, standing(R_WB), q0)
    assume(reachable(problem))
    sol = solve_nbv(problem)
    assert sol.success and sol.exact and not sol.refined
    _assert_feasible(problem, sol)
    R_WH = R_WB @ sol.X_BH[:3, :3]
    assert tilt_from_up(R_WH) < 1e-6  # [rad]
    p_M = fruit_in_mount(sol.X_BH, problem.fruit_B)
    assert np.linalg.norm(p_M - IDEAL) < 1e-3  # [m]
    assert abs(sol.yaw_offset_rad) <= problem.config.yaw_window_rad + 1e-12
    assert sol.cost < 1e-12 and sol.visibility == 1.0
    assert 1 <= sol.feasible <= sol.candidates


def test_tilted_body_still_gives_a_world_level_hand() -> None:
    R_WB = rot_x(math.radians(5.0))
    X_WB = standing(R_WB)
    fruit_W = np.array([1.1, 0.15, 1.0])
    fruit_B = R_WB.T @ (fruit_W - X_WB[:3, 3])
    sol = solve_nbv(build_nbv(fruit_B, X_WB, Q_READY))
    assert sol.exact
    R_WH = R_WB @ sol.X_BH[:3, :3]
    assert tilt_from_up(R_WH) < 1e-6
    # In the body frame the hand is rolled by the body's tilt, so that in the world it is level.
    assert tilt_from_up(sol.X_BH[:3, :3]) == pytest.approx(math.radians(5.0), abs=1e-9)
    p_W = X_WB[:3, :3] @ sol.X_BH[:3, 3] + X_WB[:3, 3]
    np.testing.assert_allclose(R_WH.T @ (fruit_W - p_W), IDEAL, atol=1e-9)


def test_is_valid_rejecting_the_best_candidate_gives_another_feasible_one() -> None:
    problem = build_nbv([1.0, 0.1, 0.5], standing(), Q_READY)
    first = solve_nbv(problem)
    calls = []

    def is_valid(q):
        calls.append(q.copy())
        return not np.allclose(q, first.q)

    second = solve_nbv(problem, is_valid=is_valid)
    assert second.success and second.exact
    assert not np.allclose(second.q, first.q)
    assert is_valid(second.q)
    assert second.rejected == 1 and second.collision_checks == 2
    assert second.score >= first.score
    _assert_feasible(problem, second)


def test_no_feasible_exact_goal_falls_back_to_a_feasible_approximation() -> None:
    problem = build_nbv([1.0, 0.1, 0.5], standing(), Q_READY)
    fruit = problem.fruit_B

    def is_valid(q):  # rejects every pose within 5 mm of the exact standoff (a thin obstacle)
        return abs(np.linalg.norm(CHAIN.fk(q)[:3, 3] - fruit) - 0.30) > 0.005

    sol = solve_nbv(problem, is_valid=is_valid)
    assert sol.success and not sol.exact
    assert is_valid(sol.q)
    assert 0.005 < sol.position_error_m <= 0.04 + 1e-9
    _assert_feasible(problem, sol)


def test_everything_in_collision_raises_with_no_feasible_pose() -> None:
    problem = build_nbv([1.0, 0.1, 0.5], standing(), Q_READY)
    with pytest.raises(NbvInfeasibleError, match="rejected by is_valid") as info:
        solve_nbv(problem, is_valid=lambda q: False)
    assert info.value.position_error_m == math.inf


def test_unreachable_fruit_raises_with_at_least_the_true_gap() -> None:
    fruit = np.array([3.0, 0.0, 0.5])
    problem = build_nbv(fruit, standing(), Q_READY)
    assert not reachable(problem)
    # No hand pose is closer to the goal than the goal's distance to the reachable ball,
    # whatever yaw in the window: the goals lie on a circle about the fruit.
    gap = min(
        np.linalg.norm(X[:3, 3] - SHOULDER) - HAND_REACH_M
        for X, s in zip(problem.goal_poses, problem.goal_standoffs)
        if s == 0.0
    )
    with pytest.raises(NbvInfeasibleError) as info:
        solve_nbv(problem)
    err = info.value
    assert err.position_error_m >= gap
    assert err.position_error_m <= gap + 0.02  # the refinement gets close to the best
    assert "out of reach" in str(err)
    assert err.q is not None and bool(CHAIN.within_limits(err.q))
    sol = solve_nbv(problem, raise_on_failure=False)
    assert not sol.success and sol.refined
    assert sol.position_error_m == pytest.approx(err.position_error_m)
    _assert_feasible(problem, sol)


def test_fruit_just_out_of_reach_is_refined_to_the_closest_level_pose() -> None:
    # A level hand straight ahead whose wrist centre would be 1.5 cm beyond the arm's reach.
    direction = np.array([math.cos(0.4), 0.0, math.sin(0.4)])  # shoulder -> wrist, 23° up
    wrist = SHOULDER + (WRIST_REACH_M + 0.015) * direction
    fruit = wrist + np.array([sc.HAND_FRAME_OFFSET_M[0] + IDEAL[0], 0.0, 0.0])
    problem = build_nbv(fruit, standing(), Q_READY)
    assert not reachable(problem)
    sol = solve_nbv(problem)
    assert sol.success and sol.refined and not sol.exact
    # Level, the hand can come no closer than 1.5 cm; a slight tilt may win a little.
    assert 0.010 < sol.position_error_m < 0.0155
    assert sol.orientation_error_rad < math.radians(1.0)
    _assert_feasible(problem, sol)


def test_d_min_beyond_the_ideal_standoff_is_respected() -> None:
    cfg = NbvConfig(d_min_m=0.33)  # the exact goal has the fruit 0.30 m from the hand
    problem = build_nbv([1.0, 0.1, 0.5], standing(), Q_READY, cfg)
    sol = solve_nbv(problem)
    assert sol.success and not sol.exact
    _assert_feasible(problem, sol)
    assert sol.position_error_m == pytest.approx(0.03, abs=2e-3)


def test_refinement_jacobian_matches_finite_differences() -> None:
    cfg = NbvConfig(d_min_m=0.5)  # large, so that the d_min row is active
    problem = build_nbv([1.0, 0.1, 0.5], standing(rot_x(0.05)), Q_READY, cfg, [0.3, 0.1, -1.0])
    residual, jacobian = nbv_candidates.weighted_residual(problem)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = np.append(rng.uniform(CHAIN.lower, CHAIN.upper), rng.uniform(-0.4, 0.4))
        J = jacobian(x)
        eps = 1e-6
        J_fd = np.column_stack(
            [(residual(x + eps * e) - residual(x - eps * e)) / (2 * eps) for e in np.eye(7)]
        )
        np.testing.assert_allclose(J, J_fd, atol=1e-5)


# --- visibility -------------------------------------------------------------------------------


def test_line_of_sight_visibility_counts_the_free_fraction() -> None:
    cam, fruit = np.zeros(3), np.array([0.5, 0.0, 0.0])
    free = lambda p: np.zeros(len(p), dtype=bool)  # noqa: E731
    assert line_of_sight_visibility(cam, fruit, free, 0.01) == 1.0
    # A 4 cm thick wall over the first 0.42 m checked (the last 8 cm are the fruit's).
    wall = box([0.2, 0, 0], [0.02, 0.5, 0.5])
    v = line_of_sight_visibility(cam, fruit, wall, 0.01)
    assert v == pytest.approx(1.0 - 0.04 / 0.42, abs=0.01)
    # The fruit's own voxels are not an occlusion.
    assert line_of_sight_visibility(cam, fruit, box(fruit, [0.05] * 3), 0.01) == 1.0
    assert line_of_sight_visibility(cam, fruit, lambda p: np.ones(len(p), bool), 0.01) == 0.0


def test_a_wall_in_front_of_the_camera_makes_the_solver_choose_a_clearer_yaw() -> None:
    X_WB = standing()
    fruit_B = np.array([1.0, 0.0, 0.5])
    plain = build_nbv(fruit_B, X_WB, Q_READY)
    # A small panel halfway along the nominal (ψ = 0) line of sight.
    X_WC = X_WB @ plain.X_BH_goal @ camera_pose_in_hand()
    cam, fruit_W = X_WC[:3, 3], plain.fruit_W
    wall = box(cam + 0.45 * (fruit_W - cam), [0.02, 0.04, 0.04])
    nominal = line_of_sight_visibility(cam, fruit_W, wall, 0.01, exclude_end_m=0.08)
    assert nominal < 1.0
    problem = build_nbv(fruit_B, X_WB, Q_READY, occupied=wall)
    sol = solve_nbv(problem)
    assert sol.exact and sol.visibility == 1.0
    assert sol.yaw_offset_rad != 0.0
    # Without an alternative yaw the occluded view is still returned, with its score.
    fixed = build_nbv(fruit_B, X_WB, Q_READY, NbvConfig(yaw_samples=1), occupied=wall)
    occluded = solve_nbv(fixed)
    assert occluded.exact and occluded.visibility == pytest.approx(nominal)
    # A hard minimum visibility rules the occluded views out: with the yaw fixed none is left.
    strict = NbvConfig(min_visibility=1.0)
    sol = solve_nbv(build_nbv(fruit_B, X_WB, Q_READY, strict), occupied=wall)
    assert sol.exact and sol.visibility == 1.0
    fixed_strict = dataclasses.replace(strict, yaw_samples=1)
    with pytest.raises(NbvInfeasibleError, match="minimum visibility"):
        solve_nbv(build_nbv(fruit_B, X_WB, Q_READY, fixed_strict), occupied=wall)


def test_fruit_outside_the_camera_view_has_zero_visibility() -> None:
    problem = build_nbv([1.0, 0.0, 0.5], standing(), Q_READY)
    X = problem.X_BH_goal.copy()
    X[:3, :3] = X[:3, :3] @ rot_z(math.radians(90))  # hand looking sideways
    assert nbv_candidates._visibility(problem, X, None) == 0.0
    assert nbv_candidates._visibility(problem, problem.X_BH_goal, None) == 1.0
