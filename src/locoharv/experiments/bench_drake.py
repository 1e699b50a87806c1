"""Drake's ``InverseKinematics`` on the small arms: the baseline ``locoharv bench planning`` beats.

The analytic ``SerialChain`` is rebuilt in Drake joint by joint (a ``MultibodyPlant`` with one
body per link, ``RevoluteJoint`` about the chain's axes at its offsets, the chain's limits, the
base welded to the world), and each target is posed as Problem (2) of the paper in Drake's terms:

    minimise   |q − q0|²                                  AddQuadraticErrorCost(I, q0)
    subject to p_G − tol ≤ p_T(q) ≤ p_G + tol             AddPositionConstraint [m]
               ∠(z_B, x_T(q)) = π/2 + θ_G ± tol_θ         AddAngleBetweenVectorsConstraint [rad]
               lower ≤ q ≤ upper                          with_joint_limits=True

where z_B is the base frame's z axis, x_T the tool's approach axis and θ_G the approach pitch of
``locoharv.planning.dual_arm_ik.approach_pitch`` (positive = pointing down, so the angle to z_B
grows with it: cos ∠ = x_T,z = −sin θ_G). The angle constraint is added only for the left arm
(``target_pitch`` given). The program is solved from q0 with ``pydrake.solvers.Solve``, which
picks Drake's default solver for a nonlinear program (SNOPT in the PyPI wheels); when it fails,
:func:`run_drake` restarts it from random configurations within the limits until it succeeds or
the per-target time budget is spent (the comparison of :mod:`locoharv.experiments.bench_peers`).

Drake is the ``bench`` extra and is imported inside the functions that need it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from importlib import import_module
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import MissingExtraError
from locoharv.experiments.bench_peers import (
    HIGHER_COST_RAD2,
    LIMIT_SLACK_RAD,
    SUCCESS_PITCH_RAD,
    SUCCESS_POSITION_M,
    IkCase,
    IkRun,
    ik_stats,
)
from locoharv.planning.dual_arm_ik import ORIENTATION_TOL_RAD, approach_pitch
from locoharv.robot.kinematics import SerialChain, left_arm_chain, right_arm_chain

__all__ = [
    "HIGHER_COST_RAD2",
    "LIMIT_SLACK_RAD",
    "SUCCESS_PITCH_RAD",
    "SUCCESS_POSITION_M",
    "DrakeChain",
    "build_drake_chain",
    "compare_with_drake",
    "default_solver",
    "drake_ik_benchmark",
    "run_drake",
    "sample_reachable_targets",
]

FloatArray = NDArray[np.float64]

# Mass [kg] and radius [m] of each link's stand-in inertia: kinematics only, so any small valid
# spatial inertia does.
_LINK_MASS_KG = 0.01
_LINK_RADIUS_M = 0.01
# The base's z axis and the tool's approach axis, in their own frames.
_Z_B = np.array([0.0, 0.0, 1.0])
_X_T = np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True, eq=False)
class DrakeChain:
    """A ``SerialChain`` rebuilt as a finalized Drake ``MultibodyPlant``.

    Attributes:
        chain: the analytic chain it was built from.
        plant: the finalized plant; its positions are the chain's joint angles in order [rad].
        base_frame: the chain's base frame B (welded to the world at the identity).
        tool_frame: the tool frame T, at ``chain.tool`` in the last link frame, parallel to it.
    """

    chain: SerialChain
    plant: Any
    base_frame: Any
    tool_frame: Any

    def fk(self, q: ArrayLike) -> FloatArray:
        """Tool pose X_BT in the base frame computed by Drake: shape ``(4, 4)``.

        Args:
            q: joint angles [rad], shape ``(n,)``.
        """
        context = self.plant.CreateDefaultContext()
        self.plant.SetPositions(context, np.asarray(q, dtype=float))
        X_BT = self.plant.CalcRelativeTransform(context, self.base_frame, self.tool_frame)
        return np.asarray(X_BT.GetAsMatrix4())


def _pydrake() -> Any:
    """The pydrake modules used here, imported on demand and typed ``Any``.

    pydrake's generated stubs spell arrays as ``ndarray[float64, ...]``, which mypy rejects for
    every NumPy argument, so the modules are reached through ``import_module``.

    Raises:
        MissingExtraError: Drake (the ``bench`` extra) is not installed.
    """
    try:
        return SimpleNamespace(
            math=import_module("pydrake.math"),
            plant=import_module("pydrake.multibody.plant"),
            tree=import_module("pydrake.multibody.tree"),
            ik=import_module("pydrake.multibody.inverse_kinematics"),
            solvers=import_module("pydrake.solvers"),
        )
    except ImportError as exc:
        raise MissingExtraError("drake", "bench") from exc


def build_drake_chain(chain: SerialChain) -> DrakeChain:
    """Rebuild ``chain`` in Drake: one body per link, revolute joints with the chain's limits.

    Joint i connects a frame at ``chain.offsets[i]`` in the previous link (the base for i = 0)
    to link i's body frame, about ``chain.axes[i]``; at zero angles all frames are parallel, as
    in the analytic chain.

    Args:
        chain: the arm.

    Returns:
        The finalized plant and its base and tool frames.

    Raises:
        MissingExtraError: Drake (the ``bench`` extra) is not installed.
    """
    pd = _pydrake()
    RigidTransform = pd.math.RigidTransform
    FixedOffsetFrame = pd.tree.FixedOffsetFrame

    plant = pd.plant.MultibodyPlant(time_step=0.0)
    inertia = pd.tree.SpatialInertia.SolidSphereWithMass(_LINK_MASS_KG, _LINK_RADIUS_M)
    base = plant.AddRigidBody(f"{chain.name}_base", inertia)
    plant.WeldFrames(plant.world_frame(), base.body_frame(), RigidTransform())
    parent = base
    joints = []
    for i, name in enumerate(chain.joint_names):
        link = plant.AddRigidBody(f"{name}_link", inertia)
        frame_on_parent = plant.AddFrame(
            FixedOffsetFrame(
                f"{name}_origin", parent.body_frame(), RigidTransform(chain.offsets[i])
            )
        )
        joint = pd.tree.RevoluteJoint(
            name,
            frame_on_parent,
            link.body_frame(),
            chain.axes[i],
            float(chain.lower[i]),
            float(chain.upper[i]),
        )
        joints.append(plant.AddJoint(joint))
        parent = link
    tool_frame = plant.AddFrame(
        FixedOffsetFrame(f"{chain.name}_tool", parent.body_frame(), RigidTransform(chain.tool))
    )
    plant.Finalize()
    starts = [j.position_start() for j in joints]
    if starts != list(range(chain.dof)) or plant.num_positions() != chain.dof:
        raise RuntimeError(f"{chain.name}: Drake ordered the joints {starts}, not in chain order")
    return DrakeChain(chain, plant, base.body_frame(), tool_frame)


def _pitches(target_pitch: float | ArrayLike | None, n: int) -> FloatArray | None:
    if target_pitch is None:
        return None
    pitch = np.broadcast_to(np.asarray(target_pitch, dtype=float), (n,)).copy()
    if not np.all(np.abs(pitch) <= math.pi / 2):
        raise ValueError("target_pitch must lie in [-pi/2, pi/2] [rad]")
    return pitch


def _program(
    pd: Any,
    drake: DrakeChain,
    p: FloatArray,
    pitch: float | None,
    q_ref: FloatArray,
    position_tol_m: float,
    orientation_tol_rad: float,
) -> tuple[Any, Any]:
    """Problem (2) for one target in Drake's terms (module docstring): the program and its q."""
    ik = pd.ik.InverseKinematics(drake.plant, with_joint_limits=True)
    ik.AddPositionConstraint(
        drake.tool_frame, np.zeros(3), drake.base_frame, p - position_tol_m, p + position_tol_m
    )
    if pitch is not None:
        angle = math.pi / 2 + pitch
        ik.AddAngleBetweenVectorsConstraint(
            drake.base_frame,
            _Z_B,
            drake.tool_frame,
            _X_T,
            max(0.0, angle - orientation_tol_rad),
            min(math.pi, angle + orientation_tol_rad),
        )
    prog = ik.prog()
    prog.AddQuadraticErrorCost(np.eye(drake.chain.dof), q_ref, ik.q())
    return prog, ik.q()


