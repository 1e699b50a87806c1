"""``locoharv bench planning``: speed and correctness of the tri-manual planner.

Targets are sampled reachable: FK of random collision-free configurations of each small arm
(the Spot arm at its ready pose, the other small arm folded), so a solution exists; another
200 are sampled unreachable (``bench_planning_parts.benchmark_ik``, which also holds the NBV and
collision-check benchmarks run here). Each reachable target is solved by

- ``ik``: Problem (2) alone, with the collision checker rejecting candidates;
- ``dual_arm_plan``: IK + a collision-checked path from the extended pose + time
  parameterisation, i.e. one arm motion of the harvest sequence.

A solution counts only if FK of the returned joints meets the target within 1 mm (and 1° of
approach pitch for the left arm) and lies within the limits.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from locoharv.errors import LocoHarvError
from locoharv.experiments.bench_planning_parts import (
    benchmark_collision,
    benchmark_ik,
    benchmark_nbv,
    timing_stats,
)
from locoharv.planning.collision import CollisionChecker
from locoharv.planning.dual_arm_ik import approach_pitch, build_ik, solve_ik
from locoharv.planning.paths import PathConfig, arm_limits, plan_trajectory
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc
from locoharv.robot.arms import arm_chain
from locoharv.robot.model import robot_spec
from locoharv.sim.scene import load_scene
from locoharv.sim.world import build_world

__all__ = ["benchmark_planning", "sample_reachable_targets"]

logger = logging.getLogger(__name__)

POSITION_TOLERANCE_M = 1e-3
PITCH_TOLERANCE_RAD = np.radians(1.0)
SMALL_ARMS = ("left_arm", "right_arm")


def _checker() -> CollisionChecker:
    model = robot_spec().compile()
    checker = CollisionChecker(model)
    checker.set_arm("spot_arm", np.array(sc.ARM_READY_Q))
    checker.set_arm("left_arm", np.array(dac.LEFT_ARM.folded))
    checker.set_arm("right_arm", np.array(dac.RIGHT_ARM.folded))
    return checker


def sample_reachable_targets(
    checker: CollisionChecker, arm: str, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` targets of ``arm`` from FK of random collision-free configurations.

    Returns:
        Positions in the mount frame ``(n, 3)`` [m] and approach pitches ``(n,)`` [rad] (NaN
        for the right arm, which controls position only).
    """
    chain = arm_chain(arm)
    positions: list[np.ndarray] = []
    pitches: list[float] = []
    while len(positions) < n:
        q = rng.uniform(chain.lower, chain.upper)
        if not checker.is_valid({arm: q}):
            continue
        X = chain.fk(q)
        positions.append(X[:3, 3])
        pitches.append(approach_pitch(X[:3, :3]) if arm == "left_arm" else np.nan)
    return np.array(positions), np.array(pitches)


def _meets(arm: str, q: np.ndarray, target: np.ndarray, pitch: float) -> bool:
    chain = arm_chain(arm)
    X = chain.fk(q)
    ok = float(np.linalg.norm(X[:3, 3] - target)) <= POSITION_TOLERANCE_M
    if arm == "left_arm":
        ok = ok and abs(approach_pitch(X[:3, :3]) - pitch) <= PITCH_TOLERANCE_RAD
    return bool(ok and chain.within_limits(q, tol=1e-9))


