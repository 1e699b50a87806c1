"""The IK peers of ``locoharv bench planning``: Drake, mink and TRAC-IK against ``solve_ik``.

Every solver gets the same problem set (an :class:`IkCase` per small arm): the same reachable
targets (FK of random collision-free configurations, so a solution exists), the same start q0
(shared by all solvers, both as Problem (2)'s reference and as the initial guess) and the same
per-target time budget, and every answer is judged alike by the analytic FK
(:func:`meets_target`): tool point within 1 mm, approach pitch within 1° (left arm) and q within
the joint limits. Two start sets are run:

- ``bent``: :data:`BENT_STARTS`, a fixed configuration with every pitch joint bent (the elbow
  1 rad), far from the singular extended pose that suits a closed form and is a gradient
  solver's worst case;
- ``random``: one configuration per target, uniform within the limits (seeded).

A peer that fails from q0 restarts from random configurations within the limits until it
succeeds or the budget is spent (Drake and mink here; TRAC-IK restarts on its own within its
timeout). Times are per target: ``build_solve`` is what a user calls per target (posing the
problem and solving it), ``solve_only`` the solver alone; the one-time model set-up of each
peer (Drake's plant, mink's MjModel, TRAC-IK's URDF parse) is reported apart as ``setup_ms``.

What each peer is given, in its own terms:

- ours: ``build_ik`` + ``solve_ik`` (Problem (2), closed form), tolerance 0.1 mm / 1 mrad;
- Drake: ``InverseKinematics`` with a ±0.1 mm position box and a ±1 mrad angle band
  (:mod:`locoharv.experiments.bench_drake`), SNOPT;
- mink: differential IK on an MjModel of the chain (:mod:`locoharv.experiments.bench_peers_mink`),
  iterated to 0.1 mm / 1 mrad;
- TRAC-IK: the chain of the twin's URDF (``locoharv twin export --format urdf``) from the mount
  to the tool frame (:mod:`locoharv.experiments.bench_peers_tracik`), eps 1e-4.

mink's and TRAC-IK's left-arm target is the full tool pose of the sampled configuration (they
take frames, not a pitch; on this arm position and pitch leave only the branch choice free) and
TRAC-IK's right-arm target is the full pose too (pytracik 0.0.3 exposes no tolerance bounds):
their problems are at least as constrained as Problem (2) and always have a solution.

VAMP (``vamp-planner``) is not compared: see :data:`VAMP_STATUS`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
from numpy.typing import NDArray

from locoharv.planning.dual_arm_ik import approach_pitch, build_ik, solve_ik
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.kinematics import FloatArray, SerialChain

__all__ = [
    "BENT_STARTS",
    "IK_BUDGET_MS",
    "PEERS",
    "PEER_COLUMNS",
    "PEER_LEGEND",
    "VAMP_STATUS",
    "IkCase",
    "IkRun",
    "compare_ik_peers",
    "higher_cost_rate",
    "ik_stats",
    "make_cases",
    "meets_target",
    "peer_notes",
    "peer_rows",
    "run_ours",
]

logger = logging.getLogger(__name__)

# Success as the issue counts it, for every solver: FK within 1 mm and 1° of the target.
SUCCESS_POSITION_M = 1e-3
SUCCESS_PITCH_RAD = math.radians(1.0)
# A returned q may sit this far outside a limit and still count as within it [rad]: SNOPT's
# bound feasibility is about 1e-6, and the twin's URDF limits read back through KDL carry
# float32 rounding (3.4 becomes 3.4000001).
LIMIT_SLACK_RAD = 1e-6
# Per-target time budget of every solver [ms]: 40 times the 0.5 ms goal of ``solve_ik``, so a
# peer that needs restarts gets room for several (one SNOPT solve takes about 1-5 ms here).
IK_BUDGET_MS = 20.0
# The shared bent start [rad], per arm: yaw as the extended pose (splayed outwards), the first
# pitch joint 0.5 rad down, the elbow 1 rad up, the wrist 0.5 rad down (left arm), so the tool
# is level and no two links are aligned (the position Jacobian's smallest singular value is
# about 0.05 m, against 0 at the extended pose; tests/experiments/test_bench_peers.py).
BENT_STARTS: dict[str, tuple[float, ...]] = {
    dac.LEFT_ARM.name: (dac.EXTENDED_SPLAY_RAD, 0.5, -1.0, 0.5),
    dac.RIGHT_ARM.name: (-dac.EXTENDED_SPLAY_RAD, 0.5, -1.0),
}
# Cost excess [rad²] that marks another branch of the solution set, not solver noise: Drake's
# ±0.1 mm box lets its cost fall a little *below* the exact optimum next to a singularity.
HIGHER_COST_RAD2 = 1e-2
START_KINDS = ("bent", "random")
PEERS = ("drake", "mink", "tracik")
# The arms on which each peer is given Problem (2) itself (position, and pitch for the left arm);
# on the others it gets the sampled configuration's full tool pose (module docstring).
SAME_PROBLEM_ARMS = {
    "drake": (dac.LEFT_ARM.name, dac.RIGHT_ARM.name),
    "mink": (dac.RIGHT_ARM.name,),
    "tracik": (),
}
# pip name of each peer, for its version.
_DISTRIBUTIONS = {"drake": "drake", "mink": "mink", "tracik": "pytracik"}
VAMP_STATUS = (
    "VAMP (vamp-planner 0.6.4) is not compared: it plans only for the robots compiled into it "
    "(sphere, UR5, Panda, Fetch, Baxter); a new robot needs C++ generated by cricket from a "
    "spherized URDF and a rebuild from source, and PyPI has only its sdist, whose CMake step "
    "downloads CPM.cmake from GitHub (no network here) and needs Eigen3."
)


@dataclass(frozen=True, eq=False)
class IkCase:
    """One arm's problem set, shared by every solver.

    Attributes:
        chain: the arm; targets are in its base frame (the mount frame M).
        positions: tool point targets [m], shape ``(n, 3)``.
        pitches: approach pitch targets [rad], shape ``(n,)``, or None (right arm).
        poses: X_MT of the sampled configurations, shape ``(n, 4, 4)``: the full-pose target of
            the peers that take frames.
        starts: q0 of each target [rad], shape ``(n, dof)``.
        start_kind: ``"bent"`` or ``"random"``.
    """

    chain: SerialChain
    positions: FloatArray
    pitches: FloatArray | None
    poses: FloatArray
    starts: FloatArray
    start_kind: str

    @property
    def n(self) -> int:
        """Number of targets."""
        return len(self.positions)

    def pitch(self, k: int) -> float | None:
        """Pitch target of target ``k`` [rad], None for a position-only arm."""
        return None if self.pitches is None else float(self.pitches[k])

    def head(self, n: int) -> IkCase:
        """The first ``n`` targets (for warm-ups)."""
        return IkCase(
            self.chain,
            self.positions[:n],
            None if self.pitches is None else self.pitches[:n],
            self.poses[:n],
            self.starts[:n],
            self.start_kind,
        )


@dataclass(frozen=True)
class IkRun:
    """Per-target results of one solver on one ``IkCase``.

    Attributes:
        build_solve_ms: posing + solving each target [ms], shape ``(n,)``.
        solve_only_ms: the solver alone [ms], shape ``(n,)``.
        q: returned configurations [rad], shape ``(n, dof)``, NaN rows where none came back.
        attempts: solver attempts per target (1 without a restart), shape ``(n,)``.
    """

    build_solve_ms: FloatArray
    solve_only_ms: FloatArray
    q: FloatArray
    attempts: NDArray[np.int64]


def meets_target(chain: SerialChain, q: FloatArray, p: FloatArray, pitch: float | None) -> bool:
    """Whether ``q`` meets the target by the analytic FK: within 1 mm, 1° and the limits.

    Args:
        chain: the arm.
        q: configuration [rad], shape ``(dof,)`` (NaN: no answer).
        p: target tool point [m], shape ``(3,)``.
        pitch: target approach pitch [rad] or None.
    """
    if not np.all(np.isfinite(q)):
        return False
    X = chain.fk(q)
    ok = float(np.linalg.norm(X[:3, 3] - p)) <= SUCCESS_POSITION_M
    if pitch is not None:
        ok = ok and abs(approach_pitch(X[:3, :3]) - pitch) <= SUCCESS_PITCH_RAD
    return bool(ok and chain.within_limits(q, tol=LIMIT_SLACK_RAD))


def make_cases(
    chain: SerialChain,
    q_sampled: FloatArray,
    with_pitch: bool,
    rng: np.random.Generator,
) -> dict[str, IkCase]:
    """The ``bent`` and ``random`` cases of one arm from sampled configurations.

    Args:
        chain: the arm.
        q_sampled: configurations whose FK are the targets [rad], shape ``(n, dof)``.
        with_pitch: also give the approach pitch (the left arm).
        rng: draws the random starts, uniform within the limits.
    """
    X = chain.fk(q_sampled).reshape(-1, 4, 4)  # (n, 4, 4)
    pitches = np.array([approach_pitch(R) for R in X[:, :3, :3]]) if with_pitch else None
    n = len(X)
    bent = np.tile(np.array(BENT_STARTS[chain.name], dtype=float), (n, 1))
    random = rng.uniform(chain.lower, chain.upper, size=(n, chain.dof))
    return {
        kind: IkCase(chain, X[:, :3, 3].copy(), pitches, X, starts, kind)
        for kind, starts in (("bent", bent), ("random", random))
    }


def run_ours(case: IkCase) -> IkRun:
    """``build_ik`` + ``solve_ik`` on every target of ``case`` (no collision check)."""
    n = case.n
    total = np.empty(n)
    solve = np.empty(n)
    Q = np.full((n, case.chain.dof), np.nan)
    for k in range(n):
        t0 = time.perf_counter()
        problem = build_ik(
            case.chain, case.positions[k], case.starts[k], target_pitch=case.pitch(k)
        )
        t1 = time.perf_counter()
        sol = solve_ik(problem)
        t2 = time.perf_counter()
        total[k], solve[k] = 1e3 * (t2 - t0), 1e3 * (t2 - t1)
        if sol.success:
            Q[k] = sol.q
    return IkRun(total, solve, Q, np.ones(n, dtype=np.int64))


def ik_stats(cases: Sequence[IkCase], runs: Sequence[IkRun]) -> dict[str, float]:
    """Success and timing of one solver over cases (pooled), JSON-ready.

    Returns:
        ``success_rate`` (by :func:`meets_target`), ``build_solve_median_ms``,
        ``build_solve_p95_ms``, ``solve_only_median_ms``, ``solve_only_p95_ms`` [ms],
        ``attempts_mean`` and ``n_targets``.
    """
    ok = [
        meets_target(c.chain, r.q[k], c.positions[k], c.pitch(k))
        for c, r in zip(cases, runs)
        for k in range(c.n)
    ]
    total = np.concatenate([r.build_solve_ms for r in runs])
    solve = np.concatenate([r.solve_only_ms for r in runs])
    attempts = np.concatenate([r.attempts for r in runs])
    if not len(total):
        return {"success_rate": math.nan, "n_targets": 0}
    return {
        "success_rate": float(np.mean(ok)),
        "build_solve_median_ms": float(np.median(total)),
        "build_solve_p95_ms": float(np.percentile(total, 95)),
        "solve_only_median_ms": float(np.median(solve)),
        "solve_only_p95_ms": float(np.percentile(solve, 95)),
        "attempts_mean": float(np.mean(attempts)),
        "n_targets": len(total),
    }


def higher_cost_rate(
    cases: Sequence[IkCase],
    ours: Sequence[IkRun],
    peer: Sequence[IkRun],
    arms: Sequence[str] | None = None,
) -> float:
    """Fraction of the targets both solved where the peer's |q − q0|² exceeds ours by more
    than ``HIGHER_COST_RAD2``: it returned another branch than the one closest to q0, which
    Problem (2) asks for.

    Args:
        cases: the problem sets.
        ours: ``run_ours`` on each.
        peer: the peer's run on each.
        arms: count only the cases of these arms (those on which the peer is given Problem
            (2) itself; a full-pose target may exclude the closest branch); None: all.

    Returns:
        The fraction, NaN if no counted target was solved by both.
    """
    worse = both = 0
    for c, a, b in zip(cases, ours, peer):
        if arms is not None and c.chain.name not in arms:
            continue
        for k in range(c.n):
            p, pitch = c.positions[k], c.pitch(k)
            if meets_target(c.chain, a.q[k], p, pitch) and meets_target(c.chain, b.q[k], p, pitch):
                both += 1
                cost_ours = float(np.sum((a.q[k] - c.starts[k]) ** 2))
                worse += float(np.sum((b.q[k] - c.starts[k]) ** 2)) > cost_ours + HIGHER_COST_RAD2
    return worse / both if both else math.nan


def _peer_version(peer: str) -> str:
    try:
        return version(_DISTRIBUTIONS[peer])
    except PackageNotFoundError:
        return ""


def _peer_runner(
    peer: str, chains: Sequence[SerialChain], budget_ms: float
) -> tuple[Callable[[IkCase, np.random.Generator], IkRun], float, str]:
    """Set up ``peer`` for ``chains``: its runner, its set-up time [ms] and its solver name.

    Raises:
        MissingExtraError: the peer's package (the ``bench`` extra) is not installed.
    """
    t0 = time.perf_counter()
    if peer == "drake":
        from locoharv.experiments import bench_drake

        drake = {c.name: bench_drake.build_drake_chain(c) for c in chains}
        setup_ms = 1e3 * (time.perf_counter() - t0)

        def run_drake(case: IkCase, rng: np.random.Generator) -> IkRun:
            return bench_drake.run_drake(drake[case.chain.name], case, budget_ms, rng)

        solver = bench_drake.default_solver(next(iter(drake.values())))
        return run_drake, setup_ms, f"{solver}, Drake's default for the program"
    if peer == "mink":
        from locoharv.experiments import bench_peers_mink

        mink = {c.name: bench_peers_mink.MinkArm(c) for c in chains}
        setup_ms = 1e3 * (time.perf_counter() - t0)

        def run_mink(case: IkCase, rng: np.random.Generator) -> IkRun:
            return mink[case.chain.name].run(case, budget_ms, rng)

        return run_mink, setup_ms, f"differential IK, QP by {bench_peers_mink.QP_SOLVER}"
    if peer == "tracik":
        from locoharv.experiments import bench_peers_tracik

        urdf = bench_peers_tracik.twin_urdf()
        tracik = {c.name: bench_peers_tracik.TracIkArm(c, urdf, budget_ms) for c in chains}
        setup_ms = 1e3 * (time.perf_counter() - t0)

        def run_tracik(case: IkCase, rng: np.random.Generator) -> IkRun:
            return tracik[case.chain.name].run(case)

        return run_tracik, setup_ms, "TRAC-IK Speed: KDL Newton and NLopt SQP side by side"
    raise ValueError(f"unknown peer {peer!r}; available: {', '.join(PEERS)}")


def _ahead(ours: dict[str, float], peer: dict[str, float]) -> dict[str, bool]:
    return {
        "success": ours["success_rate"] >= peer["success_rate"],
        "build_solve": ours["build_solve_median_ms"] < peer["build_solve_median_ms"],
        "solve_only": ours["solve_only_median_ms"] < peer["solve_only_median_ms"],
    }


def compare_ik_peers(
    cases: Mapping[str, Sequence[IkCase]],
    peers: Sequence[str] = PEERS,
    budget_ms: float = IK_BUDGET_MS,
    seed: int = 0,
    progress: Callable[[str, float], None] | None = None,
) -> dict[str, Any]:
    """Every peer and ``solve_ik`` on the same cases, in one run; see the module docstring.

    Args:
        cases: per start kind (``"bent"``, ``"random"``), one ``IkCase`` per arm.
        peers: which of :data:`PEERS` to run; one that is not installed is reported as
            unavailable with the reason.
        budget_ms: per-target time budget of every peer [ms].
        seed: seed of the restart configurations (each peer draws the same sequence).
        progress: ``progress(stage, fraction)``.

    Returns:
        ``ours`` (per start kind, :func:`ik_stats`), ``peers`` (one entry per peer: ``name``,
        ``version``, ``available``, ``reason`` if not, ``solver``, ``setup_ms``, per start kind
        its stats plus ``ratio_build_solve`` and ``ratio_solve_only`` (the peer's median over
        ours), ``higher_cost_rate`` (:func:`higher_cost_rate` on the arms of
        :data:`SAME_PROBLEM_ARMS`, NaN if none) and ``ours_ahead`` (success at
        least as high, medians lower), then ``ours_ahead`` over both kinds and
        ``where_not_ahead``, the ``<kind>_<criterion>`` where it is not), ``budget_ms``,
        ``start_kinds``, ``bent_starts`` and ``vamp`` (:data:`VAMP_STATUS`).
    """
    report = progress or (lambda stage, fraction: None)
    kinds = [k for k in START_KINDS if k in cases]
    chains = [c.chain for c in cases[kinds[0]]]
    for c in cases[kinds[0]][:1]:  # warm-up outside the timings: imports, caches
        run_ours(c.head(2))
    ours_runs = {kind: [run_ours(c) for c in cases[kind]] for kind in kinds}
    ours = {kind: ik_stats(cases[kind], ours_runs[kind]) for kind in kinds}
    entries: list[dict[str, Any]] = []
    for i, peer in enumerate(peers):
        report(f"IK peer {peer}", i / max(len(peers), 1))
        entry: dict[str, Any] = {"name": peer, "version": _peer_version(peer)}
        try:
            run, setup_ms, solver = _peer_runner(peer, chains, budget_ms)
        except ImportError as exc:  # MissingExtraError is one: the reason names the extra
            entry.update(available=False, reason=str(exc))
            logger.info("IK peer %s unavailable: %s", peer, exc)
            entries.append(entry)
            continue
        entry.update(available=True, solver=solver, setup_ms=setup_ms)
        for c in cases[kinds[0]]:
            run(c.head(2), np.random.default_rng(seed))  # warm-up
        ahead: dict[str, bool] = {}
        for kind in kinds:
            rng = np.random.default_rng(seed)
            runs = [run(c, rng) for c in cases[kind]]
            stats: dict[str, Any] = dict(ik_stats(cases[kind], runs))
            stats["higher_cost_rate"] = higher_cost_rate(
                cases[kind], ours_runs[kind], runs, SAME_PROBLEM_ARMS[peer]
            )
            stats["ratio_build_solve"] = (
                stats["build_solve_median_ms"] / ours[kind]["build_solve_median_ms"]
            )
            stats["ratio_solve_only"] = (
                stats["solve_only_median_ms"] / ours[kind]["solve_only_median_ms"]
            )
            stats["ours_ahead"] = _ahead(ours[kind], stats)
            ahead.update({f"{kind}_{k}": v for k, v in stats["ours_ahead"].items()})
            entry[kind] = stats
        entry["ours_ahead"] = all(ahead.values())
        entry["where_not_ahead"] = sorted(k for k, v in ahead.items() if not v)
        entries.append(entry)
    report("IK peers", 1.0)
    return {
        "ours": ours,
        "peers": entries,
        "budget_ms": budget_ms,
        "start_kinds": kinds,
        "bent_starts": {k: list(v) for k, v in BENT_STARTS.items()},
        "vamp": VAMP_STATUS,
    }


# --- the CLI's table ----------------------------------------------------------------------------

PEER_COLUMNS = (
    "solver",
    "start",
    "solved",
    "b+s\nmedian",
    "b+s\np95",
    "solve\nmedian",
    "solve\np95",
    "ratio\nb+s",
    "ratio\nsolve",
    "other\nbranch",
)
# What the short column heads stand for, printed under the table.
PEER_LEGEND = (
    "times in [ms] per target; b+s: build + solve (posing the target and solving it), solve: "
    "the solver alone; ratio: the peer's median over ours; other branch: targets both solved "
    "where the peer's |q - q0|^2 exceeds ours by more than {cost:g} rad^2 (not the "
    "configuration closest to q0), counted only where the peer gets Problem (2) itself (Drake: "
    "both arms, mink: the right arm; a full-pose target may exclude the closest branch)"
)


def _row(name: str, kind: str, s: dict[str, Any], ratios: bool) -> tuple[str, ...]:
    other = s.get("higher_cost_rate", math.nan)
    other_text = "" if not ratios else "n/a" if math.isnan(other) else f"{100 * other:.1f}%"
    return (
        name,
        kind,
        f"{100 * s['success_rate']:.1f}%",
        f"{s['build_solve_median_ms']:.3f}",
        f"{s['build_solve_p95_ms']:.3f}",
        f"{s['solve_only_median_ms']:.3f}",
        f"{s['solve_only_p95_ms']:.3f}",
        f"{s['ratio_build_solve']:.2f}x" if ratios else "1x",
        f"{s['ratio_solve_only']:.2f}x" if ratios else "1x",
        other_text,
    )


def peer_rows(result: dict[str, Any]) -> list[tuple[str, ...]]:
    """Rows of ``locoharv bench planning``'s peer table (:data:`PEER_COLUMNS`), from its result:
    ours, then each available peer, per start kind."""
    problems = result["peer_problems"]
    rows = [_row("ours", kind, problems["ours"][kind], False) for kind in problems["start_kinds"]]
    for peer in result["peers"]:
        if peer["available"]:
            rows += [_row(peer["name"], kind, peer[kind], True) for kind in problems["start_kinds"]]
    return rows


def peer_notes(result: dict[str, Any]) -> list[str]:
    """The lines under the peer table: the legend, each peer (version, solver, set-up time,
    ahead of it or where not), the unavailable peers and why VAMP is not compared."""
    lines = [PEER_LEGEND.format(cost=HIGHER_COST_RAD2)]
    for peer in result["peers"]:
        name = f"{peer['name']} {peer['version']}".strip()
        if not peer["available"]:
            lines.append(f"{name}: unavailable: {peer['reason']}")
            continue
        verdict = (
            "ours ahead on success and on both medians from both starts"
            if peer["ours_ahead"]
            else f"ours NOT ahead on {', '.join(peer['where_not_ahead'])}"
        )
        lines.append(f"{name} ({peer['solver']}; set-up {peer['setup_ms']:.0f} ms): {verdict}")
    lines.append(result["vamp"])
    return lines