def default_solver(drake: DrakeChain) -> str:
    """The solver ``pydrake.solvers.Solve`` picks for Problem (2) on ``drake`` (SNOPT in the
    PyPI wheels), by ``ChooseBestSolver`` on a left-arm-like program at the chain's zero pose."""
    pd = _pydrake()
    q0 = np.zeros(drake.chain.dof)
    p = drake.chain.fk(q0)[:3, 3]
    prog, _ = _program(pd, drake, p, 0.0, q0, 1e-4, ORIENTATION_TOL_RAD)
    return str(pd.solvers.ChooseBestSolver(prog).name())


def run_drake(
    drake: DrakeChain,
    case: IkCase,
    budget_ms: float | None,
    rng: np.random.Generator,
    position_tol_m: float = 1e-4,
    orientation_tol_rad: float = ORIENTATION_TOL_RAD,
) -> IkRun:
    """Drake's IK on every target of ``case``, restarting until success or ``budget_ms``.

    Per target the program is built once (reference q0 = the case's start); the first solve
    starts from q0, each restart from a configuration uniform within the limits drawn from
    ``rng``, while ``result.is_success()`` is False and less than ``budget_ms`` has passed
    since the target's build began. The returned q is the last solve's (NaN if it failed).

    Args:
        drake: the arm rebuilt in Drake (:func:`build_drake_chain`).
        case: targets and starts.
        budget_ms: per-target time budget [ms]; None: one solve, no restart.
        rng: draws the restart configurations.
        position_tol_m: half-width of the position box given to Drake [m].
        orientation_tol_rad: half-width of the angle band given to Drake [rad].
    """
    pd = _pydrake()
    chain = drake.chain
    n = case.n
    total = np.empty(n)
    solve = np.empty(n)
    Q = np.full((n, chain.dof), np.nan)
    attempts = np.zeros(n, dtype=np.int64)
    budget_s = -math.inf if budget_ms is None else 1e-3 * budget_ms
    for k in range(n):
        q_ref = case.starts[k]
        t0 = time.perf_counter()
        prog, q_vars = _program(
            pd, drake, case.positions[k], case.pitch(k), q_ref, position_tol_m, orientation_tol_rad
        )
        guess = q_ref
        solve_s = 0.0
        while True:
            t1 = time.perf_counter()
            result = pd.solvers.Solve(prog, guess)
            t2 = time.perf_counter()
            solve_s += t2 - t1
            attempts[k] += 1
            if result.is_success() or t2 - t0 >= budget_s:
                break
            guess = rng.uniform(chain.lower, chain.upper)
        total[k], solve[k] = 1e3 * (time.perf_counter() - t0), 1e3 * solve_s
        if result.is_success():
            Q[k] = np.asarray(result.GetSolution(q_vars), dtype=float)
    return IkRun(total, solve, Q, attempts)