def benchmark_planning(
    targets: int = 1000,
    seed: int = 0,
    nbv_targets: int = 200,
    with_drake: bool = True,
    progress: Callable[[str, float], None] | None = None,
) -> dict[str, Any]:
    """Run the planning benchmark; see the module docstring.

    Args:
        targets: reachable targets in all, split over the two small arms.
        seed: sampling seed.
        nbv_targets: fruit positions for the NBV benchmark.
        with_drake: also time Drake's InverseKinematics when pydrake is installed.
        progress: ``progress(stage, fraction)`` for a progress bar.
    """
    rng = np.random.default_rng(seed)
    report = progress or (lambda stage, fraction: None)
    checker = _checker()
    per_arm = {arm: targets // 2 + (targets % 2 if arm == "left_arm" else 0) for arm in SMALL_ARMS}
    sampled = {arm: sample_reachable_targets(checker, arm, per_arm[arm], rng) for arm in SMALL_ARMS}

    ik_times: list[float] = []
    ik_ok = 0
    bare_times: list[float] = []
    bare_ok = 0
    plan_times: list[float] = []
    plan_ok = 0
    done = 0
    for arm in SMALL_ARMS:
        chain = arm_chain(arm)
        q0 = np.array((dac.LEFT_ARM if arm == "left_arm" else dac.RIGHT_ARM).extended)
        is_valid = checker.arm_validity(arm)
        edge = checker.motion_validity(arm)
        vel, acc = arm_limits(arm)
        positions, pitches = sampled[arm]
        for p, pitch in zip(positions, pitches):
            target_pitch = None if np.isnan(pitch) else float(pitch)
            t0 = time.perf_counter()
            sol = solve_ik(build_ik(chain, p, q0, target_pitch=target_pitch), is_valid=is_valid)
            ik_times.append(time.perf_counter() - t0)
            ok = sol.success and _meets(arm, sol.q, p, pitch)
            # The same problem as Drake's: Problem (2) without the collision check.
            t0 = time.perf_counter()
            bare = solve_ik(build_ik(chain, p, q0, target_pitch=target_pitch))
            bare_times.append(time.perf_counter() - t0)
            bare_ok += bare.success and _meets(arm, bare.q, p, pitch)
            ik_ok += ok
            t0 = time.perf_counter()
            planned = False
            if sol.success:
                try:
                    traj = plan_trajectory(
                        arm,
                        q0,
                        sol.q,
                        is_valid,
                        chain.lower,
                        chain.upper,
                        vel,
                        acc,
                        PathConfig(),
                        check_motion=edge,
                    )
                    planned = _meets(arm, traj.positions[-1], p, pitch)
                except LocoHarvError as exc:  # a failed plan is a data point, not a crash
                    logger.debug("%s: no plan: %s", arm, exc)
            plan_times.append(time.perf_counter() - t0 + ik_times[-1])
            plan_ok += planned
            done += 1
            report("ik + paths", done / targets)

    unreachable = benchmark_ik(n_targets=10, n_unreachable=200, seed=seed)
    report("nbv", 0.0)
    nbv = benchmark_nbv(n=nbv_targets, seed=seed)
    report("collision", 0.0)
    lab = build_world(load_scene("lab"), seed)
    collision = benchmark_collision(lab.model, n=2000, rng=np.random.default_rng(seed))
    result: dict[str, Any] = {
        "targets": targets,
        "seed": seed,
        "ik": timing_stats(ik_times, ik_ok),
        "ik_without_collision_check": timing_stats(bare_times, bare_ok),
        "dual_arm_plan": timing_stats(plan_times, plan_ok),
        "nbv": {k: nbv[k] for k in ("median_ms", "p95_ms", "success_rate")},
        "collision_check_us": collision["median_us"],
        "unreachable_false_success_rate": unreachable["unreachable_false_success_rate"],
    }
    if with_drake:
        result.update(_drake_comparison(sampled, result["ik_without_collision_check"]))
    return result


def _drake_comparison(
    sampled: dict[str, tuple[np.ndarray, np.ndarray]], ours: dict[str, float]
) -> dict[str, Any]:
    """Drake's InverseKinematics (default solver) on the same chains, targets and q⁰."""
    try:
        import pydrake  # noqa: F401
    except ImportError:
        logger.info("pydrake not installed (the `bench` extra): no Drake comparison")
        return {}
    from locoharv.experiments.bench_drake import drake_ik_benchmark

    times: list[np.ndarray] = []
    successes = 0.0
    n = 0
    solver = ""
    for arm, (positions, pitches) in sampled.items():
        q0 = np.array((dac.LEFT_ARM if arm == "left_arm" else dac.RIGHT_ARM).extended)
        pitch = pitches if arm == "left_arm" else None
        r = drake_ik_benchmark(
            arm_chain(arm), positions, q0, target_pitch=pitch, return_solutions=True
        )
        times.append(r["times_ms"])
        successes += r["success_rate"] * len(positions)
        n += len(positions)
        solver = r["solver"]
    drake_ms = float(np.median(np.concatenate(times)))
    drake_success = successes / max(n, 1)
    # The ratio compares like with like: Drake's program has no collision constraint, so it is
    # set against Problem (2) solved without the checker, on the same targets, in this run.
    return {
        "drake_ik": {"median_ms": drake_ms, "success_rate": drake_success, "solver": solver},
        "speedup_vs_drake": drake_ms / ours["median_ms"],
        "drake_success_not_better": drake_success <= ours["success_rate"],
    }
