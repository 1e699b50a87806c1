"""The planner's part benchmarks report their keys, succeed where a solution exists and never
succeed falsely (IK, NBV, collision checks, joint paths)."""

from __future__ import annotations

import numpy as np

from locoharv.experiments.bench_planning_parts import (
    benchmark_collision,
    benchmark_ik,
    benchmark_nbv,
    benchmark_paths,
    exactly_reachable,
    timing_stats,
)
from locoharv.planning.nbv import build_nbv
from locoharv.robot import spot_constants as sc
from locoharv.robot.spot_ik import spot_arm_ik
from locoharv.sim.scene import load_scene
from locoharv.sim.world import build_world


def test_timing_stats_are_in_milliseconds_and_nan_without_calls() -> None:
    stats = timing_stats([0.001, 0.002, 0.003], 2)
    assert stats["median_ms"] == 2.0 and stats["success_rate"] == 2 / 3
    assert all(np.isnan(v) for v in timing_stats([], 0).values())


def test_benchmark_ik_reports_speed_success_and_no_false_success() -> None:
    result = benchmark_ik(n_targets=100, n_unreachable=20, seed=1)
    assert result["ik"]["success_rate"] == 1.0  # type: ignore[index]
    assert result["unreachable_false_success_rate"] == 0.0
    assert set(result["ik"]) == {"median_ms", "p95_ms", "success_rate"}  # type: ignore[arg-type]


def test_benchmark_nbv_reports_the_leads_keys() -> None:
    out = benchmark_nbv(n=20, seed=1)
    assert {"median_ms", "p95_ms", "success_rate", "out_of_reach"} <= set(out)
    assert out["n"] == 20 and out["success_rate"] == 1.0
    assert 0 < out["median_ms"] <= out["p95_ms"]  # type: ignore[operator]


def test_reachable_goal_is_solvable_by_the_closed_form() -> None:
    # The benchmark's notion of reachable is the closed form's.
    X_WB = np.eye(4)
    X_WB[2, 3] = sc.STANDING_HEIGHT_M
    problem = build_nbv([1.0, 0.0, 0.5], X_WB, np.array(sc.ARM_READY_Q))
    assert exactly_reachable(problem) and len(spot_arm_ik(problem.X_BH_goal)) > 0


def test_benchmark_collision_reports_microseconds_per_check() -> None:
    lab = build_world(load_scene("lab"), 0)
    result = benchmark_collision(lab.model, n=300, rng=np.random.default_rng(0))
    assert set(result) >= {"median_us", "p95_us", "valid_fraction"}
    assert 0 < result["median_us"] < 1000 and 0 < result["valid_fraction"] < 1


def test_benchmark_paths_reports_the_lead_keys() -> None:
    result = benchmark_paths(n=20, seed=0)
    assert {"median_ms", "p95_ms", "success_rate"} <= set(result)
    assert result["success_rate"] == 1.0
    assert 0.0 < result["rrtconnect_rate"] < 1.0
    assert 0.0 < result["median_ms"] <= result["p95_ms"]
