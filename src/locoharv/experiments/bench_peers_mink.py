"""mink, differential IK on MuJoCo, as an IK peer of ``solve_ik`` (``locoharv bench planning``).

The ``SerialChain`` is rebuilt as a small MjModel (:func:`chain_model`): one body per link at
the chain's offsets, a limited hinge about the chain's axis, a site ``tool`` at the tool point,
the base at the world origin (so the world frame is the chain's base frame M). Per target,
mink's ``FrameTask`` on the tool site is given the target pose X_MT, with the position only
(right arm) or the full pose (left arm: position and pitch fix it up to the branch), and
``mink.solve_ik`` (a QP with the ``ConfigurationLimit``, solved by daqp) is iterated from q0,

    Δq = argmin |J Δq + e(q)|² + λ|e(q)|²·|Δq|²   s.t. joint limits,   q ← q + Δq,

until MuJoCo's FK of the tool is within 0.1 mm of the target and its pitch within 1 mrad. A
start that has not converged after ``MAX_ITERATIONS_PER_START`` steps is restarted from a
configuration uniform within the limits, until success or the per-target time budget.

mink is the ``bench`` extra and is imported inside the functions that need it.
"""

from __future__ import annotations

import time
from importlib import import_module
from typing import Any

import mujoco
import numpy as np

from locoharv.errors import MissingExtraError
from locoharv.experiments.bench_peers import IkCase, IkRun
from locoharv.planning.dual_arm_ik import ORIENTATION_TOL_RAD, POSITION_TOL_M, approach_pitch
from locoharv.robot.kinematics import FloatArray, SerialChain

__all__ = ["MAX_ITERATIONS_PER_START", "QP_SOLVER", "MinkArm", "chain_model"]

TOOL_SITE = "tool"
# The QP solver mink installs with (its ``qpsolvers[daqp]`` dependency).
QP_SOLVER = "daqp"
# Integration step of the velocity mink returns [s]: q advances by v·dt = Δq, the full
# Gauss-Newton step of a task with gain 1, whatever dt is.
DT_S = 1.0
# FrameTask Levenberg-Marquardt damping [1], as in mink's arm examples (UR5e, Panda): keeps the
# step bounded at the singular extended pose.
LM_DAMPING = 1.0
# Steps before a start counts as stuck and is restarted [1]. Of 15, 25 and 50, 15 gave mink
# the highest success within the 20 ms budget (200 targets per arm and start kind, seed 0:
# 0.90-0.98 against 0.80-0.92 at 50).
MAX_ITERATIONS_PER_START = 15
# Mass [kg] and radius [m] of each link's stand-in sphere: kinematics only.
_LINK_MASS_KG = 0.01
_LINK_RADIUS_M = 0.01


def _mink() -> Any:
    """mink, imported on demand (typed ``Any``: its API is reached by name).

    Raises:
        MissingExtraError: mink (the ``bench`` extra) is not installed.
    """
    try:
        return import_module("mink")
    except ImportError as exc:
        raise MissingExtraError("mink", "bench") from exc


def chain_model(chain: SerialChain) -> mujoco.MjModel:
    """``chain`` as a compiled MjModel: the base at the world origin, the tool as site ``tool``.

    Joint i is a limited hinge named as the chain's joint, at the origin of body
    ``<joint>_link``, which sits at ``chain.offsets[i]`` in its parent; at zero angles all
    frames are parallel, as in the analytic chain. Its ``qpos`` are the chain's angles [rad].
    """
    spec = mujoco.MjSpec()
    spec.modelname = chain.name
    spec.compiler.degree = False  # ranges in [rad]
    parent = spec.worldbody
    for i, name in enumerate(chain.joint_names):
        body = parent.add_body(name=f"{name}_link", pos=chain.offsets[i])
        body.add_joint(
            name=name,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=chain.axes[i],
            range=[float(chain.lower[i]), float(chain.upper[i])],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[_LINK_RADIUS_M, 0.0, 0.0],
            mass=_LINK_MASS_KG,
            contype=0,
            conaffinity=0,
        )
        parent = body
    parent.add_site(name=TOOL_SITE, pos=chain.tool)
    return spec.compile()


class MinkArm:
    """mink set up for one arm: the model, its configuration, the tool task and the limits.

    Args:
        chain: the arm.

    Raises:
        MissingExtraError: mink (the ``bench`` extra) is not installed.
    """

    def __init__(self, chain: SerialChain) -> None:
        mink = _mink()
        self._mink = mink
        self.chain = chain
        self.model = chain_model(chain)
        self.configuration = mink.Configuration(self.model)
        self.limits = [mink.ConfigurationLimit(self.model)]
        self._site = self.model.site(TOOL_SITE).id

    def _task(self, full_pose: bool) -> Any:
        return self._mink.FrameTask(
            frame_name=TOOL_SITE,
            frame_type="site",
            position_cost=1.0,
            orientation_cost=1.0 if full_pose else 0.0,
            lm_damping=LM_DAMPING,
        )

    def _errors(self, p: FloatArray, pitch: float | None) -> tuple[float, float]:
        """MuJoCo's tool position error [m] and pitch error [rad] at the current q."""
        data = self.configuration.data
        pos = float(np.linalg.norm(data.site_xpos[self._site] - p))
        if pitch is None:
            return pos, 0.0
        R = data.site_xmat[self._site].reshape(3, 3)
        return pos, abs(approach_pitch(R) - pitch)

    def run(self, case: IkCase, budget_ms: float, rng: np.random.Generator) -> IkRun:
        """mink on every target of ``case``; see the module docstring.

        Args:
            case: targets and starts (``case.chain`` must be this arm's).
            budget_ms: per-target time budget [ms].
            rng: draws the restart configurations.

        Returns:
            Build + solve is the task's target set and q0 loaded, then the iterations; solve
            only is the iterations (all starts). q is the converged configuration, NaN if none.
        """
        if case.chain.name != self.chain.name:
            raise ValueError(f"case of {case.chain.name}, mink set up for {self.chain.name}")
        mink = self._mink
        budget_s = 1e-3 * budget_ms
        n = case.n
        total = np.empty(n)
        solve = np.empty(n)
        Q = np.full((n, self.chain.dof), np.nan)
        attempts = np.zeros(n, dtype=np.int64)
        tasks = {False: [self._task(False)], True: [self._task(True)]}
        for k in range(n):
            pitch = case.pitch(k)
            p = case.positions[k]
            t0 = time.perf_counter()
            task_list = tasks[pitch is not None]
            task_list[0].set_target(mink.SE3.from_matrix(case.poses[k]))
            self.configuration.update(case.starts[k])
            t1 = time.perf_counter()
            converged = False
            attempts[k] = 1
            steps = 0
            while True:
                pos, ori = self._errors(p, pitch)
                if pos <= POSITION_TOL_M and ori <= ORIENTATION_TOL_RAD:
                    converged = True
                    break
                if time.perf_counter() - t0 >= budget_s:
                    break
                if steps == MAX_ITERATIONS_PER_START:  # stuck: restart
                    self.configuration.update(rng.uniform(self.chain.lower, self.chain.upper))
                    attempts[k] += 1
                    steps = 0
                v = mink.solve_ik(
                    self.configuration, task_list, DT_S, QP_SOLVER, limits=self.limits
                )
                self.configuration.integrate_inplace(v, DT_S)
                steps += 1
            t2 = time.perf_counter()
            total[k], solve[k] = 1e3 * (t2 - t0), 1e3 * (t2 - t1)
            if converged:
                Q[k] = self.configuration.q.copy()
        return IkRun(total, solve, Q, attempts)