def drake_ik_benchmark(
    chain: SerialChain,
    targets: ArrayLike,
    q0: ArrayLike,
    target_pitch: float | ArrayLike | None = None,
    position_tol_m: float = 1e-4,
    orientation_tol_rad: float = ORIENTATION_TOL_RAD,
    *,
    budget_ms: float | None = None,
    rng: np.random.Generator | None = None,
    return_solutions: bool = False,
) -> dict[str, Any]:
    """Time Drake's ``InverseKinematics`` on Problem (2) for each target.

    Per target the program is built (``InverseKinematics(plant, with_joint_limits=True)``, the
    position box p_G ± ``position_tol_m``, for the left arm the angle ∠(z_B, x_T) =
    π/2 + θ_G ± ``orientation_tol_rad``, the cost |q − q0|² and the initial guess q0) and solved
    with ``pydrake.solvers.Solve`` (:func:`run_drake`, restarts within ``budget_ms``). A solve
    succeeds when FK of the returned q is within 1 mm of the target, its pitch within 1° and q
    within the limits (to 1e-6 rad) (``bench_peers.meets_target``).

    Args:
        chain: the arm; targets are in its base frame.
        targets: tool point targets [m], shape ``(n, 3)``.
        q0: reference configuration and initial guess [rad], shape ``(dof,)`` for all targets
            or ``(n, dof)``, one per target.
        target_pitch: approach pitch θ_G [rad] (0 = horizontal, positive = down), one for all
            targets or one per target, shape ``(n,)``; None for position-only targets.
        position_tol_m: half-width of the position box given to Drake [m].
        orientation_tol_rad: half-width of the angle band given to Drake [rad].
        budget_ms: per-target time budget for restarts [ms]; None: one solve per target.
        rng: draws the restart configurations (default: seed 0).
        return_solutions: also return the configurations Drake found (``q``) and the time of
            each target (``times_ms``).

    Returns:
        ``median_ms`` and ``p95_ms`` (build + solve per target, as a user would call it),
        ``solve_only_median_ms`` and ``solve_only_p95_ms`` (``Solve`` alone, all attempts),
        ``success_rate``, ``attempts_mean``, ``solver`` (the solver Drake chose) and
        ``n_targets``: all JSON-ready. With ``return_solutions``, also ``q``, the returned
        configurations [rad], shape ``(n, dof)`` (NaN rows where Drake failed).

    Raises:
        MissingExtraError: Drake (the ``bench`` extra) is not installed.
        ValueError: on shapes or a pitch outside [−π/2, π/2].
    """
    _pydrake()  # MissingExtraError before any work
    P = np.asarray(targets, dtype=float).reshape(-1, 3)  # (n, 3)
    n = len(P)
    starts = np.asarray(q0, dtype=float)
    if starts.shape == (chain.dof,):
        starts = np.tile(starts, (n, 1))
    if starts.shape != (n, chain.dof):
        raise ValueError(f"{chain.name}: q0 must have shape ({chain.dof},) or ({n}, {chain.dof})")
    pitch = _pitches(target_pitch, n)
    drake = build_drake_chain(chain)
    case = IkCase(chain, P, pitch, np.empty((n, 4, 4)), starts, "given")
    rng = np.random.default_rng(0) if rng is None else rng
    run = run_drake(drake, case, budget_ms, rng, position_tol_m, orientation_tol_rad)
    stats = ik_stats([case], [run])
    solver = default_solver(drake) if n else ""
    out: dict[str, Any] = {
        "median_ms": stats.get("build_solve_median_ms", math.nan),
        "p95_ms": stats.get("build_solve_p95_ms", math.nan),
        "solve_only_median_ms": stats.get("solve_only_median_ms", math.nan),
        "solve_only_p95_ms": stats.get("solve_only_p95_ms", math.nan),
        "success_rate": stats["success_rate"],
        "attempts_mean": stats.get("attempts_mean", math.nan),
        "solver": solver,
        "n_targets": n,
    }
    if return_solutions:
        out["q"] = run.q
        out["times_ms"] = run.build_solve_ms
    return out


