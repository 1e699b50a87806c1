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

The same targets then go to the IK peers (:mod:`locoharv.experiments.bench_peers`: Drake's
``InverseKinematics``, mink, TRAC-IK) and to ``solve_ik`` without the collision check, all from
a shared bent start and from seeded random starts, with restarts within one per-target budget.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from locoharv.errors import LocoHarvError
from locoharv.experiments.bench_peers import (
    IK_BUDGET_MS,
    PEERS,
    VAMP_STATUS,
    IkCase,
    compare_ik_peers,
    make_cases,
)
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


def _sample(
    checker: CollisionChecker, arm: str, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``sample_reachable_targets``, with the sampled configurations ``(n, dof)`` [rad] first."""
    chain = arm_chain(arm)
    configurations: list[np.ndarray] = []
    positions: list[np.ndarray] = []
    pitches: list[float] = []
    while len(positions) < n:
        q = rng.uniform(chain.lower, chain.upper)
        if not checker.is_valid({arm: q}):
            continue
        X = chain.fk(q)
        configurations.append(q)
        positions.append(X[:3, 3])
        pitches.append(approach_pitch(X[:3, :3]) if arm == "left_arm" else np.nan)
    Q = np.array(configurations).reshape(-1, chain.dof)
    return Q, np.array(positions).reshape(-1, 3), np.array(pitches)


def sample_reachable_targets(
    checker: CollisionChecker, arm: str, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` targets of ``arm`` from FK of random collision-free configurations.

    Returns:
        Positions in the mount frame ``(n, 3)`` [m] and approach pitches ``(n,)`` [rad] (NaN
        for the right arm, which controls position only).
    """
    _, positions, pitches = _sample(checker, arm, n, rng)
    return positions, pitches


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
    peers: Sequence[str] | None = None,
    ik_budget_ms: float = IK_BUDGET_MS,
) -> dict[str, Any]:
    """Run the planning benchmark; see the module docstring.

    Args:
        targets: reachable targets in all, split over the two small arms.
        seed: sampling seed (targets; ``seed + 1`` draws the random starts and the restarts).
        nbv_targets: fruit positions for the NBV benchmark.
        with_drake: also time Drake's InverseKinematics (a peer) when pydrake is installed.
        progress: ``progress(stage, fraction)`` for a progress bar.
        peers: IK peers to run, from ``bench_peers.PEERS`` (default all; ``with_drake=False``
            drops Drake); an empty sequence runs none.
        ik_budget_ms: per-target time budget of the peers [ms].

    Returns:
        ``ik``, ``ik_without_collision_check``, ``dual_arm_plan``, ``nbv`` (``median_ms``,
        ``p95_ms``, ``success_rate``), ``collision_check_us``,
        ``unreachable_false_success_rate``; with peers, ``peers`` (one entry per peer, see
        ``bench_peers.compare_ik_peers``), ``peer_problems`` (ours on the peers' problems,
        the budget, the start kinds and the bent starts) and ``vamp`` (why VAMP is not
        compared); with Drake run, also ``drake_ik`` (its bent-start numbers),
        ``speedup_vs_drake`` (its build + solve median over ours, bent start) and
        ``drake_success_not_better``.

    Raises:
        ValueError: an unknown peer.
    """
    chosen = [p for p in (PEERS if peers is None else peers) if with_drake or p != "drake"]
    unknown = sorted(set(chosen) - set(PEERS))
    if unknown:
        raise ValueError(f"unknown peer {unknown[0]!r}; available: {', '.join(PEERS)}")
    rng = np.random.default_rng(seed)
    report = progress or (lambda stage, fraction: None)
    checker = _checker()
    per_arm = {arm: targets // 2 + (targets % 2 if arm == "left_arm" else 0) for arm in SMALL_ARMS}
    drawn = {arm: _sample(checker, arm, per_arm[arm], rng) for arm in SMALL_ARMS}
    sampled = {arm: (positions, pitches) for arm, (_, positions, pitches) in drawn.items()}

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
    if chosen:
        result.update(_peer_comparison(drawn, chosen, ik_budget_ms, seed + 1, report))
    return result


def _peer_comparison(
    drawn: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    peers: Sequence[str],
    budget_ms: float,
    seed: int,
    progress: Callable[[str, float], None],
) -> dict[str, Any]:
    """The IK peers on the benchmark's targets (``bench_peers.compare_ik_peers``)."""
    rng = np.random.default_rng(seed)
    cases: dict[str, list[IkCase]] = {"bent": [], "random": []}
    for arm, (q, _, _) in drawn.items():
        for kind, case in make_cases(arm_chain(arm), q, arm == "left_arm", rng).items():
            cases[kind].append(case)
    report = compare_ik_peers(cases, peers, budget_ms, seed, progress)
    out: dict[str, Any] = {
        "peers": report["peers"],
        "peer_problems": {
            k: report[k] for k in ("ours", "budget_ms", "start_kinds", "bent_starts")
        },
        "vamp": VAMP_STATUS,
    }
    drake = next((p for p in report["peers"] if p["name"] == "drake" and p["available"]), None)
    if drake is not None:
        # Like with like: Drake's program has no collision constraint, so it is set against
        # Problem (2) without the checker, on the same targets and bent start, in this run.
        bent, ours = drake["bent"], report["ours"]["bent"]
        out["drake_ik"] = {
            "median_ms": bent["build_solve_median_ms"],
            "p95_ms": bent["build_solve_p95_ms"],
            "solve_only_median_ms": bent["solve_only_median_ms"],
            "solve_only_p95_ms": bent["solve_only_p95_ms"],
            "success_rate": bent["success_rate"],
            "solver": drake["solver"],
            "version": drake["version"],
        }
        out["speedup_vs_drake"] = bent["ratio_build_solve"]
        out["drake_success_not_better"] = bent["success_rate"] <= ours["success_rate"]
    return out