def sample_reachable_targets(
    chain: SerialChain, n: int, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Targets a solution exists for: FK of configurations uniform within the joint limits.

    Args:
        chain: the arm.
        n: number of targets.
        rng: random generator.

    Returns:
        The configurations [rad] ``(n, dof)``, the tool positions [m] ``(n, 3)`` and the approach
        pitches [rad] ``(n,)`` (``approach_pitch`` of each tool frame).
    """
    q = chain.lower + rng.random((n, chain.dof)) * (chain.upper - chain.lower)
    X = chain.fk(q)  # (n, 4, 4)
    pitch = np.array([approach_pitch(R) for R in X[:, :3, :3]])
    return q, X[:, :3, 3], pitch


def compare_with_drake(
    n_targets: int = 1000, seed: int = 0, budget_ms: float | None = None
) -> dict[str, Any]:
    """Drake's IK against ``solve_ik`` on the same reachable targets and starts, in one run.

    Targets are the FK of configurations uniform within each arm's limits (``seed``; no
    collision check); both solvers start from the shared bent start and from seeded random
    starts (``bench_peers.make_cases``), Drake restarting within the per-target budget
    (``bench_peers.compare_ik_peers``). The left arm also gets the sampled approach pitch.

    Args:
        n_targets: targets per arm.
        seed: seed of the target, start and restart samplers.
        budget_ms: per-target budget [ms]; default ``bench_peers.IK_BUDGET_MS``.

    Returns:
        ``compare_ik_peers``'s report with Drake the only peer, plus per start kind
        ``drake_higher_cost_rate``: the fraction of the targets both solved where Drake's
        |q − q0|² exceeds ``solve_ik``'s by more than ``HIGHER_COST_RAD2`` (a local optimum on
        another branch, not the global one), ``n_targets`` and ``seed``.

    Raises:
        MissingExtraError: Drake (the ``bench`` extra) is not installed.
    """
    from locoharv.experiments import bench_peers

    _pydrake()
    budget = bench_peers.IK_BUDGET_MS if budget_ms is None else budget_ms
    rng = np.random.default_rng(seed)
    per_kind: dict[str, list[IkCase]] = {"bent": [], "random": []}
    for chain, with_pitch in ((right_arm_chain(), False), (left_arm_chain(), True)):
        q, _, _ = sample_reachable_targets(chain, n_targets, rng)
        for kind, case in bench_peers.make_cases(chain, q, with_pitch, rng).items():
            per_kind[kind].append(case)
    report = bench_peers.compare_ik_peers(per_kind, ("drake",), budget, seed)
    drake = report["peers"][0]
    report["drake_higher_cost_rate"] = {
        kind: drake[kind]["higher_cost_rate"] for kind in report["start_kinds"] if kind in drake
    }
    report["n_targets"] = n_targets
    report["seed"] = seed
    return report
